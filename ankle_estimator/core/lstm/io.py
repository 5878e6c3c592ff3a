"""Model files: weights-only safetensors ``NAME.safetensors`` plus a JSON sidecar ``NAME.json``.

Nothing is ever unpickled. Any missing, corrupt or incompatible file raises :class:`ModelError`
whose one-line message names the file and the problem. Loading does not import torch (the
weights are read as numpy arrays, which is all streaming inference needs); the torch module is
built on first use of :attr:`LSTMModel.module` (training, end-to-end fine-tuning).
"""
import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from safetensors.numpy import load_file

from .features import FeatureMap, Normalization, check_case, feature_names, value_names
from .spec import OUTPUTS

FORMAT = 'ankle_estimator.lstm/1'
MODELS_DIR = Path(__file__).resolve().parents[2] / 'models'
VAR_SCALES = ('seen_subject', 'new_subject')
REQUIRED_KEYS = ('format', 'input_case', 'rate_hz', 'features', 'outputs', 'architecture',
                 'body_mass', 'training')
#: What a sidecar may say: the LSTM's step rate [Hz] (the node takes up to 1000 Hz input; a
#: faster model would step many times per sample), its cohort's mean mass [kg], the variance
#: factors [1] and the normalization's means and standard deviations (finite, |value| at most).
RATE_HZ = (1.0, 1000.0)
TRAINING_MASS_KG = (20.0, 300.0)
VAR_SCALE = (1e-6, 1e6)
NORMALIZATION_MAX = 1e6


class ModelError(ValueError):
    """A model file that cannot be used; the message names the file and the problem."""


def default_model_path(case: str) -> Path:
    """Path of the shipped default model of input case ``case`` (contract.INPUT_CASES)."""
    return MODELS_DIR / f'lstm_case{check_case(case)}.safetensors'


def default_grf_model_path(case: str) -> Optional[Path]:
    """Path of the shipped end-to-end fine-tuned model of input case ``case``, the hybrid's
    default for its F_z pseudo-measurement (docs/end_to_end.md), or None if none is shipped."""
    path = MODELS_DIR / f'hybrid_e2e_case{check_case(case)}.safetensors'
    return path if path.is_file() else None


def sidecar_path(path) -> Path:
    return Path(path).with_suffix('.json')


def weights_path(path) -> Path:
    return Path(path).with_suffix('.safetensors')


def git_commit() -> str:
    """``git rev-parse HEAD`` of this source tree (``-dirty`` if modified), else 'unknown'."""
    cwd = Path(__file__).resolve().parent
    try:
        head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=cwd, capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=cwd, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return head + ('-dirty' if dirty else '') if head else 'unknown'


@dataclass
class LSTMModel:
    """A loaded model: its weights (numpy, by torch state-dict name), its sidecar and where it
    came from."""
    weights: dict
    meta: dict
    path: Path
    _module: object = None

    @property
    def module(self):
        """The torch :class:`~ankle_estimator.core.lstm.model.AnkleLSTM` (eval mode) with these
        weights; built (and torch imported) on first use, then the same object. Training it
        does not update :attr:`weights`: save and reload the model to stream the new weights."""
        if self._module is None:
            import torch
            from .model import AnkleLSTM
            module = AnkleLSTM(**self.meta['architecture'])
            module.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in self.weights.items()},
                                   strict=True)
            self._module = module.eval()
        return self._module

    @property
    def case(self) -> str:
        return self.meta['input_case']

    @property
    def rate_hz(self) -> float:
        """Sample rate the model was trained at, one LSTM step per sample [Hz]."""
        return float(self.meta['rate_hz'])

    @property
    def feature_map(self) -> FeatureMap:
        norm = self.meta['features']['normalization']
        return FeatureMap(self.case, Normalization.from_json(norm, value_names(self.case)))

    @property
    def output_normalization(self) -> Normalization:
        o = self.meta['outputs']
        return Normalization.from_json(o['normalization'], o['names'])

    def var_scale(self, kind: str = 'new_subject') -> np.ndarray:
        """Per-output factor on the predicted variances: ``seen_subject`` (calibrated on the
        validation trials of training subjects) or ``new_subject`` (on subjects never trained on)."""
        scales = self.meta['outputs']['var_scale']
        if kind not in scales:
            raise ValueError(f'unknown variance calibration {kind!r}: expected one of '
                             f'{", ".join(VAR_SCALES)}')
        return np.array([scales[kind][n] for n in OUTPUTS], dtype=float)


def save_model(path, module, meta: dict) -> Path:
    """Write ``path``.safetensors (weights only) of the torch ``module`` (an AnkleLSTM) and its
    JSON sidecar; return the weights path."""
    from safetensors.torch import save_file
    wpath, jpath = weights_path(path), sidecar_path(path)
    wpath.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(meta, format=FORMAT, architecture=module.arch)
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    for final, writer in ((wpath, lambda p: save_file(tensors, str(p))),
                          (jpath, lambda p: p.write_text(json.dumps(meta, indent=1) + '\n'))):
        tmp = final.with_name(final.name + '.tmp')
        writer(tmp)
        os.chmod(tmp, 0o644)              # safetensors creates its file owner-only
        os.replace(tmp, final)
    return wpath


def _check_normalization(d, names, what):
    if not isinstance(d, dict) or set(d) != set(names):
        raise ValueError(f'{what} normalization must list exactly {names}')
    for n in names:
        mu, sd = d[n]
        if not (abs(mu) <= NORMALIZATION_MAX and 0 < sd <= NORMALIZATION_MAX):
            raise ValueError(f'{what} normalization of {n!r} is not finite with 0 < std and '
                             f'|mean|, std <= {NORMALIZATION_MAX:g}')


def _check_meta(meta: dict):
    """Raise ValueError/KeyError/TypeError describing the first inconsistency of a sidecar."""
    if not isinstance(meta, dict):
        raise ValueError('sidecar is not a JSON object')
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise ValueError(f'sidecar lacks {", ".join(missing)}')
    if meta['format'] != FORMAT:
        raise ValueError(f'format {meta["format"]!r}, expected {FORMAT!r}')
    case = check_case(meta['input_case'])
    f, o, a = meta['features'], meta['outputs'], meta['architecture']
    if f['names'] != feature_names(case):
        raise ValueError(f'feature list {f["names"]} does not match input case {case}')
    _check_normalization(f['normalization'], value_names(case), 'feature')
    if list(o['names']) != list(OUTPUTS):
        raise ValueError(f'outputs {o["names"]}, expected {list(OUTPUTS)}')
    _check_normalization(o['normalization'], o['names'], 'output')
    for kind in VAR_SCALES:
        scale = o['var_scale'][kind]
        if set(scale) != set(OUTPUTS) or not all(_within(v, VAR_SCALE) for v in scale.values()):
            raise ValueError(f'outputs.var_scale.{kind} must give a factor in '
                             f'[{VAR_SCALE[0]:g}, {VAR_SCALE[1]:g}] per output')
    if a.get('n_inputs') != len(f['names']) or a.get('n_outputs') != len(OUTPUTS):
        raise ValueError(f'architecture {a} does not fit {len(f["names"])} features, '
                         f'{len(OUTPUTS)} outputs')
    if not _within(meta['rate_hz'], RATE_HZ):
        raise ValueError(f'rate_hz = {meta["rate_hz"]!r} is not in [{RATE_HZ[0]:g}, '
                         f'{RATE_HZ[1]:g}] Hz')
    mass = meta['body_mass']['training_mean_kg']
    if not _within(mass, TRAINING_MASS_KG):
        raise ValueError(f'body_mass.training_mean_kg = {mass!r} is not in '
                         f'[{TRAINING_MASS_KG[0]:g}, {TRAINING_MASS_KG[1]:g}] kg')


def _within(value, bounds) -> bool:
    """``value`` is a number (not a bool) in [lo, hi] (NaN is not)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and \
        bounds[0] <= value <= bounds[1]


def load_model(path) -> LSTMModel:
    """Load ``path`` (.safetensors, its .json sidecar beside it); raise ModelError if unusable."""
    wpath, jpath = weights_path(path), sidecar_path(path)
    for p in (wpath, jpath):
        if not p.is_file():
            raise ModelError(f'{p}: model file does not exist')
    try:
        meta = json.loads(jpath.read_text())
        _check_meta(meta)
    except KeyError as e:
        raise ModelError(f'{jpath}: bad model sidecar: missing key {e}') from None
    except (OSError, ValueError, TypeError, IndexError) as e:
        raise ModelError(f'{jpath}: bad model sidecar: {e}') from None
    try:
        tensors = load_file(str(wpath))
    except Exception as e:  # safetensors raises its own error types for any corrupt header/body
        raise ModelError(f'{wpath}: not a readable safetensors file: {e}') from None
    problem = _shape_problem(tensors, meta['architecture'])
    if problem:
        raise ModelError(f'{wpath}: weights do not fit the architecture: {problem}')
    if not all(np.isfinite(t).all() for t in tensors.values()):
        raise ModelError(f'{wpath}: weights contain NaN or Inf')
    return LSTMModel(weights=tensors, meta=meta, path=wpath)


#: The keyword arguments of AnkleLSTM, as the sidecar's architecture records them.
ARCH_KEYS = {'n_inputs', 'n_outputs', 'hidden', 'layers', 'dropout'}


def expected_shapes(arch: dict) -> dict:
    """Shape of each weight of an AnkleLSTM with architecture ``arch`` (torch state-dict names)."""
    n_in, hidden, layers, n_out = arch['n_inputs'], arch['hidden'], arch['layers'], arch['n_outputs']
    shapes = {'head.weight': (2 * n_out, hidden), 'head.bias': (2 * n_out,)}
    for layer in range(layers):
        shapes[f'lstm.weight_ih_l{layer}'] = (4 * hidden, n_in if layer == 0 else hidden)
        shapes[f'lstm.weight_hh_l{layer}'] = (4 * hidden, hidden)
        shapes[f'lstm.bias_ih_l{layer}'] = shapes[f'lstm.bias_hh_l{layer}'] = (4 * hidden,)
    return shapes


def _shape_problem(tensors: dict, arch: dict) -> str:
    """'' if ``tensors`` are exactly the weights of ``arch``, else what is wrong."""
    unknown = sorted(set(arch) - ARCH_KEYS)
    if unknown:
        return f'unknown architecture key(s) {", ".join(unknown)}'
    try:
        shapes = expected_shapes(arch)
    except (KeyError, TypeError) as e:
        return f'architecture lacks {e}'
    missing = sorted(set(shapes) - set(tensors))
    unexpected = sorted(set(tensors) - set(shapes))
    if missing or unexpected:
        return (f'missing key(s) {", ".join(missing) or "none"}; '
                f'unexpected key(s) {", ".join(unexpected) or "none"}')
    for name, shape in shapes.items():
        if tuple(tensors[name].shape) != shape:
            return f'{name} has shape {tuple(tensors[name].shape)}, expected {shape}'
        if tensors[name].dtype.kind != 'f':
            return f'{name} has dtype {tensors[name].dtype}, expected floating point'
    return ''

"""End-to-end fine-tuning of the hybrid's LSTM through the differentiable UKF.

The paper writes its loss on the *filtered* state, ``L = MSE(x_hat_t, x_true) + lambda *
KL(N_t || N_prior)``. The two-stage hybrid trains the LSTM alone and then fuses it; here the
trained LSTM is fine-tuned through the filter instead, so that its outputs and variances
(hence R_t) are the ones that are best *after fusion*:

    features -> LSTM -> (theta, var_theta, F_z/(m g), var_F) -> hybrid pseudo-measurements
             -> DiffUKF (the HybridEstimator's filter, diff_ukf.py) -> x_hat_t, P_t -> loss

* data: the training cohort ``make_cohort(13, seed=0)``, walks at 1-6 km/h and runs, 100 Hz,
  cut into 7 s windows (3 s warm-up, then 4 s in the loss), each with one force-sensor dropout
  of 1-3 s inside its loss part; the filter starts from its prior and the LSTM from zero state at
  each window start (as the estimator does at a start); the warm-up has no gradient through
  the filter (truncated backpropagation);
* validation: whole subjects held out (the last ``val_subjects`` of the cohort), since the
  target is a new user; early stopping with patience 10 validations;
* loss on the filtered ``[theta, theta_dot, F_z]`` in normalized units (the LSTM's output
  scales; F_z in body weights): weighted MSE (samples in a dropout weighted ``dropout_weight``)
  plus ``lambda * KL(N(x_hat_t, diag P_t) || N(0, 1))``, the prior being the training
  population's distribution of each signal in these units;
* Adam, gradient norm clipped to 1, a wall-clock budget, reproducible from the seed (same
  thread count). The LSTM runs in eval mode (no dropout) during fine-tuning.

The result is an ordinary LSTM model file (lstm/io.py format, so HybridEstimator loads it) whose
sidecar has an ``end_to_end`` section: the hybrid and filter configuration it was trained
with, the loss, the data, the history.

    .venv/bin/python -m ankle_estimator.training.train_e2e --base MODEL --out PATH [--minutes 10]
"""
import argparse
import copy
import dataclasses
import sys
import time

import numpy as np
import torch

from ankle_estimator.training.diff_ukf import DiffUKF, FilterInputs, filter_inputs, hybrid_pseudo_measurements
from ankle_estimator.core.hybrid import HybridConfig, hybrid_filter_config
from ankle_estimator.core.lstm.io import LSTMModel, ModelError, default_model_path, git_commit, load_model, save_model
from ankle_estimator.core.lstm.spec import LOGVAR_MAX, LOGVAR_MIN

RATE_HZ = 100.0
WARM_S, LOSS_S = 3.0, 4.0
TRIAL_WINDOWS = 4
WALK_SPEEDS_KMH = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
RUN_SPEED_KMH = 9.0
PATIENCE = 10
VAR_CALIBRATION = 'new_subject'   # the sidecar variance factor HybridEstimator uses by default


@dataclasses.dataclass
class Windows:
    """A set of training windows: LSTM features (N, T, F), filter inputs, truth (N, T, 3) of
    [theta, theta_dot, F_z], and the index of the first sample in the loss."""
    features: np.ndarray
    inputs: FilterInputs
    truth: np.ndarray
    warm: int

    def take(self, idx) -> 'Windows':
        fi = FilterInputs(**{f.name: getattr(self.inputs, f.name)[idx] for f in dataclasses.fields(FilterInputs)})
        return Windows(self.features[idx], fi, self.truth[idx], self.warm)

    def __len__(self):
        return len(self.features)


def make_windows(model: LSTMModel, subjects, seed: int, hybrid: HybridConfig, fcfg, quick: bool = False) -> Windows:
    """Simulate the trials of ``subjects`` (indices into make_cohort(13, seed=0)) and cut them."""
    from ankle_sim.cohort import make_cohort
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    cohort = make_cohort(13, seed=0)
    rng = np.random.default_rng(seed)
    win = int(round((WARM_S + LOSS_S) * RATE_HZ))
    plan = [('walk', v) for v in (WALK_SPEEDS_KMH[::2] if quick else WALK_SPEEDS_KMH)]
    plan += [] if quick else [('run', RUN_SPEED_KMH)]
    n_win = 1 if quick else TRIAL_WINDOWS
    feats, inputs, truth = [], [], []
    for s in subjects:
        for task, speed in plan:
            drops = []
            for w in range(n_win):
                length = rng.uniform(1.0, 3.0)
                start = w * (WARM_S + LOSS_S) + WARM_S + rng.uniform(0.0, LOSS_S - length)
                drops.append((start, start + length))
            tr = simulate_trial(cohort[s], task, speed, n_win * (WARM_S + LOSS_S), RATE_HZ,
                                seed=int(rng.integers(2 ** 31)), faults=Faults(dropout_windows=drops))
            X = model.feature_map.from_trial(tr, tr.body_mass_kg)
            fi = filter_inputs(tr, fcfg, tr.body_mass_kg, hybrid)
            y = np.column_stack([tr.theta, tr.theta_dot, tr.grf_z_true])
            for w in range(n_win):
                a, b = w * win, (w + 1) * win
                feats.append(X[a:b])
                inputs.append(fi.window(a, b))
                truth.append(y[a:b])
    return Windows(np.stack(feats), FilterInputs.stack(inputs), np.stack(truth), int(WARM_S * RATE_HZ))


class EndToEnd:
    """LSTM + DiffUKF as one differentiable function, and the loss on the filtered state."""

    def __init__(self, model: LSTMModel, hybrid: HybridConfig, fcfg, kl_lambda: float, dropout_weight: float):
        self.model, self.hybrid = model, hybrid
        self.ukf = DiffUKF(fcfg, hybrid)
        norm = model.output_normalization
        self.mu = torch.as_tensor(norm.mean, dtype=torch.float64)
        self.sd = torch.as_tensor(norm.std, dtype=torch.float64)
        self.var_factor = self.sd ** 2 * torch.as_tensor(model.var_scale(VAR_CALIBRATION), dtype=torch.float64)
        self.kl_lambda, self.dropout_weight = kl_lambda, dropout_weight

    def filtered(self, w: Windows):
        """x_hat (N, T, 5), P (N, T, 5, 5) of the hybrid filter on windows ``w``."""
        mean_n, logvar_n, _ = self.model.module(torch.as_tensor(w.features))
        mean = mean_n.double() * self.sd + self.mu
        var = logvar_n.double().clamp(LOGVAR_MIN, LOGVAR_MAX).exp() * self.var_factor
        z, r, m = hybrid_pseudo_measurements(mean[..., 0], var[..., 0], mean[..., 2], var[..., 2], w.inputs,
                                             self.hybrid)
        return self.ukf.run(w.inputs, z, r, m, grad_from=w.warm)

    def loss(self, w: Windows) -> dict:
        """Weighted MSE of the normalized filtered [theta, theta_dot, F_z] after the warm-up, the
        KL term, and their sum."""
        x, P = self.filtered(w)
        k = w.warm
        weight = torch.as_tensor(w.inputs.weight, dtype=torch.float64)[:, None, None]
        scale = torch.stack([self.sd[0].expand_as(weight), self.sd[1].expand_as(weight), self.sd[2] * weight], -1)
        offset = torch.stack([self.mu[0].expand_as(weight), self.mu[1].expand_as(weight), self.mu[2] * weight], -1)
        scale, offset = scale[:, :, 0], offset[:, :, 0]          # (N, 1, 3)
        est = (x[:, k:, :3] - offset) / scale
        true = (torch.as_tensor(w.truth[:, k:]) - offset) / scale
        var = torch.diagonal(P[:, k:, :3, :3], dim1=-2, dim2=-1) / scale ** 2
        drop = torch.as_tensor(w.inputs.grf_missing[:, k:], dtype=torch.float64)
        sw = (1.0 + (self.dropout_weight - 1.0) * drop)[..., None]
        denom = sw.sum() * 3
        mse = (sw * (est - true) ** 2).sum() / denom
        kl = (sw * 0.5 * (var + est ** 2 - 1.0 - torch.log(var))).sum() / denom
        return {'loss': mse + self.kl_lambda * kl, 'mse': mse, 'kl': kl}


def _evaluate(e2e: EndToEnd, w: Windows, batch: int) -> dict:
    """Mean loss parts over all windows of ``w`` (no gradient)."""
    out, n = {}, 0
    with torch.no_grad():
        for a in range(0, len(w), batch):
            part = w.take(np.arange(a, min(a + batch, len(w))))
            terms = e2e.loss(part)
            for key, v in terms.items():
                out[key] = out.get(key, 0.0) + float(v) * len(part)
            n += len(part)
    return {key: v / n for key, v in out.items()}


def train_e2e(base, out, minutes: float = 10.0, seed: int = 0, lr: float = 3e-4, kl_lambda: float = 1e-3,
              dropout_weight: float = 3.0, batch: int = 8, eval_every: int = 10, val_subjects: int = 3,
              train_subjects: int = None, quick: bool = False, threads: int = 1, log=print) -> dict:
    """Fine-tune the LSTM model ``base`` end to end (see module docstring); write ``out``.

    Returns the ``end_to_end`` section of the written sidecar. ``minutes``: wall-clock budget of
    the optimization [min]; ``eval_every``: batches between validations (patience counts these);
    ``train_subjects``: limit the number of training subjects (None = all but the validation ones).
    """
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    model = load_model(base)
    hybrid, fcfg = HybridConfig(), hybrid_filter_config()
    n_train = 13 - val_subjects if train_subjects is None else min(train_subjects, 13 - val_subjects)
    t0 = time.perf_counter()
    train = make_windows(model, range(n_train), seed, hybrid, fcfg, quick)
    val = make_windows(model, range(13 - val_subjects, 13), seed + 1, hybrid, fcfg, quick)
    log(f'data: {len(train)} training windows, {len(val)} validation windows '
        f'({time.perf_counter() - t0:.1f} s)')
    module = model.module
    module.eval()
    e2e = EndToEnd(model, hybrid, fcfg, kl_lambda, dropout_weight)
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    best = _evaluate(e2e, val, batch)
    history = [{'batches': 0, 'val': best}]
    log(f'start: val loss {best["loss"]:.5f} mse {best["mse"]:.5f}')
    best_state, bad, step, stop = copy.deepcopy(module.state_dict()), 0, 0, 'budget'
    t_start, budget = time.perf_counter(), minutes * 60.0
    while time.perf_counter() - t_start < budget:
        order = rng.permutation(len(train))
        running = []
        for a in range(0, len(order) - batch + 1, batch):
            terms = e2e.loss(train.take(order[a:a + batch]))
            opt.zero_grad()
            terms['loss'].backward()
            torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
            opt.step()
            running.append(float(terms['loss'].detach()))
            step += 1
            if step % eval_every == 0:
                v = _evaluate(e2e, val, batch)
                history.append({'batches': step, 'train_loss': float(np.mean(running)), 'val': v})
                running = []
                improved = v['loss'] < best['loss']
                log(f'batch {step}: train {history[-1]["train_loss"]:.5f} val {v["loss"]:.5f} '
                    f'mse {v["mse"]:.5f}{" *" if improved else ""} ({time.perf_counter() - t_start:.0f} s)')
                if improved:
                    best, bad, best_state = v, 0, copy.deepcopy(module.state_dict())
                else:
                    bad += 1
                if bad >= PATIENCE:
                    stop = 'early stopping'
                    break
            if time.perf_counter() - t_start >= budget:
                break
        if stop != 'budget':
            break
    module.load_state_dict(best_state)
    section = {
        'fine_tuned': True,
        'base_model': str(model.path), 'base_training_commit': model.meta['training'].get('git_commit'),
        'hybrid_config': dataclasses.asdict(hybrid), 'filter_config': 'hybrid_filter_config() defaults',
        'loss': {'form': 'weighted MSE(x_hat_t, x_true) + lambda KL(N(x_hat_t, diag P_t) || N(0, 1))',
                 'signals': ['theta', 'theta_dot', 'grf_z'], 'units': 'normalized (LSTM output scales, F_z in BW)',
                 'kl_lambda': kl_lambda, 'dropout_weight': dropout_weight},
        'data': {'cohort': 'make_cohort(13, seed=0)', 'train_subjects': list(range(n_train)),
                 'val_subjects': list(range(13 - val_subjects, 13)), 'rate_hz': RATE_HZ,
                 'window_s': WARM_S + LOSS_S, 'warm_up_s': WARM_S, 'train_windows': len(train),
                 'val_windows': len(val), 'quick': quick},
        'optimizer': f'Adam lr {lr:g}, grad-norm clip 1, batch {batch}', 'seed': seed, 'threads': threads,
        'patience_validations': PATIENCE, 'eval_every_batches': eval_every, 'minutes_budget': minutes,
        'batches_run': step, 'stopped_by': stop, 'best_val': best, 'start_val': history[0]['val'],
        'history': history, 'wall_time_s': round(time.perf_counter() - t0, 1), 'git_commit': git_commit(),
        'torch_version': torch.__version__,
    }
    meta = {k: v for k, v in model.meta.items() if k not in ('format', 'architecture')}
    meta['end_to_end'] = section
    path = save_model(out, module, meta)
    log(f'wrote {path} (best val loss {best["loss"]:.5f}, start {history[0]["val"]["loss"]:.5f})')
    return section


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog='python -m ankle_estimator.training.train_e2e', description=__doc__.split('\n')[0])
    p.add_argument('--base', default=str(default_model_path('IV')), help='trained LSTM model to start from')
    p.add_argument('--out', required=True, help='output model path (.safetensors + .json)')
    p.add_argument('--minutes', type=float, default=10.0, help='optimization wall-clock budget [min]')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--lr', type=float, default=3e-4)
    p.add_argument('--kl-lambda', type=float, default=1e-3)
    p.add_argument('--dropout-weight', type=float, default=3.0, help='loss weight of samples in a dropout')
    p.add_argument('--batch', type=int, default=8)
    p.add_argument('--eval-every', type=int, default=10, help='batches between validations')
    p.add_argument('--train-subjects', type=int, default=None)
    p.add_argument('--threads', type=int, default=1, help='torch threads (1 is fastest for the filter loop)')
    p.add_argument('--quick', action='store_true', help='tiny data set (smoke test)')
    args = p.parse_args(argv)
    if not (args.minutes > 0 and args.lr > 0 and args.batch > 0 and args.eval_every > 0 and args.threads > 0):
        p.error('--minutes, --lr, --batch, --eval-every and --threads must be > 0')
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        train_e2e(args.base, args.out, minutes=args.minutes, seed=args.seed, lr=args.lr, kl_lambda=args.kl_lambda,
                  dropout_weight=args.dropout_weight, batch=args.batch, eval_every=args.eval_every,
                  train_subjects=args.train_subjects, quick=args.quick, threads=args.threads,
                  log=lambda msg: print(msg, flush=True))
    except (ModelError, ValueError, OSError) as e:
        print(f'train_e2e: {e}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())

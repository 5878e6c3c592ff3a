"""The one place where estimators are built by name (node, replay and evaluation use it).

Modules are imported only when their estimator is asked for, so that a filter-only node does not
pay for importing torch.
"""
from dataclasses import fields
from typing import Optional

from ankle_estimator.contract import INPUT_CASES
from ankle_estimator.interface import Estimator

ESTIMATORS = ('hybrid', 'ukf', 'ekf', 'kf', 'lstm')
FILTERS = ('ukf', 'ekf', 'kf')
BACKENDS = ('native', 'python')


def make_estimator(name: str, input_case: str = 'IV', model_path: Optional[str] = None,
                   calibration=None, body_mass_kg: Optional[float] = None,
                   backend: str = 'native', grf_model_path: Optional[str] = None, **config) -> Estimator:
    """A new estimator ``name`` (hybrid | ukf | ekf | kf | lstm).

    ``input_case``: the sensor set (contract.INPUT_CASES: the paper's I-IV, imu_grf, imu_only; the LSTM's inputs); ``model_path``: LSTM model
    file for hybrid and lstm (None = the shipped default of the case); ``grf_model_path``
    (hybrid only): the LSTM of its F_z pseudo-measurement (None = with the shipped model, the
    shipped end-to-end model of the case where there is one, else the ``model_path`` model
    itself); ``calibration``: a
    per-user calibration (hybrid only): a file path or a
    :class:`~ankle_estimator.core.calibration.Calibration` (None = none); ``body_mass_kg``: the user's mass [kg] (None =
    estimate online); ``config``: estimator parameters -- for the filters the fields of
    :class:`~ankle_estimator.core.filters.model.FilterConfig`, for the hybrid those and the fields of
    :class:`~ankle_estimator.core.hybrid.HybridConfig`; the lstm takes none. ``backend``: 'native'
    (default) runs the hybrid's and the ukf's step in C (:mod:`ankle_estimator.core.native`; the ukf
    with ``ukf_backend='filterpy'`` stays Python), 'python' the reference classes; the other
    estimators are Python either way.
    Raises ValueError with a one-line message: unknown name, case or parameter, a bad value, a
    missing or unusable model or calibration file (the message names the file).
    """
    if name not in ESTIMATORS:
        raise ValueError(f'unknown estimator {name!r}; allowed: {", ".join(ESTIMATORS)}')
    if backend not in BACKENDS:
        raise ValueError(f'unknown backend {backend!r}; allowed: {", ".join(BACKENDS)}')
    if input_case not in INPUT_CASES:
        raise ValueError(f'unknown input case {input_case!r}; allowed: {", ".join(INPUT_CASES)}')
    if calibration is not None and name != 'hybrid':
        raise ValueError(f'per-user calibration is made for the hybrid estimator, not for {name}')
    if isinstance(calibration, (str, bytes)) or hasattr(calibration, '__fspath__'):
        from ankle_estimator.core.calibration import Calibration
        calibration = Calibration.load(calibration)
    if grf_model_path is not None and name != 'hybrid':
        raise ValueError(f'grf_model_path is used by the hybrid only, not by {name}')
    if name in FILTERS:
        if model_path is not None:
            raise ValueError(f'model_path is used by hybrid and lstm only, not by {name}')
        if name == 'ukf' and backend == 'native' and config.get('ukf_backend', 'fast') == 'fast':
            from ankle_estimator.core.native import NativeUKFEstimator
            return NativeUKFEstimator(body_mass_kg=body_mass_kg, **config)
        from ankle_estimator.core.filters.estimators import make_estimator as make_filter
        return make_filter(name, body_mass_kg=body_mass_kg, **config)
    if name == 'lstm':
        if config:
            raise ValueError(f'unknown lstm parameter(s): {", ".join(sorted(config))}')
        from ankle_estimator.core.lstm.infer import LSTMEstimator
        return _same_case(LSTMEstimator(model=model_path, case=input_case, body_mass_kg=body_mass_kg),
                          input_case)
    from ankle_estimator.core.hybrid import HybridConfig, HybridEstimator, hybrid_filter_config
    own = {f.name for f in fields(HybridConfig)}
    hybrid = HybridConfig.from_dict({k: v for k, v in config.items() if k in own})
    ukf = hybrid_filter_config(**{k: v for k, v in config.items() if k not in own})
    if grf_model_path is None and model_path is None:
        from ankle_estimator.core.lstm.io import default_grf_model_path
        grf_model_path = default_grf_model_path(input_case)
    if backend == 'native':
        from ankle_estimator.core.native import NativeHybridEstimator
        HybridEstimator = NativeHybridEstimator     # same constructor
    return _same_case(HybridEstimator(model=model_path, case=input_case, body_mass_kg=body_mass_kg,
                                      filter_config=ukf, config=hybrid, calibration=calibration,
                                      grf_model=grf_model_path),
                      input_case)


def _same_case(estimator, input_case: str):
    """``estimator`` if its LSTM model was trained for ``input_case``; else ValueError."""
    model = estimator.model
    if model.case != input_case:
        raise ValueError(f'{model.path}: the model is for input case {model.case}, not input case '
                         f'{input_case} (use a case-{input_case} model or input case {model.case})')
    return estimator

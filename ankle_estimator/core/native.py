"""The native backend of the 'ukf' and 'hybrid' estimators: the whole estimator step in C
(``ankle_estimator.core._native``, sources in ``native/``; measured with bench/bench_native.py:
hybrid ~6-7 us, ukf ~2.3 us per sample, 20x and 40x the Python classes). The Python classes
stay the reference and the test oracle (test/test_native.py: same estimates to 1e-9 and the
same health counters, clean and under every fault kind).

* :class:`NativeUKFEstimator` -- drop-in for
  :class:`~ankle_estimator.core.filters.estimators.UnscentedKalmanFilterEstimator` (same constructor);
* :class:`NativeHybridEstimator` -- drop-in for :class:`~ankle_estimator.core.hybrid.HybridEstimator`.

Besides ``step(m)``, :meth:`_NativeEstimator.step_many` steps a whole sequence of measurements
given as arrays (:func:`measurement_arrays`) in one C call, through the same C step: what the
replay uses where it has every measurement of a span at once.

Both build the Python reference object once and hand the C code everything model-specific
from it: the state size, F(dt), u(dt), Q(dt) (``ProcessModel``, called back for each new dt:
~10 us, so stamps with jitter, a new dt at every step, cost that at every step),
the prior, the bounds, the measurement rows of the registered measurements, the state indices
of the one nonlinear measurement (the GRF moment x[R_COP] * x[GRF_Z]) and of the ankle torque,
the Merwe weights, the body-mass estimator's settings, and for the hybrid the prepared LSTM
weights, the feature normalization and the hybrid's tunables. The C code hard-codes no part of
the model. Per step there is one C call; the health dict is built from the C counters on demand.

Not ported: ``step_with`` / ``register_measurement`` / ``core`` of the filter (the hybrid's own
pseudo-measurements are built in), and ``ukf_backend='filterpy'`` (the factory gives the
Python estimator for it).
"""
import functools
import operator
from typing import Optional

import numpy as np

from ankle_estimator.core import _native
from ankle_estimator.contract import G
from ankle_estimator.core.filters.estimators import UnscentedKalmanFilterEstimator
from ankle_estimator.core.filters.model import (GRF_Z, GYRO_BIAS, MEASUREMENTS, R_COP, THETA, THETA_DOT, FilterConfig,
                                           ankle_torque)
from ankle_estimator.core.filters.ukf import merwe_weights
from ankle_estimator.interface import Estimate, Measurement

#: Names of the C counters, in the order of native.h (enum Count, enum Kind, enum Sensor).
COUNTS = ('steps', 'resets', 'time_backward', 'time_gaps', 'bad_stamps', 'duplicate_stamps',
          'out_of_order', 'bounded')
KINDS = ('rejected', 'stuck', 'gated', 'gate_released', 'nis')
SENSORS = ('gyro', 'acc', 'grf', 'grf_torque', 'theta_prior', 'lstm_theta', 'lstm_grf')
#: The measurement each sensor feeds (FilterEstimator._sensor_measurements, _fuse, the hybrid).
SENSOR_MEASUREMENTS = ('gyro', 'acc_load', 'grf', 'grf_torque', 'theta', 'lstm_theta', 'lstm_grf')
#: What HybridEstimator registers its pseudo-measurements as (the UKF alone never uses them).
PSEUDO_MEASUREMENTS = {'lstm_theta': 'theta', 'lstm_grf': 'grf'}
#: enum Group of native.h.
GROUP_CODES = {'imu': 0, 'emg': 1, 'grf': 2, 'knee': 3}
#: The Measurement fields of step_many's ``values`` columns (``present`` has one more: ``emg``).
BATCH_FIELDS = ('gyro_y', 'acc_z', 'grf_z', 'grf_x', 'grf_torque_y', 'knee')
#: step_many's ``out`` columns: the Estimate's stamp, theta, theta_dot, grf_z, torque, then its
#: covariance row-major.
ESTIMATE_COLUMNS = 5 + 9


def measurement_arrays(measurements, emg_size: int = 4) -> tuple:
    """(stamps (n,), values (n, 6) in :data:`BATCH_FIELDS` order, present (n, 7) bool, emg
    (n, ``emg_size``)) of a sequence of Measurements, for step_many: each value as ``float()``
    of it (as step reads it), absent (0.0, not present) where it is None; an EMG array raveled
    in C order. Raises ValueError for an EMG of another size (step counts it as invalid; the
    arrays cannot hold it), TypeError or ValueError for a stamp that is no number."""
    n = len(measurements)
    table = np.array([_FIELDS_OF(m) for m in measurements], dtype=object).reshape(
        n, 1 + len(BATCH_FIELDS))
    given = table != None       # noqa: E711 -- elementwise: the fields that are not None
    present = np.zeros((n, len(BATCH_FIELDS) + 1), bool)
    present[:, :-1] = given[:, 1:]
    values = np.where(given[:, 1:], table[:, 1:], 0.0).astype(float)
    emg = np.zeros((n, emg_size))
    rows = [(i, m.emg) for i, m in enumerate(measurements) if m.emg is not None]
    if rows:
        index, arrays = zip(*rows)
        index = list(index)
        emg[index] = _emg_rows(arrays, emg_size, index)
        present[index, -1] = True
    return table[:, 0].astype(float), values, present, emg


_FIELDS_OF = operator.attrgetter('stamp', *BATCH_FIELDS)


class MeasurementRows:
    """Measurements as step_many's arrays (``stamps``, ``values``, ``present``, ``emg`` of
    :func:`measurement_arrays`), and each as a Measurement where one is wanted (``rows[k]``):
    the one given (``measurements``), else built from row k, the values step_many reads (a
    replay that matched its samples as arrays builds the few it needs, not one per sample)."""

    def __init__(self, stamps: np.ndarray, values: np.ndarray, present: np.ndarray,
                 emg: np.ndarray, measurements: Optional[list] = None):
        self.stamps, self.values, self.present, self.emg = stamps, values, present, emg
        self._measurements = measurements

    @classmethod
    def of(cls, measurements: list) -> 'MeasurementRows':
        return cls(*measurement_arrays(measurements), measurements=measurements)

    @property
    def arrays(self) -> tuple:
        """(stamps, values, present, emg): step_many's first four arguments."""
        return self.stamps, self.values, self.present, self.emg

    def __len__(self) -> int:
        return len(self.stamps)

    def __getitem__(self, k: int) -> Measurement:
        if self._measurements is not None:
            return self._measurements[k]
        given = self.present[k].tolist()
        fields = {name: value for name, value, has in zip(BATCH_FIELDS, self.values[k].tolist(), given)
                  if has}
        emg = self.emg[k].copy() if given[-1] else None
        return Measurement(stamp=float(self.stamps[k]), emg=emg, **fields)

    def rows(self, start: int, stop: int) -> 'MeasurementRows':
        """Rows ``start`` to ``stop`` (views of the arrays, contiguous as step_many needs)."""
        return MeasurementRows(self.stamps[start:stop], self.values[start:stop],
                               self.present[start:stop], self.emg[start:stop],
                               None if self._measurements is None else self._measurements[start:stop])


def _emg_rows(arrays, emg_size: int, index: list) -> np.ndarray:
    """The EMG values raveled in C order, one row each (at once where they all have one shape)."""
    try:
        stacked = np.array(arrays, dtype=float)
        if stacked.size == len(arrays) * emg_size and stacked.ndim > 1 and \
                stacked[0].size == emg_size:
            return stacked.reshape(len(arrays), emg_size)
    except ValueError:          # of different shapes: each on its own
        pass
    flat = [np.ravel(np.asarray(e, dtype=float)) for e in arrays]
    wrong = next((i for i, e in zip(index, flat) if e.size != emg_size), None)
    if wrong is not None:
        raise ValueError(f'measurement {wrong}: EMG of size {flat[index.index(wrong)].size}, '
                         f'not {emg_size}')
    return np.array(flat)


def estimate_of_row(row: np.ndarray) -> Estimate:
    """The Estimate of one row of step_many's ``out``."""
    return Estimate(*row[:5].tolist(), row[5:].reshape(3, 3).copy())


def _emg_values(emg) -> tuple:
    """The EMG values as features.measurement_groups reads them (any type C cannot read)."""
    return tuple(float(v) for v in np.ravel(emg))


def _check_same(what: str, expected, actual) -> None:
    """ValueError unless the C code's formula (``actual``) gives the reference's values."""
    if not np.allclose(expected, actual, rtol=1e-12, atol=1e-12):
        raise ValueError(f'native backend: {what} is not what the C code computes; use backend="python"')


def _measurement_spec(ukf: UnscentedKalmanFilterEstimator, name: str, rng):
    """A linear measurement's row (as the UKF registers it), or (a, b) for x[a] * x[b]; checked
    against the measurement function on random states."""
    fn = ukf.functions[name] if name in ukf.functions else MEASUREMENTS[PSEUDO_MEASUREMENTS[name]]
    X = rng.normal(size=(4, ukf.n))
    if fn.linear:
        row = fn.jacobian(ukf.model.prior()[0])
        _check_same(f'measurement {name!r}', fn.h(X), X @ row)
        return row
    _check_same(f'measurement {name!r}', fn.h(X), X[:, R_COP] * X[:, GRF_Z])
    return (R_COP, GRF_Z)


def _filter_spec(ukf: UnscentedKalmanFilterEstimator) -> dict:
    """Everything the C filter takes from the Python UKF estimator ``ukf``."""
    cfg, model, mass = ukf.cfg, ukf.model, ukf.mass
    x0, P0 = model.prior()
    n = x0.size
    rng = np.random.default_rng(0)
    torque_row = np.zeros(n)
    torque_row[THETA_DOT], torque_row[THETA] = cfg.ankle_damping_nms, cfg.ankle_stiffness_nm
    x = rng.normal(size=n)
    _check_same('the ankle torque', ankle_torque(x, cfg), torque_row @ x - x[R_COP] * x[GRF_Z])
    Wm, Wc, c = merwe_weights(n, cfg.alpha, cfg.beta, cfg.kappa)

    def process(dt: float):
        """(F, u, Q) of ProcessModel at exactly dt, bypassing its cache (the C code mirrors
        that cache's key, ProcessModel._for_dt, and keeps the matrices per dt)."""
        return (*model._transition(dt), model._noise(dt))

    return {
        'n': n, 'x0': x0, 'P0': P0, 'lo': ukf._lo, 'hi': ukf._hi,
        'Wm': Wm, 'Wc': Wc, 'c': c, 'process': process,
        'grf': GRF_Z, 'gyro_bias': GYRO_BIAS, 'theta_dot': THETA_DOT, 'out': (0, 1, 2),     # Estimate: x[0], x[1], x[2] as _estimate
        'torque_row': torque_row, 'torque_a': R_COP, 'torque_b': GRF_Z,
        'measurements': tuple(_measurement_spec(ukf, name, rng) for name in SENSOR_MEASUREMENTS),
        'valid_lo': np.array([-cfg.gyro_abs_max, -cfg.acc_abs_max, cfg.grf_valid_n[0], -cfg.grf_torque_abs_max]),
        'valid_hi': np.array([cfg.gyro_abs_max, cfg.acc_abs_max, cfg.grf_valid_n[1], cfg.grf_torque_abs_max]),
        'var_gyro': cfg.gyro_std ** 2, 'var_grf': cfg.grf_std ** 2, 'var_torque': cfg.grf_torque_std ** 2,
        'load_share': cfg.load_share, 'load_share_std': cfg.load_share_std, 'acc_std': cfg.acc_std,
        'acc_bound_sigmas': cfg.acc_bound_sigmas, 'theta_prior_density': cfg.theta_prior_density,
        'theta_eq': cfg.theta_eq_rad, 'gate': ukf.gate, 'gate_max_consecutive': cfg.gate_max_consecutive,
        'stuck_repeats': cfg.stuck_repeats, 'max_backstep_s': cfg.max_backstep_s, 'max_gap_s': cfg.max_gap_s,
        'q_adapt_time_s': cfg.q_theta_dot_adapt_time_s, 'q_adapt_max': cfg.q_theta_dot_adapt_max,
        'mass_fixed_kg': mass.fixed, 'mass_prior_kg': mass.prior_kg, 'mass_window': mass.window,
        'mass_min_samples': mass.min_samples, 'mass_every': mass.every, 'mass_stride_s': mass.stride_s,
        'mass_min_acc': mass.MIN_ACC, 'mass_min_force_n': mass.MIN_FORCE_N,
        'mass_swing_share': mass.SWING_SHARE, 'mass_above_share': mass.ABOVE_SHARE,
        'mass_cluster_min': mass.cluster_min, 'mass_search_every': mass.search_every, 'mass_g': G,
    }


def _lstm_spec(lstm) -> dict:
    """Everything the C code takes from a Python LSTMEstimator ``lstm``."""
    from ankle_estimator.contract import EMG_MUSCLES
    from ankle_estimator.core.lstm import infer
    from ankle_estimator.core.lstm.features import CLIP_STD, GROUP_SIGNALS
    predictor = lstm.predictor
    net, fmap = predictor.net, predictor.feature_map
    return {
        'layers': net.layers, 'hidden': net.H, 'n_in': net.n_in, 'W': tuple(net.W), 'head': net.head_W,
        'n_out': predictor.n_out, 'out_theta': infer.OUTPUTS.index('theta'),
        'out_grf': infer.OUTPUTS.index('grf_z_bw'), 'mu': predictor._mu, 'sd': predictor._sd,
        'var_factor': predictor._var_factor, 'logvar_min': infer.LOGVAR_MIN, 'logvar_max': infer.LOGVAR_MAX,
        'rate_hz': predictor.rate_hz, 'max_gap_s': infer.MAX_GAP_S,
        'n_groups': len(fmap.groups), 'groups': tuple(GROUP_CODES[g] for g in fmap.groups),
        'group_sizes': tuple(len(GROUP_SIGNALS[g]) for g in fmap.groups), 'emg_size': len(EMG_MUSCLES),
        'feature_mean': fmap.normalization.mean, 'feature_inv_std': fmap._inv_std, 'clip': CLIP_STD, 'g': G,
    }


def _hybrid_spec(hybrid) -> dict:
    """Everything the C hybrid takes from the Python HybridEstimator ``hybrid`` beyond its UKF:
    its LSTM's spec, the hybrid's tunables, and the spec of the F_z LSTM (``grf_lstm``, None if
    the angle's LSTM serves both)."""
    from ankle_estimator.core.hybrid import DT_RANGE_S, GRF_FIT_MEAN_BW, NOMINAL_DT_S, THETA_ERROR
    cfg, cal = hybrid.cfg, hybrid.calibration
    return {
        **_lstm_spec(hybrid.lstm),
        'grf_lstm': None if hybrid.grf_lstm is None else _lstm_spec(hybrid.grf_lstm),
        'theta_corr_time_s': cfg.theta_corr_time_s, 'grf_corr_time_s': cfg.grf_corr_time_s,
        'theta_r_scale': cfg.theta_r_scale, 'grf_r_scale': cfg.grf_r_scale,
        'theta_offset_rad': cfg.theta_offset_rad, 'min_variance_theta': cfg.min_variance_theta,
        'min_variance_grf_bw': cfg.min_variance_grf_bw, 'q_dropout': hybrid._q_dropout,
        'theta_error': THETA_ERROR,
        'nominal_dt': NOMINAL_DT_S, 'dt_min': DT_RANGE_S[0], 'dt_max': DT_RANGE_S[1],
        'adaptation': bool(cfg.noise_adaptation), 'theta_check_time_s': cfg.theta_check_time_s,
        'theta_check_window_s': cfg.theta_check_window_s, 'theta_check_start_s': cfg.theta_check_start_s,
        'theta_r_scale_max': cfg.theta_r_scale_max,
        'theta_error_var': cfg.theta_error_std_rad ** 2, 'theta_error_time_s': cfg.theta_error_time_s,
        'grf_fit_window_s': cfg.grf_fit_window_s, 'grf_fit_prior_s': cfg.grf_fit_prior_s,
        'grf_fit_mean_bw': GRF_FIT_MEAN_BW,
        'grf_check_window_s': cfg.grf_check_window_s, 'grf_check_min_s': cfg.grf_check_min_s,
        'memory': None if hybrid.memory is None else _memory_spec(hybrid.memory),
        'grf_check_lstm': None if hybrid.grf_check_lstm is None else _lstm_spec(hybrid.grf_check_lstm),
        'calibration': None if cal is None else (hybrid._cal_scales[False], hybrid._cal_scales[True],
                                                 cfg.calibration_drift_std_rad ** 2),
    }


def _memory_spec(memory) -> dict:
    """The sizes (in bins, as the Python StrideMemory computed them) and numbers of a stride memory."""
    return {'memory_bin_s': memory.bin_s, 'memory_match_ratio': memory.match_ratio,
            'memory_check_window_s': memory.check.window_s, 'memory_check_min_s': memory.check_min_s,
            'memory_window': memory.window, 'memory_lags': memory.lags,
            'memory_min_lag': memory.min_lag, 'memory_size': memory.size}


def _contiguous(spec: dict) -> dict:
    """``spec`` with every array, also inside tuples and dicts, as contiguous float64 (what C reads)."""
    def fix(value):
        if isinstance(value, np.ndarray):
            return np.ascontiguousarray(value, dtype=np.float64)
        if isinstance(value, dict):
            return _contiguous(value)
        return tuple(map(fix, value)) if isinstance(value, tuple) else value
    return {key: fix(value) for key, value in spec.items()}


class _NativeEstimator:
    """What both native estimators share: the C object ``_core`` behind the Estimator protocol."""

    def _build(self, filter_spec: dict, hybrid_spec: Optional[dict]) -> None:
        self._n = filter_spec['n']
        self._core = _native.Estimator(_contiguous(filter_spec), None if hybrid_spec is None else
                                       _contiguous(hybrid_spec), Estimate,
                                       functools.partial(np.empty, (3, 3)), _emg_values)

    def step(self, m: Measurement) -> Estimate:
        """Fuse what arrived at ``m.stamp`` and return the estimate for that stamp (a new Estimate)."""
        return self._core.step(m)

    def step_many(self, stamps: np.ndarray, values: np.ndarray, present: np.ndarray, emg: np.ndarray,
                  out: np.ndarray, start: int = 0) -> tuple:
        """:meth:`step` on rows ``start``, ``start + 1``, ... of the arrays of
        :func:`measurement_arrays` (contiguous: float64, ``present`` bool), each estimate
        written to its row of ``out`` (float64, (n, :data:`ESTIMATE_COLUMNS`)), in one C call.
        Returns ``(stop, error)``: ``stop`` the index after the last row written. It stops early
        after a row whose estimate may not be finite (a field not finite, or a covariance
        entry beyond 1e300: the caller decides with interface.estimate_is_finite), and at a
        row whose step raises (``error``: that exception, the row not written; else None)."""
        return self._core.step_many(stamps, values, present, emg, out, start)

    def reset(self) -> None:
        """Forget everything (state, body mass, counters); the next step starts from the prior."""
        self._core.reset()

    @property
    def body_mass_kg(self) -> float:
        """The body mass [kg] in use (given, or the online estimate)."""
        return self._core.mass()[0]

    @property
    def body_mass_source(self) -> str:
        """'config', 'estimated' or 'prior' (see ankle_estimator.core.body_mass.BodyMassEstimator)."""
        return self._core.mass()[1]

    @property
    def health(self) -> dict:
        """The reference's health dict (FilterEstimator.health), same keys in the same order."""
        counts, repairs, last_nis, q_scale, entries = self._core.counters()
        out = dict(zip(COUNTS, counts))
        out['covariance_repairs'] = repairs
        per_sensor = {kind: {} for kind in KINDS}
        for _, kind, sensor, value in sorted(entries):      # in the order the entries were made
            per_sensor[KINDS[kind]][SENSORS[sensor]] = value
        out.update(per_sensor)
        out['last_nis'] = last_nis
        out['body_mass_kg'], out['body_mass_source'] = self._core.mass()
        out['q_theta_dot_scale'] = q_scale
        return out

    @property
    def state(self):
        """(x, P) of the full state (model.STATE_NAMES), copies."""
        x, P = self._core.state()
        return np.array(x), np.array(P).reshape(self._n, self._n)


class NativeUKFEstimator(_NativeEstimator):
    """'ukf' in C: :class:`~ankle_estimator.core.filters.estimators.UnscentedKalmanFilterEstimator`'s
    step (FastUKF core), same constructor (a FilterConfig or keyword overrides)."""
    name = 'ukf'

    def __init__(self, config: Optional[FilterConfig] = None, **overrides):
        reference = UnscentedKalmanFilterEstimator(config, **overrides)
        self.cfg = reference.cfg
        self.gate = reference.gate
        self._build(_filter_spec(reference), None)


class NativeHybridEstimator(_NativeEstimator):
    """'hybrid' in C: :class:`~ankle_estimator.core.hybrid.HybridEstimator`'s step, same constructor.

    ``cfg`` (HybridConfig), ``filter_config``, ``calibration`` and ``model`` (the LSTMModel)
    are those of the reference it was built from."""
    name = 'hybrid'

    def __init__(self, model=None, case: str = 'IV', body_mass_kg: Optional[float] = None,
                 filter_config: Optional[FilterConfig] = None, config=None, calibration=None,
                 grf_model=None):
        from ankle_estimator.core.hybrid import HybridEstimator
        reference = HybridEstimator(model, case, body_mass_kg, filter_config, config, calibration, grf_model)
        self.cfg, self.filter_config = reference.cfg, reference.ukf.cfg
        self.calibration = reference.calibration
        self.model = reference.model
        self._build(_filter_spec(reference.ukf), _hybrid_spec(reference))

    @property
    def adaptation(self) -> dict:
        """The noise adaptation's state now, as HybridEstimator.adaptation."""
        return dict(zip(('theta_check', 'theta_r_scale', 'grf_gain', 'grf_memory_weight'),
                        self._core.adaptation()))

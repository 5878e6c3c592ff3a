"""The model-based estimators behind the :class:`~ankle_estimator.interface.Estimator` protocol:
``'kf'``, ``'ekf'`` and ``'ukf'`` (see model.py for the model, docs/estimators_filters.md for
the reasoning and the measured accuracy).

Each step: validate the stamp and derive dt from it (no fixed rate assumed), predict, turn the
:class:`Measurement` into named scalar measurements (rejecting non-finite, absurd and stuck
values), gate each by its NIS, fuse, then enforce consistency (physical bounds, symmetric
positive definite covariance). Defined behaviour for bad input, all counted in :attr:`health`:

* non-finite stamp: the sample is ignored, the last estimate returned again;
* dt < -``max_backstep_s`` (a looped bag, a restarted clock) or dt > ``max_gap_s``: re-initialize
  from the prior at the new stamp, keeping what is known about the sensors (gyro bias, body mass);
* -``max_backstep_s`` <= dt < 0 (out of order by stamp jitter): fused without prediction, the
  filter's clock stays at the latest stamp;
* dt == 0 (duplicated stamp): no prediction, the measurements are fused at the same time;
* a value that is NaN/Inf or beyond the sensor's range: rejected (``rejected[sensor]``);
* ``stuck_repeats`` bit-identical values in a row: rejected as stuck (``stuck[sensor]``),
  except exact zeros of the load channels (:data:`ZERO_WHEN_UNLOADED`: a force sensor
  whose driver clamps or dead-bands reads 0.0 through every swing, an accelerometer
  derived from force plates 0.0 through a running flight);
* NIS above the chi^2(1) gate: left out (``gated[sensor]``), unless the sensor was gated
  ``gate_max_consecutive`` times in a row, when it is accepted again so that a filter that went
  wrong re-acquires (``gate_released[sensor]``);
* any numerical failure (non-finite state or covariance, failed factorization): re-initialize
  from the prior (``resets``); the returned estimate is never NaN.

:meth:`FilterEstimator.step_with` takes extra named pseudo-measurements with their own
variances and a Q_t scale per step; that is how the hybrid LSTM-UKF builds on the UKF.
"""
import math
from statistics import NormalDist
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ankle_estimator.core.body_mass import BodyMassEstimator
from ankle_estimator.interface import Estimate, Measurement

from .ekf import ExtendedKalmanFilter
from .kf import KalmanFilter
from .model import (GRF_Z, GYRO_BIAS, MEASUREMENTS, POPULATION_MASS_KG, THETA_DOT, FilterConfig,
                    MarkovState, MeasurementFunction, ProcessModel, ankle_torque, widen)
from .ukf import NumericalFailure, QScale, make_ukf, scale_state

#: Sensors whose exact 0.0 is a normal reading when unloaded, never a stuck value.
ZERO_WHEN_UNLOADED = frozenset({'grf', 'grf_torque', 'acc'})


def chi2_quantile_1dof(p: float) -> float:
    """The p-quantile of chi^2 with 1 degree of freedom: (Phi^-1((1 + p) / 2))^2 (equal to
    scipy.stats.chi2.ppf(p, 1) to ~1e-14 relative, without importing scipy.stats)."""
    return NormalDist().inv_cdf(0.5 * (1.0 + p)) ** 2


def in_range(value, lo: float, hi: float) -> Optional[float]:
    """``float(value)`` if it is a finite number in [lo, hi], else None (None for None): the range
    check of a sensor value the filters take (without their rejected and stuck counters)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) and lo <= value <= hi else None


class FilterEstimator:
    """Shared machinery of the KF, EKF and UKF estimators (see module docstring).

    ``config``: a :class:`FilterConfig` (or keyword overrides of its defaults); ``extra_states``:
    :class:`~ankle_estimator.core.filters.model.MarkovState` s appended to the model's state (the
    hybrid's LSTM angle error), ``n`` states in all.
    """
    name = 'filter'

    def __init__(self, config: Optional[FilterConfig] = None, extra_states: Sequence[MarkovState] = (),
                 **overrides):
        if config is None:
            config = FilterConfig.from_dict(overrides)
        elif overrides:
            raise ValueError('give either a FilterConfig or keyword overrides, not both')
        config.validate()
        self.cfg = config
        self.model = ProcessModel(config, extra_states)
        self.n = self.model.n
        self.functions: Dict[str, MeasurementFunction] = {k: widen(fn, self.n) for k, fn in MEASUREMENTS.items()}
        p = config.gate_probability
        self.gate = chi2_quantile_1dof(p) if p < 1.0 else np.inf
        prior_mass = POPULATION_MASS_KG if config.prior_body_mass_kg is None else config.prior_body_mass_kg
        self.mass = BodyMassEstimator(config.body_mass_kg, prior_mass)
        self._lo, self._hi = self.model.bounds()
        self.core = None
        self.reset()

    # --- core construction (per filter type) -------------------------------------------------
    def _make_core(self, x0: np.ndarray, P0: np.ndarray):
        raise NotImplementedError

    def _register(self, name: str, fn: MeasurementFunction) -> None:
        raise NotImplementedError

    def register_measurement(self, name: str, fn: MeasurementFunction) -> None:
        """Add a named (pseudo-)measurement of the ``n`` states for :meth:`step_with` (kept
        across re-inits)."""
        self.functions[name] = fn
        self._register(name, fn)

    def _init_core(self, keep_sensor_state: bool) -> None:
        x0, P0 = self.model.prior()
        if keep_sensor_state and self.core is not None and np.isfinite(self.core.x[GYRO_BIAS]) \
                and np.isfinite(self.core.P[GYRO_BIAS, GYRO_BIAS]):
            x0[GYRO_BIAS], P0[GYRO_BIAS, GYRO_BIAS] = self.core.x[GYRO_BIAS], self.core.P[GYRO_BIAS, GYRO_BIAS]
        if self.core is not None:
            self._repairs_done += self.core.repairs
        self.core = self._make_core(x0, P0)
        for name, fn in self.functions.items():
            self._register(name, fn)

    # --- protocol ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (state, body mass, counters); the next step starts from the prior."""
        self.mass.reset()
        self.health_counts = {'steps': 0, 'resets': 0, 'time_backward': 0, 'time_gaps': 0,
                              'bad_stamps': 0, 'duplicate_stamps': 0, 'out_of_order': 0, 'bounded': 0}
        self._repairs_done = 0
        self.per_sensor = {key: {} for key in ('rejected', 'stuck', 'gated', 'gate_released', 'nis')}
        self.last_nis = 0.0
        self._run: Dict[str, Tuple[float, int]] = {}      # sensor -> (last value, repeats)
        self._gated_in_row: Dict[str, int] = {}
        self.q_theta_dot_scale = 1.0     # the adapted scale of q_theta_dot (see _adapt_q)
        self._gyro_nis: Optional[float] = None
        self._t: Optional[float] = None
        self._last: Optional[Estimate] = None
        self.core = None
        self._init_core(keep_sensor_state=False)

    def step(self, m: Measurement) -> Estimate:
        """Fuse what arrived at ``m.stamp`` and return the estimate for that stamp."""
        return self.step_with(m)

    def step_with(self, m: Measurement, extra: Optional[Dict[str, Tuple[float, float]]] = None,
                  q_scale: QScale = 1.0, variances: Optional[Dict[str, float]] = None) -> Estimate:
        """:meth:`step` plus, for this step only: pseudo-measurements ``extra = {name: (value,
        variance)}`` (names registered with :meth:`register_measurement`; give them their own
        names, e.g. 'lstm_grf' with ``MEASUREMENTS['grf']``, so that gating and counters stay
        per source), Q_t = ``q_scale`` * Q (scalar or per state, see ukf.scaled_noise), and
        ``variances = {sensor: R_t}`` replacing the configured variance of a sensor ('gyro',
        'acc', 'grf', 'grf_torque'; for the KF's converted lever arm, of r_cop)."""
        self.health_counts['steps'] += 1
        stamp = m.stamp
        if not (isinstance(stamp, (int, float)) and math.isfinite(stamp)):
            self.health_counts['bad_stamps'] += 1
            return self._last if self._last is not None else self._estimate(0.0)
        stamp = float(stamp)
        try:
            dt = self._advance(stamp, self._adapted(q_scale))
            self._gyro_nis = None
            grf_valid, acc = self._fuse(m, extra, dt, variances)
            self._adapt_q(dt)
            self._enforce_consistency(grf_valid, acc)
        except (NumericalFailure, np.linalg.LinAlgError, FloatingPointError):
            self.health_counts['resets'] += 1
            self._init_core(keep_sensor_state=False)
        self._last = self._estimate(stamp)
        return self._last

    # --- the step's parts --------------------------------------------------------------------
    def _advance(self, stamp: float, q_scale: QScale) -> float:
        """Predict to ``stamp``, or re-initialize on a backward jump or a large gap; the dt
        predicted over (0 if none)."""
        if not (math.isfinite(self.core.x.sum()) and math.isfinite(self.core.P.sum())):
            raise NumericalFailure('state or covariance is not finite')
        dt_done = 0.0
        if self._t is not None:
            dt = stamp - self._t
            if dt < -self.cfg.max_backstep_s or dt > self.cfg.max_gap_s:
                self.health_counts['time_backward' if dt < 0.0 else 'time_gaps'] += 1
                self._init_core(keep_sensor_state=True)
            elif dt < 0.0:          # slightly out of order (jitter): fuse now, keep the clock
                self.health_counts['out_of_order'] += 1
                return 0.0
            elif dt == 0.0:
                self.health_counts['duplicate_stamps'] += 1
            else:
                self.core.predict(dt, q_scale)
                dt_done = dt
        self._t = stamp
        return dt_done

    def _adapted(self, q_scale: QScale) -> QScale:
        """``q_scale`` with the adapted scale of q_theta_dot applied to THETA_DOT."""
        return scale_state(q_scale, self.n, THETA_DOT, self.q_theta_dot_scale)

    def _adapt_q(self, dt: float) -> None:
        """Covariance matching of the gyro: ``log s += dt/T (nis - 1)`` with the gyro's NIS of
        this step (nis clipped at 50; T = q_theta_dot_adapt_time_s), s in [1,
        q_theta_dot_adapt_max]. An ankle that accelerates harder than q_theta_dot allows (a
        running foot strike) makes the gyro's innovations larger than predicted: Q of theta_dot
        grows within a few samples, so the gyro is followed instead of gated; where the model
        fits (NIS about 1), s stays at 1."""
        cfg = self.cfg
        if self._gyro_nis is None or dt <= 0.0 or cfg.q_theta_dot_adapt_max == 1.0:
            return
        step = dt / cfg.q_theta_dot_adapt_time_s * (min(self._gyro_nis, 50.0) - 1.0)
        s = self.q_theta_dot_scale * math.exp(step)
        self.q_theta_dot_scale = min(max(s, 1.0), cfg.q_theta_dot_adapt_max)

    def _valid(self, sensor: str, value, lo: float, hi: float) -> Optional[float]:
        """The value if usable; None if absent, counted as rejected or stuck otherwise."""
        if value is None:
            return None
        value = in_range(value, lo, hi)
        if value is None:
            self._bump('rejected', sensor)
            return None
        last, repeats = self._run.get(sensor, (None, 0))
        unloaded = value == 0.0 and sensor in ZERO_WHEN_UNLOADED
        repeats = repeats + 1 if value == last and not unloaded else 1
        self._run[sensor] = (value, repeats)
        if repeats >= self.cfg.stuck_repeats:
            self._bump('stuck', sensor)
            return None
        return value

    def _sensor_measurements(self, m: Measurement, add) -> Tuple[bool, Optional[float]]:
        """Pass the usable sensor values to ``add(sensor, measurement name, z, variance)``;
        returns (force sensor valid, valid acc_z or None)."""
        cfg = self.cfg
        gyro = self._valid('gyro', m.gyro_y, -cfg.gyro_abs_max, cfg.gyro_abs_max)
        acc = self._valid('acc', m.acc_z, -cfg.acc_abs_max, cfg.acc_abs_max)
        grf = self._valid('grf', m.grf_z, cfg.grf_valid_n[0], cfg.grf_valid_n[1])
        torque = self._valid('grf_torque', m.grf_torque_y, -cfg.grf_torque_abs_max, cfg.grf_torque_abs_max)
        if gyro is not None:
            add('gyro', 'gyro', gyro, cfg.gyro_std ** 2)
        if grf is not None:
            add('grf', 'grf', grf, cfg.grf_std ** 2)
        if torque is not None:
            self._add_torque(add, torque, grf)
        if acc is not None:
            if grf is not None:
                self.mass.add(grf, acc, m.stamp)
            mass, s = self.mass.value, cfg.load_share
            var = (cfg.load_share_std * mass * max(acc, 0.0)) ** 2 + (s * mass * cfg.acc_std) ** 2
            add('acc', 'acc_load', s * mass * acc, var)
        return grf is not None, acc

    def _add_torque(self, add, torque: float, grf: Optional[float]) -> None:
        """EKF/UKF: torque.y = r_cop*F_z directly."""
        add('grf_torque', 'grf_torque', torque, self.cfg.grf_torque_std ** 2)

    def _fuse(self, m: Measurement, extra: Optional[Dict[str, Tuple[float, float]]], dt: float,
              variances: Optional[Dict[str, float]]) -> Tuple[bool, Optional[float]]:
        """Fuse the step's measurements: the linear ones jointly, then the nonlinear ones."""
        batches = ([], [])          # per batch: (sensor, measurement name, z, variance)
        override = variances or {}
        for sensor, var in override.items():
            if not (isinstance(var, (int, float)) and math.isfinite(var) and var > 0):
                raise ValueError(f'variance for {sensor!r} must be a finite number > 0, got {var!r}')

        def add(sensor, name, z, var):
            batches[0 if self.functions[name].linear else 1].append((sensor, name, z, override.get(sensor, var)))

        grf_valid, acc = self._sensor_measurements(m, add)
        if dt > 0.0 and math.isfinite(self.cfg.theta_prior_density):
            add('theta_prior', 'theta', self.cfg.theta_eq_rad, self.cfg.theta_prior_density / dt)
        for name, (value, variance) in (extra or {}).items():
            if name not in self.functions:
                raise ValueError(f'unknown pseudo-measurement {name!r}: register it first')
            if math.isfinite(value) and math.isfinite(variance) and variance > 0:
                add(name, name, float(value), float(variance))
            else:
                self._bump('rejected', name)
        self.last_nis = 0.0
        for batch in batches:
            if batch:
                self.last_nis += self._update(batch)
        return grf_valid, acc

    def _update(self, items: List[Tuple[str, str, float, float]]) -> float:
        """Gated joint update with ``items``; bookkeeping per sensor; the joint NIS."""
        sensors, names, z, r = zip(*items)
        in_row = self._gated_in_row
        released = [s == 'theta_prior' or in_row.get(s, 0) >= self.cfg.gate_max_consecutive for s in sensors]
        gate = np.where(released, np.inf, self.gate) if any(released) else np.full(len(items), self.gate)
        ok, nis, joint = self.core.update(names, np.array(z), np.array(r), gate)
        last_nis = self.per_sensor['nis']
        for sensor, accepted, value, was_released in zip(sensors, ok.tolist(), nis.tolist(), released):
            last_nis[sensor] = value
            if sensor == 'gyro':
                self._gyro_nis = value
            if not accepted:
                self._bump('gated', sensor)
                in_row[sensor] = in_row.get(sensor, 0) + 1
            else:
                if was_released and sensor != 'theta_prior':
                    self._bump('gate_released', sensor)
                in_row[sensor] = 0
        return joint

    def _enforce_consistency(self, grf_valid: bool, acc: Optional[float]) -> None:
        """Physical bounds on x (plus F_z <= m*acc_z while the force sensor is missing) and an
        SPD covariance; raises NumericalFailure when that is not possible."""
        x = self.core.x
        if not math.isfinite(x.sum()):
            raise NumericalFailure('state is not finite')
        hi = self._hi
        if not grf_valid and acc is not None and self.mass.source != 'prior':
            hi = hi.copy()
            hi[GRF_Z] = min(hi[GRF_Z], max(0.0, self.mass.value * (acc + self.cfg.acc_bound_sigmas * self.cfg.acc_std)))
        clipped = np.minimum(np.maximum(x, self._lo), hi)
        if (clipped != x).any():
            self.health_counts['bounded'] += 1
            self.core.x = clipped
        self.core.ensure_spd()

    def _estimate(self, stamp: float) -> Estimate:
        x = self.core.x
        B = self.core.P[:3, :3]
        return Estimate(stamp=stamp, theta=float(x[0]), theta_dot=float(x[1]), grf_z=float(x[2]),
                        torque=ankle_torque(x, self.cfg), covariance=0.5 * (B + B.T))

    def _bump(self, key: str, sensor: str) -> None:
        counts = self.per_sensor[key]
        counts[sensor] = counts.get(sensor, 0) + 1

    # --- diagnostics -------------------------------------------------------------------------
    @property
    def health(self) -> dict:
        """Counters and diagnostics (a copy): resets, time faults, per-sensor rejected / stuck /
        gated / gate_released counts, last NIS per sensor and joint, the body mass in use."""
        out = dict(self.health_counts)
        out['covariance_repairs'] = self._repairs_done + self.core.repairs
        out.update({key: dict(value) for key, value in self.per_sensor.items()})
        out['last_nis'] = self.last_nis
        out['body_mass_kg'] = self.mass.value
        out['body_mass_source'] = self.mass.source
        out['q_theta_dot_scale'] = self.q_theta_dot_scale
        return out

    @property
    def state(self) -> Tuple[np.ndarray, np.ndarray]:
        """(x, P) of the full state (model.STATE_NAMES, then the extra states), copies."""
        return self.core.x.copy(), self.core.P.copy()


class KalmanFilterEstimator(FilterEstimator):
    """'kf': the linear model, with the GRF moment converted to ``r_cop = torque.y / grf_z``
    (a linear measurement; only above ``r_cop_min_load_n``, variance by error propagation)."""
    name = 'kf'

    def _make_core(self, x0, P0):
        return KalmanFilter(self.model.transition, self.model.noise, x0, P0)

    def _register(self, name, fn):
        """Linear measurements as they are; a nonlinear one is linearized once, at the prior."""
        self.core.register(name, fn.jacobian(self.model.prior()[0]))

    def _add_torque(self, add, torque, grf):
        cfg = self.cfg
        if grf is not None and grf >= cfg.r_cop_min_load_n:
            r = torque / grf
            add('grf_torque', 'r_cop', r, (cfg.grf_torque_std / grf) ** 2 + (r * cfg.grf_std / grf) ** 2)


class ExtendedKalmanFilterEstimator(FilterEstimator):
    """'ekf': process and measurements linearized at the estimate with analytic Jacobians."""
    name = 'ekf'

    def _make_core(self, x0, P0):
        return ExtendedKalmanFilter(self.model.f, self.model.jacobian, self.model.noise, x0, P0)

    def _register(self, name, fn):
        self.core.register(name, fn)


class UnscentedKalmanFilterEstimator(FilterEstimator):
    """'ukf': sigma points (alpha, beta, kappa from the config); backend 'fast' (numpy FastUKF,
    default) or 'filterpy' (UnscentedKalmanFilter + MerweScaledSigmaPoints)."""
    name = 'ukf'

    def _make_core(self, x0, P0):
        cfg = self.cfg
        return make_ukf(cfg.ukf_backend, self.n, self.model.f, self.model.noise, x0, P0,
                        cfg.alpha, cfg.beta, cfg.kappa, transition=self.model.transition)

    def _register(self, name, fn):
        self.core.register(name, fn.h, fn.jacobian(self.model.prior()[0]) if fn.linear else None)


ESTIMATORS = {cls.name: cls for cls in (KalmanFilterEstimator, ExtendedKalmanFilterEstimator,
                                        UnscentedKalmanFilterEstimator)}


def make_estimator(name: str, config: Optional[FilterConfig] = None, **overrides) -> FilterEstimator:
    """The estimator called ``name`` ('kf', 'ekf', 'ukf')."""
    if name not in ESTIMATORS:
        raise ValueError(f"unknown filter {name!r} (choose from {', '.join(ESTIMATORS)})")
    return ESTIMATORS[name](config, **overrides)


def measurements_from_trial(trial) -> List[Measurement]:
    """One :class:`Measurement` per sample of ``trial`` (an ankle_sim Trial) on which any sensor
    topic was published, holding only the topics published there (``*_published`` masks)."""
    out = []
    for i in range(trial.n):
        imu, grf = bool(trial.imu_published[i]), bool(trial.grf_published[i])
        knee, emg = bool(trial.knee_published[i]), bool(trial.emg_published[i])
        if not (imu or grf or knee or emg):
            continue
        out.append(Measurement(
            stamp=float(trial.stamp[i]),
            gyro_y=float(trial.gyro_y[i]) if imu else None,
            acc_z=float(trial.acc_z[i]) if imu else None,
            grf_z=float(trial.grf_z[i]) if grf else None,
            grf_x=float(trial.grf_x[i]) if grf else None,
            grf_torque_y=float(trial.grf_torque_y[i]) if grf else None,
            knee=float(trial.knee[i]) if knee else None,
            emg=np.array(trial.emg[i], dtype=float) if emg else None))
    return out


def run_estimator(estimator, measurements: List[Measurement]) -> Dict[str, np.ndarray]:
    """Step ``estimator`` (after a reset) through ``measurements``; arrays of the estimates:
    stamp, theta, theta_dot, grf_z, torque and the standard deviations std_theta, std_theta_dot,
    std_grf_z."""
    estimator.reset()
    rows = [estimator.step(m) for m in measurements]
    out = {key: np.array([getattr(e, key) for e in rows]) for key in
           ('stamp', 'theta', 'theta_dot', 'grf_z', 'torque')}
    std = np.sqrt(np.array([np.diag(e.covariance) for e in rows]).reshape(-1, 3))
    out.update(std_theta=std[:, 0], std_theta_dot=std[:, 1], std_grf_z=std[:, 2])
    return out

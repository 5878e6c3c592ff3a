"""The hybrid LSTM-UKF (the paper's Algorithm 1): a UKF over the ankle state whose measurements
are augmented, at every step, by an LSTM.

Per IMU sample ``t``:

1. **LSTM step** (causal, state carried from the previous sample): the LSTM of the chosen input
   case maps the sensors that arrived to a Gaussian per output: ``theta ~ N(mu_theta,
   s2_theta)``, ``F_z/(m g) ~ N(mu_F, s2_F)``.
2. **Measurement augmentation** (Algorithm 1 line A): the UKF fuses the real sensors (gyro,
   force sensor, GRF moment, accelerometer load bound) as the model-based UKF does, plus
   pseudo-measurements from the LSTM:

   * ``lstm_theta``: the LSTM's ankle angle, always. It is the only absolute angle there is
     (the sensors measure only its rate), so it anchors the integrated gyro: the filter becomes
     a complementary filter (gyro at high frequency, LSTM at low frequency). Its error has a
     slow part (a new user's offset, which also changes with pace), so it is modelled as
     ``lstm_theta = theta + e + v``: ``e`` an extra UKF state (first-order Gauss-Markov,
     ``theta_error_time_s``, ``theta_error_std_rad``), ``v`` the fast rest, white.
   * ``lstm_grf``: the LSTM's F_z (times the body weight), only while the force sensor is
     missing -- the paper's ``F~_z <- F^LSTM_z if F_z missing``. It may come from a second LSTM
     (``grf_model``; the factory's default: the shipped end-to-end fine-tuned model, whose F_z
     is better inside dropouts while its angle is worse, docs/end_to_end.md).

3. **Noise adaptation** (line B): the pseudo-measurements' variances are the LSTM's own
   predicted variances, ``R_t = c * s2_t``. What is left of their errors is still correlated
   from sample to sample over a fraction of a second, which a Kalman filter would otherwise
   count as independent evidence at every sample; ``c = r_scale * tau_corr / dt`` inflates
   them to the information of one independent look per correlation time ``tau_corr``.
   While the force sensor is missing, Q_t of F_z is raised (``q_grf_dropout_scale``) so that
   the state follows the pseudo-measurement rather than the last real reading.
   On top of that, both variances are checked online against the physical sensors of this
   person (``noise_adaptation``, docs/hybrid.md "Noise adaptation"):

   * the angle: the LSTM angle's change against the gyro's (a real measurement of the angle's
     rate), high-passed (``theta_check_time_s``) into d; rho = the windowed mean square of d
     (``theta_check_window_s``) over what the filter's model of the LSTM's error allows. The
     angle's R is scaled by rho where rho > 1 (covariance matching; at most
     ``theta_r_scale_max``): an LSTM whose shape disagrees with the gyro loses weight within a
     stride or two and regains it when it agrees again. Q of its slow error e is scaled by
     the same factor: an LSTM that is rho times worse than modelled at the stride's time
     scale is taken to be so at the slower one too, so that its slow errors go into e rather
     than into the angle or, summed over the walk, the gyro bias (a drift). Not after a
     per-user calibration: it measured the LSTM's level on this person against a reference;
   * F_z: until the body mass estimate has converged, the LSTM's F_z (in body weights) is
     scaled by this person's weight as the force sensor shows it (ratio of windowed means,
     ``grf_fit_window_s``, a prior worth ``grf_fit_prior_s`` of data) instead of the prior's.
   * the stride memory (``stride_memory``, :mod:`ankle_estimator.core.stride_memory`; docs/hybrid.md,
     "Stride memory"): F_z in a dropout recalled from this person's past strides by the gait
     phase (gyro and knee matched), its error checked against the sensor while it worked, and
     so is the LSTM's F_z without the sensor (a third LSTM step, ``grf_check_lstm``); where
     both checks have run and the memory's error was the smaller, the F_z pseudo-measurement
     weighs the memory in by how much it beat the LSTM (``_with_memory``).
4. **Consistency**: the UKF's physical bounds and SPD covariance guards (see filters/).

Without a calibration the UKF keeps the model-based UKF's weak pull of the angle toward the
population's equilibrium angle (a new user's angle level is unknown to the LSTM as well).
Per-user calibration (:mod:`ankle_estimator.core.calibration`) sets the constant angle offset, the
body mass, and the variance scales from a calibration walk with a lab reference; the pull is
then dropped, and the angle variance gets ``calibration_drift_std_rad**2`` for the offset's
drift away from the calibration walk's speed and task (measured on validation subjects).
"""
import math
from dataclasses import dataclass, fields, replace
from typing import Optional

import numpy as np

from ankle_estimator.core.calibration import Calibration
from ankle_estimator.contract import G
from ankle_estimator.core.filters.estimators import UnscentedKalmanFilterEstimator, in_range
from ankle_estimator.core.filters.ukf import scale_state
from ankle_estimator.core.filters.model import (GRF_Z, GYRO_BIAS, MEASUREMENTS, N_STATE, THETA, FilterConfig,
                                                MarkovState, check_ranges, linear_measurement,
                                                reject_unknown_fields, widen)
from ankle_estimator.interface import Estimate, Measurement
from ankle_estimator.core.lstm.infer import LSTMEstimator
from ankle_estimator.core.lstm.io import LSTMModel, default_model_path, load_model
from ankle_estimator.core.stride_memory import ErrorCheck, StrideMemory


#: The sample interval [s] the variance inflation assumes when the real one is unknown or absurd,
#: and the range of intervals it takes as they are.
NOMINAL_DT_S = 0.005
DT_RANGE_S = (1e-4, 0.5)
#: Index of the LSTM angle's slow error e in the hybrid's UKF state (after the model's states).
THETA_ERROR = N_STATE
#: The mean of F_z over a gait cycle, about half the body weight: the weight of the F_z scale
#: fit's prior per second of it [BW].
GRF_FIT_MEAN_BW = 0.5


@dataclass
class HybridConfig:
    """The hybrid's own tunables (the UKF's are a :class:`FilterConfig`)."""
    theta_error_time_s: float = 2.0     # correlation time of the slow part e of the LSTM's angle error [s]
    theta_error_std_rad: float = 0.03   # its stationary standard deviation [rad]
    theta_corr_time_s: float = 0.5      # correlation time of the fast part v of that error [s]
    grf_corr_time_s: float = 0.005      # correlation time of the LSTM's F_z error [s]
    theta_r_scale: float = 1.0          # extra factor on the LSTM angle variance [1]
    grf_r_scale: float = 1.0            # extra factor on the LSTM F_z variance [1]
    q_grf_dropout_scale: float = 10.0   # Q_t scale of F_z while the force sensor is missing [1]
    theta_offset_rad: float = 0.0       # added to the LSTM angle (per-user calibration) [rad]
    min_variance_theta: float = 1e-6    # floor of the LSTM angle variance [rad^2]
    min_variance_grf_bw: float = 1e-6   # floor of the LSTM F_z variance [BW^2]
    calibration_drift_std_rad: float = 0.007  # calibrated: drift of the angle offset away from
    #                                           the calibration walk's speed and task [rad]
    # --- noise adaptation (docs/hybrid.md, "Noise adaptation") ------------------------------------
    noise_adaptation: bool = True       # the angle check and the F_z fit below (False: neither)
    theta_check_time_s: float = 0.5     # high-pass of the LSTM angle's disagreement d with the gyro [s]
    theta_check_window_s: float = 2.0   # window of the mean square of d [s]
    theta_check_start_s: float = 0.2    # the LSTM's settling after a (re)start, not checked [s]
    theta_r_scale_max: float = 1000.0   # bound of the R scale (>= 1) [1]
    grf_fit_window_s: float = 5.0       # window of the F_z scale fit's means [s]
    grf_fit_prior_s: float = 1.0        # weight of its prior (the body weight in use) [s of data]
    # --- the stride memory (docs/hybrid.md, "Stride memory"; core/stride_memory.py) -------------
    stride_memory: bool = True          # F_z in dropouts also from this person's past strides
    memory_length_s: float = 8.0        # how far back a matching stride is looked for [s]
    memory_window_s: float = 0.3        # the stretch of gyro and knee that is matched [s]
    memory_min_lag_s: float = 0.35      # the shortest lag taken (shorter than any stride) [s]
    memory_bin_s: float = 0.01          # the memory's time bins [s]
    memory_match_ratio: float = 0.3     # a match's distance, at most this share of the window's spread [1]
    memory_check_window_s: float = 1.0  # window of the memory's error check against the sensor [s]
    grf_check_window_s: float = 3.0     # window of the LSTM's F_z check (without the sensor) [s]
    grf_check_min_s: float = 0.5        # either check's least duration before it counts [s]

    @classmethod
    def from_dict(cls, values: dict) -> 'HybridConfig':
        """Build from a mapping; unknown keys and values that are not finite and > 0 (>= 0 for
        the drift, >= 1 for ``theta_r_scale_max``, any finite offset; a bool for
        ``noise_adaptation``) raise ValueError naming them."""
        reject_unknown_fields(cls, values, 'hybrid')
        cfg = cls(**values)
        for f in fields(cls):
            if f.type in (bool, 'bool'):
                if not isinstance(getattr(cfg, f.name), bool):
                    raise ValueError(f'hybrid parameter {f.name} must be true or false, got '
                                     f'{getattr(cfg, f.name)!r}')
                continue
            value = float(getattr(cfg, f.name))
            lowest = {'theta_offset_rad': -math.inf, 'calibration_drift_std_rad': 0.0,
                      'theta_r_scale_max': 1.0}.get(f.name)
            if not math.isfinite(value) or (value <= 0 if lowest is None else value < lowest):
                need = ' and > 0' if lowest is None else ('' if lowest == -math.inf else f' and >= {lowest:g}')
                raise ValueError(f'hybrid parameter {f.name} must be finite{need}, got {value!r}')
        check_ranges(cfg, HYBRID_RANGES, 'hybrid')
        return cfg


#: The plausible range of every number of a HybridConfig (see FILTER_RANGES).
HYBRID_RANGES = {
    'theta_error_time_s': (1e-3, 1e3), 'theta_error_std_rad': (1e-6, 1.0),
    'theta_corr_time_s': (1e-4, 100.0), 'grf_corr_time_s': (1e-4, 100.0),
    'theta_r_scale': (1e-6, 1e6), 'grf_r_scale': (1e-6, 1e6), 'q_grf_dropout_scale': (1e-3, 1e6),
    'theta_offset_rad': (-0.5, 0.5), 'min_variance_theta': (1e-12, 1.0),
    'min_variance_grf_bw': (1e-12, 1.0), 'calibration_drift_std_rad': (0.0, 1.0),
    'theta_check_time_s': (1e-3, 100.0), 'theta_check_window_s': (1e-3, 1e3),
    'theta_check_start_s': (1e-3, 100.0), 'theta_r_scale_max': (1.0, 1e6),
    'grf_fit_window_s': (1e-3, 1e3), 'grf_fit_prior_s': (1e-3, 1e3),
    'memory_length_s': (0.1, 60.0), 'memory_window_s': (0.02, 5.0), 'memory_min_lag_s': (0.02, 10.0),
    'memory_bin_s': (1e-3, 0.1), 'memory_match_ratio': (1e-6, 10.0),
    'memory_check_window_s': (1e-3, 1e3), 'grf_check_window_s': (1e-3, 1e3),
    'grf_check_min_s': (1e-3, 1e3),
}


def lstm_angle_error(cfg: HybridConfig) -> MarkovState:
    """The slow part e of the LSTM angle's error: the extra state THETA_ERROR of the hybrid's UKF."""
    return MarkovState(cfg.theta_error_time_s, cfg.theta_error_std_rad)


def hybrid_filter_config(**overrides) -> FilterConfig:
    """The UKF configuration the hybrid runs with: the model-based UKF's. Its weak pull of the
    angle toward the population's equilibrium angle stays: for a new user the LSTM's angle
    level is a guess about as wrong as the population mean (measured on validation subjects,
    docs/hybrid.md), and the blend of both beats either. A per-user calibration removes the
    pull (the calibrated LSTM angle is the user's own)."""
    return FilterConfig.from_dict(dict(overrides))


class HybridEstimator:
    """'hybrid': the LSTM-UKF of the module docstring, behind the Estimator protocol.

    ``model``: an LSTM model path or :class:`~ankle_estimator.core.lstm.io.LSTMModel` (default: the
    shipped model of ``case``); ``grf_model``: the LSTM of the F_z pseudo-measurement, if not
    ``model`` (None: ``model`` serves both; the second one is stepped beside it on the same
    measurements and shares the body mass); ``body_mass_kg``: the user's mass, or None to estimate it online
    from the force sensor (one estimator, fed by the UKF, shared with the LSTM's force scaling;
    until it has converged, and with no force sensor at all, it is the filter config's
    ``prior_body_mass_kg``, by default the mean of the LSTM's training cohort, whose body
    weights the LSTM's forces are in).
    """
    name = 'hybrid'

    def __init__(self, model=None, case: str = 'IV', body_mass_kg: Optional[float] = None,
                 filter_config: Optional[FilterConfig] = None,
                 config: Optional[HybridConfig] = None, calibration: Optional[Calibration] = None,
                 grf_model=None):
        # copies: the calibration and mass below must not leak into the caller's configs
        fcfg = replace(filter_config) if filter_config is not None else hybrid_filter_config()
        self.cfg = replace(config) if config is not None else HybridConfig()
        self.calibration = calibration
        self._cal_scales = None      # per force-sensor state: outer(s, s) of the variance scales
        if calibration is not None:
            fcfg.theta_prior_density = math.inf
            self.cfg.theta_offset_rad = calibration.theta_offset_rad
            if body_mass_kg is None and calibration.body_mass_kg is not None:
                body_mass_kg = calibration.body_mass_kg
            self._cal_scales = {missing: np.outer(s, s) for missing, s in (
                (False, np.sqrt([calibration.theta_var_scale, 1.0, calibration.grf_var_scale])),
                (True, np.sqrt([calibration.theta_var_scale, 1.0, calibration.grf_dropout_var_scale])))}
        if body_mass_kg is not None:
            fcfg.body_mass_kg = float(body_mass_kg)
        lstm_model = model if isinstance(model, LSTMModel) else load_model(
            default_model_path(case) if model is None else model)
        if fcfg.prior_body_mass_kg is None:
            fcfg.prior_body_mass_kg = float(lstm_model.meta['body_mass']['training_mean_kg'])
        self.ukf = UnscentedKalmanFilterEstimator(fcfg, extra_states=(lstm_angle_error(self.cfg),))
        lstm_theta = np.zeros(self.ukf.n)
        lstm_theta[THETA] = lstm_theta[THETA_ERROR] = 1.0
        self.ukf.register_measurement('lstm_theta', linear_measurement(lstm_theta))
        self.ukf.register_measurement('lstm_grf', widen(MEASUREMENTS['grf'], self.ukf.n))
        self.lstm = LSTMEstimator(lstm_model, case=case, mass=self.ukf.mass)
        self.grf_lstm = None if grf_model is None else LSTMEstimator(grf_model, case=case, mass=self.ukf.mass)
        if self.grf_lstm is not None and self.grf_lstm.model.case != case:
            raise ValueError(f'{self.grf_lstm.model.path}: the F_z model is for input case '
                             f'{self.grf_lstm.model.case}, not input case {case}')
        self.memory = self.grf_check_lstm = None
        self._grf_check = ErrorCheck(self.cfg.grf_check_window_s)
        if self.cfg.stride_memory:
            cfg = self.cfg
            self.memory = StrideMemory(cfg.memory_bin_s, cfg.memory_window_s, cfg.memory_length_s,
                                       cfg.memory_min_lag_s, cfg.memory_match_ratio,
                                       cfg.memory_check_window_s, cfg.grf_check_min_s)
            source = self.grf_lstm or self.lstm       # its F_z, checked without the force sensor
            self.grf_check_lstm = LSTMEstimator(source.model, case=case, mass=self.ukf.mass)
        self._q_dropout = np.ones(self.ukf.n)
        self._q_dropout[GRF_Z] = self.cfg.q_grf_dropout_scale
        self.reset()

    def reset(self) -> None:
        """Forget everything learnt while stepping, the online body mass included."""
        self.ukf.reset()
        self.lstm.reset()
        if self.grf_lstm is not None:
            self.grf_lstm.reset()
        self._last_stamp: Optional[float] = None
        # the angle check: (LSTM angle, stamp) of the last sample it took, the high-passed
        # disagreement d with the gyro, the windowed means of d^2 and of its model value, the
        # R scale they give
        self._check_last: Optional[tuple] = None
        self._check_d = self._check_ms = self._check_expected = 0.0
        self._theta_r_adapt = 1.0
        # the F_z scale fit: windowed means of the LSTM's x [BW] and the sensor's y [prior
        # body weights]
        self._grf_sums = [0.0, 0.0]
        # the stride memory, the LSTM's F_z check, the memory's weight in the last F_z
        # pseudo-measurement
        if self.memory is not None:
            self.memory.reset()
            self.grf_check_lstm.reset()
        self._grf_check.reset()
        self._memory_weight = 0.0

    @property
    def model(self):
        """The LSTM model (:class:`~ankle_estimator.core.lstm.io.LSTMModel`) in use."""
        return self.lstm.model

    @property
    def body_mass_kg(self) -> float:
        """The body mass [kg] in use (given, or the online estimate that the UKF and the LSTM share)."""
        return self.ukf.mass.value

    @property
    def body_mass_source(self) -> str:
        """'config', 'estimated' or 'prior' (see ankle_estimator.core.body_mass.BodyMassEstimator)."""
        return self.ukf.mass.source

    def step(self, m: Measurement) -> Estimate:
        """One hybrid step (see the module docstring)."""
        try:
            lstm = self.lstm.step(m) if math.isfinite(m.stamp) else None
            grf = lstm if lstm is None or self.grf_lstm is None else self.grf_lstm.step(m)
            check = None if lstm is None or self.grf_check_lstm is None else \
                self.grf_check_lstm.step(replace(m, grf_z=None, grf_x=None, grf_torque_y=None))
        except ValueError:
            lstm = None
        dt = self._dt(m.stamp)
        extra = {}
        grf_missing = m.grf_z is None or not math.isfinite(m.grf_z)
        sensor = self._valid_grf(m)
        remembered = self._remember(m, sensor, dt) if self.memory is not None and \
            math.isfinite(m.stamp) else (None, math.inf)
        self._memory_weight = 0.0
        if lstm is not None:
            cfg = self.cfg
            var_theta, var_grf = lstm.covariance[0, 0], grf.covariance[2, 2]
            weight2 = (self.lstm.body_mass_kg * G) ** 2
            var_v = cfg.theta_r_scale * max(var_theta, cfg.min_variance_theta)
            z_grf = grf.grf_z
            if cfg.noise_adaptation:
                self._check_angle(m, lstm.theta, var_v)
                z_grf = self._fit_grf(sensor, z_grf, dt)
            if check is not None and sensor is not None:
                self._check_grf(check.grf_z, sensor, dt)
            c_theta = self._theta_r_adapt * max(cfg.theta_corr_time_s / dt, 1.0)
            extra['lstm_theta'] = (lstm.theta + cfg.theta_offset_rad, c_theta * var_v)
            if grf_missing:
                c_grf = cfg.grf_r_scale * max(cfg.grf_corr_time_s / dt, 1.0)
                z_grf, var_grf = self._with_memory(z_grf, var_grf, *remembered)
                extra['lstm_grf'] = (z_grf, c_grf * max(var_grf, cfg.min_variance_grf_bw * weight2))
        q_scale = self._q_dropout if grf_missing else 1.0
        if self.calibration is None:                  # the slow error e: Q scaled as R
            q_scale = scale_state(q_scale, self.ukf.n, THETA_ERROR, self._theta_r_adapt)
        estimate = self.ukf.step_with(m, extra, q_scale)
        if self._cal_scales is not None:
            covariance = estimate.covariance * self._cal_scales[grf_missing]
            covariance[0, 0] += self.cfg.calibration_drift_std_rad ** 2
            estimate = replace(estimate, covariance=covariance)   # the UKF's own stays unscaled
        return estimate

    def _valid_grf(self, m: Measurement) -> Optional[float]:
        """The force sensor's F_z [N] if it is a value the filter takes (finite, in range), else None."""
        return in_range(m.grf_z, *self.ukf.cfg.grf_valid_n)

    def _valid_gyro(self, m: Measurement) -> Optional[float]:
        """The gyro rate [rad/s] if it is a value the filter takes (finite, in range), else None."""
        limit = self.ukf.cfg.gyro_abs_max
        return in_range(m.gyro_y, -limit, limit)

    def _remember(self, m: Measurement, sensor: Optional[float], dt: float) -> tuple:
        """The stride memory's step: (its F_z prediction [N] or None, its variance [N^2])."""
        knee = in_range(m.knee, -math.inf, math.inf)
        return self.memory.step(m.stamp, self._valid_gyro(m), knee, sensor, dt)

    def _check_grf(self, f_check: float, sensor: float, dt: float) -> None:
        """The LSTM's F_z check: its F_z stepped without the force sensor (``grf_check_lstm``,
        scaled as the F_z pseudo-measurement is), against the sensor's ``sensor`` [N]."""
        if self.cfg.noise_adaptation:
            f_check = self._fitted(f_check)
        self._grf_check.add(f_check - sensor, dt)

    def _with_memory(self, z_grf: float, var_grf: float, remembered: Optional[float],
                     var_memory: float) -> tuple:
        """The F_z pseudo-measurement in a dropout (value [N], variance [N^2]): the LSTM's, or
        where the stride memory has a checked prediction and the LSTM's F_z check has run, with
        s the LSTM's mean square error without the sensor and v the memory's, the memory
        weighed in by how much it beat the LSTM: z = w F_memory + (1 - w) F_lstm,
        w = (s - v) / (s + v) where v < s (0 where not; the inverse-variance weight s / (s + v)
        less v / (s + v): the closer the two, the less a noisy check decides), and the
        LSTM's variance times 1 - w."""
        s = self._grf_check.variance(self.cfg.grf_check_min_s)
        if remembered is None or not math.isfinite(var_memory) or not math.isfinite(s):
            return z_grf, var_grf
        w = (s - var_memory) / (s + var_memory)
        if not w > 0.0:
            return z_grf, var_grf
        self._memory_weight = w
        return w * remembered + (1.0 - w) * z_grf, var_grf * (1.0 - w)

    def _check_angle(self, m: Measurement, theta: float, var_v: float) -> None:
        """The angle check (docs/hybrid.md, "Noise adaptation"). d: the LSTM angle's change since
        the last sample minus the gyro's (rate minus the filter's bias estimate, times the
        interval), high-passed with ``theta_check_time_s``; rho: the windowed mean square of d
        over its value under the filter's model of the LSTM's error (``var_v`` with
        ``theta_corr_time_s``, the slow part e, the gyro's noise); the angle's R scale
        ``min(max(rho, 1), theta_r_scale_max)``. Not checked: the first
        ``theta_check_start_s`` after the LSTM's (re)start; a sample without a usable gyro
        value (d decays) or after an odd interval (d restarts from 0)."""
        cfg, fcfg = self.cfg, self.ukf.cfg
        last, stamp = self._check_last, m.stamp
        if stamp - self.lstm._t0 < cfg.theta_check_start_s:       # the LSTM is still settling
            self._check_last, self._check_d = None, 0.0
            return
        self._check_last = (theta, stamp)
        if last is None:
            return
        dt = stamp - last[1]
        if not DT_RANGE_S[0] <= dt <= DT_RANGE_S[1]:
            self._check_d = 0.0
            return
        tau = cfg.theta_check_time_s
        decay = math.exp(-dt / tau)
        gyro = self._valid_gyro(m)
        if gyro is None:                                 # nothing to compare with: d decays
            self._check_d *= decay
            return
        d = decay * self._check_d + (theta - last[0]) - (gyro - self.ukf.core.x[GYRO_BIAS]) * dt
        expected = (var_v * tau / (tau + cfg.theta_corr_time_s)
                    + cfg.theta_error_std_rad ** 2 * tau / (tau + cfg.theta_error_time_s)
                    + 0.5 * fcfg.gyro_std ** 2 * dt * tau)
        w = -math.expm1(-dt / cfg.theta_check_window_s)
        self._check_d = d
        self._check_ms += w * (d * d - self._check_ms)
        self._check_expected += w * (expected - self._check_expected)
        self._theta_r_adapt = min(max(self._check_ms / self._check_expected, 1.0), cfg.theta_r_scale_max)

    def _fit_grf(self, sensor: Optional[float], f_lstm: float, dt: float) -> float:
        """The F_z scale fit (docs/hybrid.md, "Noise adaptation"). The LSTM's F_z is in body
        weights; until the body mass estimate has converged (source 'prior'), the weight W it is
        scaled with is the prior's. Meanwhile the force sensor shows this person's scale: with
        windowed means (``grf_fit_window_s``) of the LSTM's x = F_lstm / W [BW] and of the
        sensor's y = F_z / W0 (W0 the prior body weight, a fixed unit) while it gives a valid
        value (``sensor`` [N], None if not), the F_z pseudo-measurement is ``a x W0``,
        ``a = (mean y + k W/W0) / (mean x + k)``, the prior a = W/W0 (the uncorrected LSTM)
        weighing as ``grf_fit_prior_s`` of data (``k = GRF_FIT_MEAN_BW * grf_fit_prior_s /
        grf_fit_window_s``). Once the mass is estimated or given, the LSTM's own F_z. Returns
        the F_z pseudo-measurement [N]."""
        mass = self.ukf.mass
        weight, unit = mass.value * G, mass.prior_kg * G
        sums = self._grf_sums
        if sensor is not None:
            w = -math.expm1(-dt / self.cfg.grf_fit_window_s)
            sums[0] += w * (f_lstm / weight - sums[0])
            sums[1] += w * (sensor / unit - sums[1])
        return self._fitted(f_lstm)

    def _fitted(self, f_lstm: float) -> float:
        """An F_z of the LSTM [N] with the F_z scale fit as it stands (see :meth:`_fit_grf`)."""
        mass = self.ukf.mass
        if mass.source != 'prior':
            return f_lstm
        weight, unit = mass.value * G, mass.prior_kg * G
        return self._grf_gain(weight / unit) * (f_lstm / weight) * unit

    def _grf_gain(self, prior_a: float) -> float:
        """a of the F_z scale fit (the LSTM's F_z [BW] to the sensor's [prior body weights])."""
        cfg = self.cfg
        k = GRF_FIT_MEAN_BW * cfg.grf_fit_prior_s / cfg.grf_fit_window_s
        return (self._grf_sums[1] + k * prior_a) / (self._grf_sums[0] + k)

    @property
    def adaptation(self) -> dict:
        """The noise adaptation's state now: ``theta_check`` (rho, the angle check's mean-square
        ratio), ``theta_r_scale`` (the factor on the angle's R), ``grf_gain`` (the F_z scale fit
        as a factor on the LSTM's F_z; 1 once the body mass is estimated or given),
        ``grf_memory_weight`` (the stride memory's weight w in the last step's F_z
        pseudo-measurement; 0 if it had none)."""
        mass = self.ukf.mass
        weight, unit = mass.value * G, mass.prior_kg * G
        gain = self._grf_gain(weight / unit) * unit / weight if mass.source == 'prior' else 1.0
        rho = self._check_ms / self._check_expected if self._check_expected > 0 else 0.0
        return {'theta_check': rho, 'theta_r_scale': self._theta_r_adapt, 'grf_gain': gain,
                'grf_memory_weight': self._memory_weight}

    def _dt(self, stamp: float) -> float:
        """Time since the previous sample [s] for the variance inflation (NOMINAL_DT_S when
        unknown, or outside DT_RANGE_S)."""
        last, self._last_stamp = self._last_stamp, stamp
        if last is None or not math.isfinite(stamp):
            return NOMINAL_DT_S
        dt = stamp - last
        return dt if DT_RANGE_S[0] <= dt <= DT_RANGE_S[1] else NOMINAL_DT_S

    @property
    def health(self) -> dict:
        """The UKF's counters and diagnostics (see FilterEstimator.health)."""
        return self.ukf.health

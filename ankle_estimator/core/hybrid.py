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
from ankle_estimator.core.filters.estimators import UnscentedKalmanFilterEstimator
from ankle_estimator.core.filters.model import (GRF_Z, MEASUREMENTS, N_STATE, THETA, FilterConfig, MarkovState,
                                           linear_measurement, reject_unknown_fields, widen)
from ankle_estimator.interface import Estimate, Measurement
from ankle_estimator.core.lstm.infer import LSTMEstimator
from ankle_estimator.core.lstm.io import LSTMModel, default_model_path, load_model


#: The sample interval [s] the variance inflation assumes when the real one is unknown or absurd,
#: and the range of intervals it takes as they are.
NOMINAL_DT_S = 0.005
DT_RANGE_S = (1e-4, 0.5)
#: Index of the LSTM angle's slow error e in the hybrid's UKF state (after the model's states).
THETA_ERROR = N_STATE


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

    @classmethod
    def from_dict(cls, values: dict) -> 'HybridConfig':
        """Build from a mapping; unknown keys and values that are not finite and > 0 (>= 0 for
        the drift, any finite offset) raise ValueError naming them."""
        reject_unknown_fields(cls, values, 'hybrid')
        cfg = cls(**values)
        for f in fields(cls):
            value = float(getattr(cfg, f.name))
            lowest = {'theta_offset_rad': -math.inf, 'calibration_drift_std_rad': 0.0}.get(f.name)
            if not math.isfinite(value) or (value <= 0 if lowest is None else value < lowest):
                need = ' and > 0' if lowest is None else (' and >= 0' if lowest == 0.0 else '')
                raise ValueError(f'hybrid parameter {f.name} must be finite{need}, got {value!r}')
        return cfg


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
        except ValueError:
            lstm = None
        dt = self._dt(m.stamp)
        extra = {}
        grf_missing = m.grf_z is None or not math.isfinite(m.grf_z)
        if lstm is not None:
            cfg = self.cfg
            var_theta, var_grf = lstm.covariance[0, 0], grf.covariance[2, 2]
            weight2 = (self.lstm.body_mass_kg * G) ** 2
            c_theta = cfg.theta_r_scale * max(cfg.theta_corr_time_s / dt, 1.0)
            extra['lstm_theta'] = (lstm.theta + cfg.theta_offset_rad,
                                   c_theta * max(var_theta, cfg.min_variance_theta))
            if grf_missing:
                c_grf = cfg.grf_r_scale * max(cfg.grf_corr_time_s / dt, 1.0)
                extra['lstm_grf'] = (grf.grf_z,
                                     c_grf * max(var_grf, cfg.min_variance_grf_bw * weight2))
        q_scale = self._q_dropout if grf_missing else 1.0
        estimate = self.ukf.step_with(m, extra, q_scale)
        if self._cal_scales is not None:
            covariance = estimate.covariance * self._cal_scales[grf_missing]
            covariance[0, 0] += self.cfg.calibration_drift_std_rad ** 2
            estimate = replace(estimate, covariance=covariance)   # the UKF's own stays unscaled
        return estimate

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

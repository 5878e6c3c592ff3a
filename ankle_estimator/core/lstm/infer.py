"""Streaming LSTM inference in numpy: one step per sample, the (h, c) state carried along.

* :class:`NumpyLSTM`: the torch weights as a step function (equal to the torch forward to ~1e-6).
* :class:`LSTMPredictor`: normalized features in, per-output mean and variance out (physical
  units: rad, rad/s, BW, BW m); what the hybrid LSTM-UKF calls each step.
* :class:`LSTMEstimator`: the LSTM alone behind the :class:`~ankle_estimator.interface.Estimator`
  protocol, with F_z in newtons via a known or online-estimated body mass.
"""
import math
from pathlib import Path

import numpy as np

from ankle_estimator.core.body_mass import BodyMassEstimator
from ankle_estimator.contract import G
from ankle_estimator.interface import Estimate, Measurement

from .io import LSTMModel, default_model_path, load_model
from .spec import LOGVAR_MAX, LOGVAR_MIN, OUTPUTS

#: A stamp gap longer than this [s] (or any backward jump) restarts the LSTM from zero state.
MAX_GAP_S = 0.5


class NumpyLSTM:
    """Stacked LSTM + dense head from the weights of an :class:`AnkleLSTM` (numpy arrays by
    state-dict name, :attr:`LSTMModel.weights`), one sample per step.

    Gates use sigmoid(x) = 0.5 + 0.5 tanh(x / 2): the i, f, o rows are pre-scaled by 0.5 so that
    one ``tanh`` serves all four gates of a layer; the biases ride as a last weight column on a
    constant 1 input. Computed in float64.
    """

    def __init__(self, weights: dict, layers: int, hidden: int):
        sd = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        H = hidden
        # torch gate order i, f, g, o -> i, f, o, g (sigmoid gates first)
        order = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]
        scale = np.r_[np.full(3 * H, 0.5), np.ones(H)]
        # per layer: W @ [x, h, 1] with the bias as the last column
        self.W, self.xh, self.z = [], [], []
        for layer in range(layers):
            b = sd[f'lstm.bias_ih_l{layer}'] + sd[f'lstm.bias_hh_l{layer}']
            w = np.hstack([sd[f'lstm.weight_ih_l{layer}'], sd[f'lstm.weight_hh_l{layer}'],
                           b[:, None]])
            self.W.append(np.ascontiguousarray(w[order] * scale[:, None]))
            xh = np.zeros(w.shape[1])
            xh[-1] = 1.0
            self.xh.append(xh)
            self.z.append(np.zeros(4 * H))
        self.head_W = np.hstack([sd['head.weight'], sd['head.bias'][:, None]])
        self.H, self.layers = H, layers
        self.n_in = self.xh[0].size - H - 1
        self.c = np.zeros((layers, H))
        self._tmp = np.zeros(H)
        self.out = np.zeros(self.head_W.shape[0])
        self._head_in = self.xh[-1][-H - 1:]    # [h_last, 1]

    def reset(self):
        """Zero (h, c), as at the start of a torch forward without an initial state."""
        for xh in self.xh:
            xh[:-1] = 0.0
        self.c[:] = 0.0

    @property
    def h(self) -> np.ndarray:
        """Hidden state (layers, hidden)."""
        return np.stack([xh[-self.H - 1:-1] for xh in self.xh])

    def step(self, x: np.ndarray) -> np.ndarray:
        """Advance one sample with input ``x`` (n_in,); return the head output (2 n_out,)."""
        H, tmp = self.H, self._tmp
        self.xh[0][:self.n_in] = x
        for layer in range(self.layers):
            xh, z, c = self.xh[layer], self.z[layer], self.c[layer]
            np.dot(self.W[layer], xh, out=z)
            np.tanh(z, out=z)
            z[:3 * H] *= 0.5
            z[:3 * H] += 0.5                  # i, f, o = sigmoid; g = tanh
            c *= z[H:2 * H]
            np.multiply(z[:H], z[3 * H:], out=tmp)
            c += tmp
            np.tanh(c, out=tmp)
            h = xh[-H - 1:-1]
            np.multiply(z[2 * H:3 * H], tmp, out=h)
            if layer + 1 < self.layers:
                self.xh[layer + 1][:H] = h
        np.dot(self.head_W, self._head_in, out=self.out)
        return self.out


class LSTMPredictor:
    """Streaming LSTM on feature vectors: ``step(features) -> (mean, var)`` per output.

    Outputs, in :data:`~ankle_estimator.core.lstm.spec.OUTPUTS` order: theta [rad], theta_dot
    [rad/s], grf_z_bw [BW = F_z / (m g)], torque_bw [BW m]; variances in those units squared,
    times the sidecar's calibration factor ``var_calibration``: ``new_subject`` (default: a user
    the model never saw, whose constant ankle offset it cannot know) or ``seen_subject`` (a user
    it was trained or fine-tuned on). Call it once per model sample (``model.rate_hz``).
    """

    def __init__(self, model, var_calibration: str = 'new_subject'):
        self.model = model if isinstance(model, LSTMModel) else load_model(model)
        arch = self.model.meta['architecture']
        self.net = NumpyLSTM(self.model.weights, arch['layers'], arch['hidden'])
        self.feature_map = self.model.feature_map
        norm = self.model.output_normalization
        self._mu, self._sd = norm.mean, norm.std
        self._var_factor = norm.std ** 2 * self.model.var_scale(var_calibration)
        self.n_out = len(OUTPUTS)

    @property
    def rate_hz(self) -> float:
        return self.model.rate_hz

    def reset(self):
        self.net.reset()

    def step(self, features: np.ndarray):
        """One LSTM step on normalized ``features``; returns ``(mean, var)`` arrays (n_out,)."""
        out = self.net.step(features)
        mean = out[:self.n_out] * self._sd + self._mu
        logvar = np.minimum(out[self.n_out:], LOGVAR_MAX)
        np.maximum(logvar, LOGVAR_MIN, out=logvar)
        var = np.exp(logvar, out=logvar)
        var *= self._var_factor
        return mean, var

    def step_measurement(self, m: Measurement, body_mass_kg: float):
        """Features of ``m`` (force in BW with ``body_mass_kg``), then :meth:`step`."""
        return self.step(self.feature_map.from_measurement(m, body_mass_kg))


class LSTMEstimator:
    """The LSTM alone as an :class:`~ankle_estimator.interface.Estimator`.

    The LSTM is stepped at the model's rate (``model.rate_hz``, 100 Hz for the shipped models),
    on the measurement whose stamp reaches the next model tick (sensor values merged since the
    last tick); between ticks (e.g. every other sample at the node's 200 Hz) the outputs are
    extrapolated linearly from the last two ticks. A backward stamp or a gap > 0.5 s restarts it.

    ``body_mass_kg``: the user's mass [kg] for the body-weight scaling of forces; None = estimate
    it online (:class:`~ankle_estimator.core.body_mass.BodyMassEstimator`, fed with every sample's
    force and specific force, starting from the training cohort's mean mass). ``mass``: use this
    estimator instead (shared with, and fed by, its owner: the hybrid's UKF).
    Covariance: diagonal of the predicted variances (F_z's scaled to N^2), calibrated for
    ``var_calibration`` (see :class:`LSTMPredictor`).
    """
    name = 'lstm'

    def __init__(self, model=None, case: str = 'IV', body_mass_kg: float = None,
                 var_calibration: str = 'new_subject', mass: BodyMassEstimator = None):
        if model is None:
            model = default_model_path(case)
        self.predictor = LSTMPredictor(model if isinstance(model, LSTMModel) else Path(model),
                                       var_calibration)
        self._feeds_mass = mass is None
        self.mass = mass if mass is not None else BodyMassEstimator(
            body_mass_kg, self.predictor.model.meta['body_mass']['training_mean_kg'])
        self.reset()

    def reset(self):
        self.predictor.reset()
        if self._feeds_mass:
            self.mass.reset()
        self._t0 = None
        self._tick = None
        self._tick_stamp = None
        self._pending = None          # measurements merged since the last tick, or None
        self._mean = self._var = self._slope = None

    @property
    def model(self) -> LSTMModel:
        """The LSTM model in use."""
        return self.predictor.model

    @property
    def body_mass_kg(self) -> float:
        """Mass [kg] used now for the BW scaling: the given one or the online estimate."""
        return self.mass.value

    @property
    def body_mass_source(self) -> str:
        """'config', 'estimated' or 'prior' (see BodyMassEstimator)."""
        return self.mass.source

    def _merge(self, m: Measurement) -> Measurement:
        """Fold ``m`` into the measurements pending since the last tick (newest value wins)."""
        p = self._pending
        p.stamp = m.stamp
        for name in ('gyro_y', 'acc_z', 'grf_z', 'grf_x', 'grf_torque_y', 'knee', 'emg'):
            v = getattr(m, name)
            if v is not None:
                setattr(p, name, v)
        return p

    def step(self, m: Measurement) -> Estimate:
        if not math.isfinite(m.stamp):
            raise ValueError(f'measurement stamp {m.stamp} is not finite')
        if self._feeds_mass and m.grf_z is not None and m.acc_z is not None \
                and math.isfinite(m.grf_z) and math.isfinite(m.acc_z):
            self.mass.add(float(m.grf_z), float(m.acc_z), m.stamp)
        rate = self.predictor.rate_hz
        if self._t0 is not None and not (self._tick_stamp - 0.5 / rate <= m.stamp
                                         <= self._tick_stamp + MAX_GAP_S):
            self.predictor.reset()
            self._t0 = None
        if self._t0 is None:
            self._t0, self._tick = m.stamp, -1
            self._pending = None
        tick = round((m.stamp - self._t0) * rate)
        if tick <= self._tick:
            if self._pending is None:
                self._pending = Measurement(stamp=m.stamp)
            self._merge(m)
            return self._estimate(m.stamp)
        now = m if self._pending is None else self._merge(m)
        self._pending = None
        feats = self.predictor.feature_map.from_measurement(now, self.body_mass_kg)
        previous = self._mean
        for _ in range(tick - self._tick):       # a missed tick repeats the inputs (hold)
            self._mean, self._var = self.predictor.step(feats)
        self._slope = (np.zeros_like(self._mean) if previous is None or tick - self._tick > 1
                       else (self._mean - previous) * rate)
        self._tick, self._tick_stamp = tick, m.stamp
        return self._estimate(m.stamp)

    def _estimate(self, stamp: float) -> Estimate:
        mean = self._mean + self._slope * (stamp - self._tick_stamp)
        var, weight = self._var, self.body_mass_kg * G
        cov = np.zeros((3, 3))
        cov.flat[::4] = var[0], var[1], var[2] * weight ** 2
        return Estimate(stamp=stamp, theta=float(mean[0]), theta_dot=float(mean[1]),
                        grf_z=float(max(mean[2], 0.0) * weight), torque=float(-mean[3] * weight),
                        covariance=cov)

"""LSTM input features of the input cases (the paper's four and ``imu_grf``, ``imu_only``),
per sample and vectorized.

Signals are grouped by the sensor that publishes them; each group has one explicit 0/1
``<group>_missing`` feature (1 = that sensor gave nothing usable at this sample: not published,
``None``, NaN or Inf). A missing group's values are set to 0 *after* normalization, so the
network sees "population mean + missing flag", never a silent zero reading.

Units (before normalization), all mass-free:

* ``imu``:  ``gyro_y`` [rad/s]; ``acc_z_g`` = acc_z / g [1] (specific force is per mass already)
* ``emg``:  TA, GAS, BF, VL activation [fraction of MVC]
* ``grf``:  ``grf_z_bw`` = F_z / (m g), ``grf_x_bw`` = F_x / (m g) [body weights, BW];
  ``grf_torque_y_bw`` = torque.y / (m g) [BW m] (= r_COP * F_z / (m g), smooth at unloading)
* ``knee``: flexion [rad]

The force features need the body mass m: known in training (``Trial.body_mass_kg``), passed in
(or estimated online) at inference.
"""
import math
from dataclasses import dataclass

import numpy as np

from ankle_estimator.contract import EMG_MUSCLES, G, INPUT_CASES as CASES
from ankle_estimator.interface import Measurement

#: Sensor groups used by each input case (contract.CASE_SENSORS); the IMU is always available.
CASE_GROUPS = {
    'I': ('imu', 'emg', 'grf'),            # EMG + GRF
    'II': ('imu', 'emg', 'knee'),          # EMG + knee angle
    'III': ('imu', 'grf', 'knee'),         # GRF + knee angle
    'IV': ('imu', 'emg', 'grf', 'knee'),   # EMG + GRF + knee angle
    'imu_grf': ('imu', 'grf'),             # IMU + force sensor
    'imu_only': ('imu',),                  # IMU alone
}

GROUP_SIGNALS = {
    'imu': ('gyro_y', 'acc_z_g'),
    'emg': tuple('emg_' + m for m in EMG_MUSCLES),
    'grf': ('grf_z_bw', 'grf_x_bw', 'grf_torque_y_bw'),
    'knee': ('knee',),
}

#: Normalized feature values are clipped to this many standard deviations (absurd readings).
CLIP_STD = 10.0


def check_case(case: str) -> str:
    """Return ``case`` if it is one of the input cases, else raise ValueError."""
    if case not in CASE_GROUPS:
        raise ValueError(f'unknown input case {case!r}: expected one of {", ".join(CASES)}')
    return case


def value_names(case: str) -> list:
    """Names of the value features of ``case``, in feature order (masks excluded)."""
    return [s for g in CASE_GROUPS[check_case(case)] for s in GROUP_SIGNALS[g]]


def feature_names(case: str) -> list:
    """All feature names of ``case``: the value features, then one ``<group>_missing`` per group."""
    return value_names(case) + [g + '_missing' for g in CASE_GROUPS[case]]


def _finite(values) -> bool:
    return math.isfinite(sum(values))     # NaN and Inf propagate through the sum


def measurement_groups(m: Measurement, body_mass_kg: float) -> dict:
    """Raw group values of one :class:`Measurement`: ``{group: tuple of floats or None}``
    (None = missing: not in this measurement, a NaN/Inf or, for EMG, not 4 values)."""
    inv_weight = 1.0 / (body_mass_kg * G)
    imu = grf = emg = knee = None
    if m.gyro_y is not None and m.acc_z is not None:
        imu = (float(m.gyro_y), m.acc_z / G)
    if m.grf_z is not None:
        fx = 0.0 if m.grf_x is None else m.grf_x       # optional extras of one /grf message
        ty = 0.0 if m.grf_torque_y is None else m.grf_torque_y
        grf = (m.grf_z * inv_weight, fx * inv_weight, ty * inv_weight)
    if m.emg is not None:
        emg = tuple(float(v) for v in np.ravel(m.emg))
        if len(emg) != len(EMG_MUSCLES):
            emg = None
    if m.knee is not None:
        knee = (float(m.knee),)
    groups = {'imu': imu, 'emg': emg, 'grf': grf, 'knee': knee}
    return {g: (v if v is not None and _finite(v) else None) for g, v in groups.items()}


def trial_groups(trial, body_mass_kg: float = None) -> dict:
    """Raw group values of a whole Trial: ``{group: (values (n, k), missing (n,) bool)}``."""
    weight = (trial.body_mass_kg if body_mass_kg is None else body_mass_kg) * G
    raw = {
        'imu': (np.column_stack([trial.gyro_y, trial.acc_z / G]), trial.imu_published),
        'emg': (np.asarray(trial.emg, dtype=float).reshape(trial.n, len(EMG_MUSCLES)),
                trial.emg_published),
        'grf': (np.column_stack([trial.grf_z, trial.grf_x, trial.grf_torque_y]) / weight,
                trial.grf_published),
        'knee': (np.asarray(trial.knee, dtype=float).reshape(trial.n, 1), trial.knee_published),
    }
    out = {}
    for group, (values, published) in raw.items():
        missing = ~np.asarray(published, dtype=bool) | ~np.all(np.isfinite(values), axis=1)
        out[group] = (np.where(missing[:, None], 0.0, values), missing)
    return out


@dataclass
class Normalization:
    """Per-feature ``(x - mean) / std`` of the value features, fitted on training data."""
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray, missing_columns: np.ndarray) -> 'Normalization':
        """Mean/std of each value column over the samples where it is not missing."""
        present = ~missing_columns
        count = np.maximum(present.sum(axis=0), 1)
        mean = np.where(present, values, 0.0).sum(axis=0) / count
        var = np.where(present, (values - mean) ** 2, 0.0).sum(axis=0) / count
        return cls(mean=mean, std=np.sqrt(np.maximum(var, 1e-12)))

    def to_json(self, names) -> dict:
        return {n: [float(mu), float(sd)] for n, mu, sd in zip(names, self.mean, self.std)}

    @classmethod
    def from_json(cls, d: dict, names) -> 'Normalization':
        return cls(mean=np.array([d[n][0] for n in names], dtype=float),
                   std=np.array([d[n][1] for n in names], dtype=float))


class FeatureMap:
    """Builds the normalized, mask-augmented feature vector of one input case."""

    def __init__(self, case: str, normalization: Normalization = None):
        self.case = check_case(case)
        self.groups = CASE_GROUPS[case]
        self.value_names = value_names(case)
        self.names = feature_names(case)
        self.n_values = len(self.value_names)
        self.n_features = len(self.names)
        # column slice of each group's values inside the value block
        self._slices, start = {}, 0
        for g in self.groups:
            k = len(GROUP_SIGNALS[g])
            self._slices[g] = slice(start, start + k)
            start += k
        self._x = np.zeros(self.n_features)
        self._raw = np.zeros(self.n_values)
        self._keep = np.zeros(self.n_values)
        self.normalization = normalization

    @property
    def normalization(self) -> Normalization:
        return self._normalization

    @normalization.setter
    def normalization(self, norm: Normalization):
        self._normalization = norm
        self._inv_std = None if norm is None else 1.0 / norm.std

    def raw_arrays(self, trial, body_mass_kg: float = None):
        """Un-normalized ``values (n, n_values)`` and per-column ``missing (n, n_values)``."""
        groups = trial_groups(trial, body_mass_kg)
        values = np.column_stack([groups[g][0] for g in self.groups])
        missing = np.column_stack([np.repeat(groups[g][1][:, None], len(GROUP_SIGNALS[g]), 1)
                                   for g in self.groups])
        return values, missing

    def from_raw(self, values: np.ndarray, missing: np.ndarray) -> np.ndarray:
        """Normalize raw ``values`` (n, n_values), zero the missing ones, append group masks."""
        norm = self.normalization
        z = np.clip((values - norm.mean) / norm.std, -CLIP_STD, CLIP_STD)
        z = np.where(missing, 0.0, z)
        masks = np.column_stack([missing[:, self._slices[g].start] for g in self.groups])
        return np.concatenate([z, masks.astype(float)], axis=1).astype(np.float32)

    def from_trial(self, trial, body_mass_kg: float = None) -> np.ndarray:
        """Normalized features ``(n, n_features)`` of a whole Trial (float32)."""
        return self.from_raw(*self.raw_arrays(trial, body_mass_kg))

    def from_measurement(self, m: Measurement, body_mass_kg: float) -> np.ndarray:
        """Normalized feature vector ``(n_features,)`` of one Measurement (a reused buffer)."""
        groups = measurement_groups(m, body_mass_kg)
        raw, keep, x = self._raw, self._keep, self._x
        for j, g in enumerate(self.groups):
            s, v = self._slices[g], groups[g]
            if v is None:
                keep[s] = 0.0
                x[self.n_values + j] = 1.0
            else:
                raw[s] = v
                keep[s] = 1.0
                x[self.n_values + j] = 0.0
        z = x[:self.n_values]
        np.subtract(raw, self.normalization.mean, out=z)
        z *= self._inv_std
        np.minimum(z, CLIP_STD, out=z)
        np.maximum(z, -CLIP_STD, out=z)
        z *= keep
        return x

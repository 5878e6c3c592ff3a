"""The small interface every estimator implements, so that the node, replay and evaluation run
the same code.

An estimator is stepped once per IMU sample with a :class:`Measurement` holding whatever arrived
for that stamp (``None`` = that sensor has nothing for this step) and returns an
:class:`Estimate` of the state ``x = [theta, theta_dot, F_z]`` with its covariance.
"""
import math
from dataclasses import dataclass
from typing import Optional, Protocol

import numpy as np


@dataclass
class Measurement:
    """Sensor values available at one IMU stamp. Units as in :mod:`ankle_estimator.contract`."""
    stamp: float                            # [s], the IMU sample's header stamp
    gyro_y: Optional[float] = None          # ankle angular velocity [rad/s]
    acc_z: Optional[float] = None           # body vertical specific force [m/s^2]
    grf_z: Optional[float] = None           # instrumented-foot vertical GRF [N]
    grf_x: Optional[float] = None           # AP shear [N]
    grf_torque_y: Optional[float] = None    # GRF moment about the ankle [N m]
    knee: Optional[float] = None            # knee flexion [rad]
    emg: Optional[np.ndarray] = None        # (4,) TA, GAS, BF, VL [fraction of MVC]


@dataclass
class Estimate:
    """State estimate at ``stamp``: ``x = [theta [rad], theta_dot [rad/s], F_z [N]]``."""
    stamp: float
    theta: float
    theta_dot: float
    grf_z: float
    torque: float                           # ankle (actuator/muscle) moment [N m], dorsiflexing +; ~ -(GRF moment) in stance, as /ankle/ground_truth effort
    covariance: np.ndarray                  # (3, 3) over [theta, theta_dot, F_z]

    @property
    def x(self) -> np.ndarray:
        return np.array([self.theta, self.theta_dot, self.grf_z])


class Estimator(Protocol):
    """What the node, replay and evaluation call."""
    name: str

    def reset(self) -> None:
        """Forget all state; the next step starts from the prior."""

    def step(self, m: Measurement) -> Estimate:
        """Fuse what arrived at ``m.stamp`` and return the estimate for that stamp."""


def flatten_dotted(mapping: dict) -> dict:
    """Nested mappings as one level, keys joined with dots (``{'a': {'b': 1}}`` -> ``{'a.b': 1}``),
    the way ROS parameter and diagnostic names nest."""
    flat = {}

    def visit(prefix: str, value) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                visit(f'{prefix}.{key}' if prefix else str(key), item)
        else:
            flat[prefix] = value
    visit('', mapping)
    return flat


def health_values(estimator) -> dict:
    """An estimator's optional ``health`` dict (resets, NIS, gating, ...) flattened with
    :func:`flatten_dotted`; {} if it has none."""
    health = getattr(estimator, 'health', None)
    return flatten_dotted(health) if isinstance(health, dict) else {}


#: Covariance entries up to this size sum to a finite number in any order (9 x 1e300 < 1.8e308).
SUM_SAFE_ABS = 1e300


def estimate_is_finite(est: Estimate) -> bool:
    """True if every field of ``est`` is finite and its covariance is 3 x 3 and sums to a finite
    number (what the node and the replay check before publishing an estimate). The sum is
    numpy's; it is taken only where the entries alone do not decide: when they are finite
    (their float sum is) and at most :data:`SUM_SAFE_ABS`, numpy's sum is finite too."""
    if not (math.isfinite(est.theta) and math.isfinite(est.theta_dot)
            and math.isfinite(est.grf_z) and math.isfinite(est.torque)
            and est.covariance.shape == (3, 3)):
        return False
    entries = est.covariance.ravel().tolist()
    if math.isfinite(sum(entries)) and -SUM_SAFE_ABS <= min(entries) and max(entries) <= SUM_SAFE_ABS:
        return True
    return math.isfinite(float(est.covariance.sum()))


def one_line(err: BaseException) -> str:
    """An exception's text on one line (its type name if it has none), for one-line errors."""
    return ' '.join(str(err).split()) or type(err).__name__

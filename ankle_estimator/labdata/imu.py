"""The two ``/imu`` values from real inertial sensors or from the motion capture, on the grid.

* ankle angular velocity (``angular_velocity.y``, dorsiflexion positive) from a foot and a shank
  gyro: both rotated into the earth frame by their orientation matrices, their difference taken
  about the leg's mediolateral axis. That axis is the principal direction of the shank's
  horizontal angular velocity (walking rotates the shank mostly about it), pointing so that
  the shank's fastest rotation - its forward swing, about the body's right-pointing axis - is
  positive; about that right-pointing axis dorsiflexion of the foot against the shank is positive.
* vertical specific force (``linear_acceleration.z``): a pelvis accelerometer's specific force
  rotated into the earth frame (its z, up); else the total vertical GRF of both feet / body mass;
  else g + the vertical acceleration of the pelvis markers' centre (low-passed at
  :data:`PELVIS_CUTOFF_HZ` before and after differentiating twice; the first and last
  :data:`EDGE_TRIM_S` of it, where filter and differences are one-sided, left out).
"""
import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.core.imu_adapter import ImuAdapter, ImuSample, mounting_from_axes
from ankle_estimator.labdata.signals import derivative, lowpass, resample, trim

PELVIS_CUTOFF_HZ = 6.0
EDGE_TRIM_S = 0.05    # the marker acceleration is not used this close to the markers' ends [s]


def _earth(stream, which: str) -> np.ndarray:
    return np.einsum('nij,nj->ni', stream.rotation, getattr(stream, which))


def mediolateral_axis(shank_rate: np.ndarray) -> np.ndarray:
    """Unit horizontal axis (earth frame) about which the shank rotates most, pointing to the
    body's right (forward swing positive)."""
    horizontal = shank_rate[np.isfinite(shank_rate).all(axis=1), :2]
    _, _, vt = np.linalg.svd(horizontal - horizontal.mean(axis=0), full_matrices=False)
    axis = np.array([*vt[0], 0.0])
    about = horizontal @ vt[0]
    return axis if about.max() >= -about.min() else -axis


def gyro_ankle_rate(foot, shank, t: np.ndarray) -> np.ndarray:
    """Ankle angular velocity [rad/s] on the grid from foot and shank IMUs (module doc)."""
    foot_rate = resample(foot.t, _earth(foot, 'gyro'), t)
    shank_rate = resample(shank.t, _earth(shank, 'gyro'), t)
    return (foot_rate - shank_rate) @ mediolateral_axis(shank_rate)


def adapter_signals(foot, shank, t: np.ndarray, standing_s: float, orientation: bool = True):
    """``(ankle rate [rad/s], shank vertical specific force [m/s^2])`` on the grid as a device's
    IMU adapter (:class:`~ankle_estimator.core.imu_adapter.ImuAdapter`) computes them sample by
    sample from the foot's and shank's body-frame signals (the shank's orientation only for the
    vertical, or none: its gravity estimate). The mountings are measured as an installer would,
    once, over the first ``standing_s`` of quiet standing: up = each sensor's vertical by its
    orientation, left = the leg's mediolateral axis (:func:`mediolateral_axis`, reversed)."""
    left = -mediolateral_axis(_earth(shank, 'gyro'))
    mounts = []
    for s in (foot, shank):
        still = s.t < standing_s
        mounts.append(mounting_from_axes(s.rotation[still, 2, :].mean(axis=0),
                                         (s.rotation[still].transpose(0, 2, 1) @ left).mean(axis=0)))
    adapter = ImuAdapter(*mounts)
    foot_gyro = resample(foot.t, foot.gyro, shank.t)
    rate, vertical = np.empty(len(shank.t)), np.empty(len(shank.t))
    for i, stamp in enumerate(shank.t):
        sample = ImuSample(stamp, shank.gyro[i], shank.acc[i],
                           shank.rotation[i] if orientation else None)
        rate[i], vertical[i] = adapter.from_imus(ImuSample(stamp, foot_gyro[i], foot.acc[i]), sample)
    return resample(shank.t, rate, t), resample(shank.t, vertical, t)


def imu_vertical_force(pelvis, t: np.ndarray) -> np.ndarray:
    """Vertical specific force [m/s^2] of a pelvis IMU on the grid."""
    return resample(pelvis.t, _earth(pelvis, 'acc')[:, 2], t)


def marker_vertical_force(t_markers: np.ndarray, centre: np.ndarray, t: np.ndarray,
                          rate_hz: float) -> np.ndarray:
    """g + vertical acceleration [m/s^2] of a pelvis marker centre ``(n, 3)`` [m], on the grid."""
    marker_rate = 1.0 / float(np.median(np.diff(t_markers)))
    z = resample(t_markers, lowpass(centre[:, 2], marker_rate, PELVIS_CUTOFF_HZ), t)
    acc = lowpass(derivative(derivative(z, rate_hz), rate_hz), rate_hz, PELVIS_CUTOFF_HZ)
    return c.G + trim(acc, int(round(EDGE_TRIM_S * rate_hz)))

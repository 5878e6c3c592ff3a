"""From a device's own IMUs to the contract's ``/imu`` (no ROS; the adapter node, bag conversion
and the import use it).

A real IMU driver publishes ``sensor_msgs/Imu`` of its own segment (REP 145): the body-frame
angular velocity [rad/s], the specific force [m/s^2] and often the orientation of the sensor in
the world frame. The contract's ``/imu`` carries instead the ankle *joint* rate in
``angular_velocity.y`` (dorsiflexion positive) and the body's vertical specific force in
``linear_acceleration.z``. This module computes both from

* a foot IMU and a shank IMU, or a shank IMU and an ankle encoder (its JointState velocity), and
* each IMU's mounting: the rotation ``R`` from the sensor frame into its segment's frame
  (``v_segment = R v_sensor``; segment frame as REP 103 with the person standing: x forward,
  y left, z up), see :func:`rotation_from_rpy`.

Ankle rate. The ankle is a hinge about the segments' common mediolateral axis (their y), and the
y component of an angular velocity is the same in both segment frames for such a hinge, so
``dorsiflexion rate = (R_shank w_shank)_y - (R_foot w_foot)_y`` (dorsiflexion, toes up, is a
negative rotation of the foot about the left-pointing y). No orientation is needed.

Vertical specific force. The specific force of one IMU (the shank's by default) along the
upward vertical: from its orientation when it publishes one (``orientation_covariance[0] != -1``),
else from a gravity estimate: the direction of the specific force low-passed with time constant
``gravity_time_constant_s`` while the gyro carries it along (a complementary filter). The
shank's vertical specific force equals the body's in stance and quiet standing; in swing it
includes the shank's own vertical acceleration.
"""
from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

UP = np.array([0.0, 0.0, 1.0])


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The 3x3 rotation of fixed-axis roll, pitch, yaw [rad] (x, then y, then z; REP 103):
    ``Rz(yaw) Ry(pitch) Rx(roll)``, the mounting of a sensor given as the rotation of its frame
    in its segment's frame."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix of a unit quaternion (normalized here; ValueError if it is ~0)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-9:
        raise ValueError(f'quaternion {(x, y, z, w)} is not a rotation')
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def mounting_from_axes(up, left) -> np.ndarray:
    """The sensor-to-segment rotation of a sensor whose segment's upward and left-pointing axes
    are ``up`` and ``left`` in the sensor's frame (e.g. measured once with the person standing:
    ``up`` from the specific force or the orientation, ``left`` the leg's mediolateral axis);
    ``left`` is made orthogonal to ``up``."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    left = np.asarray(left, float) - (np.dot(left, up)) * up
    left = left / np.linalg.norm(left)
    return np.stack([np.cross(left, up), left, up])


def sagittal_rate(foot_gyro, shank_gyro, foot_mounting: np.ndarray,
                  shank_mounting: np.ndarray) -> float:
    """Ankle dorsiflexion rate [rad/s] from the foot's and the shank's body-frame angular
    velocities [rad/s] and their mountings (module doc)."""
    return float(shank_mounting[1] @ np.asarray(shank_gyro, float)
                 - foot_mounting[1] @ np.asarray(foot_gyro, float))


class GravityEstimate:
    """The upward direction in a sensor's frame without its orientation: the specific force's
    direction, low-passed with ``time_constant_s`` [s], carried along by the gyro between
    samples (on average the specific force points up)."""

    def __init__(self, time_constant_s: float = 1.0):
        if not time_constant_s > 0.0:
            raise ValueError(f'gravity time constant must be > 0 s, got {time_constant_s}')
        self.time_constant_s = time_constant_s
        self.up: Optional[np.ndarray] = None      # unit vector, sensor frame

    def update(self, gyro, acc, dt: float) -> np.ndarray:
        """The upward unit vector after one sample (gyro [rad/s], acc [m/s^2], dt [s])."""
        acc = np.asarray(acc, float)
        norm = float(np.linalg.norm(acc))
        if self.up is None:
            self.up = acc / norm if norm > 0.0 else UP.copy()
            return self.up
        if dt > 0.0:
            # a vector fixed in the world turns by -w dt in the sensor frame
            self.up = self.up - np.cross(np.asarray(gyro, float), self.up) * dt
            if norm > 0.0:
                w = -math.expm1(-dt / self.time_constant_s)
                self.up = self.up + w * (acc / norm - self.up)
        self.up = self.up / np.linalg.norm(self.up)
        return self.up


@dataclass
class ImuSample:
    """One sensor_msgs/Imu: stamp [s], angular velocity [rad/s] and specific force [m/s^2] in
    the sensor frame, the sensor's orientation in the world frame (3x3, or None if it has none)."""
    stamp: float
    gyro: Sequence[float]
    acc: Sequence[float]
    orientation: Optional[np.ndarray] = None


def sample_from_message(msg) -> ImuSample:
    """The :class:`ImuSample` of a sensor_msgs/Imu (an rclpy or a rosbags message): its
    orientation unless REP 145 marks it absent (``orientation_covariance[0] == -1``)."""
    w, a, q, stamp = msg.angular_velocity, msg.linear_acceleration, msg.orientation, msg.header.stamp
    orientation = (None if msg.orientation_covariance[0] == -1.0
                   else rotation_from_quaternion(q.x, q.y, q.z, q.w))
    return ImuSample(stamp.sec + stamp.nanosec * 1e-9, (w.x, w.y, w.z), (a.x, a.y, a.z), orientation)


class ImuAdapter:
    """Contract ``/imu`` values ``(gyro_y, acc_z)`` from a device's IMUs, sample by sample.

    ``foot_mounting`` / ``shank_mounting``: sensor-to-segment rotations (3x3);
    ``vertical_from``: 'shank' or 'foot', the IMU whose vertical specific force is used."""

    def __init__(self, foot_mounting=np.eye(3), shank_mounting=np.eye(3),
                 vertical_from: str = 'shank', gravity_time_constant_s: float = 1.0):
        if vertical_from not in ('shank', 'foot'):
            raise ValueError(f"vertical_from {vertical_from!r}; allowed: shank, foot")
        self.foot_mounting = _rotation(foot_mounting, 'foot mounting')
        self.shank_mounting = _rotation(shank_mounting, 'shank mounting')
        self.vertical_from = vertical_from
        self.gravity = GravityEstimate(gravity_time_constant_s)
        self._last_stamp: Optional[float] = None

    def reset(self) -> None:
        self.gravity.up = self._last_stamp = None

    def ankle_rate(self, foot: ImuSample, shank: ImuSample) -> float:
        """Dorsiflexion rate [rad/s] from a foot and a shank sample of one instant."""
        return sagittal_rate(foot.gyro, shank.gyro, self.foot_mounting, self.shank_mounting)

    def from_imus(self, foot: ImuSample, shank: ImuSample):
        """``(gyro_y [rad/s], acc_z [m/s^2])`` from a foot and a shank sample of one instant."""
        return (self.ankle_rate(foot, shank),
                self.vertical(foot if self.vertical_from == 'foot' else shank))

    def from_encoder(self, shank: ImuSample, ankle_velocity: float, sign: float = 1.0):
        """``(gyro_y, acc_z)`` from a shank sample and the ankle encoder's velocity [rad/s]
        (``sign`` -1 if the encoder counts plantarflexion positive)."""
        return sign * float(ankle_velocity), self.vertical(shank)

    def vertical(self, sample: ImuSample) -> float:
        """The sample's specific force along the upward vertical [m/s^2]."""
        acc = np.asarray(sample.acc, float)
        dt = 0.0 if self._last_stamp is None else sample.stamp - self._last_stamp
        self._last_stamp = sample.stamp
        if sample.orientation is not None:
            return float(sample.orientation[2] @ acc)       # (R acc)_z, R: sensor -> world
        if not 0.0 <= dt <= 1.0:                             # a new timeline
            self.gravity.up = None
        return float(self.gravity.update(sample.gyro, acc, dt) @ acc)


def _rotation(matrix, what: str) -> np.ndarray:
    r = np.asarray(matrix, float)
    if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) \
            or not np.isclose(np.linalg.det(r), 1.0, atol=1e-6):
        raise ValueError(f'{what} is not a 3x3 rotation matrix')
    return r

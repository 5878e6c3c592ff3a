"""ROS messages to and from the plain values of :mod:`ankle_estimator.core.sync`, markers and
diagnostics. The estimate messages are written as raw CDR by
:mod:`ankle_estimator.nodes.estimate_cdr`. Outputs (one of each estimate message per IMU sample, stamped with that sample's header stamp):

* ``ankle/estimate`` sensor_msgs/JointState ``name=['ankle']``: position theta [rad], velocity
  theta_dot [rad/s], effort ankle torque [N m];
* ``grf/estimate`` geometry_msgs/WrenchStamped, frame ``ankle``: ``force.z`` F_z [N],
  ``torque.y`` ankle torque [N m] (the GRF moment about the ankle);
* ``ankle/estimate/std`` JointState and ``grf/estimate/std`` WrenchStamped: the standard
  deviations of theta, theta_dot (position, velocity; effort empty) and of F_z (force.z), with
  the same header as their estimate message;
* ``ankle/estimate/covariance`` std_msgs/Float64MultiArray (kept for compatibility and for the
  cross terms): the 3x3 covariance over [theta, theta_dot, F_z] row-major, layout ``dim =
  [row (size 3, stride 9), col (3, 3)]``. It has no header: it is published right before its
  ``ankle/estimate``, one per estimate, so the k-th covariance belongs to the k-th estimate.
"""
from struct import unpack_from
from typing import Dict, Iterable, Optional, Tuple

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, WrenchStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import ColorRGBA, Float32MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from ankle_estimator.interface import Estimate
from ankle_estimator.ros.markers import LegGeometry, centre_of_pressure, grf_arrow, leg_points

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR}


# ---------------------------------------------------------------------- inputs, raw CDR
# The node subscribes raw and reads the few fields it needs straight from the CDR bytes
# (XCDR1, either byte order), a few microseconds instead of a full deserialization; any other
# encapsulation is deserialized by rclpy.

def _byte_order(data: bytes) -> Optional[str]:
    """struct byte-order prefix of a plain-CDR payload, None for other encapsulations."""
    kind = data[:2]
    return '<' if kind == b'\x00\x01' else ('>' if kind == b'\x00\x00' else None)


def _align(offset: int, n: int) -> int:
    """``offset`` rounded up to a multiple of ``n`` counted from the payload start (byte 4)."""
    return 4 + (offset - 4 + n - 1) // n * n


def _string(data: bytes, o: int, e: str) -> Tuple[str, int]:
    """(string at ``o``, offset after it)."""
    o = _align(o, 4)
    n = unpack_from(e + 'I', data, o)[0]
    return data[o + 4:o + 3 + n].decode('utf-8', 'replace'), o + 4 + n


def _header(data: bytes, e: str) -> Tuple[int, int, str, int]:
    """(sec, nanosec, frame_id, offset after the std_msgs/Header)."""
    sec, nanosec = unpack_from(e + 'iI', data, 4)
    frame, o = _string(data, 12, e)
    return sec, nanosec, frame, o


def _doubles(data: bytes, o: int, e: str) -> Tuple[tuple, int]:
    """(float64 sequence at ``o``, offset after it)."""
    o = _align(o, 4)
    n = unpack_from(e + 'I', data, o)[0]
    o = _align(o + 4, 8) if n else o + 4
    return unpack_from(f'{e}{n}d', data, o), o + 8 * n


def read_imu(data: bytes) -> Tuple[int, int, float, float, str]:
    """(stamp sec, nanosec, angular_velocity.y [rad/s], linear_acceleration.z [m/s^2],
    frame_id) of a serialized sensor_msgs/Imu."""
    e = _byte_order(data)
    if e is None:
        m = deserialize_message(data, Imu)
        return (m.header.stamp.sec, m.header.stamp.nanosec, m.angular_velocity.y,
                m.linear_acceleration.z, m.header.frame_id)
    sec, nanosec, frame, o = _header(data, e)
    o = _align(o, 8)          # orientation (4), its covariance (9), angular_velocity (3), ...
    return (sec, nanosec, unpack_from(e + 'd', data, o + 112)[0],
            unpack_from(e + 'd', data, o + 216)[0], frame)


def read_grf(data: bytes) -> Tuple[int, int, Tuple[float, float, float], str]:
    """(sec, nanosec, (force.z, force.x, torque.y), frame_id) of a WrenchStamped."""
    e = _byte_order(data)
    if e is None:
        m = deserialize_message(data, WrenchStamped)
        w = m.wrench
        return (m.header.stamp.sec, m.header.stamp.nanosec, (w.force.z, w.force.x, w.torque.y),
                m.header.frame_id)
    sec, nanosec, frame, o = _header(data, e)
    fx, _, fz, _, ty = unpack_from(e + '5d', data, _align(o, 8))
    return sec, nanosec, (fz, fx, ty), frame


def read_joint_state(data: bytes) -> Tuple[int, int, tuple, str]:
    """(sec, nanosec, (names, positions, velocities, efforts), frame_id) of a JointState."""
    e = _byte_order(data)
    if e is None:
        m = deserialize_message(data, JointState)
        return (m.header.stamp.sec, m.header.stamp.nanosec,
                (list(m.name), tuple(m.position), tuple(m.velocity), tuple(m.effort)),
                m.header.frame_id)
    sec, nanosec, frame, o = _header(data, e)
    o = _align(o, 4)
    count = unpack_from(e + 'I', data, o)[0]
    o += 4
    names = []
    for _ in range(count):
        name, o = _string(data, o, e)
        names.append(name)
    position, o = _doubles(data, o, e)
    velocity, o = _doubles(data, o, e)
    effort, _ = _doubles(data, o, e)
    return sec, nanosec, (names, position, velocity, effort), frame


def read_float32_array(data: bytes) -> tuple:
    """``data`` of a serialized std_msgs/Float32MultiArray."""
    e = _byte_order(data)
    if e is None:
        return tuple(deserialize_message(data, Float32MultiArray).data)
    o = 4
    n_dims = unpack_from(e + 'I', data, o)[0]
    o += 4
    for _ in range(n_dims):               # label, size, stride
        _, o = _string(data, o, e)
        o = _align(o, 4) + 8
    o = _align(o, 4) + 4                  # data_offset
    n = unpack_from(e + 'I', data, o)[0]
    return unpack_from(f'{e}{n}f', data, o + 4)


_COLORS = {'thigh': (0.55, 0.55, 0.6), 'shank': (0.2, 0.45, 0.85), 'foot': (0.2, 0.7, 0.35),
           'grf': (0.9, 0.25, 0.2)}


class LegMarkers:
    """MarkerArray of the sagittal leg (see :mod:`ankle_estimator.ros.markers`): LINE_STRIPs for
    thigh, shank and foot, an ARROW for the GRF (deleted while the foot is unloaded)."""

    def __init__(self, frame_id: str, geometry: LegGeometry, lifetime_s: float = 0.5):
        self.geometry = geometry
        self.array = MarkerArray()
        for i, part in enumerate(('thigh', 'shank', 'foot', 'grf')):
            m = Marker(ns='ankle_leg', id=i, action=Marker.ADD)
            m.header.frame_id = frame_id
            m.type = Marker.ARROW if part == 'grf' else Marker.LINE_STRIP
            if part == 'grf':
                m.scale.x, m.scale.y, m.scale.z = 0.015, 0.03, 0.04   # shaft, head, head length
            else:
                m.scale.x = 0.03                                      # line width [m]
            m.pose.orientation.w = 1.0
            m.color = ColorRGBA(r=_COLORS[part][0], g=_COLORS[part][1], b=_COLORS[part][2], a=1.0)
            m.lifetime = Duration(sec=int(lifetime_s), nanosec=int(lifetime_s % 1 * 1e9))
            self.array.markers.append(m)

    def update(self, est: Estimate, knee: Optional[float], stamp) -> MarkerArray:
        """Markers for ``est`` (knee flexion ``knee`` [rad], None = straight) at ``stamp``."""
        pts = leg_points(est.theta, 0.0 if knee is None else knee, self.geometry)
        markers = self.array.markers
        for m, part in zip(markers, ('thigh', 'shank', 'foot')):
            m.header.stamp = stamp
            m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts[part]]
        arrow = markers[3]
        arrow.header.stamp = stamp
        r_cop = centre_of_pressure(-est.torque, est.grf_z)   # GRF moment ~ -ankle torque
        if r_cop is None:
            arrow.action = Marker.DELETE
        else:
            arrow.action = Marker.ADD
            start, end = grf_arrow(est.theta, r_cop, est.grf_z, self.geometry)
            arrow.points = [Point(x=float(start[0]), y=0.0, z=float(start[2])),
                            Point(x=float(end[0]), y=0.0, z=float(end[2]))]
        return self.array


def diagnostic_array(stamp, statuses: Iterable[Tuple[str, str, str, Dict[str, object]]],
                     hardware_id: str) -> DiagnosticArray:
    """DiagnosticArray of ``(name, level 'ok'|'warn'|'error', message, values)`` entries."""
    out = DiagnosticArray()
    out.header.stamp = stamp
    for name, level, message, values in statuses:
        out.status.append(DiagnosticStatus(
            level=LEVELS[level], name=name, message=message, hardware_id=hardware_id,
            values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()]))
    return out


def _text(value) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)

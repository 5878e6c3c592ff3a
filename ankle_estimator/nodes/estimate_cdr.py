"""hybrid_node's five estimate messages of a sample as raw CDR bytes, ready to publish.

The messages (see :mod:`ankle_estimator.ros.convert` for their content) keep one layout from
sample to sample: only the stamp and the numbers change. Each is laid out once by
:class:`~ankle_estimator.io.cdr_layout.FixedLayout` (the template's bytes equal rosbags'
``serialize_cdr``, padding zeroed) and per sample the numbers are written into a copy of the
template with ``struct.pack_into``: a few microseconds for all five, where building rclpy
messages and letting rclpy serialize them cost about ten times that.
"""
import math
import struct
from typing import Tuple

import numpy as np

from ankle_estimator import contract
from ankle_estimator.interface import Estimate
from ankle_estimator.io.cdr_layout import FixedLayout
from ankle_estimator.io.messages import TYPESTORE

_T = TYPESTORE.types
_STAMP = struct.Struct('<iI')      # header.stamp sec, nanosec
_DOUBLE = struct.Struct('<d')


def _header(frame_id: str):
    return _T['std_msgs/msg/Header'](_T['builtin_interfaces/msg/Time'](0, 0), frame_id)


def _joint_state(with_effort: bool):
    one = np.zeros(1)
    return _T['sensor_msgs/msg/JointState'](_header(''), [contract.ANKLE_JOINT], one, one,
                                            one if with_effort else np.zeros(0))


def _wrench_stamped():
    vector = _T['geometry_msgs/msg/Vector3']
    return _T['geometry_msgs/msg/WrenchStamped'](
        _header(contract.GRF_FRAME), _T['geometry_msgs/msg/Wrench'](vector(0.0, 0.0, 0.0),
                                                                    vector(0.0, 0.0, 0.0)))


def _covariance():
    dim = _T['std_msgs/msg/MultiArrayDimension']
    layout = _T['std_msgs/msg/MultiArrayLayout']([dim('row', 3, 9), dim('col', 3, 3)], 0)
    return _T['std_msgs/msg/Float64MultiArray'](layout, np.zeros(9))


class _Message:
    """One message layout: a template and the byte offsets of the fields this module writes."""

    def __init__(self, msgtype: str, template, fields: Tuple[str, ...]):
        layout = FixedLayout(TYPESTORE, msgtype, template)
        self.template = layout.template.tobytes()
        self.offsets = tuple(layout.leaves[f].offset for f in fields)


_JOINT = _Message('sensor_msgs/msg/JointState', _joint_state(True),
                  ('header.stamp.sec', 'position', 'velocity', 'effort'))
_JOINT_STD = _Message('sensor_msgs/msg/JointState', _joint_state(False),
                      ('header.stamp.sec', 'position', 'velocity'))
_WRENCH = _Message('geometry_msgs/msg/WrenchStamped', _wrench_stamped(),
                   ('header.stamp.sec', 'wrench.force.z', 'wrench.torque.y'))
_WRENCH_STD = _Message('geometry_msgs/msg/WrenchStamped', _wrench_stamped(),
                       ('header.stamp.sec', 'wrench.force.z'))
_COVARIANCE = _Message('std_msgs/msg/Float64MultiArray', _covariance(), ('data',))


def _filled(message: _Message, sec: int, nanosec: int, values) -> bytes:
    """``message``'s template with the stamp and ``values`` (one per further field) written in."""
    buf = bytearray(message.template)
    stamp_at, *offsets = message.offsets
    _STAMP.pack_into(buf, stamp_at, sec, nanosec)
    for offset, value in zip(offsets, values):
        _DOUBLE.pack_into(buf, offset, value)
    return bytes(buf)


def estimate_messages(est: Estimate, sec: int, nanosec: int) -> Tuple[bytes, bytes, bytes,
                                                                        bytes, bytes]:
    """(covariance, ankle/estimate, grf/estimate, ankle/estimate/std, grf/estimate/std) of
    ``est`` stamped ``sec``, ``nanosec``, serialized (CDR little endian)."""
    cov = np.ascontiguousarray(est.covariance, dtype='<f8')
    if cov.shape != (3, 3):
        raise ValueError(f'estimate covariance of shape {cov.shape}, expected (3, 3)')
    std = [math.sqrt(max(v, 0.0)) for v in cov.diagonal().tolist()]
    covariance = bytearray(_COVARIANCE.template)
    at = _COVARIANCE.offsets[0]
    covariance[at:at + 72] = cov.tobytes()
    torque = float(est.torque)
    return (bytes(covariance),
            _filled(_JOINT, sec, nanosec, (est.theta, est.theta_dot, torque)),
            _filled(_WRENCH, sec, nanosec, (est.grf_z, torque)),
            _filled(_JOINT_STD, sec, nanosec, std[:2]),
            _filled(_WRENCH_STD, sec, nanosec, std[2:]))

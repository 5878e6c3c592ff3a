"""Write an estimator's outputs as a rosbag2 MCAP bag (metadata version 9), fast and atomically.

Topics and messages are those the node publishes (see :mod:`ankle_estimator.contract`):
``/ankle/estimate`` JointState ``["ankle"]`` (position theta [rad], velocity theta_dot [rad/s],
effort torque [N m]), ``/grf/estimate`` WrenchStamped frame ``ankle`` (force.z = F_z [N],
torque.y = the ankle torque, REP 103 sign as /grf), their standard deviations (``/ankle/estimate/std``
JointState: position, velocity; ``/grf/estimate/std`` WrenchStamped: force.z), the 3x3 covariance
over [theta, theta_dot, F_z] (``/ankle/estimate/covariance``, header-less) and ``/diagnostics``. Every estimate carries the header stamp of its IMU sample and is logged at that
sample's log time.

The fixed-layout messages are packed all at once with :class:`~ankle_estimator.io.cdr_layout.
FixedLayout`; the bag is written by :class:`~ankle_estimator.io.bags.StreamWriter` as
``OUT.partial/OUT`` and renamed to ``OUT`` only when complete; an interrupted write deletes the
partial folder, so it leaves no bag that looks complete.
"""
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from rosbags.interfaces import QosReliability

from ankle_estimator import contract
from ankle_estimator.io.bags import SENSOR_DATA_QOS, StreamWriter, topic_name
from ankle_estimator.io.cdr_layout import FixedLayout


@dataclass
class EstimateSeries:
    """One row per IMU sample; stamps are the IMU message's own ``header.stamp``."""
    stamp_sec: np.ndarray       # int32 [s]
    stamp_nanosec: np.ndarray   # uint32 [ns]
    log_time_ns: np.ndarray     # int64 [ns], the IMU message's bag log time
    theta: np.ndarray           # [rad]
    theta_dot: np.ndarray       # [rad/s]
    grf_z: np.ndarray           # [N]
    torque: np.ndarray          # [N m]
    covariance: np.ndarray      # (n, 3, 3) over [theta, theta_dot, F_z]

    def __len__(self) -> int:
        return len(self.theta)


@dataclass
class DiagnosticsRecord:
    """One /diagnostics message, stamped and logged like estimate ``index``."""
    index: int                  # row of the EstimateSeries whose stamp it carries
    statuses: list = field(default_factory=list)  # (name, 'ok'|'warn'|'error', message, {key: value})


#: QoS of the node's estimate publishers (reliable) as ``ros2 bag record`` stores it.
OUTPUT_QOS = (SENSOR_DATA_QOS[0]._replace(reliability=QosReliability.RELIABLE),)
#: Output topics and their ROS message types (what the node publishes).
COVARIANCE_TOPIC = contract.ANKLE_ESTIMATE_COVARIANCE
DIAGNOSTICS_TOPIC = '/diagnostics'
OUTPUT_TYPES = {**{topic: kind for topic, kind, _ in contract.ESTIMATE_TOPICS},
                DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray'}


def _templates(typestore) -> dict:
    """One message per fixed-layout output topic, shaped like every message it will carry, in
    the order the node publishes them for one estimate (covariance, joint state, wrench, their
    standard deviations)."""
    t = typestore.types
    header = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                      frame_id='')
    grf_header = t['std_msgs/msg/Header'](stamp=header.stamp, frame_id=contract.GRF_FRAME)
    zero3 = t['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    dim = t['std_msgs/msg/MultiArrayDimension']
    one = np.zeros(1)
    return {
        COVARIANCE_TOPIC: t['std_msgs/msg/Float64MultiArray'](
            layout=t['std_msgs/msg/MultiArrayLayout'](
                dim=[dim(label='row', size=3, stride=9), dim(label='col', size=3, stride=3)],
                data_offset=0),
            data=np.zeros(9)),
        contract.ANKLE_ESTIMATE: t['sensor_msgs/msg/JointState'](
            header=header, name=[contract.ANKLE_JOINT], position=one, velocity=one, effort=one),
        contract.GRF_ESTIMATE: t['geometry_msgs/msg/WrenchStamped'](
            header=grf_header, wrench=t['geometry_msgs/msg/Wrench'](force=zero3, torque=zero3)),
        contract.ANKLE_ESTIMATE_STD: t['sensor_msgs/msg/JointState'](
            header=header, name=[contract.ANKLE_JOINT], position=one, velocity=one,
            effort=np.zeros(0)),
        contract.GRF_ESTIMATE_STD: t['geometry_msgs/msg/WrenchStamped'](
            header=grf_header, wrench=t['geometry_msgs/msg/Wrench'](force=zero3, torque=zero3)),
    }


def _columns(series: 'EstimateSeries') -> dict:
    """Leaf values of every fixed-layout output topic, one row per IMU sample."""
    stamp = {'header.stamp.sec': series.stamp_sec, 'header.stamp.nanosec': series.stamp_nanosec}
    cov = np.asarray(series.covariance, float).reshape(len(series), 3, 3)
    std = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
    return {
        contract.ANKLE_ESTIMATE: {**stamp, 'position': series.theta[:, None],
                                  'velocity': series.theta_dot[:, None],
                                  'effort': series.torque[:, None]},
        contract.GRF_ESTIMATE: {**stamp, 'wrench.force.z': series.grf_z,
                                'wrench.torque.y': series.torque},
        COVARIANCE_TOPIC: {'data': np.asarray(series.covariance, float).reshape(len(series), 9)},
        contract.ANKLE_ESTIMATE_STD: {**stamp, 'position': std[:, :1], 'velocity': std[:, 1:2]},
        contract.GRF_ESTIMATE_STD: {**stamp, 'wrench.force.z': std[:, 2]},
    }


_LEVELS = {'ok': 0, 'warn': 1, 'error': 2}   # diagnostic_msgs/DiagnosticStatus levels


def _text(value) -> str:
    return f'{value:.6g}' if isinstance(value, float) else str(value)


def _diagnostic_cdr(series: EstimateSeries, record: DiagnosticsRecord, hardware_id: str) -> bytes:
    """The DiagnosticArray of ``record`` serialized as rosbags serializes that message
    (little-endian CDR, zero padding), byte for byte (test/test_replay.py: rosbags is the
    oracle), about 20 times faster: strings are a uint32 length (with the NUL)
    aligned to 4, the bytes and a NUL; sequences a uint32 count aligned to 4; a byte needs no
    alignment. Offsets count from after the 4-byte encapsulation header."""
    out = bytearray(b'\x00\x01\x00\x00')

    def uint32(value: int) -> None:
        out.extend(bytes(-(len(out) - 4) % 4))
        out.extend(struct.pack('<I', value))

    def string(text: str) -> None:
        data = text.encode() + b'\x00'
        uint32(len(data))
        out.extend(data)

    i = record.index
    out.extend(struct.pack('<iI', int(series.stamp_sec[i]), int(series.stamp_nanosec[i])))
    string('')
    uint32(len(record.statuses))
    for name, level, message, values in record.statuses:
        out.append(_LEVELS[level])
        string(name)
        string(message)
        string(hardware_id)
        uint32(len(values))
        for key, value in values.items():
            string(str(key))
            string(_text(value))
    return bytes(out)


def write_estimate_bag(out: Path, series: EstimateSeries, diagnostics: list, typestore,
                       hardware_id: str, namespace: str = '') -> Path:
    """Write ``series`` and ``diagnostics`` to the new rosbag2 MCAP bag ``out``, atomically.

    The estimate topics go under ``namespace`` (as a node started in it publishes them),
    ``/diagnostics`` stays absolute. Raises BagError if ``out`` exists.
    """
    columns = _columns(series)
    topics = {_name(t, namespace): OUTPUT_TYPES[t] for t in OUTPUT_TYPES}
    names, rows = [], []
    for topic, template in _templates(typestore).items():   # in the node's publishing order
        layout = FixedLayout(typestore, OUTPUT_TYPES[topic], template)
        names.append(_name(topic, namespace))
        rows.append(layout.pack(len(series), columns[topic]))
    names.append(DIAGNOSTICS_TOPIC)
    diagnostics = sorted(diagnostics, key=lambda record: record.index)
    extra = [_diagnostic_cdr(series, record, hardware_id) for record in diagnostics]
    which, log_ns, payload, starts = _interleave(
        np.hstack(rows) if rows else np.zeros((0, 0), np.uint8), [r.shape[1] for r in rows],
        series.log_time_ns, [r.index for r in diagnostics], extra)
    writer = None
    try:
        writer = StreamWriter(out)
        for topic, msgtype in topics.items():
            writer.add_topic(topic, msgtype, OUTPUT_QOS)
        writer.write_many(names, which, log_ns, payload, starts)
        return writer.close()
    except BaseException:
        if writer is not None:     # our own partial bag: nothing that looks complete stays
            writer.abort()
            shutil.rmtree(writer.partial, ignore_errors=True)
        raise


def _interleave(block: np.ndarray, sizes: list, log_ns: np.ndarray, extra_at: list,
                extra: list) -> tuple:
    """The messages of every estimate in publishing order: row ``i`` of ``block`` (one message
    of each size in ``sizes``), then the ``extra`` messages published with estimate
    ``extra_at`` (sorted); all logged at ``log_ns[i]``. Returns (which, log_ns, payload,
    starts) for :meth:`~ankle_estimator.io.bags.StreamWriter.write_many` (``which``: the
    position in ``sizes``, ``len(sizes)`` for an extra message)."""
    n, k = len(block), len(sizes)
    which = np.tile(np.arange(k), n)
    length = np.tile(np.asarray(sizes, np.int64), n)
    times = np.repeat(np.asarray(log_ns, np.int64), k)
    at = np.asarray(extra_at, np.int64)
    which = np.insert(which, (at + 1) * k, k)
    length = np.insert(length, (at + 1) * k, [len(m) for m in extra])
    times = np.insert(times, (at + 1) * k, np.asarray(log_ns, np.int64)[at])
    pieces, done = [], 0
    for i, message in zip(at.tolist(), extra):
        pieces += [block[done:i + 1].tobytes(), bytes(message)]
        done = i + 1
    pieces.append(block[done:].tobytes())
    starts = np.zeros(len(which) + 1, np.int64)
    np.cumsum(length, out=starts[1:])
    return which, times, b''.join(pieces), starts


def read_estimates(path, namespace: str = '', remap: Optional[dict] = None) -> Optional[dict]:
    """The estimates recorded in bag ``path`` (a live node's outputs beside its inputs, or an
    ``ankle_replay`` output): ``{'stamp_ns', 'theta', 'grf_z', 'std_theta', 'std_grf_z'}``
    arrays, one row per ``/ankle/estimate`` message with a ``/grf/estimate`` of the same stamp
    (stds NaN without the ``std`` topics), or None if the bag has no ``/ankle/estimate``.
    ``remap``: {contract output topic: its name in the bag}."""
    from rosbags.rosbag2 import Reader
    from ankle_estimator.io.messages import TYPESTORE
    names = {(remap or {}).get(t) or topic_name(t, namespace): t for t in (
        contract.ANKLE_ESTIMATE, contract.GRF_ESTIMATE, contract.ANKLE_ESTIMATE_STD,
        contract.GRF_ESTIMATE_STD)}
    got = {t: {} for t in names.values()}
    with Reader(path) as reader:
        conns = [x for x in reader.connections if x.topic in names]
        if not conns:               # (no connections given = every message, for rosbags)
            return None
        for conn, _, raw in reader.messages(connections=conns):
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            got[names[conn.topic]][stamp] = msg
    joint, wrench = got[contract.ANKLE_ESTIMATE], got[contract.GRF_ESTIMATE]
    stamps = np.array(sorted(s for s in joint if s in wrench), np.int64)
    if not len(stamps):
        return None
    std_j, std_w = got[contract.ANKLE_ESTIMATE_STD], got[contract.GRF_ESTIMATE_STD]
    nan = float('nan')
    s = stamps.tolist()
    return {'stamp_ns': stamps,
            'theta': np.array([joint[k].position[0] for k in s]),
            'grf_z': np.array([wrench[k].wrench.force.z for k in s]),
            'std_theta': np.array([std_j[k].position[0] if k in std_j else nan for k in s]),
            'std_grf_z': np.array([std_w[k].wrench.force.z if k in std_w else nan for k in s])}


def _name(topic: str, namespace: str) -> str:
    return topic if topic == DIAGNOSTICS_TOPIC else topic_name(topic, namespace)

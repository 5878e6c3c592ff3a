"""ankle_imu_adapt: a bag with a device's own foot and shank IMUs (``sensor_msgs/Imu``, or a shank
IMU and an ankle encoder's JointState) to a bag with the contract's ``/imu`` as well, which
``ankle_replay`` and ``ankle_eval`` then read.

``ankle_imu_adapt IN OUT --foot-mounting-rpy R P Y --shank-mounting-rpy R P Y [--foot-topic T]
[--shank-topic T] [--encoder-topic T] [--encoder-joint NAME] [--encoder-sign -1]
[--vertical-topic T]``

The transform is imu_adapter_node's (:mod:`ankle_estimator.core.imu_adapter`), sample by sample
in the shank's stamp order; each shank message is paired with the foot (encoder) message of the
nearest stamp within ``--pair-tolerance`` (else dropped and counted). The ``/imu`` messages are
logged when their shank message was; every message of IN is copied. Exit codes: 0, 1 for bad
input (one line).
"""
import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from ankle_estimator import contract as c
from ankle_estimator.core.imu_adapter import ImuAdapter, rotation_from_rpy, sample_from_message
from ankle_estimator.interface import one_line
from ankle_estimator.io.messages import TYPESTORE

PROG = 'ankle_imu_adapt'
_T = TYPESTORE.types


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _nearest(stamps: np.ndarray, t: float, tolerance: float) -> int:
    """Index of the stamp nearest ``t`` within ``tolerance``, or -1."""
    if not len(stamps):
        return -1
    i = int(np.clip(np.searchsorted(stamps, t), 1, max(len(stamps) - 1, 1)))
    j = i - 1 if abs(stamps[i - 1] - t) <= abs(stamps[i] - t) else i
    return j if abs(stamps[j] - t) <= tolerance else -1


def adapt_bag(src, dst, adapter: ImuAdapter, foot_topic: str, shank_topic: str,
              encoder_topic: str = '', encoder_joint: str = 'ankle', encoder_sign: float = 1.0,
              vertical_topic: str = '', tolerance_s: float = 0.002) -> dict:
    """Write ``dst`` = ``src`` plus ``/imu`` (module doc); returns the counts."""
    partner_topic = encoder_topic or foot_topic
    wanted = {shank_topic, partner_topic} | ({vertical_topic} if vertical_topic else set())
    series = {t: [] for t in wanted}           # (log_ns, decoded message)
    with Reader(src) as reader:
        topics = {conn.topic for conn in reader.connections}
        if c.IMU in topics:
            raise ValueError(f'{src}: has {c.IMU} already')
        missing = sorted(wanted - topics)
        if missing:
            raise ValueError(f'{src}: no {", ".join(missing)} (topics: {", ".join(sorted(topics))})')
        with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            out = {conn.id: writer.add_connection(conn.topic, conn.msgtype, typestore=TYPESTORE)
                   for conn in reader.connections}
            imu_conn = writer.add_connection(c.IMU, c.TOPIC_TYPES[c.IMU], typestore=TYPESTORE)
            for conn, log_ns, raw in reader.messages():
                writer.write(out[conn.id], log_ns, raw)
                if conn.topic in wanted:
                    series[conn.topic].append((log_ns, TYPESTORE.deserialize_cdr(raw, conn.msgtype)))
            counts = _write_imu(writer, imu_conn, adapter, series, shank_topic, partner_topic,
                                bool(encoder_topic), encoder_joint, encoder_sign, vertical_topic,
                                tolerance_s)
    return counts


def _write_imu(writer, conn, adapter, series, shank_topic, partner_topic, encoder, joint, sign,
               vertical_topic, tolerance) -> dict:
    shanks = sorted(series[shank_topic], key=lambda x: _stamp(x[1]))
    partners = sorted(series[partner_topic], key=lambda x: _stamp(x[1]))
    partner_stamps = np.array([_stamp(m) for _, m in partners])
    verticals = sorted(series.get(vertical_topic, []), key=lambda x: _stamp(x[1]))
    vertical_stamps = np.array([_stamp(m) for _, m in verticals])
    written = unpaired = 0
    for log_ns, msg in shanks:
        shank = sample_from_message(msg)
        j = _nearest(partner_stamps, shank.stamp, tolerance)
        if j < 0:
            unpaired += 1
            continue
        partner = partners[j][1]
        if encoder:
            names = list(partner.name)
            if joint not in names or len(partner.velocity) <= names.index(joint):
                unpaired += 1
                continue
            rate = sign * float(partner.velocity[names.index(joint)])
        else:
            rate = adapter.ankle_rate(sample_from_message(partner), shank)
        vertical = shank
        if vertical_topic:
            k = int(np.searchsorted(vertical_stamps, shank.stamp, side='right')) - 1
            if k < 0:
                unpaired += 1
                continue
            vertical = sample_from_message(verticals[k][1])
        imu = _T['sensor_msgs/msg/Imu'](
            header=_T['std_msgs/msg/Header'](msg.header.stamp, c.IMU_FRAME), orientation=_T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0),
            orientation_covariance=np.array([-1.0] + [0.0] * 8),
            angular_velocity=_T['geometry_msgs/msg/Vector3'](0.0, rate, 0.0),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=_T['geometry_msgs/msg/Vector3'](0.0, 0.0, adapter.vertical(vertical)),
            linear_acceleration_covariance=np.zeros(9))
        writer.write(conn, log_ns, TYPESTORE.serialize_cdr(imu, c.TOPIC_TYPES[c.IMU]))
        written += 1
    return {'imu': written, 'unpaired': unpaired}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0])
    p.add_argument('input', metavar='IN')
    p.add_argument('output', metavar='OUT', help='new bag folder (must not exist)')
    p.add_argument('--foot-topic', default='/foot/imu')
    p.add_argument('--shank-topic', default='/shank/imu')
    p.add_argument('--encoder-topic', default='', help="ankle encoder JointState instead of the foot IMU")
    p.add_argument('--encoder-joint', default='ankle')
    p.add_argument('--encoder-sign', type=float, default=1.0, help='-1 if it counts plantarflexion +')
    p.add_argument('--vertical-topic', default='', help='IMU of the vertical specific force (default: the shank)')
    p.add_argument('--foot-mounting-rpy', type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=('R', 'P', 'Y'),
                   help='the foot sensor frame in the foot frame, roll pitch yaw [rad]')
    p.add_argument('--shank-mounting-rpy', type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=('R', 'P', 'Y'))
    p.add_argument('--gravity-time-constant', type=float, default=1.0, metavar='S')
    p.add_argument('--pair-tolerance', type=float, default=0.002, metavar='S')
    args = p.parse_args(argv)
    if Path(args.output).exists():
        print(f'{PROG}: error: {args.output}: exists already, not overwriting', file=sys.stderr)
        return 1
    try:
        adapter = ImuAdapter(rotation_from_rpy(*args.foot_mounting_rpy),
                             rotation_from_rpy(*args.shank_mounting_rpy),
                             gravity_time_constant_s=args.gravity_time_constant)
        counts = adapt_bag(args.input, args.output, adapter, args.foot_topic, args.shank_topic,
                           args.encoder_topic, args.encoder_joint, args.encoder_sign,
                           args.vertical_topic, args.pair_tolerance)
    except Exception as err:   # noqa: BLE001 -- rosbags' errors have no common base: one line
        shutil.rmtree(args.output, ignore_errors=True)      # it did not exist before
        print(f'{PROG}: error: {one_line(err)}', file=sys.stderr)
        return 1
    print(f'{PROG}: wrote {args.output}: {counts["imu"]} {c.IMU} messages, '
          f'{counts["unpaired"]} shank samples without a partner')
    return 0


if __name__ == '__main__':
    sys.exit(main())

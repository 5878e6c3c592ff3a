"""imu_adapter_node: a device's own IMUs (standard sensor_msgs/Imu) to the contract's ``/imu``.

Subscribes (sensor-data QoS) a shank IMU (``shank/imu``) and either a foot IMU (``foot/imu``) or,
with ``encoder_topic`` set, the ankle encoder's JointState; optionally another IMU for the
vertical specific force (``vertical_topic``, e.g. a pelvis IMU; default the shank's). Publishes
``imu`` once per shank message, with its header stamp: ``angular_velocity.y`` = ankle
dorsiflexion rate, ``linear_acceleration.z`` = vertical specific force,
``orientation_covariance[0] = -1`` (the transform: :mod:`ankle_estimator.core.imu_adapter`).
Shank and foot (encoder) messages are paired by stamp, whichever arrives first: each waits
for its partner within ``pair_tolerance_s`` of its stamp; one still unpaired 0.1 s of stamps
later is dropped and counted (``unpaired``); a message that cannot be used is counted
(``rejected``), never raised.
"""
from collections import deque
import sys

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from ankle_estimator.core.imu_adapter import ImuAdapter, ImuSample, rotation_from_rpy, sample_from_message
from ankle_estimator.interface import one_line
from ankle_estimator.nodes.hybrid_node import SENSOR_QOS
from ankle_estimator.ros.runtime import init_ros, make_executor, spin_until_stopped

NODE_NAME = 'imu_adapter_node'
QUEUE = 64         # messages of each side kept while waiting for their partner
STALE_S = 0.1      # [s] of stamps after which an unpaired message is dropped
PARAMETERS = {
    'foot_topic': 'foot/imu', 'shank_topic': 'shank/imu',
    'encoder_topic': '',             # '' = the foot IMU gives the ankle rate
    'encoder_joint': 'ankle', 'encoder_sign': 1.0,      # -1: the encoder counts plantarflexion +
    'vertical_topic': '',            # '' = the shank IMU's vertical specific force
    'foot_mounting_rpy': [0.0, 0.0, 0.0],    # sensor frame in the foot frame, roll pitch yaw [rad]
    'shank_mounting_rpy': [0.0, 0.0, 0.0],
    'gravity_time_constant_s': 1.0,  # without orientation: the gravity estimate's time constant
    'pair_tolerance_s': 0.002,       # foot/encoder stamp this close to the shank's [s] (< half a period)
    'frame_id': 'imu',
}


class ImuAdapterNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = {name: self.declare_parameter(name, default).value for name, default in PARAMETERS.items()}
        self.params = p
        for name in ('foot_mounting_rpy', 'shank_mounting_rpy'):
            if len(p[name]) != 3:
                raise ValueError(f"parameter '{name}': expected [roll, pitch, yaw] in rad, got {p[name]}")
        self.adapter = ImuAdapter(rotation_from_rpy(*p['foot_mounting_rpy']),
                                  rotation_from_rpy(*p['shank_mounting_rpy']),
                                  gravity_time_constant_s=p['gravity_time_constant_s'])
        self._partners = deque(maxlen=QUEUE)  # (stamp, foot ImuSample or encoder velocity)
        self._shanks = deque(maxlen=QUEUE)    # (ImuSample, header stamp) waiting for a partner
        self._vertical = None             # latest ImuSample of vertical_topic
        self.published = self.unpaired = self.rejected = 0
        self._pub = self.create_publisher(Imu, 'imu', SENSOR_QOS)
        self.create_subscription(Imu, p['shank_topic'], self._on_shank, SENSOR_QOS)
        if p['encoder_topic']:
            self.create_subscription(JointState, p['encoder_topic'], self._on_encoder, SENSOR_QOS)
        else:
            self.create_subscription(Imu, p['foot_topic'], self._on_foot, SENSOR_QOS)
        if p['vertical_topic']:
            self.create_subscription(Imu, p['vertical_topic'], self._on_vertical, SENSOR_QOS)

    def _on_foot(self, msg: Imu):
        try:
            foot = sample_from_message(msg)
        except ValueError:
            self.rejected += 1
            return
        self._partners.append((foot.stamp, foot))
        self._pair()

    def _on_encoder(self, msg: JointState):
        try:
            i = list(msg.name).index(self.params['encoder_joint'])
            self._partners.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                   float(msg.velocity[i])))
        except (ValueError, IndexError):
            self.rejected += 1            # no such joint, or no velocity
            return
        self._pair()

    def _on_vertical(self, msg: Imu):
        self._vertical = sample_from_message(msg)

    def _on_shank(self, msg: Imu):
        try:
            self._shanks.append((sample_from_message(msg), msg.header.stamp))
        except ValueError:
            self.rejected += 1
            return
        self._pair()

    def _pair(self):
        """Publish every waiting shank sample whose partner has come; drop the stale ones."""
        tolerance = self.params['pair_tolerance_s']
        newest = max([s.stamp for s, _ in self._shanks] + [p[0] for p in self._partners])
        for item in list(self._shanks):
            shank = item[0]
            partner = min(self._partners, key=lambda p: abs(p[0] - shank.stamp), default=None)
            if partner is not None and abs(partner[0] - shank.stamp) > tolerance:
                partner = None
            if partner is not None:
                self._shanks.remove(item)
                self._publish(shank, item[1], partner[1])
            elif newest - shank.stamp > STALE_S:
                self._shanks.remove(item)
                self.unpaired += 1
        while self._partners and newest - self._partners[0][0] > STALE_S:
            self._partners.popleft()

    def _publish(self, shank: ImuSample, stamp, partner):
        vertical = self._vertical if self.params['vertical_topic'] else shank
        if vertical is None:
            self.unpaired += 1
            return
        if isinstance(partner, ImuSample):
            rate = self.adapter.ankle_rate(partner, shank)
        else:
            rate = self.params['encoder_sign'] * partner
        out = Imu()
        out.header.stamp, out.header.frame_id = stamp, self.params['frame_id']
        out.orientation.w = 1.0
        out.orientation_covariance[0] = -1.0
        out.angular_velocity.y = rate
        out.linear_acceleration.z = self.adapter.vertical(vertical)
        self._pub.publish(out)
        self.published += 1


def main(argv=None) -> int:
    """Console entry point: 0 after SIGINT/SIGTERM, 2 for a bad parameter or argument."""
    args = sys.argv[1:] if argv is None else list(argv)
    if '-h' in args or '--help' in args:
        print(__doc__ + '\nParameters (defaults): ' + ', '.join(f'{k} = {v!r}' for k, v in PARAMETERS.items()))
        return 0
    stop = init_ros(NODE_NAME, args[args.index('--ros-args'):] if '--ros-args' in args else [])
    if stop is None:
        return 2
    try:
        try:
            node = ImuAdapterNode()
        except Exception as exc:   # noqa: BLE001 -- bad parameters: one line
            print(f'{NODE_NAME}: {one_line(exc)}', file=sys.stderr)
            return 2
        return spin_until_stopped(make_executor(node), node, stop)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())

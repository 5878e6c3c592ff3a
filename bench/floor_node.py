"""The executor floor of hybrid_node: a node that only receives its four input topics.

Subscribes raw to imu, grf, knee/joint_states and emg with hybrid_node's QoS and callbacks
that do nothing, on the same EventsExecutor, and offers (never publishes) /ankle/estimate so
that bench_node.py sees it come up. Its CPU per sample is what rclpy and Fast DDS cost for the
inputs alone: no estimator node on this executor can use less.

    .venv/bin/python bench/floor_node.py      (stopped by SIGINT)
"""
import signal
import sys

import rclpy
from sensor_msgs.msg import JointState

from ankle_estimator.nodes.hybrid_node import MSG_TYPES, SENSOR_QOS, TOPICS
from ankle_estimator.ros.runtime import make_executor


def main() -> int:
    rclpy.init()
    node = rclpy.create_node('floor_node')
    for sensor, kind in MSG_TYPES.items():
        node.create_subscription(kind, TOPICS[sensor], lambda data: None, SENSOR_QOS, raw=True)
    node.create_publisher(JointState, 'ankle/estimate', 10)
    executor = make_executor(node)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""The naive baseline of bench_node.py: what a straightforward rclpy estimator node does.

rclpy's SingleThreadedExecutor; every message deserialized into a Python object; per IMU sample
the latest value of every other sensor (no stamp matching), filterpy's UnscentedKalmanFilter
(the project's UKF estimator with ``ukf_backend='filterpy'``) and one step of a torch LSTM of
the paper's size (2 x 50, state carried), then new output messages built and published.

It is a *timing* baseline: the LSTM has random weights of the right shape (its output is not
used), the estimate published is the UKF's. It reports its compute time per sample (UKF + LSTM
step) on /diagnostics with the same keys as hybrid_node, so that bench_node.py reads both alike.

    .venv/bin/python bench/naive_node.py      (SIGINT/SIGTERM stops it)
"""
import math
import sys
import time

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float32MultiArray, Float64MultiArray, MultiArrayDimension

from ankle_estimator.contract import G
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.interface import Measurement
from ankle_estimator.core.lstm.model import AnkleLSTM
from ankle_estimator.nodes.timing import DurationStats

N_FEATURES = 10      # gyro, acc, 3 force, knee, 4 EMG


class NaiveNode(Node):
    def __init__(self):
        super().__init__('naive_node')
        self.ukf = make_estimator('ukf', ukf_backend='filterpy')
        torch.manual_seed(0)
        torch.set_num_threads(1)
        self.lstm = AnkleLSTM(N_FEATURES).eval()
        self.lstm_state = None
        self.latest = {}
        self.stats, self.cpu_stats = DurationStats(), DurationStats()
        self.published = 0
        for topic, kind in (('grf', WrenchStamped), ('knee/joint_states', JointState),
                            ('emg', Float32MultiArray)):
            self.create_subscription(kind, topic,
                                     lambda msg, t=topic: self.latest.__setitem__(t, msg),
                                     qos_profile_sensor_data)
        self.create_subscription(Imu, 'imu', self.on_imu, qos_profile_sensor_data)
        self.pub_joint = self.create_publisher(JointState, 'ankle/estimate', 50)
        self.pub_wrench = self.create_publisher(WrenchStamped, 'grf/estimate', 50)
        self.pub_cov = self.create_publisher(Float64MultiArray, 'ankle/estimate/covariance', 50)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self.diagnostics)

    def on_imu(self, msg):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        m = Measurement(stamp=msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                        gyro_y=msg.angular_velocity.y, acc_z=msg.linear_acceleration.z)
        grf, knee, emg = (self.latest.get(t) for t in ('grf', 'knee/joint_states', 'emg'))
        if grf is not None:
            w = grf.wrench
            m.grf_z, m.grf_x, m.grf_torque_y = w.force.z, w.force.x, w.torque.y
        if knee is not None and 'knee' in knee.name:
            m.knee = knee.position[list(knee.name).index('knee')]
        if emg is not None and len(emg.data) == 4:
            m.emg = np.array(emg.data)
        est = self.ukf.step(m)
        weight = 700.0     # [N], a nominal body weight to scale the forces
        x = torch.tensor([[[m.gyro_y, m.acc_z / G, (m.grf_z or 0.0) / weight,
                            (m.grf_x or 0.0) / weight, (m.grf_torque_y or 0.0) / weight,
                            m.knee or 0.0, *(m.emg if m.emg is not None else (0.0,) * 4)]]],
                         dtype=torch.float32)
        with torch.no_grad():
            _, _, self.lstm_state = self.lstm(x, self.lstm_state)
        self.stats.record_ns(time.perf_counter_ns() - t0)
        self.cpu_stats.record_ns(time.thread_time_ns() - c0)
        if not all(math.isfinite(v) for v in (est.theta, est.theta_dot, est.grf_z, est.torque)):
            return
        joint = JointState(name=['ankle'], position=[est.theta], velocity=[est.theta_dot],
                           effort=[est.torque])
        joint.header.stamp = msg.header.stamp
        wrench = WrenchStamped()
        wrench.header.stamp, wrench.header.frame_id = msg.header.stamp, 'ankle'
        wrench.wrench.force.z, wrench.wrench.torque.y = est.grf_z, est.torque
        cov = Float64MultiArray(data=est.covariance.ravel().tolist())
        cov.layout.dim = [MultiArrayDimension(label='row', size=3, stride=9),
                          MultiArrayDimension(label='col', size=3, stride=3)]
        self.pub_cov.publish(cov)
        self.pub_joint.publish(joint)
        self.pub_wrench.publish(wrench)
        self.published += 1

    def diagnostics(self):
        values = {'estimator': 'naive (filterpy UKF + torch LSTM)',
                  'estimates_published': self.published, **self.stats.roll('compute'),
                  **self.cpu_stats.roll('compute_cpu')}
        out = DiagnosticArray()
        out.header.stamp = self.get_clock().now().to_msg()
        out.status.append(DiagnosticStatus(
            level=DiagnosticStatus.OK, name=f'{self.get_name()}: estimator', message='ok',
            hardware_id=self.get_name(),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()]))
        self.pub_diag.publish(out)


def main() -> int:
    rclpy.init()
    node = NaiveNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

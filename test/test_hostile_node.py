"""Issue 17, hostile input to a live hybrid_node: non-finite output reported as ERROR with its
cause (item 1), /diagnostics on period after a burst under the default EventsExecutor (3),
bad settings refused with exit 2 (1, 6, 8), Ctrl-C while it starts (11), a wrong frame named
with the expected one (12), two nodes of one name (14). ROS domain ids 20-29, localhost
discovery. (test_hostile_input.py has the replay's side.)"""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float32MultiArray  # noqa: E402

from ankle_estimator.nodes.hybrid_node import HybridNode  # noqa: E402
from test_file_errors import error_lines, refusing_env, run_all  # noqa: E402
from test_hostile_input import interrupt_while_importing  # noqa: E402
from test_hybrid_node import EchoEstimator, Rig  # noqa: E402

pytestmark = pytest.mark.ros
BIN = Path(sys.executable).parent


def _env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def _estimator_status(rig, until=lambda status: True, timeout: float = 5.0) -> dict:
    """The estimator status of the first fresh /diagnostics for which ``until`` holds."""
    end = time.monotonic() + timeout
    while True:
        rig.fresh_diagnostics()
        status = rig.status('estimator')
        if until(status) or time.monotonic() > end:
            return status


# ------------------------------------------------------------------------------ item 1
def test_non_finite_estimates_are_an_error_with_the_cause():
    rig = Rig(domain_id=20, diagnostics_period_s=0.2, publish_markers=False)
    try:
        for k in range(20):
            rig.sample(k, gyro=8.0, wait=False)        # the echo estimator returns NaN
            rig.spin_until(lambda: False, 0.01)
        rig.spin_until(lambda: rig.node._nonfinite == 20, 3.0)
        status = _estimator_status(rig, lambda s: int(s['nonfinite_estimates']) == 20)
        assert not rig.estimates and status['level'] == 2, status        # ERROR
        assert 'no estimate from' in status['message'] and 'not finite' in status['message']
        for k in range(20, 40):                         # healthy again: no longer an error
            assert rig.sample(k)
        status = _estimator_status(rig, lambda s: int(s['estimates_published']) == 20)
        assert 'not finite' not in status['message'], status
    finally:
        rig.close()


NODE_REFUSALS = {   # name -> (-p arguments, text of the one line)
    'nan setting': (['filter.theta_eq_rad:=.nan'], 'theta_eq_rad = nan is outside'),
    'factory name': (['filter.body_mass_kg:=70.0'], "'filter.body_mass_kg': not an estimator "
                                                     "parameter; set the node parameter"),
    'filter.name': (['filter.name:=ukf'], "'filter.name': not an estimator parameter"),
    'huge wait': (['max_wait_s:=1e300'], "parameter 'max_wait_s': must be <= 1"),
    'tiny marker rate': (['marker_rate_hz:=1e-300'], "parameter 'marker_rate_hz': must be >= 0.1"),
    'huge period': (['diagnostics_period_s:=1e300'], "'diagnostics_period_s': must be <= 3600"),
    'big integer': (['max_wait_s:=99999999999999999999999'], "'max_wait_s': must be <= 1"),
    'stuck once': (['filter.stuck_repeats:=1'], 'stuck_repeats = 1 is outside'),
}


def test_bad_settings_stop_the_node_with_one_line_and_exit_2():
    commands = {name: [str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=ukf',
                       *[a for p in params for a in ('-p', p)]]
                for name, (params, _) in NODE_REFUSALS.items()}
    for name, (rc, out, err) in run_all(commands, env=refusing_env(22), timeout=60).items():
        lines = error_lines(err)
        assert rc == 2 and len(lines) == 1 and NODE_REFUSALS[name][1] in lines[0], (name, err)


# ------------------------------------------------------------------------------ item 3
class Source:
    """Publishes the contract's sensor topics (deep queues: a burst is delivered whole) and
    records when /diagnostics arrive, spun on a thread of its own."""

    def __init__(self, domain: int):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('burst_source', context=self.context)
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=10000)
        self.pub = {'imu': self.node.create_publisher(Imu, 'imu', qos),
                    'grf': self.node.create_publisher(WrenchStamped, 'grf', qos),
                    'knee': self.node.create_publisher(JointState, 'knee/joint_states', qos),
                    'emg': self.node.create_publisher(Float32MultiArray, 'emg', qos)}
        self.diagnostics, self.estimates = [], [0]
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diagnostics.append(time.monotonic()), 100)
        self.node.create_subscription(JointState, 'ankle/estimate', self._count, 1000)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self._spin_forever, daemon=True)
        self._spin.start()

    def _count(self, msg):
        self.estimates[0] += 1

    def _spin_forever(self):
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.01)
            except Exception:   # noqa: BLE001 -- shutting down
                return

    def sample(self):
        t = time.time() - 0.01
        sec, ns = int(t), int((t - int(t)) * 1e9)
        w = WrenchStamped()
        w.header.stamp.sec, w.header.stamp.nanosec, w.header.frame_id = sec, ns, 'ankle'
        w.wrench.force.z = 600.0
        j = JointState(name=['knee'], position=[0.3])
        j.header.stamp.sec, j.header.stamp.nanosec = sec, ns
        m = Imu()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, ns, 'imu'
        m.angular_velocity.y, m.linear_acceleration.z = 0.1, 9.8
        m.orientation_covariance[0] = -1.0
        self.pub['grf'].publish(w)
        self.pub['knee'].publish(j)
        self.pub['emg'].publish(Float32MultiArray(data=[.1, .2, .3, .4]))
        self.pub['imu'].publish(m)

    def live(self, seconds: float, rate_hz: float = 200.0):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.sample()
            time.sleep(1.0 / rate_hz)

    def close(self):
        rclpy.shutdown(context=self.context)
        self._spin.join(5)
        self.node.destroy_node()


def test_diagnostics_keep_their_period_after_a_burst_with_the_events_executor():
    """2 s live at 200 Hz, a burst of 5000 samples, 4 s live: /diagnostics (period 0.5 s)
    keep coming after the burst (before issue 17 they stopped for 7+ s)."""
    domain = 21
    source = Source(domain)
    node = subprocess.Popen([str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=ukf',
                             '-p', 'diagnostics_period_s:=0.5', '-p', 'executor:=events'],
                            env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        end = time.monotonic() + 30
        while source.node.count_subscribers('imu') < 1 and time.monotonic() < end:
            time.sleep(0.05)
        source.live(2.0)
        for _ in range(5000):
            source.sample()
        after = time.monotonic()
        source.live(4.0)
        late = [t for t in source.diagnostics if t > after + 1.0]
        gaps = [b - a for a, b in zip(late, late[1:])]
        assert source.estimates[0] > 1000
        assert len(late) >= 4 and max(gaps, default=9) < 1.6, (len(late), gaps)
    finally:
        node.send_signal(signal.SIGINT)
        out = node.communicate(timeout=30)[0]
        source.close()
    assert node.returncode == 0 and 'Traceback' not in out, out


# ------------------------------------------------------------------------------ item 11
def test_ctrl_c_while_the_node_starts_is_a_clean_exit():
    for marker in ('_rclpy_pybind11', '_multiarray_umath'):    # rclpy, then numpy imported
        rc, out, err = interrupt_while_importing([str(BIN / 'hybrid_node')], marker, _env(23))
        assert rc == 0 and 'Traceback' not in err + out, (marker, err)


# ------------------------------------------------------------------------------ item 12
def test_a_wrong_frame_is_named_and_the_healthy_sensors_are_not_blamed(capfd):
    rig = Rig(domain_id=24, diagnostics_period_s=0.2, publish_markers=False)
    try:
        for k in range(30):
            rig.sample(k, imu_frame='imu_link', wait=False)
            rig.spin_until(lambda: False, 0.005)
        rig.spin_until(lambda: rig.node._assembler.imu_received == 30, 3.0)
        status = _estimator_status(rig, lambda s: rig.status('imu')['received'] == '30')
        imu = rig.status('imu')
        assert imu['level'] == 2 and imu['message'].endswith(
            "all 30 rejected: frame_id 'imu_link', expected 'imu'"), imu
        assert status['level'] == 2 and "frame_id 'imu_link', expected 'imu'" in status['message']
        assert 'grf' not in status['message'] and 'knee' not in status['message'], status
        for k in range(30, 130):          # 0.1 s of stamps: the force sensor times out
            assert rig.sample(k, grf_frame='base_link')
        status = _estimator_status(rig)
        grf = rig.status('grf')
        assert grf['level'] == 1 and grf['last_reason'] == \
            "frame_id 'base_link', expected 'ankle'", grf
        assert "grf timed out (last rejected: frame_id 'base_link'" in status['message'], status
        log = capfd.readouterr().err
        assert "/imu: all 30 messages since the last diagnostics rejected: frame_id 'imu_link', " \
            "expected 'imu'" in log or "/imu: all" in log and "'imu_link'" in log, log
        assert "/grf: all" in log and "frame_id 'base_link', expected 'ankle'" in log, log
    finally:
        rig.close()


# ------------------------------------------------------------------------------ item 14
def test_two_nodes_of_one_name_are_reported():
    context = Context()
    rclpy.init(context=context, domain_id=25)
    params = [Parameter('diagnostics_period_s', value=0.2), Parameter('publish_markers', value=False)]
    a = HybridNode(estimator=EchoEstimator(), node_name='twin', context=context,
                   parameter_overrides=params)
    b = HybridNode(estimator=EchoEstimator(), node_name='twin', context=context,
                   parameter_overrides=params)
    io = rclpy.create_node('twin_checker', context=context)
    seen = []
    io.create_subscription(DiagnosticArray, '/diagnostics', seen.append, 50)
    executor = SingleThreadedExecutor(context=context)
    for n in (a, b, io):
        executor.add_node(n)
    try:
        def clash():
            return any('2 nodes named /twin' in s.message for d in seen for s in d.status
                       if s.name.endswith(': estimator'))
        end = time.monotonic() + 10
        while not clash() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert clash()
    finally:
        executor.shutdown()
        for n in (a, b, io):
            n.destroy_node()
        rclpy.shutdown(context=context)

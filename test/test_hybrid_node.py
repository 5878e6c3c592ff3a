"""hybrid_node, launch-free: in one process with rclpy executors (a test double estimator, the
test publishing the sensors itself), and as subprocesses (sim_node + hybrid_node + a checker;
parameter errors; clean shutdown). ROS domain ids 60, 70, 71, 95 (conftest.py has the map)."""
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float32MultiArray, Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ankle_estimator.nodes.hybrid_node import SENSOR_QOS, HybridNode  # noqa: E402
from ankle_estimator.interface import Estimate  # noqa: E402

pytestmark = pytest.mark.ros
BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
DT = 0.001
#: sim_node's subjects come from the training cohort (seed 0); the shipped models were trained on
#: its subjects 0-25 (and a 52-subject trial run on 0-51), so index 60 is one none of them saw
UNSEEN_SUBJECT = 60


class EchoEstimator:
    """Test double: echoes what it was given, so the test sees what the node fused.
    theta = knee (or 0), theta_dot = gyro (or 0), F_z = grf (or -1 when absent). A gyro of
    7.0 raises, a gyro of 8.0 returns NaN."""
    name = 'echo'

    def __init__(self):
        self.resets = 0
        self.steps = []

    def reset(self):
        self.resets += 1

    def step(self, m):
        if m.gyro_y == 7.0:
            raise RuntimeError('echo estimator failure')
        self.steps.append(m)
        theta = math.nan if m.gyro_y == 8.0 else (m.knee or 0.0)
        return Estimate(stamp=m.stamp, theta=theta, theta_dot=m.gyro_y or 0.0,
                        grf_z=-1.0 if m.grf_z is None else m.grf_z, torque=0.05 * (m.grf_z or 0.0),
                        covariance=np.diag([1.0, 2.0, 3.0]))


class NodeRig:
    """A HybridNode and a source/sink node ``io`` in one process and one context, spun by a
    SingleThreadedExecutor; ``io`` records the node's estimates, F_z, covariances and diagnostics
    (queues of ``depth``). ``params``: the node's parameters. Subclasses add the publishers."""

    def __init__(self, domain_id: int, io_name: str, depth: int, estimator=None, params=None):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = HybridNode(estimator=estimator, context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in (params or {}).items()])
        self.io = rclpy.create_node(io_name, context=self.context)
        self.estimates, self.wrenches, self.covariances, self.diagnostics = [], [], [], []
        self.joint_stds, self.wrench_stds = [], []
        for kind, topic, sink, size in (
                (JointState, 'ankle/estimate/std', self.joint_stds, depth),
                (WrenchStamped, 'grf/estimate/std', self.wrench_stds, depth),
                (JointState, 'ankle/estimate', self.estimates, depth),
                (WrenchStamped, 'grf/estimate', self.wrenches, depth),
                (Float64MultiArray, 'ankle/estimate/covariance', self.covariances, depth),
                (DiagnosticArray, '/diagnostics', self.diagnostics, 100)):
            self.io.create_subscription(kind, topic, sink.append, size)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.io)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.io.destroy_node()
        rclpy.shutdown(context=self.context)

    def spin_until(self, done, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True


class Rig(NodeRig):
    """HybridNode + a source/sink node in one process; publishes samples and waits for results."""

    def __init__(self, domain_id: int, **params):
        self.estimator = EchoEstimator()
        super().__init__(domain_id, 'rig', 100, estimator=self.estimator, params=params)
        self.pub = {'imu': self.io.create_publisher(Imu, 'imu', SENSOR_QOS),
                    'grf': self.io.create_publisher(WrenchStamped, 'grf', SENSOR_QOS),
                    'knee': self.io.create_publisher(JointState, 'knee/joint_states', SENSOR_QOS),
                    'emg': self.io.create_publisher(Float32MultiArray, 'emg', SENSOR_QOS)}
        self.markers = []
        self.io.create_subscription(MarkerArray, 'ankle/markers', self.markers.append, 10)
        self.t0 = time.time() - 2.0
        self.spin_until(lambda: self.io.count_subscribers('imu') > 0, 5.0)
        self.spin_until(lambda: self.io.count_publishers('ankle/estimate') > 0, 5.0)

    def stamp(self, k: int):
        t = self.t0 + k * DT
        sec = int(t)
        return sec, int(round((t - sec) * 1e9)) % 1_000_000_000

    def sample(self, k: int, gyro=0.5, acc=9.8, grf=700.0, knee=0.3, emg=(.1, .2, .3, .4),
               imu_frame='imu', grf_frame='ankle', knee_names=('knee',), wait=True,
               timeout=3.0) -> bool:
        """Publish sample ``k`` (None = leave that sensor out); wait for its estimate."""
        sec, ns = self.stamp(k)
        if grf is not None:
            w = WrenchStamped()
            w.header.stamp.sec, w.header.stamp.nanosec, w.header.frame_id = sec, ns, grf_frame
            w.wrench.force.z, w.wrench.torque.y = float(grf), 0.05 * float(grf)
            self.pub['grf'].publish(w)
        if knee is not None:
            j = JointState(name=list(knee_names), position=[float(knee)] * len(knee_names))
            j.header.stamp.sec, j.header.stamp.nanosec = sec, ns
            self.pub['knee'].publish(j)
        if emg is not None:
            self.pub['emg'].publish(Float32MultiArray(data=list(emg)))
        m = Imu()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, ns, imu_frame
        m.angular_velocity.y, m.linear_acceleration.z = float(gyro), float(acc)
        m.orientation_covariance[0] = -1.0
        n = len(self.estimates)
        self.pub['imu'].publish(m)
        if not wait:
            return False
        return self.spin_until(lambda: len(self.estimates) > n, timeout)

    def fresh_diagnostics(self):
        """Wait for a /diagnostics message made after every estimate received here (one that
        arrives after this call may have been made before the last sample, on a busy machine)."""
        n = len(self.diagnostics)
        assert self.spin_until(lambda: len(self.diagnostics) > n and int(
            self.status('estimator')['estimates_published']) == len(self.estimates), 5.0)

    def status(self, name: str) -> dict:
        """Level, message and values of status ``name`` in the latest /diagnostics."""
        for s in self.diagnostics[-1].status:
            if s.name.endswith(': ' + name):
                return {'level': s.level[0], 'message': s.message,
                        **{kv.key: kv.value for kv in s.values}}
        raise KeyError(name)


@pytest.fixture
def rig(request):
    params = getattr(request, 'param', {})
    r = Rig(domain_id=60, diagnostics_period_s=0.1,
            marker_rate_hz=50.0, **params)
    yield r
    r.close()


def _seconds(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def test_one_estimate_per_imu_sample_with_its_stamp_and_all_outputs(rig):
    for k in range(30):
        assert rig.sample(k, grf=600.0 + k), k
    assert len(rig.estimates) == 30
    for k, est in enumerate(rig.estimates):
        sec, ns = rig.stamp(k)
        assert (est.header.stamp.sec, est.header.stamp.nanosec) == (sec, ns)
        assert list(est.name) == ['ankle'] and est.velocity[0] == 0.5
    rig.spin_until(lambda: len(rig.wrenches) == 30 and len(rig.covariances) == 30, 1.0)
    # once their rates are known (two samples), the sample's own readings are fused with it
    # (the node holds the IMU sample for the sensors due at its stamp), or, arriving after the
    # node stopped waiting, with the next sample (a few may on a busy machine: 90 % must be own)
    fz = [w.wrench.force.z for w in rig.wrenches]
    assert all(fz[k] in (600.0 + k, 600.0 + k - 1, -1.0) for k in range(2, 30)), fz
    assert sum(fz[k] == 600.0 + k for k in range(2, 30)) >= 0.9 * 28, fz
    assert sum(e.position[0] == pytest.approx(0.3) for e in rig.estimates[2:]) >= 0.9 * 28
    assert all(w.header.frame_id == 'ankle' for w in rig.wrenches)
    assert [_seconds(w.header) for w in rig.wrenches] == [_seconds(e.header) for e in rig.estimates]
    cov = rig.covariances[-1]
    assert [(d.label, d.size, d.stride) for d in cov.layout.dim] == [('row', 3, 9), ('col', 3, 3)]
    np.testing.assert_allclose(np.reshape(cov.data, (3, 3)), np.diag([1.0, 2.0, 3.0]))
    # the standard deviations, on stamped messages with their estimate's header
    rig.spin_until(lambda: len(rig.joint_stds) == 30 and len(rig.wrench_stds) == 30, 1.0)
    assert [s.header for s in rig.joint_stds] == [e.header for e in rig.estimates]
    assert [s.header for s in rig.wrench_stds] == [w.header for w in rig.wrenches]
    assert all(list(s.name) == ['ankle'] and list(s.effort) == [] for s in rig.joint_stds)
    assert {(s.position[0], s.velocity[0], w.wrench.force.z)
            for s, w in zip(rig.joint_stds, rig.wrench_stds)} == {(1.0, 2.0 ** 0.5, 3.0 ** 0.5)}
    assert rig.spin_until(lambda: rig.markers, 1.0)
    rig.fresh_diagnostics()
    parts = {m.id: m for m in rig.markers[-1].markers}
    assert len(parts) == 4 and len(parts[2].points) == 4        # foot triangle
    assert parts[3].action == parts[3].ADD                      # 600 N: the GRF arrow is drawn
    est = rig.status('estimator')
    assert est['estimator'] == 'echo' and int(est['estimates_published']) == 30
    assert 0 < float(est['compute_total_p50_us']) <= float(est['compute_total_p99_us'])


def test_bad_messages_are_rejected_counted_and_never_stop_the_node(rig):
    for k in range(5):                 # rates known: each sample waits for its own readings
        assert rig.sample(k)
    k = 5
    for bad in (dict(grf=math.nan), dict(grf=-1e6), dict(grf_frame='map'),
                dict(knee_names=('hip', 'ankle')), dict(emg=(0.1, 0.2)), dict(gyro=1e4)):
        assert rig.sample(k, **bad), bad
        k += 1
    assert not rig.sample(k, imu_frame='base_link', timeout=0.5)   # an IMU sample we cannot use
    k += 1
    assert not rig.sample(k, gyro=7.0, timeout=0.5)            # estimator raised: skipped
    k += 1
    assert not rig.sample(k, gyro=8.0, timeout=0.5)            # NaN estimate: not published
    k += 1
    for _ in range(5):
        assert rig.sample(k), k
        k += 1
    assert all(math.isfinite(e.position[0]) for e in rig.estimates)
    steps = rig.estimator.steps[5:]
    assert steps[0].grf_z is None and steps[1].grf_z is None and steps[2].grf_z is None
    assert steps[3].knee is None and steps[4].emg is None and steps[5].gyro_y is None
    assert steps[0].knee == 0.3 and steps[3].grf_z == 700.0 and steps[5].acc_z == 9.8
    assert steps[-1].grf_z == 700.0 and steps[-1].knee == 0.3 and steps[-1].emg is not None
    assert rig.estimator.resets >= 2                           # after the failure and the NaN
    rig.fresh_diagnostics()
    est, grf = rig.status('estimator'), rig.status('grf')
    assert int(est['callback_errors']) == 1 and 'RuntimeError' in est['last_error']
    assert int(est['nonfinite_estimates']) == 1 and int(est['samples_skipped']) == 3
    assert int(grf['rejected']) == 3 and grf['last_reason']
    assert int(rig.status('knee')['rejected']) == 1 and int(rig.status('emg')['rejected']) == 1
    assert int(rig.status('imu')['rejected']) == 2


def test_a_sensor_that_stops_is_left_out_reported_and_used_again(rig, capfd):
    k = 0
    for _ in range(20):
        assert rig.sample(k)
        k += 1
    for _ in range(80):                                        # 80 ms without the force sensor
        assert rig.sample(k, grf=None)
        k += 1
    rig.fresh_diagnostics()
    assert rig.status('grf')['message'] == 'timed out'
    assert rig.status('estimator')['level'] == 1               # WARN
    for _ in range(20):
        assert rig.sample(k)
        k += 1
    rig.fresh_diagnostics()
    assert rig.status('grf')['message'] == 'ok' and int(rig.status('grf')['dropouts']) == 1
    fz = [m.grf_z for m in rig.estimator.steps]
    # (each first sample after a start or a return may miss its own reading: it arrives with
    # or after the IMU message, and the sensor is waited for only while it is live; a reading
    # taken after the node stopped waiting goes to the next sample: 90 % must be on time)
    assert fz[21:100] == [None] * 79 and set(fz[1:21] + fz[101:]) <= {700.0, None}
    assert fz[1:20].count(700.0) >= 17 and fz[101:].count(700.0) >= 17
    # and the console says so: a warning naming the topic when it times out, a line when back
    err = capfd.readouterr().err
    assert err.count('grf timed out') == 1 and 'on /grf; estimating without it' in err
    assert err.count('grf is back after 0.0') == 1


def test_with_only_the_imu_the_node_keeps_publishing(rig):
    for k in range(40):
        assert rig.sample(k, grf=None, knee=None, emg=None), k
    assert len(rig.estimates) == 40
    rig.fresh_diagnostics()
    assert rig.status('grf')['message'] == 'never received'
    assert rig.status('imu')['message'] == 'ok'


def test_backward_time_jump_resets_the_estimator(rig):
    for k in range(10):
        assert rig.sample(k)
    resets = rig.estimator.resets
    rig.t0 -= 5.0                                              # a looped bag / restarted clock
    assert rig.sample(10)
    assert rig.estimator.resets == resets + 1
    rig.fresh_diagnostics()
    assert int(rig.status('estimator')['time_jumps']) == 1


def test_a_burst_of_samples_gets_one_estimate_each(rig):
    for k in range(5):
        assert rig.sample(k)
    for k in range(5, 105):                 # 100 samples at once (10x the rate and more)
        rig.sample(k, wait=False)
    assert rig.spin_until(lambda: len(rig.estimates) == 105, 20.0), len(rig.estimates)
    stamps = [(e.header.stamp.sec, e.header.stamp.nanosec) for e in rig.estimates]
    assert stamps == [rig.stamp(k) for k in range(105)]


@pytest.mark.parametrize('rig', [{'input_case': 'II'}], indirect=True)
def test_input_case_subscribes_only_its_sensors(rig):
    assert rig.io.count_subscribers('grf') == 0
    assert rig.io.count_subscribers('knee/joint_states') == 1
    for k in range(5):
        assert rig.sample(k)
    assert all(m.grf_z is None for m in rig.estimator.steps)
    assert all(m.knee == 0.3 for m in rig.estimator.steps[2:])
    rig.fresh_diagnostics()
    assert rig.status('grf')['message'] == 'disabled'


@pytest.mark.parametrize('rig', [{'publish_uncertainty': False}], indirect=True)
def test_without_uncertainty_only_the_estimates_are_published(rig):
    """publish_uncertainty false: the std and covariance topics are not even advertised; every
    sample still gets its estimate and F_z, stamped as before."""
    for topic in ('ankle/estimate/std', 'grf/estimate/std', 'ankle/estimate/covariance'):
        assert rig.io.count_publishers(topic) == 0, topic
    assert rig.io.count_publishers('grf/estimate') == 1
    for k in range(10):
        assert rig.sample(k), k
    assert rig.spin_until(lambda: len(rig.wrenches) == 10, 1.0)
    assert [_seconds(w.header) for w in rig.wrenches] == [_seconds(e.header) for e in rig.estimates]
    assert [(e.header.stamp.sec, e.header.stamp.nanosec) for e in rig.estimates] == \
        [rig.stamp(k) for k in range(10)]
    assert rig.joint_stds == rig.wrench_stds == rig.covariances == []


# ------------------------------------------------------------------------------ subprocesses
def _env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def _start_node(domain: int, *ros_args) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / 'hybrid_node'), '--ros-args', *ros_args], env=_env(domain),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class Checker:
    """In-process graph observer and recorder for the subprocess tests."""

    def __init__(self, domain: int):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('checker', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.data = {}

    def record(self, topic: str, kind, qos=SENSOR_QOS):
        self.data[topic] = []
        self.node.create_subscription(kind, topic, self.data[topic].append, qos)

    def spin_until(self, done, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _stop(proc: subprocess.Popen, sig=signal.SIGINT) -> int:
    proc.send_signal(sig)
    try:
        return proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()


def _finish(*procs) -> list:
    """Kill what still runs; the output of each process (None for a process not started)."""
    out = []
    for proc in procs:
        if proc is None:
            out.append(None)
            continue
        if proc.poll() is None:
            proc.kill()
        out.append(proc.communicate()[0])
    return out


def _settled(messages: list, quiet_s: float):
    """A condition: no new message in ``messages`` for ``quiet_s``."""
    last = [len(messages), time.monotonic()]

    def done():
        if len(messages) != last[0]:
            last[:] = [len(messages), time.monotonic()]
        return time.monotonic() - last[1] > quiet_s
    return done


def _published(diagnostics: list) -> int:
    """estimates_published of the newest /diagnostics (-1 before the first)."""
    if not diagnostics:
        return -1
    return int(_statuses(diagnostics[-1], ': estimator')[1]['estimates_published'])


def _statuses(diag, suffix):
    for s in diag.status:
        if s.name.endswith(suffix):
            return s.message, {kv.key: kv.value for kv in s.values}
    raise KeyError(suffix)


@pytest.mark.slow
def test_sim_node_and_hybrid_node_track_ground_truth_through_a_force_sensor_dropout():
    """sim_node (200 Hz walk of a subject no model was trained on, force sensor off from 5 to 7 s)
    -> hybrid_node (the default hybrid) -> checker."""
    domain = 70
    checker = Checker(domain)
    node = _start_node(domain, '-p', 'diagnostics_period_s:=0.5')
    sim = None
    try:
        for topic, kind in (('/imu', Imu), ('/ankle/ground_truth', JointState),
                            ('/grf/ground_truth', WrenchStamped)):
            checker.record(topic, kind)
        checker.record('/ankle/estimate', JointState, 200)
        checker.record('/grf/estimate', WrenchStamped, 200)
        checker.record('/diagnostics', DiagnosticArray, 50)
        assert checker.spin_until(lambda: checker.node.count_subscribers('/imu') >= 2, 30), \
            'hybrid_node did not subscribe'
        sim = subprocess.Popen(
            [str(BIN / 'sim_node'), '--ros-args', '-p', 'rate_hz:=200.0', '-p', 'duration_s:=12.0',
             '-p', 'dropout_windows:=[5.0, 7.0]', '-p', 'wait_for_subscribers:=1',
             '-p', 'seed:=3', '-p', 'speed_kmh:=3.0', '-p', f'subject:={UNSEEN_SUBJECT}'],
            env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        checker.spin_until(lambda: sim.poll() is not None, 40)
        checker.spin_until(_settled(checker.data['/ankle/estimate'], 0.5), 10)
        checker.spin_until(lambda: _published(checker.data['/diagnostics'])
                           >= len(checker.data['/ankle/estimate']), 10)
        node_rc = _stop(node)
    finally:
        node_out, sim_out = _finish(node, sim)
        checker.close()
    assert sim.returncode == 0, sim_out
    assert node_rc == 0, node_out
    d = checker.data
    key = lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)   # noqa: E731
    imu = [key(m) for m in d['/imu']]
    est = {key(m): m for m in d['/ankle/estimate']}
    wrench = {key(m): m for m in d['/grf/estimate']}
    # the checker takes the sensor topics best effort, in a test process sharing 2 busy cores
    # with both nodes: it may miss part of them, and of the estimates (fractions are asked for:
    # one loaded run missed 7.7 % of the estimates; the node's own counts below are exact)
    assert len(imu) >= 0.5 * 2400, len(imu)
    missing = [s for s in imu if s not in est]
    assert len(missing) <= 0.2 * len(imu), f'{len(missing)} IMU samples without an estimate'
    truth = {key(m): m for m in d['/ankle/ground_truth']}
    grf_truth = {key(m): m for m in d['/grf/ground_truth']}
    t0 = min(imu)[0] + min(imu)[1] * 1e-9
    rows = []
    for s, e in est.items():
        if s in truth and s in grf_truth and s in wrench:
            t = s[0] + s[1] * 1e-9 - t0
            rows.append((t, e.position[0], truth[s].position[0], wrench[s].wrench.force.z,
                         grf_truth[s].wrench.force.z))
    t, theta, theta_true, fz, fz_true = np.array(sorted(rows)).T
    settled = t > 2.0
    err = theta[settled] - theta_true[settled]
    theta_nrmse = np.sqrt(np.mean((err - err.mean()) ** 2)) / np.ptp(theta_true[settled])
    sensor_on = settled & ((t < 4.9) | (t > 7.3))
    dropout = settled & (t > 5.1) & (t < 6.9)
    fz_nrmse = np.sqrt(np.mean((fz - fz_true)[sensor_on] ** 2)) / np.ptp(fz_true[settled])
    fz_dropout_nrmse = np.sqrt(np.mean((fz - fz_true)[dropout] ** 2)) / np.ptp(fz_true[settled])
    # live: the fused readings depend on what arrived in time, so the runs vary (two shown)
    assert theta_nrmse < 0.024, theta_nrmse               # measured 0.0185, 0.0186
    # with the sensor on F_z is the reading fused at the IMU's stamp: under load some arrive
    # after the node's wait and the one before is fused (measured 0.0039, 0.0049 on a quiet
    # machine; 0.0065-0.0070 in 3 of 8 runs at load average 10 with the threaded sim_node)
    assert fz_nrmse < 0.009, fz_nrmse
    assert fz_dropout_nrmse < 0.030, fz_dropout_nrmse     # measured 0.0231, 0.0172
    assert np.all(np.isfinite(theta)) and np.all(np.isfinite(fz))
    states = [_statuses(m, ': grf')[0] for m in d['/diagnostics']]
    assert states[-1] == 'ok', states
    final = _statuses(d['/diagnostics'][-1], ': grf')[1]
    assert int(final['dropouts']) == 1     # the dropout was seen (not only as a 0.5 s snapshot:
    #                                        one CI run received 4 of ~28 /diagnostics messages)
    summary = _statuses(d['/diagnostics'][-1], ': estimator')[1]
    assert summary['estimator'] == 'hybrid'
    assert int(summary['estimates_published']) == int(summary['compute_total_count']) >= len(est)
    assert int(_statuses(d['/diagnostics'][-1], ': imu')[1]['received']) >= 0.95 * 2400
    assert float(summary['estimator.last_nis']) >= 0 and int(summary['filter_resets']) == 0
    assert 0 < float(summary['compute_total_p50_us']) <= float(summary['compute_total_p99_us'])


@pytest.mark.parametrize('args, message', [
    (['-p', 'estimator:=foo'], "hybrid_node: parameter 'estimator': 'foo' is not allowed; "
                               'allowed: hybrid, ukf, ekf, kf, lstm'),
    (['-p', 'input_case:=4'], "hybrid_node: parameter 'input_case': expected a str, got 4 (int)"),
    (['-p', 'estimator:=ukf', '-p', 'filter.alpha:=-1.0'],
     'hybrid_node: filter parameter alpha must be > 0, got -1.0'),
    (['-p', 'estimator:=lstm', '-p', 'model_path:=/nonexistent/m.safetensors'],
     'hybrid_node: /nonexistent/m.safetensors: model file does not exist'),
    (['--params-file', '/nonexistent/p.yaml'],
     'hybrid_node: --params-file /nonexistent/p.yaml: No such file or directory'),
])
def test_parameter_errors_are_one_line_and_exit_code_2(args, message):
    r = subprocess.run([str(BIN / 'hybrid_node'), '--ros-args', *args], env=_env(71),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if 'lark' not in ln]
    assert lines == [message]


def test_params_file_applies_under_a_remapped_node_name_and_sigterm_stops_cleanly(tmp_path):
    """`-r __node:=other -r __ns:=/left` with a YAML keyed `/left/other:`, and a YAML keyed
    `/**:`, both apply; a YAML keyed by another name is reported. SIGTERM and SIGINT: exit 0."""
    own = tmp_path / 'other.yaml'
    own.write_text('/left/other:\n  ros__parameters:\n    estimator: ukf\n    input_case: II\n')
    wildcard = tmp_path / 'all.yaml'
    wildcard.write_text("/**:\n  ros__parameters:\n    estimator: kf\n    input_case: 'III'\n")
    shipped = ROOT / 'config' / 'hybrid_node.yaml'
    domain = 95
    checker = Checker(domain)
    a = _start_node(domain, '--params-file', str(own), '--params-file', str(shipped),
                    '-r', '__node:=other', '-r', '__ns:=/left')
    b = _start_node(domain, '--params-file', str(wildcard), '-r', '__ns:=/right')
    try:
        up = checker.spin_until(lambda: checker.node.count_subscribers('/left/imu') == 1
                                and checker.node.count_subscribers('/right/imu') == 1, 30)
        assert up, (a.poll(), b.poll())
        checker.spin_until(lambda: False, 0.5)
        sub = checker.node.count_subscribers
        assert (sub('/left/grf'), sub('/left/emg'), sub('/left/knee/joint_states')) == (0, 1, 1)
        assert (sub('/right/grf'), sub('/right/emg'), sub('/right/knee/joint_states')) == (1, 0, 1)
        rc = _stop(a, signal.SIGTERM), _stop(b, signal.SIGINT)
    finally:
        out_a, out_b = _finish(a, b)
        checker.close()
    assert rc == (0, 0), out_a + out_b
    assert 'estimator ukf, input case II' in out_a
    assert f'{shipped} has no section for node /left/other' in out_a
    assert 'estimator kf, input case III' in out_b


def _set_parameters(rig, **values):
    """Set the node's parameters through its set_parameters service, as ``ros2 param set``:
    a list of (successful, reason) per parameter."""
    from rcl_interfaces.srv import SetParameters
    client = rig.io.create_client(SetParameters, f'{rig.node.get_fully_qualified_name()}/set_parameters')
    assert rig.spin_until(client.service_is_ready, 5.0)
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
    assert rig.spin_until(future.done, 5.0)
    rig.io.destroy_client(client)
    return [(r.successful, r.reason) for r in future.result().results]


def test_runtime_parameters_are_validated_and_applied_start_up_ones_refused(rig):
    for k in range(3):
        assert rig.sample(k)
    # start-up only: refused with a reason, the estimator stays
    # start-up only: refused with a reason (declared read-only; a value given at start-up by
    # the node's callback), the estimator stays
    [(ok, reason)] = _set_parameters(rig, estimator='ukf')
    assert not ok and 'read-only parameter: estimator' in reason
    assert rig.node.get_parameter('estimator').value == 'hybrid'
    [(ok, reason)] = _set_parameters(rig, marker_rate_hz=5.0)
    assert not ok and 'marker_rate_hz: read at start-up only' in reason
    # a runtime parameter with a bad value: refused with the validation's one line
    [(ok, reason)] = _set_parameters(rig, grf_timeout_s=-5.0)
    assert not ok and "'grf_timeout_s'" in reason and '> 0' in reason
    assert rig.node.config.sync.timeouts['grf'] == 0.05
    # a good one: applied to the running node (a force plate's own frame from now on)
    assert _set_parameters(rig, grf_frame_id='plate', grf_timeout_s=0.2) == [(True, '')] * 2
    assert rig.node.config.sync.timeouts['grf'] == 0.2
    assert rig.node.get_parameter('grf_frame_id').value == 'plate'
    assert rig.sample(3, grf=650.0, grf_frame='ankle')
    assert rig.sample(4, grf=660.0, grf_frame='plate')
    assert rig.spin_until(lambda: len(rig.wrenches) == 5, 2.0)
    assert [w.wrench.force.z for w in rig.wrenches[-2:]] == [-1.0, 660.0]
    assert rig.node._assembler.rejected['grf'] == 1
    assert 'plate' in rig.node._assembler.last_reason['grf']


def test_console_warns_about_a_silent_imu_topic_and_sums_up_at_shutdown():
    """No IMU publisher (a wrong topic name): a warning naming the topic within a few seconds;
    SIGINT: a one-line summary, exit code 0."""
    node = _start_node(74, '-p', 'input_case:=III', '-r', 'imu:=/wrong/imu')
    try:
        lines, end = [], time.monotonic() + 30.0
        while time.monotonic() < end and not any('no imu message' in x for x in lines):
            lines.append(node.stdout.readline())
        node.send_signal(signal.SIGINT)
        node.wait(timeout=20)
        rest = node.stdout.read()       # (communicate() would skip what readline buffered)
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()
        node.stdout.close()
    out = ''.join(lines) + rest
    assert node.returncode == 0, out
    warning = [x for x in out.splitlines() if 'no imu message' in x]
    assert len(warning) == 1 and '[WARN]' in warning[0] and 'on /wrong/imu in 3 s' in warning[0]
    assert 'no grf message on /grf' in out and 'no knee message on /knee/joint_states' in out
    summary = [x for x in out.splitlines() if 'stopping:' in x]
    assert len(summary) == 1 and '0 IMU samples, 0 estimates published, 0 skipped' in summary[0]
    assert 'rejected messages: imu 0, grf 0, knee 0' in summary[0]

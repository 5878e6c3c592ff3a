"""A live run replayed: sim_node -> hybrid_node, recorded by ankle_record's recorder (sim_node
in its own process, the rest in this one); ankle_replay of that recording gives the live node's estimates, matched by stamp, to
numerical noise. ROS domain id 73."""
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ankle_estimator.core.factory import make_estimator  # noqa: E402
from ankle_estimator.io.bags import StreamWriter  # noqa: E402
from ankle_estimator.nodes.hybrid_node import HybridNode  # noqa: E402
from ankle_estimator.nodes.record import recorder_class  # noqa: E402
from ankle_estimator.replay.pipeline import (_MeasurementRecorder, build_estimator,  # noqa: E402
                                             node_config, read_input, replay_bagdata)
from ankle_estimator.ros.runtime import make_executor, use_large_dds_buffers  # noqa: E402

pytestmark = pytest.mark.ros
BIN = Path(sys.executable).parent
DOMAIN = 73
# case III: the sensors with a header (EMG is stamped by its arrival, the node's and the
# recorder's arrival differ); a wait long enough that the live node fuses every due message
NODE_PARAMS = {'input_case': 'III', 'max_wait_s': 0.02, 'estimator': 'hybrid'}
SIM_PARAMS = {'duration_s': 6.0, 'rate_hz': 200.0, 'seed': 5, 'subject': 2,
              'dropout_windows': [2.0, 2.7], 'wait_for_subscribers': 1}
ESTIMATE_TOPICS = ('/ankle/estimate', '/grf/estimate', '/ankle/estimate/std', '/grf/estimate/std')
SINK_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)   # every estimate


class MeasurementTap:
    """The node's estimator, keeping the Measurements the node steps it with."""

    def __init__(self, estimator):
        self._estimator, self.measurements = estimator, []
        self.name = estimator.name

    @property
    def health(self):
        return getattr(self._estimator, 'health', None)

    def reset(self):
        self._estimator.reset()

    def step(self, m):
        self.measurements.append(m)
        return self._estimator.step(m)


def _sim_node() -> subprocess.Popen:
    args = [f'{k}:={v}' for k, v in SIM_PARAMS.items()]
    return subprocess.Popen(
        [str(BIN / 'sim_node'), '--ros-args'] + [x for a in args for x in ('-p', a)],
        env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN)), stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope='module')
def live_run(tmp_path_factory):
    """(bag path, live estimates {stamp_ns: (theta, theta_dot, torque)}, live measurements):
    sim_node in its own process; hybrid_node, the recorder and a sink in this one."""
    bag = tmp_path_factory.mktemp('live') / 'run'
    use_large_dds_buffers()
    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    config = node_config(parameters=NODE_PARAMS)
    tap = MeasurementTap(make_estimator(**config.estimator_kwargs()))
    node = HybridNode(estimator=tap, context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in NODE_PARAMS.items()])
    writer = StreamWriter(bag)
    recorder = recorder_class()(writer, context=context, extra=ESTIMATE_TOPICS)
    sink = rclpy.create_node('live_sink', context=context)
    live = {}

    def on_estimate(msg):
        live[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (
            msg.position[0], msg.velocity[0], msg.effort[0])
    sink.create_subscription(JointState, 'ankle/estimate', on_estimate, SINK_QOS)
    executor = make_executor(node, recorder, sink, context=context)
    sim = _sim_node()
    try:
        end = time.monotonic() + SIM_PARAMS['duration_s'] + 30.0
        while sim.poll() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        quiet, count = time.monotonic() + 1.0, writer.count
        while time.monotonic() < quiet:        # until nothing has come for a second
            executor.spin_once(timeout_sec=0.05)
            if writer.count != count:
                quiet, count = time.monotonic() + 1.0, writer.count
        writer.close()
    finally:
        if sim.poll() is None:
            sim.kill()
        executor.shutdown()
        for n in (node, recorder, sink):
            n.destroy_node()
        rclpy.shutdown(context=context)
    _, errors = sim.communicate(timeout=5)
    assert sim.returncode == 0, errors
    return bag, live, tap.measurements


def _replayed(bag, match='stamp'):
    config = node_config(parameters=NODE_PARAMS)
    data = read_input(bag)
    result = replay_bagdata(data, build_estimator(config), config, match=match)
    s = result.series
    stamps = s.stamp_sec.astype(np.int64) * 10**9 + s.stamp_nanosec.astype(np.int64)
    recorder = _MeasurementRecorder()
    replay_bagdata(data, recorder, config, match=match)
    return stamps, np.column_stack([s.theta, s.theta_dot, s.torque]), recorder.measurements


def _fused(measurements):
    return [(m.stamp, m.grf_z, m.knee) for m in measurements]


def test_replay_reproduces_the_live_estimates_to_numerical_noise(live_run):
    bag, live, live_measurements = live_run
    stamps, values, measurements = _replayed(bag)
    assert len(live) > 0.95 * SIM_PARAMS['duration_s'] * SIM_PARAMS['rate_hz']
    # every live estimate has its replayed one at the same stamp, and no other is replayed
    assert sorted(live) == stamps.tolist()
    # the replay fused exactly what the live node fused (force sensor, knee), sample by sample
    mismatch = [(a, b) for a, b in zip(_fused(live_measurements), _fused(measurements)) if a != b]
    assert not mismatch, f'{len(mismatch)} samples fused differently, first {mismatch[0]}'
    expected = np.array([live[s] for s in stamps.tolist()])
    difference = np.abs(values - expected).max(axis=0)
    assert np.all(difference < 1e-9), f'max |replay - live| (theta, theta_dot, torque) {difference}'



def test_the_recorded_live_estimates_score_as_their_replay(live_run):
    """ankle_eval --estimators recorded on the recording (the live node's estimates recorded
    beside the ground truth) scores them, and exactly as the replayed hybrid."""
    from ankle_estimator.evaluation.evaluate import Job, score_bag
    bag, live, _ = live_run
    runs = [('recorded', 'recorded', 'III', None), ('hybrid', 'hybrid', 'III', None)]
    result = score_bag(Job(str(bag), runs, main_case='III'))
    assert not result.warnings
    recorded, replayed = (next(s for s in result.scores if s['estimator'] == name)
                          for name in ('recorded', 'hybrid'))
    assert recorded['n_scored'] > 0.6 * len(live) and recorded['n_dropout'] > 100
    for key in ('ankle_nrmse', 'ankle_nrmse_offset_free', 'grf_nrmse', 'grf_nrmse_dropout',
                'grf_cov95', 'ankle_cov95'):
        assert recorded[key] == pytest.approx(replayed[key], rel=1e-6, abs=1e-9), key
    assert 0 < recorded['grf_nrmse'] < 5.0 and 0 < recorded['ankle_nrmse'] < 20.0

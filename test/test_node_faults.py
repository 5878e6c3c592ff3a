"""Issue 6, message faults through the node: the faulty streams of test_faults.py published to a
running hybrid_node (the real hybrid estimator, input case IV) in this process. For every fault:
the node keeps publishing one estimate per usable IMU sample, never a NaN, and its /diagnostics
count the rejections with the same reasons as the replay. ROS domain ids 90-109 (this file's),
localhost discovery.

One node serves the whole module: each test publishes its own 2 s segment of a long simulated
walk (100 Hz, from a 1000 Hz simulation so that a 10x-rate burst has real data), its fault in
the middle, and compares the diagnostics counters before and after it.
"""
import dataclasses
import math
import os
import time

import numpy as np
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import (Float32MultiArray, MultiArrayDimension,  # noqa: E402
                          MultiArrayLayout)

from ankle_estimator import contract as c  # noqa: E402
from ankle_estimator.nodes.hybrid_node import SENSOR_QOS  # noqa: E402
from ankle_sim.cohort import get_subject  # noqa: E402
from ankle_sim.simulate import simulate_trial  # noqa: E402
from test_hybrid_node import NodeRig  # noqa: E402
from test_faults import (HARMLESS, K, MESSAGE_FAULTS, NAN, Msg,  # noqa: E402
                         PoisonedUKF, drop, trial_messages)

pytestmark = pytest.mark.ros
DOMAIN = 90
SEGMENT = 200          # samples per test segment (2 s at 100 Hz); the fault at K
SENSORS = ('imu', 'grf', 'knee', 'emg')


def ros_message(m: Msg):
    """The rclpy message of ``m`` (the same content as test_faults.rosbags_message)."""
    v, o = m.values, m.other
    sec, nanosec = divmod(m.stamp_ns, 10**9)
    if m.topic == c.EMG:
        return Float32MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension(
            label=','.join(c.EMG_MUSCLES), size=len(v['data']), stride=len(v['data']))]),
            data=[float(x) for x in v['data']])
    if m.topic == c.IMU:
        msg = Imu()
        q = msg.orientation
        q.x = q.y = q.z = o
        q.w = 1.0 if o == 0.0 else o
        msg.orientation_covariance = [-1.0 if o == 0.0 else o] + [o] * 8
        msg.angular_velocity_covariance = msg.linear_acceleration_covariance = [o] * 9
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = o, v['gyro_y'], o
        a = msg.linear_acceleration
        a.x, a.y, a.z = o, o, v['acc_z']
    elif m.topic == c.GRF:
        msg = WrenchStamped()
        f, t = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z = v['force_x'], o, v['force_z']
        t.x, t.y, t.z = o, v['torque_y'], o
    else:
        msg = JointState(name=list(v['name']), position=[float(x) for x in v['position']],
                         velocity=[float(x) for x in v['velocity']],
                         effort=[float(x) for x in v['effort']])
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(nanosec)
    msg.header.frame_id = m.frame
    return msg


class Rig(NodeRig):
    """hybrid_node (hybrid, case IV) and a source/sink node in one process."""

    def __init__(self, domain: int, estimator=None, **params):
        params = dict(estimator='hybrid', diagnostics_period_s=0.1,
                      publish_markers=False, **params)
        super().__init__(domain, 'fault_source', 1000, estimator, params)
        self.pub = {topic: self.io.create_publisher(kind, topic.lstrip('/'), SENSOR_QOS)
                    for topic, kind in ((c.IMU, Imu), (c.GRF, WrenchStamped),
                                        (c.KNEE, JointState), (c.EMG, Float32MultiArray))}
        assert self.spin_until(lambda: self.io.count_subscribers('imu') > 0
                               and self.io.count_publishers('ankle/estimate') > 0, 10.0)

    def imu_handled(self) -> int:
        """IMU messages the node has taken in and processed (its diagnostics' ``received``)."""
        return self.node._assembler.imu_received if self.node._pending is None else -1

    def publish(self, msgs, wait: bool = True) -> None:
        """Publish ``msgs`` in their order; with ``wait``, after each IMU message spin until the
        node has processed it and its estimate (if any) has arrived here."""
        for m in msgs:
            self.pub[m.topic].publish(ros_message(m))
            if wait and m.topic == c.IMU:
                before = self.node._assembler.imu_received
                assert self.spin_until(lambda: self.imu_handled() > before, 5.0), m
                assert self.spin_until(lambda: len(self.covariances) == len(self.estimates)
                                       == len(self.wrenches) == self.node._published, 5.0)

    def fresh_status(self) -> dict:
        """``{status suffix: (level, message, values)}`` of the first /diagnostics that counts
        every IMU message and estimate the node has handled so far."""
        node = self.node

        def current():
            if not self.diagnostics:
                return False
            values = {kv.key: kv.value for s in self.diagnostics[-1].status
                      if s.name.endswith(': estimator') or s.name.endswith(': imu') for kv in s.values}
            return (int(values['estimates_published']) == node._published
                    and int(values['received']) == node._assembler.imu_received)
        n = len(self.diagnostics)
        assert self.spin_until(lambda: len(self.diagnostics) > n and current(), 3.0)
        return {s.name.split(': ')[-1]: (s.level[0], s.message, {kv.key: kv.value for kv in s.values})
                for s in self.diagnostics[-1].status}


@pytest.fixture(scope='module')
def walk():
    """60 s walk at 3 km/h simulated at 1000 Hz (published at 100 Hz, bursts at 1000 Hz)."""
    return simulate_trial(get_subject(1), 'walk', 3.0, duration_s=60.0, rate_hz=1000.0, seed=11)


@pytest.fixture(scope='module')
def rig():
    r = Rig(DOMAIN)
    yield r
    r.close()


class Segments:
    """Consecutive 2 s pieces of the walk, stamped 60 s behind the wall clock (the node checks
    stamps against it), their samples renumbered so that the test_faults transforms hit the
    segment's middle (sample K)."""

    def __init__(self, trial):
        self.trial, self.start_ns = trial, time.time_ns() - 60 * 10**9
        self.next = 0

    def take(self, n: int = SEGMENT, every: int = 10, burst=range(0)) -> list:
        """The next ``n`` samples at 1000/``every`` Hz plus, for the positions in ``burst``, the 9
        samples that follow each (10x the rate); renumbered ``K - n // 2`` on."""
        first, last = self.next, self.next + n * every
        self.next = last
        keep = {k for k in range(first, last, every)}
        keep |= {first + j * every + d for j in burst for d in range(1, every)}
        keep = sorted(keep)
        msgs = trial_messages(self.trial, self.start_ns, keep)
        order = {k: i for i, k in enumerate(keep)}
        return [dataclasses.replace(m, k=K - n // 2 + order[m.k]) for m in msgs]


@pytest.fixture(scope='module')
def segments(walk, rig):
    s = Segments(walk)
    rig.publish(s.take())            # warm up: rates, body mass
    return s


def counts(status: dict) -> dict:
    out = {s: int(status[s][2].get('rejected', 0)) for s in SENSORS}
    est = status['estimator'][2]
    out.update({k: int(est[k]) for k in ('estimates_published', 'time_jumps', 'samples_skipped',
                                         'nonfinite_estimates', 'callback_errors')})
    return out


def delta(before: dict, after: dict) -> dict:
    return {k: after[k] - before[k] for k in before}


def assert_published_finite(rig: Rig) -> None:
    for e, w, cov in zip(rig.estimates, rig.wrenches, rig.covariances):
        values = [e.position[0], e.velocity[0], e.effort[0], w.wrench.force.z, *cov.data]
        assert all(math.isfinite(v) for v in values), values
        assert w.wrench.force.z >= 0.0 and -0.7 <= e.position[0] <= 0.6
    P = np.reshape(rig.covariances[-1].data, (3, 3))
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


@pytest.mark.parametrize('name', MESSAGE_FAULTS)
def test_bad_messages_are_rejected_counted_and_the_node_keeps_publishing(name, rig, segments):
    fault, expected, lost = MESSAGE_FAULTS[name]
    before = counts(rig.fresh_status())
    rig.publish(fault(segments.take()))
    status = rig.fresh_status()
    change = delta(before, counts(status))
    assert change['estimates_published'] == SEGMENT - lost, (change, status['imu'])
    assert change['callback_errors'] == change['nonfinite_estimates'] == 0
    for sensor in SENSORS:
        count, reason = expected.get(sensor, (0, ''))
        assert change[sensor] == count, (sensor, change)
        if count:
            assert reason in status[sensor][2]['last_reason'], status[sensor][2]['last_reason']
    assert_published_finite(rig)


@pytest.mark.parametrize('name', HARMLESS)
def test_harmless_oddities_are_not_rejected(name, rig, segments):
    before = counts(rig.fresh_status())
    rig.publish(HARMLESS[name](segments.take()))
    change = delta(before, counts(rig.fresh_status()))
    assert change['estimates_published'] == SEGMENT
    assert all(change[s] == 0 for s in SENSORS), change
    assert_published_finite(rig)


def test_backward_time_jump_resets_once_and_the_node_keeps_publishing(rig, segments):
    """A segment, then the same segment again (its stamps 2 s back: a looped bag)."""
    before = counts(rig.fresh_status())
    msgs = segments.take()
    rig.publish(msgs)
    rig.publish([dataclasses.replace(m, k=m.k + SEGMENT) for m in msgs])
    change = delta(before, counts(rig.fresh_status()))
    assert change['estimates_published'] == 2 * SEGMENT and change['time_jumps'] == 1
    assert all(change[s] == 0 for s in SENSORS), change
    assert_published_finite(rig)


def test_a_sensor_that_stops_is_reported_and_used_again(rig, segments):
    """The force sensor is silent for 1 s (the segment's samples 50-149): 'timed out' meanwhile,
    'ok' and one more dropout after it; an estimate for every IMU sample throughout."""
    before = rig.fresh_status()
    msgs = drop(segments.take(), c.GRF, range(K - 50, K + 50))
    first = [m for m in msgs if m.k < K]
    rig.publish(first)
    during = rig.fresh_status()
    rig.publish(msgs[len(first):])
    after = rig.fresh_status()
    assert during['grf'][1] == 'timed out' and 'grf timed out' in during['estimator'][1]
    assert during['estimator'][0] >= 1        # WARN (ERROR if the IMU went silent meanwhile)
    assert after['grf'][1] == 'ok'
    assert int(after['grf'][2]['dropouts']) == int(before['grf'][2]['dropouts']) + 1
    assert delta(counts(before), counts(after))['estimates_published'] == SEGMENT
    assert_published_finite(rig)


def test_a_10x_rate_burst_gets_one_estimate_per_sample(rig, segments):
    """0.2 s of the segment at 1000 Hz instead of 100 Hz (every topic)."""
    before = counts(rig.fresh_status())
    msgs = segments.take(burst=range(90, 110))
    rig.publish(msgs)
    change = delta(before, counts(rig.fresh_status()))
    assert change['estimates_published'] == SEGMENT + 20 * 9 and change['time_jumps'] == 0
    assert all(change[s] == 0 for s in SENSORS), change
    assert_published_finite(rig)


def test_an_arrival_burst_gets_one_estimate_per_sample(rig, segments):
    """50 samples' messages published at once (a stalled driver), then spun through."""
    before = counts(rig.fresh_status())
    rig.publish(segments.take(50), wait=False)
    assert rig.spin_until(lambda: counts(rig.fresh_status())['estimates_published']
                          == before['estimates_published'] + 50, 10.0)
    assert_published_finite(rig)


def test_nan_burst_in_every_field_is_rejected_and_the_node_keeps_publishing(rig, segments):
    """0.3 s of NaN in every sensor value: the IMU samples are still estimated (from the
    model), nothing NaN is published."""
    before = counts(rig.fresh_status())
    msgs = segments.take()
    burst = range(K, K + 30)
    nan = [dataclasses.replace(m, values={k: ([NAN] * len(v) if isinstance(v, list) else NAN)
                                          if k != 'name' else v for k, v in m.values.items()})
           if m.k in burst else m for m in msgs]
    rig.publish(nan)
    change = delta(before, counts(rig.fresh_status()))
    assert change['estimates_published'] == SEGMENT
    assert (change['imu'], change['grf'], change['knee'], change['emg']) == (60, 30, 30, 30)
    assert_published_finite(rig)


def test_a_sensor_that_never_starts_is_reported_and_the_node_publishes(walk):
    """A new node: before any IMU message its diagnostics say 'no IMU' (ERROR); a force sensor
    it never hears from is 'never received', and every IMU sample is estimated (the LSTM
    carries F_z)."""
    rig = Rig(DOMAIN + 1)
    try:
        status = rig.fresh_status()
        assert status['estimator'][0] == 2 and 'no IMU' in status['estimator'][1]
        assert status['imu'][1] == 'never received'
        msgs = [m for m in Segments(walk).take(100) if m.topic != c.GRF]
        rig.publish(msgs)
        status = rig.fresh_status()
        assert status['grf'][1] == 'never received' and status['estimator'][0] >= 1
        assert 'grf never received' in status['estimator'][1]
        assert len(rig.estimates) == 100
        assert_published_finite(rig)
    finally:
        rig.close()


def test_a_numerical_failure_in_the_filter_is_reported_and_nothing_nan_published(walk):
    """The UKF's covariance made NaN at one sample: it re-initializes, the node publishes every
    estimate, finite, and counts one filter reset."""
    segment = Segments(walk).take(100)
    stamp = next(m.stamp_ns for m in segment if m.topic == c.IMU and m.k == K) * 1e-9
    estimator = PoisonedUKF(stamp)
    rig = Rig(DOMAIN + 2, estimator=estimator)
    try:
        rig.publish(segment)
        values = rig.fresh_status()['estimator'][2]
        assert len(rig.estimates) == 100 and estimator.health['resets'] == 1
        assert int(values['estimator.resets']) == 1 and int(values['filter_resets']) == 1
        assert_published_finite(rig)
    finally:
        rig.close()

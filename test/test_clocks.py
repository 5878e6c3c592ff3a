"""Issue 14, clocks that are not synchronised: a device stamps its messages with its own clock,
seconds away from the receiver's (bag log time in replay, the node's clock live). The offset is
estimated and reported, the stamps stay on the estimates, the future-stamp check still catches
a single wild stamp, and a step of the device clock still restarts the timeline. Bags written
with rosbags' Writer (test_faults.py's helpers); the live node in this process, ROS domain 62.
"""
import dataclasses
import math
import re
import time

import numpy as np
import pytest

from ankle_estimator import contract as c
from ankle_estimator.core.clock import WINDOW, ClockOffset
from ankle_estimator.replay.cli import main
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial
from test_faults import START_NS, assert_sane, run_replay, trial_messages, write_bag

AHEAD_NS = 3 * 10**9                 # device stamps 3 s ahead of the receiver
BOOT_NS = 12_345_000_000             # a microcontroller's clock: 12.345 s since boot at the start


@pytest.fixture(scope='module')
def walk():
    """9 s walk at 3 km/h, 200 Hz, every sensor."""
    return simulate_trial(get_subject(2), 'walk', 3.0, duration_s=9.0, seed=5)


def received(msgs, offset_ns: int, drift: float = 0.0, seed: int = 0):
    """``msgs`` (received at their stamps) received instead at ``stamp - offset_ns`` on the
    receiver's clock, which runs ``drift`` (a fraction) slower than the device's, plus a transport
    delay of 0.2-2 ms per sample (the same for all topics of a sample, so the arrival order
    stays that of the synchronised bag)."""
    delay = np.random.default_rng(seed).uniform(0.2e6, 2e6, max(m.k for m in msgs) + 1)
    first = msgs[0].stamp_ns
    return [dataclasses.replace(m, log_ns=int(m.stamp_ns - offset_ns - drift * (m.stamp_ns - first)
                                             + delay[m.k])) for m in msgs]


def restamped(msgs, stamp0_ns: int):
    """``msgs`` with their header stamps moved to start at ``stamp0_ns`` (log times kept)."""
    shift = stamp0_ns - msgs[0].stamp_ns
    return [dataclasses.replace(m, stamp_ns=m.stamp_ns + shift) for m in msgs]


@pytest.fixture(scope='module')
def synchronised(walk, tmp_path_factory):
    """The hybrid's replay of the walk received at its stamps."""
    return run_replay(tmp_path_factory.mktemp('sync'), trial_messages(walk))


def imu_offset(out) -> float:
    return float(out['status']['imu'][2]['clock_offset_s'])


# ------------------------------------------------------------------------------ the estimator
def test_offset_is_the_median_so_a_few_wild_stamps_do_not_move_it():
    clock, rng = ClockOffset(), np.random.default_rng(1)
    for k in range(200):
        now = 100.0 + 0.005 * k
        clock.update(now + 3.0 - rng.uniform(0.0002, 0.002), now)
    assert clock.offset == pytest.approx(3.0 - 0.0011, abs=3e-4)
    for k in range(WINDOW // 2 - 1):           # a burst of wild stamps, 1000 s ahead
        now, stamp = 101.0 + 0.005 * k, 101.0 + 0.005 * k + 1000.0
        clock.update(stamp, now)
        assert clock.ahead(stamp, now) > 990.0
    assert clock.offset == pytest.approx(3.0, abs=0.003)


# ------------------------------------------------------------------------------ replay
def test_stamps_3_s_ahead_of_the_log_time_are_estimated_like_synchronised_ones(
        walk, synchronised, tmp_path, capsys):
    """The bag of the issue (today: 'the estimator produced no estimate'): every IMU sample
    estimated, with its own stamp, the same estimates as the synchronised bag, the offset in
    /diagnostics and in ankle_replay's summary."""
    msgs = received(trial_messages(walk), AHEAD_NS)
    out = run_replay(tmp_path, msgs)
    assert_sane(out)
    assert len(out['stamp']) >= 0.99 * walk.n
    np.testing.assert_array_equal(out['stamp'], synchronised['stamp'])
    np.testing.assert_array_equal(out['grf_z'], synchronised['grf_z'])
    np.testing.assert_array_equal(out['theta'], synchronised['theta'])
    assert imu_offset(out) == pytest.approx(3.0 - 0.0011, abs=5e-4)
    assert float(out['status']['grf'][2]['clock_offset_s']) == pytest.approx(3.0, abs=0.003)
    assert all(int(out['status'][s][2]['rejected']) == 0 for s in ('imu', 'grf', 'knee', 'emg'))
    assert main([str(write_bag(tmp_path / 'cli', msgs)), str(tmp_path / 'cli_out'),
                 '--no-progress']) == 0
    summary = capsys.readouterr().out
    offset = re.search(r'IMU stamps ([+-][0-9.]+) s from the log time', summary)
    assert offset and float(offset.group(1)) == pytest.approx(3.0, abs=0.002), summary


def test_boot_time_stamps_are_estimated_and_their_offset_reported(walk, synchronised, tmp_path):
    """A microcontroller stamping from its boot (12.3 s) in a bag logged in epoch time."""
    msgs = received(restamped(trial_messages(walk), BOOT_NS), BOOT_NS - START_NS)
    out = run_replay(tmp_path, msgs)
    assert_sane(out)
    assert len(out['stamp']) >= 0.99 * walk.n
    np.testing.assert_array_equal(out['stamp'] - BOOT_NS, synchronised['stamp'] - START_NS)
    # the same estimates up to the rounding of stamps in seconds (float64 at 1.7e9 s: 0.2 us),
    # which moves some of the LSTM's 100 Hz ticks by a 200 Hz sample (measured: 5.1 mrad at
    # most, while the filter settles in the first 0.15 s)
    np.testing.assert_allclose(out['grf_z'], synchronised['grf_z'], rtol=0, atol=0.01)
    np.testing.assert_allclose(out['theta'], synchronised['theta'], rtol=0, atol=0.007)
    assert imu_offset(out) == pytest.approx((BOOT_NS - START_NS) * 1e-9, abs=0.002)
    assert float(out['counters']['clock_offset_s']) == pytest.approx(imu_offset(out), abs=1e-3)


def test_a_slowly_drifting_device_clock_is_followed(walk, tmp_path):
    """The device clock 0.5 % fast (45 ms over the walk), starting 3 s ahead: at the end the
    offset is 3 s + 45 ms less the median delay (1.1 ms) and half a window's drift (0.6 ms)."""
    out = run_replay(tmp_path, received(trial_messages(walk), AHEAD_NS, drift=0.005))
    assert len(out['stamp']) >= 0.99 * walk.n
    end = 3.0 + 0.005 * walk.stamp[-1] - 0.0011 - WINDOW // 2 * 0.005 * 0.005
    assert float(out['counters']['clock_offset_s']) == pytest.approx(end, abs=5e-4)


def test_a_single_wild_stamp_is_still_rejected_as_in_the_future(walk, tmp_path):
    """One IMU and one GRF stamp 1000 s ahead in the bag whose stamps are 3 s ahead."""
    msgs = received(trial_messages(walk), AHEAD_NS)
    wild = {c.IMU: 900, c.GRF: 1300}
    msgs = [dataclasses.replace(m, stamp_ns=m.stamp_ns + 1000 * 10**9)
            if wild.get(m.topic) == m.k else m for m in msgs]
    out = run_replay(tmp_path, msgs)
    assert len(out['stamp']) == walk.n - 1 and out['counters']['time_jumps'] == 0
    for sensor in ('imu', 'grf'):
        values = out['status'][sensor][2]
        assert int(values['rejected']) == 1 and 'in the future' in values['last_reason']
    assert imu_offset(out) == pytest.approx(3.0, abs=0.002)


def test_a_forward_step_of_the_device_clock_restarts_the_timeline(walk, tmp_path):
    """An NTP step of +10 s at 5 s: the stamps after it are in the future until the offset has
    followed (half a window of samples), then accepted as a new timeline: one reset."""
    k = 1000
    msgs = received(trial_messages(walk), AHEAD_NS)
    msgs = [dataclasses.replace(m, stamp_ns=m.stamp_ns + 10 * 10**9) if m.k >= k else m
            for m in msgs]
    out = run_replay(tmp_path, msgs)
    assert_sane(out)
    assert out['counters']['time_jumps'] == 1
    assert walk.n - WINDOW // 2 - 1 <= len(out['stamp']) < walk.n
    assert imu_offset(out) == pytest.approx(13.0, abs=0.002)


# ------------------------------------------------------------------------------ the live node
@pytest.mark.ros
def test_the_node_estimates_a_publisher_whose_stamps_are_3_s_ahead(walk):
    """A device publishing in real time at 100 Hz with stamps 3 s ahead of the node's clock
    (today every sample would be rejected as in the future)."""
    from test_node_faults import Rig
    rig = Rig(62)
    try:
        trial = simulate_trial(get_subject(2), 'walk', 3.0, duration_s=3.0, rate_hz=100.0, seed=5)
        t0_ns = time.time_ns() + 200_000_000
        msgs = trial_messages(trial, t0_ns + AHEAD_NS)
        sent = []                  # stamp - send time [s] of each IMU message
        for k in range(trial.n):
            due = (t0_ns + k * 10_000_000) * 1e-9
            rig.spin_until(lambda: time.time() >= due, 1.0)
            sent.append((t0_ns + AHEAD_NS + k * 10_000_000) * 1e-9 - time.time())
            rig.publish([m for m in msgs if m.k == k])
        status = rig.fresh_status()
    finally:
        rig.close()
    assert rig.node._published >= 0.99 * trial.n
    stamps = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in rig.estimates}
    assert stamps <= {m.stamp_ns for m in msgs if m.topic == c.IMU}
    # 3 s, less how late the messages went out on a busy machine (measured: up to 0.7 s late
    # under the whole suite) and their delivery
    offset = float(status['imu'][2]['clock_offset_s'])
    assert np.median(sent[-WINDOW:]) - 0.02 < offset < np.median(sent[-WINDOW:]), (offset, sent[-5:])
    assert int(status['imu'][2]['rejected']) == 0
    # the node's latency figure is on its own clock (stamp_latency_ns, tested below); how large
    # it is here depends on the load of the process that spins node and publisher alike (under
    # 50 ms on a quiet machine, the 100 ms top of its histogram in a fresh-clone run at load 6)
    assert math.isfinite(float(status['estimator'][2]['latency_total_p50_us']))


def test_latency_of_stamps_on_another_clock_is_taken_on_the_node_clock():
    """stamp_latency_ns moves stamps of a device clock (offset beyond OTHER_CLOCK_S) onto the
    node's clock by the estimated offset; a stamp on the node's clock is taken as it is."""
    from ankle_estimator.nodes.timing import OTHER_CLOCK_S, stamp_latency_ns
    now = 10**12
    assert stamp_latency_ns(now, now - 2_000_000, None) == 2_000_000
    assert stamp_latency_ns(now, now - 2_000_000, 0.5 * OTHER_CLOCK_S) == 2_000_000
    ahead = now + 3_000_000_000 - 2_000_000          # 3 s ahead, 2 ms since it was received
    assert stamp_latency_ns(now, ahead, 3.0) == 2_000_000
    assert stamp_latency_ns(now, now - 3_000_000_000 - 2_000_000, -3.0) == 2_000_000
    assert stamp_latency_ns(now, ahead, None) == 0     # never negative

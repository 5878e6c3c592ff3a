"""MeasurementAssembler: fusion rule, waiting, timeouts and message validation (no ROS)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ankle_estimator.contract import CASE_SENSORS
from ankle_estimator.core.sync import MeasurementAssembler, SyncConfig, config_for_case, valid_values

DT = 0.001          # 1000 Hz
T0 = 1000.0         # stamps [s]
GRF = (700.0, 30.0, 60.0)
KNEE = (['knee'], [0.3])
EMG = [0.1, 0.2, 0.3, 0.4]


def feed_all(a, t, grf=GRF, knee=KNEE, emg=EMG):
    assert a.feed('grf', t, grf, 'ankle', now=t)
    assert a.feed('knee', t, knee, '', now=t)
    assert a.feed('emg', None, emg, now=t + 0.0001)


def imu(a, t, gyro=0.5, acc=9.8, frame='imu'):
    return a.on_imu(t, gyro, acc, frame, now=t + 0.0002)


def test_all_sensors_with_the_same_stamp_are_fused():
    a = MeasurementAssembler()
    imu(a, T0 - DT)
    feed_all(a, T0)
    m = imu(a, T0)
    assert (m.stamp, m.gyro_y, m.acc_z) == (T0, 0.5, 9.8)
    # /grf torque.y is REP 103 (plantarflexing +), the Measurement's moment dorsiflexing +
    assert (m.grf_z, m.grf_x, m.grf_torque_y) == (GRF[0], GRF[1], -GRF[2])
    assert m.knee == 0.3
    np.testing.assert_allclose(m.emg, EMG)


def test_a_value_arriving_after_its_imu_sample_goes_to_the_next_and_is_used_once():
    a = MeasurementAssembler()
    m0 = imu(a, T0)
    assert m0.grf_z is None
    a.feed('grf', T0, GRF, 'ankle', now=T0)            # late for T0
    assert imu(a, T0 + DT).grf_z == GRF[0]
    assert imu(a, T0 + 2 * DT).grf_z is None           # used once


def test_newest_value_not_newer_than_stamp_plus_tolerance_older_ones_superseded():
    a = MeasurementAssembler(SyncConfig(tolerance_s=0.0005))
    a.feed('grf', T0 - 0.002, (100.0, 0.0, 0.0), 'ankle')
    a.feed('grf', T0 + 0.0003, (200.0, 0.0, 0.0), 'ankle')   # within tolerance: counts for T0
    a.feed('grf', T0 + 0.0008, (300.0, 0.0, 0.0), 'ankle')   # too new: stays queued
    assert imu(a, T0).grf_z == 200.0
    assert imu(a, T0 + DT).grf_z == 300.0
    assert a.report()['grf']['used'] == 2


def test_slower_sensor_is_used_when_it_arrives_or_held_until_timeout():
    once = MeasurementAssembler()
    held = MeasurementAssembler(SyncConfig(hold=frozenset({'grf'}), timeouts={
        'grf': 0.0035, 'knee': 0.1, 'emg': 0.1}))
    got_once, got_held = [], []
    for k in range(10):
        t = T0 + k * DT
        if k % 5 == 0:
            for a in (once, held):
                a.feed('grf', t, (float(k), 0.0, 0.0), 'ankle')
        got_once.append(imu(once, t).grf_z)
        got_held.append(imu(held, t).grf_z)
    assert got_once == [0.0, None, None, None, None, 5.0, None, None, None, None]
    assert got_held == [0.0, 0.0, 0.0, 0.0, None, 5.0, 5.0, 5.0, 5.0, None]


def test_sensor_that_stops_times_out_is_reported_and_used_again_when_it_returns():
    a = MeasurementAssembler(SyncConfig(timeouts={'grf': 0.01, 'knee': 0.1, 'emg': 0.1}))
    states = []
    for k in range(60):
        t = T0 + k * DT
        if not 10 <= k < 40:                         # dropout of 30 ms
            a.feed('grf', t, GRF, 'ankle')
        m = imu(a, t)
        assert (m.grf_z is None) == (10 <= k < 40)
        states.append(a.report()['grf']['state'])
    assert states[5] == 'ok' and states[25] == 'timed out' and states[-1] == 'ok'
    assert a.timed_out('grf') is False
    assert a.report()['grf']['dropouts'] == 1


def test_never_received_and_disabled_sensors():
    a = MeasurementAssembler(config_for_case('III'))          # GRF + knee, no EMG
    assert CASE_SENSORS['III'] == ('grf', 'knee')
    assert a.feed('emg', None, EMG, now=T0) is False           # ignored, not an error
    imu(a, T0)
    r = a.report()
    assert r['emg'] == {'state': 'disabled'}
    assert r['grf']['state'] == 'never received' and a.timed_out('grf')
    assert a.rejected['emg'] == 0


def test_emg_without_header_is_put_on_the_imu_timeline_by_its_arrival_time():
    a = MeasurementAssembler(SyncConfig(enabled=('emg',)))
    offset = 100.0                       # IMU stamps from another clock (e.g. a played bag)
    assert a.feed('emg', None, EMG, now=T0 + offset) is False   # no IMU yet: cannot place it
    got = []
    for k in range(40):
        t = T0 + k * DT
        arrival = t + offset + 0.0002
        if k % 2 == 0 and k % 4:         # EMG at 500 Hz, arriving just before its IMU sample...
            a.feed('emg', None, EMG, now=arrival - 0.0001)
        got.append(a.on_imu(t, 0.1, 9.8, 'imu', now=arrival).emg is not None)
        if k % 4 == 0:                   # ... or just after it (goes to the next sample)
            a.feed('emg', None, EMG, now=arrival + 0.0001)
    assert got[3:] == [k % 2 == 0 and k % 4 != 0 or k % 4 == 1 for k in range(3, 40)]
    assert a.rejected['emg'] == 0 and a.report()['emg']['used'] == sum(got)


def test_is_complete_waits_only_for_live_sensors_that_are_due():
    a = MeasurementAssembler(SyncConfig(enabled=('grf', 'emg')))
    for k in range(30):                  # IMU and GRF at 1000 Hz, EMG at 200 Hz
        t = T0 + k * DT
        grf_due = k >= 2                 # once GRF's rate is known (two values)
        emg_due = k >= 15 and k % 5 == 0  # EMG before the first IMU sample is dropped
        assert a.is_complete(t) == (not grf_due and not emg_due), k
        a.feed('grf', t, GRF, 'ankle')
        assert a.is_complete(t) == (not emg_due), k
        if k % 5 == 0:
            a.feed('emg', None, EMG, now=t + 0.0002)    # as imu(): arrives with its sample
        assert a.is_complete(t), k
        imu(a, t)


def test_is_complete_stops_waiting_for_a_timed_out_sensor():
    a = MeasurementAssembler(SyncConfig(enabled=('grf',),
                                        timeouts={'grf': 0.005, 'knee': 0.1, 'emg': 0.1}))
    for k in range(5):
        a.feed('grf', T0 + k * DT, GRF, 'ankle')
        imu(a, T0 + k * DT)
    waiting = [not a.is_complete(T0 + k * DT) for k in range(5, 15)]
    assert waiting[:5] == [True] * 5 and not any(waiting[6:])


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize('values, reason', [
    ((math.nan, 0.0, 0.0), 'force.z nan'),
    ((700.0, math.inf, 0.0), 'force.x inf'),
    ((700.0, 0.0, -math.inf), 'torque.y -inf'),
    ((-1e6, 0.0, 0.0), 'force.z -1000000.0 N outside'),
    ((700.0, 0.0, 1e5), 'torque.y 100000.0'),
    ((700.0, 0.0), 'are not (force_z, force_x, torque_y)'),
])
def test_bad_grf_values_are_rejected_with_a_reason(values, reason):
    a = MeasurementAssembler()
    assert a.feed('grf', T0, values, 'ankle') is False
    assert a.rejected['grf'] == 1 and reason in a.last_reason['grf']
    assert imu(a, T0).grf_z is None


@pytest.mark.parametrize('stamp, reason', [
    (0.0, 'invalid stamp'), (-1.0, 'invalid stamp'), (math.nan, 'invalid stamp'),
    (math.inf, 'invalid stamp'),
])
def test_bad_stamps_are_rejected(stamp, reason):
    a = MeasurementAssembler()
    assert a.feed('grf', stamp, GRF, 'ankle', now=T0) is False
    assert reason in a.last_reason['grf']
    assert a.on_imu(stamp, 0.1, 9.8, 'imu', now=T0) is None
    assert reason in a.last_reason['imu'] and a.rejected['imu'] == 1


@pytest.mark.parametrize('device_clock', [0.0, 3.0, -T0 + 5.0])
def test_a_stamp_far_ahead_of_the_device_clock_is_rejected(device_clock):
    """Stamps on the receiver's clock, 3 s ahead of it, or counting from a boot 5 s ago: after
    a few samples the offset is known, and a stamp 100 s ahead of it is in the future."""
    a = MeasurementAssembler()
    for k in range(5):
        now = T0 + k * DT
        assert a.feed('grf', now + device_clock, GRF, 'ankle', now=now + 0.0001)
        assert a.on_imu(now + device_clock, 0.1, 9.8, 'imu', now=now + 0.0002) is not None
    now = T0 + 5 * DT
    assert a.feed('grf', now + device_clock + 100.0, GRF, 'ankle', now=now) is False
    assert a.on_imu(now + device_clock + 100.0, 0.1, 9.8, 'imu', now=now) is None
    for sensor in ('grf', 'imu'):
        assert 'in the future' in a.last_reason[sensor] and a.rejected[sensor] == 1
        assert float(a.report()[sensor]['clock_offset_s']) == pytest.approx(device_clock, abs=3e-4)


def test_duplicate_and_out_of_order_stamps_are_rejected():
    a = MeasurementAssembler()
    assert imu(a, T0) is not None
    assert imu(a, T0) is None and 'duplicate' in a.last_reason['imu']
    assert imu(a, T0 - 0.01) is None and 'out of order' in a.last_reason['imu']
    a.feed('grf', T0, GRF, 'ankle')
    assert a.feed('grf', T0, GRF, 'ankle') is False and 'duplicate' in a.last_reason['grf']
    assert a.feed('grf', T0 - DT, GRF, 'ankle') is False
    assert not a.jumped and a.resets == 0


def test_backward_time_jump_starts_a_new_timeline():
    a = MeasurementAssembler()
    imu(a, T0 - DT)
    for k in range(5):
        feed_all(a, T0 + k * DT)
        assert imu(a, T0 + k * DT) is not None
    a.feed('grf', T0 + 5 * DT, GRF, 'ankle')       # queued for a sample that never comes
    m = imu(a, T0 - 50.0)                          # a looped bag
    assert m is not None and a.jumped and a.resets == 1
    assert m.grf_z is None                         # the old timeline's values are gone
    feed_all(a, T0 - 50.0 + DT)
    m = imu(a, T0 - 50.0 + DT)
    assert not a.jumped and m.grf_z == GRF[0]
    assert a.report()['grf']['dropouts'] == 0      # a new timeline is not a dropout


def test_sensor_stamp_jumping_backward_restarts_that_sensor():
    a = MeasurementAssembler()
    a.feed('grf', T0, GRF, 'ankle')
    assert a.feed('grf', T0 - 50.0, (500.0, 0.0, 0.0), 'ankle')
    assert imu(a, T0 - 50.0).grf_z == 500.0


def test_long_imu_gap_starts_a_new_timeline():
    a = MeasurementAssembler(SyncConfig(max_gap_s=1.0))
    imu(a, T0)
    assert imu(a, T0 + 0.5) is not None and not a.jumped
    assert imu(a, T0 + 2.0) is not None and a.jumped


def test_absurd_imu_values_leave_the_field_out_but_keep_the_sample():
    a = MeasurementAssembler()
    m = a.on_imu(T0, 1e4, 9.8, 'imu')
    assert m.gyro_y is None and m.acc_z == 9.8 and 'gyro_y 10000.0' in a.last_reason['imu']
    m = a.on_imu(T0 + DT, 0.1, 1e5, 'imu')
    assert m.acc_z is None and m.gyro_y == 0.1
    m = a.on_imu(T0 + 2 * DT, math.nan, math.inf, 'imu')
    assert m.gyro_y is None and m.acc_z is None
    assert a.rejected['imu'] == 4


def test_wrong_frame_ids_are_rejected_unless_any_frame_is_allowed():
    a = MeasurementAssembler()
    assert a.on_imu(T0, 0.1, 9.8, 'base_link') is None
    assert "frame_id 'base_link', expected 'imu'" in a.last_reason['imu']
    assert a.feed('grf', T0, GRF, 'map') is False and "'map'" in a.last_reason['grf']
    lax = MeasurementAssembler(SyncConfig(frames={'imu': '', 'grf': ''}))
    assert lax.feed('grf', T0, GRF, 'map') and lax.on_imu(T0, 0.1, 9.8, 'base_link') is not None


@pytest.mark.parametrize('values, reason', [
    ((['hip', 'ankle'], [0.1, 0.2]), "without 'knee'"),
    ((['hip', 'knee'], [0.1]), '2 names but 1 positions'),
    ((['knee', 'hip'], [0.1]), '2 names but 1 positions'),
    ((['knee'], [0.3], [0.0, 0.0], []), '1 names but 2 velocities'),
    ((['knee'], [0.3], [], [1.0, 2.0]), '1 names but 2 efforts'),
    ((['knee'], [math.nan]), 'knee nan'),
    ((['knee'], [10.0]), 'knee 10.0 rad outside'),
])
def test_bad_joint_states_are_rejected(values, reason):
    a = MeasurementAssembler()
    assert a.feed('knee', T0, values, '') is False
    assert reason in a.last_reason['knee']


def test_knee_is_found_by_name_when_other_joints_come_first():
    a = MeasurementAssembler()
    assert a.feed('knee', T0, (['hip', 'ankle', 'knee'], [0.1, 0.2, 0.7], [0, 0, 0], []), '')
    assert imu(a, T0).knee == 0.7


@pytest.mark.parametrize('values, reason', [
    ([0.1, 0.2, 0.3], 'EMG of size 3'), ([0.1] * 5, 'EMG of size 5'), ([], 'EMG of size 0'),
    ([0.1, math.nan, 0.2, 0.3], 'not finite'), ([0.1, 0.2, 1e6, 0.3], 'outside'),
])
def test_bad_emg_is_rejected(values, reason):
    a = MeasurementAssembler()
    imu(a, T0)
    assert a.feed('emg', None, values, now=T0) is False
    assert reason in a.last_reason['emg']


def test_programming_errors_raise():
    a = MeasurementAssembler()
    with pytest.raises(ValueError, match='unknown sensor'):
        a.feed('baro', T0, (1.0,))
    with pytest.raises(ValueError, match='arrival time'):
        a.feed('emg', None, EMG)
    with pytest.raises(ValueError, match='allowed: grf, knee, emg'):
        SyncConfig(enabled=('grf', 'baro'))
    with pytest.raises(ValueError, match='timeout of knee'):
        SyncConfig(timeouts={'grf': 0.1, 'knee': 0.0, 'emg': 0.1})
    with pytest.raises(ValueError, match='allowed: I, II, III, IV'):
        config_for_case('V')


# ------------------------------------------------------------------------------ property
_number = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(min_value=-50, max_value=1500))
_event = st.tuples(st.sampled_from(['imu', 'grf', 'knee', 'emg']),
                   st.floats(min_value=-0.01, max_value=0.05),   # stamp step, may go back
                   st.lists(_number, min_size=0, max_size=5),
                   st.sampled_from(['imu', 'ankle', '']))


@settings(max_examples=150, deadline=None)
@given(st.lists(_event, max_size=80), st.sampled_from(['I', 'II', 'III', 'IV']))
def test_random_message_sequences_never_raise_and_give_plausible_measurements(events, case):
    a = MeasurementAssembler(config_for_case(case))
    lim = a.config.limits
    t = T0
    for sensor, step, numbers, frame in events:
        t += step
        vals = (numbers + [0.0] * 5)[:5]
        if sensor == 'imu':
            m = a.on_imu(t, vals[0], vals[1], frame, now=T0 + 10)
            if m is None:
                continue
            for v, bound in ((m.gyro_y, lim.gyro_abs), (m.acc_z, lim.acc_abs)):
                assert v is None or (math.isfinite(v) and abs(v) <= bound)
            if m.grf_z is not None:
                assert lim.grf_z[0] <= m.grf_z <= lim.grf_z[1] and math.isfinite(m.grf_torque_y)
            assert m.knee is None or lim.knee[0] <= m.knee <= lim.knee[1]
            assert m.emg is None or (m.emg.shape == (4,) and np.all(np.isfinite(m.emg)))
        elif sensor == 'grf':
            a.feed('grf', t, numbers[:3], frame, now=T0 + 10)
        elif sensor == 'knee':
            a.feed('knee', t, (['knee', 'hip'][:len(numbers) % 3], numbers[:2]), frame)
        else:
            a.feed('emg', None, numbers, now=t)
    assert set(a.report()) == {'imu', 'grf', 'knee', 'emg'}


# ------------------------------------------------------------------------------ every guard
# Each test below fails when the guard it names is removed from core/sync.py.

def test_a_stale_reading_from_a_stalled_driver_is_not_fused_as_current():
    """Guard: a value older than its sensor's timeout is not used. A force driver that stalls
    and then delivers a reading stamped 250 ms ago: not fused, the sensor stays timed out."""
    a = MeasurementAssembler()                       # force timeout 50 ms
    for k in range(10):
        a.feed('grf', T0 + k * DT, GRF, 'ankle')
        assert imu(a, T0 + k * DT).grf_z == GRF[0]
    for k in range(10, 260):                         # the driver stalls for 250 ms
        assert imu(a, T0 + k * DT).grf_z is None
    assert a.feed('grf', T0 + 10 * DT, GRF, 'ankle')  # its old reading arrives now
    m = imu(a, T0 + 260 * DT)
    assert m.grf_z is None and m.grf_torque_y is None
    assert a.timed_out('grf') and a.report()['grf']['state'] == 'timed out'


def test_the_gap_of_a_dropout_does_not_enter_the_sensor_rate():
    """Guard: the interval across a dropout is not averaged into a sensor's period. After the
    force sensor returns, the second reading is waited for again, as before the dropout."""
    a = MeasurementAssembler(SyncConfig(enabled=('grf',),
                                        timeouts={'grf': 0.01, 'knee': 0.1, 'emg': 0.1}))
    for k in range(60):
        t = T0 + k * DT
        if not 20 <= k < 50:                         # 30 ms without the force sensor
            a.feed('grf', t, GRF, 'ankle')
        imu(a, t)
    waiting = [not a.is_complete(T0 + k * DT) for k in (60, 61)]
    assert waiting == [True, True]


def test_a_reading_that_has_arrived_is_not_waited_for_even_from_a_faster_sensor():
    """Guard: a sensor whose value for the IMU sample has arrived is not expected, whatever its
    rate (force at 2 kHz, IMU at 1 kHz)."""
    a = MeasurementAssembler(SyncConfig(enabled=('grf',)))
    for k in range(10):
        t = T0 + k * DT
        a.feed('grf', t - DT / 2, GRF, 'ankle')
        a.feed('grf', t, GRF, 'ankle')
        assert a.is_complete(t), k
        imu(a, t)


def test_a_reading_due_only_for_a_later_imu_sample_is_not_waited_for():
    """Guard: the waiting horizon is at most half an IMU period, whatever the tolerance. Force
    at 100 Hz with a 4 ms tolerance, IMU at 1 kHz: the samples before the next force reading
    are not held for it (it goes to a later sample)."""
    a = MeasurementAssembler(SyncConfig(enabled=('grf',), tolerance_s=0.004))
    complete = []
    for k in range(40):
        t = T0 + k * DT
        if k % 10 == 0:
            a.feed('grf', t, GRF, 'ankle')
        complete.append(a.is_complete(t))
        imu(a, t)
    assert all(complete[20:])


def test_emg_arrival_stamps_stay_between_the_imu_sample_and_the_next():
    """Guards of the arrival stamp: never before the latest IMU sample (EMG whose arrival time
    is before the IMU's is not dropped as old), at most one IMU period after it (EMG that
    arrives while the IMU stalls goes to the next sample, not to one far ahead), and the IMU's
    stamp itself for a non-finite arrival time (which would block the queue)."""
    a = MeasurementAssembler(SyncConfig(enabled=('emg',)))
    for k in range(5):
        imu(a, T0 + k * DT)
    t = T0 + 4 * DT
    assert a.feed('emg', None, EMG, now=t - 1.0)                # "before" the IMU sample
    assert imu(a, t + DT).emg is not None
    assert a.feed('emg', None, EMG, now=t + DT + 0.0002 + 0.05)  # 50 ms after the IMU sample
    assert imu(a, t + 2 * DT).emg is not None
    assert a.feed('emg', None, EMG, now=math.nan)
    assert imu(a, t + 3 * DT).emg is not None
    a.feed('emg', None, EMG, now=t + 3 * DT + 0.0003)
    assert imu(a, t + 4 * DT).emg is not None


def test_a_looped_bag_fuses_nothing_of_the_old_timeline():
    """Guard: a new IMU timeline drops every sensor's queued values. A bag looping 0.2 s back
    while the force sensor falls silent: the force reading queued before the loop is not fused
    when the new timeline passes its stamp."""
    a = MeasurementAssembler()
    imu(a, T0 - DT)
    for k in range(5):
        feed_all(a, T0 + k * DT)
        imu(a, T0 + k * DT)
    a.feed('grf', T0 + 5 * DT, GRF, 'ankle')          # queued for a sample that never comes
    got = [imu(a, T0 - 0.2 + k * DT).grf_z for k in range(220)]
    assert a.resets == 1 and got == [None] * 220
    assert a.report()['grf']['state'] == 'timed out'


@pytest.mark.parametrize('sensor, values, reason', [
    ('grf', (2e4, 0.0, 0.0), 'force.z 20000.0 N outside'),
    ('grf', (700.0, 6000.0, 0.0), 'force.x 6000.0 N outside'),
    ('grf', (700.0, -6000.0, 0.0), 'force.x -6000.0 N outside'),
    ('grf', (700.0, 0.0, -2000.0), 'torque.y -2000.0'),
    ('knee', (['knee'], [-2.0]), 'knee -2.0 rad outside'),
    ('emg', [0.1, -5.0, 0.2, 0.3], 'outside'),
])
def test_finite_values_beyond_each_limit_are_rejected(sensor, values, reason):
    """Guard: every range of Limits, on its own (not only NaN/Inf)."""
    a = MeasurementAssembler()
    imu(a, T0 - DT)
    if sensor == 'emg':
        assert a.feed('emg', None, values, now=T0) is False
    else:
        assert a.feed(sensor, T0, values, 'ankle' if sensor == 'grf' else '') is False
    assert a.rejected[sensor] == 1 and reason in a.last_reason[sensor]


def test_bad_sync_settings_are_refused():
    for name in ('tolerance_s', 'emg_tolerance_s', 'time_jump_s', 'max_gap_s'):
        with pytest.raises(ValueError, match=f'{name} must be >= 0'):
            SyncConfig(**{name: -0.1})


def test_diagnostics_levels_and_problems_follow_the_sensor_states():
    """sensor_statuses: error for a bad IMU, warn for another sensor that is not ok or that had
    rejected values, ok otherwise; report_problems names the sensors that are not ok."""
    from ankle_estimator.core.sync import report_problems, sensor_statuses
    a = MeasurementAssembler(config_for_case('III'))   # GRF + knee
    for k in range(5):
        a.feed('knee', T0 + k * DT, KNEE, '')
        imu(a, T0 + k * DT)
    levels = {n.split(': ')[1]: (level, state) for n, level, state, _ in
              sensor_statuses('node', a.report(), {})}
    assert levels == {'imu': ('ok', 'ok'), 'grf': ('warn', 'never received'),
                      'knee': ('ok', 'ok'), 'emg': ('ok', 'disabled')}
    assert report_problems(a.report()) == ['grf never received']
    a.feed('knee', T0 + 5 * DT, (['hip'], [0.1]), '')
    statuses = sensor_statuses('node', a.report(), {}, imu_timed_out=True)
    levels = {n.split(': ')[1]: (level, state) for n, level, state, _ in statuses}
    assert levels['knee'] == ('warn', 'ok') and levels['imu'] == ('error', 'timed out')


_EDGES = [0.0, -0.0, 1.0, -1.0, 3.0, 10.0, -500.0, 10000.0, 10000.000001, 5000.0, -5000.0001,
          1000.0, -1000.0, 1000.0001, 1e6, -1e6, math.nan, math.inf, -math.inf]


@pytest.mark.parametrize('sensor, width', [('grf', 3), ('emg', 4)])
def test_the_vectorised_value_check_accepts_exactly_what_feed_accepts(sensor, width):
    """valid_values (the replay's check of a whole topic at once) agrees, row by row, with
    what feed accepts, on values at and just beyond every limit, NaN and infinities."""
    rng = np.random.default_rng(3)
    rows = rng.choice(_EDGES, size=(400, width))
    a = MeasurementAssembler()
    a.on_imu(1.0, 0.0, 9.8, now=1.0)
    accepted = [a.feed(sensor, 1.0 + 0.001 * (i + 1) if sensor == 'grf' else None,
                       tuple(row) if sensor == 'grf' else list(row), now=1.0 + 0.001 * (i + 1))
                for i, row in enumerate(rows.tolist())]
    assert 0 < sum(accepted) < len(rows)
    assert valid_values(sensor, rows, a.config.limits).tolist() == accepted

"""The replay's batch stepping (issue 15): the samples' measurements stepped many at a time
through the native estimators' ``step_many`` (``replay_bagdata(batch=True)``, what
``ankle_replay`` runs) write the same output bag (every decoded message of every topic) and the
same counters, reports and input-case lines as one ``step`` per sample (``batch=False``, what
the node runs), on bags that make it take each of its other ways: a new timeline (a restarted
clock, a looped bag), ``input_case: auto`` switching down and back, every message fault, an
estimate that may not be finite, an estimator that raises, an estimator without step_many.
And the whole-bag sync (``whole_bag``, :mod:`ankle_estimator.replay.whole_bag`): where it is
taken, the result of the assembler fed message by message; a bag that breaks one of its
conditions is refused (with that condition named) and synced message by message."""
import dataclasses
import functools

import numpy as np
import pytest

from ankle_estimator.core import native
from ankle_estimator.evaluation.evaluate import without_grf
from ankle_estimator.io.bags import write_trial_bag
from ankle_estimator.replay import cli, pipeline
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial
from test_faults import (MESSAGE_FAULTS, NAN, _at, changed, modify, shift_stamps, trial_messages,
                         write_bag)
from test_native import patch_filter_spec
from test_replay import read_output


@pytest.fixture(scope='module')
def walk():
    return simulate_trial(get_subject(1), 'walk', 3.0, duration_s=9.0, seed=11)


@pytest.fixture(scope='module')
def bags(walk, tmp_path_factory):
    folder = tmp_path_factory.mktemp('batch')
    msgs = trial_messages(walk)
    storm = msgs
    for i, (fault, _, _) in enumerate(MESSAGE_FAULTS.values()):
        storm = _at(fault, 40 * i - 400)(storm)
    outage = simulate_trial(get_subject(2), 'walk', 3.0, duration_s=14.0, seed=6,
                            faults=Faults(dropout_windows=[(3.0, 9.5)], random_dropouts=1))
    looped = msgs + [dataclasses.replace(m, log_ns=m.log_ns + 10**10, k=m.k + walk.n)
                     for m in msgs]
    return {'clean': write_bag(folder / 'clean', msgs),
            'every_message_fault': write_bag(folder / 'storm', storm),
            'restarted_clock': write_bag(folder / 'restarted', shift_stamps(msgs, 900, -5 * 10**9)),
            'looped': write_bag(folder / 'looped', looped),
            'outage_auto_switch': write_trial_bag(folder / 'outage', outage)}


def _same(a, b) -> bool:
    """Decoded messages (rosbags dataclasses, arrays, numbers) equal field by field, floats
    exactly (NaN equal to NaN)."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, True)
    if isinstance(a, float):
        return a == b or (a != a and b != b)
    return a == b


def _replay_both(bag, tmp_path, monkeypatch, **kwargs):
    """(output bag decoded, ReplayResult) of ankle_replay's replay with batch stepping and
    with one step per sample."""
    out = {}
    real = pipeline.replay_bagdata
    for batch in (True, False):
        monkeypatch.setattr(cli, 'replay_bagdata', functools.partial(real, batch=batch))
        path = tmp_path / f'out_{batch}'
        result = cli.replay(bag, path, progress=False, **kwargs)
        out[batch] = read_output(path), result
    return out[True], out[False]


def assert_same_replays(fast, slow):
    (fast_bag, fast_result), (slow_bag, slow_result) = fast, slow
    assert fast_bag.keys() == slow_bag.keys()
    for topic in slow_bag:
        assert len(fast_bag[topic]) == len(slow_bag[topic]), topic
        assert _same(fast_bag[topic], slow_bag[topic]), topic
    assert _same(vars(fast_result.series), vars(slow_result.series))
    assert np.array_equal(fast_result.imu_index, slow_result.imu_index)
    assert fast_result.counters == slow_result.counters
    assert fast_result.report == slow_result.report
    assert fast_result.case_log == slow_result.case_log
    assert _same([(d.index, d.statuses) for d in fast_result.diagnostics],
                 [(d.index, d.statuses) for d in slow_result.diagnostics])


@pytest.mark.parametrize('name', ['clean', 'every_message_fault', 'restarted_clock', 'looped',
                                  'outage_auto_switch'])
@pytest.mark.parametrize('estimator, input_case, match', [
    ('hybrid', 'auto', 'stamp'), ('ukf', 'imu_grf', 'log'), ('hybrid', 'III', 'stamp')])
def test_batch_stepping_writes_the_bag_of_one_step_per_sample(name, estimator, input_case, match,
                                                               bags, tmp_path, monkeypatch):
    fast, slow = _replay_both(bags[name], tmp_path, monkeypatch, estimator=estimator,
                              input_case=input_case, match=match)
    assert_same_replays(fast, slow)
    counters = slow[1].counters
    if name in ('restarted_clock', 'looped'):
        assert counters['time_jumps'] >= 1
    if name == 'outage_auto_switch' and input_case == 'auto':
        assert any('lost' in line for line in slow[1].case_log)
        assert any('back' in line for line in slow[1].case_log)


def test_estimates_that_may_not_be_finite_and_estimator_errors(bags, tmp_path, monkeypatch):
    """A UKF whose prior covariance is 1e301 and whose process model raises at every dt
    beyond 10 ms (the stamp steps of a restarted clock): each estimate stops step_many early
    (the replay checks it), each error is counted and resets the estimator, as per sample."""
    patch_filter_spec(monkeypatch, prior_variance=1e301, max_dt=0.01)
    fast, slow = _replay_both(bags['every_message_fault'], tmp_path, monkeypatch, estimator='ukf',
                              input_case='imu_only')
    assert_same_replays(fast, slow)
    counters = slow[1].counters
    assert counters['callback_errors'] > 0 and 'no model for dt' in counters['last_error']
    assert slow[1].series.covariance.max() >= 1e301


class _NaNAtSomeStamps:
    """The native UKF, its estimate NaN at every 7th stamp of a second: step_many as the
    native one (its early stop after such a row) on one row at a time."""
    name = 'ukf'

    def __init__(self):
        self.inner = native.NativeUKFEstimator()

    def reset(self):
        self.inner.reset()

    @property
    def health(self):
        return self.inner.health

    @staticmethod
    def _bad(stamp) -> bool:
        return round(stamp * 200.0) % 200 % 7 == 3

    def step(self, m):
        e = self.inner.step(m)
        return dataclasses.replace(e, theta=float('nan')) if self._bad(m.stamp) else e

    def step_many(self, stamps, values, present, emg, out, start=0):
        for i in range(start, len(stamps)):
            end = i + 1
            stop, error = self.inner.step_many(stamps[:end], values[:end], present[:end],
                                               emg[:end], out[:end], i)
            if error is not None:
                return i, error
            if self._bad(stamps[i]):
                out[i, 1] = float('nan')
                return end, None
        return len(stamps), None


def test_non_finite_estimates_are_dropped_and_reset_as_per_sample(bags):
    bag = pipeline.read_input(bags['every_message_fault'])
    config = pipeline.node_config('ukf', 'imu_only')
    fast, slow = (pipeline.replay_bagdata(bag, _NaNAtSomeStamps(), config, batch=batch)
                  for batch in (True, False))
    assert pipeline.can_step_many(_NaNAtSomeStamps())
    assert slow.counters['nonfinite_estimates'] > 100
    assert fast.counters == slow.counters and fast.report == slow.report
    assert _same(vars(fast.series), vars(slow.series))
    assert _same([(d.index, d.statuses) for d in fast.diagnostics],
                 [(d.index, d.statuses) for d in slow.diagnostics])


def test_only_estimators_with_step_many_are_batched(bags):
    """The native estimators and input_case auto running them step in batches; the Python
    ones (kf, ekf, lstm, a Python UKF) one sample at a time."""
    for name, backend, batched in [('hybrid', None, True), ('ukf', None, True), ('kf', None, False),
                                   ('ekf', None, False), ('ukf', 'python', False)]:
        params = {} if backend is None else {'backend': backend}
        for case in ('auto', 'imu_grf'):
            config = pipeline.node_config(name, case, parameters=params)
            estimator = pipeline.build_estimator(config, None, ('grf',))
            assert pipeline.can_step_many(estimator) is batched, (name, backend, case)


def test_the_knee_checked_on_the_whole_topic_accepts_what_the_assembler_accepts():
    """ReplayInput checks the knee messages that name only the knee at once: each is accepted
    (with the same value) exactly when the assembler's own check accepts it; the others are
    left to the check per message."""
    from ankle_estimator.core.sync import Limits, _knee_value
    from ankle_estimator.io.bags import BagData, Series
    nan, inf = float('nan'), float('inf')
    states = [(('knee',), [0.3], [], []), (('knee',), [nan], [], []), (('knee',), [3.5], [], []),
              (('knee',), [-1.0], [], []), (('knee',), [3.0], [], []), (('knee',), [inf], [], []),
              (('hip', 'knee'), [0.1, 0.2], [], []), (('knee',), [0.3], [0.0], []),
              (('knee',), [0.3, 0.4], [], []), (('ankle',), [0.3], [], []), (('knee',), [], [], []),
              (('knee',), np.array([0.25]), np.zeros(0), np.zeros(0)), (['knee'], [0.2], [], [])]
    n = len(states)
    joint = np.empty(n, object)
    joint[:] = states
    stamps = np.arange(1, n + 1, dtype=np.int64) * 5_000_000
    imu = Series(stamps, stamps, {'gyro_y': np.zeros(n), 'acc_z': np.zeros(n)})
    knee = Series(stamps, stamps, {'position': np.zeros(n), 'joint_state': joint})
    prepared = pipeline.ReplayInput(BagData('knee', {pipeline.c.IMU: imu, pipeline.c.KNEE: knee}))
    limits = Limits()
    values, checked = prepared.checked(pipeline._KNEE, prepared.values[pipeline._KNEE][2], limits)
    for state, value, ok in zip(states, values, checked):
        expected, reason = _knee_value(state, limits)
        if ok:
            assert reason is None and value == expected and type(value) is float, state
        else:
            assert value is state, state        # left to the assembler, which checks it
    assert checked == [True, False, False, True, True, False, False, False, False, False, False,
                       True, True]


# ------------------------------------------------------------------------- the whole-bag sync
def _per_message_and_whole_bag(bag_path, estimator='hybrid', input_case='auto', parameters=None,
                               edit=None):
    """(result message by message, result of the whole-bag sync, why the whole-bag sync was
    refused or None); ``edit``: BagData -> BagData, applied to the bag as read."""
    bag = pipeline.read_input(bag_path)
    if edit is not None:
        bag = edit(bag)
    config = pipeline.node_config(estimator, input_case, parameters=parameters)
    results = [pipeline.replay_bagdata(bag, pipeline.build_estimator(
        config, None, pipeline.bag_sensors(bag)), config, whole_bag=whole) for whole in (False, True)]
    refusal = []
    real = pipeline.run_whole_bag

    def spy(pipe, *args):
        done = real(pipe, *args)
        refusal.append(None if done else pipe.whole_bag_refusal)
        return done
    try:
        pipeline.run_whole_bag = spy
        results[1] = pipeline.replay_bagdata(bag, pipeline.build_estimator(
            config, None, pipeline.bag_sensors(bag)), config)
    finally:
        pipeline.run_whole_bag = real
    return results[0], results[1], refusal[0]


def assert_same_results(a, b):
    assert _same(vars(a.series), vars(b.series))
    assert np.array_equal(a.imu_index, b.imu_index)
    assert a.counters == b.counters and a.report == b.report
    assert _same([(d.index, d.statuses) for d in a.diagnostics],
                 [(d.index, d.statuses) for d in b.diagnostics])


def _shifted(msgs, topic, log_ns=0, stamp_ns=0, every=1):
    return [dataclasses.replace(m, log_ns=m.log_ns + log_ns, stamp_ns=m.stamp_ns + stamp_ns)
            if m.topic == topic and m.k % every == 0 else m for m in msgs]


@pytest.mark.parametrize('name, estimator, input_case', [
    ('clean', 'hybrid', 'auto'), ('clean', 'ukf', 'imu_grf'), ('outage_auto_switch', 'hybrid', 'auto'),
    ('outage_auto_switch', 'hybrid', 'I'), ('grf_stamped_ahead', 'hybrid', 'IV'),
    ('emg_at_100_hz', 'hybrid', 'auto'), ('emg_at_100_hz_logged_2_ms_late', 'hybrid', 'auto'),
    ('imu_only', 'hybrid', 'auto'), ('one_sample', 'hybrid', 'auto')])
def test_the_whole_bag_sync_gives_what_the_node_does_message_by_message(
        name, estimator, input_case, walk, bags, tmp_path):
    """Where its conditions hold the whole-bag sync is taken and gives the same estimates,
    counters, reports and diagnostics as the assembler fed message by message: a clean walk, a
    force sensor out for 6.5 s (input case auto switching), force stamps 80 ms ahead of the IMU
    (values queued until their stamp is due), EMG at every other sample (and logged 2 ms after
    its IMU sample: fused with the next one, as the node does), the IMU alone, one sample (its
    EMG, logged before any IMU sample, dropped)."""
    msgs = trial_messages(walk)
    extra = {'grf_stamped_ahead': _shifted(msgs, pipeline.c.GRF, stamp_ns=80_000_000),
             'emg_at_100_hz': [m for m in msgs if m.topic != pipeline.c.EMG or m.k % 2 == 0],
             'imu_only': [m for m in msgs if m.topic == pipeline.c.IMU],
             'one_sample': [m for m in msgs if m.k == 0]}
    extra['emg_at_100_hz_logged_2_ms_late'] = _shifted(extra['emg_at_100_hz'], pipeline.c.EMG,
                                                       log_ns=2_000_000)
    path = write_bag(tmp_path / name, extra[name]) if name in extra else bags[name]
    slow, fast, refusal = _per_message_and_whole_bag(path, estimator, input_case)
    assert refusal is None
    assert_same_results(slow, fast)
    assert len(fast.series) == {'one_sample': 1, 'outage_auto_switch': 2800}.get(name, walk.n)


@pytest.mark.parametrize('name, refused', [
    ('every_message_fault', 'frames to check'), ('restarted_clock', 'IMU stamps not increasing'),
    ('grf_logged_late', 'grf: a message the waiting rule could take ahead'),
    ('knee_stamped_30_ms_behind', 'knee: a message the waiting rule could take ahead'),
    ('knee_logged_just_after', 'logged within max_wait_s'),
    ('emg_logged_after_its_imu', 'emg: waited for'),
    ('grf_stamped_far_ahead', 'more queued than the assembler keeps'),
    ('recorder_paused', 'clock offsets spread'), ('held', 'sensors held'),
    ('grf_nan_once', 'grf: frames to check or values rejected'),
    ('grf_messages_all_removed', 'grf: no messages')])
def test_a_bag_the_whole_bag_sync_cannot_take_goes_message_by_message(name, refused, walk, bags,
                                                                       tmp_path):
    """Each condition of the whole-bag sync refuses a bag that breaks it, which is then synced
    message by message (the same result as without the whole-bag sync)."""
    msgs = trial_messages(walk)
    made = {'grf_logged_late': _shifted(msgs, pipeline.c.GRF, log_ns=7_000_000),
            'knee_logged_just_after': _shifted(msgs, pipeline.c.KNEE, log_ns=500_000, every=50),
            'emg_logged_after_its_imu': _shifted(msgs, pipeline.c.EMG, log_ns=400_000),
            'knee_stamped_30_ms_behind': _shifted(msgs, pipeline.c.KNEE, stamp_ns=-30_000_000),
            'grf_nan_once': modify(msgs, pipeline.c.GRF, [500], lambda m: changed(m, force_z=NAN)),
            'grf_stamped_far_ahead': _shifted(msgs, pipeline.c.GRF, stamp_ns=200_000_000),
            'recorder_paused': [dataclasses.replace(m, log_ns=m.log_ns + 300_000_000)
                                if m.k >= 900 else m for m in msgs]}
    path = write_bag(tmp_path / name, made[name]) if name in made else bags.get(name, bags['clean'])
    parameters = {'held': {'hold_sensors': 'knee'},       # and the EMG due before max_wait_s:
                  'emg_logged_after_its_imu': {'max_wait_s': 0.0002}}.get(name)
    edit = {'grf_messages_all_removed':      # the topic left empty, as ankle_eval --grf-dropout 0:1
            lambda bag: without_grf(bag, 0.0, 1.0)}.get(name)
    slow, fast, refusal = _per_message_and_whole_bag(path, parameters=parameters, edit=edit)
    assert refusal is not None and refused in refusal, refusal
    assert_same_results(slow, fast)


def test_emg_arrival_stamps_are_nudged_as_one_message_at_a_time():
    """whole_bag's vectorized nudge against the assembler's rule applied message by message:
    a stamp not after the newest becomes the next float after it (runs of equal stamps, steps
    back, NaN)."""
    import math
    from ankle_estimator.replay.whole_bag import _nudge_increasing
    rng = np.random.default_rng(3)
    for _ in range(200):
        stamps = np.round(np.cumsum(rng.normal(0.001, 0.002, 60)), 3) + 10.0
        stamps[rng.integers(0, 60, 3)] = np.nan
        expected, newest = [], None
        for stamp in stamps.tolist():
            if newest is not None and stamp <= newest:
                stamp = math.nextafter(newest, math.inf)
            expected.append(stamp)
            newest = stamp
        _nudge_increasing(stamps)
        np.testing.assert_array_equal(stamps, expected)


def test_measurement_rows_give_back_the_measurements_of_their_arrays():
    """A row of MeasurementRows as a Measurement (what the whole-bag sync gives input case
    auto for the rows it steps alone and its warm-up history) has step_many's values of that
    row: its arrays are the row's again; built from Measurements, they are the ones given."""
    from ankle_estimator.interface import Measurement
    ms = [Measurement(0.01, 0.5, 9.8), Measurement(0.02, -0.1, 9.7, 700.0, 12.0, -3.5, 0.4,
                                                   np.array([0.1, 0.2, 0.3, 0.4])),
          Measurement(0.03, 0.2, 9.9, knee=0.3), Measurement(0.04, emg=np.array([1.0, 2, 3, 4]))]
    given = native.MeasurementRows.of(ms)
    assert [given[k] for k in range(len(ms))] == ms
    built = native.MeasurementRows(*given.arrays)
    again = native.measurement_arrays([built[k] for k in range(len(ms))])
    for a, b in zip(again, given.arrays):
        np.testing.assert_array_equal(a, b)
    assert built[0].grf_z is None and built[2].knee == 0.3 and built[3].gyro_y is None
    tail = built.rows(1, 3)
    assert len(tail) == 2 and tail[0].grf_torque_y == -3.5 and tail.values.flags.c_contiguous

"""Issue 6, message faults through the replay tool: every bad input of the issue written into a
bag with rosbags' own Writer and its Jazzy typestore (not this project's writer), replayed with
``ankle_replay`` (:func:`ankle_estimator.replay.cli.replay`, the CLI minus argparse, and ``main``).

For every fault: the replay succeeds, every estimate it writes is finite with a symmetric
positive definite covariance and F_z >= 0, the bad messages are rejected and counted in the
diagnostics with a reason, and the good ones around them are used. Recovery: after a NaN burst,
a backward time jump, a 10x-rate burst and a force sensor that stops and comes back, the error
over the last strides is that of a clean run (docs/faults.md lists every case).

The helpers at the top (:class:`Msg`, :func:`trial_messages`, the fault transforms) are shared
with test_node_faults.py, which publishes the same faulty streams to a running hybrid_node.
"""
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import List

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ankle_estimator import contract as c
from ankle_estimator.io.estimate_bag import COVARIANCE_TOPIC, DIAGNOSTICS_TOPIC
from ankle_estimator.core.lstm.io import default_model_path
from ankle_estimator.replay.cli import main, replay
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial

JAZZY = get_typestore(Stores.ROS2_JAZZY)
T = JAZZY.types
START_NS = 1_700_000_000 * 10**9
#: The lstm estimator's model: the shipped case IV LSTM. The hybrid runs as deployed (no model
#: given: the shipped two-model default, the LSTM plus the end-to-end F_z model).
MODEL_IV = default_model_path('IV')
NAN = math.nan


# ================================================================ message streams (shared)
@dataclass
class Msg:
    """One contract message as a sensor driver would send it.

    ``values``: /imu ``gyro_y, acc_z`` [rad/s, m/s^2]; /grf ``force_z, force_x, torque_y``
    [N, N m]; /knee/joint_states ``name, position, velocity, effort`` (lists); /emg ``data``
    (list). ``other``: the value of every *unused* numeric field (orientation, covariances, the
    other axes, ...). ``k``: index of the simulated sample it belongs to."""
    topic: str
    log_ns: int                 # when it was received (bag log time)
    stamp_ns: int               # header stamp (/emg has no header)
    values: dict
    frame: str = ''
    k: int = -1
    other: float = 0.0


def trial_messages(trial, start_ns: int = START_NS, samples=None) -> List[Msg]:
    """The contract messages of the ``samples`` (indices, default all) of ``trial`` in the order
    a simulator sends them (GRF, knee, EMG, then the IMU message of the sample), received at
    their stamp."""
    stamps = start_ns + np.round(trial.stamp * 1e9).astype(np.int64)
    out = []
    for k in (range(trial.n) if samples is None else samples):
        s = int(stamps[k])
        if trial.grf_published[k]:
            out.append(Msg(c.GRF, s, s, {'force_z': float(trial.grf_z[k]),
                                         'force_x': float(trial.grf_x[k]),
                                         'torque_y': -float(trial.grf_torque_y[k])}, c.GRF_FRAME, k))
        if trial.knee_published[k]:
            out.append(Msg(c.KNEE, s, s, {'name': [c.KNEE_JOINT], 'position': [float(trial.knee[k])],
                                          'velocity': [], 'effort': []}, '', k))
        if trial.emg_published[k]:
            out.append(Msg(c.EMG, s, s, {'data': [float(v) for v in trial.emg[k]]}, '', k))
        if trial.imu_published[k]:
            out.append(Msg(c.IMU, s, s, {'gyro_y': float(trial.gyro_y[k]),
                                         'acc_z': float(trial.acc_z[k])}, c.IMU_FRAME, k))
    return out


def changed(msg: Msg, **values) -> Msg:
    """A copy of ``msg`` with some ``values`` replaced."""
    return dataclasses.replace(msg, values={**msg.values, **values})


def modify(msgs, topic, ks, fn) -> List[Msg]:
    """``msgs`` with ``fn(msg)`` in place of the messages of ``topic`` of the samples ``ks``."""
    ks = set(ks)
    return [fn(m) if m.topic == topic and m.k in ks else m for m in msgs]


def drop(msgs, topic, ks) -> List[Msg]:
    ks = set(ks)
    return [m for m in msgs if not (m.topic == topic and m.k in ks)]


def shift_stamps(msgs, from_k, delta_ns) -> List[Msg]:
    """Every header stamp from sample ``from_k`` on moved by ``delta_ns`` (log times unchanged):
    a restarted clock (``delta_ns`` < 0)."""
    return [dataclasses.replace(m, stamp_ns=m.stamp_ns + delta_ns) if m.k >= from_k else m
            for m in msgs]


# --- as rosbags objects (bags) ---------------------------------------------------------------
def _header(stamp_ns: int, frame: str):
    return T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](
        int(stamp_ns // 10**9), int(stamp_ns % 10**9)), frame)


def _vec(x, y, z):
    return T['geometry_msgs/msg/Vector3'](float(x), float(y), float(z))


def rosbags_message(m: Msg):
    """The rosbags (Jazzy typestore) object of ``m``."""
    v, o = m.values, m.other
    if m.topic == c.IMU:
        cov = np.full(9, o)
        orientation_cov = cov.copy()
        orientation_cov[0] = -1.0 if o == 0.0 else o
        orientation = T['geometry_msgs/msg/Quaternion'](o, o, o, 1.0 if o == 0.0 else o)
        return T['sensor_msgs/msg/Imu'](
            _header(m.stamp_ns, m.frame), orientation, orientation_cov, _vec(o, v['gyro_y'], o), cov,
            _vec(o, o, v['acc_z']), cov)
    if m.topic == c.GRF:
        wrench = T['geometry_msgs/msg/Wrench'](_vec(v['force_x'], o, v['force_z']),
                                               _vec(o, v['torque_y'], o))
        return T['geometry_msgs/msg/WrenchStamped'](_header(m.stamp_ns, m.frame), wrench)
    if m.topic == c.KNEE:
        return T['sensor_msgs/msg/JointState'](
            _header(m.stamp_ns, m.frame), list(v['name']), np.array(v['position'], float),
            np.array(v['velocity'], float), np.array(v['effort'], float))
    dim = T['std_msgs/msg/MultiArrayDimension'](','.join(c.EMG_MUSCLES), len(v['data']), len(v['data']))
    return T['std_msgs/msg/Float32MultiArray'](T['std_msgs/msg/MultiArrayLayout']([dim], 0),
                                               np.array(v['data'], np.float32))


def write_bag(path: Path, msgs: List[Msg], storage=StoragePlugin.MCAP) -> Path:
    """A rosbag2 bag (metadata v9) of ``msgs`` written by rosbags' Writer, in log-time order."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {t: w.add_connection(t, c.TOPIC_TYPES[t], typestore=JAZZY) for t in c.SENSOR_TOPICS}
        for m in sorted(msgs, key=lambda m: m.log_ns):
            w.write(conns[m.topic], m.log_ns,
                    JAZZY.serialize_cdr(rosbags_message(m), c.TOPIC_TYPES[m.topic]))
    return path


# ================================================================ replay and its output
def read_output(path: Path) -> dict:
    """Arrays of a replay output bag: ``stamp`` [ns], ``theta``, ``theta_dot``, ``torque``,
    ``grf_z``, ``cov`` (n, 3, 3); ``statuses``: every /diagnostics message as ``{sensor or
    'estimator': (level, message, {key: value})}``, ``status``: the last of them."""
    joint, wrench, cov, statuses, joint_std, wrench_std = [], [], [], [], [], []
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            msg = JAZZY.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == DIAGNOSTICS_TOPIC:
                statuses.append({s.name.split(': ')[-1]: (int(s.level), s.message,
                                                          {kv.key: kv.value for kv in s.values})
                                 for s in msg.status})
            else:
                {c.ANKLE_ESTIMATE: joint, c.GRF_ESTIMATE: wrench, COVARIANCE_TOPIC: cov,
                 c.ANKLE_ESTIMATE_STD: joint_std, c.GRF_ESTIMATE_STD: wrench_std}[
                    conn.topic].append(msg)
    # the standard deviations: the estimate's headers, the covariance's diagonal
    assert [m.header for m in joint_std] == [m.header for m in joint]
    assert [m.header for m in wrench_std] == [m.header for m in wrench]
    std = np.sqrt(np.array([np.diag(np.reshape(m.data, (3, 3))) for m in cov]).reshape(-1, 3))
    np.testing.assert_allclose(np.array([(m.position[0], m.velocity[0]) for m in joint_std]
                                        ).reshape(-1, 2), std[:, :2], rtol=1e-12)
    np.testing.assert_allclose([m.wrench.force.z for m in wrench_std], std[:, 2], rtol=1e-12)
    return {'stamp': np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in joint]),
            'theta': np.array([m.position[0] for m in joint]),
            'theta_dot': np.array([m.velocity[0] for m in joint]),
            'torque': np.array([m.effort[0] for m in joint]),
            'grf_z': np.array([m.wrench.force.z for m in wrench]),
            'cov': np.array([m.data for m in cov]).reshape(-1, 3, 3),
            'statuses': statuses, 'status': statuses[-1] if statuses else {}}


def run_replay(tmp_path: Path, msgs: List[Msg], name: str = 'in', estimator: str = 'hybrid',
               **kwargs) -> dict:
    """Write ``msgs`` as a bag, replay it with ``estimator`` and return :func:`read_output`
    plus ``counters`` (the replay's final counters)."""
    bag = write_bag(tmp_path / name, msgs)
    model = str(MODEL_IV) if estimator == 'lstm' else None
    result = replay(bag, tmp_path / f'{name}_out', estimator=estimator, model=model,
                    progress=False, **kwargs)
    out = read_output(tmp_path / f'{name}_out')
    out['counters'] = result.counters
    return out


# ================================================================ the faults
K = 1000            # the faults start at sample K (5 s into the 9 s walk at 200 Hz)
BAD = range(K, K + 5)
STAMPED = (c.IMU, c.GRF, c.KNEE)


def _everything_twice(msgs):
    """Every message of the samples BAD received twice (the copy 50 us later)."""
    out = []
    for m in msgs:
        out.append(m)
        if m.k in BAD:
            out.append(dataclasses.replace(m, log_ns=m.log_ns + 50_000))
    return out


def _swap_stamps(msgs, k):
    """Samples k and k+1 of the stamped topics exchange their stamps: k+1 arrives second but
    is older (out of order)."""
    stamp = {(m.topic, m.k): m.stamp_ns for m in msgs}
    return [dataclasses.replace(m, stamp_ns=stamp[(m.topic, 2 * k + 1 - m.k)])
            if m.topic in STAMPED and m.k in (k, k + 1) else m for m in msgs]


def _set_stamp(msgs, ks, stamp_ns):
    return [dataclasses.replace(m, stamp_ns=stamp_ns(m)) if m.topic in STAMPED and m.k in ks
            else m for m in msgs]


def _all(msgs, topic, fn):
    return [fn(m) if m.topic == topic else m for m in msgs]


def one_each(msgs, topic, changes) -> List[Msg]:
    """Sample ``K + i`` of ``topic`` gets ``changes[i]`` (a dict of values, or a function)."""
    fns = {K + i: (ch if callable(ch) else (lambda m, ch=ch: changed(m, **ch)))
           for i, ch in enumerate(changes)}
    return [fns[m.k](m) if m.topic == topic and m.k in fns else m for m in msgs]


def _frame(frame):
    return lambda m: dataclasses.replace(m, frame=frame)


# name -> (transform of the clean messages, {sensor: (rejected count, last reason)},
#          IMU samples without an estimate)
MESSAGE_FAULTS = {
    'imu NaN, Inf, gyro 1e4 rad/s, acc 1e5 m/s^2': (lambda ms: one_each(ms, c.IMU, [
        {'gyro_y': NAN}, {'acc_z': math.inf}, {'gyro_y': 1e4}, {'acc_z': 1e5},
        {'gyro_y': -math.inf, 'acc_z': NAN}]), {'imu': (6, 'acc_z nan m/s^2 outside +-160')}, 0),
    'grf NaN, Inf, force -1e6 N': (lambda ms: one_each(ms, c.GRF, [
        {'force_z': NAN}, {'force_x': -math.inf}, {'torque_y': NAN}, {'torque_y': 1e5},
        {'force_z': -1e6}]), {'grf': (5, 'force.z -1000000.0 N outside [-500, 10000]')}, 0),
    'knee NaN, Inf, 10 rad': (lambda ms: one_each(ms, c.KNEE, [
        {'position': [NAN]}, {'position': [10.0]}, {'position': [math.inf]}]),
        {'knee': (3, 'knee inf rad outside [-1, 3]')}, 0),
    'emg NaN, 1e6': (lambda ms: one_each(ms, c.EMG, [
        {'data': [0.1, 1e6, 0.1, 0.1]}, {'data': [0.1, NAN, 0.1, 0.1]}]),
        {'emg': (2, 'not finite or outside [-1, 10]')}, 0),
    'stamps duplicated': (_everything_twice, {'imu': (5, 'duplicate stamp'),
                                              'grf': (5, 'duplicate stamp'),
                                              'knee': (5, 'duplicate stamp')}, 0),
    'stamps out of order': (lambda ms: _swap_stamps(ms, K),
                            {'imu': (1, 'out of order'), 'grf': (1, 'out of order'),
                             'knee': (1, 'out of order')}, 1),
    'stamps zero': (lambda ms: _set_stamp(ms, BAD, lambda m: 0),
                    {'imu': (5, 'invalid stamp 0.0'), 'grf': (5, 'invalid stamp 0.0'),
                     'knee': (5, 'invalid stamp 0.0')}, 5),
    'stamps far in the future': (lambda ms: _set_stamp(ms, BAD, lambda m: m.stamp_ns + 1000 * 10**9),
                                 {'imu': (5, 'in the future'), 'grf': (5, 'in the future'),
                                  'knee': (5, 'in the future')}, 5),
    'wrong frame_id': (lambda ms: one_each(one_each(ms, c.IMU, [_frame('base_link')] * 2), c.GRF,
                                           [_frame('map')] * 3),
                       {'imu': (2, "frame_id 'base_link', expected 'imu'"),
                        'grf': (3, "frame_id 'map', expected 'ankle'")}, 2),
    'JointState without knee': (lambda ms: one_each(ms, c.KNEE, [
        {'name': ['hip', 'ankle'], 'position': [0.1, 0.2]}, {'name': [], 'position': []}]),
        {'knee': (2, "without 'knee'")}, 0),
    'JointState arrays of mismatched length': (lambda ms: one_each(ms, c.KNEE, [
        {'name': ['hip', c.KNEE_JOINT], 'position': [0.1]},
        {'position': [0.3, 0.2]}, {'velocity': [0.0, 0.0]}, {'effort': [1.0, 2.0, 3.0]}]),
        {'knee': (4, '1 names but 3 efforts')}, 0),
    'EMG of size 3 and 5': (lambda ms: one_each(ms, c.EMG, [
        {'data': [0.1, 0.1, 0.1]}, {'data': [0.1] * 5}]), {'emg': (2, 'EMG of size 5')}, 0),
}


# ================================================================ checks
WARN = 1


@pytest.fixture(scope='module')
def walk():
    """9 s walk at 3 km/h, 200 Hz, every sensor of input case IV."""
    return simulate_trial(get_subject(1), 'walk', 3.0, duration_s=9.0, seed=11)


@pytest.fixture(scope='module')
def clean(walk, tmp_path_factory):
    """The hybrid's replay of the walk without faults."""
    return run_replay(tmp_path_factory.mktemp('clean'), trial_messages(walk), 'clean')


def assert_sane(out: dict) -> None:
    """Every written estimate finite and within the filter's physical bounds, covariance
    symmetric positive definite."""
    for key in ('theta', 'theta_dot', 'torque', 'grf_z', 'cov'):
        assert np.isfinite(out[key]).all(), key
    assert len(out['theta']) == len(out['grf_z']) == len(out['cov']) > 0
    assert ((-0.7 <= out['theta']) & (out['theta'] <= 0.6)).all()
    assert (np.abs(out['theta_dot']) <= 20.0).all() and (out['grf_z'] >= 0.0).all()
    np.testing.assert_allclose(out['cov'], np.transpose(out['cov'], (0, 2, 1)), rtol=0, atol=1e-12)
    assert np.linalg.eigvalsh(out['cov']).min() > 0.0


def same_stamps_later(out: dict, ref: dict, after_s: float):
    """Indices into ``out`` and ``ref`` of the IMU stamps both have, ``after_s`` into the bag."""
    common, i, j = np.intersect1d(out['stamp'], ref['stamp'], return_indices=True)
    late = common >= START_NS + int(after_s * 1e9)
    return i[late], j[late]


@pytest.mark.parametrize('name', MESSAGE_FAULTS)
def test_bad_message_is_rejected_counted_and_the_estimate_carries_on(name, walk, clean, tmp_path):
    """The bad messages are rejected with a reason and counted; the others are used: an IMU
    sample loses an estimate only if its stamp or frame is unusable, and 3 s after the fault
    the estimates are those of the clean replay again."""
    fault, expected, lost = MESSAGE_FAULTS[name]
    out = run_replay(tmp_path, fault(trial_messages(walk)))
    assert_sane(out)
    assert len(out['stamp']) == walk.n - lost
    for sensor in ('imu', 'grf', 'knee', 'emg'):
        level, _, values = out['status'][sensor]
        count, reason = expected.get(sensor, (0, ''))
        assert (int(values['rejected']), level >= WARN) == (count, count > 0), sensor
        assert reason in values['last_reason'], (sensor, values['last_reason'])
    i, j = same_stamps_later(out, clean, 8.0)
    assert len(i) > 150
    assert np.abs(out['grf_z'][i] - clean['grf_z'][j]).max() < 1.0
    assert np.abs(out['theta'][i] - clean['theta'][j]).max() < 0.005


HARMLESS = {
    'NaN in every field the estimator does not use': lambda ms: [
        dataclasses.replace(changed(m, velocity=[NAN], effort=[NAN]) if m.topic == c.KNEE else m,
                            other=NAN) for m in ms],
    'knee after other joints': lambda ms: _all(ms, c.KNEE, lambda m: changed(
        m, name=['hip', c.KNEE_JOINT, 'ankle'], position=[0.1, m.values['position'][0], 0.2])),
}


@pytest.mark.parametrize('name', HARMLESS)
def test_harmless_oddities_change_nothing(name, walk, clean, tmp_path):
    """NaN in orientation, covariances, the unused axes, the knee's velocity and effort; the
    knee listed among other joints (looked up by name): the same estimates as without."""
    out = run_replay(tmp_path, HARMLESS[name](trial_messages(walk)))
    for key in ('stamp', 'theta', 'theta_dot', 'grf_z', 'torque', 'cov'):
        np.testing.assert_array_equal(out[key], clean[key], err_msg=key)
    assert all(int(out['status'][s][2]['rejected']) == 0 for s in ('imu', 'grf', 'knee', 'emg'))


def _at(fault, offset: int):
    """``fault`` moved ``offset`` samples later."""
    def moved(msgs):
        shifted = fault([dataclasses.replace(m, k=m.k - offset) for m in msgs])
        return [dataclasses.replace(m, k=m.k + offset) for m in shifted]
    return moved


def test_every_fault_in_one_bag_through_the_cli(walk, tmp_path, capsys):
    """All the message faults above, 0.2 s apart in one bag, through ``ankle_replay`` (main):
    exit code 0, the summary line, each rejection counted."""
    msgs = trial_messages(walk)
    totals = {s: 0 for s in ('imu', 'grf', 'knee', 'emg')}
    lost = 0
    for i, (fault, expected, n_lost) in enumerate(MESSAGE_FAULTS.values()):
        msgs = _at(fault, 40 * i - 400)(msgs)
        for sensor, (count, _) in expected.items():
            totals[sensor] += count
        lost += n_lost
    bag = write_bag(tmp_path / 'storm', msgs)
    capsys.readouterr()
    assert main([str(bag), str(tmp_path / 'out'), '--no-progress']) == 0
    summary = capsys.readouterr().out
    skipped = sum(m.topic == c.IMU for m in msgs) - (walk.n - lost)    # duplicates included
    assert summary.startswith(f'ankle_replay: wrote {tmp_path / "out"}: {walk.n - lost} estimates, '
                              f'{skipped} IMU samples skipped'), summary
    out = read_output(tmp_path / 'out')
    assert_sane(out)
    assert {s: int(out['status'][s][2]['rejected']) for s in totals} == totals


# ================================================================ time, silence, bursts
def test_looped_bag_starts_a_new_timeline_and_replays_the_second_pass_like_the_first(walk, clean,
                                                                                      tmp_path):
    """The same walk twice (stamps jump back 9 s, a looped bag): the jump resets the estimator
    once, counted; nothing of the first pass leaks into the second, which gives the first
    pass's estimates (after its first second: the new timeline's first IMU sample goes
    without the sensor values that came just before it)."""
    first = trial_messages(walk)
    later = int((walk.t[-1] + 1.0) * 1e9)
    second = [dataclasses.replace(m, log_ns=m.log_ns + later) for m in first]
    out = run_replay(tmp_path, first + second)
    assert_sane(out)
    assert out['counters']['time_jumps'] == 1 and out['counters']['filter_resets'] == 1
    assert int(out['status']['estimator'][2]['time_jumps']) == 1
    n = walk.n
    assert len(out['stamp']) == 2 * n
    np.testing.assert_array_equal(out['stamp'][n:], clean['stamp'])
    settled = slice(300, None)   # after 1.5 s: the hybrid's 2 s adaptation window has forgotten the first pass
    np.testing.assert_allclose(out['theta'][n:][settled], clean['theta'][settled], atol=1e-3)
    np.testing.assert_allclose(out['grf_z'][n:][settled], clean['grf_z'][settled], atol=0.1)
    assert all(int(out['status'][s][2]['rejected']) == 0 for s in ('imu', 'grf', 'knee', 'emg'))


@pytest.mark.parametrize('name', ['kf', 'ekf', 'ukf', 'lstm', 'hybrid'])
def test_reset_forgets_the_previous_timeline(name, walk):
    """What the node and replay do on a time jump: after reset() an estimator gives exactly what
    a new one gives (regression: the hybrid kept the LSTM's online body mass of before)."""
    from ankle_estimator.core.factory import make_estimator
    from ankle_estimator.core.filters.estimators import measurements_from_trial
    other = measurements_from_trial(simulate_trial(get_subject(3), 'walk', 4.0, 6.0, seed=2))
    kwargs = {'model_path': str(MODEL_IV)} if name == 'lstm' else {}
    used = make_estimator(name, **kwargs)
    for m in measurements_from_trial(walk)[:1000]:
        used.step(m)
    used.reset()
    fresh = make_estimator(name, **kwargs)
    np.testing.assert_array_equal([used.step(m).x for m in other], [fresh.step(m).x for m in other])


def test_restarted_clock_resets_once_and_keeps_estimating(walk, tmp_path):
    """From 6 s on the stamps restart at 100 s after the epoch (a sensor's clock rebooted): one
    reset, every sample estimated, nothing rejected."""
    k = 1200
    delta = 100 * 10**9 - (START_NS + int(round(walk.stamp[k] * 1e9)))
    out = run_replay(tmp_path, shift_stamps(trial_messages(walk), k, delta))
    assert_sane(out)
    assert out['counters']['time_jumps'] == 1 and len(out['stamp']) == walk.n
    assert (out['stamp'][k:] < 200 * 10**9).all() and (out['stamp'][:k] > START_NS - 1).all()
    assert all(int(out['status'][s][2]['rejected']) == 0 for s in ('imu', 'grf', 'knee', 'emg'))


@pytest.mark.parametrize('sensor, topic', [('grf', c.GRF), ('knee', c.KNEE), ('emg', c.EMG)])
def test_a_sensor_that_stops_is_reported_timed_out_and_used_again_when_it_returns(
        walk, tmp_path, sensor, topic):
    """2 s without the sensor (samples 1000-1399): diagnostics say 'timed out' meanwhile, then
    'ok' with one dropout; every IMU sample is estimated throughout."""
    out = run_replay(tmp_path, drop(trial_messages(walk), topic, range(1000, 1400)))
    assert_sane(out)
    assert len(out['stamp']) == walk.n
    states = [s[sensor][1] for s in out['statuses']]
    assert states[:4] == ['ok'] * 4 and states[5] == 'timed out' and states[-1] == 'ok', states
    assert int(out['status'][sensor][2]['dropouts']) == 1
    assert 'timed out' in out['statuses'][5]['estimator'][1]


@pytest.mark.parametrize('topic', [c.GRF, c.KNEE, c.EMG])
def test_a_sensor_that_never_starts_is_reported_and_the_rest_estimated(walk, tmp_path, topic):
    out = run_replay(tmp_path, [m for m in trial_messages(walk) if m.topic != topic])
    assert_sane(out)
    assert len(out['stamp']) == walk.n
    sensor = {c.GRF: 'grf', c.KNEE: 'knee', c.EMG: 'emg'}[topic]
    assert out['status'][sensor][1] == 'never received'
    assert out['status']['estimator'][0] == WARN


def test_imu_that_stops_for_longer_than_max_gap_restarts_the_estimator(walk, tmp_path):
    """2 s without /imu (> max_gap_s = 1 s): no estimates meanwhile (nothing to step on), a new
    timeline (reset) when it returns; the other sensors' messages of the gap are not used."""
    out = run_replay(tmp_path, drop(trial_messages(walk), c.IMU, range(1000, 1400)))
    assert_sane(out)
    assert len(out['stamp']) == walk.n - 400 and out['counters']['time_jumps'] == 1


def test_arrival_bursts_get_one_estimate_each_fused_with_their_own_readings(walk, clean, tmp_path):
    """Every second, 10 samples' messages arrive at once (a stalled driver, 10x and more the
    rate): one estimate per IMU sample, stamped like it; the stamped sensors are matched by
    stamp, so the force estimate is the clean one."""
    def stall(m):
        if m.k % 200 < 190:
            return m
        return dataclasses.replace(m, log_ns=START_NS + int(round(walk.t[m.k - m.k % 200 + 199] * 1e9)))
    out = run_replay(tmp_path, [stall(m) for m in trial_messages(walk)])
    assert_sane(out)
    np.testing.assert_array_equal(out['stamp'], clean['stamp'])
    assert np.abs(out['grf_z'] - clean['grf_z']).max() < 5.0
    assert np.abs(out['theta'] - clean['theta']).max() < 0.02
    assert all(int(out['status'][s][2]['rejected']) == 0 for s in ('imu', 'grf', 'knee', 'emg'))


# ================================================================ gating, stuck, failures
def test_implausible_but_in_range_readings_are_gated_by_their_innovation(walk, clean, tmp_path):
    """A 30 rad/s gyro spike and a 5000 N force spike (inside the sensors' ranges, far outside
    what the filter predicts): left out by the NIS gate, counted, the estimate unmoved."""
    msgs = modify(trial_messages(walk), c.IMU, [K], lambda m: changed(m, gyro_y=30.0))
    msgs = modify(msgs, c.GRF, [K + 100], lambda m: changed(m, force_z=5000.0))
    out = run_replay(tmp_path, msgs)
    assert_sane(out)
    values = out['status']['estimator'][2]
    assert int(values['gated.gyro']) >= 1 and int(values['gated.grf']) >= 1
    assert abs(out['theta_dot'][K] - clean['theta_dot'][K]) < 0.5
    assert abs(out['grf_z'][K + 100] - clean['grf_z'][K + 100]) < 50.0


def test_a_stuck_force_sensor_is_detected(walk, tmp_path):
    """30 bit-identical force readings in a row: from the 10th on rejected as stuck."""
    frozen = next(m for m in trial_messages(walk) if m.topic == c.GRF and m.k == K).values
    out = run_replay(tmp_path, modify(trial_messages(walk), c.GRF, range(K, K + 30),
                                      lambda m: changed(m, **frozen)))
    assert_sane(out)
    assert int(out['status']['estimator'][2]['stuck.grf']) == 30 - 10 + 1


class _FailingEstimator:
    """Test double: a real UKF whose step returns NaN at one stamp and raises at another."""

    def __init__(self, nan_at: int, raise_at: int):
        from ankle_estimator.core.filters.estimators import make_estimator
        self.inner, self.name = make_estimator('ukf'), 'failing'
        self.nan_at, self.raise_at = nan_at * 1e-9, raise_at * 1e-9
        self.resets = 0

    def reset(self):
        self.resets += 1
        self.inner.reset()

    def step(self, m):
        if abs(m.stamp - self.raise_at) < 1e-6:
            raise FloatingPointError('test failure')
        est = self.inner.step(m)
        if abs(m.stamp - self.nan_at) < 1e-6:
            est = dataclasses.replace(est, theta=NAN)
        return est


def test_a_nan_estimate_or_an_estimator_exception_is_never_written(walk, tmp_path):
    """The node's rule, in replay: a non-finite estimate is not written, an exception skips the
    sample; both reset the estimator and are counted."""
    from ankle_estimator.io.bags import read_sensor_bag
    from ankle_estimator.replay.pipeline import node_config, replay_bagdata
    bag = read_sensor_bag(write_bag(tmp_path / 'in', trial_messages(walk)), truth=False)
    nan_at, raise_at = int(bag.imu.stamp_ns[K]), int(bag.imu.stamp_ns[K + 50])
    estimator = _FailingEstimator(nan_at, raise_at)
    result = replay_bagdata(bag, estimator, node_config('ukf'))
    counters = result.counters
    assert (counters['nonfinite_estimates'], counters['callback_errors']) == (1, 1)
    assert counters['samples_skipped'] == 2 and 'FloatingPointError' in counters['last_error']
    assert estimator.resets == 1 + 2          # the replay's own first reset, then one per failure
    assert len(result.series) == walk.n - 2 and np.isfinite(result.series.theta).all()
    written = set((result.series.stamp_sec.astype(np.int64) * 10**9
                   + result.series.stamp_nanosec).tolist())
    assert nan_at not in written and raise_at not in written


class PoisonedUKF:
    """Test double: the real UKF, whose covariance is made NaN just before the step at
    ``stamp`` [s] (a numerical failure inside the filter)."""
    name = 'ukf'

    def __init__(self, stamp: float):
        from ankle_estimator.core.filters.estimators import make_estimator
        self.inner, self.stamp = make_estimator('ukf'), stamp

    def reset(self):
        self.inner.reset()

    @property
    def health(self) -> dict:
        return self.inner.health

    def step(self, m):
        if abs(m.stamp - self.stamp) < 1e-6:
            self.inner.core.P = np.full_like(self.inner.core.P, NAN)
        return self.inner.step(m)


def test_a_numerical_failure_reinitializes_the_filter_and_is_reported_as_a_filter_reset(walk,
                                                                                       tmp_path):
    """The filter re-initializes instead of publishing NaN and says so: its own 'resets' and,
    as hybrid_node counts them, in 'filter_resets'."""
    from ankle_estimator.io.bags import read_sensor_bag
    from ankle_estimator.replay.pipeline import node_config, replay_bagdata
    bag = read_sensor_bag(write_bag(tmp_path / 'in', trial_messages(walk)), truth=False)
    result = replay_bagdata(bag, PoisonedUKF(bag.imu.stamp_ns[K] * 1e-9), node_config('ukf'))
    assert len(result.series) == walk.n and np.isfinite(result.series.theta).all()
    values = {name.split(': ')[-1]: v for name, _, _, v in result.diagnostics[-1].statuses}
    assert values['estimator']['resets'] == 1
    assert values['estimator']['filter_resets'] == 1


# ================================================================ recovery
def errors(out: dict, trial, after_s: float) -> dict:
    """RMSE of the angle (plain and offset-free) [rad] and of F_z [N] of the estimates stamped
    ``after_s`` seconds into ``trial`` or later."""
    stamps = START_NS + np.round(trial.stamp * 1e9).astype(np.int64)
    i = np.searchsorted(stamps, out['stamp'])
    ok = (i < trial.n) & (stamps[np.minimum(i, trial.n - 1)] == out['stamp'])
    ok &= trial.t[np.minimum(i, trial.n - 1)] >= after_s
    e_theta = out['theta'][ok] - trial.theta[i[ok]]
    e_grf = out['grf_z'][ok] - trial.grf_z_true[i[ok]]
    return {'theta': float(np.sqrt(np.mean(e_theta ** 2))), 'theta_offset_free': float(np.std(e_theta)),
            'grf_z': float(np.sqrt(np.mean(e_grf ** 2)))}


STRIDE_S = 1.2          # stride time of the 3 km/h walk [s]
TOLERANCE = {'theta': 0.002, 'theta_offset_free': 0.002, 'grf_z': 2.0}   # [rad], [rad], [N]


def assert_recovered(faulty: dict, clean: dict) -> None:
    """'Normal accuracy': within 15 % (plus a small absolute margin) of the clean run's error."""
    for key, tol in TOLERANCE.items():
        assert faulty[key] <= 1.15 * clean[key] + tol, (key, faulty[key], clean[key])


@pytest.fixture(scope='module')
def unseen_walk():
    """24 s walk at 3 km/h of a subject the LSTM never saw, 200 Hz."""
    return simulate_trial(get_subject(2, seed=1000), 'walk', 3.0, duration_s=24.0, seed=5)


@pytest.fixture(scope='module')
def unseen_clean(unseen_walk, tmp_path_factory):
    return run_replay(tmp_path_factory.mktemp('unseen'), trial_messages(unseen_walk), 'clean')


def _nan_everywhere(m: Msg) -> Msg:
    return changed(m, **{k: [NAN] * len(v) if isinstance(v, list) else NAN
                         for k, v in m.values.items() if k != 'name'})


RECOVERY = {   # name -> (transform, end of the fault [s])
    'NaN burst (0.5 s, every sensor field)': (
        lambda ms: [_nan_everywhere(m) if 1600 <= m.k < 1700 else m for m in ms], 8.5),
    'backward time jump (5 s, at 8 s)': (lambda ms: shift_stamps(ms, 1600, -5 * 10**9), 8.0),
    'force sensor stops for 2 s and returns': (lambda ms: drop(ms, c.GRF, range(1600, 2000)), 10.0),
}


@pytest.mark.parametrize('name', RECOVERY)
def test_after_the_fault_the_estimate_returns_to_its_normal_accuracy(name, unseen_walk,
                                                                      unseen_clean, tmp_path):
    """Error from three strides after the fault to the end of the walk vs the clean run's."""
    fault, end_s = RECOVERY[name]
    out = run_replay(tmp_path, fault(trial_messages(unseen_walk)))
    assert_sane(out)
    if 'jump' in name:      # map the jumped stamps back onto the trial's timeline
        assert out['counters']['time_jumps'] == 1
        out['stamp'] = np.where(np.arange(len(out['stamp'])) >= 1600, out['stamp'] + 5 * 10**9,
                                out['stamp'])
    after = end_s + 3 * STRIDE_S
    assert_recovered(errors(out, unseen_walk, after), errors(unseen_clean, unseen_walk, after))


def test_while_the_force_sensor_is_missing_the_lstm_carries_the_force(unseen_walk, tmp_path):
    """During the 2 s without /grf the hybrid's F_z comes from the LSTM (its pseudo-measurement
    is fused): within 5 % of the force range of the truth (holding the last reading or the
    model alone would be off by a whole stance)."""
    out = run_replay(tmp_path, drop(trial_messages(unseen_walk), c.GRF, range(1600, 2000)))
    stamps = START_NS + np.round(unseen_walk.stamp * 1e9).astype(np.int64)
    inside = (out['stamp'] >= stamps[1600]) & (out['stamp'] < stamps[2000])
    truth = unseen_walk.grf_z_true[1600:2000]
    assert inside.sum() == 400
    assert np.sqrt(np.mean((out['grf_z'][inside] - truth) ** 2)) < 0.05 * np.ptp(unseen_walk.grf_z_true)
    assert 'nis.lstm_grf' in out['statuses'][9]['estimator'][2]


def test_after_a_10x_rate_burst_the_estimate_returns_to_its_normal_accuracy(tmp_path):
    """A 100 Hz stream with one second at 1000 Hz (stamps 1 ms apart, every topic): one
    estimate per IMU sample, and the error after it is that of the plain 100 Hz stream."""
    fast = simulate_trial(get_subject(2, seed=1000), 'walk', 3.0, duration_s=24.0, rate_hz=1000.0,
                          seed=5)
    every = trial_messages(fast)
    base = [m for m in every if m.k % 10 == 0]
    burst = [m for m in every if m.k % 10 == 0 or 8000 <= m.k < 9000]
    clean = run_replay(tmp_path, base, 'base')
    out = run_replay(tmp_path, burst, 'burst')
    assert_sane(out)
    assert len(out['stamp']) == len(clean['stamp']) + 900
    after = 9.0 + 3 * STRIDE_S
    assert_recovered(errors(out, fast, after), errors(clean, fast, after))

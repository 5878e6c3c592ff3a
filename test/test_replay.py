"""ankle_replay: one estimate per IMU sample, deterministic, foreign bags, truth unseen, errors,
interruption."""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ankle_estimator import contract as c
from ankle_estimator.io import estimate_bag
from ankle_estimator.io.bags import write_trial_bag
from ankle_estimator.io.estimate_bag import COVARIANCE_TOPIC, DIAGNOSTICS_TOPIC, OUTPUT_TYPES
from ankle_estimator.replay.cli import main, replay
from ankle_estimator.replay.pipeline import ReplayError
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

JAZZY = get_typestore(Stores.ROS2_JAZZY)
T = JAZZY.types
START = 1_700_000_000 * 10**9
SCRIPT = str(Path(sys.executable).with_name('ankle_replay'))
ESTIMATE_TOPICS = (COVARIANCE_TOPIC, c.ANKLE_ESTIMATE, c.GRF_ESTIMATE, c.ANKLE_ESTIMATE_STD,
                   c.GRF_ESTIMATE_STD)


@pytest.fixture(scope='module')
def trial():
    """5 s walk with a force dropout."""
    return simulate_trial(get_subject(1), 'walk', 3.0, duration_s=5.0, seed=11,
                          faults=Faults(dropout_windows=[(2.0, 2.6)]))


@pytest.fixture(scope='module')
def own_bag(trial, tmp_path_factory):
    return write_trial_bag(tmp_path_factory.mktemp('own') / 'walk', trial)


@pytest.fixture(scope='module')
def baseline(own_bag, tmp_path_factory):
    """Decoded output of a UKF replay of the project's own bag."""
    out = tmp_path_factory.mktemp('base') / 'out'
    replay(own_bag, out, estimator='ukf', progress=False)
    return read_output(out)


# --- helpers ------------------------------------------------------------------------------------
def read_output(path, namespace=''):
    """topic -> list of (log_ns, decoded message) of an output bag."""
    ns = '/' + namespace.strip('/') if namespace else ''
    out = {}
    with Reader(path) as reader:
        for conn, log_ns, raw in reader.messages():
            msg = JAZZY.deserialize_cdr(raw, conn.msgtype)
            # the fast path's bytes are exactly what rosbags' serializer makes of the message
            if conn.topic != DIAGNOSTICS_TOPIC:
                assert bytes(JAZZY.serialize_cdr(msg, conn.msgtype)) == bytes(raw)
            topic = conn.topic[len(ns):] if conn.topic != DIAGNOSTICS_TOPIC else conn.topic
            out.setdefault(topic, []).append((log_ns, msg))
    return out


def estimates(decoded):
    """(stamp_ns, theta, theta_dot, torque, F_z, covariance) arrays of decoded output."""
    joint = decoded[c.ANKLE_ESTIMATE]
    wrench = decoded[c.GRF_ESTIMATE]
    cov = decoded[COVARIANCE_TOPIC]
    stamp = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in joint])
    assert [m.header.stamp for _, m in joint] == [m.header.stamp for _, m in wrench]
    return {'stamp': stamp,
            'theta': np.array([m.position[0] for _, m in joint]),
            'theta_dot': np.array([m.velocity[0] for _, m in joint]),
            'torque': np.array([m.effort[0] for _, m in joint]),
            'grf_z': np.array([m.wrench.force.z for _, m in wrench]),
            'cov': np.array([m.data for _, m in cov]).reshape(-1, 3, 3)}


def assert_same_estimates(a, b):
    ea, eb = estimates(a), estimates(b)
    for key in ea:
        np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)


def _header(stamp_ns, frame):
    return T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](
        int(stamp_ns // 10**9), int(stamp_ns % 10**9)), frame)


def write_foreign_bag(path, trial, storage=StoragePlugin.MCAP, version=9, namespace='',
                      truth=True, extra_topics=True, corrupt_truth=False, latency_ns=None):
    """The trial written message by message with rosbags' own Writer and Jazzy typestore (not
    with this project's writer): knee JointState with another joint first, EMG without layout,
    unrelated extra topics, optional namespace and per-topic receive latency (log - stamp)."""
    ns = '/' + namespace.strip('/') if namespace else ''
    latency_ns = latency_ns or {}
    stamps = START + np.round(trial.stamp * 1e9).astype(np.int64)
    zero3 = T['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0)
    with Writer(path, version=version, storage_plugin=storage) as w:
        conns = {}

        def add(topic, msgtype):
            conns[topic] = w.add_connection(topic, msgtype, typestore=JAZZY)

        for topic in c.SENSOR_TOPICS + (c.TRUTH_TOPICS if truth else ()):
            add(ns + topic, c.TOPIC_TYPES[topic])
        if extra_topics:
            add('/rosout_like', 'std_msgs/msg/String')
            add(ns + '/imu_raw', 'sensor_msgs/msg/Imu')
            if ns:
                add(c.IMU, 'sensor_msgs/msg/Imu')      # a decoy outside the namespace

        def put(topic, k, msg, msgtype):
            log = int(stamps[k]) + latency_ns.get(topic.removeprefix(ns), 0)
            w.write(conns[topic], log, JAZZY.serialize_cdr(msg, msgtype))

        for k in range(trial.n):
            s = stamps[k]
            if trial.imu_published[k]:
                imu = T['sensor_msgs/msg/Imu'](
                    _header(s, c.IMU_FRAME), T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0),
                    np.r_[-1.0, np.zeros(8)], T['geometry_msgs/msg/Vector3'](0.0, trial.gyro_y[k], 0.0),
                    np.zeros(9), T['geometry_msgs/msg/Vector3'](0.0, 0.0, trial.acc_z[k]), np.zeros(9))
                put(ns + c.IMU, k, imu, 'sensor_msgs/msg/Imu')
                if extra_topics:
                    put(ns + '/imu_raw', k, imu, 'sensor_msgs/msg/Imu')
                    if ns:
                        decoy = T['sensor_msgs/msg/Imu'](
                            imu.header, imu.orientation, imu.orientation_covariance, zero3,
                            np.zeros(9), zero3, np.zeros(9))
                        put(c.IMU, k, decoy, 'sensor_msgs/msg/Imu')
            if trial.grf_published[k]:
                wrench = T['geometry_msgs/msg/Wrench'](
                    T['geometry_msgs/msg/Vector3'](trial.grf_x[k], 0.0, trial.grf_z[k]),
                    T['geometry_msgs/msg/Vector3'](0.0, c.GRF_TORQUE_Y_SIGN * trial.grf_torque_y[k], 0.0))
                put(ns + c.GRF, k, T['geometry_msgs/msg/WrenchStamped'](
                    _header(s, c.GRF_FRAME), wrench), 'geometry_msgs/msg/WrenchStamped')
            if trial.knee_published[k]:
                put(ns + c.KNEE, k, T['sensor_msgs/msg/JointState'](
                    _header(s, ''), ['hip', 'knee'], np.array([0.3, trial.knee[k]]),
                    np.zeros(0), np.zeros(0)), 'sensor_msgs/msg/JointState')
            if trial.emg_published[k]:
                put(ns + c.EMG, k, T['std_msgs/msg/Float32MultiArray'](
                    T['std_msgs/msg/MultiArrayLayout']([], 0),
                    np.asarray(trial.emg[k], np.float32)), 'std_msgs/msg/Float32MultiArray')
            if truth:
                bad = 1e6 if corrupt_truth else 1.0
                put(ns + c.ANKLE_TRUTH, k, T['sensor_msgs/msg/JointState'](
                    _header(s, ''), ['ankle'], np.array([trial.theta[k] * bad]),
                    np.array([trial.theta_dot[k] * bad]), np.array([trial.ankle_moment[k]])),
                    'sensor_msgs/msg/JointState')
                wrench = T['geometry_msgs/msg/Wrench'](
                    T['geometry_msgs/msg/Vector3'](0.0, 0.0, -trial.grf_z_true[k] if corrupt_truth
                                                   else trial.grf_z_true[k]),
                    T['geometry_msgs/msg/Vector3'](0.0, c.GRF_TORQUE_Y_SIGN * trial.grf_torque_true[k], 0.0))
                put(ns + c.GRF_TRUTH, k, T['geometry_msgs/msg/WrenchStamped'](
                    _header(s, c.GRF_FRAME), wrench), 'geometry_msgs/msg/WrenchStamped')
            if extra_topics and k % 100 == 0:
                w.write(conns['/rosout_like'], int(s),
                        JAZZY.serialize_cdr(T['std_msgs/msg/String']('hello'), 'std_msgs/msg/String'))
    return path


# --- the output ---------------------------------------------------------------------------------
def test_one_estimate_per_imu_sample_stamped_like_it(trial, baseline):
    imu_stamps = START + np.round(trial.stamp[trial.imu_published] * 1e9).astype(np.int64)
    e = estimates(baseline)
    np.testing.assert_array_equal(e['stamp'], imu_stamps)
    for topic in ESTIMATE_TOPICS:
        assert len(baseline[topic]) == len(imu_stamps)
        # logged at the IMU sample's log time (= its stamp in this bag)
        np.testing.assert_array_equal([log for log, _ in baseline[topic]], imu_stamps)
    for key in ('theta', 'theta_dot', 'torque', 'grf_z', 'cov'):
        assert np.isfinite(e[key]).all(), key
    np.testing.assert_allclose(e['cov'], np.transpose(e['cov'], (0, 2, 1)))
    assert (np.linalg.eigvalsh(e['cov']) > 0).all()
    assert all(m.header.frame_id == c.GRF_FRAME for _, m in baseline[c.GRF_ESTIMATE])
    assert all(list(m.name) == ['ankle'] for _, m in baseline[c.ANKLE_ESTIMATE])
    # the estimate tracks the truth (a loose bound: this is the UKF without a model)
    assert np.sqrt(np.mean((e['grf_z'] - trial.grf_z_true) ** 2)) < 0.2 * np.ptp(trial.grf_z_true)


def test_diagnostics_once_per_second_of_bag_time(trial, baseline):
    diags = baseline[DIAGNOSTICS_TOPIC]
    duration = trial.stamp[-1] - trial.stamp[0]
    assert int(duration) - 1 <= len(diags) <= int(duration) + 1
    logs = np.array([log for log, _ in diags])
    np.testing.assert_allclose(np.diff(logs) * 1e-9, 1.0, atol=0.006)
    names = {s.name: s for s in diags[-1][1].status}
    values = {kv.key: kv.value for kv in names['ankle_replay: estimator'].values}
    assert values['estimator'] == 'ukf' and 'filter_resets' in values
    assert any(k.startswith('nis') or k.endswith('nis') for k in values)
    grf = {kv.key: kv.value for kv in names['ankle_replay: grf'].values}
    assert int(grf['rejected']) == 0 and int(grf['received']) > 0


def test_metadata_is_version_9_mcap_with_the_node_topics(own_bag, tmp_path):
    out = tmp_path / 'out'
    replay(own_bag, out, estimator='kf', progress=False)
    import yaml
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    types = {t['topic_metadata']['name']: t['topic_metadata']['type']
             for t in meta['topics_with_message_count']}
    assert types == OUTPUT_TYPES
    assert not list(tmp_path.glob('*.partial'))


def test_deterministic(own_bag, baseline, tmp_path):
    replay(own_bag, tmp_path / 'again', estimator='ukf', progress=False)
    again = read_output(tmp_path / 'again')
    assert_same_estimates(baseline, again)
    assert [(log, m) for log, m in again[DIAGNOSTICS_TOPIC]] == \
        [(log, m) for log, m in baseline[DIAGNOSTICS_TOPIC]]


def test_the_command_pauses_the_garbage_collector_and_restores_it(own_bag, tmp_path, monkeypatch):
    """ankle_replay runs with the cyclic collector off (bench/bench_replay.py: about 10 % of its
    CPU) and leaves it as it found it, on, or off, and after an error."""
    import gc
    from ankle_estimator.replay import cli
    seen = []
    original = cli.replay
    monkeypatch.setattr(cli, 'replay', lambda *a, **k: seen.append(gc.isenabled()) or original(*a, **k))
    assert main([str(own_bag), str(tmp_path / 'a'), '--estimator', 'ukf', '--no-progress']) == 0
    assert seen == [False] and gc.isenabled()
    assert main([str(own_bag), str(tmp_path / 'a'), '--no-progress']) == 1     # OUT exists
    assert gc.isenabled()
    gc.disable()
    try:
        assert main([str(own_bag), str(tmp_path / 'b'), '--estimator', 'ukf', '--no-progress']) == 0
        assert not gc.isenabled()
    finally:
        gc.enable()


def _diagnostic_array(typestore, series, record, hardware_id):
    """The DiagnosticArray of a replay's diagnostics record, as rosbags' message."""
    t = typestore.types
    i = record.index
    return t['diagnostic_msgs/msg/DiagnosticArray'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=int(series.stamp_sec[i]), nanosec=int(series.stamp_nanosec[i])), frame_id=''),
        status=[t['diagnostic_msgs/msg/DiagnosticStatus'](
            level=estimate_bag._LEVELS[level], name=name, message=message,
            hardware_id=hardware_id,
            values=[t['diagnostic_msgs/msg/KeyValue'](key=str(k), value=estimate_bag._text(v))
                    for k, v in values.items()])
            for name, level, message, values in record.statuses])


def test_diagnostics_are_serialized_as_rosbags_serializes_them(own_bag, tmp_path):
    from ankle_estimator.io.messages import TYPESTORE
    result = replay(own_bag, tmp_path / 'out', progress=False)
    records = list(result.diagnostics)
    odd = estimate_bag.DiagnosticsRecord(records[0].index, [
        ('ünïcode', 'warn', 'µs: 3 bytes', {'k': 1.5, 'ä': 'x' * 7}), ('', 'error', '', {})])
    assert len(records) >= 5 and all(r.statuses for r in records)
    for record in records + [odd]:
        expected = TYPESTORE.serialize_cdr(_diagnostic_array(TYPESTORE, result.series, record, 'hw'),
                                           'diagnostic_msgs/msg/DiagnosticArray')
        assert estimate_bag._diagnostic_cdr(result.series, record, 'hw') == bytes(expected)


# --- foreign bags ---------------------------------------------------------------------------------
@pytest.mark.parametrize('storage,version', [(StoragePlugin.MCAP, 9), (StoragePlugin.MCAP, 8),
                                             (StoragePlugin.SQLITE3, 9),
                                             (StoragePlugin.SQLITE3, 8)])
def test_foreign_bags_give_the_same_estimates(trial, baseline, tmp_path, storage, version):
    bag = write_foreign_bag(tmp_path / 'foreign', trial, storage, version)
    replay(bag, tmp_path / 'out', estimator='ukf', progress=False)
    assert_same_estimates(baseline, read_output(tmp_path / 'out'))


def test_namespace_and_bare_mcap_file(trial, baseline, tmp_path):
    bag = write_foreign_bag(tmp_path / 'ns', trial, namespace='robot1')
    bare = tmp_path / 'bare.mcap'
    shutil.copy(next(bag.glob('*.mcap')), bare)
    assert main([str(bare), str(tmp_path / 'out'), '--estimator', 'ukf', '--namespace',
                 'robot1', '--no-progress']) == 0
    out = read_output(tmp_path / 'out', namespace='robot1')
    assert_same_estimates(baseline, out)
    with Reader(tmp_path / 'out') as reader:
        assert {conn.topic for conn in reader.connections} == {
            '/robot1' + t for t in ESTIMATE_TOPICS} | {DIAGNOSTICS_TOPIC}


def test_ground_truth_never_reaches_the_estimator(trial, baseline, tmp_path):
    corrupt = write_foreign_bag(tmp_path / 'corrupt', trial, corrupt_truth=True)
    none = write_foreign_bag(tmp_path / 'none', trial, truth=False, extra_topics=False)
    for bag in (corrupt, none):
        replay(bag, tmp_path / f'out_{bag.name}', estimator='ukf', progress=False)
        assert_same_estimates(baseline, read_output(tmp_path / f'out_{bag.name}'))


def test_recorded_receive_latencies_are_waited_for(trial, baseline, tmp_path):
    """Log times as a recorder writes them (IMU first, the others a little later): the node's
    waiting rule fuses each sample with its own values; after the start the estimates equal
    those of the bag logged at the stamps."""
    latency = {c.IMU: 200_000, c.GRF: 500_000, c.KNEE: 400_000, c.EMG: 600_000}
    bag = write_foreign_bag(tmp_path / 'late', trial, latency_ns=latency)
    replay(bag, tmp_path / 'out', estimator='ukf', progress=False)
    late, base = estimates(read_output(tmp_path / 'out')), estimates(baseline)
    np.testing.assert_array_equal(late['stamp'], base['stamp'])
    after = late['stamp'] > late['stamp'][0] + 2 * 10**9
    np.testing.assert_allclose(late['grf_z'][after], base['grf_z'][after], atol=1.0)
    np.testing.assert_allclose(late['theta'][after], base['theta'][after], atol=1e-3)


def test_faulty_messages_do_not_crash_nor_give_nan(trial, tmp_path):
    """NaN and absurd values, a duplicated and an out-of-order stamp, a backward jump (a looped
    bag): rejected and counted, the filter reset on the jump, no NaN out."""
    bad = simulate_trial(get_subject(1), 'walk', 3.0, duration_s=5.0, seed=11)
    bad.gyro_y[100] = np.nan
    bad.grf_z[200] = -1e6
    bad.acc_z[300] = 1e5
    bad.stamp[400] = bad.stamp[399]                # duplicate
    bad.stamp[500] = bad.stamp[498] + 0.001        # out of order (before 499)
    bad.stamp[700:] -= 2.0                         # jumps back 2 s
    bag = write_trial_bag(tmp_path / 'bad', bad)
    result = replay(bag, tmp_path / 'out', estimator='ukf', progress=False)
    e = estimates(read_output(tmp_path / 'out'))
    for key in ('theta', 'theta_dot', 'torque', 'grf_z', 'cov'):
        assert np.isfinite(e[key]).all(), key
    assert result.counters['time_jumps'] >= 1 and result.counters['filter_resets'] >= 1
    status = {s.name: {kv.key: kv.value for kv in s.values}
              for s in read_output(tmp_path / 'out')[DIAGNOSTICS_TOPIC][-1][1].status}
    assert int(status['ankle_replay: imu']['rejected']) >= 2
    assert int(status['ankle_replay: grf']['rejected']) >= 1


def test_node_parameter_file(own_bag, baseline, tmp_path, capsys):
    """The shipped hybrid_node.yaml (the node's defaults) gives the same estimates; a bad value
    in a parameter file is one line naming the file and the parameter."""
    shipped = Path(__file__).resolve().parent.parent / 'config' / 'hybrid_node.yaml'
    assert main([str(own_bag), str(tmp_path / 'out'), '--params-file', str(shipped),
                 '--estimator', 'ukf', '--no-progress']) == 0
    assert_same_estimates(baseline, read_output(tmp_path / 'out'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    estimator: ukf\n    grf_timeout_s: -1.0\n')
    capsys.readouterr()
    assert main([str(own_bag), str(tmp_path / 'out2'), '--params-file', str(bad),
                 '--no-progress']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'bad.yaml' in err[0] and 'grf_timeout_s' in err[0]
    assert not (tmp_path / 'out2').exists()


# --- errors and interruption ----------------------------------------------------------------------
def test_errors_are_one_line_with_exit_code(own_bag, tmp_path):
    text = tmp_path / 'notes.txt'
    text.write_text('not a bag\n')
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    corrupt = tmp_path / 'corrupt.mcap'
    corrupt.write_bytes(b'\x89MCAP0\r\n' + os.urandom(300))
    empty_dir = tmp_path / 'empty_dir'
    empty_dir.mkdir()
    other = tmp_path / 'other'
    with Writer(other, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=JAZZY)
        w.write(conn, START, JAZZY.serialize_cdr(T['std_msgs/msg/String']('hi'),
                                                 'std_msgs/msg/String'))
    grf_only = tmp_path / 'grf_only'
    with Writer(grf_only, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(c.GRF, c.TOPIC_TYPES[c.GRF], typestore=JAZZY)
        zero3 = T['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0)
        w.write(conn, START, JAZZY.serialize_cdr(T['geometry_msgs/msg/WrenchStamped'](
            _header(START, c.GRF_FRAME), T['geometry_msgs/msg/Wrench'](zero3, zero3)),
            c.TOPIC_TYPES[c.GRF]))
    bad_model = tmp_path / 'model.safetensors'
    bad_model.write_bytes(b'garbage')
    exists = tmp_path / 'exists'
    exists.mkdir()
    cases = {
        'missing': ([str(tmp_path / 'nope'), str(tmp_path / 'out1')], 'nope'),
        'text': ([str(text), str(tmp_path / 'out2')], 'notes.txt'),
        'empty': ([str(empty), str(tmp_path / 'out3')], 'empty.mcap'),
        'corrupt': ([str(corrupt), str(tmp_path / 'out4')], 'corrupt.mcap'),
        'empty_dir': ([str(empty_dir), str(tmp_path / 'out5')], 'empty_dir'),
        'no_contract': ([str(other), str(tmp_path / 'out6')], 'other'),
        'no_imu': ([str(grf_only), str(tmp_path / 'out8'), '--estimator', 'ukf'], 'grf_only'),
        'bad_model': ([str(own_bag), str(tmp_path / 'out7'), '--estimator', 'lstm', '--model',
                       str(bad_model)], 'model'),
        'out_exists': ([str(own_bag), str(exists), '--estimator', 'ukf'], 'exists'),
    }
    procs = {name: subprocess.Popen([SCRIPT, *argv, '--no-progress'], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, (argv, _) in cases.items()}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        lines = err.strip().splitlines()
        assert proc.returncode != 0, name
        assert len(lines) == 1 and lines[0].startswith('ankle_replay: error: '), (name, err)
        assert cases[name][1] in lines[0], (name, err)
        assert 'Traceback' not in err + out, name
    assert not any(tmp_path.glob('out*')) and list(exists.iterdir()) == []


def test_truncated_mcap_is_replayed_up_to_the_break_with_a_warning(tmp_path, capsys):
    walk = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=20.0, seed=2)
    data = next(write_trial_bag(tmp_path / 'walk', walk).glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 7 // 10])     # the MCAP's later chunks and index are gone
    assert main([str(cut), str(tmp_path / 'out'), '--estimator', 'kf', '--no-progress']) == 0
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('ankle_replay: warning: ') and 'cut.mcap' in err[0]
    assert captured.out.startswith('ankle_replay: wrote ')
    n = len(read_output(tmp_path / 'out')[c.ANKLE_ESTIMATE])
    assert 0 < n < walk.n


def test_interrupted_write_leaves_nothing(own_bag, tmp_path, monkeypatch):
    """Ctrl-C while the output's chunks are written."""
    from ankle_estimator.io import mcap_chunks
    calls = {'n': 0}
    real = mcap_chunks.chunk_record

    def chunk_record(*args):
        calls['n'] += 1
        if calls['n'] == 1:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(mcap_chunks, 'chunk_record', chunk_record)
    with pytest.raises(KeyboardInterrupt):
        replay(own_bag, tmp_path / 'out', estimator='ukf', progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_sigterm_while_replaying_leaves_nothing(tmp_path):
    """SIGTERM once the estimator runs (its progress bar has started): exit 143, one line, no
    output folder and no partial one."""
    long = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=300.0, seed=3)
    bag = write_trial_bag(tmp_path / 'long', long, truth=False)
    out = tmp_path / 'out'
    # a 5-minute bag and the ekf, a Python estimator: the replay runs for many seconds after
    # its progress bar starts
    proc = subprocess.Popen([SCRIPT, str(bag), str(out), '--estimator', 'ekf'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    os.set_blocking(proc.stderr.fileno(), False)
    seen, end = b'', time.monotonic() + 60
    while b'sample' not in seen and proc.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
        seen += proc.stderr.read() or b''
    assert proc.poll() is None, 'finished before it could be stopped'
    proc.send_signal(signal.SIGTERM)
    _, rest = proc.communicate(timeout=120)
    err = (seen + rest).decode()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert err.rstrip().splitlines()[-1].endswith('ankle_replay: interrupted, no output written')
    assert 'Traceback' not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['long']


def test_replay_error_is_raised_for_existing_output(own_bag, tmp_path):
    (tmp_path / 'out').mkdir()
    with pytest.raises(ReplayError, match='exists'):
        replay(own_bag, tmp_path / 'out', estimator='ukf', progress=False)


# --- the hybrid (needs the shipped LSTM model) ----------------------------------------------------
def _default_model_missing() -> bool:
    from ankle_estimator.core.lstm.io import default_model_path
    return not default_model_path('IV').is_file()


needs_model = pytest.mark.skipif(_default_model_missing(), reason='no shipped LSTM model yet')


@needs_model
def test_hybrid_replay_one_estimate_per_sample_no_nan(trial, own_bag, tmp_path):
    replay(own_bag, tmp_path / 'out', estimator='hybrid', progress=False)
    e = estimates(read_output(tmp_path / 'out'))
    assert len(e['stamp']) == int(trial.imu_published.sum())
    for key in ('theta', 'theta_dot', 'torque', 'grf_z', 'cov'):
        assert np.isfinite(e[key]).all(), key


@needs_model
def test_calibration_walk_is_used(tmp_path):
    """--calibration with a walk of the same user (with truth) removes the user's angle offset:
    the replayed walk's angle error falls (a subject of the suite's own cohort: measured 7.54
    -> 2.52 %, 0.33); only the calibration walk's truth is read."""
    from ankle_estimator.core.metrics import nrmse_pct
    from conftest import SUITE_COHORT_SEED
    person = get_subject(1, seed=SUITE_COHORT_SEED)
    cal = write_trial_bag(tmp_path / 'cal', simulate_trial(person, 'walk', 3.0, duration_s=20.0, seed=12))
    trial = simulate_trial(person, 'walk', 4.0, duration_s=10.0, seed=13)
    bag = write_trial_bag(tmp_path / 'walk', trial, truth=False)
    assert main([str(bag), str(tmp_path / 'plain'), '--estimator', 'hybrid', '--no-progress']) == 0
    assert main([str(bag), str(tmp_path / 'calibrated'), '--estimator', 'hybrid',
                 '--calibration', str(cal), '--no-progress']) == 0
    plain = estimates(read_output(tmp_path / 'plain'))
    calibrated = estimates(read_output(tmp_path / 'calibrated'))
    np.testing.assert_array_equal(plain['stamp'], calibrated['stamp'])
    warm = trial.t >= 2.0
    errors = [nrmse_pct(trial.theta, e['theta'], warm) for e in (plain, calibrated)]
    assert errors[1] < 0.5 * errors[0], errors


def test_messages_logged_after_the_wait_are_fused_by_their_stamps(trial, baseline, tmp_path):
    """A recorder that logged the force sensor and the knee 3 ms after their IMU sample (longer
    than the node's 1 ms wait, shorter than the 5 ms IMU period): by stamps (the default) every
    sample is fused with its own values, as the live node fused them when they reached it in
    time, and the estimates after the first samples equal those of the bag logged at the stamps;
    replaying the 1 ms wait on these log times (--match log) leaves the force sensor out."""
    latency = {c.IMU: 0, c.GRF: 3_000_000, c.KNEE: 3_000_000, c.EMG: 100_000}
    bag = write_foreign_bag(tmp_path / 'late', trial, latency_ns=latency)
    base = estimates(baseline)
    after = base['stamp'] > base['stamp'][0] + 2 * 10**9
    for match in ('stamp', 'log'):
        replay(bag, tmp_path / match, estimator='ukf', progress=False, match=match)
        late = estimates(read_output(tmp_path / match))
        np.testing.assert_array_equal(late['stamp'], base['stamp'])
        error = np.abs(late['grf_z'][after] - base['grf_z'][after]).max()
        if match == 'stamp':
            assert error < 1e-6
        else:
            assert error > 50.0


def test_grf_and_grf_estimate_torque_y_share_the_rep103_sign(trial, own_bag, baseline):
    """/grf torque.y and /grf/estimate torque.y: one convention, REP 103's right-hand rule about
    y (to the left), so the forefoot load of push-off (centre of pressure ahead of the ankle)
    is a negative torque.y in both."""
    from ankle_estimator.io.bags import read_sensor_bag
    grf = read_sensor_bag(own_bag).get(c.GRF)
    wrench = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m.wrench
              for _, m in baseline[c.GRF_ESTIMATE]}
    stance = grf['force_z'] > 300.0
    measured = grf['torque_y'][stance]
    estimated = np.array([wrench[s].torque.y for s in grf.stamp_ns[stance]])
    # the sign is the point: the opposite convention gives about -0.98 (measured: 0.978)
    assert np.corrcoef(measured, estimated)[0, 1] > 0.9
    # the simulator's centre of pressure (r_COP, forward positive) 8 cm or more ahead of the ankle
    published = np.asarray(trial.grf_published, bool)
    cop = (trial.grf_torque_true / np.maximum(trial.grf_z_true, 1.0))[published][stance]
    forefoot = cop > 0.08
    assert forefoot.sum() > 50
    assert np.all(measured[forefoot] < 0) and np.all(estimated[forefoot] < 0)


def _renamed(src, dst, names):
    """A copy of bag ``src`` with topics renamed by ``names`` {old: new}."""
    with Reader(src) as reader, Writer(dst, version=9) as writer:
        conns = {}
        for conn in reader.connections:
            conns[conn.id] = writer.add_connection(names.get(conn.topic, conn.topic), conn.msgtype,
                                                   typestore=JAZZY)
        for conn, log_ns, raw in reader.messages():
            writer.write(conns[conn.id], log_ns, raw)
    return dst


def test_remapped_topic_names_and_the_score_against_the_truth(own_bag, baseline, tmp_path, capsys):
    """A bag recorded under the user's names replays with --remap (either direction, -r too)
    to the same estimates; ankle_replay then prints its score against the bag's ground truth."""
    names = {c.IMU: '/prosthesis/imu', c.GRF: '/prosthesis/wrench', c.ANKLE_TRUTH: '/mocap/ankle',
             c.GRF_TRUTH: '/plate/wrench'}
    theirs = _renamed(own_bag, tmp_path / 'theirs', names)
    assert main([str(theirs), str(tmp_path / 'none'), '--estimator', 'ukf', '--no-progress']) == 1
    assert 'no /imu messages' in capsys.readouterr().err
    args = [str(theirs), str(tmp_path / 'out'), '--estimator', 'ukf', '--no-progress',
            '--remap', '/prosthesis/imu:=/imu', '-r', '/grf:=/prosthesis/wrench',
            '-r', 'mocap/ankle:=/ankle/ground_truth', '--remap', '/grf/ground_truth:=/plate/wrench']
    assert main(args) == 0
    assert_same_estimates(baseline, read_output(tmp_path / 'out'))
    out = capsys.readouterr().out
    score = [line for line in out.splitlines() if 'against the ground truth' in line]
    assert len(score) == 1 and 'inside force dropouts' in score[0]
    # the same figure as computed here from the output and the truth
    from ankle_estimator.core import metrics
    from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
    truth = align_to_imu(read_sensor_bag(own_bag)).values['grf_z_true']
    nrmse = metrics.nrmse_pct(truth, estimates(baseline)['grf_z'])
    assert f'F_z {nrmse:.2f} % (' in score[0]
    # no score line without ground truth; a rule without a contract topic is a usage error
    no_truth = write_foreign_bag(tmp_path / 'no_truth', simulate_trial(
        get_subject(1), 'walk', 3.0, duration_s=3.0, seed=2), truth=False)
    assert main([str(no_truth), str(tmp_path / 'out2'), '--estimator', 'ukf', '--no-progress']) == 0
    assert 'against the ground truth' not in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:
        main([str(theirs), str(tmp_path / 'out3'), '-r', '/a:=/b'])
    assert exit_.value.code == 2 and 'exactly one side must be a contract topic' in capsys.readouterr().err


def test_one_prepared_bag_replays_like_fresh_ones(trial, own_bag):
    """ankle_eval prepares a bag once (ReplayInput) for all its runs: every run, in any order,
    gives what a replay of the bag alone gives (the prepared lists are not consumed)."""
    from ankle_estimator.io.bags import read_sensor_bag
    from ankle_estimator.replay.pipeline import (ReplayInput, bag_sensors, build_estimator,
                                                 node_config, replay_bagdata)
    bag = read_sensor_bag(own_bag, truth=False)
    prepared = ReplayInput(bag)
    runs = [('ukf', None), ('hybrid', 'auto'), ('hybrid', 'imu_grf'), ('ukf', 'III'),
            ('ukf', None)]
    for name, case in runs:
        config = node_config(name, case)
        results = [replay_bagdata(source, build_estimator(config, None, bag_sensors(bag)), config)
                   for source in (prepared, bag)]
        a, b = (r.series for r in results)
        assert len(a) > 0.9 * trial.n
        for field in ('stamp_sec', 'stamp_nanosec', 'theta', 'grf_z', 'covariance'):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (name, case, field)
        assert results[0].counters == results[1].counters
        assert [d.statuses for d in results[0].diagnostics] == \
            [d.statuses for d in results[1].diagnostics]

"""Bags of the topic contract: vectorized CDR, write -> read round trip, foreign bags, errors."""
import shutil

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from ankle_estimator import contract as c
from ankle_estimator.io.bags import (SENSOR_DATA_QOS, BagError, BagWarning, align_to_imu,
                                   iter_measurements, read_sensor_bag, write_trial_bag)
from ankle_estimator.io.cdr_layout import FixedLayout
from ankle_estimator.io.messages import TYPESTORE, contract_layout, decode, trial_rows
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

T = TYPESTORE.types
START = 1_700_000_000 * 10**9


@pytest.fixture(scope='module')
def trial():
    """6 s walk with a force dropout, NaN samples and stamp jitter."""
    faults = Faults(dropout_windows=[(1.0, 1.5)], nan_rate=0.01, jitter_s=0.0005)
    return simulate_trial(get_subject(2), 'walk', 2.0, duration_s=6.0, seed=4, faults=faults)


def same(a, b):
    """Bitwise-equal values (NaN == NaN)."""
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def ns(seconds):
    return START + np.round(np.asarray(seconds) * 1e9).astype(np.int64)


# --- vectorized CDR ------------------------------------------------------------------------------
@pytest.mark.parametrize('topic', list(c.TOPIC_TYPES))
def test_packed_rows_equal_rosbags_serializer(trial, topic):
    rows = next(r for r in trial_rows(trial, START) if r.topic == topic)
    msgtype = c.TOPIC_TYPES[topic]
    for i in (0, 7, len(rows.stamp_ns) - 1):
        msg = TYPESTORE.deserialize_cdr(rows.rows[i].tobytes(), msgtype)
        assert bytes(TYPESTORE.serialize_cdr(msg, msgtype)) == rows.rows[i].tobytes()


def test_layout_of_other_shapes_matches_serializer():
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](3, 4), 'imu_link_long')
    msg = T['sensor_msgs/msg/JointState'](header, ['hip', 'knee', 'x'], np.array([1., 2., 3.]),
                                          np.array([4., 5., 6.]), np.array([], float))
    layout = FixedLayout(TYPESTORE, 'sensor_msgs/msg/JointState', msg)
    rows = layout.pack(2, {'position': [[1., 2., 3.], [7., 8., 9.]], 'header.stamp.sec': [3, 5]})
    assert rows[0].tobytes() == bytes(TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    second = TYPESTORE.deserialize_cdr(rows[1].tobytes(), 'sensor_msgs/msg/JointState')
    assert second.header.stamp.sec == 5 and list(second.position) == [7., 8., 9.]
    assert layout.matches(rows)
    rows[1, layout.structure[-1][0]] = 9     # a sequence count differs: another layout
    assert not layout.matches(rows)


def test_decode_ignores_padding_and_falls_back_on_mixed_layouts():
    layout = contract_layout(c.KNEE)
    rows = layout.pack(3, {'position': [0.1, 0.2, 0.3], 'header.stamp.sec': [1, 2, 3]})
    rows[:, 17:20] = 0xAB                    # padding after the empty frame_id: rclpy leaves it random
    assert same(decode(c.KNEE, [r.tobytes() for r in rows])['position'], [0.1, 0.2, 0.3])
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](4, 0), '')
    other = T['sensor_msgs/msg/JointState'](header, ['hip', 'knee'], np.array([9., 0.4]),
                                            np.array([], float), np.array([], float))
    raw = [r.tobytes() for r in rows] + [bytes(TYPESTORE.serialize_cdr(other, other.__msgtype__))]
    out = decode(c.KNEE, raw)
    assert same(out['position'], [0.1, 0.2, 0.3, 0.4])
    assert list(out['stamp_ns']) == [1e9, 2e9, 3e9, 4e9]


# --- round trip ----------------------------------------------------------------------------------
def test_round_trip_equals_trial_at_every_published_sample(trial, tmp_path):
    bag = write_trial_bag(tmp_path / 'walk', trial)
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'walk.mcap']
    assert not (tmp_path / 'walk.partial').exists()
    data = read_sensor_bag(bag)
    assert data.ignored_topics == [] and not data.truncated and data.has_truth
    assert data.trials[0]['subject_id'] == 2 and data.trials[0]['n'] == trial.n
    order = np.argsort(trial.stamp, kind='stable')      # jitter may reorder neighbouring stamps
    pub = {c.IMU: trial.imu_published, c.GRF: trial.grf_published, c.KNEE: trial.knee_published,
           c.EMG: trial.emg_published}
    assert not trial.grf_published.all()
    for topic, mask in pub.items():
        assert len(data.get(topic)) == mask.sum()
    imu, grf = data.get(c.IMU), data.get(c.GRF)
    keep = order[trial.imu_published[order]]
    assert same(imu.stamp_ns, ns(trial.stamp[keep]))
    assert same(imu['gyro_y'], trial.gyro_y[keep]) and same(imu['acc_z'], trial.acc_z[keep])
    keep = order[trial.grf_published[order]]
    assert same(grf.stamp_ns, ns(trial.stamp[keep]))
    for name, field in (('force_z', 'grf_z'), ('force_x', 'grf_x')):
        assert same(grf[name], getattr(trial, field)[keep])
    # torque.y in REP 103 (right-hand rule about y to the left): minus the dorsiflexing moment
    assert same(grf['torque_y'], -trial.grf_torque_y[keep])
    assert same(data.get(c.KNEE)['position'], trial.knee[order])
    emg = data.get(c.EMG)
    assert same(emg['data'], trial.emg[order].astype(np.float32))
    assert same(emg.stamp_ns, ns(trial.stamp[order]))    # header-less: stamp of its IMU sample
    truth, gtruth = data.get(c.ANKLE_TRUTH), data.get(c.GRF_TRUTH)
    assert same(truth['theta'], trial.theta[order]) and same(truth['moment'], trial.ankle_moment[order])
    assert same(truth['theta_dot'], trial.theta_dot[order])
    assert same(gtruth['force_z'], trial.grf_z_true[order])
    assert same(gtruth['torque_y'], -trial.grf_torque_true[order])


def test_measurements_one_per_imu_sample_with_gaps_in_dropouts(trial, tmp_path):
    data = read_sensor_bag(write_trial_bag(tmp_path / 'b', trial))
    ms = list(iter_measurements(data))
    order = np.argsort(trial.stamp, kind='stable')
    assert len(ms) == trial.n
    assert same([m.stamp for m in ms], ns(trial.stamp[order]) / 1e9)
    assert same([m.gyro_y for m in ms], trial.gyro_y[order])
    has_grf = np.array([m.grf_z is not None for m in ms])
    assert same(has_grf, trial.grf_published[order])
    assert same([m.grf_z for m in ms if m.grf_z is not None], trial.grf_z[order][has_grf])
    assert all(m.knee is not None and m.emg.shape == (4,) for m in ms)
    a = align_to_imu(data)
    assert same(a.values['theta'], trial.theta[order])
    assert same(a.present[c.GRF], trial.grf_published[order])


def test_other_sensor_at_lower_rate_is_attached_once_within_tolerance():
    from ankle_estimator.io.bags import BagData, Series
    imu_ns = np.arange(10) * 5_000_000                   # 200 Hz
    grf_ns = np.array([0, 9_000_000, 21_000_000, 50_000_000])   # exact, 1 ms before, 4 ms after
    imu = Series(imu_ns, imu_ns, {'gyro_y': np.zeros(10), 'acc_z': np.zeros(10)})
    grf = Series(grf_ns, grf_ns, {'force_z': np.arange(4.), 'force_x': np.zeros(4),
                                  'torque_y': np.zeros(4)})
    a = align_to_imu(BagData('x', {c.IMU: imu, c.GRF: grf}))
    assert list(np.flatnonzero(a.present[c.GRF])) == [0, 2]      # 21 ms is 4 ms before 25 ms: too far
    assert list(a.values['grf_z'][[0, 2]]) == [0., 1.]


def test_several_trials_namespace_and_no_truth(trial, tmp_path):
    other = simulate_trial(get_subject(0), 'sit_to_stand', duration_s=3.0, seed=1)
    bag = write_trial_bag(tmp_path / 'two', [trial, other], truth=False, namespace='robot1')
    with pytest.raises(BagError, match='no contract topic'):
        read_sensor_bag(bag)
    data = read_sensor_bag(bag, namespace='/robot1')
    assert not data.has_truth and len(data.imu) == trial.n + other.n
    starts = [t['start_ns'] for t in data.trials]
    assert starts[1] - starts[0] == round((trial.t[-1] + 1.0) * 1e9)
    assert same(data.imu['acc_z'][-other.n:], other.acc_z)


def test_compressed_and_sqlite3_and_v8_written_bags_read_back(trial, tmp_path):
    for kwargs in ({'compress': True}, {'storage': 'sqlite3'}, {'version': 8}):
        data = read_sensor_bag(write_trial_bag(tmp_path / str(len(list(tmp_path.iterdir()))),
                                               trial, **kwargs))
        assert same(data.get(c.GRF)['force_z'], trial.grf_z[np.argsort(trial.stamp, kind='stable')]
                    [trial.grf_published[np.argsort(trial.stamp, kind='stable')]])


# --- bags written by rosbags' own Writer ----------------------------------------------------------
def _foreign_bag(path, storage, version, namespace='', n=50):
    """A bag written message by message with rosbags' serializer: other frame ids, a knee
    JointState with two joints, extra topics, the EMG without layout, header stamps != log times."""
    def header(k):
        return T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](100, k * 5_000_000), 'imu_link')
    v3 = T['geometry_msgs/msg/Vector3']
    plugin = StoragePlugin.SQLITE3 if storage == 'sqlite3' else StoragePlugin.MCAP
    with Writer(path, version=version, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(f'{namespace}{t}', c.TOPIC_TYPES[t], typestore=TYPESTORE,
                                     offered_qos_profiles=SENSOR_DATA_QOS)
                 for t in (c.IMU, c.GRF, c.KNEE, c.EMG)}
        chatter = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=TYPESTORE)
        tf = w.add_connection('/imu', 'std_msgs/msg/String', typestore=TYPESTORE) \
            if namespace else None
        for k in range(n):
            log = 100 * 10**9 + k * 5_000_000 + 700_000          # logged 0.7 ms after the stamp
            imu = T['sensor_msgs/msg/Imu'](header(k), T['geometry_msgs/msg/Quaternion'](0., 0., 0., 1.),
                                           np.zeros(9), v3(0., 0.01 * k, 0.), np.zeros(9),
                                           v3(0., 0., 9.8 + k), np.zeros(9))
            wrench = T['geometry_msgs/msg/WrenchStamped'](
                header(k), T['geometry_msgs/msg/Wrench'](v3(1., 0., 10. * k), v3(0., 2., 0.)))
            knee = T['sensor_msgs/msg/JointState'](header(k), ['hip', 'knee'], np.array([0., k / 10]),
                                                   np.array([], float), np.array([], float))
            emg = T['std_msgs/msg/Float32MultiArray'](T['std_msgs/msg/MultiArrayLayout']([], 0),
                                                      np.full(4, k, np.float32))
            for topic, msg in ((c.IMU, imu), (c.GRF, wrench), (c.KNEE, knee), (c.EMG, emg)):
                if topic == c.GRF and k % 2:
                    continue                                     # force sensor at half rate
                w.write(conns[topic], log + 50_000, TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
            w.write(chatter, log, TYPESTORE.serialize_cdr(T['std_msgs/msg/String']('hi'),
                                                          'std_msgs/msg/String'))
            if tf is not None:
                w.write(tf, log, TYPESTORE.serialize_cdr(T['std_msgs/msg/String']('x'),
                                                         'std_msgs/msg/String'))
    return path


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.parametrize('version', [8, 9])
def test_reads_foreign_bags(tmp_path, storage, version):
    bag = _foreign_bag(tmp_path / 'f', storage, version, namespace='/robot')
    data = read_sensor_bag(bag, namespace='robot')
    assert data.ignored_topics == ['/chatter', '/imu']
    ms = list(iter_measurements(data))
    assert len(ms) == 50
    assert [m.stamp for m in ms][:2] == [100.0, 100.005]
    assert [m.acc_z for m in ms][:3] == [9.8, 10.8, 11.8]
    assert [m.grf_z for m in ms][:4] == [0.0, None, 20.0, None]
    assert [m.knee for m in ms][:3] == [0.0, 0.1, 0.2]
    assert [float(m.emg[0]) for m in ms][:3] == [0.0, 1.0, 2.0]   # by log time, not the header


def test_reads_bare_mcap_and_db3_files(tmp_path):
    for storage, suffix in (('mcap', '.mcap'), ('sqlite3', '.db3')):
        folder = _foreign_bag(tmp_path / storage, storage, 9)
        bare = next(folder.glob('*' + suffix))
        assert len(read_sensor_bag(bare).imu) == 50


# --- errors --------------------------------------------------------------------------------------
def test_errors_are_bag_errors_naming_the_file(tmp_path, trial):
    cases = {tmp_path / 'missing': 'no such file',
             tmp_path / 'text.mcap': 'not a bag',
             tmp_path / 'empty.mcap': 'empty file',
             tmp_path / 'folder': 'no metadata.yaml'}
    (tmp_path / 'text.mcap').write_text('hello')
    (tmp_path / 'empty.mcap').touch()
    (tmp_path / 'folder').mkdir()
    for path, problem in cases.items():
        with pytest.raises(BagError, match=problem) as err:
            read_sensor_bag(path)
        assert str(path) in str(err.value) and '\n' not in str(err.value)
    chatter = tmp_path / 'chatter'
    with Writer(chatter, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=TYPESTORE)
        w.write(conn, 1, TYPESTORE.serialize_cdr(T['std_msgs/msg/String']('hi'), 'std_msgs/msg/String'))
    with pytest.raises(BagError, match=r'no contract topic.*/chatter'):
        read_sensor_bag(chatter)
    wrong = tmp_path / 'wrong'
    with Writer(wrong, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection('/imu', 'std_msgs/msg/String', typestore=TYPESTORE)
    with pytest.raises(BagError, match='/imu has type std_msgs/msg/String'):
        read_sensor_bag(wrong)
    bag = write_trial_bag(tmp_path / 'meta', trial)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [')
    with pytest.raises(BagError, match='meta'):
        read_sensor_bag(bag)
    with pytest.raises(BagError, match='exists already'):
        write_trial_bag(bag, trial)


def test_truncated_mcap_is_read_up_to_the_break_with_a_warning(tmp_path):
    long = simulate_trial(get_subject(1), 'walk', 3.0, duration_s=20.0, seed=2)
    bag = write_trial_bag(tmp_path / 'long', long)
    mcap = bag / 'long.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    with pytest.warns(BagWarning, match='truncated'):
        part = read_sensor_bag(bag)
    assert part.truncated and 0 < len(part.imu) < long.n
    assert same(part.imu['gyro_y'], long.gyro_y[:len(part.imu)])
    mcap.write_bytes(data[:200])                   # header and schemas only: nothing readable
    with pytest.raises(BagError, match='truncated'):
        read_sensor_bag(mcap)
    shutil.rmtree(bag)


# --- ankle_sim_bag -------------------------------------------------------------------------------
def test_sim_bag_writes_one_bag_per_trial(tmp_path, capsys):
    from ankle_sim.sim_bag import main, trial_seed
    args = ['--task', 'walk', 'sit_to_stand', '--speed', '1', '2.5', '--subject', '0', '3',
            '--trials', '2', '--duration', '2', '--jobs', '2']
    assert main([str(tmp_path / 'set')] + args) == 0
    names = sorted(p.name for p in (tmp_path / 'set').iterdir())
    assert len(names) == 2 * (2 * 2 + 2) and 's03_walk_2.5kmh_t2' in names
    assert 's00_sit_to_stand_t1' in names and not any(n.endswith('.partial') for n in names)
    data = read_sensor_bag(tmp_path / 'set' / 's03_walk_2.5kmh_t2')
    expected = simulate_trial(get_subject(3), 'walk', 2.5, 2.0, 200.0, trial_seed(0, 2.5, 2))
    assert same(data.imu['gyro_y'], expected.gyro_y)
    other = read_sensor_bag(tmp_path / 'set' / 's03_walk_2.5kmh_t1')
    assert not same(other.imu['gyro_y'], expected.gyro_y)
    assert main([str(tmp_path / 'set')] + args) == 2           # never overwrites
    assert 'exists already' in capsys.readouterr().err
    assert main([str(tmp_path / 'one'), '--task', 'run', '--speed', '9', '--duration', '3',
                 '--no-truth', '--dropouts', '1']) == 0
    one = read_sensor_bag(tmp_path / 'one')                     # a bag, not a folder of bags
    assert not one.has_truth and len(one.imu) == 600
    assert abs(len(one.get(c.GRF)) - 400) <= 1                  # one 1 s force dropout
    with pytest.raises(SystemExit) as err:
        main([str(tmp_path / 'bad'), '--task', 'walk', '--speed', '9'])
    assert err.value.code == 2


# --- every structural byte of a layout is checked (io/cdr_layout.py) ----------------------------
def _serialized(msg) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def _imu_msg(frame: str, sec: int):
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](sec, 0), frame)
    vec, quat = T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Quaternion']
    return T['sensor_msgs/msg/Imu'](header, quat(0., 0., 0., 1.), np.zeros(9), vec(0., 0.5, 0.),
                                    np.zeros(9), vec(0., 0., 9.8), np.zeros(9))


def _wrench_msg(frame: str, sec: int):
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](sec, 0), frame)
    vec = T['geometry_msgs/msg/Vector3']
    return T['geometry_msgs/msg/WrenchStamped'](header, T['geometry_msgs/msg/Wrench'](
        vec(0., 0., 600.0 + sec), vec(0., 0., 0.)))


def test_decode_keeps_each_messages_strings_when_only_their_contents_differ():
    """IMU messages framed `map` between ones framed `imu`, GRF framed `world` between `ankle`
    (same lengths, so same sizes): each message's frame comes out (and so is rejected by the
    assembler), not the first message's; the same for a JointState's joint names."""
    frames = ['imu', 'map', 'imu', 'map']
    out = decode(c.IMU, [_serialized(_imu_msg(f, k + 1)) for k, f in enumerate(frames)])
    assert list(out['frame_id']) == frames
    frames = ['ankle', 'world', 'ankle']
    out = decode(c.GRF, [_serialized(_wrench_msg(f, k + 1)) for k, f in enumerate(frames)])
    assert list(out['frame_id']) == frames and same(out['force_z'], [601., 602., 603.])
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](1, 0), '')
    joints = [T['sensor_msgs/msg/JointState'](header, [name], np.array([0.3]), np.array([], float),
                                              np.array([], float)) for name in ('knee', 'hip_')]
    out = decode(c.KNEE, [_serialized(m) for m in joints])
    assert [s[0] for s in out['joint_state']] == [('knee',), ('hip_',)]
    assert same(out['position'], [0.3, np.nan])


def test_decode_reads_big_endian_messages_one_by_one():
    """The encapsulation header is structure: a big-endian message of the same size is not read
    with the little-endian layout (decode falls back, or a layout without strings refuses it)."""
    msgs = [_wrench_msg('ankle', 1), _wrench_msg('ankle', 2)]
    big = lambda m: bytes(TYPESTORE.serialize_cdr(m, m.__msgtype__, little_endian=False))  # noqa: E731
    raw = [_serialized(msgs[0]), big(msgs[1])]
    assert len(raw[0]) == len(raw[1])
    out = decode(c.GRF, raw)
    assert same(out['force_z'], [601., 602.]) and list(out['stamp_ns']) == [1e9, 2e9]
    vector = T['geometry_msgs/msg/Vector3'](1.0, 2.0, 3.0)
    layout = FixedLayout(TYPESTORE, 'geometry_msgs/msg/Vector3', vector)
    rows = np.frombuffer(_serialized(vector) + big(vector), np.uint8).reshape(2, -1)
    assert layout.matches(rows[:1]) and not layout.matches(rows)


def test_decode_keeps_each_messages_sequence_lengths():
    """A JointState with one position and one with one effort have the same size: the sequence
    counts are structure, so the second has no position (NaN), not the first one's layout."""
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](1, 0), '')
    one, none = np.array([0.3]), np.array([], float)
    msgs = [T['sensor_msgs/msg/JointState'](header, ['knee'], one, none, none),
            T['sensor_msgs/msg/JointState'](header, ['knee'], none, none, one)]
    raw = [_serialized(m) for m in msgs]
    assert len(raw[0]) == len(raw[1])
    out = decode(c.KNEE, raw)
    assert same(out['position'], [0.3, np.nan])
    assert [s[1:] for s in out['joint_state']] == [((0.3,), (), ()), ((), (), (0.3,))]


def test_layout_matches_only_rows_of_its_size():
    layout = contract_layout(c.GRF)
    rows = layout.pack(2, {'wrench.force.z': [1.0, 2.0]})
    assert layout.matches(rows)
    assert not layout.matches(rows[:, :-4]) and not layout.matches(rows[0])
def test_sim_bag_cohort_seed_picks_the_cohort_and_is_recorded(tmp_path):
    from ankle_sim.sim_bag import main, trial_seed
    from ankle_estimator.io.identity import metadata_trials
    assert main([str(tmp_path / 'new'), '--cohort-seed', '1000', '--subject', '2',
                 '--duration', '2']) == 0
    expected = simulate_trial(get_subject(2, seed=1000), 'walk', 3.0, 2.0, 200.0,
                              trial_seed(0, 3.0, 1))
    assert same(read_sensor_bag(tmp_path / 'new').imu['gyro_y'], expected.gyro_y)
    assert not same(expected.gyro_y, simulate_trial(get_subject(2), 'walk', 3.0, 2.0, 200.0,
                                                    trial_seed(0, 3.0, 1)).gyro_y)
    trial = metadata_trials(tmp_path / 'new')[0]
    assert (trial['cohort_seed'], trial['subject_id']) == (1000, 2)


def test_sim_bag_help_shows_defaults_tasks_and_the_subjects_no_model_saw(capsys):
    from ankle_sim.sim_bag import main
    with pytest.raises(SystemExit) as done:
        main(['--help'])
    assert done.value.code == 0
    text = ' '.join(capsys.readouterr().out.split())
    for default in ('(default: walk)', '(default: 3.0)', '(default: 0)', '(default: 30.0)',
                    '(default: 200.0)', '(default: 1)'):
        assert default in text, default
    assert 'sit_to_stand (sit' in text and 'stand-to-sit' in text and '--cohort-seed' in text
    # what the help claims the shipped models saw is what their sidecars record
    from ankle_estimator.core.lstm.io import load_model
    from ankle_estimator.core.lstm.io import default_model_path
    for case in ('I', 'II', 'III', 'IV'):
        subjects = load_model(default_model_path(case)).meta['training']['data']['subjects']
        assert subjects == list(range(26))
    assert 'trained on indices 0-25 of cohort 0' in text
    assert 'cohort 0 indices 26 and above' in text

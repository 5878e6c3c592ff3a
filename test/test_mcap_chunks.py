"""Whole-chunk MCAP reading and writing (io.mcap_chunks) equal the per-message paths."""
import shutil
import warnings

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from ankle_estimator import contract as c
from ankle_estimator.io import bags, estimate_bag, mcap_chunks
from ankle_estimator.io.bags import read_sensor_bag, write_trial_bag
from ankle_estimator.io.messages import TYPESTORE
from ankle_estimator.replay.pipeline import node_config, build_estimator, replay_bagdata
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

TYPES = {t: c.TOPIC_TYPES[t] for t in c.SENSOR_TOPICS + c.TRUTH_TOPICS}


@pytest.fixture(scope='module')
def trial():
    """8 s walk with a force dropout, NaN samples, stamp jitter and a clock step."""
    faults = Faults(dropout_windows=[(1.0, 1.5)], nan_rate=0.01, jitter_s=0.0005)
    return simulate_trial(get_subject(3), 'walk', 3.0, duration_s=8.0, seed=7, faults=faults)


def _per_message(path, **kwargs):
    """read_sensor_bag without the fast path (the rosbags reader, message by message)."""
    saved = bags._read_fixed_layouts
    bags._read_fixed_layouts = lambda *args: None
    try:
        return read_sensor_bag(path, **kwargs)
    finally:
        bags._read_fixed_layouts = saved


def _assert_same_bag(a, b):
    assert a.topics.keys() == b.topics.keys()
    assert (a.ignored_topics, a.custom_data, a.undecodable, a.truncated) == \
        (b.ignored_topics, b.custom_data, b.undecodable, b.truncated)
    for topic, s in a.topics.items():
        t = b.topics[topic]
        assert np.array_equal(s.stamp_ns, t.stamp_ns) and np.array_equal(s.log_ns, t.log_ns)
        assert s.values.keys() == t.values.keys()
        for name, v in s.values.items():
            if v.dtype == object:
                assert repr(v.tolist()) == repr(t.values[name].tolist()), (topic, name)
            else:
                assert np.array_equal(v, t.values[name], equal_nan=True), (topic, name)


def _split(first, second, out):
    """Bags ``first`` and ``second`` as one folder of two MCAP files (as rosbag2 splits)."""
    out.mkdir()
    meta = yaml.safe_load((first / 'metadata.yaml').read_text())
    files = []
    for bag, name in ((first, 'a.mcap'), (second, 'b.mcap')):
        shutil.copy(bag / f'{bag.name}.mcap', out / name)
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        files.append(dict(info['files'][0], path=name))
    meta['rosbag2_bagfile_information'].update(files=files, relative_file_paths=['a.mcap', 'b.mcap'])
    (out / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    return out


@pytest.mark.parametrize('kind', ['plain', 'zstd', 'two_trials_namespace', 'split'])
def test_fast_read_equals_the_per_message_read(trial, tmp_path, kind):
    if kind == 'two_trials_namespace':
        other = simulate_trial(get_subject(1), 'run', 8.0, duration_s=3.0, seed=2)
        bag = write_trial_bag(tmp_path / 'b', [trial, other], namespace='/r1')
    else:
        bag = write_trial_bag(tmp_path / 'b', trial, compress=kind == 'zstd')
    if kind == 'split':       # two files of one folder: both read, merged by log time
        first = simulate_trial(get_subject(1), 'walk', 2.0, duration_s=2.0, seed=3)
        a = write_trial_bag(tmp_path / 'a', first, start_ns=bags.DEFAULT_START_NS - 5 * 10**9)
        bag = _split(a, bag, tmp_path / 'split')
    ns = 'r1' if kind == 'two_trials_namespace' else ''
    for file in sorted(bag.glob('*.mcap')):     # the fast path is taken, not only the fallback
        types = {bags.topic_name(t, ns): m for t, m in TYPES.items()}
        assert mcap_chunks.read_fixed_size(file, types) is not None
    wanted = {bags.topic_name(t, ns): t for t in TYPES}
    files = [bag / name for name in yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['relative_file_paths']]
    assert bags._read_fixed_layouts(bag, 'folder', files, wanted) is not None
    for truth in (False, True):
        _assert_same_bag(read_sensor_bag(bag, namespace=ns, truth=truth),
                         _per_message(bag, namespace=ns, truth=truth))


def _message_offsets(file):
    """File offsets of the message records of the MCAP ``file`` (uncompressed chunks)."""
    with open(file, 'rb') as f:
        summary = make_reader(f).get_summary()
    data = np.fromfile(file, np.uint8)
    index = summary.chunk_indexes[0]
    name_len = int(data[index.chunk_start_offset + 37:index.chunk_start_offset + 41].view('<u4')[0])
    records = index.chunk_start_offset + 9 + 32 + name_len + 8
    offset = index.message_index_offsets[1]
    length = int(data[offset + 11:offset + 15].view('<u4')[0])
    entries = data[offset + 15:offset + 15 + length].view('<u8').reshape(-1, 2)
    return records + entries[:, 1].astype(int)


def test_the_fast_path_declines_what_it_does_not_handle(trial, tmp_path):
    bag = write_trial_bag(tmp_path / 'b', trial)
    file = bag / 'b.mcap'
    assert mcap_chunks.read_fixed_size(file, TYPES) is not None
    # another type on a contract topic: the per-message path warns or refuses
    assert mcap_chunks.read_fixed_size(file, dict(TYPES, **{c.IMU: 'std_msgs/msg/String'})) is None
    # a message record that is not what its index says (here: a broken opcode)
    broken = bytearray(file.read_bytes())
    broken[_message_offsets(file)[3]] = 0x42
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(broken))
    assert mcap_chunks.read_fixed_size(bad, TYPES) is None
    # a cut file (no summary)
    bad.write_bytes(file.read_bytes()[:len(broken) // 2])
    assert mcap_chunks.read_fixed_size(bad, TYPES) is None


def test_an_imu_message_of_another_size_takes_the_per_message_path(trial, tmp_path):
    """A bag in which one /imu message has another frame id (another size): read as before."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    bag = write_trial_bag(tmp_path / 'b', trial)
    out = tmp_path / 'mixed'
    with Reader(bag) as r, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {x.id: w.add_connection(x.topic, x.msgtype, typestore=TYPESTORE)
                 for x in r.connections}
        imu = 0
        for conn, log, data in r.messages():
            imu += conn.topic == c.IMU
            if conn.topic == c.IMU and imu == 40:
                msg = TYPESTORE.deserialize_cdr(data, conn.msgtype)
                msg.header.frame_id = 'imu_long_name'
                data = TYPESTORE.serialize_cdr(msg, conn.msgtype)
            w.write(conns[conn.id], log, data)
    assert mcap_chunks.read_fixed_size(out / 'mixed.mcap', TYPES) is None
    data = read_sensor_bag(out)
    assert 'imu_long_name' in data.imu['frame_id'].tolist()
    _assert_same_bag(data, _per_message(out))


def _decoded(path):
    with Reader(path) as r:
        conns = sorted((x.topic, x.msgtype, x.msgcount) for x in r.connections)
        msgs = [(x.topic, t, repr(TYPESTORE.deserialize_cdr(raw, x.msgtype)))
                for x, t, raw in r.messages()]
    return conns, msgs


def test_chunk_written_estimates_decode_as_the_message_by_message_bag(trial, tmp_path):
    bag = write_trial_bag(tmp_path / 'in', trial)
    config = node_config('ukf')
    result = replay_bagdata(read_sensor_bag(bag, truth=False), build_estimator(config), config)
    assert len(result.diagnostics) >= 8
    fast = estimate_bag.write_estimate_bag(tmp_path / 'fast', result.series, result.diagnostics,
                                           TYPESTORE, 'test', '/ns')
    saved = bags.append_to_rosbags
    bags.append_to_rosbags = lambda *args: False       # StreamWriter.write, one by one
    try:
        slow = estimate_bag.write_estimate_bag(tmp_path / 'slow', result.series,
                                               result.diagnostics, TYPESTORE, 'test', '/ns')
    finally:
        bags.append_to_rosbags = saved
    assert _decoded(fast) == _decoded(slow)
    assert len(_decoded(fast)[1]) == 5 * len(result.series) + len(result.diagnostics)
    # the message indexes point at the messages (readers that seek by them, as ours)
    types = {('/ns' if t != estimate_bag.DIAGNOSTICS_TOPIC else '') + t: m
             for t, m in estimate_bag.OUTPUT_TYPES.items() if t != estimate_bag.DIAGNOSTICS_TOPIC}
    indexed, _ = mcap_chunks.read_fixed_size(fast / 'fast.mcap', types)
    assert set(indexed) == set(types)
    for topic, (rows, log_ns) in indexed.items():
        assert len(rows) == len(result.series)
        assert np.array_equal(log_ns, result.series.log_time_ns)
        last = TYPESTORE.deserialize_cdr(rows[-1].tobytes(), types[topic])
        if topic != '/ns' + estimate_bag.COVARIANCE_TOPIC:     # (header-less)
            assert last.header.stamp.sec == result.series.stamp_sec[-1]
    with open(fast / 'fast.mcap', 'rb') as f:       # a valid MCAP for the mcap package too
        reader = make_reader(f)
        n = sum(1 for _ in reader.iter_messages())
        assert reader.get_summary().statistics.message_count == n
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        info = yaml.safe_load((fast / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == n

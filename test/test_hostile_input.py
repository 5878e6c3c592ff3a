"""Issue 17, hostile input without ROS: bags, messages, parameter, model and calibration files
nobody here wrote, through ankle_replay (in this process), ankle_eval's bag scoring and the
calibration. The rule: no traceback, no hang, no silent loss; every bag and file is written
here. (test_hostile_node.py has the node's side, ROS domain ids 20-39.)

Items (issue 17): 1 non-finite and absurd settings; 2 undecodable messages; 4 a metadata.yaml
naming a missing file; 5 a split bag with a cut file; 6 filter.* names of the factory; 7 a model
sidecar's rate; 8 huge timing parameters; 9 params files typed as ROS types them; 10
ankle_record's namespace; 11 Ctrl-C at start; 12 frames; 13 implausible values; 14 calibration
walks; 15 the end of the diagnostics, a second type on /imu. Plus two hypothesis fuzz tests.
"""
import dataclasses
import json
import math
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from ankle_estimator import contract as c
from ankle_estimator.core.calibration import Calibration, CalibrationError
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.lstm.io import MODELS_DIR, ModelError, load_model
from ankle_estimator.interface import Estimate
from ankle_estimator.io.bags import BagWarning, read_sensor_bag
from ankle_estimator.io.messages import TYPESTORE
from ankle_estimator.nodes.params import ConfigError, PARAMETERS, load_node_config
from ankle_estimator.nodes.node_estimator import node_estimator
from ankle_estimator.nodes.ros_yaml import load_ros_yaml
from ankle_estimator.replay.pipeline import (ReplayError, calibration_from_bag, node_config,
                                             replay_bagdata)
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial
from test_faults import read_output, trial_messages, write_bag
from test_file_errors import error_lines, model_copy, replay_cli

BIN = Path(sys.executable).parent
CASE_I = MODELS_DIR / 'lstm_caseI.safetensors'
FUZZ = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope='module')
def walk():
    """3 s walk at 200 Hz (600 samples) with ground truth."""
    return simulate_trial(get_subject(2), 'walk', 3.0, duration_s=3.0, seed=5)


@pytest.fixture(scope='module')
def bag(walk, tmp_path_factory):
    """The walk as a sensor bag (no truth), written by the test helpers (rosbags' Writer)."""
    return write_bag(tmp_path_factory.mktemp('bag') / 'walk', trial_messages(walk))


def rewrite(src: Path, dst: Path, change) -> Path:
    """Copy bag ``src`` to ``dst`` (MCAP, one file) with ``change(topic, k, data)`` applied to
    every message (``k``: its index on its topic; None drops it)."""
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {conn.topic: w.add_connection(conn.topic, conn.msgtype, typestore=TYPESTORE)
                 for conn in r.connections}
        count = {}
        for conn, log, data in r.messages():
            k = count[conn.topic] = count.get(conn.topic, -1) + 1
            data = change(conn.topic, k, bytes(data))
            if data is not None:
                w.write(conns[conn.topic], log, data)
    return dst


def replay_ok(argv, capsys):
    """ankle_replay in this process; (exit code, stdout, stderr lines), no traceback."""
    rc, out, err = replay_cli(argv, capsys)
    assert 'Traceback' not in err, err
    return rc, out, error_lines(err)


# ------------------------------------------------------------------------------ item 1
@pytest.mark.parametrize('values, name', [
    ({'filter.theta_eq_rad': math.nan}, 'theta_eq_rad'),
    ({'filter.r_cop_mean_m': math.inf}, 'r_cop_mean_m'),
    ({'filter.ankle_damping_nms': math.nan}, 'ankle_damping_nms'),
    ({'filter.prior_std': [0.15, 1.0, math.inf, 0.02, 0.08]}, 'prior_std'),
    ({'filter.prior_std': [0.15, 1.0, 1e308, 0.02, 0.08]}, 'prior_std'),
    ({'filter.theta_error_std_rad': 1e300}, 'theta_error_std_rad'),
])
def test_non_finite_or_absurd_settings_are_refused_naming_them(values, name):
    for estimator in ('ukf', 'hybrid'):
        config = load_node_config({'estimator': estimator, **values})
        with pytest.raises(ValueError, match=name) as err:
            node_estimator(config)
        assert '\n' not in str(err.value)


class NaNEstimator:
    """Test double: every estimate is NaN (what a broken setting does)."""
    name = 'nan'

    def reset(self):
        pass

    def step(self, m):
        return Estimate(m.stamp, math.nan, 0.0, 0.0, 0.0, np.eye(3))


def test_non_finite_output_is_an_error_with_its_cause(bag, capsys):
    config = node_config('ukf')
    result = replay_bagdata(read_sensor_bag(bag), NaNEstimator(), config)
    assert not len(result.series)
    reason = result.no_estimate_reason()
    assert 'no estimate from 600 IMU messages' in reason and 'not finite 600 times' in reason
    # with estimates, a period with non-finite ones is an error (level, message)
    class SomeNaN(NaNEstimator):
        def step(self, m):
            return Estimate(m.stamp, math.nan if m.stamp % 1.0 > 0.5 else 0.0, 0.0, 0.0, 0.0,
                            np.eye(3))
    result = replay_bagdata(read_sensor_bag(bag), SomeNaN(), config)
    level, message = result.diagnostics[0].statuses[0][1:3]
    assert level == 'error' and 'non-finite estimates' in message


def test_a_calibration_file_with_absurd_values_is_refused(tmp_path):
    for field, value in (('theta_var_scale', 1e308), ('theta_offset_rad', 100.0),
                         ('grf_var_scale', 1e-9)):
        path = tmp_path / f'{field}.json'
        path.write_text(json.dumps({'format': 'ankle_estimator.calibration/1', field: value}))
        with pytest.raises(CalibrationError, match=f'{field} = .* outside the plausible range'):
            Calibration.load(path)


# ------------------------------------------------------------------------------ item 2
def _garbage(data):
    return b'\x00\x01\x00\x00' + bytes(range(7, 40))


def _huge_sequence(data):        # the layout's dims count of a Float32MultiArray, at byte 4
    return data[:4] + struct.pack('<I', 2**31 - 1) + data[8:]


def _non_utf8(name: bytes):
    def change(data):
        i = data.find(name + b'\x00')
        return data[:i] + b'\xff' + data[i + 1:]
    return change


BAD_MESSAGES = {      # topic -> (message index, change)
    c.IMU: [(100, _garbage), (200, lambda d: b''), (300, _non_utf8(b'imu'))],
    c.GRF: [(100, lambda d: d[:30])],
    c.EMG: [(100, _huge_sequence)],
    c.KNEE: [(100, _non_utf8(b'knee'))],
}


def test_undecodable_messages_are_skipped_and_counted(bag, walk, tmp_path, capsys):
    def change(topic, k, data):
        return dict(BAD_MESSAGES.get(topic, [])).get(k, lambda d: d)(data)
    bad = rewrite(bag, tmp_path / 'bad', change)
    with pytest.warns(BagWarning) as caught:
        data = read_sensor_bag(bad)
    assert data.undecodable == {c.IMU: 3, c.GRF: 1, c.EMG: 1, c.KNEE: 1}
    assert len(data.imu) == walk.n - 3 and len(data.get(c.GRF)) == walk.n - 1
    assert any('/imu: skipped 3 of 600 messages' in str(w.message) for w in caught)
    rc, out, lines = replay_ok([bad, tmp_path / 'out', '--estimator', 'ukf', '--no-progress'],
                               capsys)
    assert rc == 0 and f'{walk.n - 3} estimates' in out and '6 undecodable messages skipped' in out
    assert len(lines) == 4 and all('do not decode' in ln for ln in lines), lines
    # the calibration walk (truth) takes the same way
    truth_bag = write_bag_with_truth(walk, tmp_path / 'walk_truth')
    bad_walk = rewrite(truth_bag, tmp_path / 'bad_walk', change)
    cal = calibration_from_bag(bad_walk, node_config('hybrid'))
    assert cal.samples == walk.n - 3
    assert 'calibration walk: ' in capsys.readouterr().err


def write_bag_with_truth(trial, path: Path) -> Path:
    from ankle_estimator.io.bags import write_trial_bag
    return write_trial_bag(path, trial)


# ------------------------------------------------------------------------------ items 4, 5
@pytest.fixture(scope='module')
def split(bag, tmp_path_factory):
    """The bag split into two MCAP files named by one metadata.yaml (as rosbag2 splits)."""
    d = tmp_path_factory.mktemp('split')
    with Reader(bag) as r:
        msgs, conns = list(r.messages()), list(r.connections)
    cut = len(msgs) // 3
    meta, files = None, []
    for k, part in enumerate((msgs[:cut], msgs[cut:])):
        with Writer(d / f'p{k}', version=9, storage_plugin=StoragePlugin.MCAP) as w:
            cc = {x.topic: w.add_connection(x.topic, x.msgtype, typestore=TYPESTORE) for x in conns}
            for conn, log, data in part:
                w.write(cc[conn.topic], log, data)
        info = yaml.safe_load((d / f'p{k}' / 'metadata.yaml').read_text())
        meta = meta or info
        entry = info['rosbag2_bagfile_information']['files'][0]
        entry['path'] = f'split_{k}.mcap'
        files.append(entry)
    out = d / 'split'
    out.mkdir()
    for k in range(2):
        shutil.copy(d / f'p{k}' / f'p{k}.mcap', out / f'split_{k}.mcap')
    info = meta['rosbag2_bagfile_information']
    info.update(files=files, relative_file_paths=['split_0.mcap', 'split_1.mcap'],
                message_count=len(msgs))
    (out / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    return out, cut


def test_a_split_bag_is_read_whole(split, walk):
    data = read_sensor_bag(split[0])
    assert len(data.imu) == walk.n and not data.truncated


def test_a_metadata_file_naming_a_missing_file_is_one_line(split, tmp_path, capsys):
    renamed = shutil.copytree(split[0], tmp_path / 'renamed')
    for f in renamed.glob('*.mcap'):
        f.rename(f.with_name('x' + f.name))
    rc, _, lines = replay_ok([renamed, tmp_path / 'out', '--estimator', 'ukf'], capsys)
    assert rc == 1 and len(lines) == 1, lines
    assert 'metadata.yaml names split_0.mcap, split_1.mcap, which does not exist' in lines[0]
    assert 'the folder has xsplit_0.mcap' in lines[0]
    from ankle_estimator.evaluation.evaluate import Job, score_bag
    result = score_bag(Job(str(renamed), []))
    assert 'skipped' in result.warnings[0] and 'does not exist' in result.warnings[0]


def test_a_split_bag_missing_a_part_reads_the_rest_and_says_what_is_lost(split, walk, tmp_path,
                                                                         capsys):
    part = shutil.copytree(split[0], tmp_path / 'missing')
    (part / 'split_0.mcap').unlink()
    rc, out, lines = replay_ok([part, tmp_path / 'out', '--estimator', 'ukf'], capsys)
    assert rc == 0 and len(lines) == 1, lines
    assert f'split_0.mcap, a part of the bag that metadata.yaml names, is missing: its {split[1]} ' \
           'messages are lost' in lines[0]
    assert len(read_output(tmp_path / 'out')['stamp']) == walk.n - split[1] // 4


@pytest.mark.parametrize('keep', [0.5, 0.01])
def test_a_split_bag_with_a_cut_first_file_keeps_the_intact_second(split, walk, tmp_path,
                                                                   capsys, keep):
    cut = shutil.copytree(split[0], tmp_path / 'cut')
    first = cut / 'split_0.mcap'
    data = first.read_bytes()
    first.write_bytes(data[:int(len(data) * keep)])
    rc, out, lines = replay_ok([cut, tmp_path / 'out', '--estimator', 'ukf'], capsys)
    assert rc == 0 and len(lines) == 1, lines
    assert 'split_0.mcap: truncated or corrupt MCAP' in lines[0]
    read = int(lines[0].split('read its first ')[1].split()[0])
    assert f'of {split[1]}: {split[1] - read} lost' in lines[0] or 'all of them lost' in lines[0]
    estimates = len(read_output(tmp_path / 'out')['stamp'])
    assert estimates >= walk.n - split[1] // 4          # everything of the second file


# ------------------------------------------------------------------------------ item 6
@pytest.mark.parametrize('name, node_name', [('body_mass_kg', 'body_mass_kg'),
                                             ('name', 'estimator'), ('input_case', 'input_case'),
                                             ('backend', 'backend'), ('model_path', 'model_path'),
                                             ('calibration', 'calibration')])
def test_filter_names_of_the_factory_arguments_are_refused(name, node_name, tmp_path, bag,
                                                           capsys):
    with pytest.raises(ConfigError, match=f"'filter.{name}': not an estimator parameter; set "
                                          f"the node parameter '{node_name}'"):
        load_node_config({f'filter.{name}': 'x' if name != 'body_mass_kg' else 70.0})
    params = tmp_path / 'p.yaml'
    params.write_text(f'/**:\n  ros__parameters:\n    filter:\n      {name}: ukf\n')
    rc, _, lines = replay_ok([bag, tmp_path / 'out', '--params-file', params], capsys)
    assert rc == 1 and len(lines) == 1 and f"'filter.{name}'" in lines[0]


# ------------------------------------------------------------------------------ item 7
@pytest.mark.parametrize('rate', ['1e9', 'Infinity', '1e5', '0.001', 'NaN', 'true'])
def test_a_model_sidecar_with_an_absurd_rate_is_refused_at_once(rate, tmp_path, bag, capsys):
    sidecar = CASE_I.with_suffix('.json').read_text()
    meta = json.loads(sidecar)
    text = sidecar.replace(f'"rate_hz": {json.dumps(meta["rate_hz"])}', f'"rate_hz": {rate}')
    assert text != sidecar
    model = model_copy(tmp_path, 'fast', sidecar=text)
    with pytest.raises(ModelError, match='rate_hz'):
        load_model(model)
    start = time.monotonic()
    rc, _, lines = replay_ok([bag, tmp_path / 'out', '--estimator', 'lstm', '--input-case', 'I',
                              '--model', model], capsys)
    assert rc == 1 and len(lines) == 1 and 'rate_hz' in lines[0]
    assert time.monotonic() - start < 30      # refused, not hung (a hang would time out the suite)


# ------------------------------------------------------------------------------ items 8, 9
@pytest.mark.parametrize('name, value', [('max_wait_s', 1e300), ('diagnostics_period_s', 1e300),
                                         ('marker_rate_hz', 1e-300), ('max_wait_s', 1e10),
                                         ('imu_timeout_s', 1e23), ('body_height_m', 1e9)])
def test_huge_timing_parameters_are_refused_with_their_range(name, value):
    with pytest.raises(ConfigError, match=f"parameter '{name}': must be [<>]="):
        load_node_config({name: value})


def test_params_files_are_typed_as_ros_types_them(bag, tmp_path, capsys):
    text = ('hybrid_node:\n  ros__parameters:\n    sync_tolerance_s: 5e-4\n'
            '    max_future_s: 1E1\n    estimator: "ukf"\n    publish_markers: off\n'
            '    max_wait_s: 99999999999999999999999\n')
    values = load_ros_yaml(text)['hybrid_node']['ros__parameters']
    assert values == {'sync_tolerance_s': 5e-4, 'max_future_s': 10.0, 'estimator': 'ukf',
                      'publish_markers': False, 'max_wait_s': 1e23}
    params = tmp_path / 'p.yaml'
    params.write_text(text.replace('    max_wait_s: 99999999999999999999999\n', ''))
    rc, out, lines = replay_ok([bag, tmp_path / 'out', '--params-file', params], capsys)
    assert rc == 0 and not lines, lines
    params.write_text(text)
    rc, out, lines = replay_ok([bag, tmp_path / 'out2', '--params-file', params], capsys)
    assert rc == 1 and "parameter 'max_wait_s': must be <= 1, got 1e+23" in lines[0]


# ------------------------------------------------------------------------------ item 10
def test_ankle_record_refuses_a_bad_namespace_and_leaves_nothing(tmp_path):
    for option in (['--namespace', 'a b'], ['--topics', 'x y']):
        r = subprocess.run([str(BIN / 'ankle_record'), str(tmp_path / 'rec'), *option],
                           capture_output=True, text=True, timeout=60)
        lines = error_lines(r.stderr)
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert 'is not a valid ROS topic name' in lines[0] and option[0] in lines[0]
        assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------ item 11
def test_ctrl_c_while_ankle_replay_starts_is_one_line(bag, tmp_path):
    rc, out, err = interrupt_while_importing([str(BIN / 'ankle_replay'), str(bag),
                                              str(tmp_path / 'out')], '_multiarray_umath')
    assert rc == 130 and 'Traceback' not in err and not (tmp_path / 'out').exists(), err
    assert error_lines(err) == ['ankle_replay: interrupted'], err


def interrupt_while_importing(argv, marker: str, env=None):
    """Start ``argv``, send SIGINT as soon as it has loaded a library whose path holds
    ``marker`` (it is importing its modules then, before its own signal handling); return
    (exit code, stdout, stderr)."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    end = time.monotonic() + 30
    while time.monotonic() < end and proc.poll() is None:
        try:
            if marker in Path(f'/proc/{proc.pid}/maps').read_text():
                break
        except OSError:
            pass
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err


# ------------------------------------------------------------------------------ item 12
def test_a_wrong_frame_is_named_with_the_expected_one(walk, tmp_path, capsys):
    msgs = trial_messages(walk)
    imu = write_bag(tmp_path / 'imu', [dataclasses.replace(m, frame='imu_link')
                                       if m.topic == c.IMU else m for m in msgs])
    rc, _, lines = replay_ok([imu, tmp_path / 'o1', '--estimator', 'ukf'], capsys)
    assert rc == 1 and "frame_id 'imu_link', expected 'imu'" in lines[-1], lines
    assert 'all rejected' in lines[-1] and 'grf' not in lines[-1]
    grf = write_bag(tmp_path / 'grf', [dataclasses.replace(m, frame='base_link')
                                       if m.topic == c.GRF else m for m in msgs])
    rc, out, lines = replay_ok([grf, tmp_path / 'o2', '--estimator', 'ukf'], capsys)
    assert rc == 0 and f'{walk.n} other sensor messages rejected' in out
    assert lines == [f"ankle_replay: warning: {grf}: /grf: {walk.n} of {walk.n} messages rejected "
                     "(last: frame_id 'base_link', expected 'ankle')"]
    status = read_output(tmp_path / 'o2')['status']
    assert status['grf'][1] == f"all {walk.n} rejected: frame_id 'base_link', expected 'ankle'"
    assert "grf all" in status['estimator'][1]


# ------------------------------------------------------------------------------ item 13
def test_implausible_values_are_refused_naming_them(bag, tmp_path, capsys):
    rc, _, lines = replay_ok([bag, tmp_path / 'o', '--body-mass', '0.001'], capsys)
    assert rc == 1 and "'body_mass_kg': must be >= 20" in lines[0] and '0.001' in lines[0]
    with pytest.raises(ValueError, match='stuck_repeats = 1'):
        make_estimator('ukf', stuck_repeats=1)


@pytest.fixture(scope='module')
def truth_walk(walk, tmp_path_factory):
    return write_bag_with_truth(walk, tmp_path_factory.mktemp('cal') / 'walk')


def _with_truth(src: Path, dst: Path, theta=None, grf=None) -> Path:
    """``src`` with its ground truth angles (or forces) replaced by ``theta(values)``."""
    def change(topic, k, data):
        if topic == c.ANKLE_TRUTH and theta is not None:
            msg = TYPESTORE.deserialize_cdr(data, c.TOPIC_TYPES[topic])
            msg = dataclasses.replace(msg, position=np.asarray(theta(msg.position, k), float))
            return bytes(TYPESTORE.serialize_cdr(msg, c.TOPIC_TYPES[topic]))
        if topic == c.GRF_TRUTH and grf is not None:
            msg = TYPESTORE.deserialize_cdr(data, c.TOPIC_TYPES[topic])
            msg.wrench.force.z = grf(msg.wrench.force.z, k)
            return bytes(TYPESTORE.serialize_cdr(msg, c.TOPIC_TYPES[topic]))
        return data
    return rewrite(src, dst, change)


def test_a_calibration_walk_in_degrees_is_refused_naming_the_walk(truth_walk, tmp_path):
    degrees = _with_truth(truth_walk, tmp_path / 'deg', theta=lambda p, k: np.degrees(p))
    with pytest.raises(ReplayError, match=r'deg: its reference ankle angle \[rad\] reaches .* '
                                          r'\(degrees instead of radians\?\)'):
        calibration_from_bag(degrees, node_config('hybrid'))


# ------------------------------------------------------------------------------ item 14
def test_a_calibration_walk_with_absurd_truth_names_the_walk(truth_walk, tmp_path, capsys):
    absurd = _with_truth(truth_walk, tmp_path / 'absurd',
                         grf=lambda f, k: 1e308 if k % 2 else -1e308)
    with pytest.raises(ReplayError, match=r'calibration walk .*absurd: its reference F_z \[N\] '
                                          r'reaches [-]?1e\+308'):
        calibration_from_bag(absurd, node_config('hybrid'))      # -W error: no RuntimeWarning
    folder = tmp_path / 'a_folder'
    folder.mkdir()
    rc, _, lines = replay_ok([truth_walk, tmp_path / 'o', '--calibration', folder], capsys)
    assert rc == 1 and 'is a folder, neither a calibration file nor a bag' in lines[0]


# ------------------------------------------------------------------------------ item 15
def test_replay_diagnostics_report_the_end_of_the_bag(walk, bag, tmp_path):
    short = write_bag(tmp_path / 'short', trial_messages(walk, samples=range(100)))
    for name, path, n in (('short', short, 100), ('long', bag, walk.n)):
        out = read_output(replay_cli_quiet(path, tmp_path / f'{name}_out'))
        assert out['statuses'], name
        assert int(out['status']['estimator'][2]['estimates_published']) == n


def replay_cli_quiet(src: Path, dst: Path) -> Path:
    from ankle_estimator.replay.cli import replay
    replay(src, dst, estimator='ukf', progress=False)
    return dst


def test_a_second_type_on_imu_is_ignored_with_a_warning(bag, walk, tmp_path, capsys):
    mixed = tmp_path / 'mixed'
    with Reader(bag) as r, Writer(mixed, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {x.topic: w.add_connection(x.topic, x.msgtype, typestore=TYPESTORE)
                 for x in r.connections}
        mag = w.add_connection(c.IMU, 'sensor_msgs/msg/MagneticField', typestore=TYPESTORE)
        field = TYPESTORE.types['sensor_msgs/msg/MagneticField']
        header = TYPESTORE.types['std_msgs/msg/Header']
        for conn, log, data in r.messages():
            w.write(conns[conn.topic], log, data)
            if conn.topic == c.IMU:
                m = field(header(TYPESTORE.types['builtin_interfaces/msg/Time'](1, 0), 'imu'),
                          TYPESTORE.types['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0), np.zeros(9))
                w.write(mag, log, bytes(TYPESTORE.serialize_cdr(m, 'sensor_msgs/msg/MagneticField')))
    rc, out, lines = replay_ok([mixed, tmp_path / 'o', '--estimator', 'ukf'], capsys)
    assert rc == 0 and f'{walk.n} estimates' in out
    assert len(lines) == 1 and 'topic /imu also has a connection of type ' \
        f'sensor_msgs/msg/MagneticField ({walk.n} messages), ignored' in lines[0]


# ------------------------------------------------------------------------------ fuzz
@pytest.fixture(scope='module')
def imu_and_grf(walk):
    """One serialized /imu and /grf message of the walk."""
    from test_faults import rosbags_message
    msgs = trial_messages(walk, samples=[10])
    return {m.topic: bytes(TYPESTORE.serialize_cdr(rosbags_message(m), c.TOPIC_TYPES[m.topic]))
            for m in msgs if m.topic in (c.IMU, c.GRF)}


@FUZZ
@given(data=st.data())
def test_fuzz_message_bytes_through_the_bag_reader_and_the_replay(data, walk, bag, imu_and_grf,
                                                                  tmp_path_factory):
    """Random bytes in place of, or flipped inside, some /imu and /grf messages: the bag is
    read and replayed (no exception), every estimate finite; the messages that do not decode
    are counted, the rest estimated."""
    topic = data.draw(st.sampled_from([c.IMU, c.GRF]))
    good = imu_and_grf[topic]
    payloads = data.draw(st.lists(st.one_of(
        st.binary(max_size=400),
        st.builds(lambda i, b: good[:i] + bytes([b]) + good[i + 1:],
                  st.integers(0, len(good) - 1), st.integers(0, 255)),
        st.builds(lambda n: good[:n], st.integers(0, len(good)))), min_size=1, max_size=6))
    where = {k * 50 + 7: p for k, p in enumerate(payloads)}
    path = tmp_path_factory.mktemp('fuzz') / 'bag'
    rewrite(bag, path, lambda t, k, d: where.get(k, d) if t == topic else d)
    with _any_warnings():
        read = read_sensor_bag(path)
    skipped = read.undecodable.get(topic, 0)
    assert len(read.get(topic)) == walk.n - skipped
    result = replay_bagdata(read, make_estimator('ukf'), node_config('ukf'))
    assert np.isfinite(result.series.theta).all() and np.isfinite(result.series.grf_z).all()
    assert len(result.series) + result.counters['samples_skipped'] == len(read.imu)


class _any_warnings:
    """Record warnings (a fuzzed message may be skipped or not)."""

    def __enter__(self):
        import warnings
        self._cm = warnings.catch_warnings(record=True)
        self._cm.__enter__()
        warnings.simplefilter('always')

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


@pytest.fixture(scope='module')
def walk_measurements(bag):
    """The first 1.5 s of the walk as Measurements."""
    from ankle_estimator.io.bags import iter_measurements
    return list(iter_measurements(read_sensor_bag(bag)))[:300]


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, 1e10, 1e-10,
                                     5e-324, 1.0, -1.0, 2.0, 1e5, 1e-5]),
                    st.integers(-10**20, 10**20))
NODE_NUMBERS = [p.name for p in PARAMETERS if isinstance(p.default, float)]
FILTER_NUMBERS = ['theta_eq_rad', 'theta_prior_density', 'theta_dot_time_s', 'r_cop_mean_m',
                  'q_theta_dot', 'q_grf', 'ankle_damping_nms', 'gyro_std', 'grf_std',
                  'load_share', 'alpha', 'kappa', 'stuck_repeats', 'grf_max_n',
                  'theta_error_std_rad', 'theta_corr_time_s', 'grf_r_scale',
                  'q_grf_dropout_scale', 'q_theta', 'q_r_cop', 'acc_std', 'beta',
                  'theta_leak_time_s', 'max_backstep_s', 'grf_fit_window_s', 'theta_r_scale_max']


def in_range(name: str):
    """Numbers inside the plausible range the validation declares for parameter ``name``."""
    from ankle_estimator.core.filters.model import FILTER_RANGES
    from ankle_estimator.core.hybrid import HYBRID_RANGES
    if name.startswith('filter.'):
        lo, hi = {**FILTER_RANGES, **HYBRID_RANGES}[name[len('filter.'):]]
    else:
        p = next(p for p in PARAMETERS if p.name == name)
        lo, hi = (p.minimum if p.minimum is not None else 1e-9), (p.maximum or 1e3)
    if isinstance(lo, int) and isinstance(hi, int):
        return st.integers(lo, hi)
    return st.floats(lo, min(hi, 1e12))


@settings(FUZZ, max_examples=80)
@given(data=st.data(), estimator=st.sampled_from(['ukf', 'hybrid']),
       names=st.lists(st.sampled_from(NODE_NUMBERS + [f'filter.{n}' for n in FILTER_NUMBERS]),
                      min_size=1, max_size=4, unique=True))
def test_fuzz_parameter_values_are_refused_or_work(data, estimator, names, walk_measurements):
    """Any parameter values (wild numbers, or numbers the validation's ranges allow): refused
    with one line, or the node can run them: its timers' periods fit rclpy (int64 ns), and the
    estimator's every estimate of a walk is finite."""
    values = {n: data.draw(st.one_of(NUMBERS, in_range(n)), label=n) for n in names}
    try:
        config = load_node_config({'estimator': estimator, **values})
        est = make_estimator(**config.estimator_kwargs())
    except ValueError as err:          # ConfigError, or the estimator's own validation
        assert '\n' not in str(err) and str(err)
        return
    for period in (config.max_wait_s, config.diagnostics_period_s, 1.0 / config.marker_rate_hz):
        assert 0 <= period * 1e9 < 2**63
    est.reset()
    for m in walk_measurements:
        e = est.step(m)
        assert all(math.isfinite(v) for v in (e.theta, e.theta_dot, e.grf_z, e.torque)), values
        assert np.isfinite(e.covariance).all(), values

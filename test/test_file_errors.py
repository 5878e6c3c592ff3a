"""Issue 6, files and parameters: model, calibration and parameter files that are missing,
corrupt or incompatible, through ``ankle_replay`` and ``hybrid_node`` (one line naming the file
or parameter, a non-zero exit code, no traceback); weights-only loading (a pickle payload is
never run); Ctrl-C in a long replay leaves nothing that looks like a bag; the recorder keeps
every message it received before a stop signal.

(test_replay.py covers the bag errors: missing, empty, corrupt and truncated bags, bags without
the contract topics or without /imu, an existing output, SIGTERM; test_hybrid_node.py the
node's bad -p values, a missing model and a missing --params-file.) ROS domain ids 100, 101 and
the conftest.ros_domain_id fixture's.
"""
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from safetensors.numpy import load_file, save_file

from ankle_estimator.io.bags import read_sensor_bag, write_trial_bag
from ankle_estimator.core.lstm.io import MODELS_DIR
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial
from test_faults import MODEL_IV, trial_messages, write_bag

BIN = Path(sys.executable).parent
CASE_I = MODELS_DIR / 'lstm_caseI.safetensors'


def ros_env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


class Payload:
    """Unpickling this creates the file ``marker``: proof that loading ran code from a file."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def model_copy(folder: Path, name: str, weights: bytes = None, sidecar: str = None,
               source: Path = CASE_I) -> Path:
    """``folder/name.safetensors`` and its ``.json`` sidecar: copies of ``source``'s, or the
    given bytes / text instead."""
    path = folder / f'{name}.safetensors'
    if weights is None:
        shutil.copy(source, path)
    else:
        path.write_bytes(weights)
    if sidecar is None:
        shutil.copy(source.with_suffix('.json'), path.with_suffix('.json'))
    else:
        path.with_suffix('.json').write_text(sidecar)
    return path


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    """A small sensor bag and every kind of bad model, calibration and parameter file."""
    d = tmp_path_factory.mktemp('files')
    walk = simulate_trial(get_subject(1), 'walk', 3.0, duration_s=2.0, seed=11)
    f = {'bag': write_bag(d / 'walk', trial_messages(walk)), 'marker': d / 'PAYLOAD_RAN'}
    f['pickle'] = model_copy(d, 'pickled', weights=pickle.dumps(Payload(f['marker'])))
    import torch
    torch.save({'lstm.weight_ih_l0': Payload(f['marker'])}, d / 'torch.pt')
    f['torch'] = model_copy(d, 'torch_save', weights=(d / 'torch.pt').read_bytes())
    f['sidecar'] = model_copy(d, 'bad_sidecar', sidecar='{"format": ')
    f['format'] = model_copy(d, 'other_format', sidecar='{"format": "someone-else/3"}')
    f['arch'] = model_copy(d, 'mixed', sidecar=CASE_I.with_suffix('.json').read_text(),
                           source=MODEL_IV)        # case IV weights, case I architecture
    tensors = load_file(str(CASE_I))
    tensors['head.bias'] = np.full_like(tensors['head.bias'], np.nan)
    save_file(tensors, str(d / 'nan.safetensors'))
    f['nan'] = model_copy(d, 'nan_weights', weights=(d / 'nan.safetensors').read_bytes())
    f['truncated'] = model_copy(d, 'truncated', weights=CASE_I.read_bytes()[:5000])
    f['cal_missing'] = d / 'no_calibration.json'
    (d / 'cal_format.json').write_text('{"format": "x"}')
    (d / 'cal_binary.json').write_bytes(b'\x00\x01\x02')
    (d / 'cal_value.json').write_text('{"format": "ankle_estimator.calibration/1", '
                                      '"theta_var_scale": -1}')
    f.update(cal_format=d / 'cal_format.json', cal_binary=d / 'cal_binary.json',
             cal_value=d / 'cal_value.json')
    for name, text in {'p_syntax': 'hybrid_node:\n  ros__parameters:\n    estimator: [ukf\n',
                       'p_list': '- 1\n- 2\n',
                       'p_type': 'hybrid_node:\n  ros__parameters:\n    max_wait_s: fast\n',
                       'p_value': '/**:\n  ros__parameters:\n    knee_timeout_s: 0.0\n',
                       'p_unknown': '/**:\n  ros__parameters:\n    estimator: ukf\n'
                                    '    max_wiat_s: 0.002\n'}.items():
        f[name] = d / f'{name}.yaml'
        f[name].write_text(text)
    sqlite = write_bag(d / 'sqlite', trial_messages(walk), storage=StoragePlugin.SQLITE3)
    db = next(sqlite.glob('*.db3'))
    half = db.read_bytes()[:db.stat().st_size // 2]
    f['db3_cut'] = d / 'cut.db3'
    f['db3_cut'].write_bytes(half)
    f['folder_cut'] = shutil.copytree(sqlite, d / 'folder_cut')
    (f['folder_cut'] / db.name).write_bytes(half)
    f['folder_empty'] = shutil.copytree(sqlite, d / 'folder_without_storage')
    (f['folder_empty'] / db.name).unlink()
    f['a_file'] = d / 'a_file'
    f['a_file'].write_text('not a folder\n')
    f['dir'] = d
    return f


def refusing_env(domain: int) -> dict:
    """The environment of nodes started in parallel that should refuse to start: no discovery
    between them (ROS_AUTOMATIC_DISCOVERY_RANGE=OFF). A dozen participants discovering each
    other while each creates its node once deadlocked one of them inside Fast DDS (its node's
    creation waiting on the participant's discovery lock, seen in a CI run), which is not what
    these tests are about."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='OFF')


def run_all(commands: dict, env=None, timeout: float = 60.0) -> dict:
    """Run ``{name: argv}`` in parallel; ``{name: (returncode, stdout, stderr)}``. A process
    still running after ``timeout`` s (a node that should have refused to start) gets SIGINT."""
    procs = {name: subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env=env) for name, argv in commands.items()}
    results = {}
    for name, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=20)
        results[name] = (proc.returncode, out, err)
    return results


def error_lines(err: str) -> list:
    return [ln for ln in err.splitlines() if ln.strip() and 'lark' not in ln.lower()]


# name -> (ankle_replay options, text the one error line must hold)
REPLAY_ERRORS = {
    'missing model': (['--estimator', 'lstm', '--model', '{dir}/nope.safetensors'],
                      'nope.safetensors: model file does not exist'),
    'pickle as weights': (['--estimator', 'lstm', '--input-case', 'I', '--model', '{pickle}'],
                          'pickled.safetensors: not a readable safetensors file'),
    'torch.save file as weights': (['--estimator', 'lstm', '--input-case', 'I', '--model', '{torch}'],
                                   'torch_save.safetensors: not a readable safetensors file'),
    'truncated weights': (['--estimator', 'hybrid', '--input-case', 'I', '--model', '{truncated}'],
                          'truncated.safetensors: not a readable safetensors file'),
    'corrupt sidecar': (['--estimator', 'lstm', '--input-case', 'I', '--model', '{sidecar}'],
                        'bad_sidecar.json: bad model sidecar'),
    'foreign sidecar': (['--estimator', 'lstm', '--input-case', 'I', '--model', '{format}'],
                        'other_format.json: bad model sidecar'),
    'weights of another architecture': (['--estimator', 'lstm', '--input-case', 'I', '--model',
                                         '{arch}'], 'mixed.safetensors: weights do not fit'),
    'NaN weights': (['--estimator', 'lstm', '--input-case', 'I', '--model', '{nan}'],
                    'nan_weights.safetensors: weights contain NaN'),
    'missing calibration': (['--calibration', '{cal_missing}'],
                            'no_calibration.json does not exist'),
    'foreign calibration': (['--calibration', '{cal_format}'],
                            'cal_format.json is not an ankle_estimator calibration'),
    'binary calibration': (['--calibration', '{cal_binary}'],
                           'cal_binary.json is not valid JSON'),
    'bad calibration value': (['--calibration', '{cal_value}'],
                              'cal_value.json: theta_var_scale = -1 is not valid'),
    'missing parameter file': (['--params-file', '{dir}/nope.yaml'], 'nope.yaml: cannot read'),
    'YAML syntax error': (['--params-file', '{p_syntax}'], 'p_syntax.yaml: cannot read'),
    'YAML not a mapping': (['--params-file', '{p_list}'], 'p_list.yaml: no "hybrid_node'),
    'parameter of the wrong type': (['--params-file', '{p_type}'],
                                    "p_type.yaml: parameter 'max_wait_s': expected a float"),
    'parameter out of range': (['--params-file', '{p_value}'],
                               "p_value.yaml: parameter 'knee_timeout_s': must be > 0"),
    'output under a file': (['--estimator', 'ukf', '--output-under-a-file'], 'a_file/out: cannot write'),
}


def replay_cli(argv, capsys):
    """``ankle_replay argv`` in this process: (exit code, stdout, stderr)."""
    from ankle_estimator.replay.cli import main
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize('name', REPLAY_ERRORS)
def test_replay_file_and_parameter_errors_are_one_line_with_exit_code_1(files, name, capsys):
    options, message = REPLAY_ERRORS[name]
    out = files['a_file'] / 'out' if '--output-under-a-file' in options else files['dir'] / 'out'
    options = [o.format(**files) for o in options if o != '--output-under-a-file']
    rc, stdout, err = replay_cli([files['bag'], out, '--no-progress', *options], capsys)
    lines = error_lines(err)
    assert rc == 1 and stdout == '', (rc, stdout, err)
    assert len(lines) == 1 and lines[0].startswith('ankle_replay: error: '), err
    assert message in lines[0], lines[0]
    assert not files['marker'].exists(), 'loading a model ran code from the file'
    assert not out.exists() and not out.with_name('out.partial').exists()


BAG_ERRORS = {   # input (a key of the files fixture) -> text the one error line must hold
    'db3_cut': 'cut.db3: corrupt bag', 'folder_cut': 'folder_cut: corrupt bag',
    'folder_empty': 'folder_without_storage: metadata.yaml names sqlite.db3, which does not exist',
}


@pytest.mark.parametrize('name', BAG_ERRORS)
def test_damaged_sqlite3_bags_are_one_line_errors(files, name, capsys):
    """(test_replay.py has the MCAP and other bag cases.)"""
    rc, stdout, err = replay_cli([files[name], files['dir'] / 'out', '--estimator', 'ukf',
                                  '--no-progress'], capsys)
    lines = error_lines(err)
    assert rc == 1 and len(lines) == 1 and BAG_ERRORS[name] in lines[0], err
    assert lines[0].startswith('ankle_replay: error: ') and not (files['dir'] / 'out').exists()


# name -> (hybrid_node ROS arguments, text the one error line must hold)
NODE_ERRORS = {
    'pickle as weights': (['-p', 'estimator:=lstm', '-p', 'input_case:=I', '-p', 'model_path:={pickle}'],
                          'pickled.safetensors: not a readable safetensors file'),
    'weights of another architecture': (['-p', 'model_path:={arch}', '-p', 'input_case:=I'],
                                        'mixed.safetensors: weights do not fit'),
    'foreign calibration': (['-p', 'calibration:={cal_format}'],
                            'cal_format.json is not an ankle_estimator calibration'),
    'YAML syntax error': (['--params-file', '{p_syntax}'], 'p_syntax.yaml: not valid YAML'),
    'YAML not a mapping': (['--params-file', '{p_list}'], 'p_list.yaml: expected a mapping'),
    'parameter of the wrong type': (['--params-file', '{p_type}'],
                                    "parameter 'max_wait_s': expected a float"),
    'parameter out of range': (['--params-file', '{p_value}'],
                               "parameter 'knee_timeout_s': must be > 0"),
}


def test_node_file_and_parameter_errors_are_one_line_with_exit_code_2(files):
    commands = {name: [str(BIN / 'hybrid_node'), '--ros-args', *[a.format(**files) for a in args]]
                for name, (args, _) in NODE_ERRORS.items()}
    for name, (rc, out, err) in run_all(commands, env=refusing_env(100)).items():
        lines = error_lines(out + err)
        assert rc == 2, (name, rc, out + err)
        assert len(lines) == 1 and lines[0].startswith('hybrid_node: '), (name, out + err)
        assert NODE_ERRORS[name][1] in lines[0], (name, lines[0])
        assert 'Traceback' not in out + err, name
    assert not files['marker'].exists(), 'loading a model ran code from the file'


def test_a_model_for_another_input_case_is_reported(files, capsys):
    """The shipped case I model (IMU, GRF, EMG) asked to run input case II (EMG, knee: the
    force sensor is not even subscribed) or IV: one line naming the model and both cases, not
    a run whose LSTM silently never gets its inputs."""
    node = [str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=lstm', '-p', 'input_case:=II',
            '-p', f'model_path:={CASE_I}']
    results = {name: (rc, error_lines(out + err))
               for name, (rc, out, err) in run_all({'node lstm II': node}, refusing_env(101), 15).items()}
    for name, options in (('replay lstm II', ['--estimator', 'lstm', '--input-case', 'II']),
                          ('replay hybrid IV', ['--estimator', 'hybrid', '--input-case', 'IV'])):
        rc, out, err = replay_cli([files['bag'], files['dir'] / name.replace(' ', '_'), '--no-progress',
                                   '--model', CASE_I, *options], capsys)
        results[name] = (rc, error_lines(out + err))
    for name, (rc, lines) in results.items():
        assert rc != 0 and len(lines) == 1, (name, rc, lines)
        assert 'lstm_caseI' in lines[0] and 'input case' in lines[0], (name, lines)


def test_replay_warns_about_an_unknown_parameter_in_the_parameter_file(files, capsys):
    """As the node does ('ignoring unknown parameter(s)'): a misspelt name is not silently
    dropped."""
    rc, _, err = replay_cli([files['bag'], files['dir'] / 'o3', '--no-progress', '--params-file',
                             files['p_unknown']], capsys)
    lines = error_lines(err)
    assert rc == 0 and len(lines) == 1 and lines[0].startswith('ankle_replay: warning: '), err
    assert 'max_wiat_s' in lines[0]


# ------------------------------------------------------------------------------ interruption
@pytest.mark.slow
def test_ctrl_c_during_a_long_replay_leaves_nothing(tmp_path):
    """SIGINT while the estimator runs (the progress bar is moving) on a 10-minute bag: exit
    130, one line, no output folder and no partial one."""
    walk = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=600.0, seed=4)
    bag = write_trial_bag(tmp_path / 'long', walk, truth=False)
    out = tmp_path / 'out'
    proc = subprocess.Popen([str(BIN / 'ankle_replay'), str(bag), str(out), '--estimator', 'kf'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    os.set_blocking(proc.stderr.fileno(), False)
    seen, end = b'', time.monotonic() + 60
    while b'sample' not in seen and proc.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
        seen += proc.stderr.read() or b''
    assert proc.poll() is None, 'finished before it could be interrupted'
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=60)
    err = (seen + rest).decode()
    assert proc.returncode == 130, err
    assert err.rstrip().splitlines()[-1].endswith('ankle_replay: interrupted, no output written')
    assert 'Traceback' not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['long']


@pytest.mark.ros
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_the_recorder_keeps_every_message_received_before_the_stop(tmp_path, sig, ros_domain_id):
    """1000 /imu messages at 1 kHz, the stop signal right after the last one: the bag is
    complete and holds them in order, the last ones included. (Best effort on a busy 2-core
    machine may drop a few in transport: 99 % are asked for, and 9 of the last 10.)"""
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import Imu
    from ankle_estimator.nodes.hybrid_node import SENSOR_QOS
    domain = ros_domain_id
    log = tmp_path / 'rec.log'
    bag = tmp_path / 'bag'
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('burst_source', context=context)
    with open(log, 'w') as rec_log:
        rec = subprocess.Popen([str(BIN / 'ankle_record'), str(bag), '--no-truth'], env=ros_env(domain),
                               stdout=rec_log, stderr=subprocess.STDOUT)
    try:
        pub = node.create_publisher(Imu, 'imu', SENSOR_QOS)
        end = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or 'recording' not in log.read_text()) \
                and time.monotonic() < end:
            assert rec.poll() is None, log.read_text()
            time.sleep(0.05)
        time.sleep(0.5)                       # both sides matched
        start = time.perf_counter()
        for k in range(1000):
            m = Imu()
            m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000, k * 1000
            m.header.frame_id = 'imu'
            m.angular_velocity.y = float(k)
            pub.publish(m)
            while time.perf_counter() < start + (k + 1) * 1e-3:
                pass
        rec.send_signal(sig)
        assert rec.wait(timeout=20) == 0, log.read_text()
    finally:
        if rec.poll() is None:
            rec.kill()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert 'Traceback' not in log.read_text()
    assert not (tmp_path / 'bag.partial').exists()
    imu = read_sensor_bag(bag).imu
    assert len(imu) >= 990, f'{1000 - len(imu)} of 1000 messages lost'
    kept = imu['gyro_y']
    assert np.all(np.diff(kept) > 0) and set(kept) <= set(range(1000))     # in order, no copies
    assert np.sum(kept >= 990) >= 9, kept[-10:]

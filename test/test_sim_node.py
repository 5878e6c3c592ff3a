"""sim_node and ankle_record: what is published is what the bag holds, every sample of every
topic; parameters, --help, signals. Domain ids 40-59 (this file's range), localhost discovery."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2.metadata import parse_qos

from ankle_estimator import contract as c
from ankle_estimator.io.bags import SENSOR_DATA_QOS, StreamWriter, read_sensor_bag
from ankle_sim.sim_node import PARAMS, make_simulator, read_config

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def ros_env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def check_bag_equals_simulation(bag, params: dict, n: int, extra=(), min_fraction: float = 1.0):
    """The bag holds the n samples the simulator makes for ``params``, every topic: all of them,
    or with ``min_fraction`` < 1 at least that fraction of each topic's, each equal to the
    simulation's sample with its stamp."""
    data = read_sensor_bag(bag)
    trial = make_simulator(read_config(params)).chunk(n)
    imu = data.imu
    assert len(imu) >= min_fraction * n, f'{n - len(imu)} of {n} /imu samples missing'
    first = int(np.flatnonzero(trial.gyro_y == imu['gyro_y'][0])[0])   # 0 unless it was lost
    t0 = int(imu.stamp_ns[0]) - round(trial.stamp[first] * 1e9)
    stamps = t0 + np.round(trial.stamp * 1e9).astype(np.int64)

    def at(recorded, published=None, topic=c.IMU):
        """Indices of the simulated samples the topic's recorded stamps are."""
        expected = stamps if published is None else stamps[published]
        assert len(recorded.stamp_ns) >= min_fraction * len(expected)
        index = np.searchsorted(stamps, recorded.stamp_ns)
        assert np.all(index < len(stamps)) and same(stamps[index], recorded.stamp_ns)
        twice = recorded.stamp_ns[1:][np.diff(index) <= 0]
        assert not len(twice), f'{topic}: {len(twice)} stamps recorded out of order or twice ({twice[:3]})'
        assert published is None or published[index].all()
        return index
    i = at(imu)
    assert same(imu['gyro_y'], trial.gyro_y[i]) and same(imu['acc_z'], trial.acc_z[i])
    grf = data.get(c.GRF)
    i = at(grf, trial.grf_published, c.GRF)
    assert same(grf['force_z'], trial.grf_z[i])
    assert same(grf['torque_y'], -trial.grf_torque_y[i])   # REP 103 sign
    knee, emg = data.get(c.KNEE), data.get(c.EMG)
    assert same(knee['position'], trial.knee[at(knee, topic=c.KNEE)])
    assert same(emg['data'], trial.emg[at(emg, topic=c.EMG)].astype(np.float32))
    truth, gtruth = data.get(c.ANKLE_TRUTH), data.get(c.GRF_TRUTH)
    i = at(truth, topic=c.ANKLE_TRUTH)
    assert same(truth['theta'], trial.theta[i]) and same(truth['moment'], trial.ankle_moment[i])
    assert same(gtruth['force_z'], trial.grf_z_true[at(gtruth, topic=c.GRF_TRUTH)])
    assert data.ignored_topics == list(extra)
    return data


def wait_for_text(path: Path, text: str, proc, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in path.read_text():
            return
        assert proc.poll() is None, f'exited early: {path.read_text()}'
        time.sleep(0.05)
    raise AssertionError(f'no {text!r} within {timeout} s: {path.read_text()}')


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is `pid`, from each process's /proc stat (its 4th field).

    Reading /proc/PID/task/*/children instead races with the node's threads: a DDS thread that
    ends between the listing and the read leaves a missing file (CI, 2026-12-18)."""
    children = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue  # the process ended while we looked
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


# --- without a ROS graph --------------------------------------------------------------------------
def test_help_needs_no_ros_graph():
    for exe in ('sim_node', 'ankle_record'):
        out = subprocess.run([BIN / exe, '--help'], capture_output=True, text=True, timeout=30,
                             env={'PATH': os.environ['PATH']})
        assert out.returncode == 0 and out.stdout.startswith('usage:'), out.stderr
    assert all(name in out.stdout for name in ('--duration', '--topics', '--namespace'))


def test_config_file_holds_the_defaults():
    params = yaml.safe_load((REPO / 'config' / 'sim_node.yaml').read_text())['sim_node']['ros__parameters']
    assert params.pop('use_sim_time') is False
    assert {k: (v if v is not None else []) for k, v in params.items()} == \
        {k: p.default for k, p in PARAMS.items()}


@pytest.mark.parametrize('arg, name', [
    ('task:=jog', 'task'), ('rate_hz:=fast', 'rate_hz'), ('speed_kmh:=9.0', 'speed_kmh')])
def test_bad_parameter_is_one_line_and_exit_code_2(arg, name):
    out = subprocess.run([BIN / 'sim_node', '--ros-args', '-p', arg], capture_output=True,
                         text=True, timeout=30, env=ros_env(40))
    assert out.returncode == 2
    assert out.stderr.count('\n') == 1 and f"'{name}'" in out.stderr, out.stderr


@pytest.mark.parametrize('values, name', [
    ({'rate_hz': 2000.0}, 'rate_hz'), ({'rate_hz': 0.0}, 'rate_hz'), ({'subject': -1}, 'subject'),
    ({'seed': 1.5}, 'seed'), ({'noise': 1}, 'noise'), ({'mass_kg': 10.0}, 'mass_kg'),
    ({'dropout_windows': [2.0, 1.0]}, 'dropout_windows'), ({'dropout_windows': [1.0]}, 'dropout_windows'),
    ({'random_dropouts': 2}, 'random_dropouts'), ({'nan_rate': 2.0}, 'nan_rate'),
    ({'duration_s': float('nan')}, 'duration_s'), ({'task': 'run', 'speed_kmh': 3.0}, 'speed_kmh')])
def test_each_bad_value_names_its_parameter(values, name):
    from ankle_sim.sim_node import ParameterError
    with pytest.raises(ParameterError, match=f"'{name}'"):
        make_simulator(read_config(values))


def test_validation_of_typed_and_ranged_values():
    cfg = read_config({'rate_hz': 1000, 'dropout_windows': [1, 2], 'mass_kg': 70})
    assert cfg['rate_hz'] == 1000.0 and cfg['dropout_windows'] == [1.0, 2.0]
    sim = make_simulator(read_config({'task': 'run', 'speed_kmh': 9.0, 'noise': False,
                                      'dropout_windows': [0.1, 0.2]}))
    chunk = sim.chunk(100)
    assert chunk.noise_std['gyro'] == 0 and not chunk.grf_published[20:40].any()


# --- one process, two nodes ---------------------------------------------------------------------
def _spin_until(executor, done, timeout):
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.ros
def test_sim_node_and_recorder_in_one_process(tmp_path, monkeypatch):
    import rclpy
    from rclpy.parameter import Parameter

    from ankle_estimator.nodes.record import recorder_class
    from ankle_estimator.ros.runtime import make_executor
    from ankle_sim.sim_node import sim_node_class

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    params = {'rate_hz': 200.0, 'duration_s': 3.0, 'task': 'walk', 'speed_kmh': 1.0, 'subject': 5,
              'seed': 3, 'dropout_windows': [0.5, 1.0], 'nan_rate': 0.01, 'wait_for_subscribers': 1}
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu
    from std_msgs.msg import String

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=41)
    try:
        other = rclpy.create_node('other', context=context)  # an extra topic, and a typed reader
        chatter = other.create_publisher(String, '/chatter', 10)
        other.create_timer(0.1, lambda: chatter.publish(String(data='hi')))
        typed = []
        other.create_subscription(Imu, '/imu', typed.append, qos_profile_sensor_data)
        writer = StreamWriter(tmp_path / 'bag')
        recorder = recorder_class()(writer, extra=['/chatter'], context=context)
        sim = sim_node_class()(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        executor = make_executor(other, recorder, sim, context=context)
        _spin_until(executor, lambda: sim.done, 30.0)
        assert sim.done and sim.failure is None
        _spin_until(executor, lambda: False, 0.5)        # the last messages
        writer.close()
        qos = recorder.get_publishers_info_by_topic('/imu')[0].qos_profile
        for node in (sim, recorder, other):
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    data = check_bag_equals_simulation(tmp_path / 'bag', params, 600, extra=['/chatter'])
    assert len(typed) == 600 and typed[0].header.frame_id == c.IMU_FRAME   # rclpy reads the raw bytes
    assert typed[0].orientation_covariance[0] == -1.0 and typed[0].orientation.w == 1.0
    assert typed[3].angular_velocity.y == data.imu['gyro_y'][3]
    assert typed[0].angular_velocity_covariance[4] == pytest.approx(0.025 ** 2)
    assert np.isnan(data.imu['gyro_y']).any() or np.isnan(data.get(c.GRF)['force_z']).any() \
        or np.isnan(data.get(c.KNEE)['position']).any()
    meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t['topic_metadata'] for t in meta['topics_with_message_count']}
    offered = topics['/imu']['offered_qos_profiles'][0]
    assert offered['reliability'] == 'best_effort' == qos.reliability.name.lower()
    assert offered['durability'] == 'volatile'
    assert tuple(parse_qos([offered])) == SENSOR_DATA_QOS     # what write_trial_bag records
    assert topics['/chatter']['offered_qos_profiles'][0]['reliability'] == 'reliable'


@pytest.mark.ros
def test_a_late_wake_up_catches_up_in_steps_and_in_order(monkeypatch, ros_domain_id):
    """Ten periods late, a wake-up publishes at most MAX_PER_TICK samples (each sample's
    messages together, in sample order) and says it is still behind; on time, exactly the one
    sample due. What goes out is the simulation, stamped t0 + k / rate."""
    import functools
    import queue
    from types import SimpleNamespace

    import rclpy
    from rclpy.parameter import Parameter

    from ankle_estimator.io.messages import trial_rows
    from ankle_sim.sim_node import MAX_PER_TICK, sim_node_class

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    params = {'rate_hz': 1000.0, 'publish_truth': False, 'seed': 4}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        sim = sim_node_class()(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        sent = []
        sim.pubs = {t: SimpleNamespace(publish=functools.partial(lambda t, d: sent.append((t, d)), t))
                    for t in sim.pubs}
        sim.t0_ns, sim._chunks = 5_000_000_000, queue.Queue()
        sim._make_current(sim._serialize(sim._simulate()))
        assert sim._publish_due(10_000_000) is True             # samples 0-10 due
        assert sim.k == MAX_PER_TICK and sim.late_ticks == 1 and sim.max_behind == 11
        assert sim._publish_due(10_500_000) is True and sim.k == 2 * MAX_PER_TICK
        while sim._publish_due(10_500_000):
            pass
        assert sim.k == 11
        assert sim._publish_due(11_000_000) is False and sim.k == 12   # on time: one sample
        assert sim._publish_due(11_200_000) is False and sim.k == 12   # nothing due yet
        sim.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    expected = [(r.topic, m) for k in range(12) for r in
                trial_rows(make_simulator(read_config(params)).chunk(12), 5_000_000_000, truth=False)
                for i, m in zip(r.sample.tolist(), r.messages()) if i == k]
    assert sent == expected


@pytest.mark.ros
def test_use_sim_time_stamps_follow_clock(tmp_path, monkeypatch):
    import rclpy
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from ankle_estimator.nodes.record import recorder_class
    from ankle_estimator.ros.runtime import make_executor
    from ankle_sim.sim_node import sim_node_class

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=42)
    try:
        clock_node = rclpy.create_node('clock', context=context)
        clock_pub = clock_node.create_publisher(Clock, '/clock', 10)
        sim_ns = [5_000 * 10**9]

        def tick():                               # simulated time runs at half speed
            sim_ns[0] += 500_000
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(sim_ns[0], 10**9)
            clock_pub.publish(msg)
        clock_node.create_timer(0.001, tick)
        writer = StreamWriter(tmp_path / 'bag')
        recorder = recorder_class()(writer, truth=False, context=context)
        sim = sim_node_class()(context=context, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('duration_s', value=0.5),
            Parameter('publish_truth', value=False), Parameter('wait_for_subscribers', value=1)])
        executor = make_executor(clock_node, recorder, sim, context=context)
        start = time.monotonic()
        _spin_until(executor, lambda: sim.done, 30.0)
        wall = time.monotonic() - start
        _spin_until(executor, lambda: False, 0.3)
        writer.close()
    finally:
        rclpy.shutdown(context=context)
    imu = read_sensor_bag(tmp_path / 'bag').imu
    assert len(imu) == 100 and 5_000 * 10**9 < imu.stamp_ns[0] < 5_010 * 10**9
    assert set(np.diff(imu.stamp_ns)) == {5_000_000}
    assert wall > 1.0                             # 0.5 s of simulated time took 1 s of wall time


# --- processes and signals ----------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_both_cleanly_and_the_bag_is_complete(tmp_path, sig):
    env = ros_env(43 if sig == signal.SIGINT else 44)
    logs = {name: tmp_path / f'{name}.log' for name in ('rec', 'sim')}
    with open(logs['rec'], 'w') as rec_log, open(logs['sim'], 'w') as sim_log:
        rec = subprocess.Popen([BIN / 'ankle_record', tmp_path / 'bag'], env=env,
                               stdout=rec_log, stderr=subprocess.STDOUT)
        sim = None
        try:
            wait_for_text(logs['rec'], 'recording', rec)
            sim = subprocess.Popen([BIN / 'sim_node', '--ros-args', '-p', 'rate_hz:=500.0', '-p',
                                    'wait_for_subscribers:=1'], env=env,
                                   stdout=sim_log, stderr=subprocess.STDOUT)
            wait_for_text(logs['sim'], 'publishing', sim)
            time.sleep(1.0)
            assert (tmp_path / 'bag.partial').is_dir() and not (tmp_path / 'bag').exists()
            sim.send_signal(sig)
            assert sim.wait(timeout=10) == 0
            rec.send_signal(sig)
            assert rec.wait(timeout=10) == 0
        finally:
            for proc in (sim, rec):
                if proc is not None and proc.poll() is None:
                    proc.kill()
    assert 'Traceback' not in logs['sim'].read_text() + logs['rec'].read_text()
    assert 'published' in logs['sim'].read_text() and 'wrote' in logs['rec'].read_text()
    assert not (tmp_path / 'bag.partial').exists()
    imu = read_sensor_bag(tmp_path / 'bag').imu
    assert len(imu) > 100
    # header stamps are the node clock when the sample is published: the recorder's receipt
    # time (its log time) follows within milliseconds (a start-up bug once put the stamps
    # 140 ms before the publishing)
    lag_ms = np.median(imu.log_ns - imu.stamp_ns) / 1e6
    assert 0.0 <= lag_ms < 20.0, lag_ms


@pytest.mark.ros
def test_a_dead_simulating_process_ends_sim_node_with_one_line(tmp_path, ros_domain_id):
    """sim_node's simulation runs in a child process (ankle_sim.sim_process): if it dies, the
    node says so in one line and exits 1, no traceback."""
    log = tmp_path / 'sim.log'
    with open(log, 'w') as sim_log:
        sim = subprocess.Popen([BIN / 'sim_node', '--ros-args', '-p', 'rate_hz:=200.0'],
                               env=ros_env(ros_domain_id), stdout=sim_log, stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, 'publishing', sim)
            children = child_pids(sim.pid)
            assert len(children) == 1, children
            os.kill(children[0], signal.SIGKILL)
            assert sim.wait(timeout=20) == 1
        finally:
            if sim.poll() is None:
                sim.kill()
    errors = [line for line in log.read_text().splitlines() if line.startswith('sim_node:')]
    assert errors == ['sim_node: the simulating process ended unexpectedly (exit code -9)'], \
        log.read_text()
    assert 'Traceback' not in log.read_text()


@pytest.mark.ros
def test_killed_recorder_leaves_a_partial_bag_readable_up_to_the_break(tmp_path):
    from ankle_estimator.io.bags import BagError, BagWarning
    env = ros_env(48)
    log = tmp_path / 'rec.log'
    with open(log, 'w') as rec_log:
        rec = subprocess.Popen([BIN / 'ankle_record', tmp_path / 'bag'], env=env, stdout=rec_log,
                               stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, 'recording', rec)
            subprocess.run([BIN / 'sim_node', '--ros-args', '-p', 'rate_hz:=1000.0', '-p',
                            'duration_s:=2.0', '-p', 'wait_for_subscribers:=1'], env=env,
                           capture_output=True, timeout=60, check=True)
        finally:
            rec.kill()
            rec.wait()
    assert not (tmp_path / 'bag').exists()
    with pytest.raises(BagError, match='unfinished recording'):
        read_sensor_bag(tmp_path / 'bag.partial')
    with pytest.warns(BagWarning, match='truncated'):
        data = read_sensor_bag(tmp_path / 'bag.partial' / 'bag' / 'bag.mcap')
    assert data.truncated and 500 < len(data.imu) < 2000


@pytest.mark.ros
def test_recorder_stops_after_duration_and_refuses_an_existing_bag(tmp_path):
    """Nothing publishes: the (empty) bag is complete, a warning says it recorded nothing and
    the exit code is 1."""
    cmd = [BIN / 'ankle_record', tmp_path / 'bag', '--duration', '1']
    start = time.monotonic()
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, env=ros_env(45))
    assert out.returncode == 1 and time.monotonic() - start < 15, out.stderr
    warning = [line for line in out.stderr.splitlines() if 'warning' in line]
    assert len(warning) == 1 and 'recorded nothing' in warning[0] and '/imu' in warning[0]
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file() and not (tmp_path / 'bag.partial').exists()
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, env=ros_env(45))
    assert out.returncode == 2 and out.stderr.count('\n') == 1 and 'exists' in out.stderr


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('rate', [200.0, 1000.0])
def test_recorded_30s_run_has_every_sample_of_every_topic(tmp_path, rate):
    env = ros_env(46 if rate == 200.0 else 47)
    params = {'rate_hz': rate, 'duration_s': 30.0, 'task': 'walk', 'speed_kmh': 2.0, 'seed': 1,
              'wait_for_subscribers': 1}
    log = tmp_path / 'rec.log'
    with open(log, 'w') as rec_log:
        rec = subprocess.Popen([BIN / 'ankle_record', tmp_path / 'bag'], env=env, stdout=rec_log,
                               stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, 'recording', rec)
            sim_proc = subprocess.Popen([BIN / 'sim_node', '--ros-args'] + [
                a for k, v in params.items() for a in ('-p', f'{k}:={v}')],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            time.sleep(10.0)
            rec.send_signal(signal.SIGSTOP)      # a recorder descheduled for 0.3 s (mid-run)
            time.sleep(0.3)
            rec.send_signal(signal.SIGCONT)
            sim_out = sim_proc.communicate(timeout=90)[0]
            assert sim_proc.returncode == 0, sim_out
            rec.send_signal(signal.SIGINT)
            assert rec.wait(timeout=20) == 0
        finally:
            if rec.poll() is None:
                rec.kill()
    print(sim_out.strip().splitlines()[-1])
    # best effort on a 2-core machine shared with other test runs: messages may be lost in
    # transport, and at 1 kHz (6 topics, 6000 messages/s into a Python recorder) many are when
    # the machine is busy (measured 72 % kept at a load of 9); what was kept must be exact
    check_bag_equals_simulation(tmp_path / 'bag', params, int(30 * rate),
                                min_fraction=0.99 if rate == 200.0 else 0.5)


@pytest.mark.ros
def test_waiting_for_subscribers_names_the_topics_and_times_out(tmp_path):
    """A recorder with --no-truth never subscribes to the truth topics: sim_node says what it
    waits for and gives up after wait_timeout_s with one line naming them (issue 16, item 7)."""
    env = ros_env(80)
    log = tmp_path / 'rec.log'
    with open(log, 'w') as rec_log:
        rec = subprocess.Popen([BIN / 'ankle_record', tmp_path / 'bag', '--no-truth'], env=env,
                               stdout=rec_log, stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, 'recording', rec)
            start = time.monotonic()
            out = subprocess.run([BIN / 'sim_node', '--ros-args', '-p', 'wait_for_subscribers:=1',
                                  '-p', 'wait_timeout_s:=3.0'], env=env, capture_output=True,
                                 text=True, timeout=60)
            waited = time.monotonic() - start
        finally:
            rec.send_signal(signal.SIGINT)
            rec.wait(timeout=20)
    assert out.returncode == 1, out.stdout + out.stderr
    assert 'waiting for 1 subscriber(s) on each of /imu' in out.stdout + out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith('sim_node:')]
    assert 'Traceback' not in out.stderr and len(errors) == 1, out.stderr
    error = errors[0]
    assert error.startswith('sim_node: no subscriber after 3 s on ')
    assert c.ANKLE_TRUTH in error and c.GRF_TRUTH in error
    assert c.IMU not in error.split(' on ', 1)[1].split(':')[0]     # /imu has its subscriber
    assert waited >= 3.0


def test_wait_timeout_must_not_be_negative():
    with pytest.raises(ValueError, match='wait_timeout_s'):
        read_config({'wait_timeout_s': -1.0})


@pytest.mark.ros
def test_recorder_remaps_the_users_topic_names_to_the_contract(tmp_path):
    """sim_node publishing its IMU as /prosthesis/imu; ankle_record --remap records it as /imu
    (the bag follows the contract, replay and eval read it without options)."""
    env = ros_env(75)
    log = tmp_path / 'rec.log'
    with open(log, 'w') as rec_log:
        rec = subprocess.Popen([BIN / 'ankle_record', tmp_path / 'bag', '--no-truth', '--duration',
                                '6', '-r', '/prosthesis/imu:=/imu'], env=env, stdout=rec_log,
                               stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, 'recording', rec)
            sim = subprocess.run([BIN / 'sim_node', '--ros-args', '-r', 'imu:=/prosthesis/imu',
                                  '-p', 'duration_s:=1.0', '-p', 'publish_truth:=false',
                                  '-p', 'wait_for_subscribers:=1'],
                                 env=env, capture_output=True, text=True, timeout=30)
            assert sim.returncode == 0, sim.stderr
            assert rec.wait(timeout=20) == 0, log.read_text()
        finally:
            if rec.poll() is None:
                rec.kill()
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / 'bag') as reader:
        topics = {conn.topic for conn in reader.connections}
    assert c.IMU in topics and '/prosthesis/imu' not in topics
    assert len(read_sensor_bag(tmp_path / 'bag').imu) == 200

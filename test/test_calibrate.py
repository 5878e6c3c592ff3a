"""ankle_calibrate: a calibration walk to the file the node loads, what it prints, its errors,
and the node logging the calibration it loaded (issue 16, item 3). ROS domain id 81."""
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ankle_estimator.core.calibration import Calibration
from ankle_estimator.io.bags import align_to_imu, read_sensor_bag, write_trial_bag
from ankle_estimator.replay.pipeline import (build_estimator, calibration_from_bag, node_config,
                                             read_input, replay_bagdata)
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial

BIN = Path(sys.executable).parent


@pytest.fixture(scope='module')
def walk(tmp_path_factory):
    """A 30 s calibration walk (with the lab reference) of a subject no model was trained on."""
    trial = simulate_trial(get_subject(1, seed=1000), 'walk', 3.0, 30.0, 200.0, seed=21)
    return write_trial_bag(tmp_path_factory.mktemp('cal') / 'walk', trial), trial


@pytest.fixture(scope='module')
def calibrated(walk, tmp_path_factory):
    out = tmp_path_factory.mktemp('out') / 'user.json'
    run = subprocess.run([str(BIN / 'ankle_calibrate'), str(walk[0]), str(out)],
                         capture_output=True, text=True, timeout=600)
    return run, out


def test_writes_the_calibration_replay_fits_and_prints_it(walk, calibrated):
    run, out = calibrated
    assert run.returncode == 0, run.stderr
    cal = Calibration.load(out)
    assert cal == calibration_from_bag(walk[0], node_config('hybrid'))   # ankle_replay's fit
    assert cal.body_mass_kg == pytest.approx(walk[1].body_mass_kg, abs=2.0)
    text = run.stdout
    assert f'angle offset {math.degrees(cal.theta_offset_rad):+.2f} deg' in text
    assert f'body mass {cal.body_mass_kg:.1f} kg' in text
    assert f'variance scales angle {cal.theta_var_scale:.3g}' in text
    assert f'F_z in dropouts {cal.grf_dropout_var_scale:.3g}' in text
    assert 'fit on the walk' in text and f'calibration:={out}' in text


def test_the_fit_error_is_what_a_replay_with_the_file_measures(walk, calibrated, tmp_path):
    """The printed fit error is the calibrated estimator's own error on the walk: replaying the
    walk with the written file gives the same angle and F_z RMSE (within 20 %; the replay has no
    dropout windows, which touch the F_z and barely the angle)."""
    _, out = calibrated
    cal = Calibration.load(out)
    assert set(cal.fit) == {'theta_rmse_rad', 'theta_offset_se_rad', 'grf_rmse_n',
                            'grf_dropout_rmse_n'}
    assert all(v is not None and v > 0 for v in cal.fit.values())
    config = node_config('hybrid', calibration=str(out))
    result = replay_bagdata(read_input(walk[0]), build_estimator(config), config)
    truth = align_to_imu(read_sensor_bag(walk[0])).values
    theta, grf = truth['theta'][result.imu_index], truth['grf_z_true'][result.imu_index]
    assert len(result.imu_index) == walk[1].n
    theta_rmse = np.sqrt(np.mean((result.series.theta - theta) ** 2))
    grf_rmse = np.sqrt(np.mean((result.series.grf_z - grf) ** 2))
    assert theta_rmse == pytest.approx(cal.fit['theta_rmse_rad'], rel=0.2)
    assert grf_rmse == pytest.approx(cal.fit['grf_rmse_n'], rel=0.2)
    assert cal.fit['grf_dropout_rmse_n'] > cal.fit['grf_rmse_n']


def test_errors_are_one_line_and_nothing_is_overwritten(walk, calibrated, tmp_path):
    _, out = calibrated
    before = out.read_text()
    no_truth = write_trial_bag(tmp_path / 'no_truth', walk[1], truth=False)
    for args, expected in (([str(walk[0]), str(out)], 'exists already'),
                           ([str(no_truth), str(tmp_path / 'a.json')], '/ankle/ground_truth'),
                           ([str(tmp_path / 'nothing'), str(tmp_path / 'b.json')], 'not a bag'),
                           ([str(walk[0]), str(tmp_path / 'no' / 'c.json')], 'does not exist')):
        run = subprocess.run([str(BIN / 'ankle_calibrate'), *args], capture_output=True,
                             text=True, timeout=300)
        assert run.returncode == 1 and run.stderr.count('\n') == 1, run.stderr
        assert run.stderr.startswith('ankle_calibrate: error: ') and expected in run.stderr
    assert out.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['no_truth']     # no partial file


@pytest.mark.ros
def test_node_logs_the_calibration_it_loaded(calibrated):
    _, out = calibrated
    env = dict(os.environ, ROS_DOMAIN_ID='81', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    node = subprocess.Popen([str(BIN / 'hybrid_node'), '--ros-args', '-p', f'calibration:={out}'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, end = [], time.monotonic() + 120
    try:
        for line in node.stdout:
            lines.append(line)
            if 'calibration' in line or time.monotonic() > end:
                break
    finally:
        node.send_signal(signal.SIGINT)
        rest = node.communicate(timeout=30)[0]
    summary = Calibration.load(out).summary()
    assert any(f'calibration {out}: {summary}' in line for line in lines), ''.join(lines) + rest
    assert node.returncode == 0


def test_replay_with_a_walk_prints_the_calibration_it_fitted(walk, calibrated, tmp_path):
    _, out = calibrated
    run = subprocess.run([str(BIN / 'ankle_replay'), str(walk[0]), str(tmp_path / 'est'),
                          '--calibration', str(walk[0]), '--no-progress'],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert f'calibration from {walk[0]}: {Calibration.load(out).summary()}' in run.stderr

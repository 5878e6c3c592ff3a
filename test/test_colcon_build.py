"""The Jazzy route: `colcon build` of the repository installs every executable to lib/ankle_estimator."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_colcon_build_installs_console_scripts(tmp_path):
    colcon = BIN / 'colcon'
    if not colcon.exists():
        pytest.fail(f'colcon not found next to {sys.executable}: run make setup')
    files = subprocess.run(['git', 'ls-files'], cwd=ROOT, check=True, capture_output=True,
                           text=True).stdout.split()
    src = tmp_path / 'ws' / 'src' / 'ankle_estimator'
    for name in files:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    ws = tmp_path / 'ws'
    listed = subprocess.run([str(colcon), 'list'], cwd=ws, capture_output=True, text=True)
    assert 'ankle_estimator' in listed.stdout and '(ros.ament_python)' in listed.stdout, listed.stdout
    build = subprocess.run([str(colcon), 'build'], cwd=ws, capture_output=True, text=True,
                           timeout=300)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    lib = ws / 'install' / 'ankle_estimator' / 'lib' / 'ankle_estimator'
    for script in ('sim_node', 'hybrid_node', 'ankle_record', 'ankle_sim_bag', 'ankle_replay',
                   'ankle_calibrate', 'ankle_eval', 'ankle_train'):
        assert (lib / script).is_file(), f'{script} not installed to lib/ankle_estimator'
    share = ws / 'install' / 'ankle_estimator' / 'share' / 'ankle_estimator'
    for name in ('package.xml', 'config/hybrid_node.yaml', 'config/sim_node.yaml',
                 'launch/estimator.launch.py', 'launch/sim_estimator.launch.py', 'viz/ankle.rviz',
                 'viz/ankle_foxglove.json'):
        assert (share / name).is_file(), f'{name} not installed to share/ankle_estimator'
    env = dict(os.environ, ROS_DOMAIN_ID='3', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    helped = subprocess.run([str(lib / 'sim_node'), '--help'], capture_output=True, text=True,
                            timeout=60, env=env)
    assert helped.returncode == 0, helped.stderr
    assert 'rate_hz' in helped.stdout

"""ankle_eval: test-set generation, trial identity, scoring, tables (Markdown, CSV) and plots."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ankle_estimator.evaluation import evaluate as ev
from ankle_estimator.evaluation.tables import PAPER, build_tables
from ankle_estimator.evaluation.test_set import MANIFEST, EvalSetSpec, generate_test_set

SCRIPT = str(Path(sys.executable).with_name('ankle_eval'))
TINY = EvalSetSpec(subjects=2, duration_s=6.0, walk_speeds_kmh=(1.0, 3.0), calibration_s=8.0,
                   random_dropouts=1)
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def evaluated(tmp_path_factory):
    """The tiny test set generated and evaluated with KF and UKF, cases IV and II, 1 job."""
    root = tmp_path_factory.mktemp('eval')
    args = ev.parse_args(['--generate-test-set', str(root / 'set'), '--estimators', 'kf', 'ukf',
                          '--cases', 'IV', 'II', '--out', str(root / 'out'), '--jobs', '1',
                          '--no-progress'])
    paths = ev.evaluate(args, 'ankle_eval --generate-test-set set', spec=TINY)
    return root, paths


def read_csv(path):
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def test_test_set_has_every_trial_and_a_calibration_walk_per_subject(evaluated):
    root, _ = evaluated
    manifest = json.loads((root / 'set' / MANIFEST).read_text())
    expected = {f's{s:02d}_{t}_t1' for s in range(2)
                for t in ('walk_1.0kmh', 'walk_3.0kmh', 'run_9.0kmh', 'sit_to_stand')}
    expected |= {f'calibration/s{s:02d}_calibration' for s in range(2)}
    assert set(manifest['names']) == expected
    assert all((root / 'set' / name / 'metadata.yaml').is_file() for name in expected)
    assert ev.find_bags([root / 'set']) == sorted(
        (root / 'set' / n for n in expected if not n.startswith('calibration')),
        key=lambda p: p.name)
    assert set(ev.calibration_bags(root / 'set' / 'calibration')) == {0, 1}


def test_test_set_refuses_a_foreign_folder(tmp_path):
    (tmp_path / 'mine.txt').write_text('keep me')
    with pytest.raises(FileExistsError, match='not a test set'):
        generate_test_set(tmp_path, TINY, progress=False)
    assert (tmp_path / 'mine.txt').read_text() == 'keep me'


def test_per_trial_scores_cover_every_bag_estimator_and_case(evaluated):
    root, paths = evaluated
    rows = read_csv(root / 'out' / 'results' / 'per_trial.csv')
    runs = {(r['bag'], r['estimator'], r['case']) for r in rows}
    bags = {p.name for p in ev.find_bags([root / 'set'])}
    for bag in bags:
        cases = ('IV', 'II') if 'walk' in bag else ('IV',)   # other cases: walking bags only
        for est in ('kf', 'ukf'):
            for case in cases:
                assert (bag, est, case) in runs
    assert len(rows) == len(runs) == 2 * (4 * 2 + 4 * 1)
    walk = next(r for r in rows if r['bag'] == 's00_walk_3.0kmh_t1' and r['estimator'] == 'ukf'
                and r['case'] == 'IV')
    assert walk['task'] == 'walk' and float(walk['speed_kmh']) == 3.0 and walk['subject'] == '0'
    assert int(walk['n_estimates']) == int(walk['n_imu']) == 1200
    assert int(walk['n_dropout']) > 0 and 0 < int(walk['n_scored']) < 1200   # warm-up not scored
    for key in ('grf_nrmse', 'ankle_nrmse', 'ankle_nrmse_offset_free', 'grf_r2', 'grf_cov95',
                'grf_nrmse_dropout'):
        assert math.isfinite(float(walk[key])), key
    # offset-free can only be lower; with the force sensor the GRF error is smaller than without
    assert float(walk['ankle_nrmse_offset_free']) <= float(walk['ankle_nrmse'])
    assert float(walk['grf_nrmse_sensor']) < float(walk['grf_nrmse_dropout'])
    sit = next(r for r in rows if r['task'] == 'sit_to_stand')
    assert sit['grf_nrmse_dropout'] == ''                   # no dropouts in sit-to-stand


def test_markdown_csv_and_png_outputs(evaluated):
    root, paths = evaluated
    md = (root / 'out' / 'results.md').read_text()
    assert md.splitlines()[0].startswith('# Results')
    assert '```\nankle_eval --generate-test-set set\n```' in md
    for title in ('Table II', 'Table III', 'per walking speed', 'per input case', 'per subject',
                  'inside force-dropout windows', '95 % interval', 'offset-free'):
        assert title in md, title
    table_ii = md[md.index('### Table II'):md.index('### Table III')]
    header = next(line for line in table_ii.splitlines() if line.startswith('| model'))
    assert header == ('| model | Walking paper | Walking ours | Sitting paper | Sitting ours | '
                      'Running paper | Running ours |')
    kf = next(line for line in table_ii.splitlines() if line.startswith('| KF |'))
    assert kf.split(' | ')[1] == f'{PAPER["grf_nrmse"]["kf"][0]:.1f}'
    speed = read_csv(root / 'out' / 'results' / 'speed_grf_nrmse.csv')
    assert {(r['model'], r['column']) for r in speed} == {
        (m, f'{v:g} km/h') for m in ('KF', 'UKF') for v in (1.0, 3.0)}
    assert all(int(r['n']) == 2 for r in speed)             # two subjects per speed
    cases = read_csv(root / 'out' / 'results' / 'case_grf_nrmse.csv')
    assert {r['column'] for r in cases} == {'II', 'IV'}
    subjects = read_csv(root / 'out' / 'results' / 'subject_grf_nrmse.csv')
    assert {r['column'] for r in subjects} == {'subject 0', 'subject 1'}
    for png in paths['png']:
        assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    assert {p.name for p in paths['png']} == {'results_traces.png', 'results_speed.png',
                                              'results_gait_cycle.png'}
    assert f'![Estimate vs truth over a few strides](img/results_traces.png)' in md


def test_parallel_jobs_give_the_same_scores(evaluated, tmp_path):
    root, _ = evaluated
    bags = [root / 'set' / 's00_walk_1.0kmh_t1', root / 'set' / 's01_sit_to_stand_t1']
    jobs = ev.plan_jobs(bags, ['ukf'], ['IV'], {})
    serial = [s for r in ev.run_jobs(jobs, 1, progress=False) for s in r.scores]
    parallel = [s for r in ev.run_jobs(jobs, 2, progress=False) for s in r.scores]
    assert len(serial) == len(parallel) == 2
    for a, b in zip(serial, parallel):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key  # NaN == NaN


def test_relative_improvement_rows():
    base = dict(bag='b', trial=0, task='walk', subject=0, case='IV')
    scores = [dict(base, speed_kmh=v, estimator=e, grf_nrmse=g, ankle_nrmse=a,
                   ankle_nrmse_offset_free=a / 2)
              for v, e, g, a in ((1.0, 'ukf', 10.0, 8.0), (1.0, 'lstm', 5.0, 6.0),
                                 (1.0, 'hybrid', 4.0, 6.0), (3.0, 'ukf', 10.0, 8.0),
                                 (3.0, 'lstm', 5.0, 4.0), (3.0, 'hybrid', 4.5, 5.0))]
    tables = {t.name: t for _, t in build_tables(scores)}
    grf = tables['improvement_grf_nrmse']
    assert grf.text('LSTM+UKF vs UKF', '1 km/h') == '+60.0 %'
    assert grf.text('LSTM+UKF vs LSTM', '3 km/h') == '+10.0 %'
    assert grf.text('LSTM+UKF vs LSTM', 'up to') == '+20.0 %'
    ankle = tables['improvement_ankle_nrmse']
    assert ankle.text('LSTM+UKF vs LSTM', '3 km/h') == '-25.0 %'   # worse is shown as worse
    assert ankle.text('LSTM+UKF vs UKF', 'up to') == '+37.5 %'


def test_trial_identity_from_sidecar_or_name(tmp_path):
    named = SimpleNamespace(trials=[], path=str(tmp_path / 'subject3_walk_2p5kmh'))
    (tmp_path / 'subject3_walk_2p5kmh').mkdir()
    info = ev.trial_infos(named)[0]
    assert (info['task'], info['speed_kmh'], info['subject']) == ('walk', 2.5, 3)
    bag = tmp_path / 'recording.mcap'
    bag.write_bytes(b'')
    bag.with_suffix('.json').write_text(json.dumps({'task': 'run', 'speed_kmh': 9,
                                                    'subject_id': 7}))
    info = ev.trial_infos(SimpleNamespace(trials=[], path=str(bag)))[0]
    assert (info['task'], info['speed_kmh'], info['subject']) == ('run', 9.0, 7)


def test_heel_strikes_and_gait_phase():
    t = np.arange(0, 4, 0.005)
    grf = np.clip(-np.sin(2 * np.pi * t), 0, None) * 700    # stance in the second half second
    strikes = ev.heel_strikes(grf)
    np.testing.assert_allclose(t[strikes], [0.5, 1.5, 2.5, 3.5], atol=0.02)
    phase = ev.gait_phase(len(t), strikes)
    assert np.isnan(phase[:strikes[0]]).all() and np.isnan(phase[strikes[-1]:]).all()
    assert phase[strikes[0]] == 0 and 0.99 < phase[strikes[1] - 1] < 1


def test_cli_errors_are_one_line(tmp_path):
    missing = subprocess.run([SCRIPT, str(tmp_path / 'nope'), '--no-progress'],
                             capture_output=True, text=True)
    (tmp_path / 'empty').mkdir()
    empty = subprocess.run([SCRIPT, str(tmp_path / 'empty'), '--no-progress'],
                           capture_output=True, text=True)
    for proc, name in ((missing, 'nope'), (empty, 'empty')):
        assert proc.returncode == 1
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('ankle_eval: error: ') and name in lines[0]


def test_remapped_bag_and_recorded_estimates_are_scored(tmp_path):
    """--remap: a bag under the user's topic names scores as the contract bag; --estimators
    recorded scores the estimates a bag holds (here a replay's, beside the input's truth), the
    same as the estimator that made them."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    from ankle_estimator import contract as c
    from ankle_estimator.io.bags import write_trial_bag
    from ankle_estimator.replay.cli import replay
    from ankle_sim.cohort import get_subject
    from ankle_sim.simulate import simulate_trial
    store = get_typestore(Stores.ROS2_JAZZY)
    trial = simulate_trial(get_subject(2), 'walk', 2.0, duration_s=6.0, seed=4)
    bag = write_trial_bag(tmp_path / 's02_walk_2.0kmh_t1', trial)
    replay(bag, tmp_path / 'replayed', estimator='ukf', progress=False)
    names = {c.IMU: '/prosthesis/imu', c.GRF_TRUTH: '/plate/wrench'}
    merged = tmp_path / 'theirs'
    with Writer(merged, version=9) as writer:     # the sensors, truth and estimates in one bag
        for source in (bag, tmp_path / 'replayed'):
            with Reader(source) as reader:
                conns = {x.id: writer.add_connection(names.get(x.topic, x.topic), x.msgtype,
                                                     typestore=store) for x in reader.connections}
                for conn, log_ns, raw in reader.messages():
                    writer.write(conns[conn.id], log_ns, raw)
    runs = [('ukf', 'ukf', 'IV', None), (ev.RECORDED, ev.RECORDED, 'IV', None)]
    plain = ev.score_bag(ev.Job(str(bag), runs[:1]))
    args = ev.parse_args([str(merged), '--remap', '/prosthesis/imu:=/imu',
                          '-r', '/grf/ground_truth:=/plate/wrench'])
    theirs = ev.score_bag(ev.Job(str(merged), runs, remap=args.remap))
    assert not plain.warnings and not theirs.warnings
    by = {s['estimator']: s for s in theirs.scores}
    for key in ('ankle_nrmse', 'grf_nrmse', 'grf_nrmse_dropout', 'grf_cov95', 'n_scored'):
        assert by['ukf'][key] == plain.scores[0][key] or (
            math.isnan(by['ukf'][key]) and math.isnan(plain.scores[0][key]))
        assert by[ev.RECORDED][key] == pytest.approx(by['ukf'][key], rel=1e-9, nan_ok=True), key
    missing = ev.score_bag(ev.Job(str(bag), runs[1:]))
    assert not missing.scores and 'nothing recorded to score' in missing.warnings[0]

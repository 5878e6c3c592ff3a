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
from ankle_estimator.evaluation.tables import build_tables, headline_table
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
    walks = ev.calibration_bags(root / 'set' / 'calibration')
    assert {info['person'] for info, _ in walks} == {'simulated/cohort1000/s0',
                                                     'simulated/cohort1000/s1'}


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
    # with the force sensor the GRF error is smaller than without
    assert float(walk['grf_nrmse_sensor']) < float(walk['grf_nrmse_dropout'])
    sit = next(r for r in rows if r['task'] == 'sit_to_stand')
    assert sit['grf_nrmse_dropout'] == ''                   # no dropouts in sit-to-stand


def test_markdown_csv_and_png_outputs(evaluated):
    root, paths = evaluated
    md = (root / 'out' / 'results.md').read_text()
    assert md.splitlines()[0] == '# Results: the estimators on held-out simulated subjects'
    assert '```\nankle_eval --generate-test-set set\n```' in md
    for title in ('Table II', 'Table III', 'per walking speed', 'per input case', 'per subject',
                  'inside force-dropout windows', '95 % interval', 'offset-free'):
        assert title in md, title
    table_ii = md[md.index('### Table II'):md.index('### Table III')]
    header = next(line for line in table_ii.splitlines() if line.startswith('| model'))
    assert header == ('| model | Walking paper | Walking ours | Sitting paper | Sitting ours | '
                      'Running paper | Running ours |')
    kf = next(line for line in table_ii.splitlines() if line.startswith('| KF |'))
    assert kf.split(' | ')[1::2] == ['10.2', '12.5', '13.8']       # the paper's Table II, KF
    table_iii = md[md.index('### Table III'):md.index('## Per task')]
    ukf = next(line for line in table_iii.splitlines() if line.startswith('| UKF |'))
    assert ukf.split(' | ')[1::2] == ['8.5', '9.6', '10.9']        # the paper's Table III, UKF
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


def test_scores_of_a_known_error():
    """A constant angle offset of 0.1 rad plus white noise of 0.01 rad, on a 0.6 rad range: the
    offset-free figure is the noise's (1.67 %), the raw one both (16.75 %); the F_z error only
    inside the dropout; the 95 % interval of a std equal to the noise's covers about 95 %."""
    rng = np.random.default_rng(3)
    t = np.arange(4000) * 0.005
    theta = 0.3 * np.sin(2 * np.pi * t)
    grf = 700.0 * np.clip(np.sin(2 * np.pi * t), 0.0, None)
    noise = 0.01 * rng.standard_normal(t.size)
    dropout = (t > 10.0) & (t < 12.0)
    est_grf = grf + np.where(dropout, 70.0, 0.0)
    scored = t >= 2.0
    s = ev._score(theta, grf, theta + 0.1 + noise, est_grf, np.full(t.size, 0.01),
                  np.full(t.size, 1.0), scored, dropout)
    assert s['ankle_nrmse_offset_free'] == pytest.approx(100 * 0.01 / 0.6, rel=0.05)
    assert s['ankle_nrmse'] == pytest.approx(100 * math.hypot(0.1, 0.01) / 0.6, rel=0.01)
    assert s['grf_nrmse_sensor'] == 0.0 and s['grf_nrmse_dropout'] == pytest.approx(10.0)
    assert s['ankle_cov95'] < 0.01 and s['grf_cov95'] == pytest.approx(1 - 399 / 3600)
    assert s['n_scored'] == 3600 and s['n_dropout'] == 399


# --- the README's headline table -----------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def _readme_headline() -> list:
    """The rows of the README's headline table (the one after 'Headline figures')."""
    text = (ROOT / 'README.md').read_text()
    block = text[text.index('Headline figures'):].split('\n\n')[1]
    return [line for line in block.splitlines() if line.startswith('|')]


def _published_scores() -> list:
    """docs/results/per_trial.csv, the per-trial scores docs/results.md was made from."""
    numbers = set(ev.METRICS) | {'speed_kmh'}
    return [{k: (float(v) if v != '' else math.nan) if k in numbers else v for k, v in row.items()}
            | {'main': row['main'] == 'True'}
            for row in read_csv(ROOT / 'docs' / 'results' / 'per_trial.csv')]


def test_the_readme_headline_is_the_evaluations_headline_table():
    """`ankle_eval --generate-test-set DIR --out docs/` writes the table (docs/results.md,
    'Headline'); the README's is that table, figure for figure."""
    table = headline_table([s for s in _published_scores() if s['main']], 'IV')
    generated = [line for line in table.markdown().splitlines() if line.startswith('|')]
    assert _readme_headline() == generated
    assert table.markdown() in (ROOT / 'docs' / 'results.md').read_text()


@pytest.mark.slow
def test_the_published_figures_hold_on_a_rerun_of_some_of_their_trials(tmp_path):
    """Reduced size: 4 trials of the published test set (its generator, the same seeds) and the
    calibration walks of their subjects, evaluated again with today's code and models: every
    headline metric of every trial is what docs/results/per_trial.csv says, within 2 %."""
    generate_test_set(tmp_path / 'set', EvalSetSpec(), progress=False)
    names = ('s00_walk_2.0kmh_t1', 's01_walk_5.0kmh_t1', 's02_walk_1.0kmh_t1', 's02_run_9.0kmh_t1')
    args = ev.parse_args([*(str(tmp_path / 'set' / n) for n in names), '--estimators', 'hybrid',
                          'ukf', 'lstm', '--cases', 'IV', '--calibration-dir',
                          str(tmp_path / 'set' / 'calibration'), '--out', str(tmp_path / 'out'),
                          '--no-progress'])
    ev.evaluate(args, 'rerun')
    published = {(s['bag'], s['estimator']): s for s in _published_scores() if s['main']}
    rerun = read_csv(tmp_path / 'out' / 'results' / 'per_trial.csv')
    assert {(r['bag'], r['estimator']) for r in rerun} == {
        (n, e) for n in names for e in ('hybrid', 'hybrid+cal', 'ukf', 'lstm')}
    for row in rerun:
        old = published[(row['bag'], row['estimator'])]
        for metric in ('grf_nrmse_sensor', 'grf_nrmse_dropout', 'ankle_nrmse_offset_free', 'ankle_nrmse'):
            assert float(row[metric]) == pytest.approx(old[metric], rel=0.02, abs=0.02), \
                (row['bag'], row['estimator'], metric)


# --- who a bag records: one rule, calibration walks matched by the person (issue 16, item 4) ----
def _sim_bag(path, subject=0, cohort_seed=0, duration=2.0):
    from ankle_estimator.io.bags import write_trial_bag
    from ankle_sim.cohort import get_subject
    from ankle_sim.simulate import simulate_trial
    trial = simulate_trial(get_subject(subject, seed=cohort_seed), 'walk', 3.0, duration, 100.0, 5)
    return write_trial_bag(path, trial)


def _drop_cohort_seed(bag):
    """The metadata of a bag written before the cohort seed was recorded."""
    import yaml
    from ankle_estimator.io.bags import TRIALS_KEY
    meta = bag / 'metadata.yaml'
    data = yaml.safe_load(meta.read_text())
    custom = data['rosbag2_bagfile_information']['custom_data']
    trials = json.loads(custom[TRIALS_KEY])
    for t in trials:
        del t['cohort_seed']
    custom[TRIALS_KEY] = json.dumps(trials)
    meta.write_text(yaml.safe_dump(data))


def test_identity_is_one_rule_for_eval_and_training(tmp_path):
    from ankle_estimator.io.identity import metadata_trials, trial_identities
    from ankle_estimator.training.bag_trials import trial_from_bag
    paper = _sim_bag(tmp_path / 's00_walk_3.0kmh_t1')
    other = _sim_bag(tmp_path / 'other' / 's00_walk_3.0kmh_t1', cohort_seed=1000)
    info = trial_infos_of(paper)
    assert (info['dataset'], info['subject'], info['person']) == ('simulated', 0,
                                                                   'simulated/cohort0/s0')
    assert trial_infos_of(other)['person'] == 'simulated/cohort1000/s0'
    assert trial_from_bag(paper, 100.0)[1]['subject'] == 'simulated/cohort0/s0'
    assert trial_from_bag(other, 100.0)[1]['subject'] == 'simulated/cohort1000/s0'
    (tmp_path / 's00_walk_3.0kmh_t1.json').write_text(json.dumps({'dataset': 'lab', 'subject': 'P1'}))
    assert trial_infos_of(paper)['person'] == 'lab/P1'
    assert trial_from_bag(paper, 100.0)[1]['subject'] == 'lab/P1'
    _drop_cohort_seed(other)
    assert metadata_trials(other)[0]['subject_id'] == 0
    assert trial_identities(other, metadata_trials(other))[0]['person'] is None


def trial_infos_of(path):
    return ev.trial_infos(ev._MetadataOnly(Path(path)))[0]


def test_calibration_walks_are_matched_by_person_and_a_mismatch_is_refused(evaluated, tmp_path):
    root, _ = evaluated
    walks = ev.calibration_bags(root / 'set' / 'calibration')        # cohort 1000, s0 and s1
    same = root / 'set' / 's00_walk_3.0kmh_t1'
    assert ev.calibration_for(trial_infos_of(same), same, walks).name == 's00_calibration'
    paper = _sim_bag(tmp_path / 's00_walk_3.0kmh_t1')                  # cohort 0, subject 0
    with pytest.raises(ev.EvalError, match='simulated/cohort1000/s0 but .* is simulated/cohort0/s0'):
        ev.calibration_for(trial_infos_of(paper), paper, walks)
    stranger = _sim_bag(tmp_path / 's05_walk_3.0kmh_t1', subject=5)      # no walk of subject 5
    assert ev.calibration_for(trial_infos_of(stranger), stranger, walks) is None
    _drop_cohort_seed(paper)                          # who it is is not recorded: refused too
    with pytest.raises(ev.EvalError, match='identity not recorded'):
        ev.calibration_for(trial_infos_of(paper), paper, walks)
    # the command line: one line, exit code 1, before any replay
    paper = _sim_bag(tmp_path / 'bags' / 's00_walk_3.0kmh_t1')
    out = subprocess.run([SCRIPT, str(paper), '--calibration-dir', str(root / 'set' / 'calibration'),
                          '--estimators', 'hybrid', '--out', str(tmp_path / 'out'),
                          '--no-progress'], capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and out.stderr.count('\n') == 1, out.stderr
    assert 'not the same person' in out.stderr and not (tmp_path / 'out').exists()


def test_the_title_says_held_out_only_for_the_test_set_alone(evaluated, tmp_path):
    """Bags of the training cohort next to the test set are not "held-out subjects" (item 14)."""
    root, _ = evaluated
    paper = _sim_bag(tmp_path / 'paper' / 's00_walk_3.0kmh_t1', duration=4.0)
    args = ev.parse_args([str(paper), '--estimators', 'kf', '--cases', 'IV', '--out',
                          str(tmp_path / 'out'), '--jobs', '1', '--no-progress'])
    md = ev.evaluate(args, 'ankle_eval paper')['md'].read_text()
    assert md.splitlines()[0] == '# Results: the estimators on 1 simulated bag'


def test_the_readme_examples_do_not_write_into_the_tracked_docs():
    readme = (Path(__file__).resolve().parents[1] / 'README.md').read_text()
    commands = [line for line in readme.splitlines() if line.startswith('.venv/bin/')]
    assert any('--generate-test-set' in line for line in commands)
    assert not [line for line in commands if '--out docs' in line]


# --- the plots (issue 16, item 16) --------------------------------------------------------------
def test_identical_estimators_are_drawn_once_and_labelled_so():
    from ankle_estimator.evaluation.plots import group_label, same_groups
    curves = {'kf': np.array([1.0, 2.0, np.nan]), 'ekf': np.array([1.0, 2.0, np.nan]),
              'ukf': np.array([1.0, 2.005, np.nan]), 'lstm': np.array([1.0, 2.5, np.nan]),
              'hybrid': np.array([1.0, 2.0, 3.0])}
    groups = same_groups(list(curves), curves.get, 0.01)
    assert groups == [['kf', 'ekf', 'ukf'], ['lstm'], ['hybrid']]
    assert group_label(groups[0]) == 'KF = EKF = UKF'
    assert same_groups(list(curves), curves.get, 0.001)[0] == ['kf', 'ekf']


def test_an_off_scale_curve_does_not_set_the_dropout_panels_scale():
    from ankle_estimator.evaluation.plots import _scale_top
    assert _scale_top([46.0, 45.0, 7.0, 5.5, 3.0]) == pytest.approx(1.25 * 7.0)
    assert _scale_top([7.0, 5.5, 3.0]) is None                   # nothing stands out
    assert _scale_top([np.nan, 4.0]) is None


def test_the_trace_shows_a_dropout_when_one_exists():
    walk = lambda speed, dropout: {'bag_info': {'speed_kmh': speed},           # noqa: E731
                                   'dropout': np.array([False, dropout])}
    traces = [None, walk(3.0, False), walk(5.0, True), walk(1.0, True)]
    assert ev.pick_trace(traces) is traces[2]                  # the dropout nearest 3 km/h
    assert ev.pick_trace([walk(1.0, False), walk(3.0, False)])['bag_info']['speed_kmh'] == 3.0
    assert ev.pick_trace([None]) is None


def test_every_walking_bag_keeps_a_trace_and_the_evaluated_one_has_its_dropout(evaluated):
    root, _ = evaluated
    jobs = ev.plan_jobs(ev.find_bags([root / 'set']), ['kf'], ['IV'], [])
    assert {Path(j.path).name for j in jobs if j.trace} == {
        f's{s:02d}_{t}_t1' for s in range(2) for t in ('walk_1.0kmh', 'walk_3.0kmh')}
    results = [ev.score_bag(j) for j in jobs if j.trace]
    trace = ev.pick_trace(r.trace for r in results)
    assert trace['dropout'].any() and trace['bag_info']['task'] == 'walk'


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


def test_a_calibration_file_scores_as_the_walk_it_was_fitted_on(evaluated, tmp_path):
    """A run's calibration may be a calibration file as well as a walk (bench/calibration_transfer.py
    compares calibrations that way): the file fitted on a walk scores exactly as the walk; a
    broken file is a one-line warning, the other runs still scored."""
    from ankle_estimator.replay.pipeline import calibration_from_bag, node_config
    root, _ = evaluated
    walk = root / 'set' / 'calibration' / 's00_calibration'
    saved = calibration_from_bag(walk, node_config('hybrid', 'IV')).save(tmp_path / 'cal.json')
    broken = tmp_path / 'broken.json'
    broken.write_text('{"format": "something else"}')
    runs = [(label, 'hybrid', 'IV', str(cal)) for label, cal in
            (('walk', walk), ('file', saved), ('broken', broken))]
    result = ev.score_bag(ev.Job(str(root / 'set' / 's00_walk_3.0kmh_t1'), runs))
    by = {r['estimator']: r for r in result.scores}
    assert set(by) == {'walk', 'file'}
    assert by['file']['ankle_nrmse'] == by['walk']['ankle_nrmse']
    assert by['file']['grf_nrmse_dropout'] == by['walk']['grf_nrmse_dropout'] or \
        math.isnan(by['walk']['grf_nrmse_dropout'])
    [warning] = result.warnings
    assert warning.startswith('broken (case IV) not scored:') and 'not an ankle_estimator calibration' \
        in warning and '\n' not in warning

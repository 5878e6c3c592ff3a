"""Training on and scoring of recorded bags (any bag with ground truth, not only the simulator's
test set): identity from a sidecar or nothing, partial ground truth, a dropout protocol for
recordings without one, the input case from the topics, LOSO training by subject."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ankle_estimator import contract as c
from ankle_estimator.evaluation import evaluate as ev
from ankle_estimator.io.bags import read_sensor_bag, write_trial_bag
from ankle_estimator.training import dataset as ds
from ankle_estimator.training import train
from ankle_estimator.training.bag_trials import trial_from_bag, trials_from_bags
from ankle_estimator.core.lstm.features import FeatureMap

RATE = 200.0


def _trial(subject: int, speed: float, duration: float = 4.0, seed: int = 0, dropouts: int = 0):
    from ankle_sim.cohort import make_cohort
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    person = make_cohort(3, seed=4242)[subject]      # a cohort of its own: no model saw it
    return simulate_trial(person, task='walk', speed_kmh=speed, duration_s=duration,
                          rate_hz=RATE, seed=seed, faults=Faults(random_dropouts=dropouts))


def _strip_metadata(bag: Path) -> None:
    """What ankle_record writes: no trial list in the metadata."""
    meta = bag / 'metadata.yaml'
    data = yaml.safe_load(meta.read_text())
    data['rosbag2_bagfile_information'].pop('custom_data', None)
    meta.write_text(yaml.safe_dump(data))


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """Three subjects x two walks, recorded-style (no trial metadata) with a sidecar each."""
    root = tmp_path_factory.mktemp('recorded')
    for s in range(3):
        for k, speed in enumerate((2.0, 4.0)):
            trial = _trial(s, speed, seed=10 * s + k)
            path = write_trial_bag(root / f'lab_{s}_{k}', trial)
            _strip_metadata(path)
            (root / f'lab_{s}_{k}.json').write_text(json.dumps(
                {'dataset': 'lab', 'subject': f'P{s}', 'task': 'walk', 'speed_kmh': speed,
                 'body_mass_kg': trial.body_mass_kg}))
    return root


def test_a_bag_without_any_identity_scores_as_unknown(tmp_path):
    path = write_trial_bag(tmp_path / 'myrecording', _trial(0, 3.0, duration=3.0))
    _strip_metadata(path)
    info = ev.trial_infos(read_sensor_bag(path))[0]
    assert (info['dataset'], info['task'], info['subject']) == ('unknown', 'unknown', -1)
    args = ev.parse_args([str(path), '--estimators', 'ukf', '--cases', 'III', '--out',
                          str(tmp_path / 'out'), '--jobs', '1', '--no-progress'])
    ev.evaluate(args, 'test')
    text = (tmp_path / 'out' / 'results.md').read_text()
    assert 'Unknown task' in text and '# Results: the estimators on 1 unknown bag\n' in text


def test_sidecar_gives_dataset_and_subject_and_the_per_dataset_table(bags, tmp_path):
    info = ev.trial_infos(read_sensor_bag(bags / 'lab_1_0'))[0]
    assert (info['dataset'], info['subject'], info['speed_kmh']) == ('lab', 'P1', 2.0)
    args = ev.parse_args([str(bags), '--estimators', 'ukf', 'lstm', '--cases', 'auto',
                          '--grf-dropout', '0.5:1', '--out', str(tmp_path / 'out'), '--jobs', '1',
                          '--no-progress'])
    ev.evaluate(args, 'test')
    text = (tmp_path / 'out' / 'results.md').read_text()
    assert '| model | lab, walking |' in text and 'lab P2' in text
    rows = (tmp_path / 'out' / 'results' / 'per_trial.csv').read_text().splitlines()
    header = rows[0].split(',')
    first = dict(zip(header, rows[1].split(',')))
    # 4 s bags are short: only 0.3 s of warm-up; the dropout is the second half of the IMU span
    assert int(first['n_scored']) == pytest.approx(RATE * (4.0 - ev.SHORT_WARMUP_S), abs=2)
    assert int(first['n_dropout']) == pytest.approx(RATE * 2.0, abs=2)
    assert first['case'] == 'IV'        # the bags have EMG, force sensor and knee


def test_without_grf_removes_exactly_the_window(bags):
    bag = read_sensor_bag(bags / 'lab_0_0')
    cut = ev.without_grf(bag, 0.25, 0.5)
    stamps = cut.get(c.GRF).stamp_ns
    span = bag.imu.stamp_ns[[0, -1]]
    lo, hi = span[0] + 0.25 * (span[1] - span[0]), span[0] + 0.5 * (span[1] - span[0])
    assert not np.any((stamps >= lo) & (stamps <= hi))
    assert len(stamps) == len(bag.get(c.GRF)) - np.sum(
        (bag.get(c.GRF).stamp_ns >= lo) & (bag.get(c.GRF).stamp_ns <= hi))
    assert len(bag.get(c.GRF)) > len(stamps)          # the original is untouched


def test_auto_case_is_the_richest_case_of_the_topics():
    assert ev.auto_case({c.IMU, c.GRF, c.KNEE, c.EMG}) == 'IV'
    assert ev.auto_case({c.IMU, c.GRF, c.KNEE}) == 'III'
    assert ev.auto_case({c.IMU, c.GRF, c.EMG}) == 'I'
    assert ev.auto_case({c.IMU, c.KNEE, c.EMG}) == 'II'
    assert ev.auto_case({c.IMU, c.GRF}) == 'imu_grf'
    assert ev.auto_case({c.IMU, c.KNEE}) == ev.auto_case({c.IMU}) == 'imu_only'


def test_samples_without_truth_get_no_training_weight(bags):
    trial, who = trial_from_bag(bags / 'lab_0_0', rate_hz=100.0)
    assert who['subject'] == 'lab/P0' and trial.rate_hz == 100.0
    assert trial.n == pytest.approx(4.0 * 100.0, abs=1)      # decimated from 200 Hz
    trial.theta[50:120] = np.nan                              # reference lost for 0.7 s
    fmap = FeatureMap('IV')
    feat, out = ds.fit_normalization([trial], fmap)
    assert np.all(np.isfinite(out.mean)) and np.all(np.isfinite(out.std))
    fmap.normalization = feat
    data = ds.SequenceData([trial], fmap, out)
    X, Y, W = data.batch(data.segments(10_000))
    assert np.all(np.isfinite(Y))
    assert W[0, 50:120].sum() == 0 and W[0, :50].min() == 1 and W[0, 120:trial.n].min() == 1


def test_loso_training_on_bags_holds_out_each_subject(bags, tmp_path, capsys):
    data = trials_from_bags([bags], rate_hz=100.0)
    assert sorted(set(data.subjects)) == ['lab/P0', 'lab/P1', 'lab/P2']
    rc = train.main([str(a) for a in ('--bags', bags, '--init', 'ankle_estimator/models/lstm_caseIII',
                                      '--epochs', 1, '--minutes', 0.2, '--validation', 'loso',
                                      '--out', tmp_path, '--no-progress')])
    assert rc == 0
    report = json.loads((tmp_path / 'lstm_caseIII_loso.json').read_text())
    assert sorted(report['folds']) == ['lab/P0', 'lab/P1', 'lab/P2']
    assert report['bags']['subjects'] == ['lab/P0', 'lab/P1', 'lab/P2']
    for held, fold in report['folds'].items():
        meta = json.loads(Path(fold['model']).with_suffix('.json').read_text())
        assert held in meta['validation']['mode']
        assert meta['training']['init_model'].endswith('lstm_caseIII.safetensors')
        trained_on = meta['training']['data']['subjects']
        held_number = sorted(set(data.subjects)).index(held)
        assert held_number not in trained_on                 # never trained on the held-out one
        assert 0.0 < fold['metrics']['all']['theta_offset_free'] < 0.5
        assert Path(fold['model']).with_name(Path(fold['model']).stem + '_loss.png').is_file()


def test_training_on_bags_writes_a_model_with_provenance(bags, tmp_path, capsys):
    rc = train.main([str(a) for a in ('--bags', bags, '--case', 'III', '--epochs', 1,
                                      '--minutes', 0.2, '--sim-mix', 0.3, '--out', tmp_path,
                                      '--no-progress')])
    assert rc == 0
    meta = json.loads((tmp_path / 'lstm_caseIII.json').read_text())
    provenance = meta['training']['recorded_bags']
    assert provenance['subjects'] == ['lab/P0', 'lab/P1', 'lab/P2'] and provenance['sim_mix'] == 0.3
    subjects = meta['training']['data']['subjects']
    assert any(s >= train.SIM_SUBJECT_OFFSET for s in subjects)      # simulated trials mixed in
    out = capsys.readouterr().out
    assert 'ankle_replay IN OUT --input-case III --model' in out
    png = tmp_path / 'lstm_caseIII_loss.png'                        # the loss curves beside it
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and f'loss curves {png}' in out


def test_bad_training_options_are_one_line_errors(bags, tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.parse_args(['--sim-mix', '0.5'])
    assert '--sim-mix mixes simulated trials into --bags' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(['--bags', str(bags), '--init', 'ankle_estimator/models/lstm_caseIII',
                          '--case', 'I'])
    assert 'the model is for input case III, not I' in capsys.readouterr().err
    assert train.main(['--bags', str(tmp_path / 'nothing'), '--out', str(tmp_path)]) == 1
    assert 'no such file or directory' in capsys.readouterr().err


def test_known_mass_configures_the_bags_mass_on_the_estimators(bags, tmp_path):
    """--known-mass: as a device configured with the user's mass (no online estimate)."""
    jobs = ev.plan_jobs([bags / 'lab_2_0'], ['hybrid'], ['IV'], {}, known_mass=True)
    assert jobs[0].known_mass
    mass = ev.trial_infos(read_sensor_bag(bags / 'lab_2_0'))[0]['body_mass_kg']
    est, config = ev._estimator('hybrid', 'IV', None, None, mass)
    assert config.body_mass_kg == mass and est.body_mass_source == 'config'
    _, default = ev._estimator('hybrid', 'IV', None)
    assert default.body_mass_kg == 0.0              # 0 = estimated online


def test_a_topic_without_messages_is_not_in_the_bag(tmp_path):
    """A trial without EMG (an import from a lab without it) has no empty /emg connection."""
    trial = _trial(0, 3.0, duration=1.0)
    trial.emg_published[:] = False
    path = write_trial_bag(tmp_path / 'no_emg', trial)
    topics = [t['topic_metadata']['name'] for t in yaml.safe_load(
        (path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']['topics_with_message_count']]
    assert c.EMG not in topics and c.IMU in topics and c.GRF in topics


def test_sensor_noise_is_the_simulators_reproducible_and_leaves_the_truth(bags):
    bag = read_sensor_bag(bags / 'lab_0_1', truth=True)
    a, b = ev.with_sensor_noise(bag, 1), ev.with_sensor_noise(bag, 1)
    other = ev.with_sensor_noise(bag, 2)
    gyro = a.imu['gyro_y'] - bag.imu['gyro_y']
    assert np.array_equal(a.imu['gyro_y'], b.imu['gyro_y'])
    assert not np.array_equal(a.imu['gyro_y'], other.imu['gyro_y'])
    from ankle_sim.sensors import SensorNoise
    assert np.std(gyro) == pytest.approx(SensorNoise().gyro_std, rel=0.1)
    force = a.get(c.GRF)['force_z'] - bag.get(c.GRF)['force_z']
    assert np.std(force) == pytest.approx(SensorNoise().force_std, rel=0.1)
    for topic in (c.ANKLE_TRUTH, c.GRF_TRUTH):
        for name, v in bag.get(topic).values.items():
            assert np.array_equal(a.get(topic).values[name], v)

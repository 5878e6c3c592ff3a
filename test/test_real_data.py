"""The published real-data figures (docs/real_data.md, README) on the development set of real
recordings, at the protocol of bench/real_data.py with the shipped models: skipped with the reason
when ../shared/real-gait is absent (a user's clone). Bounds about 1.3x what was measured."""
import csv
from pathlib import Path

import numpy as np
import pytest

from ankle_estimator.evaluation import evaluate as ev
from ankle_estimator.labdata.cli import main as ankle_import

REAL = Path(__file__).resolve().parents[1].parent / 'shared' / 'real-gait'


@pytest.fixture(scope='module')
def scores(tmp_path_factory):
    if not REAL.is_dir():
        pytest.skip(f'the development set {REAL} is absent (a clone without ../shared/real-gait)')
    root = tmp_path_factory.mktemp('real')
    assert ankle_import([str(REAL / 'schreiber2019'), str(REAL / 'hamner2013'), '--out',
                         str(root / 'bags')]) == 0
    args = ev.parse_args([str(root / 'bags'), '--estimators', 'ukf', 'lstm', 'hybrid', '--cases',
                          'auto', '--grf-dropout', '0.5:1', '--sensor-noise', '1', '--out',
                          str(root / 'eval'), '--no-progress'])
    ev.evaluate(args, 'test')
    with open(root / 'eval' / 'results' / 'per_trial.csv') as f:
        return list(csv.DictReader(f))


def _mean(scores, dataset, estimator, metric):
    v = [float(s[metric]) for s in scores if s['dataset'] == dataset and s['estimator'] == estimator
         and s[metric] not in ('', 'nan')]
    assert v, (dataset, estimator, metric)
    return float(np.mean(v))


def _per_trial(scores, dataset, metric):
    by = {}
    for s in scores:
        if s['dataset'] == dataset:
            by.setdefault(s['bag'], {})[s['estimator']] = float(s[metric])
    return by


# (dataset, estimator, metric): measured mean [%] (bench/real_data.py, table (a), 2026-12-18)
MEASURED = {
    ('schreiber2019', 'hybrid', 'ankle_nrmse_offset_free'): 1.78,   # 1.89 before Q of e followed the check
    ('schreiber2019', 'ukf', 'ankle_nrmse_offset_free'): 2.97,
    ('schreiber2019', 'hybrid', 'grf_nrmse_dropout'): 6.00,         # 7.30 before the body mass converged from one stance
    ('hamner2013', 'hybrid', 'ankle_nrmse_offset_free'): 2.48,      # 2.68 before
    ('hamner2013', 'ukf', 'ankle_nrmse_offset_free'): 3.07,
    ('hamner2013', 'hybrid', 'grf_nrmse_dropout'): 3.09,            # 6.16 before the stride memory, 3.57 before the body mass
}


@pytest.mark.slow
@pytest.mark.parametrize('key', sorted(MEASURED))
def test_real_data_figures_hold(scores, key):
    assert _mean(scores, *key) <= 1.3 * MEASURED[key]


@pytest.mark.slow
def test_on_real_walking_the_hybrid_angle_beats_the_ukf_and_its_dropout_force_the_filters(scores):
    assert _mean(scores, 'schreiber2019', 'hybrid', 'ankle_nrmse_offset_free') < \
        _mean(scores, 'schreiber2019', 'ukf', 'ankle_nrmse_offset_free')
    trials = _per_trial(scores, 'schreiber2019', 'ankle_nrmse_offset_free')
    better = sum(t['hybrid'] <= t['ukf'] for t in trials.values())
    assert better >= 10, f'hybrid angle <= UKF on only {better} of {len(trials)} walking trials'
    for dataset in ('schreiber2019', 'hamner2013'):
        drop = _per_trial(scores, dataset, 'grf_nrmse_dropout')
        assert all(t['hybrid'] < t['ukf'] for t in drop.values())


@pytest.mark.slow
def test_on_real_running_the_hybrids_dropout_force_beats_the_lstm_on_every_run(scores):
    """Issue 13: inside dropouts the hybrid's F_z at most the LSTM's, here on every run (with the
    stride memory, docs/hybrid.md: by 1.4 to 4.2 times at this protocol, 2026-12-18)."""
    drop = _per_trial(scores, 'hamner2013', 'grf_nrmse_dropout')
    worse = sorted(bag for bag, t in drop.items() if not t['hybrid'] < t['lstm'])
    assert len(drop) == 16 and not worse, worse

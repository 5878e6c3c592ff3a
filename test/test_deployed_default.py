"""Accuracy of the deployed default, the estimator hybrid_node and ankle_replay build when given
no options: make_estimator('hybrid'), native backend, the shipped models (the case IV LSTM for
the angle, the end-to-end model for F_z in dropouts), new user and calibrated, on subjects of
the suite's own cohort (conftest.SUITE_COHORT_SEED: no model was trained, tuned or published on
them; measured with the models fine-tuned for issue 13's push-off peak, 2026-12-18), with the protocol of the published test set (docs/results.md): 15 s walks and runs at
200 Hz with two random 1 s force-sensor dropouts, a 40 s calibration walk at 3 km/h. Each test
checks a published claim; bounds are ~1.3x the measured values (in comments)."""
import numpy as np
import pytest

from ankle_estimator.core import metrics
from ankle_estimator.core.calibration import calibrate
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.core.lstm.io import default_model_path
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial
from conftest import SUITE_COHORT_SEED

SUBJECTS = (0, 1, 2)
TRIALS = (('walk', 2.0), ('walk', 4.0), ('walk', 6.0), ('run', 9.0))
WARMUP_S = 2.0            # not scored, as in ankle_eval


def _trial(subject, task, speed, seed, duration=15.0, dropouts=2):
    faults = Faults(random_dropouts=dropouts, dropout_s=1.0) if dropouts else None
    return simulate_trial(get_subject(subject, seed=SUITE_COHORT_SEED), task, speed, duration,
                          200.0, seed=seed, faults=faults)


def _scores(estimator, trial) -> dict:
    ms = measurements_from_trial(trial)
    out = [estimator.step(m) for m in ms]
    theta, fz = np.array([e.theta for e in out]), np.array([e.grf_z for e in out])
    sd_theta, sd_fz = (np.sqrt([e.covariance[i, i] for e in out]) for i in (0, 2))
    assert np.isfinite(theta).all() and np.isfinite(fz).all()
    warm, drop = trial.t >= WARMUP_S, ~trial.grf_published
    return {'fz_sensor': metrics.nrmse_pct(trial.grf_z_true, fz, warm & ~drop),
            'fz_dropout': metrics.nrmse_pct(trial.grf_z_true, fz, warm & drop),
            'theta_offset_free': metrics.offset_free_nrmse_pct(trial.theta, theta, warm),
            'theta': metrics.nrmse_pct(trial.theta, theta, warm),
            'fz_cover': metrics.coverage_95(trial.grf_z_true, fz, sd_fz, warm),
            'theta_cover': metrics.coverage_95(trial.theta, theta, sd_theta, warm)}


@pytest.fixture(scope='module')
def scores():
    """{estimator: [(task, scores) per trial]} for the default hybrid (new user, calibrated),
    the hybrid with one LSTM for both (the shipped case IV model), the UKF and the LSTM."""
    out = {k: [] for k in ('hybrid', 'calibrated', 'single', 'ukf', 'lstm')}
    seed = 8100
    for subject in SUBJECTS:
        walk = _trial(subject, 'walk', 3.0, seed, duration=40.0, dropouts=0)
        cal = calibrate(lambda c: make_estimator('hybrid', calibration=c),
                        measurements_from_trial(walk), walk.theta, walk.grf_z_true, source='sim')
        for task, speed in TRIALS:
            seed += 1
            trial = _trial(subject, task, speed, seed)
            for name, est in (('hybrid', make_estimator('hybrid')),
                              ('calibrated', make_estimator('hybrid', calibration=cal)),
                              ('single', make_estimator('hybrid', model_path=str(default_model_path('IV')))),
                              ('ukf', make_estimator('ukf')), ('lstm', make_estimator('lstm'))):
                out[name].append((task, _scores(est, trial)))
    return out


def mean(scores, name, key, tasks=('walk', 'run')):
    return float(np.mean([s[key] for task, s in scores[name] if task in tasks]))


def by_speed(scores, name, key) -> dict:
    """{(task, speed): mean over subjects of ``key``}."""
    groups = {}
    for (task, s), trial in zip(scores[name], TRIALS * len(SUBJECTS)):
        groups.setdefault(trial, []).append(s[key])
    return {trial: float(np.mean(v)) for trial, v in groups.items()}


def test_new_user_accuracy(scores):
    """README headline rows for a new user (F_z over walking and running, the angle over
    walking)."""
    assert mean(scores, 'hybrid', 'fz_sensor') < 0.46                         # measured 0.351
    assert mean(scores, 'hybrid', 'fz_dropout') < 3.3                         # measured 2.443
    assert mean(scores, 'hybrid', 'theta_offset_free', ('walk',)) < 1.45      # measured 1.214
    assert mean(scores, 'hybrid', 'theta', ('walk',)) < 9.0                   # measured 7.157


def test_f_z_intervals_cover_about_95_percent(scores):
    """docs/results.md: the hybrid's F_z interval coverage is near its nominal 95 %."""
    for name in ('hybrid', 'calibrated'):
        assert 0.90 <= mean(scores, name, 'fz_cover') <= 0.98     # measured 0.954, 0.953


def test_the_hybrid_beats_the_ukf_and_the_lstm(scores):
    """Inside dropouts far better than the UKF, better than the LSTM alone; offset-free, a
    better angle than both at every walking speed."""
    assert mean(scores, 'hybrid', 'fz_dropout') < 0.1 * mean(scores, 'ukf', 'fz_dropout')   # 0.069
    assert mean(scores, 'hybrid', 'fz_dropout') < mean(scores, 'lstm', 'fz_dropout')   # 2.44, 2.62
    hybrid, ukf, lstm = (by_speed(scores, name, 'theta_offset_free') for name in ('hybrid', 'ukf', 'lstm'))
    for trial in TRIALS:
        assert hybrid[trial] < ukf[trial] and hybrid[trial] < lstm[trial], trial
        # measured (walk 2, 4, 6 km/h, run): 1.84 / 0.95 / 0.86 / 0.96 against the UKF's
        # 1.94 / 1.54 / 1.33 / 1.60 and the LSTM's 3.23 / 2.11 / 2.10 / 2.72 %


def test_the_end_to_end_f_z_model_is_better_in_running_dropouts(scores):
    """docs/end_to_end.md: the end-to-end model's F_z beats the two-stage LSTM's inside dropouts.
    Running: measured 1.81 against 2.29 % (0.79)."""
    two, one = (by_speed(scores, name, 'fz_dropout')[('run', 9.0)] for name in ('hybrid', 'single'))
    assert two < 0.95 * one


@pytest.mark.xfail(strict=True, reason='measured on these walks: 2.65 % with the end-to-end F_z '
                   'model against 2.30 % with one LSTM (2 km/h: 3.56 against 2.28 %); the '
                   'published advantage does not carry to these subjects walking')
def test_the_end_to_end_f_z_model_is_better_in_walking_dropouts(scores):
    two, one = (mean(scores, name, 'fz_dropout', ('walk',)) for name in ('hybrid', 'single'))
    assert two < one


def test_calibration_reduces_the_angle_error_and_its_intervals_cover_95_percent(scores):
    """README: calibrated on a 40 s walk, the angle error falls from a new user's offset to about
    2 %; docs/results.md: the calibrated angle's interval coverage is near 95 %."""
    calibrated, new_user = (mean(scores, name, 'theta', ('walk',)) for name in ('calibrated', 'hybrid'))
    assert calibrated < 0.37 * new_user          # measured 0.26 (1.89 against 7.16 %)
    assert calibrated < 2.5                      # measured 1.89
    assert 0.90 <= mean(scores, 'calibrated', 'theta_cover', ('walk',)) <= 0.98   # measured 0.962
    assert mean(scores, 'calibrated', 'theta_offset_free', ('walk',)) < \
        mean(scores, 'hybrid', 'theta_offset_free', ('walk',)) + 0.05      # 1.09 against 1.21

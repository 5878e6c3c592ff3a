"""Per-user calibration carried to other speeds (docs/real_data.md, "Calibration across speeds"):
on subjects of the suite's cohort (conftest.SUITE_COHORT_SEED), the hybrid calibrated on a short
walk at 3 km/h and scored on walks of the same subject at 2 and 6 km/h, never on the calibration
walk. The offset measured on the LSTM's angle (what ``ankle_calibrate`` does) must beat the
offset measured on the hybrid's output (the calibration before it)."""
import numpy as np
import pytest

from ankle_estimator.core import metrics
from ankle_estimator.core.calibration import calibrate
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial
from conftest import SUITE_COHORT_SEED

SUBJECTS = (0, 1, 2, 3)
CALIBRATION_S = 5.0       # a short calibration walk, as long as the development set's trials
SPEEDS_KMH = (2.0, 6.0)   # the other speeds it is scored at
WARMUP_S = 2.0            # not scored, as in ankle_eval


@pytest.fixture(scope='module')
def errors():
    """{'lstm' | 'output': [raw angle NRMSE % per (subject, speed)]}."""
    out = {'lstm': [], 'output': []}
    seed = 9100
    for subject in SUBJECTS:
        person = get_subject(subject, seed=SUITE_COHORT_SEED)
        walk = simulate_trial(person, 'walk', 3.0, CALIBRATION_S, 200.0, seed=seed)
        ms = measurements_from_trial(walk)
        lstm = make_estimator('lstm')
        lstm_theta = np.array([lstm.step(m).theta for m in ms])
        cals = {kind: calibrate(lambda c: make_estimator('hybrid', calibration=c), ms, walk.theta,
                                walk.grf_z_true, source='sim', lstm_theta=theta)
                for kind, theta in (('lstm', lstm_theta), ('output', None))}
        for speed in SPEEDS_KMH:
            seed += 1
            trial = simulate_trial(person, 'walk', speed, 12.0, 200.0, seed=seed)
            for kind, cal in cals.items():
                est = make_estimator('hybrid', calibration=cal)
                theta = np.array([est.step(m).theta for m in measurements_from_trial(trial)])
                out[kind].append(metrics.nrmse_pct(trial.theta, theta, trial.t >= WARMUP_S))
        seed += 1
    return out


def test_the_offset_measured_on_the_lstm_carries_to_other_speeds(errors):
    lstm, output = np.mean(errors['lstm']), np.mean(errors['output'])
    print(f"raw angle NRMSE at other speeds: offset on the LSTM {lstm:.2f} %, on the output "
          f"{output:.2f} %; per trial {np.round(errors['lstm'], 2)} vs {np.round(errors['output'], 2)}")
    # measured 2.54 vs 2.96 %, below on 5 of 8 (the models before issue 13's push-off peak: 2.27
    # vs 2.64 %, 6 of 8)
    assert lstm < 0.9 * output
    assert sum(a < b for a, b in zip(errors['lstm'], errors['output'])) >= 5     # of 8
    assert lstm < 3.0

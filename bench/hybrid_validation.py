"""How three of the hybrid's defaults were chosen, on *validation* subjects (``make_cohort(seed=2000)``:
neither the training cohort nor the test set of docs/results.md, ``seed=1000``).

1. ``prior``: the uncalibrated hybrid with and without the UKF's weak pull of the angle toward
   the population's equilibrium angle (``theta_prior_density``), and without the LSTM angle
   error state (its error taken as white, inflated to 2 s, as before that state), beside ukf and
   lstm: 6 subjects x 30 s walks at 1-6 km/h, 200 Hz, force dropouts at 10-13 s and 22-25 s;
   NRMSE (%) after 3 s.
2. ``drift``: the calibrated hybrid's residual angle offset away from its calibration walk (40 s at
   3 km/h): 8 subjects x 15 s walks at 1-6 km/h; its RMS is ``calibration_drift_std_rad``;
   the 95 % interval coverage with that value and without it.

3. ``grf_fit``: the F_z scale fit's prior weight ``grf_fit_prior_s`` (docs/hybrid.md, "Noise
   adaptation") on trials too short for the body mass estimate to converge: 8 subjects x walks at
   2, 4, 6 km/h (input case IV) and runs at 9, 13 km/h (III), force sensor removed from a time on
   (``SHORT_TRIALS``: 1.5 s trials from 0.75 s, 4 s from 2 s, 2 s trials with 0.25, 0.35 and
   0.5 s of sensor); F_z NRMSE (%) in the dropout after 0.3 s, per candidate value, with each
   value's worst ratio to the best value of a scenario.

    .venv/bin/python bench/hybrid_validation.py [prior] [drift] [grf_fit] [--backend python|native]
"""
import argparse
import functools

import numpy as np

from ankle_estimator.core.calibration import calibrate
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

SEED = 2000
SPEEDS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def scores(estimator, trial, measurements, warm_s):
    """(angle NRMSE, offset-free NRMSE, F_z NRMSE sensor on, in dropout [%], mean angle error
    [rad], angle 95 % coverage) of ``estimator`` (reset first) on ``trial`` (its
    ``measurements``) after ``warm_s``."""
    estimator.reset()
    out = [estimator.step(m) for m in measurements]
    warm, drop = trial.t > warm_s, ~trial.grf_published
    err = (np.array([e.theta for e in out]) - trial.theta)[warm]
    sd = np.sqrt([e.covariance[0, 0] for e in out])[warm]
    f_err = np.array([e.grf_z for e in out]) - trial.grf_z_true
    r_t, r_f = np.ptp(trial.theta[warm]), np.ptp(trial.grf_z_true[warm])

    def nrmse(e, r):
        return np.sqrt(np.mean(e ** 2)) / r * 100 if e.size else np.nan
    return (nrmse(err, r_t), nrmse(err - err.mean(), r_t), nrmse(f_err[warm & ~drop], r_f),
            nrmse(f_err[warm & drop], r_f), err.mean(), np.mean(np.abs(err) <= 1.96 * sd))


def prior():
    variants = {'ukf': ('ukf', {}), 'lstm': ('lstm', {}),
                'hybrid, no angle prior': ('hybrid', {'theta_prior_density': np.inf}),
                'hybrid, no angle error state': ('hybrid', {'theta_error_std_rad': 1e-4,
                                                            'theta_corr_time_s': 2.0}),
                'hybrid (default)': ('hybrid', {})}
    estimators = {label: make_estimator(name, **over) for label, (name, over) in variants.items()}
    rows = {k: {v: [] for v in SPEEDS} for k in variants}
    for subject in range(6):
        for speed in SPEEDS:
            trial = simulate_trial(get_subject(subject, seed=SEED), 'walk', speed, 30.0, 200.0,
                                   seed=11 + subject, faults=Faults(dropout_windows=[(10, 13), (22, 25)]))
            ms = measurements_from_trial(trial)
            for label, estimator in estimators.items():
                rows[label][speed].append(scores(estimator, trial, ms, 3.0))
    print('| estimator | speed [km/h] | angle | angle offset-free | F_z sensor on | F_z in dropout |')
    print('|---|---|---|---|---|---|')
    for label, by_speed in rows.items():
        for speed, r in by_speed.items():
            m = np.mean(r, axis=0)
            print(f'| {label} | {speed:.0f} | {m[0]:.2f} | {m[1]:.2f} | {m[2]:.2f} | {m[3]:.2f} |')


def drift():
    offsets, coverage = [], {0.0: [], 'default': []}
    for subject in range(8):
        subj = get_subject(subject, seed=SEED)
        walk = simulate_trial(subj, 'walk', 3.0, 40.0, 200.0, seed=100 + subject)
        walk_ms = measurements_from_trial(walk)
        lstm = make_estimator('lstm')        # the offset on the LSTM's angle, as ankle_calibrate
        cal = calibrate(lambda c: make_estimator('hybrid', calibration=c), walk_ms, walk.theta,
                        walk.grf_z_true, lstm_theta=np.array([lstm.step(m).theta for m in walk_ms]))
        calibrated = {key: make_estimator('hybrid', calibration=cal, **over)
                      for key, over in ((0.0, {'calibration_drift_std_rad': 0.0}), ('default', {}))}
        for speed in SPEEDS:
            trial = simulate_trial(subj, 'walk', speed, 15.0, 200.0, seed=200 + subject + int(speed),
                                   faults=Faults(dropout_windows=[(5, 6), (10, 11)]))
            ms = measurements_from_trial(trial)
            for key, estimator in calibrated.items():
                s = scores(estimator, trial, ms, 2.0)
                coverage[key].append(s[5])
            offsets.append(s[4])
    print(f'residual angle offset after calibration, RMS over {len(offsets)} walks: '
          f'{np.sqrt(np.mean(np.square(offsets))):.4f} rad')
    print(f'95 % coverage of the angle: {np.mean(coverage[0.0]):.3f} without the drift term, '
          f'{np.mean(coverage["default"]):.3f} with the default')


#: (trial duration, sensor removed from) [s] of the grf_fit scenarios
SHORT_TRIALS = ((1.5, 0.75), (4.0, 2.0), (2.0, 0.5), (2.0, 0.35), (2.0, 0.25))
GRF_FIT_PRIORS_S = (2.0, 1.0, 0.5, 0.25, 0.1)


def grf_fit():
    rows = {}
    for duration, off in SHORT_TRIALS:
        for task, speeds, case in (('walk', (2.0, 4.0, 6.0), 'IV'), ('run', (9.0, 13.0), 'III')):
            estimators = {p: make_estimator('hybrid', input_case=case, grf_fit_prior_s=p)
                          for p in GRF_FIT_PRIORS_S}
            errors = {p: [] for p in GRF_FIT_PRIORS_S}
            for subject in range(8):
                for speed in speeds:
                    trial = simulate_trial(get_subject(subject, seed=SEED), task, speed, duration,
                                           200.0, seed=50 + subject,
                                           faults=Faults(dropout_windows=[(off, duration + 1.0)]))
                    ms = measurements_from_trial(trial)
                    for p, estimator in estimators.items():
                        errors[p].append(scores(estimator, trial, ms, 0.3)[3])
            rows[f'{task}, {duration:g} s, sensor for {off:g} s'] = {p: np.mean(v) for p, v in errors.items()}
    print('| scenario | ' + ' | '.join(f'grf_fit_prior_s {p:g}' for p in GRF_FIT_PRIORS_S) + ' |')
    print('|---|' + '---|' * len(GRF_FIT_PRIORS_S))
    for label, by_prior in rows.items():
        print(f'| {label} | ' + ' | '.join(f'{by_prior[p]:.2f}' for p in GRF_FIT_PRIORS_S) + ' |')
    worst = {p: max(r[p] / min(r.values()) for r in rows.values()) for p in GRF_FIT_PRIORS_S}
    mean = {p: np.mean([r[p] for r in rows.values()]) for p in GRF_FIT_PRIORS_S}
    print('| mean | ' + ' | '.join(f'{mean[p]:.2f}' for p in GRF_FIT_PRIORS_S) + ' |')
    print('| worst ratio to the best | ' + ' | '.join(f'{worst[p]:.3f}' for p in GRF_FIT_PRIORS_S) + ' |')


def main():
    global make_estimator
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('parts', nargs='*', metavar='{prior,drift,grf_fit}', help='default: all')
    parser.add_argument('--backend', default='native', choices=['native', 'python'])
    args = parser.parse_args()
    parts = {'prior': prior, 'drift': drift, 'grf_fit': grf_fit}
    if set(args.parts) - set(parts):
        parser.error(f'unknown part(s) {sorted(set(args.parts) - set(parts))}; choose {", ".join(parts)}')
    make_estimator = functools.partial(make_estimator, backend=args.backend)
    for part in args.parts or list(parts):
        parts[part]()


if __name__ == '__main__':
    main()

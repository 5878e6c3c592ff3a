"""Cross-subject comparison of ukf, lstm and hybrid (docs/hybrid.md's table), side by side in one run.

Three subjects of make_cohort(seed=1000) (never seen in training), 40 s walks at 1, 3 and 5 km/h
and 200 Hz with force dropouts at 10-13 s and 25-28 s, input case IV, body mass estimated
online. Prints NRMSE in % of the true range after a 3 s warm-up, the 95 % interval coverage
and the mean compute time per step.

    .venv/bin/python bench/hybrid_compare.py [--estimators ukf lstm hybrid] [--case IV]
"""
import argparse
import time

import numpy as np

from ankle_estimator.core import metrics
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--estimators', nargs='+', default=['ukf', 'lstm', 'hybrid'])
    parser.add_argument('--case', default='IV')
    args = parser.parse_args()
    results = {}
    for subject in (0, 1, 2):
        for speed in (1.0, 3.0, 5.0):
            trial = simulate_trial(get_subject(subject, seed=1000), 'walk', speed, 40.0, 200.0,
                                   seed=7 + subject, faults=Faults(dropout_windows=[(10, 13), (25, 28)]))
            ms = measurements_from_trial(trial)
            warm, drop = trial.t > 3.0, ~trial.grf_published
            for name in args.estimators:
                est = make_estimator(name, input_case=args.case)
                start = time.perf_counter()
                out = [est.step(m) for m in ms]
                us = (time.perf_counter() - start) / len(ms) * 1e6
                th = np.array([e.theta for e in out])
                f = np.array([e.grf_z for e in out])
                sd = np.sqrt(np.array([np.diag(e.covariance) for e in out]))
                results.setdefault((name, speed), []).append([
                    metrics.offset_free_nrmse_pct(trial.theta, th, warm), metrics.nrmse_pct(trial.theta, th, warm),
                    metrics.nrmse_pct(trial.grf_z_true, f, warm & ~drop),
                    metrics.nrmse_pct(trial.grf_z_true, f, warm & drop),
                    metrics.coverage_95(trial.theta, th, sd[:, 0], warm),
                    metrics.coverage_95(trial.grf_z_true, f, sd[:, 2], warm), us])
    print('| estimator | km/h | θ offset-free % | θ raw % | F_z sensor on % | F_z in dropout % '
          '| cover θ | cover F_z | µs/step |')
    print('|---|---|---|---|---|---|---|---|---|')
    for (name, speed), rows in sorted(results.items()):
        a = np.mean(rows, axis=0)
        print(f'| {name} | {speed:g} | {a[0]:.2f} | {a[1]:.2f} | {a[2]:.2f} | {a[3]:.2f} | '
              f'{a[4]:.2f} | {a[5]:.2f} | {a[6]:.0f} |')


if __name__ == '__main__':
    main()

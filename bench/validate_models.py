"""LSTM models side by side on *validation* subjects (``make_cohort(seed=2000)``: neither the
training cohort, seed 0, nor the test set of docs/results.md, seed 1000), alone and inside the
hybrid, with the ukf and the shipped default hybrid (its F_z in dropouts from the end-to-end
model) as references: how the training cohort size of the shipped models was chosen
(docs/lstm.md).

6 subjects x 2 trials x 15 s walks at 1-6 km/h, 200 Hz, force dropouts at 5-6 s and 10-11 s;
NRMSE (%) after 2 s, mean over the walks of a speed: angle offset-free and raw, F_z in dropouts.

    .venv/bin/python bench/validate_models.py MODEL.safetensors [MODEL ...] [--subjects 6]
"""
import argparse

import numpy as np

from hybrid_validation import SEED, SPEEDS, scores

from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial


def walks(n_subjects: int, repeats: int = 2):
    """(speed, trial, measurements) of the validation walks."""
    out = []
    for subject in range(n_subjects):
        for rep in range(repeats):
            for speed in SPEEDS:
                trial = simulate_trial(get_subject(subject, seed=SEED), 'walk', speed, 15.0, 200.0,
                                       seed=300 + subject + int(speed) + 1000 * rep,
                                       faults=Faults(dropout_windows=[(5, 6), (10, 11)]))
                out.append((speed, trial, measurements_from_trial(trial)))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('models', nargs='+', help='LSTM model files (input case IV)')
    parser.add_argument('--subjects', type=int, default=6)
    args = parser.parse_args()
    variants = {'ukf': lambda: make_estimator('ukf'),
                'hybrid (shipped default)': lambda: make_estimator('hybrid')}
    for path in args.models:
        variants[f'lstm {path}'] = lambda p=path: make_estimator('lstm', model_path=p)
        variants[f'hybrid {path}'] = lambda p=path: make_estimator('hybrid', model_path=p)
    data = walks(args.subjects)
    print('| estimator | angle offset-free, km/h 1 / 2 / 3 / 4 / 5 / 6 (mean) | angle raw (mean) '
          '| F_z in dropouts (mean) |')
    print('|---|---|---|---|')
    for label, make in variants.items():
        rows, estimator = {v: [] for v in SPEEDS}, make()
        for speed, trial, ms in data:
            raw, offset_free, _, in_dropout = scores(estimator, trial, ms, 2.0)[:4]
            rows[speed].append((offset_free, raw, in_dropout))
        m = np.array([np.mean(rows[v], axis=0) for v in SPEEDS])      # (speed, metric)
        cells = [' / '.join(f'{x:.2f}' for x in m[:, k]) + f' ({m[:, k].mean():.2f})' for k in range(3)]
        print(f'| {label} | ' + ' | '.join(cells) + ' |', flush=True)


if __name__ == '__main__':
    main()

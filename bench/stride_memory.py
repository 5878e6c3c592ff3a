"""The stride memory (docs/hybrid.md, "Stride memory"), measured: the hybrid's F_z in force-sensor
dropouts with and without it, side by side in one run.

* ``real``: the imported development set (``ankle_import ../shared/real-gait --out DIR`` first;
  bench/hybrid_adaptation.py's protocol: the simulator's sensor noise, the force sensor removed
  for the second half of each bag, the angle scored from 0.3 s), per data set: F_z in the
  dropout and the offset-free angle, the hybrid with and without the memory, beside the LSTM
  and the UKF; the trials on which the memory took part (its weight > 0 in the dropout).
* ``sim``: validation subjects (``make_cohort(seed=2000)``, neither the training cohort nor the
  test set), 4 subjects x 30 s walks at 1, 3, 5 km/h (case IV) and runs at 9, 13 km/h (case
  III), force dropouts at 10-13 s and 22-25 s, scored after 3 s (hybrid_validation.py's protocol).
* ``valset``: the test set's protocol on validation subjects (4 subjects of seed 2000, trial seeds
  from 9000: 15 s walks at 1-6 km/h and runs at 9 km/h, 2 random 1 s force dropouts each),
  replayed per input case as measurements; F_z in the dropouts after 2 s, the mean over the
  trials, and on how many the memory made it worse or better (by more than 0.01 points).

    .venv/bin/python bench/stride_memory.py [real] [sim] [valset] [--real-dir DIR]
"""
import argparse
import collections
import glob
import os
import tempfile
from dataclasses import replace

import numpy as np

from hybrid_adaptation import load_real, score_real
from hybrid_validation import SEED, scores

from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

NO_MEMORY = {'stride_memory': False}


def _memory_weight(trial) -> float:
    """The memory's largest weight in the F_z pseudo-measurement over the trial."""
    est = make_estimator('hybrid', input_case=trial['case'])
    most = 0.0
    for m in trial['ms']:
        est.step(m)
        most = max(most, est.adaptation['grf_memory_weight'])
    return most


def real(folder: str) -> None:
    paths = sorted(p[:-5] for p in glob.glob(os.path.join(folder, '*.json')) if os.path.isdir(p[:-5]))
    if not paths:
        print(f'\n(no imported bags in {folder}: run ankle_import first)')
        return
    rows = collections.defaultdict(list)
    for path in paths:
        trial = load_real(path)
        if trial['theta_mask'].sum() < 100:
            continue
        case = trial['case']
        scored = {label: score_real(make_estimator(name, input_case=case, **over), trial)
                  for label, name, over in (('ukf', 'ukf', {}), ('lstm', 'lstm', {}),
                                            ('hybrid without memory', 'hybrid', NO_MEMORY),
                                            ('hybrid', 'hybrid', {}))}
        rows[trial['dataset']].append((scored, _memory_weight(trial) > 0.0))
    print(f'\n### Real recordings (the imported development set, {folder}): F_z in the dropout (second half), θ offset-free [%]\n')
    print('| data set (trials) | UKF | LSTM | hybrid without memory | hybrid | trials with the memory '
          '| hybrid ≤ without | θ hybrid without / with |')
    print('|---|---|---|---|---|---|---|---|')
    for name, trials in rows.items():
        f = {k: np.nanmean([s[k][1] for s, _ in trials]) for k in trials[0][0]}
        better = sum(s['hybrid'][1] <= s['hybrid without memory'][1] for s, _ in trials)
        used = sum(u for _, u in trials)
        theta = [np.mean([s[k][0] for s, _ in trials]) for k in ('hybrid without memory', 'hybrid')]
        print(f"| {name} ({len(trials)}) | {f['ukf']:.2f} | {f['lstm']:.2f} | {f['hybrid without memory']:.2f} "
              f"| {f['hybrid']:.2f} | {used} | {better} of {len(trials)} | {theta[0]:.2f} / {theta[1]:.2f} |")


def sim() -> None:
    print('\n### Validation subjects (seed 2000): F_z in dropout, θ offset-free [%]\n')
    print('| task, speed | hybrid without memory: F_z | hybrid: F_z | θ without / with |')
    print('|---|---|---|---|')
    for task, speeds, case in (('walk', (1.0, 3.0, 5.0), 'IV'), ('run', (9.0, 13.0), 'III')):
        pair = (make_estimator('hybrid', input_case=case, **NO_MEMORY), make_estimator('hybrid', input_case=case))
        for speed in speeds:
            r = []
            for subject in range(4):
                trial = simulate_trial(get_subject(subject, seed=SEED), task, speed, 30.0, 200.0,
                                       seed=11 + subject, faults=Faults(dropout_windows=[(10, 13), (22, 25)]))
                ms = measurements_from_trial(trial)
                r.append([scores(e, trial, ms, 3.0) for e in pair])
            m = np.mean(r, axis=0)
            print(f'| {task} {speed:g} km/h | {m[0][3]:.2f} | {m[1][3]:.2f} | {m[0][1]:.3f} / {m[1][1]:.3f} |',
                  flush=True)


def valset() -> None:
    from ankle_estimator.evaluation.test_set import EvalSetSpec, generate_test_set
    from ankle_estimator.io.bags import align_to_imu, iter_measurements, read_sensor_bag
    spec = EvalSetSpec(subjects=4, cohort_seed=SEED, trial_seed=9000, sit_to_stand=False)
    with tempfile.TemporaryDirectory() as folder:
        generate_test_set(folder, spec, progress=False)
        trials = []
        for path in sorted(glob.glob(os.path.join(folder, 's0*'))):
            bag = read_sensor_bag(path)
            trials.append((align_to_imu(bag).values['grf_z_true'], list(iter_measurements(bag))))
    print(f'\n### The test set\'s protocol on validation subjects (seed {SEED}, {len(trials)} trials, '
          f'those with a dropout after 2 s): F_z in dropouts after 2 s [%]\n')
    print('| input case | hybrid without memory | hybrid | worse | better |')
    print('|---|---|---|---|---|')
    drop_inputs = {'IV': {}, 'III': {'emg': None}, 'imu_grf': {'emg': None, 'knee': None}}
    for case, removed in drop_inputs.items():
        errors = []
        for true, ms in trials:
            ms = [replace(m, **removed) for m in ms] if removed else ms
            t = np.array([m.stamp for m in ms]) - ms[0].stamp
            scored = t > 2.0
            drop = np.array([m.grf_z is None for m in ms]) & scored
            if not drop.any():          # both dropouts in the first 2 s
                continue
            pair = (make_estimator('hybrid', input_case=case, **NO_MEMORY), make_estimator('hybrid', input_case=case))
            span = np.ptp(true[scored])
            errors.append([np.sqrt(np.mean((np.array([e.step(m).grf_z for m in ms]) - true)[drop] ** 2))
                           / span * 100 for e in pair])
        e = np.array(errors)
        print(f'| {case} ({len(e)}) | {e[:, 0].mean():.3f} | {e[:, 1].mean():.3f} | {int((e[:, 1] > e[:, 0] + 0.01).sum())} '
              f'| {int((e[:, 1] < e[:, 0] - 0.01).sum())} |', flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('parts', nargs='*', metavar='{real,sim,valset}', help='default: all')
    parser.add_argument('--real-dir', default='/tmp/real_import_h2',
                        help='imported bags (ankle_import --out DIR)')
    args = parser.parse_args()
    parts = args.parts or ['real', 'sim', 'valset']
    if 'real' in parts:
        real(args.real_dir)
    if 'sim' in parts:
        sim()
    if 'valset' in parts:
        valset()


if __name__ == '__main__':
    main()

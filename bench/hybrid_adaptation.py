"""The hybrid's noise adaptation (docs/hybrid.md, "Noise adaptation"), measured: the hybrid with
and without it beside the ukf and the lstm.

1. ``sim``: *validation* subjects (``make_cohort(seed=2000)``: neither the training cohort nor the
   test set of docs/results.md, ``seed=1000``), hybrid_validation.py's protocol: 6 subjects x 30 s
   walks at 1-6 km/h, 200 Hz, force dropouts at 10-13 s and 22-25 s, NRMSE (%) after 3 s.
2. ``mismatch``: LSTMs that are wrong for the person, on subjects no model was trained on:
   (a) subjects whose gait varies beyond the simulated cohort's (``exaggerated``: cohort seed
   3000 with ankle range x0.55 or x1.45, push-off and stance timing +-0.04 of the cycle, knee
   range x0.65 or x1.35, EMG gains x0.4 or x2.2, a 5 deg alignment offset); (b) validation
   subjects with the LSTM's angle made wrong (python backend): lagged by 0.15 s, its swing
   around its running mean scaled x1.6, and lagged only from 4 to 8 s of a 14 s walk (the
   weight it loses there must come back).
3. ``real``: imported lab recordings (contract bags with ground truth and their JSON sidecars,
   ``ankle_import``), default ``/tmp/real_import_h2``, with docs/real_data.md's protocol: input
   case IV where the bag has EMG, else III; the simulator's sensor noise on the sensor topics
   (``--sensor-noise``, seed 1; ``none``: the bags as imported); the /grf messages removed in
   the second half of the bag (``--dropout second-half``) or in the middle half of the longest
   span in which /grf is published (``middle-half``). Angle NRMSE offset-free after the first
   0.3 s where the angle truth is valid, F_z NRMSE inside the dropout where the force truth is
   valid; per trial and per data set, with the number of trials on which the hybrid is at most
   the UKF (angle) and at most the LSTM and the UKF (F_z in dropout).

    .venv/bin/python bench/hybrid_adaptation.py [sim] [mismatch] [real] [--real-dir DIR]
        [--sensor-noise SEED|none] [--dropout second-half|middle-half] [--score-from S]
"""
import argparse
import collections
import glob
import json
import os
from dataclasses import replace

import numpy as np

from hybrid_validation import SEED, SPEEDS, scores

from ankle_estimator import contract as c
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

OFF = {'noise_adaptation': False}
LABELS = ('ukf', 'lstm', 'hybrid, no adaptation', 'hybrid')


def estimators(case='IV', backend='native'):
    """The four estimators compared, by label."""
    return {'ukf': make_estimator('ukf', backend=backend),
            'lstm': make_estimator('lstm', input_case=case),
            'hybrid, no adaptation': make_estimator('hybrid', input_case=case, backend=backend, **OFF),
            'hybrid': make_estimator('hybrid', input_case=case, backend=backend)}


def exaggerated(index: int):
    """Subject ``index`` of cohort 3000 with gait variation beyond the simulated cohort's."""
    rng = np.random.default_rng([3000, index, 11])

    def sign():
        return float(rng.choice([-1.0, 1.0]))
    return replace(get_subject(index, seed=3000), ankle_rom_scale=1.0 + 0.45 * sign(),
                   pushoff_shift=0.04 * sign(), stance_offset=0.04 * sign(), knee_scale=1.0 + 0.35 * sign(),
                   emg_gains=tuple(float(g) for g in rng.choice([0.4, 2.2], 4)),
                   ankle_offset_rad=float(np.deg2rad(5.0)) * sign())


class WrongAngle:
    """Makes the LSTM angle of a python-backend hybrid wrong: ``lag`` (by 0.15 s), ``scale`` (its
    swing around its running mean x1.6), ``lag 4-8 s`` (lagged from 4 to 8 s after the first
    sample only)."""

    def __init__(self, hybrid, kind: str):
        self.kind, self.step_lstm = kind, hybrid.lstm.step
        hybrid.lstm.step = self.step
        reset = hybrid.reset
        hybrid.reset = lambda: (reset(), self.reset())
        self.reset()

    def reset(self):
        self.history, self.mean, self.t0 = collections.deque(maxlen=31), None, None

    def step(self, m):
        e = self.step_lstm(m)
        self.t0 = m.stamp if self.t0 is None else self.t0
        self.history.append(e.theta)
        theta = e.theta
        if self.kind == 'scale':
            self.mean = theta if self.mean is None else self.mean + 0.002 * (theta - self.mean)
            theta = self.mean + 1.6 * (theta - self.mean)
        elif self.kind == 'lag' or (self.kind == 'lag 4-8 s' and 4.0 <= m.stamp - self.t0 < 8.0):
            theta = self.history[0]
        return replace(e, theta=theta)


def _cells(rows, k):
    return ' / '.join(f'{np.mean(rows[v], axis=0)[k]:.2f}' for v in rows)


def sim():
    ests = estimators()
    rows = {label: {v: [] for v in SPEEDS} for label in ests}
    for subject in range(6):
        for speed in SPEEDS:
            trial = simulate_trial(get_subject(subject, seed=SEED), 'walk', speed, 30.0, 200.0,
                                   seed=11 + subject, faults=Faults(dropout_windows=[(10, 13), (22, 25)]))
            ms = measurements_from_trial(trial)
            for label, estimator in ests.items():
                rows[label][speed].append(scores(estimator, trial, ms, 3.0))
    print('\n### Validation subjects (seed 2000), 6 x 30 s walks per speed\n')
    print('| estimator | km/h 1 / 2 / 3 / 4 / 5 / 6: θ offset-free | θ raw | F_z in dropout |')
    print('|---|---|---|---|')
    for label, by_speed in rows.items():
        print(f'| {label} | {_cells(by_speed, 1)} | {_cells(by_speed, 0)} | {_cells(by_speed, 3)} |')


def mismatch():
    print('\n### Mismatched LSTMs\n')
    print('| case | estimator | θ offset-free | F_z in dropout | per walk θ offset-free |')
    print('|---|---|---|---|---|')
    ests = estimators()
    rows = {label: [] for label in ests}
    for subject in range(4):
        for speed in (1.5, 3.0, 4.5):
            trial = simulate_trial(exaggerated(subject), 'walk', speed, 20.0, 200.0, seed=50 + subject,
                                   faults=Faults(dropout_windows=[(8, 11), (15, 17)]))
            ms = measurements_from_trial(trial)
            for label, estimator in ests.items():
                rows[label].append(scores(estimator, trial, ms, 2.0))
    _print_rows('exaggerated gait, 4 subjects x 1.5 / 3 / 4.5 km/h x 20 s', rows)
    for kind in ('lag', 'scale', 'lag 4-8 s'):
        ests = {'ukf': make_estimator('ukf')}
        for label, over in (('hybrid, no adaptation', OFF), ('hybrid', {})):
            ests[label] = make_estimator('hybrid', backend='python', **over)
            WrongAngle(ests[label], kind)
        rows = {label: [] for label in ests}
        for subject in range(3):
            for speed in (2.0, 4.5):
                trial = simulate_trial(get_subject(subject, seed=SEED), 'walk', speed, 14.0, 200.0,
                                       seed=70 + subject, faults=Faults(dropout_windows=[(9, 10)]))
                ms = measurements_from_trial(trial)
                for label, estimator in ests.items():
                    rows[label].append(scores(estimator, trial, ms, 2.0))
        _print_rows(f'LSTM angle {kind}, 3 validation subjects x 2 / 4.5 km/h x 14 s', rows)


def _print_rows(case, rows):
    for label, r in rows.items():
        r = np.array(r)
        per = ' '.join(f'{v:.2f}' for v in r[:, 1])
        print(f'| {case} | {label} | {r[:, 1].mean():.2f} | {r[:, 3].mean():.2f} | {per} |', flush=True)


# --- real recordings ----------------------------------------------------------------------------
def _in_spans(t, spans):
    mask = np.zeros(len(t), bool)
    for a, b in spans:
        mask |= (t >= a) & (t <= b)
    return mask


def load_real(path: str, sensor_noise=1, dropout: str = 'second-half', score_from_s: float = 0.3) -> dict:
    """A bag written by ankle_import and its sidecar: measurements with the sensor noise
    (``sensor_noise``: its seed, None for none) and the dropout, the truth, the masks (the angle
    scored from ``score_from_s`` after the first sample)."""
    from ankle_estimator.evaluation.evaluate import with_sensor_noise
    from ankle_estimator.io.bags import align_to_imu, iter_measurements, read_sensor_bag
    with open(path + '.json') as f:
        side = json.load(f)
    bag = read_sensor_bag(path)
    a = align_to_imu(bag)                              # the truth, as imported
    t = (a.stamp_ns - a.stamp_ns[0]) * 1e-9
    valid = side.get('truth_valid_s', {})
    theta_ok = _in_spans(t, valid.get(c.ANKLE_TRUTH, [])) & np.isfinite(a.values['theta'])
    grf_ok = _in_spans(t, valid.get(c.GRF_TRUTH, [])) & np.isfinite(a.values['grf_z_true'])
    if dropout == 'second-half':
        drop = t >= 0.5 * t[-1]
    else:
        spans = side.get('published_s', {}).get(c.GRF, [])
        drop = np.zeros(len(t), bool)
        if spans:
            a0, b0 = max(spans, key=lambda s: s[1] - s[0])
            drop = (t >= a0 + 0.25 * (b0 - a0)) & (t < a0 + 0.75 * (b0 - a0))
    if sensor_noise is not None:
        bag = with_sensor_noise(bag, sensor_noise)
    ms = [replace(m, grf_z=None, grf_x=None, grf_torque_y=None) if d else m
          for m, d in zip(iter_measurements(bag), drop)]
    return {'name': os.path.basename(path), 'dataset': side.get('dataset', '?'), 'ms': ms,
            'case': 'IV' if a.present[c.EMG].any() else 'III', 'theta': a.values['theta'],
            'grf': a.values['grf_z_true'], 'theta_mask': theta_ok & (t > score_from_s), 'drop_mask': drop & grf_ok}


def score_real(estimator, trial) -> tuple:
    """(angle NRMSE offset-free, F_z NRMSE in the dropout) [%]."""
    from ankle_estimator.core import metrics
    estimator.reset()
    out = [estimator.step(m) for m in trial['ms']]
    theta, grf = np.array([e.theta for e in out]), np.array([e.grf_z for e in out])
    return (metrics.offset_free_nrmse_pct(trial['theta'], theta, trial['theta_mask']),
            metrics.nrmse_pct(trial['grf'], grf, trial['drop_mask']) if trial['drop_mask'].any() else np.nan)


def real(folder: str, sensor_noise=1, dropout: str = 'second-half', score_from_s: float = 0.3):
    paths = sorted(p[:-5] for p in glob.glob(os.path.join(folder, '*.json')) if os.path.isdir(p[:-5]))
    if not paths:
        print(f'\n(no imported bags in {folder}: run ankle_import first)')
        return
    by_set = collections.defaultdict(list)
    cache = {}
    for path in paths:
        trial = load_real(path, sensor_noise, dropout, score_from_s)
        if trial['theta_mask'].sum() < 100:          # under 0.5 s of angle left to score
            continue
        if trial['case'] not in cache:
            cache[trial['case']] = estimators(trial['case'])
        by_set[trial['dataset']].append((trial['name'], {label: score_real(e, trial)
                                                          for label, e in cache[trial['case']].items()}))
    noise = 'as imported' if sensor_noise is None else f"the simulator's sensor noise (seed {sensor_noise})"
    print(f'\n### Real recordings ({folder}), {noise}, dropout: {dropout}, angle scored from '
          f'{score_from_s:g} s\n')
    print('| data set (trials) | estimator | θ offset-free | F_z in dropout | θ ≤ UKF '
          '| F_z ≤ LSTM, ≤ UKF |')
    print('|---|---|---|---|---|---|')
    for name, trials in by_set.items():
        for label in LABELS:
            r = np.array([s[label] for _, s in trials])
            theta_ok = sum(s[label][0] <= s['ukf'][0] for _, s in trials)
            grf = [s for _, s in trials if np.isfinite(s[label][1])]
            f_lstm = sum(s[label][1] <= s['lstm'][1] for s in grf)
            f_ukf = sum(s[label][1] <= s['ukf'][1] for s in grf)
            counts = (f'{theta_ok}/{len(trials)} | {f_lstm}/{len(grf)}, {f_ukf}/{len(grf)}'
                      if label.startswith('hybrid') else ' | ')
            print(f'| {name} ({len(trials)}) | {label} | {np.nanmean(r[:, 0]):.2f} | {np.nanmean(r[:, 1]):.2f} '
                  f'| {counts} |')
    print('\nPer trial: θ offset-free ukf / hybrid, no adaptation / hybrid; F_z in dropout lstm / ukf / hybrid\n')
    for name, trials in by_set.items():
        for trial, s in trials:
            off = s['hybrid, no adaptation']
            print(f'    {trial}: θ {s["ukf"][0]:.2f} / {off[0]:.2f} / {s["hybrid"][0]:.2f}; '
                  f'F_z {s["lstm"][1]:.1f} / {s["ukf"][1]:.1f} / {s["hybrid"][1]:.1f}')


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('parts', nargs='*', metavar='{sim,mismatch,real}', help='default: all three')
    parser.add_argument('--real-dir', default='/tmp/real_import_h2', help='folder of imported bags')
    parser.add_argument('--sensor-noise', default='1', help="seed of the sensor noise, or 'none'")
    parser.add_argument('--dropout', default='second-half', choices=['second-half', 'middle-half'])
    parser.add_argument('--score-from', type=float, default=0.3, metavar='S',
                        help='score the angle from S s after the first sample (trials with < 0.5 s '
                             'left are skipped; default 0.3)')
    args = parser.parse_args()
    unknown = set(args.parts) - {'sim', 'mismatch', 'real'}
    if unknown:
        parser.error(f'unknown part(s) {sorted(unknown)}; choose sim, mismatch, real')
    for part in args.parts or ['sim', 'mismatch', 'real']:
        if part == 'real':
            real(args.real_dir, None if args.sensor_noise == 'none' else int(args.sensor_noise), args.dropout,
                 args.score_from)
        else:
            {'sim': sim, 'mismatch': mismatch}[part]()


if __name__ == '__main__':
    main()

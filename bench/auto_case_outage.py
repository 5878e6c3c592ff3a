"""The bag of issue 14: a device with only an IMU and a force sensor, the force sensor out for the
middle half of a 10 s walk; F_z normalized RMSE [%] in the second half, per input case.

    .venv/bin/python bench/auto_case_outage.py [--subjects 3] [--speeds 2 3 4] [--duration 10]

Walks of the evaluation cohort (``make_cohort(seed=1000)``, people no model was trained on),
200 Hz, written as bags (IMU and force sensor only, ground truth aside) and replayed exactly as
``ankle_replay`` does with the default hybrid: input case IV (the default before ``auto``),
``auto`` (the default now: ``case_switch_s`` 30 s), ``auto`` switching down ``--switch-s``
into the outage (``case_switch_s``, default 0.5 s), and the IMU-only and IMU + GRF cases pinned. Also the error with the
force sensor working throughout (``auto``), the issue's "all sensors" reference.
"""
import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from ankle_estimator.core.metrics import nrmse_pct
from ankle_estimator.evaluation.test_set import COHORT_SEED
from ankle_estimator.io.bags import DEFAULT_START_NS, write_trial_bag
from ankle_estimator.replay.pipeline import build_estimator, bag_sensors, node_config, read_input, replay_bagdata
from ankle_sim.cohort import make_cohort
from ankle_sim.simulate import simulate_trial

CASES = ('IV', 'auto', 'auto, switch', 'imu_only', 'imu_grf')


def device_trial(trial, outage):
    """``trial`` as an IMU + force-sensor device publishes it, the force sensor out in ``outage``."""
    off = (trial.t >= outage[0]) & (trial.t < outage[1])
    none = np.zeros(trial.n, bool)
    return dataclasses.replace(trial, grf_published=trial.grf_published & ~off,
                               knee_published=none, emg_published=none)


def second_half_fz(bag_path, trial, case: str, switch_s: float) -> float:
    bag = read_input(bag_path)
    auto = case.startswith('auto')
    config = node_config(input_case=None if auto else case,
                         parameters={'case_switch_s': switch_s} if case != 'auto' and auto
                         else None)
    est = build_estimator(config, sensors=bag_sensors(bag))
    result = replay_bagdata(bag, est, config)
    k = np.round((bag.imu.stamp_ns[result.imu_index] - DEFAULT_START_NS) * 1e-9
                 * trial.rate_hz).astype(int)
    return nrmse_pct(trial.grf_z_true[k], result.series.grf_z, trial.t[k] >= trial.t[-1] / 2)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--subjects', type=int, default=3)
    p.add_argument('--speeds', type=float, nargs='+', default=[2.0, 3.0, 4.0])
    p.add_argument('--duration', type=float, default=10.0,
                   help='walk [s]; the force sensor is out for its middle half')
    p.add_argument('--switch-s', type=float, default=0.5,
                   help="case_switch_s of the 'auto, switch' row [s] (default 0.5)")
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s, subject in enumerate(make_cohort(args.subjects, seed=COHORT_SEED)):
            for v in args.speeds:
                trial = simulate_trial(subject, 'walk', v, duration_s=args.duration,
                                       seed=100 * s + int(v))
                outage = (args.duration / 4, 3 * args.duration / 4)
                row = {}
                for name, t in (('outage', device_trial(trial, outage)),
                                ('working', device_trial(trial, (0, 0)))):
                    path = write_trial_bag(Path(tmp) / f's{s}_{v}_{name}', t, truth=False)
                    for case in (CASES if name == 'outage' else ('auto',)):
                        row[f'{case} {name}'] = second_half_fz(path, t, case, args.switch_s)
                rows.append(row)
                print(f'subject {s}, {v:g} km/h: ' + ', '.join(f'{k} {x:.2f}' for k, x in row.items()),
                      flush=True)
    print('mean F_z NRMSE [%] in the second half over', len(rows), 'walks:')
    for key in rows[0]:
        values = [r[key] for r in rows]
        print(f'  {key:20s} {np.mean(values):6.2f}  (min {np.min(values):.2f}, max {np.max(values):.2f})')


if __name__ == '__main__':
    main()

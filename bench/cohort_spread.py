"""How different the simulated people are compared with real ones (issue 13).

Real: the Schreiber 2019 adults of the development set, one stride each at their self-selected
speed (trial C4), imported by ``ankle_import``; the stride runs between the two heel strikes of
the imported side in the C3D's events (toe-off from the same events). Simulated: subjects of a
held-out cohort seed at the real subjects' speeds, one noise-free stride each. Both through
:mod:`ankle_sim.cohort_stats` (cycle curves, mean levels removed): the between-subject spread
(RMS over the cycle of the across-subject SD) of ankle angle, knee angle [deg] and vertical GRF
[BW], its ratio simulated / real with a bootstrap 90 % CI over the real subjects (only six:
the real spread itself is uncertain), the stance fraction, the unloading (push-off peak to
toe-off, fraction of the stance) and the correlation r of the mean curves. Targets (issue 13):
ratios >= 0.8, stance within 0.02, r >= 0.9.

    .venv/bin/python bench/cohort_spread.py [--real ../shared/real-gait] [--bags /tmp/real]
        [--seed 500] [--per-speed 8] [--trial C4]
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ankle_estimator.io.bags import align_to_imu, read_sensor_bag  # noqa: E402
from ankle_estimator.labdata.c3dfile import read as read_c3d  # noqa: E402
from ankle_sim import cohort_stats as cs  # noqa: E402
from ankle_sim.simulate import G  # noqa: E402


def real_strides(bags: Path, trial: str) -> tuple[list, list]:
    """Stride records and speeds [km/h] of the Schreiber trials ``*_<trial>_*`` in ``bags``."""
    records, speeds = [], []
    for side_file in sorted(bags.glob(f'schreiber2019_*_{trial}_*.json')):
        meta = json.loads(side_file.read_text())
        c3d = next(Path(f) for f in meta['source_files'] if f.endswith('.c3d'))
        side = meta['side'].capitalize()
        events = [e for e in read_c3d(ROOT / c3d if not Path(c3d).is_absolute() else Path(c3d)).events
                  if e.context == side]
        strikes = sorted(e.time for e in events if e.label.startswith('Foot Strike'))
        t0, t1 = strikes[0] - meta['source_start_s'], strikes[1] - meta['source_start_s']
        toe_off = min(e.time for e in events if e.label == 'Foot Off'
                      and strikes[0] < e.time < strikes[1]) - meta['source_start_s']
        a = align_to_imu(read_sensor_bag(side_file.with_suffix('')))
        t = (a.stamp_ns - a.stamp_ns[0]) * 1e-9
        t1 = min(t1, t[-1])    # the bag may end one sample before the second heel strike
        grf = a.values['grf_z_true'] / (meta['body_mass_kg'] * G)
        records.append(cs.stride_record(t, a.values['theta'], a.values['knee'], grf, t0, t1,
                                        toe_off))
        speeds.append(meta['speed_kmh'])
    return records, speeds


def bootstrap_ratio(real, sim_value, signal, n=2000, seed=0):
    """90 % CI of sim / real spread, resampling the real subjects with replacement."""
    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(n):
        pick = rng.integers(0, len(real), len(real))
        if len(set(pick)) < 3:
            continue
        ratios.append(sim_value / cs.spread([real[i] for i in pick], signal))
    return np.percentile(ratios, [5, 95])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--real', default=str(ROOT.parent / 'shared' / 'real-gait'))
    ap.add_argument('--bags', default='/tmp/real', help='imported bags (imported here if absent)')
    ap.add_argument('--seed', type=int, default=500, help='simulated cohort seed (held out)')
    ap.add_argument('--per-speed', type=int, default=8, help='simulated subjects per real speed')
    ap.add_argument('--variation', nargs='+', default=['paper', 'broad'],
                    help='simulated cohort variations to compare (default: paper broad)')
    ap.add_argument('--trial', default='C4', help='Schreiber condition (C4 self-selected)')
    args = ap.parse_args(argv)
    bags = Path(args.bags)
    if not any(bags.glob('schreiber2019_*.json')):
        from ankle_estimator.labdata.cli import main as ankle_import
        if ankle_import([args.real, '--out', str(bags)]) != 0:
            return 1
    real, speeds = real_strides(bags, args.trial)
    print(f'real: {len(real)} Schreiber {args.trial} strides at {", ".join(f"{v:.1f}" for v in speeds)} '
          f'km/h')
    for variation in args.variation:
        sim = cs.simulated_strides(speeds, seed=args.seed, n_per_speed=args.per_speed,
                                   variation=variation)
        print(f'\nsimulated: {len(sim)} subjects of make_cohort(seed={args.seed}, '
              f'variation={variation!r}), one stride each at the real speeds\n')
        table(real, sim)
    return 0


def table(real, sim) -> None:
    rs, ss = cs.summary(real), cs.summary(sim)
    print('| signal | real spread | simulated spread | ratio sim/real (90 % CI) | r of mean curves |')
    print('|---|---|---|---|---|')
    for s, unit in zip(cs.SIGNALS, ('deg', 'deg', 'BW')):
        lo, hi = bootstrap_ratio(real, ss[f'spread_{s}'], s)
        ratio = ss[f'spread_{s}'] / rs[f'spread_{s}']
        print(f'| {s} [{unit}] | {rs[f"spread_{s}"]:.3f} | {ss[f"spread_{s}"]:.3f} | '
              f'{ratio:.2f} ({lo:.2f}-{hi:.2f}) | {cs.mean_curve_r(real, sim, s):.3f} |')
    print(f'| stance fraction (mean ± SD) | {rs["stance_mean"]:.3f} ± {rs["stance_sd"]:.3f} | '
          f'{ss["stance_mean"]:.3f} ± {ss["stance_sd"]:.3f} | '
          f'difference {ss["stance_mean"] - rs["stance_mean"]:+.3f} | |')
    print(f'| unloading: push-off peak to toe-off [fraction of stance] (mean ± SD) | '
          f'{rs["unloading_mean"]:.3f} ± {rs["unloading_sd"]:.3f} | '
          f'{ss["unloading_mean"]:.3f} ± {ss["unloading_sd"]:.3f} | '
          f'difference {ss["unloading_mean"] - rs["unloading_mean"]:+.3f} | |')


if __name__ == '__main__':
    sys.exit(main())

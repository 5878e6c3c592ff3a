"""Does a change of the replay pipeline change any result? This tree's ``ankle_replay`` against
another version's (a source tree, e.g. ``git worktree`` or ``git archive`` of main with its built
``_native`` module) on the same bags: every estimate, covariance, stamp, diagnostics message,
counter, sensor report and input-case switch must be identical (exact float equality).

The bags: a clean 60 s walk with force-sensor dropouts, every message fault of
``test/test_faults.py`` in one bag, a long force-sensor outage (``input_case: auto`` switches
down and back), stamp jitter with NaN fields, a stuck and saturated force sensor, a restarted
clock; each replayed with several estimators, input cases and both ``--match`` rules.

    .venv/bin/python bench/replay_equivalence.py --compare /path/to/main

Prints one line per replay and exits 1 if any differs.
"""
import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: (estimator, input case, match) per replay of every bag
RUNS = [('hybrid', 'auto', 'stamp'), ('hybrid', 'auto', 'log'), ('hybrid', 'IV', 'stamp'),
        ('hybrid', 'imu_grf', 'stamp'), ('ukf', 'imu_only', 'stamp'), ('ekf', 'III', 'log')]


def make_bags(folder: Path) -> dict:
    """name -> bag path."""
    sys.path.insert(0, str(ROOT / 'test'))
    import test_faults as tf
    from ankle_estimator.io.bags import write_trial_bag
    from ankle_sim.cohort import get_subject
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial

    def sim(name, seed, **faults):
        trial = simulate_trial(get_subject(seed % 13), 'walk', 3.0, duration_s=60.0,
                               rate_hz=200.0, seed=seed, faults=Faults(**faults))
        return write_trial_bag(folder / name, trial)

    bags = {'clean_dropouts': sim('clean_dropouts', 5, random_dropouts=2),
            'outage_auto_switch': sim('outage', 6, dropout_windows=[(10.0, 22.0), (40.0, 41.0)]),
            'jitter_nan': sim('jitter_nan', 7, jitter_s=0.002, nan_rate=0.01),
            'stuck_saturated': sim('stuck', 8, stuck=[(20.0, 30.0)], saturate_n=700.0)}
    walk = simulate_trial(get_subject(1), 'walk', 3.0, duration_s=9.0, seed=11)
    msgs = tf.trial_messages(walk)
    for i, (fault, _, _) in enumerate(tf.MESSAGE_FAULTS.values()):
        msgs = tf._at(fault, 40 * i - 400)(msgs)
    bags['every_message_fault'] = tf.write_bag(folder / 'storm', msgs)
    restarted = tf.shift_stamps(tf.trial_messages(walk), 900, -5 * 10**9)
    bags['restarted_clock'] = tf.write_bag(folder / 'restarted', restarted)
    return bags


def _replay_all(bags: dict, out: Path) -> dict:
    """(bag, run) -> everything a replay produces, in this process's ankle_estimator."""
    import contextlib
    import io
    import warnings
    from ankle_estimator.replay.cli import replay
    results = {}
    for name, bag in bags.items():
        for run in RUNS:
            estimator, case, match = run
            target = out / f'{name}_{"_".join(run)}'
            text = io.StringIO()
            with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text), \
                    warnings.catch_warnings():
                warnings.simplefilter('ignore')
                r = replay(bag, target, estimator=estimator, input_case=case, match=match,
                           progress=False)
            s = r.series
            results[name, run] = {
                'series': {k: np.asarray(v) for k, v in vars(s).items()},
                'imu_index': r.imu_index, 'counters': r.counters, 'report': r.report,
                'diagnostics': [(d.index, d.statuses) for d in r.diagnostics],
                'case_log': r.case_log, 'output': text.getvalue()}
    return results


def _child(bags_file: str, out: str, result_file: str) -> None:
    bags = pickle.loads(Path(bags_file).read_bytes())
    Path(result_file).write_bytes(pickle.dumps(_replay_all(bags, Path(out))))


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, True)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return type(a) is type(b) and a == b


def _run_tree(source, bags_file: Path, folder: Path, tag: str) -> dict:
    env = dict(os.environ)
    if source is not None:
        env['PYTHONPATH'] = str(source)
    result = folder / f'result_{tag}.pkl'
    subprocess.run([sys.executable, __file__, '--child', str(bags_file), str(folder / tag),
                    str(result)], check=True, env=env, cwd=folder)
    return pickle.loads(result.read_bytes())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--compare', metavar='SRC',
                   help="the other version's source tree (with its built _native module)")
    p.add_argument('--child', nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        _child(*args.child)
        return 0
    if args.compare is None:
        p.error('--compare SRC is required')
    with tempfile.TemporaryDirectory(prefix='replay_equivalence_') as tmp:
        folder = Path(tmp)
        bags = make_bags(folder)
        bags_file = folder / 'bags.pkl'
        bags_file.write_bytes(pickle.dumps(bags))
        this = _run_tree(None, bags_file, folder, 'this')
        other = _run_tree(Path(args.compare).resolve(), bags_file, folder, 'other')
    differ = 0
    for key in this:
        same = _same(this[key], other[key])
        differ += not same
        n = len(this[key]['imu_index'])
        print(f'{"same" if same else "DIFFERENT"}: {key[0]} {" ".join(key[1])} ({n} estimates, '
              f'{len(this[key]["diagnostics"])} diagnostics)')
    print(f'{len(this) - differ} of {len(this)} replays identical')
    return 1 if differ else 0


if __name__ == '__main__':
    sys.exit(main())

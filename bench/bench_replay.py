"""Replay speed: ``ankle_replay`` on a 5-minute 200 Hz simulated bag, per estimator.

Measures, for each estimator, the wall time of the whole console script (process start, model
loading, reading, estimating, writing the output bag) as a subprocess, best of ``--repeat``
runs, and the speed-up over real time (bag duration / wall time; the target is >= 50x for the
hybrid). Then, in this process, where the time goes: reading the bag, the node's pipeline
(assembler) alone with a do-nothing estimator, the estimator steps, and writing.

    .venv/bin/python bench/bench_replay.py [--estimators ...] [--duration 300] [--repeat 3]
                                           [--out docs/performance.md]

The machine's load matters (2 cores shared): the report states the load average at the start.
"""
import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from report import write_section

from ankle_estimator.io.bags import write_trial_bag
from ankle_estimator.io.estimate_bag import write_estimate_bag
from ankle_estimator.core.factory import ESTIMATORS
from ankle_estimator.interface import Estimate
from ankle_estimator.io.messages import TYPESTORE
from ankle_estimator.replay.pipeline import (ReplayError, build_estimator, node_config, read_input,
                                    replay_bagdata)
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

SCRIPT = str(Path(sys.executable).with_name('ankle_replay'))


class _NoEstimator:
    """Returns a constant estimate: what is left is the node pipeline's own cost."""
    name = 'none'

    def __init__(self):
        self._estimate = Estimate(0.0, 0.0, 0.0, 0.0, 0.0, np.eye(3))

    def reset(self):
        pass

    def step(self, m):
        return self._estimate


def make_bag(folder: Path, duration_s: float) -> Path:
    trial = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=duration_s, rate_hz=200.0,
                           seed=5, faults=Faults(random_dropouts=max(1, int(duration_s // 60))))
    return write_trial_bag(folder / 'walk_3kmh', trial)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def time_script(bag: Path, folder: Path, estimator: str, repeat: int):
    """(wall [s], CPU time [s]) of the console script's fastest run, or (None, error line)."""
    best = None
    for k in range(repeat):
        out = folder / f'out_{estimator}_{k}'
        cpu, start = _children_cpu(), time.perf_counter()
        proc = subprocess.run([SCRIPT, str(bag), str(out), '--estimator', estimator,
                               '--no-progress'], capture_output=True, text=True)
        wall, cpu = time.perf_counter() - start, _children_cpu() - cpu
        shutil.rmtree(out, ignore_errors=True)
        if proc.returncode != 0:
            return None, proc.stderr.strip().splitlines()[-1]
        best = (wall, cpu) if best is None or wall < best[0] else best
    return best, ''


def breakdown(bag: Path, folder: Path, estimator: str) -> dict:
    """Seconds spent per stage, in this process."""
    out = {}
    start = time.perf_counter()
    data = read_input(bag)
    out['read'] = time.perf_counter() - start
    config = node_config(estimator)
    start = time.perf_counter()
    est = build_estimator(config)
    out['load'] = time.perf_counter() - start
    start = time.perf_counter()
    replay_bagdata(data, _NoEstimator(), config)
    out['pipeline'] = time.perf_counter() - start
    start = time.perf_counter()
    result = replay_bagdata(data, est, config)
    out['steps'] = time.perf_counter() - start - out['pipeline']
    start = time.perf_counter()
    write_estimate_bag(folder / f'bd_{estimator}', result.series, result.diagnostics, TYPESTORE,
                       'bench')
    out['write'] = time.perf_counter() - start
    out['samples'] = len(data.imu)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--estimators', nargs='+', default=list(ESTIMATORS), choices=ESTIMATORS)
    p.add_argument('--duration', type=float, default=300.0, help='bag length [s]')
    p.add_argument('--repeat', type=int, default=3)
    p.add_argument('--out', help="also write the report as this Markdown file's '## Replay' section")
    args = p.parse_args(argv)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bag = make_bag(folder, args.duration)
        rows, verdict = [], ''
        for name in args.estimators:
            timed, error = time_script(bag, folder, name, args.repeat)
            if timed is None:
                rows.append(f'| {name} | – | – | – | – | – | – | – | – | {error} |')
                continue
            wall, cpu = timed
            head = f'| {name} | {wall:.2f} | {args.duration / wall:.0f}x | {cpu:.2f} '
            try:
                b = breakdown(bag, folder, name)
            except ReplayError as err:
                rows.append(head + f'| – | – | – | – | – | {err} |')
                continue
            per = 1e6 / b['samples']
            if name == 'hybrid':
                share = b['steps'] / (b['read'] + b['load'] + b['pipeline'] + b['steps']
                                      + b['write'])
                verdict = (f'Target: the hybrid at least 50x faster than real time (wall <= '
                           f'{args.duration / 50:.1f} s): {"met" if wall <= args.duration / 50 else "not met"}'
                           f' ({args.duration / wall:.0f}x; {args.duration / cpu:.0f}x by CPU '
                           f'time). The hybrid\'s own steps are {share:.0%} of its time in the '
                           'breakdown.')
            rows.append(head + f'| {b["read"]:.2f} | {b["load"]:.2f} '
                        f'| {b["pipeline"]:.2f} ({b["pipeline"] * per:.0f} µs) '
                        f'| {b["steps"]:.2f} ({b["steps"] * per:.0f} µs) | {b["write"]:.2f} | |')
            print(rows[-1], flush=True)
    report = '\n'.join([
        '## Replay', '',
        f'`ankle_replay` on a {args.duration:g} s, 200 Hz simulated walk (3 km/h, force '
        f'dropouts; {int(args.duration * 200)} IMU samples, 4 sensor topics), on this machine '
        f'(2 cores, load average {load:.1f} at the start). Wall = the whole console script as '
        f'a subprocess (start, model load, read, estimate, write), best of {args.repeat}; '
        'speed-up = bag duration / wall; CPU = its user + system time (what the wall would be '
        'on an idle core). Breakdown (in one process, seconds; per IMU sample in '
        'brackets): read = io.bags reading and decoding the sensor topics; load = building the '
        'estimator (model files); pipeline = the node\'s per-message processing (sync '
        'assembler, waiting rule, resets) with a do-nothing estimator; steps = the estimator\'s '
        'own steps; write = packing and writing the output bag.', '',
        'Reproduce: `.venv/bin/python bench/bench_replay.py --out docs/performance.md`',
        '',
        '| estimator | wall [s] | speed-up | CPU [s] | read | load | pipeline | steps | write '
        '| note |',
        '|---|---|---|---|---|---|---|---|---|---|', *rows, '', verdict, ''])
    print(report)
    if args.out:
        write_section(Path(args.out), report)
    return 0


if __name__ == '__main__':
    sys.exit(main())

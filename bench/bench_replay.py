"""Replay speed: ``ankle_replay`` on a 5-minute 200 Hz simulated bag, per estimator.

Measures, in one run on one bag:

* for each estimator, the wall time of the whole console script (process start, model loading,
  reading, estimating, writing the output bag) as a subprocess, median of ``--repeat`` runs,
  and the speed-up over real time (bag duration / wall time; target: >= 200x for the hybrid);
* the reference it must beat by 3x or more, also a whole process, median of ``--repeat``: a
  plain rosbags read of the same bag (every sensor message deserialized) and a rosbags write
  of one estimate pair (JointState + WrenchStamped) per IMU sample, without any estimation;
* with ``--compare SRC`` (a source tree of another version, e.g. ``git archive main``
  unpacked, with its built ``_native`` module), that version's ``ankle_replay`` the same way,
  alternating with this one (before/after side by side on a shared machine);
* then, in this process, where the time goes: reading the bag, the node's pipeline (assembler)
  alone with a do-nothing estimator, the estimator steps, and writing.

    .venv/bin/python bench/bench_replay.py [--estimators ...] [--duration 300] [--repeat 3]
                                           [--compare SRC] [--out docs/performance.md]

The machine's load matters (2 cores shared): the report states the load average at the start.
"""
import argparse
import os
import resource
import shutil
import statistics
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
    """Returns a constant estimate: what is left is the node pipeline's own cost. Batched like
    the native estimators (step_many), so that the replay takes the same path as theirs."""
    name = 'none'

    def __init__(self):
        self._estimate = Estimate(0.0, 0.0, 0.0, 0.0, 0.0, np.eye(3))
        self._row = np.concatenate(([0.0] * 5, np.eye(3).ravel()))

    def reset(self):
        pass

    def step(self, m):
        return self._estimate

    def step_many(self, stamps, values, present, emg, out, start=0):
        out[start:] = self._row
        return len(stamps), None


def make_bag(folder: Path, duration_s: float) -> Path:
    trial = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=duration_s, rate_hz=200.0,
                           seed=5, faults=Faults(random_dropouts=max(1, int(duration_s // 60))))
    return write_trial_bag(folder / 'walk_3kmh', trial)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run(command: list, out: Path, env=None):
    """(wall [s], CPU [s]) of one run of ``command`` (which writes bag ``out``), or the last
    line of its error output."""
    cpu, start = _children_cpu(), time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - start, _children_cpu() - cpu
    shutil.rmtree(out, ignore_errors=True)
    if proc.returncode != 0:
        return (proc.stderr.strip().splitlines() or ['failed'])[-1]
    return wall, cpu


def replay_command(bag: Path, out: Path, estimator: str, source=None) -> tuple:
    """(command, environment) of ``ankle_replay`` (of the source tree ``source`` if given)."""
    args = [str(bag), str(out), '--estimator', estimator, '--no-progress']
    if source is None:
        return [SCRIPT] + args, None
    code = 'import sys; from ankle_estimator.replay.cli import main; sys.exit(main(sys.argv[1:]))'
    # -P: the working directory does not go first on sys.path (run from a checkout, it would
    # shadow PYTHONPATH and time this checkout twice)
    return [sys.executable, '-P', '-c', code] + args, dict(os.environ, PYTHONPATH=str(source))


def reference_command(bag: Path, out: Path) -> list:
    return [sys.executable, str(Path(__file__)), '--reference-run', str(bag), str(out)]


def time_runs(commands: dict, repeat: int) -> dict:
    """{name: (median wall [s], median CPU [s]) or an error line} of ``commands`` ({name:
    (command, env, out)}), run ``repeat`` times each, alternating between them."""
    runs = {name: [] for name in commands}
    for _ in range(repeat):
        for name, (command, env, out) in commands.items():
            if not isinstance(runs[name], str):
                result = _run(command, out, env)
                runs[name] = result if isinstance(result, str) else runs[name] + [result]
    return {name: r if isinstance(r, str) else (statistics.median(w for w, _ in r),
                                                statistics.median(c for _, c in r))
            for name, r in runs.items()}


def reference_run(bag: str, out: str) -> int:
    """The plain reference: read (deserialize) every sensor message of ``bag`` with rosbags,
    write one JointState + WrenchStamped per IMU message with rosbags, no estimation."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    from ankle_estimator import contract as c
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    imu = []
    with Reader(bag) as reader:
        conns = [x for x in reader.connections if x.topic in c.SENSOR_TOPICS]
        for conn, log_ns, raw in reader.messages(conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == c.IMU:
                imu.append((log_ns, msg.header))
    with Writer(out, version=9) as writer:
        joint = writer.add_connection(c.ANKLE_ESTIMATE, 'sensor_msgs/msg/JointState',
                                      typestore=store)
        wrench = writer.add_connection(c.GRF_ESTIMATE, 'geometry_msgs/msg/WrenchStamped',
                                       typestore=store)
        one = np.zeros(1)
        zero3 = t['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0)
        for log_ns, header in imu:
            js = t['sensor_msgs/msg/JointState'](header, ['ankle'], one, one, one)
            ws = t['geometry_msgs/msg/WrenchStamped'](header, t['geometry_msgs/msg/Wrench'](
                zero3, zero3))
            writer.write(joint, log_ns, store.serialize_cdr(js, js.__msgtype__))
            writer.write(wrench, log_ns, store.serialize_cdr(ws, ws.__msgtype__))
    return 0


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


def _cell(timed, duration: float) -> str:
    """'wall | speed-up | CPU' cells of a (wall, CPU) result, or dashes and the error."""
    if isinstance(timed, str):
        return '– | – | –'
    wall, cpu = timed
    return f'{wall:.2f} | {duration / wall:.0f}x | {cpu:.2f}'


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--reference-run']:
        return reference_run(*argv[1:3])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--estimators', nargs='+', default=list(ESTIMATORS), choices=ESTIMATORS)
    p.add_argument('--duration', type=float, default=300.0, help='bag length [s]')
    p.add_argument('--repeat', type=int, default=3)
    p.add_argument('--compare', metavar='SRC',
                   help="also time another version's ankle_replay (its source tree) alongside")
    p.add_argument('--out', help="also write the report as this Markdown file's '## Replay' section")
    args = p.parse_args(argv)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bag = make_bag(folder, args.duration)
        commands = {'reference': (reference_command(bag, folder / 'ref'), None, folder / 'ref')}
        for name in args.estimators:
            for source in ([None, args.compare] if args.compare else [None]):
                out = folder / f'out_{name}_{"compare" if source else "this"}'
                commands[name, source] = (*replay_command(bag, out, name, source), out)
        timed = time_runs(commands, args.repeat)
        reference = timed['reference']
        rows, verdict = [], ''
        for name in args.estimators:
            result = timed[name, None]
            ratio = (f'{reference[0] / result[0]:.1f}x' if not isinstance(result, str)
                     and not isinstance(reference, str) else '–')
            before = (f' | {_cell(timed[name, args.compare], args.duration)}' if args.compare
                      else '')
            head = f'| {name} | {_cell(result, args.duration)} | {ratio}{before} '
            if isinstance(result, str):
                rows.append(head + f'| – | – | – | – | – | {result} |')
                continue
            try:
                b = breakdown(bag, folder, name)
            except ReplayError as err:
                rows.append(head + f'| – | – | – | – | – | {err} |')
                continue
            per = 1e6 / b['samples']
            if name == 'hybrid':
                wall = result[0]
                share = b['steps'] / (b['read'] + b['load'] + b['pipeline'] + b['steps']
                                      + b['write'])
                met = wall <= args.duration / 200
                beat = not isinstance(reference, str) and reference[0] >= 3 * wall
                verdict = (f'Targets: the hybrid at least 200x faster than real time (wall <= '
                           f'{args.duration / 200:.2f} s): {"met" if met else "not met"} '
                           f'({args.duration / wall:.0f}x); at least 3x faster than the plain '
                           f'rosbags read + write: {"met" if beat else "not met"} '
                           f'({ratio}). The hybrid\'s own steps are {share:.0%} of its time in '
                           'the breakdown.')
            rows.append(head + f'| {b["read"]:.2f} | {b["load"]:.2f} '
                        f'| {b["pipeline"]:.2f} ({b["pipeline"] * per:.0f} µs) '
                        f'| {b["steps"]:.2f} ({b["steps"] * per:.0f} µs) | {b["write"]:.2f} | |')
            print(rows[-1], flush=True)
    compare_head = ' | before: wall [s] | speed-up | CPU [s]' if args.compare else ''
    compare_rule = '---|---|---|' if args.compare else ''
    report = '\n'.join([
        '## Replay', '',
        f'`ankle_replay` on a {args.duration:g} s, 200 Hz simulated walk (3 km/h, force '
        f'dropouts; {int(args.duration * 200)} IMU samples, 4 sensor topics), on this machine '
        f'(2 cores, load average {load:.1f} at the start). Wall = the whole console script as '
        f'a subprocess (start, model load, read, estimate, write), median of {args.repeat}; '
        'speed-up = bag duration / wall; CPU = its user + system time (what the wall would be '
        'on an idle core). vs reference = the wall of the plain reference (a whole process too, '
        'median of the same runs, alternating with the replays: a rosbags read deserializing '
        'every sensor message, plus a rosbags write of one estimate pair per IMU sample, no '
        f'estimation; {_cell(reference, args.duration)} [s | speed-up | CPU s]) / the '
        'replay\'s wall.' + (' before = the same for the version in '
                              f'`{Path(args.compare).name}`, run alternating with this one.'
                              if args.compare else '') +
        ' Breakdown (in one process, seconds; per IMU sample in '
        'brackets): read = io.bags reading and decoding the sensor topics; load = building the '
        'estimator (model files); pipeline = the node\'s sync rules (assembler, waiting rule, '
        'resets; over the whole bag at once where they reduce to that) with a do-nothing '
        'estimator batched as the native ones; steps = the replay with the estimator minus '
        'that: its steps (the native ones many samples per call, step_many); write = packing '
        'and writing the output bag.', '',
        'Reproduce: `.venv/bin/python bench/bench_replay.py --out docs/performance.md`',
        '',
        '| estimator | wall [s] | speed-up | CPU [s] | vs reference' + compare_head +
        ' | read | load | pipeline | steps | write | note |',
        '|---|---|---|---|---|' + compare_rule + '---|---|---|---|---|---|', *rows, '',
        verdict, ''])
    print(report)
    if args.out:
        write_section(Path(args.out), report)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""hybrid_node's own Python work per IMU sample, without the executor or DDS: its callbacks
called directly with the serialized messages of a 1000 Hz simulated walk (input case IV; each
sample's GRF, knee and EMG messages before its IMU message, so that every sample is estimated
as its IMU message arrives; the publishers have no subscribers).

Reports the thread CPU time per sample of the fastest and the first-quartile 250-sample
window (robust against a busy machine), per source tree, alternating ``--rounds`` times:
this checkout and, with ``--baseline DIR``, the sources in DIR (see bench_node.py).

    /work/isolated .venv/bin/python bench/bench_node_callbacks.py --baseline DIR [--rounds 3]
        [--out docs/performance.md]     (the section "## hybrid_node callbacks per sample")
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SECTION = '## hybrid_node callbacks per sample'
DOMAIN = 209          # outside the test suite's domains; bench_node uses 210 and up
WINDOW = 250          # samples per timed window


def measure(n: int) -> str:
    """Run in the child process: feed ``n`` samples, return 'min q25' [us per sample]."""
    warnings.simplefilter('ignore', DeprecationWarning)
    import rclpy
    from rclpy.parameter import Parameter

    from ankle_estimator import contract as c
    from ankle_estimator.io.messages import trial_rows
    from ankle_estimator.nodes.hybrid_node import HybridNode
    from ankle_sim.sim_node import make_simulator, read_config

    cfg = read_config({'rate_hz': 1000.0, 'duration_s': n / 1000 + 1, 'publish_truth': False})
    per_sample = [[] for _ in range(n)]
    order = {c.GRF: 0, c.KNEE: 1, c.EMG: 2, c.IMU: 3}
    for rows in sorted(trial_rows(make_simulator(cfg).chunk(n), time.time_ns(), truth=False),
                       key=lambda r: order[r.topic]):
        for i, data in zip(rows.sample.tolist(), rows.messages()):
            per_sample[i].append((rows.topic, data))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = HybridNode(context=context, parameter_overrides=[Parameter('input_case', value='IV')])
    calls = {c.GRF: lambda d: node._on_sensor('grf', d), c.KNEE: lambda d: node._on_sensor('knee', d),
             c.EMG: lambda d: node._on_sensor('emg', d), c.IMU: node._on_imu}
    windows = []
    for start in range(0, n - WINDOW + 1, WINDOW):
        cpu = time.thread_time()
        for messages in per_sample[start:start + WINDOW]:
            for topic, data in messages:
                calls[topic](data)
        windows.append((time.thread_time() - cpu) / WINDOW * 1e6)
    published = node._published
    node.destroy_node()
    rclpy.shutdown(context=context)
    windows = sorted(windows[2:])          # the first windows warm up
    if published < n - 1:
        raise RuntimeError(f'only {published} of {n} samples estimated')
    return f'{windows[0]:.1f} {windows[len(windows) // 4]:.1f}'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--baseline', type=Path, metavar='DIR')
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--samples', type=int, default=6000)
    parser.add_argument('--out', type=Path, help='also write the table into this Markdown file')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(measure(args.samples))
        return 0
    sources = ([('baseline', args.baseline)] if args.baseline else []) + [('this', ROOT)]
    results = {name: [] for name, _ in sources}
    load = os.getloadavg()[0]
    for _ in range(args.rounds):
        for name, source in sources:
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), '--child',
                                  '--samples', str(args.samples)], capture_output=True, text=True,
                                 env=dict(os.environ, PYTHONPATH=str(source)),
                                 cwd=tempfile.gettempdir(), check=True)
            results[name].append(tuple(map(float, out.stdout.split()[-2:])))
    baseline = f' --baseline {args.baseline}' if args.baseline else ''
    lines = [SECTION, '',
             f'`bench/bench_node_callbacks.py{baseline} --rounds {args.rounds}`: hybrid_node\'s '
             'callbacks called directly (no executor, no DDS) with the serialized messages of a '
             '1000 Hz walk, input case IV; thread CPU time per IMU sample of 250-sample windows, '
             f'{args.rounds} rounds alternating between the sources (load average {load:.2f} '
             f'before, {os.getloadavg()[0]:.2f} after). "baseline" = the sources in another '
             'checkout (the code before this change).', '',
             '| source | fastest window, best round [us] | first quartile, median round [us] |',
             '|---|---|---|']
    for name, rounds in results.items():
        q25 = sorted(r[1] for r in rounds)[len(rounds) // 2]
        lines.append(f'| {name} | {min(r[0] for r in rounds):.1f} | {q25:.1f} |')
    text = '\n'.join(lines) + '\n'
    if args.out:
        sys.path.insert(0, str(ROOT / 'bench'))
        from report import write_section
        write_section(args.out, text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())

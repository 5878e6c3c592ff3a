"""Real-time benchmark of sim_node and hybrid_node: sim_node at 1000 Hz beside the estimator node.

For each variant in turn (default: ``hybrid`` = hybrid_node with the hybrid LSTM-UKF, ``ukf`` =
hybrid_node with ``estimator:=ukf``, ``naive`` = bench/naive_node.py), in its own ROS domain:
start the estimator node, then sim_node (``rate_hz``, ``duration_s``, all contract topics and
ground truth, separate processes), and check from this process:

* every IMU sample has its estimate: the /imu stamps this process received, and the count
  sim_node published, against the /ankle/estimate stamps;
* latency: from a sample's header stamp to the receipt of its estimate here (p50/p99/max),
  split into the upstream part (stamp to the receipt of the IMU sample itself here: sim_node's
  publishing delay and the transport) and what the estimator node adds (receipt of the IMU
  sample to receipt of its estimate, both on this process's clock);
* compute per sample (estimator step; p50/p99/max over the run) as the node reports it on
  /diagnostics, and, for hybrid_node, its whole per-sample processing and its own
  stamp-to-publish latency;
* CPU use of sim_node, the estimator node and this checker (percent of one core, from
  /proc/PID/stat over the run), and the estimator node's per IMU sample [us] (its CPU time
  over the IMU samples this checker received in the same interval); variant ``floor``
  (bench/floor_node.py) only receives the inputs: the executor's own cost; ``floor_publish``
  also publishes the five outputs per IMU sample: the floor of the topic contract in rclpy;
  ``estimates_only``: hybrid_node with ``publish_uncertainty:=false``; ``--record-outputs``:
  this checker subscribes to every output (as a recorder would), not only /ankle/estimate;
* sim_node's punctuality: the share of IMU samples received here within 1 ms of their stamp
  (= their deadline) and, where sim_node reports it, within 1 ms after their deadline as
  sim_node published them;
* the machine's own punctuality during that run, measured beside it by bench/sleep_reference.py
  (no ROS): a 1 kHz loop on absolute deadlines (the reference for sim_node) and the gaps of a
  0.5 ms sleep loop (the reference for the latency target: p99 <= 2 ms, or where the gap's p99
  exceeds 1 ms, <= twice that gap);
* with ``--with-truth`` (sim_node then also publishes the ground truth, 6 topics instead of the
  4 sensor topics, and the checker subscribes to it): the ankle-angle RMSE against
  /ankle/ground_truth, a sanity check, not the accuracy figure.

* ``--baseline DIR``: hybrid and ukf also run from the sources in DIR (another checkout, e.g.
  main's: ``git archive main | tar -x -C DIR``, plus the built ``core/_native*.so``), in one
  run with this checkout's: first node and sim_node both from DIR (the system as it was), then
  the node from DIR beside this checkout's sim_node (the node compared on the same input),
  then both from this checkout.

Prints a Markdown table and writes it into ``--out`` (default docs/performance.md) as the
section ``## hybrid_node at 1000 Hz`` (replacing that section, the rest of the file is kept).

    .venv/bin/python bench/bench_node.py [--duration 60] [--rate 1000] [--variants hybrid,ukf,naive]
        [--baseline DIR]
"""
import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from report import write_section

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DOMAIN_BASE = 210                    # outside the test suite's domains (3-109) and the demo's (120-200)
CLK_TCK = os.sysconf('SC_CLK_TCK')
START_ENV = dict(os.environ)
SECTION = '## hybrid_node at 1000 Hz'
VARIANTS = {
    'hybrid': [str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=hybrid'],
    'ukf': [str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=ukf'],
    'estimates_only': [str(BIN / 'hybrid_node'), '--ros-args', '-p', 'estimator:=hybrid',
                       '-p', 'publish_uncertainty:=false'],
    'naive': [sys.executable, str(ROOT / 'bench' / 'naive_node.py')],
    'floor': [sys.executable, str(ROOT / 'bench' / 'floor_node.py')],
    'floor_publish': [sys.executable, str(ROOT / 'bench' / 'floor_node.py'), '--publish'],
}
HYBRID_NODE_VARIANTS = ('hybrid', 'ukf', 'estimates_only')
DESCRIPTION = {
    'hybrid': 'hybrid_node, hybrid LSTM-UKF (EventsExecutor)',
    'ukf': 'hybrid_node, `estimator:=ukf` (EventsExecutor)',
    'estimates_only': 'hybrid_node, hybrid, `publish_uncertainty:=false` (two outputs per sample)',
    'naive': 'naive node: SingleThreadedExecutor, filterpy UKF + torch LSTM step',
    'floor': 'floor: the four inputs received, nothing done (bench/floor_node.py)',
    'floor_publish': 'floor with outputs: the four inputs received, the five outputs of a fixed '
                     'estimate published per IMU sample (bench/floor_node.py --publish)',
}


# ---------------------------------------------------------------------- CDR (little endian)
def _align(offset: int, n: int) -> int:
    """``offset`` rounded up to ``n`` relative to the payload (after the 4-byte header)."""
    return 4 + (offset - 4 + n - 1) // n * n


def stamp_ns(data: bytes) -> int:
    """header.stamp [ns] of a serialized message that starts with a std_msgs/Header."""
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def joint_position(data: bytes) -> float:
    """position[0] of a serialized sensor_msgs/JointState (NaN if empty)."""
    o = 12
    o += 4 + struct.unpack_from('<I', data, o)[0]          # header.frame_id
    o = _align(o, 4)
    count = struct.unpack_from('<I', data, o)[0]
    o += 4
    for _ in range(count):                                 # name[]
        o = _align(o, 4)
        o += 4 + struct.unpack_from('<I', data, o)[0]
    o = _align(o, 4)
    n = struct.unpack_from('<I', data, o)[0]
    return struct.unpack_from('<d', data, _align(o + 4, 8))[0] if n else float('nan')


# ---------------------------------------------------------------------- processes
def _tail(log, n: int = 4000) -> str:
    """The last ``n`` characters written to the open log file ``log``."""
    log.flush()
    log.seek(0)
    return log.read()[-n:]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of process ``pid`` and its running children (sim_node's
    simulating process); 0 for a process that has ended."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        children = [int(c) for task in Path(f'/proc/{pid}/task').iterdir()
                    for c in (task / 'children').read_text().split()]
    except (FileNotFoundError, ProcessLookupError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK_TCK + sum(cpu_seconds(c) for c in children)


class Checker:
    """Subscribes raw to /imu, /ankle/estimate, the ground truth and /diagnostics."""

    def __init__(self, context, with_truth: bool, unused_topics=(), record_outputs=False):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import Imu, JointState
        import rclpy
        self.node = rclpy.create_node('bench_checker', context=context)
        self.imu, self.estimates, self.truth, self.diagnostics = [], [], {}, []
        self.imu_receipt = {}            # IMU stamp -> receipt here [ns]
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Imu, '/imu', self._on_imu, qos_profile_sensor_data, raw=True)
        self.node.create_subscription(JointState, '/ankle/estimate', self._on_estimate, reliable,
                                      raw=True)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)
        if record_outputs:          # the node's other outputs, taken as a recorder takes them
            from ankle_estimator.nodes.estimate_cdr import OUTPUTS
            for output in OUTPUTS:
                if output.topic != 'ankle/estimate':
                    self.node.create_subscription(output.kind, '/' + output.topic, lambda data: None,
                                                  reliable, raw=True)
        # sim_node starts when every topic it publishes has a subscriber (wait_for_subscribers):
        # the sensors the input case does not use, and the second truth topic, get one here
        for topic, kind in unused_topics:
            self.node.create_subscription(kind, topic, lambda data: None,
                                          qos_profile_sensor_data, raw=True)
        if with_truth:
            self.node.create_subscription(JointState, '/ankle/ground_truth', self._on_truth,
                                          qos_profile_sensor_data, raw=True)
            self.node.create_subscription(WrenchStamped, '/grf/ground_truth', lambda data: None,
                                          qos_profile_sensor_data, raw=True)

    def _on_imu(self, data):
        stamp = stamp_ns(data)
        self.imu.append(stamp)
        self.imu_receipt[stamp] = time.time_ns()

    def _on_estimate(self, data):
        self.estimates.append((stamp_ns(data), time.time_ns(), joint_position(data)))

    def _on_truth(self, data):
        self.truth[stamp_ns(data)] = joint_position(data)

    def latest_values(self) -> dict:
        """Key/values of the estimator status of the newest /diagnostics."""
        for msg in reversed(self.diagnostics):
            for status in msg.status:
                if status.name.endswith(': estimator'):
                    return {kv.key: kv.value for kv in status.values}
        return {}


def _pct(values: np.ndarray, q: float) -> float:
    """The ``q`` th percentile of ``values`` (NaN if there are none: the floor variant)."""
    return float(np.percentile(values, q)) if len(values) else float('nan')


def run_variant(name: str, args, domain: int, node_source=None, sim_source=None) -> dict:
    """One run of variant ``name`` beside sim_node, each from this checkout or from the sources
    in ``node_source`` / ``sim_source`` (a directory), with the sleep reference beside it."""
    import rclpy
    from rclpy.context import Context
    from ankle_estimator.ros.runtime import make_executor
    from ankle_estimator.ros.runtime import use_large_dds_buffers

    # the child processes get the environment this script started with (the checker's own
    # Fast DDS profile below is not passed on: each node chooses its transport itself)
    env = dict(START_ENV, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(node_source or ROOT))
    sim_env = dict(env, PYTHONPATH=str(sim_source or ROOT))
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    use_large_dds_buffers()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    from ankle_estimator.nodes.hybrid_node import MSG_TYPES, TOPICS
    from ankle_estimator.contract import CASE_SENSORS
    from ankle_estimator.core.sync import SENSORS
    used = CASE_SENSORS[args.input_case] if name in HYBRID_NODE_VARIANTS else SENSORS
    unused = [('/' + TOPICS[s], MSG_TYPES[s]) for s in SENSORS if s not in used]
    checker = Checker(context, args.with_truth, unused, args.record_outputs)
    executor = make_executor(checker.node, context=context)
    started = time.monotonic()
    logs = tempfile.TemporaryDirectory(prefix='bench_node_')
    node_log = open(Path(logs.name) / 'node.log', 'w+')
    sim_log = open(Path(logs.name) / 'sim.log', 'w+')
    command = VARIANTS[name] + (['-p', f'input_case:={args.input_case}']
                                if name in HYBRID_NODE_VARIANTS else [])
    rt = ['chrt', '--fifo', str(args.realtime_priority)] if args.realtime_priority else []
    command = rt + command
    node = subprocess.Popen(command, env=env, stdout=node_log, stderr=subprocess.STDOUT,
                            cwd=tempfile.gettempdir())     # the sources from PYTHONPATH only
    reference = None
    try:
        while checker.node.count_publishers('/ankle/estimate') == 0 or \
                checker.node.count_subscribers('/imu') < 2:
            if node.poll() is not None or time.monotonic() - started > 60:
                raise RuntimeError(f'{name}: the estimator node did not come up: '
                                   f'{_tail(node_log)}')
            executor.spin_once(timeout_sec=0.05)
        startup_s = time.monotonic() - started
        sim = subprocess.Popen(
            rt + [str(BIN / 'sim_node'), '--ros-args', '-p', f'rate_hz:={args.rate}',
             '-p', f'duration_s:={args.duration}', '-p', 'wait_for_subscribers:=1',
             '-p', f'seed:={args.seed}', '-p', f'speed_kmh:={args.speed}',
             '-p', f'publish_truth:={str(args.with_truth).lower()}'],
            env=sim_env, stdout=sim_log, stderr=subprocess.STDOUT, cwd=tempfile.gettempdir())
        reference = subprocess.Popen(
            [sys.executable, str(ROOT / 'bench' / 'sleep_reference.py'), str(args.duration),
             str(args.rate)], stdout=subprocess.PIPE, text=True)
        while not checker.imu and sim.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        t0 = time.monotonic()
        cpu0 = cpu1 = {'sim': cpu_seconds(sim.pid), 'node': cpu_seconds(node.pid),
                       'checker': time.process_time(), 'imu': len(checker.imu)}
        t1 = t0
        while sim.poll() is None:      # CPU over the run: the last reading before sim_node ends
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - t1 < 0.5:
                continue
            try:
                cpu1 = {'sim': cpu_seconds(sim.pid), 'node': cpu_seconds(node.pid),
                        'checker': time.process_time(), 'imu': len(checker.imu)}
                t1 = time.monotonic()
            except (FileNotFoundError, ProcessLookupError):
                break
        n_diag = len(checker.diagnostics)
        end = time.monotonic() + 2.5
        while time.monotonic() < end and len(checker.diagnostics) <= n_diag + 1:
            executor.spin_once(timeout_sec=0.05)
        node.send_signal(signal.SIGINT)
        node_rc = node.wait(timeout=20)
        sim_text = _tail(sim_log)
        machine = json.loads(reference.communicate(timeout=args.duration + 60)[0])
    finally:
        for proc in (node, reference):
            if proc is not None and proc.poll() is None:
                proc.kill()
        node_log.close()
        sim_log.close()
        logs.cleanup()
        executor.shutdown()
        checker.node.destroy_node()
        rclpy.shutdown(context=context)
    published = int(round(args.duration * args.rate))
    sim_late, sim_on_time = 'n/a', 'n/a'
    for line in sim_text.splitlines():
        if 'published' in line and 'samples' in line:
            published = int(line.split('published')[1].split()[0])
            sim_late = line.split('samples;')[1].split(';')[0].strip()
            if 'within 1 ms' in line:
                sim_on_time = line.split('deadline:')[1].split('%')[0].strip()
    est_stamps = {s for s, _, _ in checker.estimates}
    latency_ms = np.array([(r - s) / 1e6 for s, r, _ in checker.estimates])
    imu_ms = np.array([(r - s) / 1e6 for s, r in checker.imu_receipt.items()])
    added_ms = np.array([(r - checker.imu_receipt[s]) / 1e6 for s, r, _ in checker.estimates
                         if s in checker.imu_receipt])
    err = [th - checker.truth[s] for s, _, th in checker.estimates if s in checker.truth]
    diag = checker.latest_values()
    wall = t1 - t0
    gap_p99 = machine['gap_p99_ms']
    bound = 2.0 if gap_p99 <= 1.0 else 2 * gap_p99
    return {
        'variant': name, 'node_source': 'baseline' if node_source else 'this',
        'sim_source': 'baseline' if sim_source else 'this',
        'startup_s': startup_s, 'published': published, 'sim_late': sim_late,
        'sim_on_time': sim_on_time,
        'imu_on_time_pct': 100 * float(np.sum(imu_ms <= 1.0)) / published,
        **machine, 'latency_bound_ms': bound,
        'latency_ok': 'yes' if _pct(latency_ms, 99) <= bound else 'no',
        'imu_received': len(checker.imu), 'estimates': len(checker.estimates),
        'missing': len(set(checker.imu) - est_stamps),
        'latency_p50_ms': _pct(latency_ms, 50),
        'latency_p99_ms': _pct(latency_ms, 99), 'latency_max_ms': _pct(latency_ms, 100),
        'imu_p50_ms': _pct(imu_ms, 50), 'imu_p99_ms': _pct(imu_ms, 99),
        'imu_max_ms': _pct(imu_ms, 100),
        'added_p50_ms': _pct(added_ms, 50), 'added_p99_ms': _pct(added_ms, 99),
        'added_max_ms': _pct(added_ms, 100),
        'compute_p50_us': diag.get('compute_total_p50_us', 'n/a'),
        'compute_p99_us': diag.get('compute_total_p99_us', 'n/a'),
        'compute_max_us': diag.get('compute_total_max_us', 'n/a'),
        'compute_cpu_p50_us': diag.get('compute_cpu_total_p50_us', 'n/a'),
        'compute_cpu_p99_us': diag.get('compute_cpu_total_p99_us', 'n/a'),
        'processing_p99_us': diag.get('processing_total_p99_us', 'n/a'),
        'node_latency_p99_us': diag.get('latency_total_p99_us', 'n/a'),
        'cpu_sim': 100 * (cpu1['sim'] - cpu0['sim']) / wall,
        'cpu_node': 100 * (cpu1['node'] - cpu0['node']) / wall,
        'cpu_node_per_sample_us': (1e6 * (cpu1['node'] - cpu0['node'])
                                   / max(cpu1['imu'] - cpu0['imu'], 1)),
        'cpu_checker': 100 * (cpu1['checker'] - cpu0['checker']) / wall,
        'theta_rmse_deg': (float(np.degrees(np.sqrt(np.mean(np.square(err))))) if err
                           else float('nan')),
        'node_exit': node_rc, 'load_end': os.getloadavg()[0],
    }


def _column(r: dict) -> str:
    if 'baseline' not in (r['node_source'], r['sim_source']):
        return DESCRIPTION[r['variant']] + (', this checkout' if len(_column.sources) > 1 else '')
    return (DESCRIPTION[r['variant']] + f'; node: {r["node_source"]}, sim_node: '
            f'{r["sim_source"]}')


def table(results, args, load) -> str:
    baseline = f' --baseline {args.baseline}' if args.baseline else ''
    lines = [
        SECTION, '',
        f'`bench/bench_node.py --duration {args.duration:g} --rate {args.rate:g} --input-case '
        f'{args.input_case} --variants {args.variants}'
        f'{" --record-outputs" if args.record_outputs else ""}{baseline}` on this 2-core '
        f'machine (load average before the run {load[0]:.2f}; other work shares the cores). '
        'Each column runs beside sim_node (separate processes; the four sensor topics of the '
        f'contract{" and the ground truth" if args.with_truth else ""} at the rate), one after '
        'the other, measured by a checker process'
        + (' that also subscribes to every output of the node, as a recorder would'
           if args.record_outputs else '') + '; '
        'beside each, bench/sleep_reference.py measures '
        'the machine itself (no ROS) in the same seconds.'
        + (' "baseline" = run from another checkout (the code before this change), in the '
           'same run.' if args.baseline else '')
        + (f' sim_node and the estimator node ran under `chrt --fifo {args.realtime_priority}`.'
           if args.realtime_priority else ''), '',
        '| | target | ' + ' | '.join(_column(r) for r in results) + ' |',
        '|---|---|' + '---|' * len(results),
    ]
    targets = {
        'IMU samples without an estimate': '0',
        'machine: 1 kHz sleep loop on absolute deadlines, wake-ups within 1 ms [%]': 'reference',
        'sim_node: IMU samples published within 1 ms after their deadline [%]': '>= 99.5',
        'estimator node CPU per IMU sample [us]': '<= half of the baseline',
        'stamp to receipt of the estimate p50 / p99 / max [ms]':
            'p99 <= 2, or <= 2 x the gap p99 where that exceeds 1 ms',
        'start-up until subscribed and publishing [s]': '<= 0.5 (quiet machine)'}
    rows = [
        ('machine: 1 kHz sleep loop on absolute deadlines, wake-ups within 1 ms [%]',
         'deadline_on_time_pct', '{:.2f}'),
        ('machine: lateness of those wake-ups p50 / p99 / max [ms]',
         ('deadline_p50_ms', 'deadline_p99_ms', 'deadline_max_ms'), '{:.3f} / {:.2f} / {:.1f}'),
        ('machine: 0.5 ms sleep loop, gaps between wake-ups p99 / p99.9 / max [ms]',
         ('gap_p99_ms', 'gap_p999_ms', 'gap_max_ms'), '{:.2f} / {:.1f} / {:.1f}'),
        ('IMU samples published by sim_node', 'published', '{}'),
        ('sim_node: IMU samples published within 1 ms after their deadline [%]', 'sim_on_time',
         '{}'),
        ('sim_node: IMU samples received here within 1 ms of their stamp [%]', 'imu_on_time_pct',
         '{:.2f}'),
        ('sim_node: late wake-ups', 'sim_late', '{}'),
        ('IMU samples received by the checker', 'imu_received', '{}'),
        ('estimates received', 'estimates', '{}'),
        ('IMU samples without an estimate', 'missing', '{}'),
        ('estimator node CPU per IMU sample [us]', 'cpu_node_per_sample_us', '{:.0f}'),
        ('compute per sample p50 / p99 / max [us]',
         ('compute_p50_us', 'compute_p99_us', 'compute_max_us'), '{} / {} / {}'),
        ('compute CPU time (thread) per sample p50 / p99 [us]',
         ('compute_cpu_p50_us', 'compute_cpu_p99_us'), '{} / {}'),
        ('node processing per sample p99 [us]', 'processing_p99_us', '{}'),
        ('stamp to publish in the node p99 [us]', 'node_latency_p99_us', '{}'),
        ('stamp to receipt of the estimate p50 / p99 / max [ms]',
         ('latency_p50_ms', 'latency_p99_ms', 'latency_max_ms'), '{:.3f} / {:.3f} / {:.1f}'),
        ('latency target of this run: p99 bound [ms], met', ('latency_bound_ms', 'latency_ok'),
         '{:.2f}, {}'),
        ('of which upstream: stamp to receipt of the IMU sample itself p50 / p99 / max [ms]',
         ('imu_p50_ms', 'imu_p99_ms', 'imu_max_ms'), '{:.3f} / {:.3f} / {:.1f}'),
        ('of which the estimator node: IMU receipt to estimate receipt p50 / p99 / max [ms]',
         ('added_p50_ms', 'added_p99_ms', 'added_max_ms'), '{:.3f} / {:.3f} / {:.1f}'),
        ('CPU estimator node [% of a core]', 'cpu_node', '{:.0f}'),
        ('CPU sim_node, its simulating process included [% of a core]', 'cpu_sim', '{:.0f}'),
        ('CPU checker [% of a core]', 'cpu_checker', '{:.0f}'),
        ('start-up until subscribed and publishing [s]', 'startup_s', '{:.2f}'),
        ('exit code after SIGINT', 'node_exit', '{}'),
        ('load average (1 min) at the end of the run, incl. these processes', 'load_end', '{:.2f}'),
    ]
    if args.with_truth:
        rows.append(('ankle angle RMSE vs ground truth [deg]', 'theta_rmse_deg', '{:.2f}'))
    for label, keys, fmt in rows:
        keys = keys if isinstance(keys, tuple) else (keys,)
        cells = [fmt.format(*(r[k] for k in keys)) for r in results]
        lines.append(f'| {label} | {targets.get(label, "")} | ' + ' | '.join(cells) + ' |')
    lines += ['', 'Compute = the estimator step (naive: UKF + LSTM step), wall time and the '
              "thread's CPU time (which leaves out the time the process was not scheduled); "
              'processing = everything '
              'hybrid_node does for a sample after its IMU message arrived (matching, step, five '
              'publishes). Latency is measured against the sample\'s header stamp, which sim_node '
              'takes from the same system clock; sim_node publishes each sample at that stamp '
              '(its deadline). Start-up: from starting the node\'s process (Python, imports, the '
              'shipped model) until it subscribes to /imu and publishes /ankle/estimate. Floor = '
              'bench/floor_node.py: the four input topics received, with callbacks that do '
              'nothing, on the same executor: what rclpy and Fast DDS cost any Python node for '
              'these inputs alone.', '']
    return '\n'.join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=60.0, help='seconds per variant')
    parser.add_argument('--rate', type=float, default=1000.0, help='sim_node rate [Hz]')
    parser.add_argument('--variants', default='hybrid,ukf,naive')
    parser.add_argument('--speed', type=float, default=3.0, help='walking speed [km/h]')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--input-case', default='IV', help='input case of the hybrid_node runs')
    parser.add_argument('--with-truth', action='store_true',
                        help='also publish and check the ground truth (angle RMSE)')
    parser.add_argument('--record-outputs', action='store_true',
                        help='the checker also subscribes to grf/estimate and the uncertainty '
                             'topics (a recorder of every output)')
    parser.add_argument('--out', type=Path, default=ROOT / 'docs' / 'performance.md')
    parser.add_argument('--baseline', type=Path, metavar='DIR',
                        help='also run every variant from the sources in DIR (side by side)')
    parser.add_argument('--realtime-priority', type=int, default=0, metavar='N',
                        help='run sim_node and the estimator node under `chrt --fifo N` '
                             '(SCHED_FIFO, needs root or CAP_SYS_NICE); 0 = normal scheduling')
    args = parser.parse_args()
    names = args.variants.split(',')
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f'unknown variant(s) {", ".join(unknown)}; allowed: {", ".join(VARIANTS)}')
    if args.baseline and not (args.baseline / 'ankle_estimator' / 'nodes').is_dir():
        parser.error(f'--baseline {args.baseline}: not a checkout of this package')
    load = os.getloadavg()
    sources = ([(args.baseline, args.baseline), (args.baseline, None), (None, None)]
               if args.baseline else [(None, None)])
    _column.sources = sources
    results = []
    for i, (name, (node_source, sim_source)) in enumerate(   # naive, floor: this checkout
            (name, pair) for name in names
            for pair in (sources if name in ('hybrid', 'ukf') else [(None, None)])):
        print(f'{name} (node {"baseline" if node_source else "this"}, sim_node '
              f'{"baseline" if sim_source else "this"}): {args.duration:g} s at '
              f'{args.rate:g} Hz ...', flush=True)
        results.append(run_variant(name, args, DOMAIN_BASE + i, node_source, sim_source))
    text = table(results, args, load)
    write_section(args.out, text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())

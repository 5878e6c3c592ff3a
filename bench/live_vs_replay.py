"""Live node vs replay: record a live sim_node -> hybrid_node run (three processes, as
``make demo``), replay the recording with both matching rules and compare with what the node
published.

    /work/isolated .venv/bin/python bench/live_vs_replay.py [--duration 20] [--max-wait 0.001]

Prints, for ``--match stamp`` and ``--match log``: the force sensor, knee and EMG values fused
(the live node's from its shutdown summary), the estimates matched by stamp, and the largest
difference of theta and F_z from the live estimates. The input case IV's EMG is stamped by its
arrival, the node's and the recorder's arrival differ: some difference remains there.
"""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ankle_estimator.io.estimate_bag import read_estimates
from ankle_estimator.replay.pipeline import (_MeasurementRecorder, build_estimator, node_config,
                                             read_input, replay_bagdata)

BIN = Path(sys.executable).parent
OUTPUTS = ('/ankle/estimate', '/grf/estimate')


def record(out: Path, duration: float, max_wait: float, case: str, domain: int) -> Path:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    bag = out / 'live'
    rec = subprocess.Popen([BIN / 'ankle_record', bag, '--topics', *OUTPUTS], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = subprocess.Popen([BIN / 'hybrid_node', '--ros-args', '-p', f'max_wait_s:={max_wait}',
                             '-p', f'input_case:={case}'], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    time.sleep(3.0)
    subprocess.run([BIN / 'sim_node', '--ros-args', '-p', f'duration_s:={duration}', '-p',
                    'wait_for_subscribers:=1', '-p', f'dropout_windows:=[{duration / 2 - 1.5}, '
                    f'{duration / 2 + 1.5}]'], env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=duration + 60)
    time.sleep(1.0)
    node.send_signal(signal.SIGINT)
    log = node.communicate(timeout=20)[0]
    rec.send_signal(signal.SIGINT)
    rec.wait(20)
    summary = next(line for line in log.splitlines() if 'stopping:' in line)
    return bag, summary.split('fused: ')[-1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--duration', type=float, default=20.0)
    p.add_argument('--max-wait', type=float, default=0.001, help="the node's max_wait_s")
    p.add_argument('--case', default='IV')
    p.add_argument('--domain', type=int, default=76)
    args = p.parse_args()
    out = Path(tempfile.mkdtemp(prefix='live_vs_replay_'))
    bag, live_fused = record(out, args.duration, args.max_wait, args.case, args.domain)
    live = read_estimates(bag)
    by_stamp = dict(zip(live['stamp_ns'].tolist(), zip(live['theta'], live['grf_z'])))
    print(f'{bag}: {len(by_stamp)} live estimates, max_wait_s {args.max_wait:g}, case {args.case}; '
          f'live node fused {live_fused}')
    config = node_config(input_case=args.case, parameters={'max_wait_s': args.max_wait})
    data = read_input(bag)
    for match in ('stamp', 'log'):
        result = replay_bagdata(data, build_estimator(config), config, match=match)
        s = result.series
        stamps = (s.stamp_sec.astype(np.int64) * 10**9 + s.stamp_nanosec).tolist()
        recorder = _MeasurementRecorder()
        replay_bagdata(data, recorder, config, match=match)
        fused = {k: sum(getattr(m, f) is not None for m in recorder.measurements)
                 for k, f in (('grf', 'grf_z'), ('knee', 'knee'), ('emg', 'emg'))}
        both = [i for i, t in enumerate(stamps) if t in by_stamp]
        ref = np.array([by_stamp[stamps[i]] for i in both])
        d_theta = np.abs(s.theta[both] - ref[:, 0])
        d_fz = np.abs(s.grf_z[both] - ref[:, 1])
        print(f'--match {match}: fused {fused}; {len(both)} of {len(stamps)} estimates matched by '
              f'stamp; |replay - live| max theta {d_theta.max():.2e} rad, F_z {d_fz.max():.2e} N; '
              f'samples with |dF_z| < 1e-6 N: {np.mean(d_fz < 1e-6) * 100:.1f} %')
    return 0


if __name__ == '__main__':
    sys.exit(main())

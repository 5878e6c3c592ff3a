"""Does hybrid_node's /diagnostics keep its period under load? sim_node at 1000 Hz beside
hybrid_node (default parameters: the hybrid, the EventsExecutor) for ``--duration`` seconds;
prints how many /diagnostics arrived while the stream ran, the longest gap between two (the
run's start and end included) and the estimates received. Issue 17: before the diagnostics got a
thread of their own, the EventsExecutor skipped periods of several seconds.

    /work/isolated .venv/bin/python bench/bench_diagnostics.py [--duration 20] [--domain 26]
"""
import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=20.0, help='stream length [s]')
    p.add_argument('--rate', type=float, default=1000.0, help='sim_node rate [Hz]')
    p.add_argument('--domain', type=int, default=26, help='ROS domain id')
    args = p.parse_args()
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    node = subprocess.Popen([str(BIN / 'hybrid_node')], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rclpy.init()
    checker = rclpy.create_node('bench_diagnostics')
    arrivals, estimates = [], [0]
    checker.create_subscription(DiagnosticArray, '/diagnostics',
                                lambda m: arrivals.append(time.monotonic()), 50)
    checker.create_subscription(JointState, 'ankle/estimate',
                                lambda m: estimates.__setitem__(0, estimates[0] + 1), 2000)
    executor = SingleThreadedExecutor()
    executor.add_node(checker)
    try:
        end = time.monotonic() + 30
        while checker.count_subscribers('/imu') < 1 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        sim = subprocess.Popen([str(BIN / 'sim_node'), '--ros-args', '-p', f'rate_hz:={args.rate}',
                                '-p', f'duration_s:={args.duration}'],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        start = time.monotonic()
        while sim.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        stop = time.monotonic()
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(30)
        rclpy.try_shutdown()
    inside = [start + 1.0] + [t for t in arrivals if start + 1.0 < t < stop] + [stop]
    gaps = [b - a for a, b in zip(inside, inside[1:])]
    print(f'{len(inside) - 2} /diagnostics in {stop - start - 1.0:.1f} s of a {args.rate:g} Hz '
          f'stream (period 1 s), longest gap {max(gaps):.2f} s; {estimates[0]} estimates received')


if __name__ == '__main__':
    main()

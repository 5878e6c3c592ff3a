"""The machine's own punctuality, no ROS: what any real-time figure here has to be read against.

Two loops on two threads of this process, for ``SECONDS`` (argv[1]), printed as one JSON line:

* ``deadline_*``: a loop sleeping to absolute deadlines every ``1 / RATE`` s (argv[2], default
  1000 Hz) of the monotonic clock, as sim_node's publishing thread does: how late after its
  deadline each wake-up came (p50 / p99 / max [ms]) and the percentage within 1 ms;
* ``gap_*``: a plain ``time.sleep(0.0005)`` loop: the gaps between its wake-ups (p99 / p99.9 /
  max [ms]), how long the machine leaves a waiting process unscheduled.

    .venv/bin/python bench/sleep_reference.py 60 1000
"""
import json
import sys
import threading
import time

import numpy as np

ON_TIME_MS = 1.0


def deadline_lateness(seconds: float, rate_hz: float) -> np.ndarray:
    """Lateness [ms] of each wake-up of a loop on absolute deadlines at ``rate_hz``."""
    period_ns = round(1e9 / rate_hz)
    n = int(seconds * rate_hz)
    late = np.empty(n)
    start = time.monotonic_ns()
    for k in range(n):
        deadline = start + k * period_ns
        delay = deadline - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)
        late[k] = (time.monotonic_ns() - deadline) * 1e-6
    return late


def sleep_gaps(seconds: float, sleep_s: float = 0.0005) -> np.ndarray:
    """Gaps [ms] between the wake-ups of a plain ``time.sleep(sleep_s)`` loop."""
    wake = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(sleep_s)
        wake.append(time.monotonic())
    return np.diff(wake) * 1e3


def measure(seconds: float, rate_hz: float = 1000.0) -> dict:
    gaps = []
    thread = threading.Thread(target=lambda: gaps.append(sleep_gaps(seconds)), daemon=True)
    thread.start()
    late = deadline_lateness(seconds, rate_hz)
    thread.join()
    p50, p99 = np.percentile(late, [50, 99])
    g99, g999 = np.percentile(gaps[0], [99, 99.9])
    return {'deadline_on_time_pct': float(100 * np.mean(late <= ON_TIME_MS)),
            'deadline_p50_ms': float(p50), 'deadline_p99_ms': float(p99),
            'deadline_max_ms': float(late.max()), 'gap_p99_ms': float(g99),
            'gap_p999_ms': float(g999), 'gap_max_ms': float(gaps[0].max())}


if __name__ == '__main__':
    print(json.dumps(measure(float(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2
                             else 1000.0)))

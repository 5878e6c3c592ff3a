"""Cheap per-sample duration statistics for real-time diagnostics, and a periodic thread (no ROS).

:class:`DurationStats` stores each duration of the current window in a preallocated array (one
item assignment per sample); :meth:`~DurationStats.roll` summarizes the window and folds it into
a run-long histogram of 1 microsecond bins (longer durations land in the last bin; the exact
maximum is kept), so both the window's and the whole run's percentiles are available.

:class:`PeriodicThread` calls a function on its own thread every period of the monotonic clock:
hybrid_node's /diagnostics and markers, which must keep their period whatever the executor's
queue holds (rclpy's EventsExecutor delays and skips its timers while it works through a burst
of messages, issue 17).
"""
import math
import threading
import time
from typing import Callable, Dict

import numpy as np


class DurationStats:
    def __init__(self, window: int = 100_000, max_us: int = 100_000):
        self._window = np.zeros(window, dtype=np.int64)   # [us]
        self._n = 0
        self._total = np.zeros(max_us + 1, dtype=np.int64)
        self._total_max_us = 0.0
        self._window_max_us = 0.0

    def record_ns(self, ns: int) -> None:
        """Add one duration [ns] (beyond the window's capacity only the maximum is kept)."""
        if self._n < len(self._window):
            self._window[self._n] = ns // 1000
            self._n += 1
        if ns > self._window_max_us * 1000.0:
            self._window_max_us = ns / 1000.0

    def roll(self, prefix: str) -> Dict[str, float]:
        """Summaries of the window (``prefix_p50_us``, ``_p99_us``, ``_max_us``, ``_count``) and
        of the whole run (``prefix_total_...``); then start a new window."""
        w = np.minimum(self._window[:self._n], len(self._total) - 1)
        window = np.bincount(w)
        self._total[:len(window)] += window
        self._total_max_us = max(self._total_max_us, self._window_max_us)
        (p50, p99), (total_p50, total_p99) = _percentiles(window), _percentiles(self._total)
        out = {f'{prefix}_p50_us': p50, f'{prefix}_p99_us': p99,
               f'{prefix}_max_us': self._window_max_us, f'{prefix}_count': self._n,
               f'{prefix}_total_p50_us': total_p50, f'{prefix}_total_p99_us': total_p99,
               f'{prefix}_total_max_us': self._total_max_us,
               f'{prefix}_total_count': int(self._total.sum())}
        self._n = 0
        self._window_max_us = 0.0
        return out


def _percentiles(counts: np.ndarray, qs=(0.5, 0.99)) -> tuple:
    """Per fraction in ``qs``: the smallest bin [us] at or below which that fraction of the
    counts lie (NaN if there are none). One cumulative sum; integer targets, so that the
    search does not convert the whole array to floats."""
    cumulative = np.cumsum(counts)
    n = int(cumulative[-1]) if len(cumulative) else 0
    if n == 0:
        return (float('nan'),) * len(qs)
    return tuple(float(np.searchsorted(cumulative, math.ceil(q * n))) for q in qs)


class PeriodicThread:
    """Calls ``callback()`` every ``period_s`` seconds (monotonic clock) on a daemon thread from
    :meth:`start` until :meth:`stop` or until ``keep_going()`` is False; a call that overran
    the next period(s) skips them (no burst of catch-up calls). ``callback`` must not raise."""

    def __init__(self, period_s: float, callback: Callable[[], None], name: str,
                 keep_going: Callable[[], bool] = lambda: True):
        self.period_s, self._callback, self._keep_going = period_s, callback, keep_going
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopped.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        due = time.monotonic() + self.period_s
        while not self._stopped.wait(max(due - time.monotonic(), 0.0)) and self._keep_going():
            self._callback()
            due += self.period_s
            now = time.monotonic()
            if due <= now:
                due = now + self.period_s - (now - due) % self.period_s


#: Stamps further than this from the node's clock [s] come from another clock (no time sync).
OTHER_CLOCK_S = 0.5


def stamp_latency_ns(now_ns: int, stamp_ns: int, clock_offset_s) -> int:
    """Stamp-to-``now`` latency [ns], at least 0. Stamps on another clock (the estimated
    ``clock_offset_s`` = stamp - receive time beyond :data:`OTHER_CLOCK_S`) are first moved onto
    the node's clock by that offset, which leaves out the typical transport delay it contains."""
    if clock_offset_s is not None and abs(clock_offset_s) > OTHER_CLOCK_S:
        stamp_ns -= int(round(clock_offset_s * 1e9))
    return max(now_ns - stamp_ns, 0)

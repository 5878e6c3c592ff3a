"""The offset between a device's clock (its messages' header stamps) and the receiving clock.

A device stamps its messages with its own clock; the receiver (the node's clock live, the bag's
log time in replay) may be seconds away from it: no time synchronisation, or a microcontroller
that counts from its boot. The stamps stay what the estimators fuse by and what the estimates
carry; only the checks that compare a stamp with the receiving clock (is it in the future?) and
the latency figures need the offset.

``offset = stamp - now`` of a message is the clock offset minus its transport delay. Its median
over the last :data:`WINDOW` messages follows a constant or slowly drifting offset (and the
typical delay), and a few wild stamps do not move it: a single stamp 1000 s ahead is still
judged to be in the future. A step of the device clock (a reboot, an NTP step) moves the median
after half a window, after which the stamps are accepted again and the step restarts the
timeline like any other jump.
"""
from bisect import bisect_left, insort
from collections import deque
from typing import Optional

WINDOW = 51     # messages the offset is the median of (0.25 s at 200 Hz)


class ClockOffset:
    """Running estimate of ``stamp - receive time`` [s] of one stamped stream."""

    def __init__(self, window: int = WINDOW):
        self._recent: deque = deque(maxlen=window)   # the last offsets, in arrival order
        self._ordered: list = []                     # the same, sorted
        self.offset: Optional[float] = None      # [s]; None before the first message

    def update(self, stamp: float, now: float) -> float:
        """Take the message stamped ``stamp`` and received at ``now`` (both [s], finite) into
        account; returns the new offset estimate [s]."""
        ordered, recent, offset = self._ordered, self._recent, stamp - now
        if len(recent) == recent.maxlen:
            del ordered[bisect_left(ordered, recent[0])]
        recent.append(offset)
        insort(ordered, offset)
        n = len(ordered)
        mid = n // 2
        self.offset = offset = ordered[mid] if n % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])
        return offset

    def ahead(self, stamp: float, now: float) -> float:
        """How far ``stamp`` is ahead of ``now`` on the device's clock [s] (after an update)."""
        return stamp - now - self.offset

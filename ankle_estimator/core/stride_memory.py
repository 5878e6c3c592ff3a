"""The stride memory: this person's own force curve, recalled by the gait phase, while the
force sensor is out (the hybrid's F_z in dropouts; docs/hybrid.md, "Stride memory").

Gait repeats itself stride after stride. While the force sensor works, the memory keeps the
last ``length_s`` of the shank's gyro rate, the knee angle and the measured F_z, in bins of
``bin_s``. After every bin it looks for the moment in that past whose last ``window_s`` of gyro
and knee looks most like the last ``window_s`` now, at least ``min_lag_s`` ago (a stride is
longer: not the present itself), and predicts F_z now as the F_z measured that lag ago:

    D(l)  = sum over the window's bins b and channels c of (x[b, c] - x[b - l, c])^2
    l*    = argmin D(l) over the lags l >= min_lag_s whose F_z is known
    F(t)  = F_z measured at t - l* (linear between bin centres)

with x the channels divided by their scales (``GYRO_SCALE``, ``KNEE_SCALE``). D is kept for
every lag as a sliding sum (one addition and one subtraction per lag and bin). The match
counts only if it explains the window: D(l*) at most ``match_ratio`` times the window's own
spread (its sum of squares about its mean); before a whole stride is in the memory, nothing
matches. The prediction is scored against the sensor while the sensor works (a windowed
mean square of its error, ``check_window_s``), and that mean square is its variance: the
hybrid trusts the memory only as far as it has been right on this person.

No model, no training: it learns the person's force curve from the person's own sensor. It
knows nothing the sensor did not show (a first stride, a new speed after a dropout began).
"""
import math
from typing import Optional, Tuple

import numpy as np

#: Scales of the matched channels: gyro rate [rad/s] and knee angle [rad].
GYRO_SCALE = 1.0
KNEE_SCALE = 0.25
#: More bins than this without a sample (a gap) start the memory afresh.
MAX_EMPTY_BINS = 10


class ErrorCheck:
    """A prediction's error against a sensor: the windowed mean square of the errors seen
    (``window_s`` [s]) and the seconds checked. The stride memory checks itself with one, the
    hybrid the LSTM's F_z without the sensor with another."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self.mean_square = 0.0
        self.seconds = 0.0

    def add(self, error: float, dt: float) -> None:
        """One error [N] over ``dt`` [s]."""
        w = -math.expm1(-dt / self.window_s)
        self.mean_square += w * (error * error - self.mean_square)
        self.seconds += dt

    def variance(self, min_s: float) -> float:
        """The mean square, its window's weight so far divided out [N^2]; ``inf`` before ``min_s``
        [s] of checking."""
        if self.seconds < min_s:
            return math.inf
        return self.mean_square / -math.expm1(-self.seconds / self.window_s)


class StrideMemory:
    """See the module docstring. Times in seconds, forces in newtons."""

    def __init__(self, bin_s: float = 0.01, window_s: float = 0.3, length_s: float = 8.0,
                 min_lag_s: float = 0.35, match_ratio: float = 0.3, check_window_s: float = 1.0,
                 check_min_s: float = 0.5):
        self.bin_s = bin_s
        self.window = max(int(round(window_s / bin_s)), 2)          # W bins
        self.lags = max(int(round(length_s / bin_s)), 2)            # lags 1 .. lags
        self.min_lag = min(max(int(round(min_lag_s / bin_s)), 2), self.lags)
        self.size = self.lags + self.window + 1                     # ring of bins
        self.match_ratio, self.check_min_s = match_ratio, check_min_s
        self.check = ErrorCheck(check_window_s)
        self._all_lags = np.arange(1, self.lags + 1)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new timeline)."""
        self._x = np.zeros((self.size, 2))          # scaled gyro, knee per bin
        self._f = np.full(self.size, np.nan)        # mean measured F_z per bin [N], NaN if none
        self._d = np.zeros(self.lags + 1)           # D(l), index l (0 unused)
        self._bins = 0                              # bins closed since the start
        self._t0: Optional[float] = None
        self._open = 0                              # index of the bin being filled
        self._sums = [0.0, 0, 0.0, 0, 0.0, 0]       # gyro sum, n; knee sum, n; F_z sum, n
        self._held = [0.0, 0.0]                     # the last bin's channels (held when missing)
        self._lag: Optional[int] = None             # l* of the newest bin, None: no match
        self.check.reset()

    @property
    def lag_s(self) -> Optional[float]:
        """The matched lag l* [s], None while nothing matches."""
        return None if self._lag is None else self._lag * self.bin_s

    def step(self, stamp: float, gyro: Optional[float], knee: Optional[float],
             grf: Optional[float], dt: float) -> Tuple[Optional[float], float]:
        """Take one sample (``stamp`` finite [s]; ``gyro`` [rad/s], ``knee`` [rad] and the
        sensor's ``grf`` [N] None where missing or invalid; ``dt`` the interval since the
        previous sample [s]) and return (F_z predicted for ``stamp`` [N] or None, its variance
        [N^2], ``inf`` until the prediction has been checked for ``check_min_s``)."""
        if self._t0 is None:
            self._t0 = stamp
        b = math.floor((stamp - self._t0) / self.bin_s)
        if b < self._open or b - self._open > MAX_EMPTY_BINS:    # back in time, or a gap
            self.reset()
            self._t0, b = stamp, 0
        while self._open < b:
            self._close_bin()
            self._open += 1
        prediction = self._predict(stamp)
        s = self._sums
        if gyro is not None:
            s[0] += gyro
            s[1] += 1
        if knee is not None:
            s[2] += knee
            s[3] += 1
        if grf is not None:
            s[4] += grf
            s[5] += 1
            if prediction is not None:
                self.check.add(prediction - grf, dt)
        if prediction is None:
            return None, math.inf
        return prediction, self.check.variance(self.check_min_s)

    def _close_bin(self) -> None:
        """The open bin's means into the ring (channels held where it has none), D(l) slid by
        one bin, the match for the next bin."""
        s, held = self._sums, self._held
        if s[1]:
            held[0] = s[0] / s[1] / GYRO_SCALE
        if s[3]:
            held[1] = s[2] / s[3] / KNEE_SCALE
        i, size = self._bins, self.size
        self._x[i % size] = held
        self._f[i % size] = s[4] / s[5] if s[5] else math.nan
        self._sums = [0.0, 0, 0.0, 0, 0.0, 0]
        self._bins += 1
        lags = self._all_lags
        x, d = self._x, self._d
        new = _distances(x[i % size], x[(i - lags) % size], lags <= i)
        old = _distances(x[(i - self.window) % size], x[(i - self.window - lags) % size],
                         lags <= i - self.window)
        d[1:] += new
        d[1:] -= old
        self._lag = self._match(i)

    def _match(self, i: int) -> Optional[int]:
        """l* for the window ending at bin ``i``, or None (module docstring)."""
        W = self.window
        if i + 1 < W + self.min_lag:
            return None
        lags = np.arange(self.min_lag, min(self.lags, i - W + 1) + 1)
        f = self._f
        known = (np.isfinite(f[(i - lags) % self.size]) & np.isfinite(f[(i - lags + 1) % self.size])
                 & np.isfinite(f[(i - lags + 2) % self.size]))
        if not known.any():
            return None
        candidates = lags[known]
        best = int(candidates[int(np.argmin(self._d[candidates]))])
        if self._d[best] > self.match_ratio * self._spread(i):
            return None
        return best

    def _spread(self, i: int) -> float:
        """The window's sum of squares about its mean (both channels), summed in bin order."""
        rows = [self._x[(i - k) % self.size] for k in range(self.window - 1, -1, -1)]
        total = 0.0
        for c in range(2):
            mean = 0.0
            for r in rows:
                mean += r[c]
            mean /= self.window
            for r in rows:
                total += (r[c] - mean) * (r[c] - mean)
        return total

    def _predict(self, stamp: float) -> Optional[float]:
        """F_z measured l* before ``stamp``, linear between the bin centres; None without a match."""
        if self._lag is None:
            return None
        position = (stamp - self._t0) / self.bin_s - 0.5 - self._lag
        k = math.floor(position)
        newest = self._bins - 1
        if k < self._bins - self.size or k + 1 > newest:
            return None
        f0, f1 = self._f[k % self.size], self._f[(k + 1) % self.size]
        if not (math.isfinite(f0) and math.isfinite(f1)):
            return None
        return f0 + (position - k) * (f1 - f0)


def _distances(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(a - b)^2 summed over the two channels, per row of ``b`` (0 where not ``valid``)."""
    g, k = a[0] - b[:, 0], a[1] - b[:, 1]
    return np.where(valid, g * g + k * k, 0.0)

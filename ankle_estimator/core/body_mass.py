"""Online body mass from the force sensor and the accelerometer, shared by every estimator that
needs the user's weight (the filters' accelerometer load bound, the LSTM's body-weight scaling)."""
import math
from typing import Optional

import numpy as np

from ankle_estimator.contract import G


class BodyMassEstimator:
    """Body mass m [kg] from the force sensor and the accelerometer.

    ``m*acc_z = F_inst + F_other`` with ``F_other >= 0``, so ``F_z/acc_z <= m``, with equality
    whenever the instrumented leg is in single support (about 40 % of a walking stride, all of a
    running stance). Over loaded samples the ratio therefore has a sharp cluster at m (single
    support, spread only by sensor noise) and a tail below it (double support, loading and
    unloading). The estimate is the centre of that cluster: the mode of a histogram of the
    ratios of the last ``window`` loaded samples, refined by the median of the ratios within
    ``+-2 kg`` of it. Only samples of *stepping* count (the instrumented foot was unloaded,
    F_z < 5 % of the current weight estimate, within the last ``stride_s``): seated or standing
    on both feet there is no single support, and the estimate keeps its value.

    It has converged (``source`` 'estimated') once the cluster is there: at least
    ``cluster_min`` ratios within ``+-2 kg`` of the mode (50 ms of single support at 200 Hz),
    and at most ``ABOVE_SHARE`` of all ratios more than 2 kg above it (single support is the top
    of the ratios: a cluster below it, e.g. a slow walk's long double support, is not the mass).
    Until then the value is the prior, and the histogram is looked at every ``search_every``
    loaded samples from the ``min_samples``-th on, for the first ``window`` of them; afterwards,
    and once converged, every ``every`` (a user whose ratios never form a cluster, e.g. with a
    noisy accelerometer, does not pay for a search every few samples forever). A short walk
    (a lab's walkway: one stance on the force plate before a dropout) gives a few tens of
    loaded samples, so waiting for a fixed count of them (200 before 2026-12-18) left such
    walks with the prior's mass, and the F_z of every estimator in body weights of it.
    Feed it at the sensor rate (window = 20 s of loaded samples at 200 Hz).
    """

    MIN_ACC = 0.5 * G      # loaded: the body is at least half supported [m/s^2]
    MIN_FORCE_N = 150.0
    SWING_SHARE = 0.05     # foot unloaded: F_z below this share of the body weight [1]
    ABOVE_SHARE = 0.25     # a first cluster: at most this share of the ratios above it [1]
    NEAR_KG = 2.0          # the cluster: the ratios this close to the histogram's mode [kg]

    def __init__(self, fixed_kg: Optional[float], prior_kg: float, window: int = 4000,
                 min_samples: int = 20, every: int = 100, stride_s: float = 3.0,
                 cluster_min: int = 10, search_every: int = 10):
        self.fixed, self.prior_kg = fixed_kg, float(prior_kg)
        self.window, self.min_samples, self.every = window, min_samples, every
        self.cluster_min, self.search_every = cluster_min, search_every
        self.stride_s = stride_s
        self._ratios = np.empty(window)
        self.reset()

    def reset(self) -> None:
        """Forget the samples: back to the given mass, or to the prior."""
        self.value = float(self.fixed if self.fixed is not None else self.prior_kg)
        self._count = 0
        self._converged = False
        self._last_swing = -math.inf

    @property
    def source(self) -> str:
        """'config' (given), 'estimated' (converged online) or 'prior' (not yet)."""
        if self.fixed is not None:
            return 'config'
        return 'estimated' if self._converged else 'prior'

    def add(self, grf_z: float, acc_z: float, stamp: float) -> None:
        """Use one pair of valid readings (force [N], specific force [m/s^2]) taken at ``stamp`` [s]."""
        if self.fixed is not None:
            return
        if grf_z < self.SWING_SHARE * self.value * G:
            self._last_swing = stamp
        if acc_z < self.MIN_ACC or grf_z < self.MIN_FORCE_N \
                or not 0.0 <= stamp - self._last_swing < self.stride_s:
            return
        self._ratios[self._count % self.window] = grf_z / acc_z
        self._count += 1
        every = self.every if self._converged or self._count > self.window else self.search_every
        if self._count >= self.min_samples and self._count % every == 0:
            ratios = self._ratios[:min(self._count, self.window)]
            centre, size = self._cluster(ratios)
            if centre is None:
                return
            if self._converged:
                self.value = centre
            elif size >= self.cluster_min and \
                    np.count_nonzero(ratios > centre + self.NEAR_KG) <= self.ABOVE_SHARE * ratios.size:
                self.value, self._converged = centre, True

    @classmethod
    def _cluster(cls, ratios: np.ndarray):
        """(centre [kg], size) of the single-support cluster of ``ratios``: the median of the
        ratios within ``NEAR_KG`` of the smoothed histogram's mode and how many they are;
        (None, 0) if no ratio is in 20-200 kg."""
        counts, edges = np.histogram(ratios, bins=np.arange(20.0, 200.5, 0.5))
        if not counts.any():
            return None, 0
        smooth = np.convolve(counts, [1, 2, 3, 2, 1], mode='same')
        mode = 0.5 * (edges[np.argmax(smooth)] + edges[np.argmax(smooth) + 1])
        near = ratios[np.abs(ratios - mode) <= cls.NEAR_KG]
        return (float(np.median(near)) if near.size else mode), near.size

"""Linear Kalman filter core with named, per-step optional scalar measurements.

Same interface as the UKF cores (``x``, ``P``, ``register``, ``predict``, ``update``). The
update is in Joseph form, ``P = (I - K H) P (I - K H)^T + K R K^T``, which keeps P symmetric
positive semidefinite under rounding (the short form ``(I - K H) P`` does not); P is also
symmetrized after every operation.
"""
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from .ukf import QScale, guarded_cholesky, scaled_noise

TransitionFn = Callable[[float], Tuple[np.ndarray, np.ndarray]]   # dt -> (F, u): x' = F x + u


class KalmanFilter:
    """``x_{k+1} = F(dt) x_k + u(dt) + w``, ``z_i = H_i x + v_i`` for each registered ``i``."""

    def __init__(self, transition: TransitionFn, Q_fn: Callable[[float], np.ndarray],
                 x0: np.ndarray, P0: np.ndarray):
        self.transition, self.Q_fn = transition, Q_fn
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.rows: Dict[str, np.ndarray] = {}
        self._H: Dict[tuple, np.ndarray] = {}
        self._I = np.eye(len(self.x))
        self.repairs = 0

    def register(self, name: str, row: np.ndarray) -> None:
        """Make the linear measurement ``z = row . x`` available to :meth:`update` as ``name``."""
        self.rows[name] = np.asarray(row, dtype=float)
        self._H.clear()

    def ensure_spd(self) -> None:
        """Repair P if it is not numerically positive definite; NumericalFailure if impossible."""
        _, P, repaired = guarded_cholesky(self.P)
        if repaired:
            self.repairs += 1
            self.P = P

    def _propagate(self, dt: float) -> Tuple[np.ndarray, np.ndarray]:
        """(predicted mean, transition Jacobian) over dt."""
        F, u = self.transition(dt)
        return F @ self.x + u, F

    def _linearize(self, names) -> Tuple[np.ndarray, np.ndarray]:
        """(predicted measurements, H (m, n)) at the current state."""
        H = self._H.get(names)
        if H is None:
            H = self._H[names] = np.array([self.rows[name] for name in names])
        return H @ self.x, H

    def predict(self, dt: float, q_scale: QScale = 1.0) -> None:
        """x <- F x + u, P <- F P F^T + Q(dt) scaled by ``q_scale``."""
        self.x, F = self._propagate(dt)
        P = F @ self.P @ F.T + scaled_noise(self.Q_fn(dt), q_scale)
        self.P = 0.5 * (P + P.T)

    def update(self, names, z: np.ndarray, r: np.ndarray, gate: Optional[np.ndarray] = None
               ) -> Tuple[np.ndarray, np.ndarray, float]:
        """Fuse ``names`` (values ``z``, variances ``r``); gating and return value as
        :meth:`ankle_estimator.core.filters.ukf.FastUKF.update`."""
        zp, H = self._linearize(tuple(names))
        PHt = self.P @ H.T
        S = H @ PHt
        m = len(zp)
        S.flat[::m + 1] += r
        y = z - zp
        nis = y * y / S.flat[::m + 1]
        if gate is None:
            ok = np.ones(m, bool)
        else:
            ok = nis <= gate
            if not ok.all():
                if not ok.any():
                    return ok, nis, 0.0
                H, PHt, S, y, r = H[ok], PHt[:, ok], S[np.ix_(ok, ok)], y[ok], r[ok]
        SI = np.linalg.inv(S)
        K = PHt @ SI
        self.x = self.x + K @ y
        A = self._I - K @ H
        P = A @ self.P @ A.T + (K * r) @ K.T
        self.P = 0.5 * (P + P.T)
        return ok, nis, float(y @ SI @ y)

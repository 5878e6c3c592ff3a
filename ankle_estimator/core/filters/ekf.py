"""Extended Kalman filter core: the :class:`~ankle_estimator.core.filters.kf.KalmanFilter` with the
process and measurements linearized at the current estimate by their analytic Jacobians
(model.MeasurementFunction.jacobian, ProcessModel.jacobian). Joseph-form update.
"""
from typing import Callable, Dict, Tuple

import numpy as np

from .kf import KalmanFilter
from .model import MeasurementFunction


class ExtendedKalmanFilter(KalmanFilter):
    """``x_{k+1} = f(x_k, dt) + w``, ``z_i = h_i(x) + v_i``, linearized at the estimate."""

    def __init__(self, fx: Callable[[np.ndarray, float], np.ndarray],
                 jac_fx: Callable[[np.ndarray, float], np.ndarray],
                 Q_fn: Callable[[float], np.ndarray], x0: np.ndarray, P0: np.ndarray):
        super().__init__(transition=None, Q_fn=Q_fn, x0=x0, P0=P0)
        self.fx, self.jac_fx = fx, jac_fx
        self.functions: Dict[str, MeasurementFunction] = {}

    def register(self, name: str, fn: MeasurementFunction) -> None:
        """Make the (possibly nonlinear) measurement ``fn`` available to :meth:`update` as ``name``."""
        self.functions[name] = fn
        if fn.linear:
            super().register(name, fn.jacobian(self.x))
        else:
            self.rows.pop(name, None)
            self._H.clear()

    def _propagate(self, dt: float) -> Tuple[np.ndarray, np.ndarray]:
        return self.fx(self.x, dt), self.jac_fx(self.x, dt)

    def _linearize(self, names) -> Tuple[np.ndarray, np.ndarray]:
        if all(name in self.rows for name in names):
            return super()._linearize(names)
        fns = [self.functions[name] for name in names]
        zp = np.array([fn.h(self.x) for fn in fns], dtype=float)
        return zp, np.array([fn.jacobian(self.x) for fn in fns])

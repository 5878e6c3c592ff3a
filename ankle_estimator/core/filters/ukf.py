"""Unscented Kalman filter cores with named, per-step optional scalar measurements.

Two interchangeable backends with the same interface (``x``, ``P``, ``register``, ``predict``,
``update``, ``ensure_spd``):

* :class:`FastUKF` -- hand-written numpy, the default;
* :class:`FilterpyUKF` -- filterpy's ``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``,
  the reference and the test oracle: FastUKF equals it to 1e-9 on the same inputs.

Both follow filterpy's algorithm (the paper's Algorithm 1, with one difference that filterpy
makes and so do we: after the prediction the sigma points are drawn afresh from (x^-, P^-), so
the update's sigma points include Q). Per step the caller chooses which registered measurements
to fuse, each with its own variance R_t (the estimator's per-sensor default, overridable per
step), scales Q_t, and may add pseudo-measurements (e.g. an LSTM's F_z and theta) by
registering them under a name. Innovation gating is per measurement: the scalar NIS
``y_i^2 / S_ii`` against a threshold; the accepted ones are fused jointly.

Speed. The unscented transform of an affine map is exact (the weights reproduce mean and
covariance of any linear function of the sigma points), so FastUKF evaluates it in closed form
where the model says a function is affine: the prediction with ``transition`` (x <- F x + u,
P <- F P F^T + Q) and an update whose measurements all have a registered ``row`` (S = H P H^T +
R, P_xz = P H^T). Any nonlinear measurement in the batch (here the GRF moment r_cop * F_z), or a
process function without ``transition``, goes through the sigma points. Either way the numbers
equal filterpy's to 1e-9 (tested), at a fraction of the cost.

The covariance is factored by a guarded Cholesky (:func:`guarded_cholesky`): a matrix that is
not numerically positive definite is symmetrized and given the smallest diagonal jitter that
makes it so (counted in ``repairs``); if that fails, or anything is non-finite,
:class:`NumericalFailure` is raised and the estimator re-initializes from its prior.
"""
import math
from typing import Callable, Dict, Optional, Tuple, Union

import numpy as np

ProcessFn = Callable[[np.ndarray, float], np.ndarray]                # f(X (N, n), dt) -> (N, n)
TransitionFn = Callable[[float], Tuple[np.ndarray, np.ndarray]]      # dt -> (F, u): f(x) = F x + u
NoiseFn = Callable[[float], np.ndarray]                              # Q(dt) -> (n, n)
MeasFn = Callable[[np.ndarray], np.ndarray]                          # h(X (N, n)) -> (N,)
QScale = Union[float, np.ndarray]
UpdateResult = Tuple[np.ndarray, np.ndarray, float]                  # (accepted, NIS each, joint NIS)


class NumericalFailure(ArithmeticError):
    """The filter's state or covariance became unusable (non-finite, not positive definite)."""


def guarded_cholesky(A: np.ndarray) -> Tuple[np.ndarray, np.ndarray, bool]:
    """Lower Cholesky factor of the symmetric matrix ``A``.

    If ``A`` is not numerically positive definite, it is symmetrized and ``eps * diag(A)`` added,
    with the smallest eps in 1e-12, 1e-11, ..., 1e-3 that works. Returns ``(L, A_used, repaired)``.
    Raises :class:`NumericalFailure` when ``A`` is not finite or no jitter helps.
    """
    try:
        L = np.linalg.cholesky(A)
        # numpy returns NaN instead of raising for non-finite input; a NaN/Inf anywhere in the
        # lower triangle propagates into the last diagonal element
        if math.isfinite(L[-1, -1]):
            return L, A, False
    except np.linalg.LinAlgError:
        pass
    if not np.isfinite(A).all():
        raise NumericalFailure('covariance is not finite')
    S = 0.5 * (A + A.T)
    d = np.maximum(np.abs(np.diag(S)), np.finfo(float).tiny)
    for eps in 10.0 ** np.arange(-12.0, -2.0):
        B = S + np.diag(eps * d)
        try:
            return np.linalg.cholesky(B), B, True
        except np.linalg.LinAlgError:
            continue
    raise NumericalFailure('covariance is not positive definite')


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> Tuple[np.ndarray, np.ndarray, float]:
    """Van der Merwe's scaled sigma-point weights ``(Wm, Wc, n + lambda)``, as filterpy computes them."""
    lam = alpha ** 2 * (n + kappa) - n
    if not n + lam > 0:
        raise ValueError(f'UKF parameters give n + lambda = {n + lam} <= 0 (alpha={alpha}, kappa={kappa})')
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - alpha ** 2 + beta)
    return Wm, Wc, n + lam


def scaled_noise(Q: np.ndarray, q_scale: QScale) -> np.ndarray:
    """Q_t: ``Q * s`` for a scalar s, ``D Q D`` with ``D = diag(sqrt(s))`` for a per-state vector s."""
    if np.ndim(q_scale) == 0:
        return Q if q_scale == 1.0 else Q * float(q_scale)
    s = np.sqrt(np.asarray(q_scale, dtype=float))
    return Q * np.outer(s, s)


def scale_state(q_scale: QScale, n: int, index: int, factor: float) -> QScale:
    """``q_scale`` (scalar or per state, of ``n`` states) with state ``index`` times ``factor``;
    ``q_scale`` itself when the factor is 1."""
    if factor == 1.0:
        return q_scale
    scale = np.array(np.broadcast_to(np.asarray(q_scale, float), (n,)))
    scale[index] *= factor
    return scale


def _gate(y: np.ndarray, S: np.ndarray, gate: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray]:
    """(NIS y_i^2 / S_ii per measurement, accepted mask)."""
    nis = y * y / np.diagonal(S)
    return nis, (np.ones(len(y), bool) if gate is None else nis <= gate)


class _UKFBase:
    """Registry of named measurements shared by both backends."""

    def __init__(self, n: int, fx: ProcessFn, Q_fn: NoiseFn, alpha: float, beta: float, kappa: float):
        self.n = n
        self.fx, self.Q_fn = fx, Q_fn
        self.alpha, self.beta, self.kappa = alpha, beta, kappa
        self.Wm, self.Wc, self.c = merwe_weights(n, alpha, beta, kappa)
        self.h: Dict[str, MeasFn] = {}
        self.rows: Dict[str, np.ndarray] = {}
        self.repairs = 0

    def register(self, name: str, h: MeasFn, row: Optional[np.ndarray] = None) -> None:
        """Make measurement ``name`` with ``h(X (N, n)) -> (N,)`` available to :meth:`update`;
        ``row`` declares it linear, ``h(X) = X @ row``."""
        self.h[name] = h
        if row is not None:
            self.rows[name] = np.asarray(row, dtype=float)
        else:
            self.rows.pop(name, None)

    def step(self, dt: float, z: Dict[str, float], R: Dict[str, float], q_scale: QScale = 1.0,
             gate: Optional[float] = None) -> UpdateResult:
        """Predict over ``dt`` (skipped if dt <= 0), then fuse the registered measurements named
        in ``z`` jointly, with variances ``R[name]`` and an optional scalar NIS gate."""
        if dt > 0.0:
            self.predict(dt, q_scale)
        names = list(z)
        if not names:
            return np.ones(0, bool), np.zeros(0), 0.0
        return self.update(names, np.array([z[k] for k in names], float), np.array([R[k] for k in names], float),
                           None if gate is None else np.full(len(names), float(gate)))


class FastUKF(_UKFBase):
    """numpy UKF equal to filterpy's (see module docstring).

    ``transition``: optional ``dt -> (F, u)`` declaring ``fx`` affine (closed-form prediction).
    ``x`` and ``P`` may be assigned, not modified in place: the Cholesky factor of P is cached
    from the estimator's consistency check to the next sigma-point draw.
    """

    def __init__(self, n: int, fx: ProcessFn, Q_fn: NoiseFn, x0: np.ndarray, P0: np.ndarray,
                 alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0,
                 transition: Optional[TransitionFn] = None):
        super().__init__(n, fx, Q_fn, alpha, beta, kappa)
        self.transition = transition
        # sigma points = x + E @ L^T, L = chol((n + lambda) P): row 0 the mean, rows 1..n plus
        # the columns of L, rows n+1..2n minus them (filterpy's order)
        self._E = np.vstack([np.zeros(n), np.eye(n), -np.eye(n)])
        self._wc_col = self.Wc[:, None]
        self._plans: Dict[tuple, tuple] = {}
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)

    @property
    def P(self) -> np.ndarray:
        return self._P

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self._P = value
        self._L = None

    def register(self, name: str, h: MeasFn, row: Optional[np.ndarray] = None) -> None:
        super().register(name, h, row)
        self._plans.clear()

    def ensure_spd(self) -> None:
        """Factor (n + lambda) P now (repairing P if needed) and keep the factor for the next
        sigma-point draw; raises NumericalFailure if impossible."""
        if self._L is None:
            L, cP, repaired = guarded_cholesky(self.c * self._P)
            if repaired:
                self.repairs += 1
                self._P = cP / self.c
            self._L = L

    def _deviations(self) -> np.ndarray:
        """Sigma points minus x, (2n+1, n), drawn from (x, P)."""
        self.ensure_spd()
        return self._E @ self._L.T

    def predict(self, dt: float, q_scale: QScale = 1.0) -> None:
        """x, P <- unscented transform of f(., dt), plus Q(dt) scaled by ``q_scale``."""
        Q = scaled_noise(self.Q_fn(dt), q_scale)
        if self.transition is not None:
            F, u = self.transition(dt)
            self.x = F @ self.x + u
            self.P = F @ self._P @ F.T + Q
            return
        Xf = self.fx(self.x + self._deviations(), dt)
        x = self.Wm @ Xf
        Y = Xf - x
        self.x = x
        self.P = Y.T @ (self._wc_col * Y) + Q

    def _plan(self, names: tuple) -> tuple:
        """(H of all names if all are linear else None, columns and H of the linear ones,
        [(column, h)] of the others), cached per tuple of names."""
        plan = self._plans.get(names)
        if plan is None:
            lin = [j for j, name in enumerate(names) if name in self.rows]
            H_lin = np.array([self.rows[names[j]] for j in lin]) if lin else None
            other = [(j, self.h[name]) for j, name in enumerate(names) if name not in self.rows]
            plan = self._plans[names] = (H_lin if not other else None, lin, H_lin, other)
        return plan

    def update(self, names, z: np.ndarray, r: np.ndarray, gate: Optional[np.ndarray] = None) -> UpdateResult:
        """Fuse measurements ``names`` with values ``z`` and variances ``r`` (arrays, same order).

        A measurement whose NIS exceeds ``gate`` (per-measurement array; None = no gating) is
        left out. Returns ``(accepted mask, NIS per measurement, joint NIS of the accepted)``.
        """
        names = tuple(names)
        H, lin, H_lin, other = self._plan(names)
        m = len(names)
        if H is not None:                       # all linear: the exact transform in closed form
            Pxz = self._P @ H.T
            S = H @ Pxz
            zp = H @ self.x
        else:
            D = self._deviations()
            X = self.x + D
            Z = np.empty((X.shape[0], m))
            if lin:
                Z[:, lin] = X @ H_lin.T
            for j, h in other:
                Z[:, j] = h(X)
            zp = self.Wm @ Z
            dZ = Z - zp
            wdZ = self._wc_col * dZ
            S = dZ.T @ wdZ
            Pxz = D.T @ wdZ
        S.flat[::m + 1] += r
        y = z - zp
        nis, ok = _gate(y, S, gate)
        if not ok.all():
            if not ok.any():
                return ok, nis, 0.0
            S, y, Pxz = S[np.ix_(ok, ok)], y[ok], Pxz[:, ok]
        if len(y) == 1:                         # scalar: no matrix inverse
            s = S[0, 0]
            K = Pxz / s
            self.x = self.x + K[:, 0] * y[0]
            self.P = self._P - (K * s) @ K.T
            return ok, nis, float(y[0] * y[0] / s)
        SI = np.linalg.inv(S)
        K = Pxz @ SI
        self.x = self.x + K @ y
        self.P = self._P - K @ (S @ K.T)
        return ok, nis, float(y @ SI @ y)


class FilterpyUKF(_UKFBase):
    """The same interface on filterpy's ``UnscentedKalmanFilter`` + ``MerweScaledSigmaPoints``
    (sigma points for every prediction and update, per-sigma-point Python calls). filterpy is
    imported here, not with the module: it imports scipy.stats, ~1 s of start-up that the
    default backend does not need."""

    def __init__(self, n: int, fx: ProcessFn, Q_fn: NoiseFn, x0: np.ndarray, P0: np.ndarray,
                 alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0, transition=None):
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
        super().__init__(n, fx, Q_fn, alpha, beta, kappa)
        self.points = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
        self.kf = UnscentedKalmanFilter(dim_x=n, dim_z=1, dt=0.0, hx=None,
                                        fx=lambda s, dt: fx(s[None, :], dt)[0], points=self.points)
        self.x, self.P = x0, P0

    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @x.setter
    def x(self, value) -> None:
        self.kf.x = np.array(value, dtype=float)

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    @P.setter
    def P(self, value) -> None:
        self.kf.P = np.array(value, dtype=float)

    def ensure_spd(self) -> None:
        """As :meth:`FastUKF.ensure_spd` ((n + lambda) P is factored, P repaired if needed)."""
        _, cP, repaired = guarded_cholesky(self.c * self.kf.P)
        if repaired:
            self.repairs += 1
            self.P = cP / self.c

    def _redraw(self) -> None:
        """filterpy's post-prediction sigma points from the current (x, P), P repaired if needed."""
        self.ensure_spd()
        self.kf.sigmas_f = self.points.sigma_points(self.kf.x, self.kf.P)

    def predict(self, dt: float, q_scale: QScale = 1.0) -> None:
        """filterpy ``predict(dt)`` with Q_t = Q(dt) scaled by ``q_scale``."""
        self.ensure_spd()
        self.kf.Q = scaled_noise(self.Q_fn(dt), q_scale)
        try:
            self.kf.predict(dt)
        except np.linalg.LinAlgError:           # predicted P not positive definite
            self._redraw()

    def update(self, names, z: np.ndarray, r: np.ndarray, gate: Optional[np.ndarray] = None) -> UpdateResult:
        """As :meth:`FastUKF.update`; the fusion itself is filterpy's ``update``."""
        self._redraw()   # equals predict's own redraw; needed when no predict preceded
        names = list(names)
        Z = np.stack([self.h[name](self.kf.sigmas_f) for name in names], axis=1)
        zp = self.Wm @ Z
        dZ = Z - zp
        S = dZ.T @ (self.Wc[:, None] * dZ) + np.diag(r)
        nis, ok = _gate(z - zp, S, gate)
        if not ok.any():
            return ok, nis, 0.0
        hs = [self.h[name] for name, keep in zip(names, ok) if keep]
        self.kf.update(np.asarray(z, float)[ok], R=np.diag(np.asarray(r, float)[ok]),
                       hx=lambda s: np.array([h(s[None, :])[0] for h in hs]))
        return ok, nis, float(self.kf.y @ self.kf.SI @ self.kf.y)


def make_ukf(backend: str, n: int, fx: ProcessFn, Q_fn: NoiseFn, x0, P0, alpha: float, beta: float,
             kappa: float, transition: Optional[TransitionFn] = None):
    """The UKF core of the named backend: 'fast' (:class:`FastUKF`) or 'filterpy'
    (:class:`FilterpyUKF`, which ignores ``transition`` and always uses sigma points)."""
    cls = {'fast': FastUKF, 'filterpy': FilterpyUKF}.get(backend)
    if cls is None:
        raise ValueError(f"unknown UKF backend {backend!r} (use 'fast' or 'filterpy')")
    return cls(n, fx, Q_fn, x0, P0, alpha=alpha, beta=beta, kappa=kappa, transition=transition)

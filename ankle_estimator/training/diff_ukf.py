"""A differentiable torch UKF equal to the hybrid LSTM-UKF's numpy filter, for end-to-end training.

Same model as :mod:`ankle_estimator.core.filters` (state ``[theta, theta_dot, F_z, b_g, r_cop]`` and
the hybrid's LSTM angle error ``e``, the exact affine discretization over each step's dt,
measurements gyro, grf, acc_load, the theta prior, grf_torque) and the same per-step algorithm as ``FilterEstimator.step_with`` on the
``'fast'`` UKF backend, which :class:`~ankle_estimator.core.hybrid.HybridEstimator` runs:

1. predict ``x <- F x + u``, ``P <- F P F^T + Q_t`` (exact: the process model is affine);
2. joint update with the linear measurements (the sensors' gyro, grf, acc_load, theta prior
   and the LSTM's pseudo-measurements lstm_theta, lstm_grf), each gated by its scalar NIS;
3. the GRF moment ``torque.y = r_cop * F_z`` through the sigma points (scalar update, gated);
4. the physical bounds (plus ``F_z <= m acc_z`` while the force sensor is missing) as a clamp.

Batched over sequences ``(B, T)``, unrolled over time. A measurement that is absent or gated at a
step is masked out exactly (its row and column of the innovation covariance are replaced by
identity and its innovation by 0, so it contributes nothing). Gating decisions and the
"release after gate_max_consecutive gated samples" rule are taken on detached values, as
discrete choices. Sigma points use a guarded Cholesky (jitter added where the factorization
fails), so the covariance stays usable under autograd.

What the numpy estimator does and this does not: the online body-mass estimate (the mass is
given per sequence here), re-initialization on stamp gaps / numerical failure, and the
end-of-step SPD repair of P (on the inputs of the tests and training it never triggers).

The sensor side (validity checks, stuck detection, the acc_load variance, dt, Q_t, bounds) is
pure numpy and done once per trial by :func:`filter_inputs`; only the pseudo-measurements built
by :func:`hybrid_pseudo_measurements` from the LSTM's outputs carry gradients.
"""
import math
from dataclasses import dataclass, fields

import numpy as np
import torch

from ankle_estimator.contract import G
from ankle_estimator.core.filters.model import GRF_Z, R_COP, THETA, THETA_DOT, GYRO_BIAS, FilterConfig, ProcessModel
from ankle_estimator.core.filters.estimators import chi2_quantile_1dof
from ankle_estimator.core.filters.ukf import merwe_weights
from ankle_estimator.core.hybrid import DT_RANGE_S, NOMINAL_DT_S, THETA_ERROR, HybridConfig, lstm_angle_error

#: Linear measurements of the joint update, in FilterEstimator's order; the last two are the
#: LSTM's pseudo-measurements.
LINEAR_NAMES = ('gyro', 'grf', 'acc_load', 'theta_prior', 'lstm_theta', 'lstm_grf')
N_SENSOR_LINEAR = 4
_ROWS = {'gyro': (THETA_DOT, GYRO_BIAS), 'grf': (GRF_Z,), 'acc_load': (GRF_Z,), 'theta_prior': (THETA,),
         'lstm_theta': (THETA, THETA_ERROR), 'lstm_grf': (GRF_Z,)}


@dataclass
class FilterInputs:
    """Everything the filter needs per step except the LSTM's pseudo-measurements; numpy
    arrays with a leading batch axis ``B`` and time axis ``T``.

    F (B,T,n,n), u (B,T,n), Q (B,T,n,n) (n = 6 states): the step's transition and Q_t (q-scaled; identity, 0
    and 0 at a step without prediction, e.g. the first); z_lin, r_lin, m_lin (B,T,4): gyro, grf, acc_load, theta prior value,
    variance and presence; z_tq, r_tq, m_tq (B,T): the GRF moment; hi_grf (B,T): upper bound of
    F_z [N]; grf_missing (B,T): the force reading is absent (the hybrid's lstm_grf switch);
    inflate_dt (B,T): the hybrid's dt for the variance inflation [s]; weight (B,): m g [N].
    """
    F: np.ndarray
    u: np.ndarray
    Q: np.ndarray
    z_lin: np.ndarray
    r_lin: np.ndarray
    m_lin: np.ndarray
    z_tq: np.ndarray
    r_tq: np.ndarray
    m_tq: np.ndarray
    hi_grf: np.ndarray
    grf_missing: np.ndarray
    inflate_dt: np.ndarray
    weight: np.ndarray

    @staticmethod
    def stack(items) -> 'FilterInputs':
        """Concatenate along the batch axis (all items must have the same T)."""
        return FilterInputs(**{f.name: np.concatenate([getattr(i, f.name) for i in items])
                               for f in fields(FilterInputs)})

    def window(self, start: int, stop: int) -> 'FilterInputs':
        """Time steps ``start:stop`` (the first one is not predicted: the filter starts there)."""
        out = FilterInputs(**{f.name: (getattr(self, f.name) if f.name == 'weight'
                                       else getattr(self, f.name)[:, start:stop].copy())
                              for f in fields(FilterInputs)})
        out.F[:, 0], out.u[:, 0], out.Q[:, 0] = np.eye(self.F.shape[-1]), 0.0, 0.0
        out.inflate_dt[:, 0] = NOMINAL_DT_S
        return out


class _Validator:
    """FilterEstimator._valid: range check, then ``stuck_repeats`` bit-identical values = stuck."""

    def __init__(self, repeats: int):
        self.repeats, self.last, self.count = repeats, None, 0

    def __call__(self, value, lo: float, hi: float):
        if value is None:
            return None
        value = float(value)
        if not (math.isfinite(value) and lo <= value <= hi):
            return None
        self.count = self.count + 1 if value == self.last else 1
        self.last = value
        return None if self.count >= self.repeats else value


def filter_inputs(trial, cfg: FilterConfig, body_mass_kg: float, hybrid: HybridConfig) -> FilterInputs:
    """:class:`FilterInputs` (B = 1) of an ankle_sim Trial, as the UKF of a hybrid with ``cfg`` and
    ``hybrid`` sees it with the body mass ``body_mass_kg`` [kg] known. The trial's stamps must
    increase by 1e-4..max_gap_s."""
    n = trial.n
    stamps = np.asarray(trial.stamp, float)
    steps = np.diff(stamps)
    if n < 2 or not (steps > 0).all() or (steps > cfg.max_gap_s).any():
        raise ValueError('trial stamps must increase by less than max_gap_s at every sample')
    model = ProcessModel(cfg, (lstm_angle_error(hybrid),))
    z_lin, r_lin = np.zeros((n, N_SENSOR_LINEAR)), np.ones((n, N_SENSOR_LINEAR))
    m_lin = np.zeros((n, N_SENSOR_LINEAR), bool)
    z_tq, r_tq, m_tq = np.zeros(n), np.ones(n), np.zeros(n, bool)
    k = model.n
    F, u, Q = np.tile(np.eye(k), (n, 1, 1)), np.zeros((n, k)), np.zeros((n, k, k))
    hi_grf = np.full(n, cfg.grf_max_n)
    grf_missing = np.zeros(n, bool)
    checks = {s: _Validator(cfg.stuck_repeats) for s in ('gyro', 'acc', 'grf', 'grf_torque')}
    q_drop = np.ones(k)
    q_drop[GRF_Z] = hybrid.q_grf_dropout_scale
    s, mass = cfg.load_share, body_mass_kg
    for i in range(n):
        imu, pub = bool(trial.imu_published[i]), bool(trial.grf_published[i])
        gyro = checks['gyro'](trial.gyro_y[i] if imu else None, -cfg.gyro_abs_max, cfg.gyro_abs_max)
        acc = checks['acc'](trial.acc_z[i] if imu else None, -cfg.acc_abs_max, cfg.acc_abs_max)
        grf = checks['grf'](trial.grf_z[i] if pub else None, *cfg.grf_valid_n)
        torque = checks['grf_torque'](trial.grf_torque_y[i] if pub else None,
                                      -cfg.grf_torque_abs_max, cfg.grf_torque_abs_max)
        grf_missing[i] = not (pub and math.isfinite(trial.grf_z[i]))
        if gyro is not None:
            z_lin[i, 0], r_lin[i, 0], m_lin[i, 0] = gyro, cfg.gyro_std ** 2, True
        if grf is not None:
            z_lin[i, 1], r_lin[i, 1], m_lin[i, 1] = grf, cfg.grf_std ** 2, True
        if acc is not None:
            z_lin[i, 2], m_lin[i, 2] = s * mass * acc, True
            r_lin[i, 2] = (cfg.load_share_std * mass * max(acc, 0.0)) ** 2 + (s * mass * cfg.acc_std) ** 2
            if grf is None:
                hi_grf[i] = min(cfg.grf_max_n, max(0.0, mass * (acc + cfg.acc_bound_sigmas * cfg.acc_std)))
        if torque is not None:
            z_tq[i], r_tq[i], m_tq[i] = torque, cfg.grf_torque_std ** 2, True
        if i > 0:
            dt = stamps[i] - stamps[i - 1]
            Fi, ui = model.transition(dt)
            F[i], u[i] = Fi, ui
            q = q_drop if grf_missing[i] else np.ones(k)
            Q[i] = model.noise(dt) * np.sqrt(np.outer(q, q))
            if math.isfinite(cfg.theta_prior_density):
                z_lin[i, 3], r_lin[i, 3], m_lin[i, 3] = cfg.theta_eq_rad, cfg.theta_prior_density / dt, True
    inflate = np.r_[NOMINAL_DT_S, np.where((steps >= DT_RANGE_S[0]) & (steps <= DT_RANGE_S[1]), steps,
                                           NOMINAL_DT_S)]
    arrays = dict(F=F, u=u, Q=Q, z_lin=z_lin, r_lin=r_lin, m_lin=m_lin, z_tq=z_tq,
                  r_tq=r_tq, m_tq=m_tq, hi_grf=hi_grf, grf_missing=grf_missing, inflate_dt=inflate)
    return FilterInputs(weight=np.array([mass * G]), **{k: v[None] for k, v in arrays.items()})


def hybrid_pseudo_measurements(theta, var_theta, grf_bw, var_grf_bw, inputs: FilterInputs, hybrid_config):
    """The hybrid's pseudo-measurements (HybridEstimator.step) from the LSTM's physical outputs.

    ``theta`` [rad], ``var_theta`` [rad^2], ``grf_bw`` [BW], ``var_grf_bw`` [BW^2]: tensors (B, T)
    (the LSTM's mean and variance, variance calibration included). Returns ``(z, r, mask)`` of
    (lstm_theta, lstm_grf), each (B, T, 2): the angle plus the calibration offset with
    ``R = theta_r_scale * max(tau_theta/dt, 1) * max(var, floor)``, always; F_z =
    ``max(grf_bw, 0) * m g`` [N] with its inflated variance [N^2], while the force is missing.
    """
    cfg = hybrid_config
    dt = torch.as_tensor(inputs.inflate_dt, dtype=theta.dtype)
    weight = torch.as_tensor(inputs.weight, dtype=theta.dtype)[:, None]
    c_theta = cfg.theta_r_scale * torch.clamp(cfg.theta_corr_time_s / dt, min=1.0)
    c_grf = cfg.grf_r_scale * torch.clamp(cfg.grf_corr_time_s / dt, min=1.0)
    z = torch.stack([theta + cfg.theta_offset_rad, torch.clamp(grf_bw, min=0.0) * weight], -1)
    r = torch.stack([c_theta * torch.clamp(var_theta, min=cfg.min_variance_theta),
                     c_grf * torch.maximum(var_grf_bw * weight ** 2, cfg.min_variance_grf_bw * weight ** 2)], -1)
    mask = torch.stack([torch.ones_like(dt, dtype=torch.bool), torch.as_tensor(inputs.grf_missing)], -1)
    return z, r, mask


def guarded_cholesky(A: torch.Tensor) -> torch.Tensor:
    """Lower Cholesky factors of the batch ``A`` (B, n, n); where one fails, ``A`` is symmetrized
    and ``eps * diag(A)`` added with the smallest eps in 1e-12 ... 1e-3 that works (as the numpy
    filter does). Raises ArithmeticError if nothing helps."""
    L, info = torch.linalg.cholesky_ex(A)
    if not bool((info != 0).any()):
        return L
    S = 0.5 * (A + A.transpose(-1, -2))
    d = torch.diagonal(S, dim1=-2, dim2=-1).abs().clamp_min(torch.finfo(A.dtype).tiny)
    for eps in 10.0 ** np.arange(-12.0, -2.0):
        bad = (info != 0)[:, None, None]
        A_try = torch.where(bad, S + torch.diag_embed(eps * d), A)
        L, info = torch.linalg.cholesky_ex(A_try)
        if not bool((info != 0).any()):
            return L
    raise ArithmeticError('covariance is not positive definite')


class DiffUKF:
    """The hybrid's UKF as a differentiable torch function over batches of sequences.

    ``cfg``: the hybrid's :class:`FilterConfig` (see hybrid.hybrid_filter_config); ``hybrid``: its
    :class:`~ankle_estimator.core.hybrid.HybridConfig` (the LSTM angle error state).
    """

    def __init__(self, cfg: FilterConfig, hybrid: HybridConfig, dtype=torch.float64):
        self.cfg, self.dtype = cfg, dtype
        model = ProcessModel(cfg, (lstm_angle_error(hybrid),))
        self.n = n = model.n
        Wm, Wc, self.c = merwe_weights(n, cfg.alpha, cfg.beta, cfg.kappa)
        self.Wm = torch.as_tensor(Wm, dtype=dtype)
        self.Wc = torch.as_tensor(Wc, dtype=dtype)
        self.E = torch.as_tensor(np.vstack([np.zeros(n), np.eye(n), -np.eye(n)]), dtype=dtype)
        H = np.zeros((len(LINEAR_NAMES), n))
        for j, name in enumerate(LINEAR_NAMES):
            H[j, list(_ROWS[name])] = 1.0
        self.H = torch.as_tensor(H, dtype=dtype)
        self.gate = chi2_quantile_1dof(cfg.gate_probability) if cfg.gate_probability < 1.0 else math.inf
        lo, hi = model.bounds()
        self.lo, self.hi = torch.as_tensor(lo, dtype=dtype), torch.as_tensor(hi, dtype=dtype)
        x0, P0 = model.prior()
        self.x0, self.P0 = torch.as_tensor(x0, dtype=dtype), torch.as_tensor(P0, dtype=dtype)

    def run(self, inputs: FilterInputs, z_pseudo: torch.Tensor, r_pseudo: torch.Tensor,
            m_pseudo: torch.Tensor, grad_from: int = 0):
        """Filter all T steps from the prior; returns ``(x (B,T,n), P (B,T,n,n))`` after each step.

        ``z_pseudo, r_pseudo, m_pseudo`` (B,T,2): lstm_theta and lstm_grf (value, variance,
        present), e.g. from :func:`hybrid_pseudo_measurements`. Steps before ``grad_from`` run
        without autograd (a warm-up whose gradient is not wanted: truncated backpropagation).
        """
        B, T = inputs.grf_missing.shape
        t = {k: torch.as_tensor(getattr(inputs, k), dtype=self.dtype)
             for k in ('F', 'u', 'Q', 'z_lin', 'r_lin', 'z_tq', 'r_tq')}
        z_lin = torch.cat([t['z_lin'], z_pseudo.to(self.dtype)], -1)
        r_lin = torch.cat([t['r_lin'], r_pseudo.to(self.dtype)], -1)
        m_lin = torch.cat([torch.as_tensor(inputs.m_lin), m_pseudo.to(torch.bool)], -1)
        m_tq = torch.as_tensor(inputs.m_tq)
        present_all = torch.cat([m_lin, m_tq[..., None]], -1)
        hi = self.hi.expand(B, T, self.n).clone()
        hi[..., GRF_Z] = torch.clamp(torch.as_tensor(inputs.hi_grf, dtype=self.dtype), max=float(self.hi[GRF_Z]))
        FT = t['F'].transpose(-1, -2)
        x = self.x0.expand(B, self.n).clone()
        P = self.P0.expand(B, self.n, self.n).clone()
        in_row = torch.zeros(B, len(LINEAR_NAMES) + 1, dtype=torch.long)
        released_always = torch.tensor([name == 'theta_prior' for name in LINEAR_NAMES] + [False])
        xs, Ps = [], []
        grad = torch.is_grad_enabled()
        for k in range(T):
            with torch.set_grad_enabled(grad and k >= grad_from):
                if k == grad_from and k > 0:
                    x, P = x.detach(), P.detach()
                x = (x[:, None, :] @ FT[:, k])[:, 0] + t['u'][:, k]
                P = t['F'][:, k] @ P @ FT[:, k] + t['Q'][:, k]
                released = released_always | (in_row >= self.cfg.gate_max_consecutive)
                x, P, ok = self._linear_update(x, P, z_lin[:, k], r_lin[:, k], m_lin[:, k], released[:, :-1])
                x, P, ok_tq = self._torque_update(x, P, t['z_tq'][:, k], t['r_tq'][:, k], m_tq[:, k],
                                                  released[:, -1])
                present = present_all[:, k]
                rejected = present & ~torch.cat([ok, ok_tq[:, None]], -1)
                in_row = torch.where(rejected, in_row + 1, in_row * ~present)
                x = torch.minimum(torch.maximum(x, self.lo), hi[:, k])
                xs.append(x)
                Ps.append(P)
        return torch.stack(xs, 1), torch.stack(Ps, 1)

    def _linear_update(self, x, P, z, r, present, released):
        """Joint update with the gated subset of the present linear measurements."""
        H = self.H
        Pxz = P @ H.T                                     # (B, n, M)
        S = H @ Pxz + torch.diag_embed(r)                 # (B, M, M)
        y = z - x @ H.T
        with torch.no_grad():
            nis = y * y / torch.diagonal(S, dim1=-2, dim2=-1)
            ok = present & (released | (nis <= self.gate))
        a = ok.to(self.dtype)
        S_used = S * (a[:, :, None] * a[:, None, :]) + torch.diag_embed(1.0 - a)
        y_used = torch.where(ok, y, torch.zeros_like(y))
        Pxz_used = Pxz * a[:, None, :]
        K = torch.linalg.solve(S_used, Pxz_used.transpose(-1, -2)).transpose(-1, -2)
        x = x + (K @ y_used[..., None])[..., 0]
        P = P - K @ S_used @ K.transpose(-1, -2)
        return x, P, ok

    def _torque_update(self, x, P, z, r, present, released):
        """Scalar sigma-point update with ``torque.y = r_cop * F_z`` where present and not gated."""
        if not bool(present.any()):
            return x, P, present
        L = guarded_cholesky(self.c * P)
        D = self.E @ L.transpose(-1, -2)                  # (B, 2n+1, n)
        X = x[:, None, :] + D
        Z = X[..., R_COP] * X[..., GRF_Z]                 # (B, 2n+1)
        zp = Z @ self.Wm
        dZ = Z - zp[:, None]
        s = (self.Wc * dZ * dZ).sum(-1) + r
        Pxz = (D * (self.Wc * dZ)[..., None]).sum(1)      # (B, n)
        y = z - zp
        with torch.no_grad():
            ok = present & (released | (y * y / s <= self.gate))
        K = Pxz / s[:, None]
        a = ok.to(self.dtype)
        x = x + K * (a * y)[:, None]
        P = P - (a * s)[:, None, None] * (K[:, :, None] * K[:, None, :])
        return x, P, ok

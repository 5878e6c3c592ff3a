"""The ankle model shared by the KF, EKF and UKF: state, process model, measurement functions,
their Jacobians, and the :class:`FilterConfig` holding every tunable number.

State ``x`` (SI units)::

    0  theta      ankle angle [rad], dorsiflexion +
    1  theta_dot  ankle angular velocity [rad/s]
    2  grf_z      vertical GRF under the instrumented foot F_z [N]
    3  gyro_bias  constant offset b_g of the gyro [rad/s]
    4  r_cop      centre-of-pressure lever arm about the ankle [m] (tau_ext = r_cop * F_z)

Why the two extensions: the gyro has a constant bias, which integrated into theta is a drift of
b_g*t, so it is a state; r_cop is a state so that the GRF moment ``torque.y = r_cop * F_z`` is a
measurement in its own right (the model's one nonlinearity, where the KF, EKF and UKF differ)
and so that the ankle torque keeps an estimate between loaded samples.

Process model. The paper's ankle dynamics ``I*theta'' + b*theta' + k*theta = tau_act + tau_ext``
with ``tau_ext = r_cop*F_z`` cannot be propagated as it stands: the actuator/muscle moment tau_act
is unknown, and in stance it nearly cancels tau_ext (tau_act ~ -tau_ext, because the foot's
inertia I ~ 0.03 kg m^2 is tiny: the whole 100 N m of tau_ext alone would accelerate the foot at
~3000 rad/s^2, while the real |theta''| stays below ~100 rad/s^2). So the net torque
``tau_act + tau_ext - b*theta' - k*theta = I*theta''`` is the unknown input, modelled as white
noise; what the physics leaves is kinematics plus weak priors:

* theta' = theta_dot (- (theta - theta_eq)/T_theta, an optional leak, off by default);
* theta_dot' = -theta_dot/T_v + w_a  -- Gauss-Markov rate: the unknown net torque / I as white
  noise w_a (spectral density q_theta_dot); the rate reverts to zero (a gait's mean rate is 0);
* F_z' = w_F  -- random walk; the force sensor (when it works) pins it, the accelerometer bounds it;
* b_g' = w_b  -- slow random walk;
* r_cop' = -(r_cop - r_mean)/T_r + w_r  -- Gauss-Markov around the mid-foot; it is unobservable
  while the foot is unloaded, so the reversion keeps its variance bounded.

The ankle angle has no absolute measurement in these sensors, only its rate. The estimators
therefore add a weak prior as a pseudo-measurement ``theta = theta_eq`` at every step with
variance ``S_theta / dt`` (a continuous-time measurement of spectral density S_theta, so its
weight does not depend on the sample rate). It couples theta to the bias: a wrong b_g makes the
integrated angle drift away from theta_eq, which the prior sees, so b_g becomes observable
without an angle sensor. In the steady state this is a complementary filter: theta follows the
integrated gyro at gait frequencies and is pulled to theta_eq only on time scales of seconds.
Its price is a constant offset (the gait's mean angle, the prosthesis alignment), which these
sensors cannot observe anyway (hence the offset-free figure); the hybrid's LSTM theta
pseudo-measurement anchors it instead.

All of it is linear, so the exact discretization over the actual ``dt`` between two stamps has
a closed form (:meth:`ProcessModel.transition`, :meth:`ProcessModel.noise`; checked against the
Van Loan matrix exponential in the tests). Nothing assumes a fixed rate.

Measurements (scalar, each optional at each step; ``MEASUREMENTS`` maps name -> h, Jacobian):

* ``gyro``: gyro_y = theta_dot + b_g.
* ``grf``: grf_z = F_z.
* ``grf_torque``: torque.y = r_cop * F_z (bilinear). The KF uses ``r_cop`` instead: the converted
  measurement torque.y / grf_z, which is linear in the state.
* ``acc_load``: the accelerometer. ``m*acc_z = F_inst + F_other`` carries both legs' load, so it is
  NOT F_z: in double support the other leg carries part of it, in the instrumented leg's swing all
  of it. It is used twice: (1) as a weak "equal share" pseudo-measurement ``F_z ~ s*m*acc_z`` with
  a standard deviation ``sigma_s*m*acc_z`` that covers the unknown share (it matters only while
  the force sensor is missing, and even then is only a half-body-weight guess); (2) as a hard
  upper bound ``F_z <= m*acc_z`` (F_other >= 0) applied with the physical bounds while the force
  sensor is missing (informative in flight phases, where acc_z ~ 0).
* ``theta``: an absolute angle (no sensor here; the hybrid's LSTM pseudo-measurement).

Extra states: a user of the model may append first-order Gauss-Markov states
(:class:`MarkovState`, ``x' = -x/T + w``, zero mean, stationary standard deviation sigma) for
errors that are correlated in time, e.g. the slow part of the LSTM angle's error in the hybrid.
:class:`ProcessModel` then covers the longer state (``n``, its ``prior`` and ``bounds``) and
:func:`widen` lifts the measurement functions to it (they do not see the extra states).
"""
import math
from dataclasses import dataclass, fields
from typing import Callable, Dict, NamedTuple, Sequence

import numpy as np

STATE_NAMES = ('theta', 'theta_dot', 'grf_z', 'gyro_bias', 'r_cop')
#: The body mass the filters assume until their online estimate has converged [kg].
POPULATION_MASS_KG = 70.0
N_STATE = len(STATE_NAMES)
THETA, THETA_DOT, GRF_Z, GYRO_BIAS, R_COP = range(N_STATE)


class MarkovState(NamedTuple):
    """An extra state ``x' = -x/time_s + w`` (first-order Gauss-Markov, zero mean), with the
    stationary standard deviation ``std`` (its prior, too)."""
    time_s: float     # correlation time T [s]
    std: float        # stationary standard deviation sigma [unit of the state]


@dataclass
class FilterConfig:
    """Every tunable number of the model-based filters, with units. Defaults are chosen for the
    simulator's sensors (see docs/estimators_filters.md); load from a node's YAML with
    :meth:`from_dict`.
    """
    # --- process model ----------------------------------------------------------------------
    theta_eq_rad: float = 0.0           # equilibrium angle the weak priors pull toward [rad]
    theta_prior_density: float = 0.005   # S_theta of the pseudo-measurement theta = theta_eq, R = S/dt
                                        # [rad^2 s] (inf = off)
    theta_leak_time_s: float = math.inf  # T_theta of the leak (inf = pure integral) [s]
    theta_dot_time_s: float = 0.5       # T_v, mean-reversion time of theta_dot [s]
    r_cop_mean_m: float = 0.05          # r_mean, resting lever arm [m]
    r_cop_time_s: float = 0.5           # T_r [s]
    q_theta: float = 1e-6               # theta kinematic model error [rad^2/s]
    q_theta_dot: float = 50.0           # net ankle torque / I as white noise [rad^2/s^3]
    q_grf: float = 3e6                  # F_z random walk [N^2/s]
    q_gyro_bias: float = 1e-6           # bias random walk [(rad/s)^2/s]
    q_r_cop: float = 0.02               # lever-arm noise [m^2/s] (stationary std 0.07 m)
    q_theta_dot_adapt_time_s: float = 0.5  # time constant of the adaptation of q_theta_dot [s]
    q_theta_dot_adapt_max: float = 20.0    # its largest scale (1 = no adaptation) [1]
    # --- ankle mechanics, for the published torque (I*theta'' is neglected) -------------------
    ankle_damping_nms: float = 0.5      # b [N m s/rad], the simulated cohort's mean
    ankle_stiffness_nm: float = 10.0    # k [N m/rad], the simulated cohort's mean
    # --- measurement noise (standard deviations) -----------------------------------------------
    gyro_std: float = 0.025             # [rad/s]
    acc_std: float = 0.08               # [m/s^2]
    grf_std: float = 3.5                # [N]
    grf_torque_std: float = 0.3         # [N m]
    load_share: float = 0.5             # s, instrumented leg's assumed share of m*acc_z [1]
    load_share_std: float = 0.35        # sigma_s, uncertainty of that share [1]
    acc_bound_sigmas: float = 3.0       # margin of the F_z <= m*acc_z bound [acc_std*m units]
    # --- body mass -----------------------------------------------------------------------------
    body_mass_kg: float = None          # None = estimate online from grf_z / acc_z
    prior_body_mass_kg: float = None    # used until the online estimate has converged [kg]; None =
    #                                     POPULATION_MASS_KG, or for the hybrid its LSTM's training-cohort mean
    # --- prior (initial state and its standard deviations) -------------------------------------
    prior_std: tuple = (0.15, 1.0, 600.0, 0.02, 0.08)   # per state, units of STATE_NAMES
    # --- physical bounds, enforced after every step --------------------------------------------
    theta_bounds_rad: tuple = (-0.7, 0.6)
    theta_dot_max: float = 20.0         # |theta_dot| [rad/s]
    grf_max_n: float = 6000.0           # F_z in [0, grf_max_n] [N]
    gyro_bias_max: float = 0.5          # |b_g| [rad/s]
    r_cop_bounds_m: tuple = (-0.10, 0.30)
    # --- input validation (beyond these a value is absurd and rejected) -----------------------
    gyro_abs_max: float = 35.0          # 2000 deg/s gyro range [rad/s]
    acc_abs_max: float = 160.0          # 16 g accelerometer range [m/s^2]
    grf_valid_n: tuple = (-500.0, 10000.0)
    grf_torque_abs_max: float = 1000.0  # [N m]
    r_cop_min_load_n: float = 50.0      # torque.y/grf_z only above this load [N]
    stuck_repeats: int = 10             # this many bit-identical values in a row = stuck sensor
    # --- innovation gating ---------------------------------------------------------------------
    gate_probability: float = 0.9999    # chi^2(1) quantile of the per-sensor NIS gate
    gate_max_consecutive: int = 10      # after this many gated samples in a row, accept again
    # --- time ----------------------------------------------------------------------------------
    max_gap_s: float = 0.5              # a larger gap between stamps re-initializes [s]
    max_backstep_s: float = 0.05        # a stamp further back re-initializes; less is jitter [s]
    # --- UKF sigma points (filterpy MerweScaledSigmaPoints) ------------------------------------
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    ukf_backend: str = 'fast'           # 'fast' (numpy FastUKF) or 'filterpy'

    @classmethod
    def from_dict(cls, values: dict) -> 'FilterConfig':
        """Build from a mapping (e.g. node parameters); unknown keys raise ValueError naming them."""
        reject_unknown_fields(cls, values, 'filter')
        cfg = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise ValueError naming the first parameter that makes no sense."""
        for f in fields(self):
            value, default = getattr(self, f.name), f.default
            if f.name in ('body_mass_kg', 'prior_body_mass_kg'):
                ok = value is None or _is_number(value)
            elif isinstance(default, tuple):
                ok = isinstance(value, tuple) and len(value) == len(default) and all(map(_is_number, value))
            elif isinstance(default, str):
                ok = isinstance(value, str)
            else:
                ok = _is_number(value) and (isinstance(value, int) or not isinstance(default, int))
            if not ok:
                raise ValueError(f'filter parameter {f.name} has the wrong type or shape: {value!r}')
        positive = ('theta_prior_density', 'theta_dot_time_s', 'r_cop_time_s', 'theta_leak_time_s', 'gyro_std',
                    'acc_std', 'grf_std', 'grf_torque_std', 'load_share_std',
                    'max_gap_s', 'max_backstep_s', 'alpha', 'theta_dot_max', 'grf_max_n', 'gyro_bias_max',
                    'stuck_repeats', 'q_theta_dot_adapt_time_s')
        optional = tuple(name for name in ('body_mass_kg', 'prior_body_mass_kg') if getattr(self, name) is not None)
        for name in positive + optional:
            if not getattr(self, name) > 0:
                raise ValueError(f'filter parameter {name} must be > 0, got {getattr(self, name)!r}')
        for name in ('q_theta', 'q_theta_dot', 'q_grf', 'q_gyro_bias', 'q_r_cop', 'gate_max_consecutive'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'filter parameter {name} must be >= 0, got {getattr(self, name)!r}')
        if not self.q_theta_dot_adapt_max >= 1.0:
            raise ValueError(f'filter parameter q_theta_dot_adapt_max must be >= 1, got {self.q_theta_dot_adapt_max!r}')
        if not all(s > 0 for s in self.prior_std):
            raise ValueError(f'filter parameter prior_std must be > 0 everywhere, got {self.prior_std!r}')
        for name in ('theta_bounds_rad', 'r_cop_bounds_m', 'grf_valid_n'):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f'filter parameter {name} needs lower < upper, got {(lo, hi)!r}')
        check_ranges(self, FILTER_RANGES, 'filter')
        if not 0.0 < self.gate_probability <= 1.0:
            raise ValueError(f'filter parameter gate_probability must be in (0, 1], got {self.gate_probability!r}')
        if self.theta_leak_time_s == self.theta_dot_time_s:
            raise ValueError('filter parameters theta_leak_time_s and theta_dot_time_s must differ')
        if self.ukf_backend not in ('fast', 'filterpy'):
            raise ValueError(f"filter parameter ukf_backend must be 'fast' or 'filterpy', got {self.ukf_backend!r}")

    # --- derived ---------------------------------------------------------------------------------
    def prior(self) -> tuple:
        """(x0, P0) that every (re-)initialization starts from."""
        x0 = np.array([self.theta_eq_rad, 0.0, 0.0, 0.0, self.r_cop_mean_m])
        return x0, np.diag(np.square(np.asarray(self.prior_std, dtype=float)))

    def lower_upper(self) -> tuple:
        """(lo, hi) physical bounds per state."""
        lo = np.array([self.theta_bounds_rad[0], -self.theta_dot_max, 0.0, -self.gyro_bias_max,
                       self.r_cop_bounds_m[0]])
        hi = np.array([self.theta_bounds_rad[1], self.theta_dot_max, self.grf_max_n, self.gyro_bias_max,
                       self.r_cop_bounds_m[1]])
        return lo, hi


#: What a FilterConfig field may be: (lowest, highest), inclusive, for a number or for every
#: element of a tuple (``prior_std``: one range per state); ``inf`` where it means "off". The
#: physical plausibility of a setting, beyond which it is a typo or a unit error (rad vs deg,
#: g vs kg); the type and the > 0 / lower < upper checks of :meth:`FilterConfig.validate` stay.
FILTER_RANGES = {
    'theta_eq_rad': (-1.0, 1.0), 'theta_prior_density': (1e-9, math.inf),
    'theta_leak_time_s': (1e-3, math.inf), 'theta_dot_time_s': (1e-3, 1e3),
    'r_cop_mean_m': (-0.1, 0.3), 'r_cop_time_s': (1e-3, 1e3),
    'q_theta': (0.0, 1.0), 'q_theta_dot': (0.0, 1e6), 'q_grf': (0.0, 1e10),
    'q_gyro_bias': (0.0, 1.0), 'q_r_cop': (0.0, 10.0),
    'q_theta_dot_adapt_time_s': (1e-3, 1e3), 'q_theta_dot_adapt_max': (1.0, 1e6),
    'ankle_damping_nms': (0.0, 100.0), 'ankle_stiffness_nm': (0.0, 1e4),
    'gyro_std': (1e-6, 10.0), 'acc_std': (1e-6, 100.0), 'grf_std': (1e-3, 1e4),
    'grf_torque_std': (1e-4, 1e3), 'load_share': (0.0, 1.0), 'load_share_std': (1e-3, 10.0),
    'acc_bound_sigmas': (0.0, 100.0),
    'body_mass_kg': (20.0, 300.0), 'prior_body_mass_kg': (20.0, 300.0),
    'prior_std': ((1e-6, 10.0), (1e-6, 100.0), (1e-3, 1e5), (1e-6, 10.0), (1e-6, 10.0)),
    'theta_bounds_rad': (-math.pi, math.pi), 'theta_dot_max': (0.0, 100.0),
    'grf_max_n': (0.0, 1e5), 'gyro_bias_max': (0.0, 10.0), 'r_cop_bounds_m': (-1.0, 1.0),
    'gyro_abs_max': (0.0, 1e3), 'acc_abs_max': (0.0, 1e4), 'grf_valid_n': (-1e5, 1e5),
    'grf_torque_abs_max': (0.0, 1e5), 'r_cop_min_load_n': (0.0, 1e4),
    'stuck_repeats': (2, 1_000_000),       # 1 would call every value stuck
    'gate_probability': (0.0, 1.0), 'gate_max_consecutive': (0, 1_000_000),
    'max_gap_s': (0.0, 86400.0), 'max_backstep_s': (0.0, 86400.0),
    'alpha': (1e-4, 10.0), 'beta': (0.0, 10.0), 'kappa': (0.0, 10.0),
}


def check_ranges(config, ranges: dict, what: str) -> None:
    """ValueError naming the first field of ``config`` (a dataclass) outside ``ranges`` (field
    -> (lo, hi), or a tuple of those for a tuple field); None values (= unset) are not checked."""
    for name, bounds in ranges.items():
        value = getattr(config, name)
        if value is None:
            continue
        pairs = zip(value, bounds) if isinstance(value, tuple) and isinstance(bounds[0], tuple) \
            else ((v, bounds) for v in (value if isinstance(value, tuple) else (value,)))
        for v, (lo, hi) in pairs:
            if not lo <= v <= hi:      # NaN fails too
                raise ValueError(f'{what} parameter {name} = {value!r} is outside the plausible '
                                 f'range [{lo:g}, {hi:g}]')


def reject_unknown_fields(cls, values: dict, what: str) -> None:
    """ValueError naming the keys of ``values`` that are no field of the dataclass ``cls``."""
    unknown = sorted(set(values) - {f.name for f in fields(cls)})
    if unknown:
        raise ValueError(f'unknown {what} parameter(s): {", ".join(unknown)}')


def _is_number(value) -> bool:
    """A real number (int or float, not bool), NaN included (the range checks reject it)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _decay_integral(rate: float, dt: float) -> float:
    """int_0^dt exp(-rate*s) ds, exact also for rate == 0."""
    return dt if rate == 0.0 else -math.expm1(-rate * dt) / rate


class ProcessModel:
    """Exact discretization of the linear continuous model described in the module docstring:
    ``x_{k+1} = F(dt) x_k + u(dt) + w``, ``w ~ N(0, Q(dt))``, over the ``n = N_STATE +
    len(extra)`` states: the model's own, then the :class:`MarkovState` s ``extra``.
    """

    def __init__(self, cfg: FilterConfig, extra: Sequence[MarkovState] = ()):
        self.cfg = cfg
        self.extra = tuple(MarkovState(float(e.time_s), float(e.std)) for e in extra)
        for e in self.extra:
            if not (e.time_s > 0 and math.isfinite(e.time_s) and e.std > 0 and math.isfinite(e.std)):
                raise ValueError(f'an extra state needs a finite time_s > 0 and std > 0, got {e}')
        self.n = N_STATE + len(self.extra)
        self.a = 1.0 / cfg.theta_leak_time_s      # leak rate [1/s] (0 for inf)
        self.c = 1.0 / cfg.theta_dot_time_s       # rate reversion [1/s]
        self.d = 1.0 / cfg.r_cop_time_s           # lever-arm reversion [1/s]
        self._cached = (None, None, None)          # (dt, (F, u), Q)

    def _for_dt(self, dt: float) -> tuple:
        """((F, u), Q) for dt; reused while dt stays within 1 ns (the resolution of ROS stamps)."""
        cached_dt, Fu, Q = self._cached
        if cached_dt is None or abs(dt - cached_dt) > 1e-9:
            Fu, Q = self._transition(dt), self._noise(dt)
            self._cached = (dt, Fu, Q)
        return Fu, Q

    def continuous(self) -> tuple:
        """(A, b, Qc): x' = A x + b + w, E[w w^T] = Qc delta(t). For tests and documentation."""
        cfg, n = self.cfg, self.n
        A = np.zeros((n, n))
        A[THETA, THETA], A[THETA, THETA_DOT] = -self.a, 1.0
        A[THETA_DOT, THETA_DOT] = -self.c
        A[R_COP, R_COP] = -self.d
        b = np.zeros(n)
        b[THETA], b[R_COP] = self.a * cfg.theta_eq_rad, self.d * cfg.r_cop_mean_m
        Qc = np.diag([cfg.q_theta, cfg.q_theta_dot, cfg.q_grf, cfg.q_gyro_bias, cfg.q_r_cop]
                     + [2.0 * e.std ** 2 / e.time_s for e in self.extra])
        for i, e in enumerate(self.extra, N_STATE):
            A[i, i] = -1.0 / e.time_s
        return A, b, Qc

    def prior(self) -> tuple:
        """(x0, P0) over all n states: FilterConfig.prior, then 0 and std^2 per extra state."""
        x0, P0 = self.cfg.prior()
        if not self.extra:
            return x0, P0
        P = np.zeros((self.n, self.n))
        P[:N_STATE, :N_STATE] = P0
        P[N_STATE:, N_STATE:] = np.diag([e.std ** 2 for e in self.extra])
        return np.r_[x0, np.zeros(len(self.extra))], P

    def bounds(self) -> tuple:
        """(lo, hi) over all n states: FilterConfig.lower_upper, unbounded extra states."""
        lo, hi = self.cfg.lower_upper()
        k = len(self.extra)
        return np.r_[lo, np.full(k, -math.inf)], np.r_[hi, np.full(k, math.inf)]

    def transition(self, dt: float) -> tuple:
        """(F, u) of the affine map over ``dt`` seconds (dt >= 0). Do not modify the arrays."""
        return self._for_dt(dt)[0]

    def noise(self, dt: float) -> np.ndarray:
        """Q(dt) = int_0^dt e^{As} Qc e^{A's} ds, in closed form. Do not modify the array."""
        return self._for_dt(dt)[1]

    def _transition(self, dt: float) -> tuple:
        a, c, d, cfg = self.a, self.c, self.d, self.cfg
        ea, ec, ed = math.exp(-a * dt), math.exp(-c * dt), math.exp(-d * dt)
        F = np.eye(self.n)
        F[THETA, THETA] = ea
        F[THETA, THETA_DOT] = (ec - ea) / (a - c)
        F[THETA_DOT, THETA_DOT] = ec
        F[R_COP, R_COP] = ed
        for i, e in enumerate(self.extra, N_STATE):
            F[i, i] = math.exp(-dt / e.time_s)
        u = np.zeros(self.n)
        u[THETA] = cfg.theta_eq_rad * (1.0 - ea)
        u[R_COP] = cfg.r_cop_mean_m * (1.0 - ed)
        return F, u

    def _noise(self, dt: float) -> np.ndarray:
        a, c, d, cfg = self.a, self.c, self.d, self.cfg
        E = _decay_integral
        Q = np.zeros((self.n, self.n))
        qv = cfg.q_theta_dot
        Q[THETA, THETA] = (cfg.q_theta * E(2 * a, dt)
                           + qv * (E(2 * c, dt) - 2 * E(a + c, dt) + E(2 * a, dt)) / (a - c) ** 2)
        Q[THETA, THETA_DOT] = Q[THETA_DOT, THETA] = qv * (E(2 * c, dt) - E(a + c, dt)) / (a - c)
        Q[THETA_DOT, THETA_DOT] = qv * E(2 * c, dt)
        Q[GRF_Z, GRF_Z] = cfg.q_grf * dt
        Q[GYRO_BIAS, GYRO_BIAS] = cfg.q_gyro_bias * dt
        Q[R_COP, R_COP] = cfg.q_r_cop * E(2 * d, dt)
        for i, e in enumerate(self.extra, N_STATE):
            Q[i, i] = e.std ** 2 * -math.expm1(-2.0 * dt / e.time_s)
        return Q

    def f(self, X: np.ndarray, dt: float) -> np.ndarray:
        """Propagate states ``X`` (n,) or (N, n) over ``dt`` without noise."""
        F, u = self.transition(dt)
        return X @ F.T + u

    def jacobian(self, x: np.ndarray, dt: float) -> np.ndarray:
        """df/dx at ``x`` (the model is affine, so F(dt) everywhere)."""
        return self.transition(dt)[0]


class MeasurementFunction(NamedTuple):
    """A scalar measurement: ``h(X)`` maps states (N, n) -> (N,); ``jacobian(x)`` is dh/dx (n,).
    ``linear`` ones are fused first in each step, the nonlinear ones after them, linearized
    (EKF) or sigma-sampled (UKF) at that intermediate estimate."""
    h: Callable[[np.ndarray], np.ndarray]
    jacobian: Callable[[np.ndarray], np.ndarray]
    linear: bool = False


def linear_measurement(row) -> MeasurementFunction:
    """``z = row . x`` as a :class:`MeasurementFunction`."""
    row = np.asarray(row, dtype=float)
    return MeasurementFunction(h=lambda X: X @ row, jacobian=lambda x: row.copy(), linear=True)


def widen(fn: MeasurementFunction, n: int) -> MeasurementFunction:
    """``fn`` (of the N_STATE model states) as a function of ``n >= N_STATE`` states (the extra
    states do not enter it)."""
    if n == N_STATE:
        return fn
    if fn.linear:
        return linear_measurement(np.r_[fn.jacobian(np.zeros(N_STATE)), np.zeros(n - N_STATE)])
    return fn._replace(jacobian=lambda x: np.r_[fn.jacobian(x[:N_STATE]), np.zeros(n - N_STATE)])


def _unit(i: int) -> np.ndarray:
    e = np.zeros(N_STATE)
    e[i] = 1.0
    return e


def _torque_jacobian(x: np.ndarray) -> np.ndarray:
    J = np.zeros(N_STATE)
    J[GRF_Z], J[R_COP] = x[R_COP], x[GRF_Z]
    return J


#: The model's measurement functions by name (see the module docstring).
MEASUREMENTS: Dict[str, MeasurementFunction] = {
    'gyro': linear_measurement(_unit(THETA_DOT) + _unit(GYRO_BIAS)),
    'grf': linear_measurement(_unit(GRF_Z)),
    'grf_torque': MeasurementFunction(h=lambda X: X[..., R_COP] * X[..., GRF_Z], jacobian=_torque_jacobian),
    'r_cop': linear_measurement(_unit(R_COP)),
    'acc_load': linear_measurement(_unit(GRF_Z)),
    'theta': linear_measurement(_unit(THETA)),
}


def ankle_torque(x: np.ndarray, cfg: FilterConfig) -> float:
    """Ankle (actuator/muscle) moment implied by state ``x`` [N m]: from the paper's dynamics
    ``tau_act = I*theta'' + b*theta' + k*theta - r_cop*F_z`` with the tiny I*theta'' neglected.
    In stance this is ~ -(GRF moment about the ankle), i.e. the moment the ankle must produce
    to hold the load, which is what the simulator's ``ankle_moment`` truth is."""
    return float(cfg.ankle_damping_nms * x[THETA_DOT] + cfg.ankle_stiffness_nm * x[THETA] - x[R_COP] * x[GRF_Z])

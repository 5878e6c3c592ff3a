"""Model-based filters: discretization, KF vs the Riccati equation, EKF Jacobians, FastUKF vs
filterpy, UKF = KF on linear models, consistency under bad input, accuracy on simulated walks."""
import math

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from ankle_estimator.core.filters import (ESTIMATORS, MEASUREMENTS, N_STATE, FastUKF, FilterConfig, MeasurementFunction,
                                     ProcessModel, make_estimator)
from ankle_estimator.core.filters.kf import KalmanFilter
from ankle_estimator.core.filters.model import GRF_Z, THETA, THETA_DOT, MarkovState, widen
from ankle_estimator.core.filters.ukf import NumericalFailure, guarded_cholesky, merwe_weights
from ankle_estimator.interface import Measurement

RNG = np.random.default_rng(12345)


def random_state(rng):
    return np.array([rng.uniform(-0.5, 0.4), rng.uniform(-4, 4), rng.uniform(0, 1200),
                     rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.2)])


def random_spd(rng, n=N_STATE):
    scale = np.array([0.1, 1.0, 300.0, 0.02, 0.05])[:n]
    A = rng.normal(size=(n, n))
    return (A @ A.T + n * np.eye(n)) * np.outer(scale, scale) / n


# --- model -------------------------------------------------------------------------------------

@pytest.mark.parametrize('extra', [(), (MarkovState(2.0, 0.03), MarkovState(0.2, 1.5))])
@pytest.mark.parametrize('dt', [1e-4, 0.005, 0.037, 0.5])
def test_discretization_equals_van_loan(dt, extra):
    model = ProcessModel(FilterConfig(theta_eq_rad=0.05), extra)
    A, b, Qc = model.continuous()
    n = model.n
    assert n == N_STATE + len(extra)
    # Van Loan: expm([[-A, Qc], [0, A^T]] dt) -> F = M22^T, Q = F @ M12
    M = scipy.linalg.expm(np.block([[-A, Qc], [np.zeros((n, n)), A.T]]) * dt)
    F_ref = M[n:, n:].T
    Q_ref = F_ref @ M[:n, n:]
    # affine part: x(dt) = F x0 + int_0^dt e^{As} b ds
    Aug = scipy.linalg.expm(np.block([[A, b[:, None]], [np.zeros((1, n + 1))]]) * dt)
    F, u = model.transition(dt)
    np.testing.assert_allclose(F, F_ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(u, Aug[:n, n], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(model.noise(dt), Q_ref, rtol=1e-7, atol=1e-15 * np.abs(Q_ref).max())


def test_extra_states_are_stationary_gauss_markov_and_unseen_by_the_measurements():
    extra = (MarkovState(2.0, 0.03),)
    model = ProcessModel(FilterConfig(), extra)
    x0, P0 = model.prior()
    lo, hi = model.bounds()
    assert x0[N_STATE] == 0.0 and P0[N_STATE, N_STATE] == pytest.approx(0.03 ** 2)
    assert lo[N_STATE] == -math.inf and hi[N_STATE] == math.inf
    F, Q = model.transition(0.3)[0], model.noise(0.3)
    # the prior variance is stationary: F P F^T + Q = P for the extra state
    assert F[N_STATE, N_STATE] ** 2 * 0.03 ** 2 + Q[N_STATE, N_STATE] == pytest.approx(0.03 ** 2, rel=1e-12)
    assert not F[N_STATE, :N_STATE].any() and not Q[N_STATE, :N_STATE].any()
    X = np.random.default_rng(0).normal(size=(3, model.n))
    for name, fn in MEASUREMENTS.items():
        wide = widen(fn, model.n)
        np.testing.assert_allclose(wide.h(X), fn.h(X[:, :N_STATE]))
        assert wide.jacobian(X[0])[N_STATE] == 0.0
        np.testing.assert_allclose(wide.jacobian(X[0])[:N_STATE], fn.jacobian(X[0, :N_STATE]))
    with pytest.raises(ValueError, match='extra state'):
        ProcessModel(FilterConfig(), (MarkovState(0.0, 0.03),))


def test_pure_integral_when_leak_disabled():
    model = ProcessModel(FilterConfig(theta_leak_time_s=math.inf))
    F, u = model.transition(0.01)
    assert F[THETA, THETA] == 1.0 and u[THETA] == 0.0
    c = 1.0 / FilterConfig().theta_dot_time_s
    assert F[THETA, THETA_DOT] == pytest.approx((1.0 - math.exp(-c * 0.01)) / c, rel=1e-12)


def test_measurement_jacobians_match_finite_differences():
    model = ProcessModel(FilterConfig())
    for _ in range(20):
        x = random_state(RNG)
        for name, fn in MEASUREMENTS.items():
            numeric = np.array([(fn.h(x + e) - fn.h(x - e)) / 2e-6 for e in np.eye(N_STATE) * 1e-6])
            np.testing.assert_allclose(fn.jacobian(x), numeric, rtol=1e-6, atol=1e-6, err_msg=name)
        dt = RNG.uniform(0.001, 0.1)
        numeric = np.array([(model.f(x + e, dt) - model.f(x - e, dt)) / 2e-6 for e in np.eye(N_STATE) * 1e-6]).T
        np.testing.assert_allclose(model.jacobian(x, dt), numeric, rtol=1e-6, atol=1e-8)
        assert np.ndim(MEASUREMENTS['grf_torque'].h(np.stack([x, x]))) == 1


def test_config_from_dict_and_bad_values():
    cfg = FilterConfig.from_dict({'alpha': 0.5, 'theta_bounds_rad': [-0.6, 0.5], 'body_mass_kg': 70.0})
    assert cfg.alpha == 0.5 and cfg.theta_bounds_rad == (-0.6, 0.5)
    with pytest.raises(ValueError, match='unknown filter parameter.*gyro_sd'):
        FilterConfig.from_dict({'gyro_sd': 1.0})
    with pytest.raises(ValueError, match='grf_std'):
        FilterConfig.from_dict({'grf_std': -1.0})
    with pytest.raises(ValueError, match='ukf_backend'):
        FilterConfig.from_dict({'ukf_backend': 'torch'})


# --- KF against known results --------------------------------------------------------------------

def test_kf_converges_to_riccati_solution():
    """The ankle model at a fixed 5 ms with gyro, force sensor and the weak angle prior: the KF's
    predicted covariance converges to the solution of the discrete algebraic Riccati equation,
    and so does the gain."""
    cfg = FilterConfig()
    model = ProcessModel(cfg)
    dt = 0.005
    F, u = model.transition(dt)
    Q = model.noise(dt)
    names = ['gyro', 'grf', 'theta']           # theta: the estimators' weak prior, R = S / dt
    H = np.array([MEASUREMENTS[n].jacobian(np.zeros(N_STATE)) for n in names])
    R = np.diag([cfg.gyro_std ** 2, cfg.grf_std ** 2, cfg.theta_prior_density / dt])
    x0, P0 = cfg.prior()
    kf = KalmanFilter(model.transition, model.noise, x0, P0)
    for name in names:
        kf.register(name, MEASUREMENTS[name].jacobian(x0))
    for _ in range(20000):      # 100 s
        kf.predict(dt)
        P_prior = kf.P.copy()
        kf.update(names, H @ kf.x, np.diag(R))
    P_dare = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    s = np.sqrt(np.diag(P_dare))
    assert np.all(np.abs(P_prior - P_dare) <= 1e-6 * np.outer(s, s))
    K_dare = P_dare @ H.T @ np.linalg.inv(H @ P_dare @ H.T + R)
    K_kf = P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + R)
    np.testing.assert_allclose(K_kf, K_dare, rtol=1e-6, atol=1e-12)


def test_kf_equals_batch_least_squares():
    """Constant-velocity target without process noise: the KF after three position measurements
    equals the batch (information-form) least-squares solution at the last time."""
    p0, R = 100.0, 0.04
    kf = KalmanFilter(lambda dt: (np.array([[1.0, dt], [0.0, 1.0]]), np.zeros(2)),
                      lambda dt: np.zeros((2, 2)), np.zeros(2), np.diag([p0, p0]))
    kf.register('pos', np.array([1.0, 0.0]))
    times, zs = [0.0, 0.5, 1.5], [1.0, 2.2, 4.1]
    for k, (t, z) in enumerate(zip(times, zs)):
        if k:
            kf.predict(t - times[k - 1])
        kf.update(['pos'], np.array([z]), np.array([R]))
    T = times[-1]
    F0 = np.array([[1.0, T], [0.0, 1.0]])                 # state at 0 -> state at T
    prior_info = np.linalg.inv(F0 @ np.diag([p0, p0]) @ F0.T)
    rows = np.array([[1.0, t - T] for t in times])        # position at t from the state at T
    info = prior_info + rows.T @ rows / R
    P_ls = np.linalg.inv(info)
    x_ls = P_ls @ (rows.T @ np.array(zs) / R)
    np.testing.assert_allclose(kf.x, x_ls, rtol=1e-10)
    np.testing.assert_allclose(kf.P, P_ls, rtol=1e-10)


# --- UKF -----------------------------------------------------------------------------------------

def nonlinear_f(X, dt):
    """A nonlinear test process (pendulum-like in theta, saturating force) for the general path."""
    X = np.atleast_2d(X)
    out = X.copy()
    out[:, 0] = X[:, 0] + dt * X[:, 1]
    out[:, 1] = X[:, 1] - dt * 20.0 * np.sin(X[:, 0])
    out[:, 2] = X[:, 2] + dt * 10.0 * np.tanh(X[:, 2] / 500.0)
    out[:, 4] = X[:, 4] + dt * X[:, 4] * X[:, 1] * 0.1
    return out


def run_pair(fx, Q_fn, steps, rng, alpha, beta, kappa, transition=None, rows=True):
    """FastUKF and raw filterpy fed the same random sequence (random dt, Q scale, subsets of the
    measurements, among them the nonlinear GRF moment); yields both after every step.
    ``transition`` / ``rows``: FastUKF's closed-form paths for the affine parts."""
    names_all = ['gyro', 'grf', 'grf_torque', 'acc_load', 'theta']
    x0 = random_state(rng)
    P0 = random_spd(rng)
    fast = FastUKF(N_STATE, fx, Q_fn, x0, P0, alpha=alpha, beta=beta, kappa=kappa, transition=transition)
    for name in names_all:
        fn = MEASUREMENTS[name]
        fast.register(name, fn.h, fn.jacobian(x0) if rows and fn.linear else None)
    points = MerweScaledSigmaPoints(N_STATE, alpha=alpha, beta=beta, kappa=kappa)
    ref = UnscentedKalmanFilter(dim_x=N_STATE, dim_z=1, dt=0.005, hx=None,
                                fx=lambda s, dt: fx(s[None, :], dt)[0], points=points)
    ref.x, ref.P = x0.copy(), P0.copy()
    for _ in range(steps):
        dt = rng.uniform(0.001, 0.03)
        q_scale = rng.uniform(0.5, 2.0)
        ref.Q = Q_fn(dt) * q_scale
        ref.predict(dt)
        fast.predict(dt, q_scale)
        names = [n for n in names_all if rng.random() < 0.6]
        if names:
            truth = random_state(rng)
            z = np.array([MEASUREMENTS[n].h(truth) for n in names]) + rng.normal(0, 0.01, len(names))
            r = rng.uniform(0.5, 2.0, len(names)) * np.array(
                [{'gyro': 1e-3, 'grf': 25.0, 'grf_torque': 0.1, 'acc_load': 1e4, 'theta': 1e-3}[n] for n in names])
            hs = [MEASUREMENTS[n].h for n in names]
            ref.update(z, R=np.diag(r), hx=lambda s: np.array([h(s[None, :])[0] for h in hs]))
            fast.update(names, z, r)
        yield fast, ref


def assert_equal_1e9(x_a, P_a, x_b, P_b, P_scale):
    """x and P equal to 1e-9, relative to the scale of the covariance ``P_scale`` that went into
    the step: |dx_i| <= 1e-9 (|x_i| + s_i), |dP_ij| <= 1e-9 s_i s_j, s = sqrt(diag(P_scale)).
    (Elementwise relative comparison of the posterior P is not meaningful: an update with a
    precise sensor cancels 4-5 digits of a 1e5 N^2 prior variance, so float64 rounding alone,
    e.g. filterpy with numpy's instead of scipy's Cholesky, changes P_post by ~1e-9 relative.)"""
    s = np.sqrt(np.diag(P_scale))
    assert np.all(np.abs(x_a - x_b) <= 1e-9 * (np.abs(x_b) + s)), (x_a, x_b)
    assert np.all(np.abs(P_a - P_b) <= 1e-9 * np.outer(s, s)), (P_a, P_b)


@pytest.mark.parametrize('alpha,beta,kappa', [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0), (0.3, 2.0, -2.0)])
def test_fast_ukf_equals_filterpy(alpha, beta, kappa):
    model = ProcessModel(FilterConfig())
    rng = np.random.default_rng(7)
    cases = [dict(fx=model.f, transition=model.transition, rows=True),   # as the 'ukf' estimator
             dict(fx=model.f, transition=None, rows=False),              # all through sigma points
             dict(fx=nonlinear_f, transition=None, rows=True)]           # nonlinear process
    for case in cases:
        for fast, ref in run_pair(case['fx'], model.noise, 150, rng, alpha, beta, kappa,
                                  transition=case['transition'], rows=case['rows']):
            assert_equal_1e9(fast.x, fast.P, ref.x, ref.P, ref.P_prior)
            assert fast.repairs == 0


def test_filterpy_backend_wrapper_equals_fast_backend():
    """The two backends of the 'ukf' estimator agree through gating, bounds, NaN and time faults."""
    fast = make_estimator('ukf', ukf_backend='fast')
    slow = make_estimator('ukf', ukf_backend='filterpy')
    P_scale = fast.cfg.prior()[1]
    rng = np.random.default_rng(3)
    t = 0.0
    for k in range(400):
        t += rng.choice([0.005, 0.0, 0.013, -0.2]) if k % 50 == 49 else 0.005
        m = Measurement(stamp=t, gyro_y=float(rng.normal(0, 2)), acc_z=float(rng.normal(9.8, 2)),
                        grf_z=float(rng.choice([rng.uniform(0, 900), np.nan, 1e7])) if rng.random() < 0.8 else None,
                        grf_torque_y=float(rng.normal(20, 10)))
        fast.step(m)
        slow.step(m)
        assert_equal_1e9(*fast.state, *slow.state, P_scale)
    a, b = fast.health, slow.health
    for key in a:
        if key in ('nis', 'last_nis'):
            assert a[key] == pytest.approx(b[key], rel=1e-9)
        else:
            assert a[key] == b[key], key


def test_ukf_equals_kf_on_linear_model():
    """With linear measurements only, the unscented transform is exact: UKF = KF."""
    cfg = FilterConfig()
    model = ProcessModel(cfg)
    x0, P0 = cfg.prior()
    kf = KalmanFilter(model.transition, model.noise, x0, P0)
    ukf = FastUKF(N_STATE, model.f, model.noise, x0, P0, alpha=0.7, beta=2.0, kappa=0.0)   # sigma points only
    names = ['gyro', 'grf', 'theta', 'r_cop']
    for name in names:
        kf.register(name, MEASUREMENTS[name].jacobian(x0))
        ukf.register(name, MEASUREMENTS[name].h)
    rng = np.random.default_rng(5)
    for _ in range(300):
        dt = rng.uniform(0.002, 0.02)
        kf.predict(dt)
        ukf.predict(dt)
        used = [n for n in names if rng.random() < 0.7]
        if used:
            z = np.array([MEASUREMENTS[n].h(random_state(rng)) for n in used])
            r = np.array([{'gyro': 1e-3, 'grf': 12.0, 'theta': 1e-2, 'r_cop': 1e-4}[n] for n in used])
            kf.update(used, z, r)
            ukf.update(used, z, r)
        np.testing.assert_allclose(ukf.x, kf.x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(ukf.P, kf.P, rtol=1e-7, atol=1e-12)


def test_merwe_weights_match_filterpy_and_reject_bad_parameters():
    for alpha, beta, kappa in [(1.0, 2.0, 0.0), (0.1, 2.0, 3.0)]:
        Wm, Wc, _ = merwe_weights(N_STATE, alpha, beta, kappa)
        ref = MerweScaledSigmaPoints(N_STATE, alpha, beta, kappa)
        np.testing.assert_allclose(Wm, ref.Wm)
        np.testing.assert_allclose(Wc, ref.Wc)
    with pytest.raises(ValueError, match='n \\+ lambda'):
        merwe_weights(N_STATE, 1.0, 2.0, -5.0)


def test_guarded_cholesky_repairs_or_raises():
    A = np.diag([1.0, 1e4, 1e-6])
    L, used, repaired = guarded_cholesky(A)
    assert not repaired and np.allclose(L @ L.T, A)
    B = np.array([[1.0, 1.0], [1.0, 1.0]])      # singular (PSD): gets a tiny jitter
    L, used, repaired = guarded_cholesky(B)
    assert repaired and np.allclose(used, B, atol=1e-6)
    with pytest.raises(NumericalFailure):
        guarded_cholesky(np.array([[1.0, 0.0], [0.0, -1.0]]))
    with pytest.raises(NumericalFailure):
        guarded_cholesky(np.array([[np.nan, 0.0], [0.0, 1.0]]))


def test_pseudo_measurement_interface():
    """What the hybrid needs: a registered pseudo-measurement with per-step variance, Q_t scaling."""
    ukf = make_estimator('ukf', body_mass_kg=70.0)
    ukf.register_measurement('lstm_theta', MeasurementFunction(h=lambda X: X[..., THETA],
                                                               jacobian=lambda x: np.eye(N_STATE)[THETA]))
    for k in range(200):
        est = ukf.step_with(Measurement(stamp=0.005 * k, gyro_y=0.0), extra={'lstm_theta': (0.2, 1e-4)},
                            q_scale=np.array([1.0, 2.0, 1.0, 1.0, 1.0]))
    assert est.theta == pytest.approx(0.2, abs=0.01)
    assert est.covariance[0, 0] < 2e-4
    with pytest.raises(ValueError, match='unknown pseudo-measurement'):
        ukf.step_with(Measurement(stamp=2.0), extra={'nope': (1.0, 1.0)})
    ukf.step_with(Measurement(stamp=2.005), extra={'lstm_theta': (np.nan, 1e-4)})
    assert ukf.health['rejected']['lstm_theta'] == 1


# --- consistency and faults ----------------------------------------------------------------------

def assert_sane(est, cfg):
    x = est.x
    assert np.isfinite(x).all() and np.isfinite(est.torque) and np.isfinite(est.covariance).all()
    assert cfg.theta_bounds_rad[0] <= est.theta <= cfg.theta_bounds_rad[1]
    assert abs(est.theta_dot) <= cfg.theta_dot_max
    assert 0.0 <= est.grf_z <= cfg.grf_max_n
    np.testing.assert_array_equal(est.covariance, est.covariance.T)
    assert np.linalg.eigvalsh(est.covariance).min() > 0


@pytest.mark.parametrize('name', list(ESTIMATORS))
def test_nan_and_absurd_measurements_are_rejected(name):
    est = make_estimator(name)
    for k in range(20):
        est.step(Measurement(stamp=0.005 * k, gyro_y=0.1, acc_z=9.8, grf_z=400.0 + k, grf_torque_y=10.0))
    bad = [Measurement(stamp=0.1, gyro_y=np.nan, acc_z=np.inf, grf_z=-1e6, grf_torque_y=np.nan),
           Measurement(stamp=0.105, gyro_y=1e4, acc_z=1e5, grf_z=np.nan)]
    for m in bad:
        out = est.step(m)
        assert_sane(out, est.cfg)
    h = est.health
    assert h['rejected'] == {'gyro': 2, 'acc': 2, 'grf': 2, 'grf_torque': 1}
    assert h['resets'] == 0
    assert est.step(Measurement(stamp=np.nan, gyro_y=0.0)).stamp == 0.105
    assert est.health['bad_stamps'] == 1


@pytest.mark.parametrize('name', list(ESTIMATORS))
def test_time_faults(name):
    est = make_estimator(name)
    for k in range(100):
        est.step(Measurement(stamp=10.0 + 0.005 * k, gyro_y=1.0 + 0.02, acc_z=9.8, grf_z=300.0 + k))
    moved = est.step(Measurement(stamp=10.5, gyro_y=1.0)).theta
    back = est.step(Measurement(stamp=3.0, gyro_y=1.0))       # looped bag
    assert est.health['time_backward'] == 1
    assert abs(back.theta - est.cfg.theta_eq_rad) < abs(moved - est.cfg.theta_eq_rad)
    est.step(Measurement(stamp=3.0, gyro_y=1.0))                # duplicated stamp
    assert est.health['duplicate_stamps'] == 1
    est.step(Measurement(stamp=3.005, gyro_y=1.0))
    est.step(Measurement(stamp=3.004, gyro_y=1.0))              # 1 ms out of order (jitter)
    assert est.health['out_of_order'] == 1 and est.health['time_backward'] == 1
    est.step(Measurement(stamp=3.010, gyro_y=1.0))
    est.step(Measurement(stamp=3.0 + 10.0, gyro_y=1.0))         # 10 s gap
    assert est.health['time_gaps'] == 1
    assert est.health['resets'] == 0
    est.reset()
    assert est.health['time_gaps'] == 0 and est.health['steps'] == 0


def test_stuck_sensor_and_gating():
    est = make_estimator('ukf', body_mass_kg=70.0)
    rng = np.random.default_rng(1)
    for k in range(200):
        est.step(Measurement(stamp=0.005 * k, gyro_y=float(rng.normal(0, 0.02)), acc_z=9.8,
                             grf_z=float(500 + rng.normal(0, 3.5))))
    for k in range(200, 220):
        est.step(Measurement(stamp=0.005 * k, gyro_y=float(rng.normal(0, 0.02)), acc_z=9.8, grf_z=812.0))
    h = est.health
    assert h['stuck']['grf'] == 20 - est.cfg.stuck_repeats + 1
    out = est.step(Measurement(stamp=1.1, gyro_y=25.0))          # an impossible 25 rad/s jump
    assert est.health['gated']['gyro'] == 1 and abs(out.theta_dot) < 1.0
    assert est.health['nis']['gyro'] > est.gate


def test_gate_releases_after_persistent_innovation():
    """A real step change that the gate first rejects is accepted after gate_max_consecutive."""
    cfg = FilterConfig(gate_max_consecutive=10, body_mass_kg=70.0, q_theta_dot_adapt_max=1.0)  # the gate alone
    est = make_estimator('ekf', cfg)
    for k in range(400):
        est.step(Measurement(stamp=0.005 * k, gyro_y=0.0))
    for k in range(400, 430):
        out = est.step(Measurement(stamp=0.005 * k, gyro_y=12.0 if k % 2 else 12.01))
    assert est.health['gate_released']['gyro'] >= 1
    assert out.theta_dot == pytest.approx(12.0, abs=1.0)


def test_numerical_failure_reinitializes():
    est = make_estimator('ukf')
    est.step(Measurement(stamp=0.0, gyro_y=0.0))
    est.core.P[:] = np.nan                                       # corrupt the filter
    out = est.step(Measurement(stamp=0.005, gyro_y=0.0, grf_z=100.0))
    assert_sane(out, est.cfg)
    assert est.health['resets'] == 1
    est.core.x[GRF_Z] = np.inf
    assert_sane(est.step(Measurement(stamp=0.01, gyro_y=0.0)), est.cfg)
    assert est.health['resets'] == 2


measurement_values = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True),
                               st.floats(-50, 50), st.floats(-100, 2000))


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(sorted(ESTIMATORS)),
       steps=st.lists(st.tuples(st.floats(-0.5, 1.0), measurement_values, measurement_values,
                                measurement_values, measurement_values), min_size=1, max_size=40))
def test_random_input_never_breaks_the_filter(name, steps):
    est = make_estimator(name)
    t = 0.0
    for dt, gyro, acc, grf, torque in steps:
        t += dt
        out = est.step(Measurement(stamp=t, gyro_y=gyro, acc_z=acc, grf_z=grf, grf_torque_y=torque))
        assert_sane(out, est.cfg)


# --- accuracy on the simulator -------------------------------------------------------------------

@pytest.fixture(scope='module')
def walk():
    """20 s of walking at 3 km/h of a subject of the suite's own cohort (conftest.SUITE_COHORT_SEED:
    nothing was trained, tuned or published on it), with a 3 s dropout."""
    from ankle_estimator.core.filters import measurements_from_trial
    from ankle_sim.cohort import get_subject
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    from conftest import SUITE_COHORT_SEED
    trial = simulate_trial(get_subject(2, seed=SUITE_COHORT_SEED), 'walk', 3.0, duration_s=20.0, rate_hz=200, seed=21,
                           faults=Faults(dropout_windows=[(8.0, 11.0)]))
    return trial, measurements_from_trial(trial)


def test_measurements_from_trial_respects_publication_masks(walk):
    trial, ms = walk
    assert len(ms) == trial.n
    dropped = [m for m, published in zip(ms, trial.grf_published) if not published]
    assert len(dropped) == int((~trial.grf_published).sum()) > 0
    assert all(m.grf_z is None and m.grf_torque_y is None and m.gyro_y is not None for m in dropped)
    assert ms[0].stamp == trial.stamp[0] and ms[0].grf_z == trial.grf_z[0]


@pytest.mark.parametrize('name', list(ESTIMATORS))
def test_estimator_on_simulated_walk(name, walk):
    """Bounds ~1.3x the largest of the three filters' (normalized RMSE, % of the true range;
    measured: theta offset-free 1.43, theta_dot 0.43, F_z 0.40 with the sensor and 38.8 inside
    the dropout, torque 0.71; body mass 0.07 % off)."""
    from ankle_estimator.core import metrics
    from ankle_estimator.core.filters import run_estimator
    trial, ms = walk
    est = make_estimator(name)
    r = run_estimator(est, ms)
    keep = trial.t >= 3.0
    on, drop = keep & trial.grf_published, keep & ~trial.grf_published
    assert metrics.offset_free_nrmse_pct(trial.theta, r['theta'], keep) < 1.9
    assert metrics.nrmse_pct(trial.theta_dot, r['theta_dot'], keep) < 0.55
    assert metrics.nrmse_pct(trial.grf_z_true, r['grf_z'], on) < 0.52
    assert metrics.nrmse_pct(trial.grf_z_true, r['grf_z'], drop) < 50.0
    assert metrics.nrmse_pct(trial.ankle_moment, r['torque'], on) < 0.93
    assert est.health['body_mass_source'] == 'estimated'
    assert abs(est.health['body_mass_kg'] - trial.body_mass_kg) < 0.005 * trial.body_mass_kg
    assert est.health['resets'] == 0 and est.health['covariance_repairs'] == 0
    for key in ('theta', 'theta_dot', 'grf_z', 'torque', 'std_theta', 'std_grf_z'):
        assert np.isfinite(r[key]).all()


def test_given_body_mass_is_used(walk):
    _, ms = walk
    est = make_estimator('kf', body_mass_kg=81.0)
    for m in ms[:1000]:
        est.step(m)
    assert est.health['body_mass_kg'] == 81.0 and est.health['body_mass_source'] == 'config'


def test_per_step_variance_override_and_core_step():
    """A huge per-step R for the force sensor makes the filter ignore it; FastUKF.step fuses
    a dict of named measurements."""
    a, b = make_estimator('ukf', body_mass_kg=70.0), make_estimator('ukf', body_mass_kg=70.0)
    for k in range(50):
        m = Measurement(stamp=0.005 * k, gyro_y=0.0, grf_z=600.0)
        ea, eb = a.step(m), b.step_with(m, variances={'grf': 1e12})
    assert ea.grf_z == pytest.approx(600.0, abs=5.0) and eb.grf_z < 100.0
    with pytest.raises(ValueError, match="variance for 'grf'"):
        b.step_with(Measurement(stamp=1.0), variances={'grf': -1.0})
    core = make_estimator('ukf').core
    ok, nis, joint = core.step(0.005, {'grf': 500.0, 'theta': 0.1}, {'grf': 10.0, 'theta': 1e-4})
    assert ok.all() and core.x[GRF_Z] == pytest.approx(500.0, abs=1.0) and core.x[THETA] == pytest.approx(0.1, abs=1e-3)


@pytest.mark.parametrize('backend', ['python', 'native'])
def test_an_unloaded_force_sensor_reading_exact_zeros_is_not_stuck(backend):
    """A load cell that clamps to 0.0 through a 0.4 s swing (as imported force plates and many
    prosthesis drivers do) is fused, not rejected as stuck; a frozen non-zero value still is."""
    from ankle_estimator.core.factory import make_estimator as make
    est = make('ukf', body_mass_kg=70.0, backend=backend)
    rng = np.random.default_rng(3)
    end_of_swing = []
    for k in range(400):
        swing = (k // 80) % 2 == 1
        out = est.step(Measurement(stamp=0.005 * k, gyro_y=float(rng.normal(0, 0.02)),
                                   acc_z=float(9.8 + rng.normal(0, 0.05)),
                                   grf_z=0.0 if swing else float(600 + rng.normal(0, 3.5)),
                                   grf_torque_y=0.0 if swing else float(30 + rng.normal(0, 0.5))))
        if k % 80 == 79 and swing:
            end_of_swing.append(out.grf_z)
    assert est.health['stuck'] == {}
    assert len(end_of_swing) == 2 and max(abs(f) for f in end_of_swing) < 5.0
    for k in range(30):
        est.step(Measurement(stamp=2.0 + 0.005 * k, gyro_y=0.0, acc_z=9.8, grf_z=812.0))
    assert est.health['stuck']['grf'] == 30 - est.cfg.stuck_repeats + 1


@pytest.mark.parametrize('backend', ['python', 'native'])
def test_q_of_theta_dot_adapts_to_a_harder_ankle_than_the_model_expects(backend):
    """Running-like ankle rate bursts (8 rad/s within 20 ms, as at a real foot strike) are far
    outside q_theta_dot's white torque: with the adaptation the gyro is followed, not gated, and
    the angle stays on the integral of the rate; on gentle motion the scale stays at 1."""
    from ankle_estimator.core.factory import make_estimator as make
    rng = np.random.default_rng(5)
    t = np.arange(0, 4.0, 0.005)
    bursts = np.zeros_like(t)
    for t0 in np.arange(0.3, 4.0, 0.7):       # one burst per "stride": up and back within 0.1 s
        bursts += 8.0 * np.exp(-0.5 * ((t - t0) / 0.012) ** 2) - 8.0 * np.exp(-0.5 * ((t - t0 - 0.06) / 0.012) ** 2)
    rate = 1.5 * np.sin(2 * np.pi * 1.4 * t) + bursts
    theta = np.cumsum(rate) * 0.005
    errors, scales = {}, {}
    for adapt_max in (1.0, 20.0):
        est = make('ukf', body_mass_kg=70.0, backend=backend, q_theta_dot_adapt_max=adapt_max,
                   theta_prior_density=math.inf)
        th = []
        for k, tk in enumerate(t):
            th.append(est.step(Measurement(stamp=float(tk), gyro_y=float(rate[k] + rng.normal(0, 0.025)),
                                           acc_z=float(9.8 + rng.normal(0, 0.08)))).theta)
        err = np.array(th) - theta
        errors[adapt_max] = np.sqrt(np.mean((err - err.mean())[t > 0.5] ** 2))
        scales[adapt_max] = est.health['gated'].get('gyro', 0)
    # measured (python): 0.046 rad and 78 gated gyro samples without, 0.009 rad and 0 gated with
    assert errors[20.0] < 0.3 * errors[1.0] and scales[20.0] < 0.2 * max(scales[1.0], 1)
    gentle = make('ukf', body_mass_kg=70.0, backend=backend)
    for k, tk in enumerate(t):
        gentle.step(Measurement(stamp=float(tk), gyro_y=float(1.5 * np.sin(2 * np.pi * 1.4 * tk) + rng.normal(0, 0.025)),
                                acc_z=float(9.8 + rng.normal(0, 0.08))))
    assert gentle.health['q_theta_dot_scale'] < 1.5

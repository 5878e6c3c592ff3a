"""The native (C) 'ukf' and 'hybrid' against their Python reference classes, the oracle: the same
estimates to 1e-9 (rad, rad/s, N, N m; covariances to 1e-9 of sqrt(P_ii P_jj)) and the same health
(counters identical, NIS to 1e-9 relative, keys in the same order) over whole simulated trials,
clean and with every kind of fault: NaN/Inf and absurd values, stuck sensors, gated outliers,
dropouts and missing topics, duplicate / out-of-order / backward / NaN stamps, gaps, jittered
and epoch stamps, odd EMG containers, numerical overflow; the hybrid in all four input cases,
with and without a given body mass and with a calibration."""
import math
from dataclasses import replace

import numpy as np
import pytest

from ankle_estimator.core.calibration import Calibration
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.interface import Estimate, Measurement
from ankle_estimator.core.native import (ESTIMATE_COLUMNS, NativeHybridEstimator, NativeUKFEstimator,
                                         measurement_arrays)
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

NAN, INF = math.nan, math.inf
ATOL = 1e-9


def _trial(duration=8.0, seed=3, **faults):
    trial = simulate_trial(get_subject(1, seed=1000), 'walk', 3.5, duration_s=duration, rate_hz=200.0,
                           seed=seed, faults=Faults(**faults))
    return measurements_from_trial(trial)


@pytest.fixture(scope='module')
def walk():
    """8 s of walking with a 1.5 s force dropout."""
    return _trial(dropout_windows=[(4.0, 5.5)])


# ------------------------------------------------------------------------------ faults
def _set(ms, k, **values):
    ms[k] = replace(ms[k], **values)


def bad_values(ms):
    """NaN / Inf / out-of-range in every field, NaN where None would be, ints and numpy floats."""
    ms = list(ms)
    for k, field, value in [(300, 'gyro_y', NAN), (305, 'acc_z', INF), (310, 'grf_z', NAN),
                            (315, 'grf_torque_y', -INF), (320, 'gyro_y', 1e4), (325, 'acc_z', -1e5),
                            (330, 'grf_z', -1e6), (335, 'grf_torque_y', 2e3), (340, 'knee', NAN),
                            (345, 'grf_x', INF), (350, 'grf_z', 2e4), (355, 'gyro_y', np.float64(0.3)),
                            (360, 'grf_z', 700), (365, 'acc_z', 10)]:
        _set(ms, k, **{field: value})
    _set(ms, 370, grf_z=NAN, grf_x=None, grf_torque_y=None)     # a /grf message with NaN force
    _set(ms, 371, grf_z=None, grf_torque_y=5.0)                   # torque without force
    return ms


def stuck(ms):
    """The force sensor frozen for 40 samples, the gyro for 15, the accelerometer for 12."""
    ms = list(ms)
    for k in range(600, 640):
        _set(ms, k, grf_z=ms[600].grf_z)
    for k in range(700, 715):
        _set(ms, k, gyro_y=ms[700].gyro_y)
    for k in range(800, 812):
        _set(ms, k, acc_z=ms[800].acc_z)
    return ms


def outliers(ms):
    """A gyro spike, a persistent gyro offset (gated, then released), a force jump."""
    ms = list(ms)
    _set(ms, 500, gyro_y=25.0)
    for k in range(900, 930):
        _set(ms, k, gyro_y=ms[k].gyro_y + 8.0)
    for k in range(1200, 1220):
        _set(ms, k, grf_z=ms[k].grf_z + 2500.0)
    return ms


def missing(ms):
    """Topics missing: IMU only for 1 s, no knee / EMG for 2 s, no IMU for 0.1 s, nothing
    but a stamp."""
    ms = list(ms)
    for k in range(200, 400):
        _set(ms, k, grf_z=None, grf_x=None, grf_torque_y=None, knee=None, emg=None)
    for k in range(1100, 1500):
        _set(ms, k, knee=None, emg=None)
    for k in range(1200, 1220):
        _set(ms, k, gyro_y=None, acc_z=None)
    _set(ms, 1300, gyro_y=None, acc_z=None, grf_z=None, grf_x=None, grf_torque_y=None, knee=None, emg=None)
    return ms


def odd_emg(ms):
    """EMG of the wrong length, as a list, a tuple, 2-D, of ints, 0-d, with NaN, non-contiguous."""
    ms = list(ms)
    wide = np.arange(8.0) / 10.0
    for k, emg in [(400, np.array([0.1, 0.2, 0.3])), (402, [0.1, 0.2, 0.3, 0.4]), (404, (0.1, 0.2, 0.3, 0.4)),
                   (406, np.full((2, 2), 0.2)), (408, np.array([1, 0, 0, 1])), (410, np.array(0.3)),
                   (412, np.array([0.1, NAN, 0.2, 0.3])), (414, wide[::2]), (416, np.full((2, 2), 0.2).T),
                   (418, np.zeros(5)), (420, [])]:
        _set(ms, k, emg=emg)
    return ms


def bad_stamps(ms):
    """Duplicates, out of order, slightly back, NaN / Inf stamps, an int stamp, 0.1 s without
    samples (LSTM ticks missed), a looped clock (3 s back) and a 1 s gap."""
    ms = list(ms)
    out = []
    for k, m in enumerate(ms):
        if 1100 <= k < 1120:
            continue
        t = m.stamp + (-3.0 if k >= 1200 else 0.0) + (1.0 if k >= 1400 else 0.0)
        m = replace(m, stamp=t)
        if k == 1000:
            m = replace(m, stamp=5)                                # an int
        out.append(m)
        if k in (300, 301, 900):
            out.append(m)                                          # duplicated
        if k == 500:
            out[-2], out[-1] = out[-1], out[-2]                    # out of order
        if k == 600:
            out.append(replace(m, stamp=t - 0.001, gyro_y=0.0))    # 1 ms back
        if k in (700, 701):
            out.append(replace(m, stamp=NAN))
        if k == 800:
            out.append(replace(m, stamp=INF))
    return out


def starts_in_stance(ms):
    """The recording starts with the foot loaded (no swing seen yet)."""
    first = next(k for k, m in enumerate(ms) if m.grf_z is not None and m.grf_z > 400.0)
    return ms[first:]


def everything(ms):
    return bad_stamps(odd_emg(missing(outliers(stuck(bad_values(ms))))))


FAULTS = {'clean': list, 'bad_values': bad_values, 'stuck': stuck, 'outliers': outliers,
          'missing': missing, 'odd_emg': odd_emg, 'bad_stamps': bad_stamps, 'starts_in_stance': starts_in_stance}


# ------------------------------------------------------------------------------ comparison
def _row(e: Estimate):
    """The estimate's numbers as returned (the reference returns its last Estimate object again
    on a bad stamp, and the calibrated hybrid scales that object's covariance once more)."""
    return [e.stamp, e.theta, e.theta_dot, e.grf_z, e.torque], e.covariance.copy()


def _rows(rows):
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


def assert_same_health(ref: dict, nat: dict):
    assert list(ref) == list(nat)
    for key, a in ref.items():
        b = nat[key]
        if isinstance(a, dict):
            assert list(a) == list(b), key
            for sensor in a:
                assert b[sensor] == pytest.approx(a[sensor], rel=1e-9, abs=1e-12), (key, sensor)
                assert type(b[sensor]) is type(a[sensor]), (key, sensor)
        elif isinstance(a, float):
            assert b == pytest.approx(a, rel=1e-9, abs=1e-12), key
        else:
            assert a == b and type(a) is type(b), key


def assert_same_covariances(ref, nat):
    """Equal to 1e-9 relative to the scale of each element, sqrt(P_ii P_jj)."""
    d = np.sqrt(np.abs(np.diagonal(ref, axis1=1, axis2=2)))
    scale = d[:, :, None] * d[:, None, :]
    assert (np.abs(nat - ref) <= 1e-9 * scale + 1e-300).all(), np.abs(nat - ref).max()


def run_both(make_ref, make_nat, ms, check_every=500):
    """Step the reference and the native estimator through ``ms``; compare every estimate, the
    health every ``check_every`` steps and at the end, and the final state."""
    ref, nat = make_ref(), make_nat()
    out_ref, out_nat = [], []
    with np.errstate(all='ignore'):         # the overflow scenario overflows in numpy too
        for k, m in enumerate(ms):
            out_ref.append(_row(ref.step(m)))
            out_nat.append(_row(nat.step(m)))
            if k % check_every == 0:
                assert_same_health(ref.health, nat.health)
    x_ref, cov_ref = _rows(out_ref)
    x_nat, cov_nat = _rows(out_nat)
    np.testing.assert_array_equal(x_nat[:, 0], x_ref[:, 0])
    np.testing.assert_allclose(x_nat[:, 1:], x_ref[:, 1:], rtol=0, atol=ATOL)
    assert_same_covariances(cov_ref, cov_nat)
    assert_same_health(ref.health, nat.health)
    for a, b in zip(ref.state if hasattr(ref, 'state') else ref.ukf.state, nat.state):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    health = ref.health
    assert (nat.body_mass_kg, nat.body_mass_source) == (health['body_mass_kg'], health['body_mass_source'])
    return health


def ukf_pair(**config):
    return (lambda: make_estimator('ukf', backend='python', **config),
            lambda: make_estimator('ukf', backend='native', **config))


def hybrid_pair(**kwargs):
    return (lambda: make_estimator('hybrid', backend='python', **kwargs),
            lambda: make_estimator('hybrid', backend='native', **kwargs))


# ------------------------------------------------------------------------------ tests
@pytest.mark.parametrize('fault', list(FAULTS))
def test_ukf_equals_the_reference(fault, walk):
    health = run_both(*ukf_pair(), FAULTS[fault](walk))
    assert health['steps'] > 1500 and health['body_mass_source'] == 'estimated'
    if fault == 'bad_values':
        assert set(health['rejected']) == {'gyro', 'acc', 'grf', 'grf_torque'}
    if fault == 'stuck':
        assert set(health['stuck']) == {'gyro', 'acc', 'grf'}
    if fault == 'outliers':
        # the spike is gated; the persistent offset is gated at first, then followed through
        # the adapted Q of theta_dot (FilterEstimator._adapt_q) before the gate releases it
        assert health['gated']['gyro'] >= 2 and health['gated']['grf'] >= 10
    if fault == 'bad_stamps':
        assert all(health[k] >= 1 for k in ('bad_stamps', 'duplicate_stamps', 'out_of_order', 'time_backward',
                                            'time_gaps'))


@pytest.mark.parametrize('fault', list(FAULTS))
def test_hybrid_equals_the_reference(fault, walk):
    health = run_both(*hybrid_pair(), FAULTS[fault](walk))
    assert 'lstm_grf' in health['nis'] and 'lstm_theta' in health['nis']


@pytest.mark.parametrize('case', ['I', 'II', 'III', 'IV'])
def test_hybrid_equals_the_reference_in_every_input_case_with_every_fault(case, walk):
    run_both(*hybrid_pair(input_case=case), everything(walk))


def test_hybrid_with_a_given_body_mass_and_a_calibration(walk):
    run_both(*hybrid_pair(body_mass_kg=72.0), everything(walk))
    calibration = Calibration(body_mass_kg=None, theta_offset_rad=0.04, theta_var_scale=2.0,
                              grf_var_scale=0.5, grf_dropout_var_scale=3.0)
    run_both(*hybrid_pair(calibration=calibration), everything(walk))     # NaN stamps return the last


def test_ukf_with_a_given_body_mass_and_other_parameters(walk):
    run_both(*ukf_pair(body_mass_kg=68.0, gate_max_consecutive=3, stuck_repeats=4, alpha=0.5, kappa=1.0),
             everything(walk))
    run_both(*ukf_pair(gate_probability=1.0, theta_prior_density=math.inf, theta_leak_time_s=3.0),
             everything(walk))


@pytest.mark.parametrize('faults', [dict(jitter_s=2e-4), dict(nan_rate=0.02, stuck=[(2.0, 3.0)], saturate_n=900.0),
                                    dict(random_dropouts=2)])
def test_simulator_faults(faults):
    ms = _trial(seed=7, **faults)
    run_both(*ukf_pair(), ms)
    run_both(*hybrid_pair(), ms)


def test_epoch_stamps_alternate_between_a_few_dts(walk):
    """Stamps of a wall clock (1.7e9 s): dt alternates between float values 2.4e-7 s apart, so
    the process model is recomputed at most steps (C keeps it per dt)."""
    ms = [replace(m, stamp=1.7e9 + m.stamp) for m in walk]
    assert len({b.stamp - a.stamp for a, b in zip(ms, ms[1:])}) >= 2
    run_both(*ukf_pair(), ms)
    run_both(*hybrid_pair(), ms)


def test_numerical_overflow_reinitializes_both_alike(walk, monkeypatch):
    """A process noise that overflows: the state becomes non-finite and is re-initialized; in
    the force dropout the covariance is repaired at every step. (The configuration refuses such
    a q_grf, issue 17; its range is lifted here to reach the numerical guards.)"""
    from ankle_estimator.core.filters import model
    monkeypatch.setitem(model.FILTER_RANGES, 'q_grf', (0.0, math.inf))
    health = run_both(*ukf_pair(q_grf=1e307), walk)
    assert health['resets'] > 10 and health['covariance_repairs'] > 10


def test_reset_and_fresh_estimates_of_the_native_backend(walk):
    used, fresh = NativeHybridEstimator(), NativeHybridEstimator()
    for m in walk[:900]:
        used.step(m)
    used.reset()
    assert used.health == fresh.health
    a, b = used.step(walk[0]), used.step(walk[1])
    assert isinstance(a, Estimate) and a is not b and a.covariance is not b.covariance
    assert a.covariance.shape == (3, 3) and a.covariance.dtype == np.float64 and a.covariance.flags.writeable
    np.testing.assert_array_equal(a.x, fresh.step(walk[0]).x)


def test_wrong_input_behaves_as_the_reference():
    """A stamp that is no number: the hybrid raises TypeError (as math.isfinite), the UKF counts
    a bad stamp; None is absent, NaN present and rejected; other values go through float()."""
    for backend in ('python', 'native'):
        hybrid = make_estimator('hybrid', backend=backend)
        with pytest.raises(TypeError):
            hybrid.step(Measurement(stamp=None, gyro_y=0.0))
        ukf = make_estimator('ukf', backend=backend)
        ukf.step(Measurement(stamp='1.0', gyro_y=0.0))
        ukf.step(Measurement(stamp=0.0, gyro_y=None, grf_z=NAN))
        estimate = ukf.step(Measurement(stamp=0.005, gyro_y='0.5', acc_z=True))   # float() of each
        assert ukf.health['bad_stamps'] == 1 and ukf.health['rejected'] == {'grf': 1}
        assert estimate.theta_dot > 0.0 and ukf.health['nis']['acc'] > 0.0


def test_factory_backends():
    assert isinstance(make_estimator('ukf'), NativeUKFEstimator)
    assert isinstance(make_estimator('hybrid', input_case='II'), NativeHybridEstimator)
    assert type(make_estimator('ukf', backend='python')).__name__ == 'UnscentedKalmanFilterEstimator'
    assert type(make_estimator('ukf', ukf_backend='filterpy')).__name__ == 'UnscentedKalmanFilterEstimator'
    assert type(make_estimator('kf')).__name__ == 'KalmanFilterEstimator'
    with pytest.raises(ValueError, match="unknown backend 'c'"):
        make_estimator('ukf', backend='c')
    with pytest.raises(ValueError, match='not input case II'):
        make_estimator('hybrid', input_case='II', model_path=str(make_estimator('hybrid').model.path))


# ------------------------------------------------------------------------------ step_many
def _step_all(est, ms):
    """step() on each Measurement: the estimates as step_many's rows, the row of a step that
    raised NaN (the exception kept)."""
    rows, errors = np.full((len(ms), ESTIMATE_COLUMNS), NAN), {}
    for k, m in enumerate(ms):
        try:
            e = est.step(m)
        except Exception as exc:        # noqa: BLE001 -- compared with step_many's error
            errors[k] = exc
            continue
        rows[k] = [e.stamp, e.theta, e.theta_dot, e.grf_z, e.torque, *e.covariance.ravel()]
    return rows, errors


def _step_many_all(est, ms):
    """step_many over the arrays of ``ms``, called again after each early stop: (rows, errors,
    where it stopped)."""
    arrays = measurement_arrays(ms)
    rows, errors, stops = np.full((len(ms), ESTIMATE_COLUMNS), NAN), {}, []
    start = 0
    while start < len(ms):
        stop, error = est.step_many(*arrays, rows, start)
        assert start < stop or error is not None
        if error is not None:
            errors[stop] = error
            stop += 1
        stops.append(stop)
        start = stop
    return rows, errors, stops


def _without_odd_sized_emg(ms):
    """odd_emg's faults that step_many's arrays can hold (an EMG of another size cannot)."""
    return [m if m.emg is None or np.size(m.emg) == 4 else replace(m, emg=None) for m in ms]


@pytest.mark.parametrize('estimator', ['ukf', 'hybrid'])
@pytest.mark.parametrize('fault', list(FAULTS))
def test_step_many_equals_step(estimator, fault, walk):
    """step_many on arrays gives bitwise the estimates and the health of step() on each
    Measurement, clean and with every fault, in one call."""
    ms = _without_odd_sized_emg(FAULTS[fault](walk))
    one, many = make_estimator(estimator), make_estimator(estimator)
    expected, _ = _step_all(one, ms)
    rows, errors, stops = _step_many_all(many, ms)
    np.testing.assert_array_equal(rows, expected)
    assert errors == {} and stops == [len(ms)]
    assert one.health == many.health and one.state[0].tolist() == many.state[0].tolist()


@pytest.mark.parametrize('case', ['I', 'II', 'III', 'imu_grf', 'imu_only'])
def test_step_many_equals_step_in_every_input_case(case, walk):
    ms = _without_odd_sized_emg(everything(walk))
    one, many = make_estimator('hybrid', input_case=case), make_estimator('hybrid', input_case=case)
    np.testing.assert_array_equal(_step_many_all(many, ms)[0], _step_all(one, ms)[0])
    assert one.health == many.health


def patch_filter_spec(monkeypatch, prior_variance=None, max_dt=None):
    """Native estimators built from now on with this prior variance on every state, and a
    process model that raises RuntimeError('no model for dt ...') at a dt beyond ``max_dt``."""
    from ankle_estimator.core import native
    real_spec = native._filter_spec

    def spec(ukf):
        values = real_spec(ukf)
        process = values['process']

        def failing(dt):
            if max_dt is not None and dt > max_dt:
                raise RuntimeError(f'no model for dt {dt:.3f} s')
            return process(dt)
        if prior_variance is not None:
            values['P0'] = np.diag(np.full(ukf.n, prior_variance))
        return dict(values, process=failing)
    monkeypatch.setattr(native, '_filter_spec', spec)


@pytest.mark.parametrize('prior_variance', [1e301, INF])
def test_step_many_stops_after_an_estimate_that_may_not_be_finite(prior_variance, walk, monkeypatch):
    """A prior covariance of 1e301 (finite, beyond what step_many calls surely finite) or Inf
    (the filter re-initializes to it at every step): step_many stops after every such estimate
    (the caller's estimate_is_finite decides) and goes on from there as step() does."""
    patch_filter_spec(monkeypatch, prior_variance=prior_variance)
    ms = walk[:300]
    one, many = NativeUKFEstimator(), NativeUKFEstimator()
    with np.errstate(all='ignore'):
        expected, _ = _step_all(one, ms)
        rows, errors, stops = _step_many_all(many, ms)
    np.testing.assert_array_equal(rows, expected)
    suspect = ~(np.isfinite(expected).all(axis=1) & (np.abs(expected[:, 5:]) <= 1e300).all(axis=1))
    assert suspect.sum() > 10 and errors == {}
    assert stops == [k + 1 for k in np.flatnonzero(suspect)] + ([] if suspect[-1] else [len(ms)])
    assert one.health == many.health


def test_step_many_stops_at_a_step_that_raises(walk, monkeypatch):
    """A Python call of the step that fails (the process model at a dt beyond 0.05 s: at the
    stamp steps, and after them until one is short again): step_many returns that exception at
    its row, the rows before written, and goes on from the next row as step() does after
    raising."""
    patch_filter_spec(monkeypatch, max_dt=0.05)
    ms = [replace(m, stamp=m.stamp + (0.1 if k >= 300 else 0.0) + (0.2 if k >= 900 else 0.0))
          for k, m in enumerate(walk)]
    one, many = NativeUKFEstimator(), NativeUKFEstimator()
    expected, expected_errors = _step_all(one, ms)
    rows, errors, stops = _step_many_all(many, ms)
    assert sorted(errors) == sorted(expected_errors) and min(errors) == 300 and 900 in errors
    assert [str(e) for e in errors.values()] == [str(e) for e in expected_errors.values()]
    assert all(isinstance(e, RuntimeError) for e in errors.values())
    assert stops == [k + 1 for k in sorted(errors)] + [len(ms)]
    np.testing.assert_array_equal(rows, expected)
    assert one.health == many.health


def test_step_many_refuses_arrays_of_another_shape_or_type(walk):
    est = make_estimator('hybrid')
    stamps, values, present, emg = measurement_arrays(walk[:10])
    out = np.zeros((10, ESTIMATE_COLUMNS))
    for bad, match in [((stamps[:9], values, present, emg, out), 'values'),
                       ((stamps, values.astype(np.float32), present, emg, out), 'values'),
                       ((stamps, values, present.astype(np.uint8), emg, out), 'present'),
                       ((stamps, values, present, emg, np.zeros((10, 13))), 'out'),
                       ((stamps, values, present, emg, out[::-1]), 'contiguous'),
                       ((stamps, values.T.copy(), present, emg, out), 'values')]:
        with pytest.raises((ValueError, BufferError), match=match):
            est.step_many(*bad)
    out.flags.writeable = False
    with pytest.raises((ValueError, BufferError)):
        est.step_many(stamps, values, present, emg, out)
    assert est.health['steps'] == 0
    with pytest.raises(ValueError, match='EMG of size 3'):
        measurement_arrays([replace(walk[0], emg=np.zeros(3))])


def test_ukf_equals_the_reference_when_the_body_mass_converges_late():
    """A noisy accelerometer (2 m/s^2) for 45 s: the ratios F_z / acc_z form no cluster at the
    top, and after the first 4000 loaded samples (the window) the search backs off from every
    10 to every 100; then 15 s clean, and the estimate converges at one of those searches."""
    rng = np.random.default_rng(0)
    ms = [replace(m, acc_z=m.acc_z + 2.0 * rng.standard_normal()) if m.stamp < 45.0 else m
          for m in _trial(duration=60.0)]
    reference, _ = ukf_pair()
    mass = reference().mass
    for m in ms[:9000]:
        mass.add(m.grf_z, m.acc_z, m.stamp)
    assert mass._count > 4000 and mass.source == 'prior'
    health = run_both(*ukf_pair(), ms, check_every=2000)
    assert health['body_mass_source'] == 'estimated'

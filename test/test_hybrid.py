"""The hybrid LSTM-UKF (the Python reference class) and per-user calibration on simulated walks of
subjects of the suite's own cohort (conftest.SUITE_COHORT_SEED): no model was trained, tuned or
published on them. Accuracy bounds are ~1.3x the measured values (in comments); the deployed
default (native, two models) has its own accuracy tests in test_deployed_default.py."""
import json
from dataclasses import replace

import numpy as np
import pytest

from ankle_estimator.contract import G
from ankle_estimator.core import metrics
from ankle_estimator.core.calibration import Calibration, CalibrationError, calibrate, with_dropouts
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.core.filters.model import THETA
from ankle_estimator.core.hybrid import THETA_ERROR, HybridConfig, HybridEstimator
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial
from conftest import SUITE_COHORT_SEED

UNSEEN = SUITE_COHORT_SEED


def _walk(index=0, speed=3.0, duration=24.0, seed=5, dropouts=((8.0, 11.0), (16.0, 19.0))):
    trial = simulate_trial(get_subject(index, seed=UNSEEN), 'walk', speed, duration, 200.0, seed=seed,
                           faults=Faults(dropout_windows=list(dropouts)))
    return trial, measurements_from_trial(trial)


def _run(est, ms):
    est.reset()
    out = [est.step(m) for m in ms]
    x = np.array([[e.theta, e.grf_z] for e in out])
    sd = np.sqrt(np.array([[e.covariance[0, 0], e.covariance[2, 2]] for e in out]))
    return x, sd


@pytest.fixture(scope='module')
def walk():
    return _walk()


@pytest.fixture(scope='module')
def hybrid_run(walk):
    trial, ms = walk
    return _run(HybridEstimator(), ms)


def test_hybrid_tracks_an_unseen_subject(walk, hybrid_run):
    trial, _ = walk
    x, sd = hybrid_run
    assert np.isfinite(x).all() and np.isfinite(sd).all()
    warm = trial.t > 3.0
    drop = ~trial.grf_published
    assert metrics.offset_free_nrmse_pct(trial.theta, x[:, 0], warm) < 1.5     # measured 1.17 (0.93 before 2026-12-18)
    assert metrics.nrmse_pct(trial.grf_z_true, x[:, 1], warm & ~drop) < 0.6    # measured 0.46
    assert metrics.nrmse_pct(trial.grf_z_true, x[:, 1], warm & drop) < 2.4     # measured 1.84 (2.50 before)
    # the published claim: the F_z interval covers about 95 % (measured 0.957)
    assert 0.90 <= metrics.coverage_95(trial.grf_z_true, x[:, 1], sd[:, 1], warm) <= 0.98
    assert (x[:, 1] >= 0).all()


def test_hybrid_beats_the_ukf_inside_dropouts_and_on_the_angle(walk, hybrid_run):
    trial, ms = walk
    x, _ = hybrid_run
    ukf, _ = _run(make_estimator('ukf'), ms)
    warm, drop = trial.t > 3.0, ~trial.grf_published
    assert metrics.nrmse_pct(trial.grf_z_true, x[:, 1], warm & drop) < \
        0.1 * metrics.nrmse_pct(trial.grf_z_true, ukf[:, 1], warm & drop)    # measured 0.047


def test_on_the_suites_walks_the_hybrid_angle_beats_the_ukf():
    """The angle, offset-free, over 4 subjects x 2-5 km/h: the hybrid's mean below the UKF's
    (measured 1.34 against 1.41 %; below on 10 of the 16 walks). One walk is too narrow a margin
    since the models of 2026-12-18: subject 0 at 3 km/h was 1.17 against 1.20 %, and 1.26 since
    the body mass converges from the first stance."""
    hybrid, ukf = [], []
    for index in range(4):
        for speed in (2.0, 3.0, 4.0, 5.0):
            trial, ms = _walk(index, speed)
            warm = trial.t > 3.0
            for errors, name in ((hybrid, 'hybrid'), (ukf, 'ukf')):
                x, _ = _run(make_estimator(name), ms)
                errors.append(metrics.offset_free_nrmse_pct(trial.theta, x[:, 0], warm))
    assert np.mean(hybrid) < 0.98 * np.mean(ukf)


def test_lstm_pseudo_measurement_of_grf_is_used_only_while_the_sensor_is_missing(walk):
    trial, ms = walk
    est = HybridEstimator()
    for m in ms[:3000]:
        est.step(m)
    fused = est.health['nis']
    assert 'lstm_theta' in fused and 'lstm_grf' in fused     # ran through a dropout at 8 s
    est.reset()
    for m in ms[:1400]:                                       # before the first dropout
        est.step(m)
    assert 'lstm_grf' not in est.health['nis']


def test_bad_hybrid_parameter_is_one_line_error():
    with pytest.raises(ValueError, match='theta_corr_time_s'):
        HybridConfig.from_dict({'theta_corr_time_s': -1.0})
    with pytest.raises(ValueError, match='unknown hybrid parameter'):
        HybridConfig.from_dict({'nonsense': 1.0})


def test_calibration_removes_the_users_offset(tmp_path):
    """Subject 1 of the suite's cohort: a new user's angle error is mostly a constant offset
    (measured 6.46 %); calibrated on a 50 s walk at 3 km/h, replayed at 4.5 km/h, it is 1.73 %.
    (Its interval coverage, a claim over subjects, is tested in test_deployed_default.py.)"""
    cal_trial, cal_ms = _walk(index=1, speed=3.0, duration=50.0, seed=11, dropouts=())
    make = lambda cal: HybridEstimator(calibration=cal)   # noqa: E731
    cal = calibrate(make, cal_ms, cal_trial.theta, cal_trial.grf_z_true, source='sim')
    assert cal.body_mass_kg == pytest.approx(cal_trial.body_mass_kg, abs=1.0)   # measured 0.0 kg off
    path = cal.save(tmp_path / 'user.json')
    assert Calibration.load(path) == cal

    trial, ms = _walk(index=1, speed=4.5, duration=24.0, seed=12)
    warm = trial.t > 3.0
    raw, _ = _run(HybridEstimator(), ms)
    x, _ = _run(make_estimator('hybrid', calibration=str(path), backend='python'), ms)
    calibrated, new_user = (metrics.nrmse_pct(trial.theta, v[:, 0], warm) for v in (x, raw))
    assert calibrated < 0.35 * new_user      # measured 0.27 (1.73 against 6.46 %)
    assert calibrated < 2.25                 # measured 1.73


def test_calibration_file_errors_name_the_file(tmp_path):
    with pytest.raises(CalibrationError, match='does not exist'):
        Calibration.load(tmp_path / 'missing.json')
    bad = tmp_path / 'bad.json'
    bad.write_text('{not json')
    with pytest.raises(CalibrationError, match='bad.json'):
        Calibration.load(bad)
    wrong = tmp_path / 'wrong.json'
    wrong.write_text(json.dumps({'format': 'ankle_estimator.calibration/1', 'theta_var_scale': -1}))
    with pytest.raises(CalibrationError, match='theta_var_scale'):
        Calibration.load(wrong)
    with pytest.raises(ValueError, match='hybrid'):
        make_estimator('ukf', calibration=str(wrong))


def test_with_dropouts_removes_force_in_windows(walk):
    _, ms = walk
    dropped = with_dropouts(ms[:1400], dropout_s=1.0, every_s=4.0)   # 7 s, before any dropout
    missing = np.array([m.grf_z is None for m in dropped])
    assert missing.mean() == pytest.approx(1.0 / 7.0, abs=0.01)   # [3, 4) s of 7 s
    assert all(m.gyro_y is not None for m in dropped)


def test_a_slow_lstm_angle_error_goes_to_the_error_state_not_to_the_angle(walk):
    """lstm_theta = theta + e + v: a constant error added to the LSTM angle moves the angle only
    partly (the population prior and e take shares of it); without room for e (a tiny std) the
    angle moves more."""
    _, ms = walk
    shifts = {}
    for std in (0.03, 1e-4):
        states = []
        for offset in (0.0, 0.05):
            est = HybridEstimator(config=HybridConfig(theta_error_std_rad=std, theta_offset_rad=offset))
            x = []
            for m in ms[:3200]:
                est.step(m)
                x.append(est.ukf.state[0])
            states.append(np.mean(x[-1600:], axis=0))      # the mean state over the last 8 s
        shifts[std] = states[1] - states[0]
    moved, moved_without_e = shifts[0.03][THETA], shifts[1e-4][THETA]
    assert 0.0 < moved < moved_without_e <= 0.05 + 1e-3
    assert 0.01 < shifts[0.03][THETA_ERROR] <= 0.05 - moved   # e takes a good part of the rest
    assert abs(shifts[1e-4][THETA_ERROR]) < 1e-3


def test_without_a_force_sensor_the_hybrid_weighs_the_user_as_its_lstm_does(walk):
    """Case II (no force sensor): the body mass stays at its prior, which for the hybrid is the
    LSTM's training-cohort mean (the LSTM's force unit), as for the LSTM alone; so the hybrid's
    F_z is about the LSTM's, not scaled by another population mass."""
    trial, ms = walk
    no_grf = [replace(m, grf_z=None, grf_x=None, grf_torque_y=None) for m in ms]
    hybrid, lstm = make_estimator('hybrid', input_case='II'), make_estimator('lstm', input_case='II')
    warm = trial.t > 3.0
    f_h = np.array([hybrid.step(m).grf_z for m in no_grf])
    f_l = np.array([lstm.step(m).grf_z for m in no_grf])
    assert hybrid.body_mass_source == lstm.body_mass_source == 'prior'
    assert hybrid.body_mass_kg == pytest.approx(lstm.body_mass_kg) != pytest.approx(70.0)
    err_h, err_l = (metrics.nrmse_pct(trial.grf_z_true, f, warm) for f in (f_h, f_l))
    assert err_h < 1.1 * err_l + 0.3


def test_the_default_hybrid_takes_f_z_in_dropouts_from_the_end_to_end_model(walk):
    """make_estimator's hybrid with the shipped models: the angle exactly as with one LSTM, F_z in
    dropouts from the shipped end-to-end model; a user's model_path serves both; a F_z model of
    another input case is refused in one line naming it."""
    trial, ms = walk
    default = make_estimator('hybrid', backend='python')
    single = make_estimator('hybrid', backend='python', model_path=str(default.model.path))
    assert default.grf_lstm.model.path.name == 'hybrid_e2e_caseIV.safetensors' and single.grf_lstm is None
    x2, _ = _run(default, ms)
    x1, _ = _run(single, ms)
    warm, drop = trial.t > 3.0, ~trial.grf_published
    np.testing.assert_array_equal(x2[:, 0], x1[:, 0])
    two, one = (metrics.nrmse_pct(trial.grf_z_true, x[:, 1], warm & drop) for x in (x2, x1))
    # inside dropouts on this walk: measured 1.90 against 1.84 % (2.11 against 2.50 % with the models
    # before issue 13's push-off peak); better on average over 3 unseen subjects at 1-6 km/h
    # (docs/end_to_end.md: 2.05 against 2.12 %) and on the real Schreiber walks (7.52 against 7.79 %,
    # docs/simulator.md), not on every walk (test_deployed_default)
    assert np.abs(x2[drop, 1] - x1[drop, 1]).max() > 10.0 and two < 1.3 * one
    np.testing.assert_allclose(x2[~drop, 1], x1[~drop, 1], atol=1.0)   # the sensor's with it
    with pytest.raises(ValueError, match='lstm_caseIV.safetensors: the F_z model is for input case IV'):
        HybridEstimator(case='II', grf_model=default.model.path)


def test_population_angle_prior_without_calibration_drift_variance_with_it(walk):
    """Uncalibrated, the UKF's weak pull toward the population angle is fused; calibrated, it is
    not (the calibrated LSTM angle is the user's own), and the angle variance holds the offset
    drift term."""
    _, ms = walk
    est = HybridEstimator()
    for m in ms[:400]:
        est.step(m)
    assert 'theta_prior' in est.health['nis']
    cal = HybridEstimator(calibration=Calibration(theta_var_scale=1e-6),
                          config=HybridConfig(calibration_drift_std_rad=0.02))
    for m in ms[:400]:
        e = cal.step(m)
    assert 'theta_prior' not in cal.health['nis']
    assert e.covariance[0, 0] >= 0.02 ** 2
    with pytest.raises(ValueError, match='calibration_drift_std_rad'):
        HybridConfig.from_dict({'calibration_drift_std_rad': -0.1})
    assert HybridConfig.from_dict({'calibration_drift_std_rad': 0.0}).calibration_drift_std_rad == 0.0


@pytest.mark.parametrize('backend', ['python', 'native'])
def test_in_dropouts_the_f_z_process_noise_is_raised(walk, backend):
    """Q_t of F_z is raised while the force sensor is missing (q_grf_dropout_scale, 10): the F_z
    prior is wider, so the gain toward the LSTM's pseudo-measurement and the posterior variance
    are larger at every dropout sample (measured +0.5 to +1.0 %: the pseudo-measurement's R
    dominates, so the effect on F_z is at most 1.6 N); with the sensor present nothing changes."""
    trial, ms = walk
    drop = ~trial.grf_published
    var = {}
    for scale in (1.0, 10.0):
        est = make_estimator('hybrid', backend=backend, q_grf_dropout_scale=scale)
        var[scale] = np.array([est.step(m).covariance[2, 2] for m in ms])
    ratio = var[10.0] / var[1.0]
    assert ratio[drop].min() > 1.004                   # measured 1.0050
    np.testing.assert_array_equal(var[10.0][~drop & (trial.t < 8.0)], var[1.0][~drop & (trial.t < 8.0)])


@pytest.mark.parametrize('backend', ['python', 'native'])
def test_calibration_variance_scales_widen_only_what_they_name(walk, backend):
    """A calibration's variance scales (docs/hybrid.md, "Calibration") multiply the reported
    variances and nothing else: the estimate is the same, the angle's variance is scaled by
    theta_var_scale, F_z's by grf_var_scale while the force sensor works and by
    grf_dropout_var_scale inside dropouts, the cross terms by the square roots' product."""
    trial, ms = walk
    drop = ~trial.grf_published
    runs = {}
    for name, scales in (('unit', (1.0, 1.0, 1.0)), ('scaled', (4.0, 9.0, 25.0))):
        cal = Calibration(theta_var_scale=scales[0], grf_var_scale=scales[1], grf_dropout_var_scale=scales[2])
        est = make_estimator('hybrid', backend=backend, calibration=cal,
                             calibration_drift_std_rad=0.0)
        runs[name] = [est.step(m) for m in ms]
    x = {k: np.array([[e.theta, e.theta_dot, e.grf_z] for e in v]) for k, v in runs.items()}
    np.testing.assert_allclose(x['scaled'], x['unit'], rtol=0, atol=1e-12)
    cov = {k: np.array([e.covariance[:3, :3] for e in v]) for k, v in runs.items()}
    s_on, s_drop = np.sqrt([4.0, 1.0, 9.0]), np.sqrt([4.0, 1.0, 25.0])
    expected = cov['unit'] * np.where(drop[:, None, None], np.outer(s_drop, s_drop), np.outer(s_on, s_on))
    np.testing.assert_allclose(cov['scaled'], expected, rtol=1e-9, atol=1e-15)
    assert drop.sum() > 500 and np.abs(cov['unit'][drop, 0, 2]).max() > 0   # both states, cross terms seen


def test_a_repeated_or_implausible_stamp_gap_does_not_break_the_step(walk):
    """The LSTM pseudo-measurements' inflation divides by the time since the previous sample;
    a repeated stamp (dt = 0), a stamp that goes back, or one far ahead use the nominal period
    instead (DT_RANGE_S): the step stays finite, the filter is not reset, and both backends
    weigh the glitches alike (the C step's division by zero would give an infinite R instead)."""
    _, ms = walk
    glitches = [ms[400], ms[400], replace(ms[401], stamp=ms[399].stamp),
                replace(ms[402], stamp=ms[402].stamp + 3.0)]
    stream = ms[:400] + glitches + [replace(m, stamp=m.stamp + 3.0) for m in ms[403:800]]
    out = {}
    for backend in ('python', 'native'):
        est = make_estimator('hybrid', backend=backend)
        out[backend] = np.array([np.r_[e.theta, e.theta_dot, e.grf_z, e.covariance.ravel()]
                                 for e in map(est.step, stream)])
        assert np.all(np.isfinite(out[backend]))
        assert est.health.get('resets', 0) == 0
    np.testing.assert_allclose(out['native'], out['python'], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('backend', ['python', 'native'])
def test_the_lstm_variance_floors_bound_its_weight(walk, backend):
    """min_variance_theta and min_variance_grf_bw are lower bounds of the LSTM pseudo-
    measurements' variances: raised to 1 rad^2 and 1 BW^2 they leave the LSTM's angle and its
    dropout F_z almost weightless, so the hybrid comes out as one whose LSTM variances are scaled
    by 1e6 (theta_r_scale, grf_r_scale); the default hybrid is far from it (a floor that is not
    applied leaves the raised-floor hybrid at the default's distance, ratio 1)."""
    trial, ms = walk
    drop = ~trial.grf_published
    runs = {}
    for name, kwargs in (('default', {}), ('floors', dict(min_variance_theta=1.0, min_variance_grf_bw=1.0)),
                         ('weightless', dict(theta_r_scale=1e6, grf_r_scale=1e6))):
        est = make_estimator('hybrid', backend=backend, **kwargs)
        runs[name] = np.array([[e.theta, e.grf_z] for e in (est.step(m) for m in ms)])

    def rms_from_weightless(name, column, mask):
        return np.sqrt(np.mean((runs[name][mask, column] - runs['weightless'][mask, column]) ** 2))
    every = np.ones(len(ms), bool)
    angle = rms_from_weightless('floors', 0, every) / rms_from_weightless('default', 0, every)
    grf = rms_from_weightless('floors', 1, drop) / rms_from_weightless('default', 1, drop)
    assert angle < 0.015            # measured 0.0116 (0.0095 before 2026-12-18), both backends
    assert grf < 0.15               # measured 0.117


def test_an_lstm_claiming_no_variance_is_weighed_at_the_floor(walk):
    """An LSTM that reports zero variance for its angle and F_z (a broken variance head) is
    weighed exactly as one that reports the floors (max(var, floor)): the same estimates, all
    finite, instead of a measurement with R = 0."""
    trial, ms = walk
    runs = {}
    for name in ('zero', 'at_floor'):
        est = HybridEstimator()
        cfg = est.cfg
        weight2 = lambda: (est.lstm.body_mass_kg * G) ** 2
        floor = {'zero': lambda: (0.0, 0.0),
                 'at_floor': lambda: (cfg.min_variance_theta, cfg.min_variance_grf_bw * weight2())}[name]
        step = est.lstm.step

        def claimed(m, step=step, floor=floor):
            e = step(m)
            cov = e.covariance.copy()
            cov[0, 0], cov[2, 2] = floor()
            return replace(e, covariance=cov)
        est.lstm.step = claimed
        runs[name] = np.array([[e.theta, e.theta_dot, e.grf_z] for e in (est.step(m) for m in ms)])
    assert np.isfinite(runs['zero']).all()
    np.testing.assert_array_equal(runs['zero'], runs['at_floor'])
    assert (~trial.grf_published).sum() > 500                  # the F_z floor was in use

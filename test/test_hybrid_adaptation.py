"""The hybrid's noise adaptation (docs/hybrid.md, "Noise adaptation") on simulated subjects no
model was trained, tuned or published on (the suite's own cohort, conftest.SUITE_COHORT_SEED, and
a subject of seed 3000 whose gait varies beyond the simulated cohort's; never the training cohort,
seed 0, the adaptation's tuning cohort, seed 2000, nor the test set, seed 1000):
an LSTM whose angle is made wrong loses weight within a stride or two and the hybrid's angle
stays at the UKF's or better; it regains the weight when the LSTM is right again; inside an
early force dropout of a user heavier than the LSTM's prior mass the F_z scale fit makes the
hybrid's F_z better than the LSTM's and the UKF's; Python and C give the same estimates with
the adaptation at work. Bounds are about 1.3x the measured values (measured in comments)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from ankle_estimator.core import metrics
from ankle_estimator.core.calibration import Calibration
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.core.hybrid import THETA_ERROR, HybridConfig, HybridEstimator
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

from conftest import SUITE_COHORT_SEED
from test_native import everything, hybrid_pair, run_both

OFF = {'noise_adaptation': False}
#: The stride memory (test_stride_memory.py) off in both arms where the adaptation alone is compared.
NO_MEMORY = {'stride_memory': False}


def _walk(subject, speed, duration, seed=71, dropouts=((11.0, 12.0),), **kwargs):
    trial = simulate_trial(get_subject(subject, seed=SUITE_COHORT_SEED, **kwargs), 'walk', speed, duration, 200.0,
                           seed=seed, faults=Faults(dropout_windows=list(dropouts)))
    return trial, measurements_from_trial(trial)


def _swing_scaled(hybrid, start_s=0.0, end_s=np.inf):
    """Make the python hybrid's LSTM angle wrong from ``start_s`` to ``end_s`` after its first
    sample: its swing around its running mean x1.6 (the shape of another person's gait)."""
    step, state = hybrid.lstm.step, {}
    reset = hybrid.reset

    def wrong(m):
        e = step(m)
        t0 = state.setdefault('t0', m.stamp)
        mean = state.get('mean', e.theta)
        mean = state['mean'] = mean + 0.002 * (e.theta - mean)
        if start_s <= m.stamp - t0 < end_s:
            return replace(e, theta=mean + 1.6 * (e.theta - mean))
        return e
    hybrid.lstm.step = wrong
    hybrid.reset = lambda: (reset(), state.clear())
    return hybrid


def _run(estimator, ms):
    estimator.reset()
    x, scale = [], []
    for m in ms:
        e = estimator.step(m)
        x.append((e.theta, e.grf_z))
        scale.append(estimator.adaptation['theta_r_scale'] if hasattr(estimator, 'adaptation') else 1.0)
    return np.array(x), np.array(scale)


def test_a_wrong_lstm_angle_loses_weight_and_the_hybrid_stays_at_the_ukf():
    errors = {'ukf': [], 'off': [], 'on': []}
    for subject in (1, 2):
        trial, ms = _walk(subject, 2.0, 14.0)
        warm = trial.t > 2.0
        for label, estimator in (('ukf', make_estimator('ukf')),
                                 ('off', _swing_scaled(HybridEstimator(config=HybridConfig(**OFF)))),
                                 ('on', _swing_scaled(HybridEstimator()))):
            x, scale = _run(estimator, ms)
            errors[label].append(metrics.offset_free_nrmse_pct(trial.theta, x[:, 0], warm))
            if label == 'on':
                assert scale[warm].min() > 4.0          # measured 5.2 (subject 1), 5.8 (subject 2)
    ukf, off, on = (sum(errors[k]) for k in ('ukf', 'off', 'on'))
    # without the adaptation: measured 1.15 x the UKF's (2.10, 2.06 % against 1.83, 1.79 %; 1.40 x
    # with the models before issue 13's push-off peak)
    assert off > 1.1 * ukf
    assert on <= 0.8 * ukf         # measured 0.58 x (0.90, 1.21 %; 0.61 x before Q of e followed the check)


def test_the_lstm_regains_its_weight_when_it_agrees_again():
    trial, ms = _walk(3, 3.0, 16.0, dropouts=())
    t = trial.t
    _, scale = _run(_swing_scaled(HybridEstimator(), 4.0, 9.0), ms)
    assert scale[(t > 2.0) & (t < 4.0)].max() == 1.0     # a right LSTM keeps its full weight
    first = t[np.argmax((scale > 2.0) & (t > 4.0))]
    assert 4.0 < first < 5.0                             # measured 4.34 s: within a stride (~1.1 s)
    assert scale[(t > 5.5) & (t < 9.0)].min() > 5.0      # measured 6.3 (8.3 before 2026-12-18)
    assert scale[t > 14.0].max() < 1.5                   # measured 1.00, 5 s after it is right again


def _q_scales(hybrid, ms) -> list:
    """Step ``hybrid`` through ``ms``; per step (the angle's R scale, force sensor missing, the
    Q scale the hybrid gave its UKF)."""
    seen, step_with = [], hybrid.ukf.step_with

    def spy(m, extra=None, q_scale=1.0, **kwargs):
        seen.append((hybrid.adaptation['theta_r_scale'], m.grf_z is None, np.copy(q_scale)))
        return step_with(m, extra, q_scale, **kwargs)
    hybrid.ukf.step_with = spy
    for m in ms:
        hybrid.step(m)
    return seen


def test_the_slow_errors_q_is_scaled_as_the_angles_r():
    """Where the angle check scales the LSTM angle's R (rho > 1), Q of its slow error e gets the
    same scale (on top of the dropout's scale of F_z); where it does not, Q is the plain one."""
    _, ms = _walk(1, 2.0, 8.0, dropouts=((5.0, 6.0),))
    hybrid = _swing_scaled(HybridEstimator())
    seen = _q_scales(hybrid, ms)
    scaled = 0
    for scale, missing, q in seen:
        base = hybrid._q_dropout if missing else np.ones(hybrid.ukf.n)
        if scale == 1.0:
            assert np.array_equal(np.broadcast_to(q, base.shape), base)
            continue
        scaled += 1
        expected = base.copy()
        expected[THETA_ERROR] *= scale
        np.testing.assert_array_equal(q, expected)
    assert scaled > 500 and any(missing and s > 1.0 for s, missing, _ in seen)


def test_after_a_calibration_the_slow_errors_q_stays_as_modelled():
    """A calibration measured the LSTM's level on this person: the angle check scales R only."""
    _, ms = _walk(1, 2.0, 6.0, dropouts=())
    hybrid = _swing_scaled(HybridEstimator(calibration=Calibration(theta_offset_rad=0.02)))
    seen = _q_scales(hybrid, ms)
    assert max(scale for scale, _, _ in seen) > 4.0
    assert all(q.ndim == 0 and q == 1.0 for _, _, q in seen)


def _early_dropout_errors(subject, mass, start_s):
    """F_z NRMSE [%] inside a 2 s force dropout from ``start_s`` of a walk of a heavy user, per
    estimator, and the hybrid's body mass source when the dropout starts."""
    trial, ms = _walk(subject, 3.0 if subject == 0 else 4.0, 8.0, seed=31,
                      dropouts=((start_s, start_s + 2.0),), mass_kg=mass)
    drop = ~trial.grf_published
    err = {}
    for label, estimator in (('ukf', make_estimator('ukf')), ('lstm', make_estimator('lstm')),
                             ('off', make_estimator('hybrid', **OFF, **NO_MEMORY)),
                             ('on', make_estimator('hybrid', **NO_MEMORY))):
        x, _ = _run(estimator, ms)
        err[label] = metrics.nrmse_pct(trial.grf_z_true, x[:, 1], drop)
    hybrid = make_estimator('hybrid', backend='python', **NO_MEMORY)
    for m in ms[:int(np.argmax(drop))]:
        hybrid.step(m)
    return err, hybrid.ukf.mass.source


@pytest.mark.parametrize('subject, mass, start_s, ratio', [(0, 92.0, 0.8, 0.85), (3, 95.0, 1.0, 0.69)])
def test_f_z_in_a_dropout_before_the_mass_is_known_beats_the_lstm_and_the_ukf(subject, mass, start_s, ratio):
    """A dropout within the first stride, before the body mass estimate has its single-support
    cluster: the LSTM's F_z is in the prior's body weights (its training cohort's mean, ~65 kg);
    the scale fit to the force sensor's first stance gives this user's, in part."""
    err, source = _early_dropout_errors(subject, mass, start_s)
    assert source == 'prior'
    assert err['off'] > 0.9 * err['lstm']           # measured 0.96, 0.97 (17.3 vs 18.1 %, 17.5 vs 18.1 %)
    assert err['on'] <= (ratio + 0.07) * err['lstm']   # measured `ratio` (15.4 %, 12.4 %)
    assert err['on'] <= 0.5 * err['ukf']            # measured 0.37, 0.32 (UKF 42.1 %, 39.5 %)


@pytest.mark.parametrize('subject, mass', [(0, 92.0), (3, 95.0)])
def test_f_z_in_a_dropout_after_the_first_stances_has_the_users_mass(subject, mass):
    """A dropout at 2-4 s: the body mass has converged from the first stances' single support
    (until 2026-12-18 it waited for 200 loaded samples, and the LSTM's F_z here was 18.5 and
    16.3 % off instead of 2.4 and 1.4)."""
    err, source = _early_dropout_errors(subject, mass, 2.0)
    assert source == 'estimated'
    assert err['on'] <= 1.3 * (2.35 if subject == 0 else 1.38)      # measured 2.35, 1.38 %
    assert err['on'] <= 1.05 * err['lstm'] and err['on'] <= 0.1 * err['ukf']   # LSTM 2.40, 1.36 %


def beyond_the_cohort():
    """A subject whose gait varies beyond the simulated cohort's (the LSTM disagrees with the
    gyro: the angle check raises R), heavier than the prior mass."""
    return replace(get_subject(2, seed=3000, mass_kg=90.0), ankle_rom_scale=1.45, pushoff_shift=0.04,
                   stance_offset=-0.04, knee_scale=0.65, emg_gains=(2.2, 0.4, 2.2, 0.4))


def _exaggerated_walk():
    """:func:`beyond_the_cohort` walking (the F_z scale fit works in the early dropout), with
    every fault of test_native."""
    trial = simulate_trial(beyond_the_cohort(), 'walk', 4.5, 8.0, 200.0, seed=5,
                           faults=Faults(dropout_windows=[(1.5, 2.5), (4.0, 4.8)]))
    return measurements_from_trial(trial)


def test_native_equals_python_with_the_adaptation_at_work():
    ms = _exaggerated_walk()
    reference = HybridEstimator()
    scales, gains = [], []
    for m in ms:
        reference.step(m)
        scales.append(reference.adaptation['theta_r_scale'])
        gains.append(reference.adaptation['grf_gain'])
    # measured 11.1, 0.070 (14.7, 0.173 before the body mass converged from the first stance)
    assert max(scales) > 8.0 and max(abs(g - 1.0) for g in gains) > 0.05
    run_both(*hybrid_pair(), ms)
    run_both(*hybrid_pair(), everything(ms))
    native = make_estimator('hybrid')
    for m in ms:
        native.step(m)
    for key, value in reference.adaptation.items():
        assert native.adaptation[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


@pytest.mark.parametrize('backend', ['native', 'python'])
def test_on_a_subject_the_lstm_fits_nothing_changes(backend):
    """A validation subject: the angle check stays below 1 and the dropout comes after the body
    mass has converged, so the hybrid is the one without the adaptation, to the last bit."""
    _, ms = _walk(1, 3.0, 10.0, dropouts=((7.0, 8.0),))
    on = make_estimator('hybrid', backend=backend, **NO_MEMORY)
    off = make_estimator('hybrid', backend=backend, **OFF, **NO_MEMORY)
    checks = []
    for m in ms:
        a, b = on.step(m), off.step(m)
        assert (a.theta, a.grf_z, a.covariance.tolist()) == (b.theta, b.grf_z, b.covariance.tolist())
        checks.append(on.adaptation['theta_check'])
    assert max(checks) < 1.0 and on.body_mass_source == 'estimated'
    assert off.adaptation == {'theta_check': 0.0, 'theta_r_scale': 1.0, 'grf_gain': 1.0,
                              'grf_memory_weight': 0.0}


def test_adaptation_parameters_are_checked():
    with pytest.raises(ValueError, match='noise_adaptation must be true or false'):
        HybridConfig.from_dict({'noise_adaptation': 1})
    with pytest.raises(ValueError, match='theta_r_scale_max must be finite and >= 1'):
        HybridConfig.from_dict({'theta_r_scale_max': 0.5})
    with pytest.raises(ValueError, match='grf_fit_window_s'):
        HybridConfig.from_dict({'grf_fit_window_s': 0.0})
    assert HybridConfig.from_dict({'theta_r_scale_max': 1.0}).theta_r_scale_max == 1.0
    assert make_estimator('hybrid', noise_adaptation=False, backend='native').cfg.noise_adaptation is False


def test_the_angle_r_scale_stops_at_its_bound():
    """theta_r_scale_max bounds the angle's R scale however much the LSTM disagrees with the
    gyro (its check rho goes on rising: measured 7.7 unbounded, here bounded at 3)."""
    trial, ms = _walk(1, 2.0, 8.0, dropouts=())
    hybrid = _swing_scaled(HybridEstimator(config=HybridConfig(theta_r_scale_max=3.0)))
    scales, checks = [], []
    for m in ms:
        hybrid.step(m)
        scales.append(hybrid.adaptation['theta_r_scale'])
        checks.append(hybrid.adaptation['theta_check'])
    assert max(scales) == 3.0 and max(checks) > 5.0


def test_a_nan_gyro_reading_does_not_enter_the_angle_check():
    """A gyro reading the filter refuses (NaN, as a caller without the assembler may pass) is
    left out of the angle check (its disagreement decays): the adaptation stays finite."""
    _, ms = _walk(0, 3.0, 6.0, dropouts=())
    stream = [replace(m, gyro_y=math.nan) if k in range(400, 1000, 37) else m for k, m in enumerate(ms)]
    hybrid = HybridEstimator()
    for m in stream:
        hybrid.step(m)
        assert all(math.isfinite(v) for v in hybrid.adaptation.values()), (m.stamp, hybrid.adaptation)


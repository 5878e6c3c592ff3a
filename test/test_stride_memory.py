"""The stride memory (ankle_estimator/core/stride_memory.py; docs/hybrid.md, "Stride memory"):
on a synthetic periodic gait it recalls the force curve in a dropout; it recalls nothing before a
whole stride is in it, nor from a signal that does not repeat; its variance stays infinite until
it has been checked against the sensor; a step back in time or a gap forgets. In the hybrid, on
simulated subjects no model was trained or tuned on (the suite's cohort,
conftest.SUITE_COHORT_SEED, and test_hybrid_adaptation's subject beyond the cohort): where the
LSTM does not fit the person it carries F_z through a dropout; where it fits, it gets little
weight and F_z is no worse; it changes nothing while the sensor works or where there is no whole
stride before the dropout; Python and C agree with it at work.
Bounds are about 1.3x the measured values (measured in comments)."""
import math

import numpy as np
import pytest

from ankle_estimator.core import metrics
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.core.stride_memory import StrideMemory
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

from conftest import SUITE_COHORT_SEED
from test_hybrid_adaptation import beyond_the_cohort
from test_native import hybrid_pair, run_both

RATE_HZ = 200.0
STRIDE_S = 1.1


def _gait(t):
    """A synthetic stride of STRIDE_S: (gyro [rad/s], knee [rad], F_z [N]), F_z 0 in swing."""
    phase = 2 * np.pi * t / STRIDE_S
    gyro = 3.0 * np.sin(phase) + 1.5 * np.sin(2 * phase + 0.4)
    knee = 0.5 + 0.4 * np.sin(phase - 1.0)
    grf = np.clip(800.0 * np.sin(phase) + 200.0 * np.sin(3 * phase), 0.0, None)
    return gyro, knee, grf


def _run(memory, t, gyro, knee, grf, sensor_until_s):
    """Step ``memory`` over the samples; the sensor's F_z only before ``sensor_until_s``.
    Returns the predictions (NaN for none) and variances."""
    memory.reset()
    out, var = np.full(len(t), np.nan), np.full(len(t), np.inf)
    for i, stamp in enumerate(t):
        sensor = float(grf[i]) if stamp < sensor_until_s else None
        p, v = memory.step(float(stamp), float(gyro[i]), float(knee[i]), sensor, 1.0 / RATE_HZ)
        out[i] = np.nan if p is None else p
        var[i] = v
    return out, var


def test_a_periodic_force_is_recalled_in_a_dropout():
    t = np.arange(0.0, 9.0, 1.0 / RATE_HZ)
    gyro, knee, grf = _gait(t)
    predicted, variance = _run(StrideMemory(), t, gyro, knee, grf, sensor_until_s=6.0)
    dropout = t >= 6.0
    assert np.isfinite(predicted[dropout]).all()
    error = metrics.nrmse_pct(grf, predicted, dropout)
    assert error < 1.35, error         # measured 1.02 % (bin means, linear between bin centres)
    assert np.isfinite(variance[dropout]).all()
    # the variance is the checked error's: its root near the error then made (measured 6.98
    # against 7.29 N)
    rms = np.sqrt(np.mean((predicted[dropout] - grf[dropout]) ** 2))
    assert rms / 1.3 < math.sqrt(variance[dropout][0]) < rms * 1.3


def test_nothing_is_recalled_before_a_whole_stride_is_in_the_memory():
    t = np.arange(0.0, 3.0, 1.0 / RATE_HZ)
    gyro, knee, grf = _gait(t)
    predicted, variance = _run(StrideMemory(), t, gyro, knee, grf, sensor_until_s=10.0)
    assert not np.isfinite(predicted[t < STRIDE_S]).any()   # measured: the first at 1.37 s
    assert np.isfinite(predicted[t > STRIDE_S + 0.35]).all()
    assert np.isinf(variance[t < STRIDE_S + 0.5]).all()     # not checked for check_min_s yet


def test_a_signal_that_does_not_repeat_recalls_nothing():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 8.0, 1.0 / RATE_HZ)
    gyro, knee = np.cumsum(rng.normal(0, 0.3, len(t))), np.cumsum(rng.normal(0, 0.02, len(t)))
    grf = np.abs(np.cumsum(rng.normal(0, 20.0, len(t))))
    predicted, _ = _run(StrideMemory(), t, gyro, knee, grf, sensor_until_s=4.0)
    assert np.isfinite(predicted).mean() < 0.02     # measured 0 %


@pytest.mark.parametrize('jump', ['back', 'gap'])
def test_a_step_back_in_time_or_a_gap_forgets(jump):
    t = np.arange(0.0, 5.0, 1.0 / RATE_HZ)
    gyro, knee, grf = _gait(t)
    memory = StrideMemory()
    for i, stamp in enumerate(t):
        p, _ = memory.step(float(stamp), float(gyro[i]), float(knee[i]), float(grf[i]), 1.0 / RATE_HZ)
    assert p is not None
    stamp = 2.0 if jump == 'back' else 5.5
    p, v = memory.step(stamp, 0.0, 0.5, None, 1.0 / RATE_HZ)
    assert p is None and v == math.inf and memory.lag_s is None


# --- in the hybrid ------------------------------------------------------------------------------
def _walk(duration, dropouts, subject=2, speed=4.0):
    trial = simulate_trial(get_subject(subject, seed=SUITE_COHORT_SEED), 'walk', speed, duration, RATE_HZ,
                           seed=31, faults=Faults(dropout_windows=list(dropouts)))
    return trial, measurements_from_trial(trial)


def _hybrid(ms, input_case='IV', **config):
    est = make_estimator('hybrid', input_case=input_case, **config)
    out, weights = [], []
    for m in ms:
        out.append(est.step(m))
        weights.append(est.adaptation['grf_memory_weight'])
    return np.array([(e.theta, e.grf_z) for e in out]), np.array(weights)


def _beyond_the_cohort(task, speed):
    """A subject whose gait varies beyond the simulated cohort's (test_hybrid_adaptation's: the
    LSTM does not fit them, as on real people), 14 s, the force sensor out at 9-12 s."""
    trial = simulate_trial(beyond_the_cohort(), task, speed, 14.0, RATE_HZ, seed=5,
                           faults=Faults(dropout_windows=[(9.0, 12.0)]))
    return trial, measurements_from_trial(trial)


@pytest.mark.parametrize('task, speed, measured', [('walk', 4.5, (4.11, 8.83)), ('run', 11.0, (1.01, 2.05))])
def test_where_the_lstm_does_not_fit_the_person_the_memory_carries_the_dropout(task, speed, measured):
    trial, ms = _beyond_the_cohort(task, speed)
    with_memory, weights = _hybrid(ms, input_case='IV' if task == 'walk' else 'III')
    without, _ = _hybrid(ms, input_case='IV' if task == 'walk' else 'III', stride_memory=False)
    dropout = ~trial.grf_published & (trial.t > 9.3)
    errors = [metrics.nrmse_pct(trial.grf_z_true, x[:, 1], dropout) for x in (with_memory, without)]
    assert errors[0] < 0.65 * errors[1], errors      # measured 4.11 vs 8.83 %, 1.01 vs 2.05 %
    assert errors[0] < 1.3 * measured[0], errors
    assert weights[dropout].min() > 0.45             # measured 0.60, 0.63
    before = trial.t < 9.0                           # the sensor works: nothing changes
    np.testing.assert_array_equal(with_memory[before], without[before])


def test_where_the_lstm_fits_the_memory_keeps_out_of_the_way():
    """A subject of the suite's cohort walking steadily: the LSTM's checked error is about the
    memory's, so the memory gets little weight, and F_z is no worse."""
    trial, ms = _walk(20.0, [(12.0, 16.0)])
    with_memory, weights = _hybrid(ms)
    without, _ = _hybrid(ms, stride_memory=False)
    dropout = (trial.t >= 12.3) & (trial.t < 16.0)
    errors = [metrics.nrmse_pct(trial.grf_z_true, x[:, 1], dropout) for x in (with_memory, without)]
    assert errors[0] <= errors[1], errors            # measured 2.75 vs 2.97 %
    assert weights.max() < 0.3                       # measured 0.085


def test_without_a_whole_stride_before_the_dropout_nothing_changes():
    trial, ms = _walk(1.5, [(0.75, 2.0)])            # a short overground trial (Schreiber's: 1-2 s)
    with_memory, weights = _hybrid(ms)
    without, _ = _hybrid(ms, stride_memory=False)
    assert not weights.any()
    np.testing.assert_array_equal(with_memory, without)


def test_python_and_c_agree_with_the_memory_at_work():
    _, ms = _beyond_the_cohort('walk', 4.5)
    run_both(*hybrid_pair(), ms)
    python, native = make_estimator('hybrid', backend='python'), make_estimator('hybrid')
    weights = []
    for m in ms:
        python.step(m)
        native.step(m)
        weights.append((python.adaptation['grf_memory_weight'], native.adaptation['grf_memory_weight']))
    weights = np.array(weights)
    assert weights[:, 0].max() > 0.4
    np.testing.assert_allclose(weights[:, 1], weights[:, 0], rtol=0, atol=1e-9)


def test_memory_parameters_are_checked():
    from ankle_estimator.core.hybrid import HybridConfig
    with pytest.raises(ValueError, match='stride_memory must be true or false'):
        HybridConfig.from_dict({'stride_memory': 1})
    with pytest.raises(ValueError, match='memory_bin_s'):
        HybridConfig.from_dict({'memory_bin_s': 0.5})
    assert HybridConfig.from_dict({'stride_memory': False}).stride_memory is False

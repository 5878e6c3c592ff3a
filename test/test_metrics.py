import numpy as np

from ankle_estimator.core import metrics
def test_nrmse_is_rmse_over_range():
    truth = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    est = truth + np.array([0.1, -0.1, 0.1, -0.1, 0.1])
    assert np.isclose(metrics.rmse(truth, est), 0.1)
    assert np.isclose(metrics.nrmse_pct(truth, est), 100 * 0.1 / 4.0)


def test_offset_free_removes_constant_bias_only():
    truth = np.sin(np.linspace(0, 6, 200))
    assert np.isclose(metrics.offset_free_nrmse_pct(truth, truth + 0.3), 0.0, atol=1e-12)
    assert metrics.nrmse_pct(truth, truth + 0.3) > 10
    noisy = truth + 0.3 + 0.05 * np.cos(np.linspace(0, 60, 200))
    assert metrics.offset_free_nrmse_pct(truth, noisy) > 0.5


def test_mask_and_non_finite_samples_are_ignored():
    truth = np.array([0.0, 1.0, 2.0, np.nan])
    est = np.array([0.0, 5.0, 2.0, 1.0])
    mask = np.array([True, False, True, True])
    assert metrics.rmse(truth, est, mask) == 0.0
    assert np.isnan(metrics.rmse(truth, est, np.zeros(4, bool)))


def test_r2_and_coverage():
    rng = np.random.default_rng(0)
    truth = np.sin(np.linspace(0, 20, 5000))
    est = truth + rng.normal(0, 0.1, truth.size)
    assert 0.97 < metrics.r2(truth, est) < 0.99
    assert abs(metrics.coverage_95(truth, est, np.full(truth.size, 0.1)) - 0.95) < 0.015
    assert metrics.coverage_95(truth, est, np.full(truth.size, 0.01)) < 0.2

"""Accuracy figures used throughout: normalized RMSE, R^2, offset-free RMSE, interval coverage.

Normalized RMSE (the issues' and the paper's "RMSE (%)") = RMSE / (max - min of the true signal
in that recording), in percent. All functions ignore samples where either input is not finite
or where ``mask`` is False, and return NaN when no sample is left.
"""
import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal


def _valid(truth, estimate, mask=None):
    truth = np.asarray(truth, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    ok = np.isfinite(truth) & np.isfinite(estimate)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    return truth, estimate, ok


def rmse(truth, estimate, mask=None) -> float:
    """Root mean squared error over the valid samples (units of the signal)."""
    t, e, ok = _valid(truth, estimate, mask)
    return float(np.sqrt(np.mean((e[ok] - t[ok]) ** 2))) if ok.any() else float('nan')


def signal_range(truth) -> float:
    """max - min of the finite samples of the true signal over the whole recording."""
    t = np.asarray(truth, dtype=float)
    t = t[np.isfinite(t)]
    return float(t.max() - t.min()) if t.size else float('nan')


def nrmse_pct(truth, estimate, mask=None) -> float:
    """RMSE over the masked samples / range of the truth over the whole recording, in %."""
    span = signal_range(truth)
    return 100.0 * rmse(truth, estimate, mask) / span if span > 0 else float('nan')


def offset_free_nrmse_pct(truth, estimate, mask=None) -> float:
    """Normalized RMSE after removing the mean error (a constant offset that these sensors cannot
    observe for a new user), in %."""
    t, e, ok = _valid(truth, estimate, mask)
    if not ok.any():
        return float('nan')
    bias = np.mean(e[ok] - t[ok])
    return nrmse_pct(truth, np.where(ok, e - bias, np.nan), ok)


def r2(truth, estimate, mask=None) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot over the valid samples."""
    t, e, ok = _valid(truth, estimate, mask)
    if ok.sum() < 2:
        return float('nan')
    ss_tot = np.sum((t[ok] - t[ok].mean()) ** 2)
    return float(1.0 - np.sum((t[ok] - e[ok]) ** 2) / ss_tot) if ss_tot > 0 else float('nan')


def coverage_95(truth, estimate, std, mask=None) -> float:
    """Fraction of valid samples whose truth lies inside estimate +- 1.96 std (0..1)."""
    t, e, ok = _valid(truth, estimate, mask)
    s = np.asarray(std, dtype=float)
    ok &= np.isfinite(s)
    if not ok.any():
        return float('nan')
    return float(np.mean(np.abs(t[ok] - e[ok]) <= Z95 * s[ok]))

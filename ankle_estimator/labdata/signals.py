"""Signal helpers of the import: NaN-aware zero-phase filters, resampling onto the output grid,
derivatives and the EMG envelope. Arrays are ``(n,)`` or ``(n, k)`` over time; NaN = not measured.
"""
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

FILTER_ORDER = 4             # Butterworth order of every filter (zero-phase: twice that)
EMG_BAND_HZ = (20.0, 450.0)  # EMG band-pass [Hz]
EMG_ENVELOPE_HZ = 6.0        # EMG envelope low-pass [Hz]


def runs(valid: np.ndarray) -> list:
    """``(start, stop)`` index pairs of the True runs of a boolean array."""
    edges = np.diff(np.concatenate([[0], valid.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _finite(x: np.ndarray) -> np.ndarray:
    return np.isfinite(x) if x.ndim == 1 else np.isfinite(x).all(axis=1)


def _filter(x: np.ndarray, rate_hz: float, sos) -> np.ndarray:
    """``sos`` applied zero-phase to each finite run of ``x`` long enough for it (others NaN)."""
    out = np.full(x.shape, np.nan)
    pad = 3 * (2 * len(sos) + 1)
    for a, b in runs(_finite(x)):
        if b - a > pad:
            out[a:b] = sosfiltfilt(sos, x[a:b], axis=0)
    return out


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase Butterworth low-pass at ``cutoff_hz`` [Hz] (no-op above Nyquist)."""
    if cutoff_hz >= 0.45 * rate_hz:
        return np.array(x, np.float64)
    return _filter(np.asarray(x, np.float64), rate_hz,
                   butter(FILTER_ORDER, cutoff_hz, 'low', fs=rate_hz, output='sos'))


def emg_envelope(raw: np.ndarray, rate_hz: float) -> np.ndarray:
    """Linear envelope of raw EMG [V]: band-pass :data:`EMG_BAND_HZ` (the upper edge capped at
    0.45 x the rate), full-wave rectification, low-pass :data:`EMG_ENVELOPE_HZ` [V]."""
    high = min(EMG_BAND_HZ[1], 0.45 * rate_hz)
    band = _filter(np.asarray(raw, np.float64), rate_hz,
                   butter(FILTER_ORDER, (EMG_BAND_HZ[0], high), 'band', fs=rate_hz, output='sos'))
    return np.maximum(lowpass(np.abs(band), rate_hz, EMG_ENVELOPE_HZ), 0.0)


def resample(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray, cubic: bool = True) -> np.ndarray:
    """``x(t_src)`` at ``t_dst``: a cubic spline (or linear) inside each finite run, NaN outside
    every run (no extrapolation)."""
    x = np.asarray(x, np.float64)
    out = np.full((len(t_dst),) + x.shape[1:], np.nan)
    for a, b in runs(_finite(x)):
        inside = (t_dst >= t_src[a] - 1e-9) & (t_dst <= t_src[b - 1] + 1e-9)
        if not inside.any():
            continue
        tq = np.clip(t_dst[inside], t_src[a], t_src[b - 1])
        if cubic and b - a >= 4:
            out[inside] = CubicSpline(t_src[a:b], x[a:b], axis=0)(tq)
        elif b - a >= 2:
            out[inside] = np.stack([np.interp(tq, t_src[a:b], col) for col in
                                    np.atleast_2d(x[a:b].T)], axis=-1).reshape(out[inside].shape)
        else:
            out[inside] = x[a]
    return out


def resample_mask(t_src: np.ndarray, mask: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """A boolean ``mask(t_src)`` at ``t_dst`` (nearest source sample; False outside)."""
    if len(t_src) == 0:
        return np.zeros(len(t_dst), bool)
    i = np.clip(np.searchsorted(t_src, t_dst), 1, max(len(t_src) - 1, 1))
    nearest = np.where(np.abs(t_dst - t_src[i - 1]) <= np.abs(t_src[i] - t_dst), i - 1, i)
    half = 0.5 * float(np.median(np.diff(t_src))) if len(t_src) > 1 else 0.0
    inside = (t_dst >= t_src[0] - half) & (t_dst <= t_src[-1] + half)
    return inside & mask[nearest]


def derivative(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """Time derivative [unit/s] by central differences inside each finite run (NaN elsewhere)."""
    out = np.full(x.shape, np.nan)
    for a, b in runs(_finite(x)):
        if b - a >= 2:
            out[a:b] = np.gradient(x[a:b], 1.0 / rate_hz, axis=0)
    return out


def trim(x: np.ndarray, samples: int) -> np.ndarray:
    """``x`` with the first and last ``samples`` of each finite run set to NaN (filter and
    differentiation edges)."""
    out = np.array(x, np.float64)
    for a, b in runs(_finite(out)):
        out[a:min(a + samples, b)] = np.nan
        out[max(b - samples, a):b] = np.nan
    return out


def dilate(mask: np.ndarray, samples: int) -> np.ndarray:
    """``mask`` grown by ``samples`` on both sides."""
    if samples <= 0 or not mask.any():
        return mask.copy()
    kernel = np.ones(2 * samples + 1)
    return np.convolve(mask.astype(float), kernel, mode='same') > 0

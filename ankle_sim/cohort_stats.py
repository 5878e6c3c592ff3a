"""Between-subject statistics of gait shapes: how different the people of a cohort are.

One stride per person, resampled onto the normalized gait cycle (``N_CYCLE`` points from heel
strike to the next heel strike of the same leg), each curve's mean level removed: the spread of a
signal is the RMS over the cycle of the across-subject standard deviation (ddof 1). The same
functions score real strides (``bench/cohort_spread.py``) and simulated ones
(:func:`simulated_strides`), so the two are compared on the same footing.

Signals: ankle angle and knee angle [deg], vertical GRF [body weights]; stance fraction = toe-off
time / stride time; unloading = the time from the vertical GRF's push-off peak (its maximum over
the second half of the stance) to toe-off / the stance time.
"""
import numpy as np

from .cohort import get_subject
from .sensors import SensorNoise
from .simulate import G, simulate_trial

N_CYCLE = 101
SIGNALS = ('ankle', 'knee', 'grf')


def resample_stride(t: np.ndarray, values: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """``values`` over the stride ``[t0, t1]`` on ``N_CYCLE`` cycle points (linear; NaN where
    the samples are NaN or the stride is not covered)."""
    grid = np.linspace(t0, t1, N_CYCLE)
    ok = np.isfinite(values)
    out = np.interp(grid, t[ok], values[ok], left=np.nan, right=np.nan)
    # a point whose nearest samples are NaN (a gap in the signal) is unknown, not interpolated
    nearest = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    gap = ~(ok[nearest] & ok[nearest - 1])
    out[gap] = np.nan
    return out


def stride_record(t, ankle_rad, knee_rad, grf_bw, t0, t1, toe_off) -> dict:
    """One person's stride: cycle curves (mean removed), the stance fraction and the unloading
    (NaN where the vertical GRF of the stance's second half is not known)."""
    curves = {'ankle': np.rad2deg(resample_stride(t, ankle_rad, t0, t1)),
              'knee': np.rad2deg(resample_stride(t, knee_rad, t0, t1)),
              'grf': resample_stride(t, grf_bw, t0, t1)}
    late = (t >= 0.5 * (t0 + toe_off)) & (t < toe_off)
    known = late.any() and np.isfinite(grf_bw[late]).all()
    peak = t[late][np.argmax(grf_bw[late])] if known else np.nan
    return {'curves': {k: v - np.nanmean(v) for k, v in curves.items()},
            'stance': (toe_off - t0) / (t1 - t0), 'unloading': (toe_off - peak) / (toe_off - t0)}


def simulated_strides(speeds_kmh, seed: int = 500, n_per_speed: int = 8, stride: int = 4,
                      variation: str = 'paper') -> list:
    """One noise-free stride (the ``stride``-th full one) of each simulated subject: subject
    ``i`` of cohort ``seed`` (``variation``) walks at ``speeds_kmh[i % len(speeds_kmh)]`` (clipped to the
    simulator's 0.5-6 km/h), ``n_per_speed`` subjects per speed."""
    speeds = np.clip(np.asarray(speeds_kmh, float), 0.5, 6.0)
    out = []
    for i in range(len(speeds) * n_per_speed):
        subject = get_subject(i, seed=seed, variation=variation)
        trial = simulate_trial(subject, 'walk', float(speeds[i % len(speeds)]), duration_s=8.0,
                               rate_hz=200.0, seed=i, noise=SensorNoise(enabled=False))
        strikes = trial.t[1:][np.diff(trial.phase) < -0.5]
        t0, t1 = strikes[stride], strikes[stride + 1]
        inside = (trial.t >= t0) & (trial.t < t1)
        toe_off = trial.t[inside][np.flatnonzero(trial.grf_z_true[inside] <= 0.0)[0]]
        out.append(stride_record(trial.t, trial.theta, trial.knee_true,
                                 trial.grf_z_true / (subject.mass_kg * G), t0, t1, toe_off))
    return out


def spread(records, signal: str) -> float:
    """RMS over the cycle of the across-subject SD of ``signal`` (points known for >= 3)."""
    curves = np.stack([r['curves'][signal] for r in records])
    known = np.isfinite(curves).sum(axis=0) >= 3
    sd = np.nanstd(curves[:, known], axis=0, ddof=1)
    return float(np.sqrt(np.mean(sd ** 2)))


def mean_curve(records, signal: str) -> np.ndarray:
    """Across-subject mean of ``signal`` per cycle point (NaN where no subject knows it)."""
    curves = np.stack([r['curves'][signal] for r in records])
    count = np.isfinite(curves).sum(axis=0)
    total = np.nansum(curves, axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def summary(records) -> dict:
    """Spread per signal, stance fraction mean and SD, unloading mean and SD (of the strides
    that know it)."""
    stance = np.array([r['stance'] for r in records])
    unloading = np.array([r['unloading'] for r in records])
    unloading = unloading[np.isfinite(unloading)]
    out = {f'spread_{s}': spread(records, s) for s in SIGNALS}
    out.update(stance_mean=float(stance.mean()), stance_sd=float(stance.std(ddof=1)),
               unloading_mean=float(unloading.mean()) if len(unloading) else float('nan'),
               unloading_sd=float(unloading.std(ddof=1)) if len(unloading) > 1 else float('nan'))
    return out


def mean_curve_r(a, b, signal: str) -> float:
    """Correlation of two cohorts' mean curves of ``signal`` over the points both know."""
    ma, mb = mean_curve(a, signal), mean_curve(b, signal)
    ok = np.isfinite(ma) & np.isfinite(mb)
    return float(np.corrcoef(ma[ok], mb[ok])[0, 1])

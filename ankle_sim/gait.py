"""Gait-cycle templates: smooth functions of the cycle phase whose shape parameters depend
continuously on speed, on the subject and (through jitter) on the stride.

Conventions: phase ``p`` in [0, 1) of one leg's cycle, 0 = heel strike (sit-to-stand: 0 = start
of rising); stance coordinate ``u = p / s`` in [0, 1] while the foot is loaded (``s`` = stance
fraction). Angles in radians (dorsiflexion +, knee flexion +), forces in body weights (BW),
centre of pressure (COP) in metres ahead of the ankle axis. The literature behind each table is
listed in docs/simulator.md.

Building blocks:

* angles: periodic quintic Hermite curves through keypoints (extrema and events) with monotone
  slopes, so the extrema are the tabulated values; C2 in phase, derivatives analytic;
* vertical / shear GRF: sums of beta bumps ``u^a (1-u)^c`` over stance (exactly 0 at heel strike
  and toe-off, smooth in between);
* EMG envelopes: von Mises bumps ``exp(kappa (cos 2pi(p - c) - 1))`` (smooth and periodic).
"""
import numpy as np

# ------------------------------------------------------------------------------------------------
# Speed tables. Walking speeds [m/s]: 0.5, 1, 2, 3, 4, 4.7, 6 km/h. Values are linearly
# interpolated, so every shape parameter is continuous in speed.
WALK_V = np.array([0.139, 0.278, 0.556, 0.833, 1.111, 1.3, 1.667])
WALK = {
    'cadence':     [40.0, 58.0, 81.0, 95.0, 104.0, 110.0, 122.0],   # steps/min
    'stance':      [0.72, 0.695, 0.665, 0.64, 0.625, 0.615, 0.60],   # fraction of the cycle
    'grf_p1':      [1.00, 1.01, 1.04, 1.07, 1.11, 1.14, 1.25],      # shape targets [BW] before
    'grf_valley':  [0.97, 0.93, 0.87, 0.81, 0.76, 0.72, 0.64],      # the impulse normalisation
    'grf_p2':      [1.00, 1.01, 1.03, 1.05, 1.08, 1.10, 1.13],
    'shear':       [0.03, 0.05, 0.09, 0.13, 0.17, 0.20, 0.25],      # AP peak [BW]
    'ank_load':    [2.0, 2.5, 3.5, 4.5, 5.0, 5.5, 6.5],             # PF after heel strike [deg]
    'ank_df':      [6.0, 7.0, 8.5, 9.5, 10.0, 10.5, 11.0],          # DF late stance [deg]
    'ank_push':    [7.0, 9.0, 12.0, 15.0, 16.5, 18.0, 20.0],        # PF at push-off [deg]
    'ank_swing':   [1.0, 1.5, 2.0, 2.5, 3.0, 3.0, 3.0],             # DF mid swing [deg]
    'knee_hs':     [2.0, 2.5, 3.0, 4.0, 4.5, 5.0, 5.0],             # [deg]
    'knee_load':   [6.0, 8.0, 11.0, 14.0, 16.0, 18.0, 21.0],        # loading-response peak [deg]
    'knee_mid':    [2.0, 2.5, 3.0, 3.5, 4.0, 4.0, 4.5],             # mid-stance minimum [deg]
    'knee_to':     [28.0, 32.0, 35.0, 37.0, 38.0, 39.0, 40.0],      # at toe-off [deg]
    'knee_swing':  [48.0, 52.0, 56.0, 58.0, 60.0, 62.0, 64.0],      # swing peak [deg]
    'knee_term':   [1.0, 1.5, 2.0, 2.0, 2.0, 2.0, 2.0],             # terminal swing [deg]
    'emg_scale':   [0.35, 0.45, 0.6, 0.75, 0.9, 1.0, 1.25],
}
RUN_V = np.array([2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0])
# 4-5 m/s continue the 2-3.5 m/s trends as running studies over these speeds report them
# (docs/simulator.md): cadence rises slowly, contact (stance) shortens, knee swing flexion, PF
# at toe-off and muscle activity grow
RUN = {
    'cadence':     [156.0, 162.0, 167.0, 172.0, 176.0, 179.0, 182.0],
    'stance':      [0.41, 0.38, 0.355, 0.335, 0.32, 0.31, 0.305],
    'shear':       [0.25, 0.30, 0.35, 0.40, 0.43, 0.46, 0.49],
    'ank_ic':      [2.0, 3.0, 3.0, 4.0, 4.0, 5.0, 5.0],            # DF at initial contact [deg]
    'ank_df':      [18.0, 19.0, 20.0, 20.0, 20.0, 20.0, 20.0],     # DF mid stance [deg]
    'ank_push':    [15.0, 17.0, 19.0, 21.0, 22.5, 24.0, 25.0],     # PF at toe-off [deg]
    'ank_swing':   [8.0, 9.0, 10.0, 10.0, 10.0, 10.0, 10.0],       # DF mid swing [deg]
    'knee_ic':     [15.0, 17.0, 18.0, 20.0, 21.0, 22.0, 23.0],
    'knee_load':   [38.0, 40.0, 42.0, 44.0, 45.0, 46.0, 47.0],
    'knee_to':     [16.0, 17.0, 18.0, 18.0, 18.0, 18.0, 18.0],
    'knee_swing':  [80.0, 88.0, 95.0, 102.0, 108.0, 113.0, 118.0],
    'knee_term':   [12.0, 12.0, 12.0, 12.0, 12.0, 12.0, 12.0],
    'emg_scale':   [0.75, 0.88, 1.0, 1.12, 1.24, 1.36, 1.48],
}

# EMG bursts (centre at the reference stance fraction, width [cycle], amplitude [MVC]) per muscle
# TA, GAS, BF, VL, and a tonic baseline; centres are remapped to the actual stance fraction.
EMG_WALK_S = 0.61
EMG_WALK = (
    ([(0.03, 0.045, 0.40), (0.72, 0.06, 0.22), (0.96, 0.03, 0.20)], 0.05),   # TA
    ([(0.42, 0.07, 0.50)], 0.03),                                            # GAS
    ([(0.93, 0.05, 0.30), (0.04, 0.04, 0.15)], 0.03),                        # BF
    ([(0.07, 0.045, 0.32), (0.96, 0.03, 0.10)], 0.03),                       # VL
)
EMG_RUN_S = 0.38
EMG_RUN = (
    ([(0.02, 0.04, 0.45), (0.55, 0.08, 0.35), (0.95, 0.04, 0.40)], 0.05),
    ([(0.15, 0.06, 0.75), (0.95, 0.03, 0.30)], 0.03),
    ([(0.85, 0.06, 0.55), (0.02, 0.03, 0.20)], 0.03),
    ([(0.08, 0.05, 0.70), (0.95, 0.03, 0.35)], 0.03),
)


def speed_table(task: str, v: float) -> dict:
    """Shape parameters at speed ``v`` [m/s] (linear interpolation of the tables)."""
    speeds, table = (WALK_V, WALK) if task == 'walk' else (RUN_V, RUN)
    return {key: float(np.interp(v, speeds, vals)) for key, vals in table.items()}


# ------------------------------------------------------------------------------------------------
# Building blocks (vectorised over samples; parameter arrays broadcast against the phase)

def smootherstep(x):
    """Quintic 0->1 transition with zero 1st and 2nd derivative at both ends; returns (S, S', S'')."""
    x = np.clip(x, 0.0, 1.0)
    return (x ** 3 * (10 - 15 * x + 6 * x ** 2),
            30 * x ** 2 * (1 - x) ** 2,
            60 * x * (1 - x) * (1 - 2 * x))


def von_mises(p, centre, width):
    """Periodic bump of unit height at ``centre`` with standard deviation ~``width`` [cycle]."""
    kappa = 1.0 / (2 * np.pi * width) ** 2
    return np.exp(kappa * (np.cos(2 * np.pi * (p - centre)) - 1.0))


def beta_bump(u, peak, concentration):
    """``u^a (1-u)^c`` scaled to a maximum of 1 at ``u = peak``; 0 outside (0, 1)."""
    a = peak * concentration
    c = (1.0 - peak) * concentration
    inside = (u > 0.0) & (u < 1.0)
    uc = np.where(inside, u, 0.5)
    val = np.exp(a * np.log(uc / peak) + c * np.log((1 - uc) / (1 - peak)))
    return np.where(inside, val, 0.0)


def periodic_curve(x, y, p):
    """Periodic C2 curve through keypoints and its first two phase derivatives.

    Quintic Hermite segments with monotone (Fritsch-Carlson) slopes at the keypoints, so extrema
    stay at the keypoints, and second derivatives equal to the keypoints' second divided
    differences, so the curve is C2 (no jump in angular acceleration, hence none in the
    inverse-dynamics moment).
    ``x``, ``y``: (n, m) keypoints per sample (``x`` increasing within [0, 1)); ``p``: (n,)
    phase. Returns (value, d/dp, d2/dp2)."""
    m, pad = x.shape[1], 3
    xe = np.concatenate([x[:, -pad:] - 1.0, x, x[:, :pad] + 1.0], axis=1)
    ye = np.concatenate([y[:, -pad:], y, y[:, :pad]], axis=1)
    h = np.diff(xe, axis=1)
    delta = np.diff(ye, axis=1) / h
    w1 = 2 * h[:, 1:] + h[:, :-1]
    w2 = h[:, 1:] + 2 * h[:, :-1]
    same_sign = delta[:, :-1] * delta[:, 1:] > 0
    left = np.where(same_sign, delta[:, :-1], 1.0)
    right = np.where(same_sign, delta[:, 1:], 1.0)
    d = np.where(same_sign, (w1 + w2) / (w1 / left + w2 / right), 0.0)   # slopes at xe[1:-1]
    d = np.pad(d, ((0, 0), (1, 1)))
    a = np.pad(2 * np.diff(delta, axis=1) / (h[:, 1:] + h[:, :-1]), ((0, 0), (1, 1)))
    pw = np.mod(p, 1.0)
    j = pad - 1 + (xe[:, pad:m + pad] <= pw[:, None]).sum(axis=1)   # interval [xe_j, xe_j+1)
    rows = np.arange(len(p))
    x0, hh = xe[rows, j], xe[rows, j + 1] - xe[rows, j]
    y0, y1, d0, d1, a0, a1 = (arr[rows, k] for arr, k in
                              ((ye, j), (ye, j + 1), (d, j), (d, j + 1), (a, j), (a, j + 1)))
    t = (pw - x0) / hh
    basis = _quintic_hermite(t)
    coef = (y0, hh * d0, hh ** 2 * a0, hh ** 2 * a1, hh * d1, y1)
    val, dv, ddv = (sum(c * b for c, b in zip(coef, basis[order])) for order in range(3))
    return val, dv / hh, ddv / hh ** 2


def _quintic_hermite(t):
    """Basis (value, 1st, 2nd derivative) for y0, d0, a0, a1, d1, y1 on t in [0, 1]."""
    t2, t3, t4, t5 = t ** 2, t ** 3, t ** 4, t ** 5
    value = (1 - 10 * t3 + 15 * t4 - 6 * t5, t - 6 * t3 + 8 * t4 - 3 * t5,
             0.5 * (t2 - 3 * t3 + 3 * t4 - t5), 0.5 * (t3 - 2 * t4 + t5),
             -4 * t3 + 7 * t4 - 3 * t5, 10 * t3 - 15 * t4 + 6 * t5)
    first = (-30 * t2 + 60 * t3 - 30 * t4, 1 - 18 * t2 + 32 * t3 - 15 * t4,
             0.5 * (2 * t - 9 * t2 + 12 * t3 - 5 * t4), 0.5 * (3 * t2 - 8 * t3 + 5 * t4),
             -12 * t2 + 28 * t3 - 15 * t4, 30 * t2 - 60 * t3 + 30 * t4)
    second = (-60 * t + 180 * t2 - 120 * t3, -36 * t + 96 * t2 - 60 * t3,
              0.5 * (2 - 18 * t + 36 * t2 - 20 * t3), 0.5 * (6 * t - 24 * t2 + 20 * t3),
              -24 * t + 84 * t2 - 60 * t3, 60 * t - 180 * t2 + 120 * t3)
    return value, first, second


def remap_phase(c, s, s_ref):
    """Move a cycle position ``c`` defined for stance fraction ``s_ref`` to stance fraction ``s``
    (stance and swing portions stretched separately)."""
    return np.where(c < s_ref, c * s / s_ref, s + (c - s_ref) * (1 - s) / (1 - s_ref))


# ------------------------------------------------------------------------------------------------
# Per-stride parameters. ``P`` maps names to arrays (one entry per sample or per stride).

def angle_keypoints(task, P):
    """Ankle and knee keypoints (phase, angle [rad]) for walk/run; each (n, m)."""
    s, sh = P['stance'], P['pushoff_shift']
    deg = np.pi / 180.0
    rom, off, ks = P['ankle_rom'], P['ankle_offset'], P['knee_scale']
    dfs, kss = P['df_shift'], P['knee_swing_shift']
    if task == 'walk':
        ax = [np.zeros_like(s), 0.12 * s, (0.76 + dfs) * s + sh, s + 0.035 + sh, s + 0.55 * (1 - s),
              0.97 + 0 * s]
        ay = [0 * s, -P['ank_load'], P['ank_df'], -P['ank_push'], P['ank_swing'], 0.3 + 0 * s]
        kx = [np.zeros_like(s), 0.22 * s, 0.66 * s, s + sh, s + (0.3 + kss) * (1 - s), 0.96 + 0 * s]
        ky = [P['knee_hs'], P['knee_load'], P['knee_mid'], P['knee_to'], P['knee_swing'], P['knee_term']]
    else:
        ax = [np.zeros_like(s), (0.45 + dfs) * s + sh, s + 0.04 + sh, s + 0.5 * (1 - s), 0.95 + 0 * s]
        ay = [P['ank_ic'], P['ank_df'], -P['ank_push'], P['ank_swing'], P['ank_ic'] - 1.0]
        kx = [np.zeros_like(s), 0.45 * s, s + sh, s + (0.45 + kss) * (1 - s), 0.93 + 0 * s]
        ky = [P['knee_ic'], P['knee_load'], P['knee_to'], P['knee_swing'], P['knee_term']]
    ax, kx = np.stack(ax, axis=1), np.stack(kx, axis=1)
    ay = np.stack(ay, axis=1) * deg * rom[:, None] + off[:, None]
    ky = np.stack(ky, axis=1) * deg * ks[:, None]
    return ax, ay, kx, ky


def emg_envelopes(task, p, P):
    """(n, 4) TA, GAS, BF, VL activation [fraction of MVC] at phase ``p``."""
    bursts, s_ref = (EMG_WALK, EMG_WALK_S) if task == 'walk' else (EMG_RUN, EMG_RUN_S)
    out = np.empty((len(p), 4))
    for i, (peaks, base) in enumerate(bursts):
        val = np.full(len(p), base)
        for centre, width, amp in peaks:
            val = val + amp * von_mises(p, remap_phase(centre, P['stance'], s_ref), width)
        out[:, i] = val * P['emg_scale'] * P[f'emg{i}']
    return np.clip(out, 0.0, 1.0)


def vertical_grf_shape(task, u, P):
    """Vertical GRF over stance before impulse normalisation (dimensionless, >= 0).

    Walking: a double hump ``H(u)`` (peaks at the ends of the double-support intervals, valley at
    mid stance) times a loading / unloading envelope that rises over the leading double support
    ``[0, load]`` and falls over the trailing one ``[1 - unload, 1]`` with smoothsteps; the other
    leg unloads / loads over the same time with the complementary smoothstep, so the two forces
    hand the body weight over smoothly.
    Running: a single active peak plus a heel-strike impact transient (beta bumps)."""
    if task == 'walk':
        d1, d2 = P['load'], P['unload']
        envelope = _smoothstep3(u / d1) * _smoothstep3((1.0 - u) / d2) * ((u > 0) & (u < 1))
        return np.maximum(envelope * _double_hump(u, d1, d2, P), 0.0)
    active = beta_bump(u, 0.45, 4.5)
    impact = beta_bump(u, 0.1, 22.0)
    return active + P['impact'] * impact


def _smoothstep3(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


#: The walking vGRF's push-off peak this much earlier than 0.02 of the stance before the unloading
#: starts, per cohort variation [fraction of the stance], so that each cohort's push-off peak to
#: toe-off is real adults' (0.244 of the stance, bench/cohort_spread.py): the paper cohort's with
#: 0.04 (0.254; 0.214 with 0), the broad cohort's through its longer stance alone (0.245). 0 for
#: both was the shape before issue 13 (docs/simulator.md, "The unloading").
PUSH_OFF_PEAK_SHIFT = {'paper': 0.04, 'broad': 0.0}


def _double_hump(u, d1, d2, P):
    """``c0 + A1 g(u; c1) + A2 g(u; c2)`` (Gaussians) through (c1, p1), (0.5, valley), (c2, p2);
    ``P['peak_shift']``: the push-off peak's (:data:`PUSH_OFF_PEAK_SHIFT`)."""
    c1, c2 = d1 + 0.04, 1.0 - d2 - 0.02 - P['peak_shift']
    width = np.maximum(1.0 - d1 - d2, 0.2) / 4.4

    def g(x, c, w):
        return np.exp(-0.5 * ((x - c) / w) ** 2)

    pts = np.stack([c1, 0.5 + 0 * d1, c2], axis=1)                                   # (n, 3)
    wc = width[:, None]
    M = np.stack([np.ones_like(pts), g(pts, c1[:, None], wc), g(pts, c2[:, None], wc)], axis=2)
    target = np.stack([P['grf_p1'], P['grf_valley'], P['grf_p2']], axis=1)
    c0, a1, a2 = np.linalg.solve(M, target[..., None])[..., 0].T
    return c0 + a1 * g(u, c1, width) + a2 * g(u, c2, width)


def shear_shape(task, u, P):
    """AP shear over stance [BW]: braking (-) then propulsive (+), equal impulses."""
    peak, conc = (0.18, 8.0) if task == 'walk' else (0.28, 6.0)
    return P['shear'] * (beta_bump(u, 1 - peak, conc) - beta_bump(u, peak, conc))


def cop_position(task, u, P):
    """COP ahead of the ankle axis [m]: heel (-heel_offset) to forefoot (toe_offset)."""
    power = 1.6 if task == 'walk' else 2.2
    prog = 1.0 - (1.0 - np.clip(u, 0.0, 1.0)) ** power
    return -P['heel'] + (P['heel'] + P['toe']) * prog

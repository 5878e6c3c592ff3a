"""Ground reaction force per foot on the output time grid, foot contact, and body mass.

Force plates (C3D): a plate sample is *loaded* above its threshold (20 N); a loaded sample is the
foot's whose heel-toe line (horizontal) passes within :data:`COP_TO_FOOT_M` of the COP, unless the
other foot is also that close and on the ground (then the plate is shared: unknown). A foot's
force is the sum of its plates; it is *known* where the foot is on plates, or off the ground
(zero), and unknown where it is on the ground but on no plate, or its markers are missing.
Foot contact: the C3D's Foot Strike / Foot Off events of that side when it has them, else the
markers (heel or toe within :data:`CONTACT_HEIGHT_M` of its lowest height and slower than
:data:`CONTACT_SPEED_MS`). A contact off the plates makes the force unknown from
:data:`CONTACT_MARGIN_S` before to that long after it (contact seen from markers may start late);
contact within that margin of a plate load counts as that load's start or end.
OpenSim external loads are per foot already: known everywhere (but where the COP is not under
the foot's markers), contact = loaded.
"""
from dataclasses import dataclass

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.labdata.signals import dilate, lowpass, resample, resample_mask, runs

COP_TO_FOOT_M = 0.15
CONTACT_HEIGHT_M = 0.04
CONTACT_SPEED_MS = 1.0
CONTACT_MARGIN_S = 0.05
LOADED_N = 20.0              # OpenSim loads: a foot is loaded above this [N]
COP_CHECK_N = 200.0          # OpenSim loads: the COP is checked against the foot above this [N]
FORCE_CUTOFF_FRACTION = 0.25  # plate forces are low-passed at this fraction of the output rate


@dataclass
class FootGrf:
    """One foot's GRF on the grid: ``force (n, 3)`` [N] on the body in the lab (0 off the ground),
    ``cop (n, 3)`` [m] (NaN unloaded), ``contact`` (on the ground), ``known`` (force valid)."""
    force: np.ndarray
    cop: np.ndarray
    contact: np.ndarray
    known: np.ndarray
    how: str


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Horizontal distance [m] of points ``p`` from segments ``a``-``b`` (all ``(n, 3)``)."""
    p, a, b = p[:, :2], a[:, :2], b[:, :2]
    ab = b - a
    along = np.einsum('ni,ni->n', p - a, ab) / np.maximum(np.einsum('ni,ni->n', ab, ab), 1e-12)
    s = np.clip(along, 0, 1)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def contact_from_events(events: list, side: str, t: np.ndarray):
    """Foot on the ground per the Foot Strike / Foot Off events of ``side`` (None without any):
    from a strike to the next off; before the first event the opposite of what it starts."""
    mine = sorted((e.time, 'strike' in e.label.lower()) for e in events
                  if e.context.strip().lower() == side and ('strike' in e.label.lower()
                                                            or 'off' in e.label.lower()))
    if not mine:
        return None
    times = np.array([m[0] for m in mine])
    strikes = np.array([m[1] for m in mine])
    k = np.searchsorted(times, t, side='right') - 1
    return np.where(k >= 0, strikes[np.maximum(k, 0)], ~strikes[0])


def contact_from_markers(heel: np.ndarray, toe: np.ndarray, rate_hz: float) -> np.ndarray:
    """Foot on the ground: heel or toe low (near its lowest height over the trial) and slow."""
    on = np.zeros(len(heel), bool)
    for marker in (heel, toe):
        smooth = lowpass(marker, rate_hz, 6.0)
        speed = np.linalg.norm(np.gradient(smooth, 1.0 / rate_hz, axis=0), axis=1)
        height = smooth[:, 2]
        floor = np.nanpercentile(height, 5) if np.isfinite(height).any() else np.nan
        with np.errstate(invalid='ignore'):
            on |= (height < floor + CONTACT_HEIGHT_M) & (speed < CONTACT_SPEED_MS)
    return on


def grf_from_plates(plates, t: np.ndarray, rate_hz: float, feet: dict, contact: dict) -> dict:
    """:class:`FootGrf` of each foot in ``feet`` (side -> (heel, toe) on the grid) from the C3D's
    plates; ``contact[side]`` = foot on the ground (bool on the grid)."""
    cutoff = FORCE_CUTOFF_FRACTION * rate_hz
    plate_rate = 1.0 / float(np.median(np.diff(plates.t)))
    sides = list(feet)
    near = {s: [] for s in sides}
    loads = []
    for plate in plates.plates:
        loaded_src = np.abs(plate.force[:, 2]) > plates.loaded_threshold_n
        loaded = resample_mask(plates.t, loaded_src, t)
        force = resample(plates.t, lowpass(plate.force, plate_rate, cutoff), t, cubic=False)
        force[~loaded] = 0.0
        cop_src = np.where(loaded_src[:, None], plate.cop, np.nan)
        cop = resample(plates.t, lowpass(cop_src, plate_rate, cutoff), t, cubic=False)
        cop[~loaded] = np.nan
        loads.append((force, cop, loaded))
        for s in sides:
            heel, toe = feet[s]
            with np.errstate(invalid='ignore'):
                near[s].append(loaded & (_segment_distance(cop, heel, toe) < COP_TO_FOOT_M))
    margin = int(round(CONTACT_MARGIN_S * rate_hz))
    down = {s: dilate(contact[s], margin) for s in sides}
    out = {}
    for s in sides:
        force, cop_sum = np.zeros((len(t), 3)), np.zeros((len(t), 2))
        shared, on_plate = np.zeros(len(t), bool), np.zeros(len(t), bool)
        for p, (f, cp, _) in enumerate(loads):
            none = [np.zeros(len(t), bool)]
            near_other = np.logical_or.reduce([near[o][p] for o in sides if o != s] + none)
            down_other = np.logical_or.reduce([near[o][p] & down[o] for o in sides if o != s] + none)
            mine = near[s][p] & (~near_other | (down[s] & ~down_other))
            shared |= near[s][p] & near_other & (down[s] == down_other)
            on_plate |= mine
            force[mine] += f[mine]
            cop_sum[mine] += cp[mine, :2] * f[mine, 2:3]
        heel, toe = feet[s]
        seen = np.isfinite(heel).all(axis=1) & np.isfinite(toe).all(axis=1)
        # contact next to a plate load is that load's start or end (the plate's threshold)
        off_plate = contact[s] & ~dilate(on_plate, margin)
        off_plate_contact = dilate(off_plate, margin) & ~on_plate
        known = seen & ~shared & ~off_plate_contact
        force[~known] = 0.0
        cop = np.full((len(t), 3), np.nan)
        with np.errstate(invalid='ignore', divide='ignore'):
            cop[on_plate, :2] = cop_sum[on_plate] / force[on_plate, 2:3]
        cop[on_plate, 2] = 0.0
        out[s] = FootGrf(force, cop, contact[s] | on_plate, known,
                         f'force plates (COP within {COP_TO_FOOT_M} m of the foot)')
    return out


def grf_from_foot_loads(loads, t: np.ndarray, feet: dict) -> dict:
    """:class:`FootGrf` of each foot of OpenSim external loads, on the grid ``t``; where the foot's
    heel and toe markers are known (``feet``: side -> (heel, toe)), a sample loaded above
    :data:`COP_CHECK_N` whose COP is not within :data:`COP_TO_FOOT_M` of them is unknown (a foot
    on the other belt, a COP glitch; below that load the COP of a fast belt is too uncertain)."""
    out = {}
    for side, force_src in loads.force.items():
        force = resample(loads.t, force_src, t, cubic=False)
        known = np.isfinite(force).all(axis=1)
        loaded = known & (force[:, 2] > LOADED_N)
        force[~loaded] = 0.0
        cop = resample(loads.t, loads.cop[side], t, cubic=False)
        cop[~loaded] = np.nan
        how = 'OpenSim external loads (per foot)'
        if side in feet:
            with np.errstate(invalid='ignore'):
                near = _segment_distance(cop, *feet[side]) < COP_TO_FOOT_M
                far = (force[:, 2] > COP_CHECK_N) & ~near
            for a, b in runs(loaded):
                if far[a:b].any():          # the whole contact is not this foot's
                    known[a:b] = False
            force[~known], cop[~known] = 0.0, np.nan
            how += f', COP checked within {COP_TO_FOOT_M} m of the foot markers'
        out[side] = FootGrf(force, cop, loaded, known, how)
    return out


def total_vertical_force(loads, t: np.ndarray) -> np.ndarray:
    """Sum of the vertical GRF of all feet of OpenSim loads [N] on the grid, as measured (no
    attribution to a foot needed: right even where a foot stands on the other belt)."""
    return sum(resample(loads.t, force[:, 2], t, cubic=False) for force in loads.force.values())


def mass_from_strides(total: np.ndarray, known: np.ndarray, contacts: list, rate_hz: float):
    """Body mass [kg] = mean total vertical GRF ``total`` [N] over whole strides / g, using the
    strides (one foot's contact onset to its next, ``contacts``: one bool array per foot) over
    which ``known`` holds (but for the :data:`CONTACT_MARGIN_S` before the next onset, unknown
    when that contact is off the plates: a contact that began up to that much earlier than seen
    is missed); None if there is none."""
    margin = int(round(CONTACT_MARGIN_S * rate_hz))
    impulse = duration = 0.0
    for contact in contacts:
        onsets = [a for a, _ in runs(contact) if a > 0]
        for a, b in zip(onsets[:-1], onsets[1:]):
            if known[a:b - margin].all() and np.isfinite(total[a:b]).all():
                impulse += total[a:b].sum() / rate_hz
                duration += (b - a) / rate_hz
    return impulse / (c.G * duration) if duration > 0 else None

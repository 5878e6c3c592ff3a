"""C3D reader (the pure-Python ``c3d`` package: a 30 kB wheel, reads our files in 0.02-0.15 s).

* points: ``POINT:UNITS`` (mm or m) -> [m]; a residual of -1 (not seen) -> NaN. Frame ``i`` is
  at ``(first_frame - 1 + i) / POINT:RATE`` [s], the time base of the EVENT group and of Vicon's
  exports (an OpenSim IK of the trial uses the same).
* analogs: ``(value - ANALOG:OFFSET) * ANALOG:SCALE * ANALOG:GEN_SCALE`` (applied by ``c3d``).
* force plates (``FORCE_PLATFORM``, types 2 and 4; 4 applies ``CAL_MATRIX``): the plate axes come
  from ``CORNERS`` (x = corner 1 - corner 2, y = corner 1 - corner 4), ``ORIGIN`` is the vector
  between the sensor origin and the surface centre, taken pointing up to the surface (negated
  when its z is positive, as vendors write both), channels per ``CHANNEL`` in N and N·mm (or
  N·m, per ``ANALOG:UNITS``). Each channel's zero is the median over the plate's unloaded
  samples. COP = surface centre + R (-M_y / F_z, M_x / F_z, 0) with the moments moved to the
  surface centre; the force is rotated into the lab and turned to the force *on the body*
  (vertical up while loaded) whatever sign convention the channels use.
* EVENT group: ``TIMES`` (minutes, seconds), ``LABELS``, ``CONTEXTS``.
* metadata: ``SUBJECTS:NAMES``, a body mass parameter (``*MASS*`` in SUBJECTS/PROCESSING), and
  every numeric PROCESSING parameter (Vicon's cluster shapes and SCoRE joint centres).
"""
import warnings
from pathlib import Path

import numpy as np

from ankle_estimator.labdata.recording import (Analogs, Event, ForcePlates, LabDataError, Markers,
                                               Plate, Recording, log)

MAGIC_BYTE = 0x50            # second byte of every C3D header
PLATE_LOADED_N = 20.0        # a plate is loaded above this vertical force [N]
_LENGTH_SCALE = {'mm': 1e-3, 'cm': 1e-2, 'm': 1.0}
_MOMENT_SCALE = {'nmm': 1e-3, 'n.mm': 1e-3, 'nm': 1.0, 'n.m': 1.0}


def detect(path: Path) -> bool:
    """A C3D file: byte 2 of the header is 0x50."""
    with path.open('rb') as f:
        head = f.read(2)
    return len(head) == 2 and head[1] == MAGIC_BYTE


def read(path: Path) -> Recording:
    import c3d
    try:
        with path.open('rb') as handle, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            reader = c3d.Reader(handle)
            frames = list(reader.read_frames(copy=True))
            truncated = [w for w in caught if 'end of file' in str(w.message).lower()]
            params = _parameters(reader)
            labels = [s.strip() for s in reader.point_labels]
            analog_labels = [s.strip() for s in reader.analog_labels]
            point_rate, analog_rate = float(reader.point_rate), float(reader.analog_rate or 0)
            first = int(reader.first_frame)
    except LabDataError:
        raise
    except Exception as err:   # noqa: BLE001 - whatever a damaged header makes the parser raise
        raise LabDataError(f'{path}: not a readable C3D file ({" ".join(str(err).split())})') from None
    if truncated or not frames:
        raise LabDataError(f'{path}: truncated C3D file (the data ends before the frames it declares)')
    t0 = (first - 1) / point_rate
    points = np.stack([f[1] for f in frames])
    xyz = np.where(points[:, :, 3:4] < 0, np.nan, points[:, :, :3].astype(np.float64))
    xyz *= _LENGTH_SCALE.get(_string(params, 'POINT:UNITS', 'mm').lower(), 1e-3)
    t = t0 + np.arange(len(frames)) / point_rate
    rec = Recording(files=[path], markers=Markers(t, {n: xyz[:, i] for i, n in enumerate(labels) if n}))
    if analog_labels and analog_rate > 0:
        analog = np.concatenate([f[2].T for f in frames])
        ta = t0 + np.arange(len(analog)) / analog_rate
        plates, plate_channels = _plates(path, params, analog, analog_labels, ta)
        rec.plates = plates
        rec.analogs = Analogs(ta, analog_rate, {n: analog[:, i] for i, n in enumerate(analog_labels)
                                                 if i not in plate_channels})
    rec.events = _events(params)
    rec.meta = _meta(params)
    return rec


# --- parameters -----------------------------------------------------------------------------------
def _parameters(reader) -> dict:
    """``'GROUP:NAME' -> Param`` for every parameter of the file."""
    return {f'{g}:{p}': param for g, group in reader.group_items() if isinstance(g, str)
            for p, param in group.param_items()}


def _string(params: dict, key: str, default: str = '') -> str:
    return params[key].string_value.strip() if key in params else default


def _strings(params: dict, key: str) -> list:
    return [s.strip() for s in np.atleast_1d(params[key].string_array)] if key in params else []


def _numbers(params: dict, key: str) -> np.ndarray:
    """A numeric parameter as float64 (integers or floats, by its element size)."""
    param = params[key]
    kind = {4: 'float', 1: 'int8'}.get(param.bytes_per_element, 'int16')
    if not param.dimensions:
        return np.array([getattr(param, f'{kind}_value')], np.float64)
    return np.asarray(getattr(param, f'{kind}_array'), np.float64)


def _scalar(params: dict, key: str):
    try:
        values = _numbers(params, key).ravel()
    except (KeyError, ValueError, TypeError):
        return None
    return float(values[0]) if values.size else None


def _meta(params: dict) -> dict:
    meta = {}
    names = _strings(params, 'SUBJECTS:NAMES')
    if names and names[0]:
        meta['subject'] = names[0]
    for key in params:
        group, name = key.split(':', 1)
        if group in ('SUBJECTS', 'PROCESSING') and 'MASS' in name.upper():
            mass = _scalar(params, key)
            if mass and mass > 0:
                meta['body_mass_kg'] = mass
                meta['body_mass_parameter'] = key
    meta['processing'] = {k.split(':', 1)[1]: v for k in params if k.startswith('PROCESSING:')
                          if (v := _scalar(params, k)) is not None}
    return meta


def _events(params: dict) -> list:
    if 'EVENT:TIMES' not in params:
        return []
    times = _numbers(params, 'EVENT:TIMES').reshape(-1, 2)
    labels, contexts = _strings(params, 'EVENT:LABELS'), _strings(params, 'EVENT:CONTEXTS')
    used = int(_scalar(params, 'EVENT:USED') or len(times))
    return [Event(float(60.0 * m + s), labels[i] if i < len(labels) else '',
                  contexts[i] if i < len(contexts) else '')
            for i, (m, s) in enumerate(times[:used])]


# --- force plates ---------------------------------------------------------------------------------
def _plates(path: Path, params: dict, analog: np.ndarray, labels: list, t: np.ndarray):
    """The FORCE_PLATFORM plates as :class:`ForcePlates` (None without any) and the analog
    channel indices they use."""
    used = int(_scalar(params, 'FORCE_PLATFORM:USED') or 0)
    if not used:
        return None, set()
    try:
        types = _numbers(params, 'FORCE_PLATFORM:TYPE').astype(int).ravel()
        corners = _numbers(params, 'FORCE_PLATFORM:CORNERS').reshape(-1, 4, 3)
        origins = _numbers(params, 'FORCE_PLATFORM:ORIGIN').reshape(-1, 3)
        channels = _numbers(params, 'FORCE_PLATFORM:CHANNEL').astype(int).reshape(used, -1) - 1
    except (KeyError, ValueError) as err:
        raise LabDataError(f'{path}: incomplete FORCE_PLATFORM group ({err})') from None
    length = _LENGTH_SCALE.get(_string(params, 'POINT:UNITS', 'mm').lower(), 1e-3)
    units = _strings(params, 'ANALOG:UNITS')
    cal = _numbers(params, 'FORCE_PLATFORM:CAL_MATRIX') if 'FORCE_PLATFORM:CAL_MATRIX' in params else None
    plates, taken = [], set()
    for p in range(used):
        if types[p] not in (2, 4) or channels[p].size < 6 or channels[p][:6].max() >= len(labels):
            log.warning('%s: force plate %d of type %d is not supported (types 2 and 4 are); '
                        'left out', path, p + 1, types[p])
            continue
        ch = channels[p][:6]
        raw = analog[:, ch].copy()
        if types[p] == 4 and cal is not None and cal.size >= 36 * (p + 1):
            raw = raw @ cal.reshape(-1, 6, 6)[p]
        moment_units = units[ch[3]].lower() if ch[3] < len(units) else 'nmm'
        raw[:, 3:] *= _MOMENT_SCALE.get(moment_units, 1e-3)
        plates.append(_plate(raw, corners[p] * length, origins[p] * length))
        taken.update(ch.tolist())
    return (ForcePlates(t, plates, PLATE_LOADED_N) if plates else None), taken


def _plate(raw: np.ndarray, corners: np.ndarray, origin: np.ndarray) -> Plate:
    """One type-2 plate from its six zeroed channels (N, N m), corners and origin [m]."""
    x_axis, y_axis = corners[0] - corners[1], corners[0] - corners[3]
    z_axis = np.cross(x_axis, y_axis)
    y_axis = np.cross(z_axis, x_axis)
    rot = np.stack([v / np.linalg.norm(v) for v in (x_axis, y_axis, z_axis)], axis=1)
    unloaded = np.abs(raw[:, 2]) < PLATE_LOADED_N
    if unloaded.any():
        raw = raw - np.median(raw[unloaded], axis=0)
    if origin[2] > 0:
        origin = -origin
    force, moment = raw[:, :3], raw[:, 3:] + np.cross(raw[:, :3], origin)
    lab_force = force @ rot.T
    loaded = np.abs(lab_force[:, 2]) > PLATE_LOADED_N
    if loaded.any() and np.median(lab_force[loaded, 2]) < 0:
        lab_force = -lab_force                       # channels give the force on the plate
    fz = np.where(loaded, force[:, 2], np.nan)
    cop_plate = np.stack([-moment[:, 1] / fz, moment[:, 0] / fz, np.zeros(len(fz))], axis=1)
    cop = corners.mean(axis=0) + cop_plate @ rot.T
    return Plate(lab_force, cop, corners)

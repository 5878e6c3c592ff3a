"""One imported trial: the contract's streams on a uniform grid, as a :class:`~ankle_sim.trial.Trial`
plus the JSON sidecar saying where each came from (docs/real_data.md, "Import").
"""
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from ankle_estimator import contract as c
from ankle_estimator.labdata import imu as imu_sig
from ankle_estimator.labdata import kinematics as kin
from ankle_estimator.labdata import loads, readers
from ankle_estimator.labdata.datasets import TrialFiles, finish_name
from ankle_estimator.labdata.recording import LabDataError, log, merge
from ankle_estimator.labdata.signals import derivative, emg_envelope, lowpass, resample, runs
from ankle_sim.trial import Trial

MARKER_CUTOFF_HZ = 6.0     # markers are low-passed at this [Hz] before angles and positions
BLEND_S = 0.05             # marker angle -> IK angle cross-fade at the IK's ends [s]
MIN_OVERLAP = 10           # samples of IK/marker overlap needed to align the marker offset
FOOT_FLAT_QUANTILE = 0.2   # stance samples with the slowest foot rotation = foot flat
MUSCLES = c.EMG_MUSCLES
DEFAULT_EMG = {'TA': '{S}_tibialis_anterior', 'GAS': '{S}_gastrocnemius_medialis',
               'BF': '{S}_semitendinosus', 'VL': '{S}_vastus_medialis'}


@dataclass
class ImportedTrial:
    name: str
    trial: Trial
    sidecar: dict
    subject_key: str              # EMG is normalised per subject key (dataset/subject)
    emg_envelope: np.ndarray      # (n, 4) [V] before normalisation, or None


def default_emg_map(side: str) -> dict:
    """Schreiber 2019's channel names of the instrumented side, per contract muscle."""
    s = 'R' if side == 'right' else 'L'
    return {m: name.format(S=s) for m, name in DEFAULT_EMG.items()}


def _spans(mask: np.ndarray, t: np.ndarray) -> list:
    """``[[start, end], ...]`` [s] of the True runs of ``mask`` on the grid ``t``."""
    return [[round(float(t[a]), 3), round(float(t[b - 1]), 3)] for a, b in runs(mask)]


def _on_grid(t_src: np.ndarray, xyz, t: np.ndarray):
    """Marker-rate positions or angles low-passed and resampled onto the grid (None stays None)."""
    if xyz is None:
        return None
    rate = 1.0 / float(np.median(np.diff(t_src)))
    return resample(t_src, lowpass(xyz, rate, MARKER_CUTOFF_HZ), t)


def _fuse(ik: np.ndarray, marker: np.ndarray, rate_hz: float):
    """IK where it exists, the marker angle shifted by its mean offset to IK over their overlap
    elsewhere (cross-faded over :data:`BLEND_S` inside the IK's ends). Returns the angle, the
    offset [rad] (None without overlap) and the overlap's RMS difference after the shift."""
    if marker is None:
        return ik, None, None
    if ik is None or not np.isfinite(ik).any():
        return marker, None, None
    both = np.isfinite(ik) & np.isfinite(marker)
    if both.sum() < MIN_OVERLAP:
        return np.where(np.isfinite(ik), ik, marker), None, None
    offset = float(np.mean(ik[both] - marker[both]))
    shifted = marker + offset
    rmse = float(np.sqrt(np.mean((ik[both] - shifted[both]) ** 2)))
    w = np.clip(distance_transform_edt(np.isfinite(ik)) / (BLEND_S * rate_hz), 0.0, 1.0)
    out = np.where(both, w * np.nan_to_num(ik) + (1 - w) * np.nan_to_num(shifted),
                   np.where(np.isfinite(ik), ik, shifted))
    return out, offset, rmse


def _ik_angle(rec, t: np.ndarray, joint: str, side: str):
    """An OpenSim coordinate of the side on the grid, knee made flexion-positive (an OpenSim
    model whose knee angle averages negative over the trial counts flexion negative)."""
    name = f'{joint}_angle_{side[0]}'
    if rec.angles is None or name not in rec.angles.angles:
        return None, ''
    angle = rec.angles.angles[name]
    note = f'{rec.file_of("angles").name}:{name}'
    if joint == 'knee' and np.nanmean(angle) < 0:
        angle, note = -angle, note + ' (sign flipped: the model counts flexion negative)'
    return resample(rec.angles.t, angle, t), note


def _grid(rec, rate: float) -> np.ndarray:
    times = [s.t for s in (rec.markers, rec.plates, rec.foot_loads, rec.angles) if s is not None]
    times += [i.t for i in rec.imus.values()]
    t0, t1 = min(float(x[0]) for x in times), max(float(x[-1]) for x in times)
    return t0 + np.arange(int(np.floor((t1 - t0) * rate)) + 1) / rate


def build_trial(spec: TrialFiles, formats: dict, side: str, mass_kg, emg_map: dict,
                rate: float) -> ImportedTrial:
    """Read ``spec``'s files and derive every contract stream (docs/real_data.md)."""
    rec = merge([readers.read(p, formats.get(p, 'auto')) for p in spec.files])
    finish_name(spec, rec.meta.get('subject', ''))
    first = spec.files[0]
    t = _grid(rec, rate)
    sources = {}
    marks, forward = {}, np.array([1.0, 0.0, 0.0])
    if rec.markers is not None:
        forward = kin.progression(rec.markers)
        marks = {s: kin.Landmarks(rec.markers, s, rec.meta.get('processing')) for s in ('right', 'left')}
    grid_marks = {s: {k: _on_grid(rec.markers.t, getattr(m, k), t)
                      for k in ('heel', 'toe', 'ankle', 'knee')} for s, m in marks.items()}
    # --- GRF of both feet --------------------------------------------------------------------
    feet = {s: (g['heel'], g['toe']) for s, g in grid_marks.items() if g['heel'] is not None}
    grf = {}
    if rec.plates is not None and side in feet:
        contact = {}
        for s, (heel, toe) in feet.items():
            by_events = loads.contact_from_events(rec.events, s, t)
            contact[s] = (by_events if by_events is not None
                          else loads.contact_from_markers(heel, toe, rate))
            sources[f'contact_{s}'] = 'C3D events' if by_events is not None else 'heel/toe markers'
        grf = loads.grf_from_plates(rec.plates, t, rate, feet, contact)
    elif rec.foot_loads is not None:
        grf = loads.grf_from_foot_loads(rec.foot_loads, t, feet)
    if rec.foot_loads is not None:
        total_fz = loads.total_vertical_force(rec.foot_loads, t)
        total_known = np.isfinite(total_fz)
    elif len(grf) == 2:
        total_fz = sum(g.force[:, 2] for g in grf.values())
        total_known = np.logical_and.reduce([g.known for g in grf.values()])
    else:
        total_fz, total_known = np.full(len(t), np.nan), np.zeros(len(t), bool)
    # --- body mass ---------------------------------------------------------------------------
    mass, mass_how = _body_mass(spec, rec, (total_fz, total_known, [g.contact for g in grf.values()]),
                                rate, mass_kg)
    # --- angles ------------------------------------------------------------------------------
    marker_angles = {k: _on_grid(rec.markers.t, v, t) for k, v in
                     kin.marker_angles(marks[side], forward).items()} if marks else {}
    ik_ankle, ik_ankle_note = _ik_angle(rec, t, 'ankle', side)
    theta, offset, rmse = _fuse(ik_ankle, marker_angles.get('ankle'), rate)
    if theta is None:
        missing = 'markers for heel, toe, ankle and knee' if rec.markers is not None else 'markers'
        raise LabDataError(f'{first}: no {side} ankle angle: needs an IK ankle_angle_{side[0]} or '
                           f'{missing} (found: {marks[side].describe() if marks else "none"})')
    checks = {}
    if offset is not None:
        checks.update(marker_ankle_offset_to_ik_deg=round(np.degrees(offset), 2),
                      marker_vs_ik_ankle_rmse_deg=round(np.degrees(rmse), 2))
        sources['theta'] = (f'{ik_ankle_note} where the IK covers the time, else markers '
                            f'({marks[side].describe("foot", "ankle", "knee")}) shifted by '
                            f'{np.degrees(offset):.2f} deg to the IK')
    elif ik_ankle is not None:
        sources['theta'] = ik_ankle_note
    else:
        flat = _foot_flat_pitch(grid_marks[side], forward, grf.get(side), rate)
        theta = theta - flat
        sources['theta'] = (f'markers ({marks[side].describe("foot", "ankle", "knee")}); zero = '
                            f'shank perpendicular to the heel-toe line at foot flat (foot pitch '
                            f'{np.degrees(flat):.1f} deg)')
    theta_dot = derivative(theta, rate)
    ik_knee, ik_knee_note = _ik_angle(rec, t, 'knee', side)
    knee, knee_offset, knee_rmse = _fuse(ik_knee, marker_angles.get('knee'), rate)
    if knee_offset is not None:
        checks.update(marker_vs_ik_knee_rmse_deg=round(np.degrees(knee_rmse), 2))
        sources['knee'] = f'{ik_knee_note} where it covers the time, else markers aligned to it'
    elif knee is not None:
        sources['knee'] = ik_knee_note or f'markers ({marks[side].describe("hip", "knee", "ankle")})'
    # --- /imu --------------------------------------------------------------------------------
    gyro, acc = _imu(spec, rec, side, t, rate, total_fz, mass, theta_dot, sources, checks)
    imu_ok = np.isfinite(gyro) & np.isfinite(acc)
    if not imu_ok.any():
        raise LabDataError(f'{first}: the /imu values and the ankle angle never overlap in time')
    keep = slice(np.flatnonzero(imu_ok)[0], np.flatnonzero(imu_ok)[-1] + 1)
    # --- /grf --------------------------------------------------------------------------------
    grf_z = grf_x = torque = None
    grf_known = np.zeros(len(t), bool)
    if side in grf:
        foot = grf[side]
        grf_z, grf_x = foot.force[:, 2], foot.force @ forward
        ankle = grid_marks.get(side, {}).get('ankle')
        loaded = foot.force[:, 2] > 0
        grf_known = foot.known.copy()
        if ankle is not None:
            with np.errstate(invalid='ignore'):
                torque = np.where(loaded, ((foot.cop - ankle) @ forward) * grf_z, 0.0)
            grf_known &= ~loaded | np.isfinite(torque)
            sources['grf_torque'] = (f'r_COP x F_z, r_COP = forward distance of the COP from the '
                                     f'ankle ({marks[side].describe("ankle")})')
        else:
            torque = np.zeros(len(t))
            sources['grf_torque'] = 'not derived (ankle position unknown): 0'
            log.warning('%s: /grf torque.y set to 0: no markers give the ankle position', first)
        sources['grf'] = foot.how
    else:
        log.warning('%s: no /grf: no force plates with %s foot markers, and no GRF file', first, side)
    # --- EMG ---------------------------------------------------------------------------------
    envelope, emg_used = _emg(rec, first, side, emg_map, t)
    # --- the Trial ---------------------------------------------------------------------------
    tk = t[keep] - t[keep][0]
    n = len(tk)
    theta_ok = (np.isfinite(theta) & np.isfinite(theta_dot))[keep]
    knee_ok = (np.isfinite(knee) if knee is not None else np.zeros(len(t), bool))[keep]
    grf_ok = grf_known[keep]
    emg_ok = (np.isfinite(envelope).all(axis=1) if envelope is not None
              else np.zeros(len(t), bool))[keep]
    zero = np.zeros(n)

    def cut(x, ok):
        """``x`` over the bag's span, 0 where not published (None: all 0)."""
        return zero.copy() if x is None else np.where(ok, np.nan_to_num(np.asarray(x)[keep]), 0.0)

    speed, speed_how = _speed(spec, rec)
    trial = Trial(
        task=spec.task, speed_kmh=speed, subject_id=spec.subject_id, body_mass_kg=mass,
        height_m=float(spec.anthropometrics.get('height_m', 0.0)), seed=0, rate_hz=rate,
        t=tk, stamp=tk.copy(), gyro_y=cut(gyro, True), acc_z=cut(acc, True),
        grf_z=cut(grf_z, grf_ok), grf_x=cut(grf_x, grf_ok), grf_torque_y=cut(torque, grf_ok),
        knee=cut(knee, knee_ok), emg=np.zeros((n, len(MUSCLES))),
        imu_published=imu_ok[keep], grf_published=grf_ok, knee_published=knee_ok,
        emg_published=emg_ok, theta=cut(theta, theta_ok), theta_dot=cut(theta_dot, theta_ok),
        ankle_moment=zero.copy(), grf_z_true=cut(grf_z, grf_ok),
        grf_z_other=cut(_other_fz(grf, side), True), grf_torque_true=cut(torque, grf_ok),
        knee_true=cut(knee, knee_ok), phase=np.full(n, np.nan), grf_x_true=cut(grf_x, grf_ok),
        truth_published=theta_ok, grf_truth_published=grf_ok)
    sidecar = {
        'bag': spec.name, 'dataset': spec.dataset, 'subject': spec.subject,
        'subject_id': spec.subject_id, 'task': spec.task, 'speed_kmh': round(speed, 2),
        'speed_source': speed_how, 'body_mass_kg': round(mass, 2), 'body_mass_source': mass_how,
        'height_m': spec.anthropometrics.get('height_m'), 'side': side, 'rate_hz': rate,
        'duration_s': round(float(tk[-1]), 3), 'source_start_s': round(float(t[keep][0]), 3),
        'source_files': [str(p) for p in spec.files],
        'topics': _topic_sources(sources, emg_used, grf_z is not None, knee is not None),
        'gyro_derived_from_motion_capture': sources['gyro'].startswith('DERIVED'),
        'emg_map': emg_used, 'truth_valid_s': {c.ANKLE_TRUTH: _spans(theta_ok, tk),
                                               c.GRF_TRUTH: _spans(grf_ok, tk)},
        'published_s': {c.GRF: _spans(grf_ok, tk), c.KNEE: _spans(knee_ok, tk),
                        c.EMG: _spans(emg_ok, tk)},
        'foot_contact': {k.split('_', 1)[1]: v for k, v in sources.items() if k.startswith('contact_')},
        'checks': checks, 'forward_axis_lab': [round(float(v), 4) for v in forward],
    }
    return ImportedTrial(spec.name, trial, sidecar, f'{spec.dataset}/{spec.subject}',
                         envelope[keep] if envelope is not None else None)


def _other_fz(grf: dict, side: str):
    other = [g for s, g in grf.items() if s != side]
    return other[0].force[:, 2] if other else None


def _foot_flat_pitch(marks: dict, forward: np.ndarray, foot, rate: float) -> float:
    """The heel->toe line's pitch [rad] at foot flat: its median over the stance samples (loaded
    foot, else all) whose pitch changes slowest."""
    pitch = kin.pitch(marks['toe'] - marks['heel'], forward)
    speed = np.abs(derivative(pitch, rate))
    stance = np.isfinite(speed) & (foot.contact if foot is not None else True)
    if not stance.any():
        stance = np.isfinite(speed)
    flat = stance & (speed <= np.quantile(speed[stance], FOOT_FLAT_QUANTILE))
    return float(np.median(pitch[flat]))


def _body_mass(spec: TrialFiles, rec, strides: tuple, rate: float, mass_kg):
    """``(mass [kg], where it came from)``; ``strides`` = (total vertical GRF, where known, the
    feet's contacts) for :func:`loads.mass_from_strides`."""
    if mass_kg is not None:
        return float(mass_kg), '--mass'
    if 'mass_kg' in spec.anthropometrics:
        return spec.anthropometrics['mass_kg'], spec.anthropometrics['source']
    if 'body_mass_kg' in rec.meta:
        return float(rec.meta['body_mass_kg']), f'C3D parameter {rec.meta["body_mass_parameter"]}'
    estimate = loads.mass_from_strides(*strides, rate)
    if estimate is not None:
        return float(estimate), 'mean total vertical GRF over whole strides / g'
    raise LabDataError(f'{spec.files[0]}: body mass unknown (no --mass, anthropometrics.csv, C3D '
                       'mass parameter, or whole strides with both feet on force plates)')


def _placed_imus(spec: TrialFiles, rec, side: str) -> dict:
    """The trial's IMUs by segment (``'foot'``, ``'shank'``, ``'pelvis'``, ...) of ``side``."""
    out = {}
    for device, stream in rec.imus.items():
        on_side, segment = spec.placement.get(device, ('?', ''))
        if segment and on_side in ('', side):
            out[segment] = stream
    return out


def _gyro_check(gyro: np.ndarray, theta_dot: np.ndarray, rate: float, checks: dict, first) -> None:
    """Correlation of the IMU ankle rate (low-passed like the markers) with the motion capture's,
    at the lag (within +-0.1 s) where it is highest; warns if that lag is not ~0."""
    smooth = lowpass(gyro, rate, MARKER_CUTOFF_HZ)
    both = np.isfinite(smooth) & np.isfinite(theta_dot)
    if both.sum() <= MIN_OVERLAP:
        return
    lags = np.arange(-int(0.1 * rate), int(0.1 * rate) + 1)
    r = [np.corrcoef(np.roll(smooth, k)[both], theta_dot[both])[0, 1] for k in lags]
    best = int(np.argmax(r))
    checks['gyro_vs_mocap_ankle_rate_r'] = round(float(r[len(lags) // 2]), 3)
    checks['gyro_vs_mocap_best_lag_s'] = round(float(lags[best] / rate), 3)
    if abs(lags[best]) / rate > 0.02:
        log.warning('%s: the IMU ankle rate matches the motion capture best %.3f s shifted: '
                    'check the synchronisation', first, lags[best] / rate)


def _imu(spec, rec, side, t, rate, total_fz, mass, theta_dot, sources, checks):
    """``(gyro_y, acc_z)`` on the grid and where they came from (module doc of imu)."""
    first = spec.files[0]
    placed = _placed_imus(spec, rec, side)
    if 'foot' in placed and 'shank' in placed:
        gyro = imu_sig.gyro_ankle_rate(placed['foot'], placed['shank'], t)
        sources['gyro'] = (f'Xsens foot {placed["foot"].device_id} - shank '
                           f'{placed["shank"].device_id} gyros about the mediolateral axis')
        _gyro_check(gyro, theta_dot, rate, checks, first)
    else:
        gyro = theta_dot
        sources['gyro'] = 'DERIVED: d/dt of the ground-truth ankle angle (no foot and shank IMU)'
    if 'pelvis' in placed:
        acc = imu_sig.imu_vertical_force(placed['pelvis'], t)
        sources['acc'] = (f'Xsens pelvis {placed["pelvis"].device_id} specific force, vertical by '
                          'its orientation')
        return gyro, acc
    if rec.foot_loads is not None and len(rec.foot_loads.force) == 2:
        acc = total_fz / mass
        sources['acc'] = 'total vertical GRF of both feet / body mass'
        return gyro, acc
    centre, how = kin.pelvis_centre(rec.markers) if rec.markers is not None else (None, '')
    if centre is None:
        raise LabDataError(f'{first}: no body vertical acceleration: needs a pelvis IMU, both '
                           'feet\'s GRF over the whole trial, or pelvis markers')
    acc = imu_sig.marker_vertical_force(rec.markers.t, centre, t, rate)
    sources['acc'] = f'g + vertical acceleration of the pelvis marker centre ({how}), low-passed 6 Hz'
    return gyro, acc


def _emg(rec, first, side, emg_map, t):
    """``(envelope (n, 4) [V] or None, the map used or None)``."""
    wanted = emg_map or default_emg_map(side)
    channels = rec.analogs.channels if rec.analogs is not None else {}
    missing = [name for name in wanted.values() if name not in channels]
    if not channels or missing:
        log.warning('%s: no /emg: %s', first,
                    f'no channels {missing}' if channels else 'no EMG channels')
        return None, None
    env = np.stack([resample(rec.analogs.t, emg_envelope(channels[wanted[m]], rec.analogs.rate_hz), t,
                             cubic=False) for m in MUSCLES], axis=1)
    return env, {m: wanted[m] for m in MUSCLES}


def _speed(spec: TrialFiles, rec):
    """Walking speed [km/h]: the pelvis' horizontal travel / time over its visible span (an
    overground trial), else the dataset's nominal speed."""
    overground = rec.markers is not None and spec.task != 'run'
    centre, _ = kin.pelvis_centre(rec.markers) if overground else (None, '')
    if centre is not None:
        seen = np.flatnonzero(np.isfinite(centre).all(axis=1))
        if len(seen) > 1:
            dist = np.linalg.norm(centre[seen[-1], :2] - centre[seen[0], :2])
            if dist > kin.PROGRESSION_MIN_M:
                dt = rec.markers.t[seen[-1]] - rec.markers.t[seen[0]]
                return float(dist / dt * 3.6), 'measured: pelvis marker centre travel / time'
    if spec.speed_kmh is not None:
        return float(spec.speed_kmh), f'dataset nominal ({spec.speed_note})'
    raise LabDataError(f'{spec.files[0]}: walking speed unknown (no pelvis markers, no dataset speed)')


def _topic_sources(s: dict, emg_used, has_grf: bool, has_knee: bool) -> dict:
    out = {c.IMU: {'angular_velocity.y': s['gyro'], 'linear_acceleration.z': s['acc']},
           c.ANKLE_TRUTH: {'position': s['theta'], 'velocity': 'd/dt of position',
                           'effort': '0 (net ankle moment not derived)'}}
    if has_grf:
        out[c.GRF] = {'force.z': f'vertical GRF, {s["grf"]}', 'force.x': 'forward (AP) GRF component',
                      'torque.y': s['grf_torque']}
        out[c.GRF_TRUTH] = {'force.z': 'as /grf force.z', 'force.x': 'as /grf force.x',
                            'torque.y': 'as /grf torque.y'}
    if has_knee:
        out[c.KNEE] = {'position': s['knee']}
    if emg_used:
        out[c.EMG] = {'data': 'envelope (band-pass 20-450 Hz, rectified, low-pass 6 Hz) / the '
                              "subject's peak envelope over the import's trials"}
    return out

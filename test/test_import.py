"""ankle_import: lab recordings -> contract bags, on files the test writes itself (a C3D with
markers, one force plate, EMG and events; OpenSim .mot IK and GRF) and on the development set of
real recordings (skipped with the reason when ../shared/real-gait is absent)."""
import gzip
import json
from pathlib import Path

import c3d
import numpy as np
import pytest

from ankle_estimator import contract as c
from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
from ankle_estimator.labdata import readers
from ankle_estimator.labdata.cli import main

REAL = Path(__file__).resolve().parents[1].parent / 'shared' / 'real-gait'
RATE, ANALOG_RATE, DURATION = 100.0, 1000.0, 2.0
STRIKE, OFF, STRIKE2 = 0.2, 0.8, 1.2       # right foot events [s]; the second strike is off the plate
MASS, PEAK_N = 70.0, 700.0
MUSCLE_CHANNELS = ('R_tibialis_anterior', 'R_gastrocnemius_medialis', 'R_semitendinosus',
                   'R_vastus_medialis')


# --- a synthetic trial ------------------------------------------------------------------------
def design(t):
    """The synthetic trial's truth: ankle angle, knee flexion [rad], ankle position [m], plate
    force, COP x [m]."""
    theta = 0.2 * np.sin(2 * np.pi * t + 0.5)
    shank = np.pi / 2 + 0.3 * np.sin(2 * np.pi * t)          # pitch of ankle->knee
    thigh = shank + 0.4 + 0.3 * np.sin(2 * np.pi * t + 1.0)   # pitch of knee->hip
    ankle_x = np.interp(t, [0, OFF, STRIKE2, DURATION], [0.3, 0.3, 1.5, 1.5])
    stance = (t >= STRIKE) & (t < OFF)
    fz = np.where(stance, PEAK_N * np.sin(np.pi * np.clip((t - STRIKE) / (OFF - STRIKE), 0, 1)), 0.0)
    cop_x = ankle_x - 0.05 + 0.2 * (t - STRIKE) / (OFF - STRIKE)
    return theta, thigh - shank, shank, thigh, ankle_x, fz, cop_x


def rot(pitch, v):
    """2-D (forward, up) vectors ``v`` rotated by ``pitch`` [rad]."""
    return np.stack([np.cos(pitch) * v[0] - np.sin(pitch) * v[1],
                     np.sin(pitch) * v[0] + np.cos(pitch) * v[1]], axis=-1)


def marker_positions(t):
    theta, _, shank, thigh, ankle_x, _, _ = design(t)
    n = len(t)
    ankle = np.stack([ankle_x, np.full(n, -0.1), np.full(n, 0.08)], axis=1)
    knee = ankle + np.stack([0.42 * np.cos(shank), np.zeros(n), 0.42 * np.sin(shank)], axis=1)
    hip = knee + np.stack([0.45 * np.cos(thigh), np.zeros(n), 0.45 * np.sin(thigh)], axis=1)
    foot_pitch = theta + shank - np.pi / 2
    out = {}
    for name, local in (('R_FCC', (-0.05, -0.03)), ('R_FM2', (0.15, -0.05))):
        xz = rot(foot_pitch, np.array(local))
        out[name] = ankle + np.stack([xz[:, 0], np.zeros(n), xz[:, 1]], axis=1)
    lateral = np.array([0.0, 0.04, 0.0])
    out.update(R_FAL=ankle - lateral, R_TAM=ankle + lateral, R_FLE=knee - lateral,
               R_FME=knee + lateral, R_FTC=hip - lateral)
    pelvis = np.stack([0.3 + 1.2 * t, np.zeros(n), 0.9 + 0.02 * np.sin(4 * np.pi * t)], axis=1)
    for name, dx, dy in (('L_IAS', 0.1, 0.12), ('R_IAS', 0.1, -0.12), ('L_IPS', -0.1, 0.05),
                         ('R_IPS', -0.1, -0.05)):
        out[name] = pelvis + np.array([dx, dy, 0.0])
    return out


def _strings(group, name, values):
    width = max(len(v) for v in values)
    group.add_str(name, '', ''.join(v.ljust(width) for v in values), width, len(values))


def write_c3d(path: Path, markers=None, scale=0.5, frames=None):
    """The synthetic C3D: markers [mm], one type-2 plate (z down, like Schreiber's), 4 EMG
    channels, events, a body mass parameter."""
    t = np.arange(int(DURATION * RATE)) / RATE
    ta = np.arange(int(DURATION * ANALOG_RATE)) / ANALOG_RATE
    xyz = markers if markers is not None else marker_positions(t)
    _, _, _, _, ankle_x, fz, cop_x = design(ta)
    # lab GRF (0, 0, fz) at (cop_x, -0.1); plate axes x = lab y, y = lab x, z = -lab z
    corners = np.array([[0.6, 0.2, 0.0], [0.6, -0.4, 0.0], [0.0, -0.4, 0.0], [0.0, 0.2, 0.0]])
    centre = corners.mean(axis=0)
    px, py = -0.1 - centre[1], cop_x - centre[0]             # COP in plate x, y
    fz_plate = -fz
    channels = np.stack([np.zeros_like(fz), np.zeros_like(fz), fz_plate,
                         py * fz_plate * 1000, -px * fz_plate * 1000, np.zeros_like(fz)], axis=1)
    rng = np.random.default_rng(0)
    emg = rng.normal(0, 1e-4, (len(ta), 4)) * (1 + np.sin(2 * np.pi * ta)[:, None] ** 2)
    analog = np.concatenate([channels, emg], axis=1)   # physical values: the writer encodes the scale
    labels = ['Fx1', 'Fy1', 'Fz1', 'Mx1', 'My1', 'Mz1', *MUSCLE_CHANNELS]
    w = c3d.Writer(point_rate=RATE, analog_rate=ANALOG_RATE, point_units='mm')
    w.set_point_labels(list(xyz))
    w.set_analog_labels(labels)
    w.set_analog_scales([scale] * 6 + [1.0] * 4)
    units = ['N'] * 3 + ['Nmm'] * 3 + ['V'] * 4
    w.analog_group.add_str('UNITS', '', ''.join(u.ljust(3) for u in units), 3, len(units))
    fp = w.add_group(10, 'FORCE_PLATFORM', '')
    fp.add('USED', '', 2, '<H', 1)
    fp.add('TYPE', '', 2, None, np.array([2], '<i2').tobytes(), 1)
    fp.add('CORNERS', '', 4, None, (corners * 1000).astype('<f4').tobytes(), 3, 4, 1)
    fp.add('ORIGIN', '', 4, None, np.zeros(3, '<f4').tobytes(), 3, 1)
    fp.add('CHANNEL', '', 2, None, np.arange(1, 7, dtype='<i2').tobytes(), 6, 1)
    ev = w.add_group(11, 'EVENT', '')
    ev.add('USED', '', 2, '<H', 3)
    ev.add('TIMES', '', 4, None, np.array([[0, STRIKE], [0, OFF], [0, STRIKE2]], '<f4').tobytes(), 2, 3)
    _strings(ev, 'LABELS', ['Foot Strike', 'Foot Off', 'Foot Strike'])
    _strings(ev, 'CONTEXTS', ['Right'] * 3)
    w.add_group(12, 'PROCESSING', '').add('Bodymass', '', 4, '<f', MASS)
    _strings(w.add_group(13, 'SUBJECTS', ''), 'NAMES', ['S1'])
    points = np.stack([xyz[n] for n in xyz], axis=1) * 1000
    per = int(ANALOG_RATE / RATE)
    for i in range(len(t) if frames is None else frames):
        p = np.zeros((len(xyz), 5), np.float32)
        p[:, :3] = points[i]
        w.add_frames([(p, analog[i * per:(i + 1) * per].T.astype(np.float32))])
    with path.open('wb') as f:
        w.write(f)
    return path


def write_mot(path: Path, t, columns: dict, in_degrees='yes', compress=False):
    head = (f'{path.name}\nversion=1\nnRows={len(t)}\nnColumns={len(columns) + 1}\n'
            f'inDegrees={in_degrees}\nendheader\n')
    rows = np.column_stack([t, *columns.values()])
    text = head + '\t'.join(['time', *columns]) + '\n' + '\n'.join(
        '\t'.join(f'{v:.8f}' for v in row) for row in rows) + '\n'
    with (gzip.open(path, 'wt') if compress else path.open('w')) as f:
        f.write(text)
    return path


@pytest.fixture
def lab(tmp_path):
    """A folder with the synthetic C3D and an IK .mot covering only 0.5-1.2 s of it."""
    src = tmp_path / 'lab'
    src.mkdir()
    write_c3d(src / 'walk01.c3d')
    t = np.arange(50, 121) / RATE
    theta, knee, *_ = design(t)
    write_mot(src / 'walk01_ik.mot', t, {'ankle_angle_r': np.degrees(theta),
                                         'knee_angle_r': np.degrees(knee)})
    return src


def run(capsys, *args):
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def stamps_s(series, bag):
    return (series.stamp_ns - bag.imu.stamp_ns[0]) / 1e9


def test_synthetic_c3d_and_partial_ik(lab, tmp_path, capsys):
    out = tmp_path / 'out'
    code, err = run(capsys, lab, '--out', out)
    assert code == 0, err
    name = 'lab_S1_walk01'
    bag = read_sensor_bag(out / name)
    side = json.loads((out / f'{name}.json').read_text())
    start = side['source_start_s']
    assert side['body_mass_kg'] == pytest.approx(MASS) and 'PROCESSING' in side['body_mass_source']
    assert side['gyro_derived_from_motion_capture'] and side['emg_map']['TA'] == 'R_tibialis_anterior'
    assert bag.trials[0]['subject_id'] == side['subject_id'] and bag.trials[0]['rate_hz'] == 200.0
    # ankle angle: IK where it exists, markers aligned to it elsewhere, both = the design
    truth = bag.get(c.ANKLE_TRUTH)
    ts = stamps_s(truth, bag) + start
    theta, knee_true, *_ = design(ts)
    assert np.degrees(np.sqrt(np.mean((truth['theta'] - theta) ** 2))) < 0.3
    assert side['checks']['marker_vs_ik_ankle_rmse_deg'] < 0.5
    assert np.degrees(side['checks']['marker_ankle_offset_to_ik_deg']) != 0
    knee = bag.get(c.KNEE)
    assert np.degrees(np.abs(knee['position'] - design(stamps_s(knee, bag) + start)[1]).max()) < 1.0
    # /grf: the plate's force where the foot is on it, 0 in swing, nothing once it stands off the plate
    grf = bag.get(c.GRF)
    tg = stamps_s(grf, bag) + start
    _, _, _, _, ankle_x, fz, cop_x = design(tg)
    assert np.abs(grf['force_z'] - fz).max() < 20.0 + 0.01 * PEAK_N     # 0 below the 20 N threshold
    assert np.abs(grf['force_z'] - fz)[fz > 50].max() < 0.01 * PEAK_N
    swing = (tg > OFF + 0.06) & (tg < STRIKE2 - 0.06)
    assert swing.sum() > 50 and np.all(grf['force_z'][swing] == 0)
    assert tg.max() < STRIKE2 and stamps_s(bag.get(c.GRF_TRUTH), bag).max() + start < STRIKE2
    mid = (tg > STRIKE + 0.1) & (tg < OFF - 0.1)
    assert np.abs(-grf['torque_y'][mid] / grf['force_z'][mid] - (cop_x - ankle_x)[mid]).max() < 0.005
    # /imu: acc_z = g + the pelvis' vertical acceleration; gyro = d/dt of the truth
    a = align_to_imu(bag)
    ti = a.stamp_ns / 1e9 - a.stamp_ns[0] / 1e9 + start
    whole = (ti >= 0.25) & (ti < 1.75)
    assert a.values['acc_z'][whole].mean() == pytest.approx(c.G, abs=0.05)
    expected = c.G - 0.02 * (4 * np.pi) ** 2 * np.sin(4 * np.pi * ti)
    assert np.abs(a.values['acc_z'] - expected).max() < 0.3
    assert np.nanmax(np.abs(a.values['gyro_y'] - a.values['theta_dot'])) < 1e-6
    emg = bag.get(c.EMG)['data']
    assert emg.shape[1] == 4 and emg.min() >= 0 and np.allclose(emg.max(axis=0), 1.0, atol=1e-6)


def test_opensim_pair_running(tmp_path, capsys):
    """IK + GRF .mot.gz in Hamner's layout (no markers): knee sign made flexion-positive, mass
    from whole strides, acc_z = total GRF / mass, torque.y 0 with a warning."""
    src = tmp_path / 'subject07'
    src.mkdir()
    t = np.arange(0, 4.0, 0.01)
    write_mot(src / 'Run_3_ik.mot.gz', t, {'ankle_angle_r': 20 * np.sin(2 * np.pi * 1.4 * t),
                                           'knee_angle_r': -40 - 30 * np.sin(2 * np.pi * 1.4 * t)},
              compress=True)
    tg = np.arange(0, 4.0, 0.001)
    phase = (tg * 1.4) % 1.0
    peak = MASS * c.G * np.pi / 1.4          # two half-sines of 0.35 strides average to m g
    right = np.where(phase < 0.35, peak * np.sin(np.pi * phase / 0.35), 0.0)
    left = np.where((phase >= 0.5) & (phase < 0.85), peak * np.sin(np.pi * (phase - 0.5) / 0.35), 0.0)
    zero = np.zeros_like(tg)
    grf = {'R_ground_force_vx': zero, 'R_ground_force_vy': right, 'R_ground_force_vz': zero,
           'R_ground_force_px': zero, 'R_ground_force_py': zero, 'R_ground_force_pz': zero,
           'L_ground_force_vx': zero, 'L_ground_force_vy': left, 'L_ground_force_vz': zero,
           'L_ground_force_px': zero, 'L_ground_force_py': zero, 'L_ground_force_pz': zero}
    write_mot(src / 'Run_3_grf.mot.gz', tg, grf, compress=True)
    code, err = run(capsys, src, '--out', tmp_path / 'out', '--rate', 250)
    assert code == 0, err
    assert 'torque.y set to 0' in err and 'no /emg' in err
    side = json.loads((tmp_path / 'out' / 'hamner2013_subject07_Run_3.json').read_text())
    assert side['task'] == 'run' and side['speed_kmh'] == pytest.approx(10.8)
    assert side['body_mass_kg'] == pytest.approx(MASS, rel=0.02)
    bag = read_sensor_bag(tmp_path / 'out' / 'hamner2013_subject07_Run_3')
    assert c.EMG not in bag.topics and bag.trials[0]['rate_hz'] == 250.0
    assert np.degrees(bag.get(c.KNEE)['position']).min() > 5       # flexion positive
    a = align_to_imu(bag)
    assert np.abs(a.values['acc_z'] * side['body_mass_kg'] - np.interp(
        a.stamp_ns / 1e9 - a.stamp_ns[0] / 1e9, tg, right + left)).max() < 0.05 * MASS * c.G


@pytest.mark.parametrize('case', ['unknown', 'no_markers', 'truncated', 'truncated_mot'])
def test_bad_input_one_line_error_and_no_bag(tmp_path, capsys, case):
    src = tmp_path / 'in'
    src.mkdir()
    if case == 'unknown':
        bad = src / 'notes.mot'
        bad.write_text('not a motion file\n')
    elif case == 'no_markers':
        t = np.arange(int(DURATION * RATE)) / RATE
        pelvis_only = {k: v for k, v in marker_positions(t).items() if k.endswith(('IAS', 'IPS'))}
        bad = write_c3d(src / 'walk01.c3d', markers=pelvis_only)
    elif case == 'truncated':
        full = write_c3d(tmp_path / 'full.c3d').read_bytes()
        bad = src / 'walk01.c3d'
        bad.write_bytes(full[:len(full) // 2])
    else:
        t = np.arange(0, 1, 0.01)
        full = write_mot(tmp_path / 'full.mot', t, {'ankle_angle_r': t}).read_text()
        bad = src / 'walk01_ik.mot'
        bad.write_text(full[:len(full) * 2 // 3].rsplit('\t', 1)[0])
    out = tmp_path / 'out'
    code, err = run(capsys, bad, '--out', out)
    lines = [line for line in err.splitlines() if 'error' in line]
    assert code != 0 and len(lines) == 1 and lines[0].startswith(f'ankle_import: error: {bad}: ')
    assert 'Traceback' not in err
    assert not out.exists() or not list(out.iterdir())
    expected = {'unknown': 'unknown format', 'no_markers': 'no right ankle angle',
                'truncated': 'truncated', 'truncated_mot': 'rows'}[case]
    assert expected in lines[0]


def test_reader_registry_detects_and_reads(lab):
    assert readers.detect_format(lab / 'walk01.c3d') == 'c3d'
    assert readers.detect_format(lab / 'walk01_ik.mot') == 'opensim'
    rec = readers.read(lab / 'walk01.c3d')
    assert len(rec.plates.plates) == 1 and [e.context for e in rec.events] == ['Right'] * 3
    peak = rec.plates.plates[0].force[:, 2].max()
    assert peak == pytest.approx(PEAK_N, rel=1e-3)        # analog scale applied, force on the body


# --- the development set of real recordings ---------------------------------------------------
@pytest.fixture(scope='module')
def real_import(tmp_path_factory):
    if not REAL.is_dir():
        pytest.skip(f'the development set {REAL} is absent (a clone without ../shared/real-gait)')
    out = tmp_path_factory.mktemp('real')
    assert main([str(REAL), '--out', str(out)]) == 0
    return out


def _load(out, name):
    return read_sensor_bag(out / name), json.loads((out / f'{name}.json').read_text())


def test_real_set_bags_and_masses(real_import):
    sidecars = {p.stem: json.loads(p.read_text()) for p in real_import.glob('*.json')}
    assert len(sidecars) == 29
    assert sidecars['schreiber2019_2014014_C4_05']['body_mass_kg'] == 92.0
    assert sidecars['kuopio_01_l_comf_01']['body_mass_kg'] == pytest.approx(75.5, rel=0.05)
    for subject in ('subject01', 'subject02', 'subject03', 'subject04'):
        masses = [sidecars[f'hamner2013_{subject}_Run_{s}']['body_mass_kg'] for s in (2, 3, 4, 5)]
        assert np.ptp(masses) < 0.03 * np.mean(masses)
    for name, s in sidecars.items():
        bag, _ = _load(real_import, name)
        weight = s['body_mass_kg'] * c.G
        peak = bag.get(c.GRF)['force_z'].max() / weight
        assert (1.0 < peak < 1.5) if s['task'] == 'walk' else (1.8 < peak < 3.2), name


def test_real_schreiber_angle_grf_and_acc(real_import):
    for c3d_file in sorted((REAL / 'schreiber2019').glob('*/*.c3d')):
        name = f'schreiber2019_{c3d_file.stem}'
        bag, side = _load(real_import, name)
        ik = readers.read(c3d_file.with_name(c3d_file.stem + '_ik.mot')).angles
        src = readers.read(c3d_file)
        truth = bag.get(c.ANKLE_TRUTH)
        ts = stamps_s(truth, bag) + side['source_start_s']
        inside = (ts > ik.t[0] + 0.06) & (ts < ik.t[-1] - 0.06)
        err = truth['theta'][inside] - np.interp(ts[inside], ik.t, ik.angles['ankle_angle_r'])
        assert np.degrees(np.sqrt(np.mean(err ** 2))) < 0.2, name
        assert side['checks']['marker_vs_ik_ankle_rmse_deg'] < 4.0, name
        right = sorted((e.time, 'Strike' in e.label) for e in src.events if e.context.strip() == 'Right')
        strikes = [tm for tm, strike in right if strike]
        k = next(i for i, (_, strike) in enumerate(right[:-1]) if strike and not right[i + 1][1])
        strike, off, next_strike = right[k][0], right[k + 1][0], right[k + 2][0]   # stance, swing
        grf = bag.get(c.GRF)
        tg = stamps_s(grf, bag) + side['source_start_s']
        swing = (tg > off + 0.06) & (tg < next_strike - 0.06)
        assert swing.any() and np.all(grf['force_z'][swing] == 0), name
        i = np.searchsorted(src.plates.t, 0.5 * (strike + off))        # single support
        plate = max(src.plates.plates, key=lambda p: p.force[i, 2])     # the right foot's
        stance = (tg > strike + 0.05) & (tg < off - 0.05)
        raw = np.interp(tg[stance], src.plates.t, plate.force[:, 2])
        assert np.abs(grf['force_z'][stance] - raw).max() < 0.05 * raw.max(), name
        a = align_to_imu(bag)
        ti = a.stamp_ns / 1e9 - a.stamp_ns[0] / 1e9 + side['source_start_s']
        stride = (ti >= strikes[0]) & (ti < strikes[1])
        if ti[0] <= strikes[0] and ti[-1] >= strikes[1]:
            assert a.values['acc_z'][stride].mean() == pytest.approx(c.G, abs=0.4), name


def test_real_hamner_and_kuopio(real_import):
    bag, side = _load(real_import, 'hamner2013_subject02_Run_3')
    a = align_to_imu(bag)
    onsets = np.flatnonzero(np.diff((a.values['grf_z'] > 0).astype(int)) == 1)
    whole = slice(onsets[0], onsets[-1])
    assert a.values['acc_z'][whole].mean() == pytest.approx(c.G, abs=0.15)
    loaded = a.values['grf_z'] > 0.5 * side['body_mass_kg'] * c.G
    r_cop = a.values['grf_torque_y'][loaded] / a.values['grf_z'][loaded]
    assert np.all((r_cop > -0.1) & (r_cop < 0.25))
    bag, side = _load(real_import, 'kuopio_01_l_comf_01')
    assert not side['gyro_derived_from_motion_capture']
    assert side['checks']['gyro_vs_mocap_ankle_rate_r'] > 0.9
    assert c.EMG not in bag.topics and side['emg_map'] is None
    assert bag.imu['acc_z'][:200].mean() == pytest.approx(c.G, abs=0.15)     # standing still

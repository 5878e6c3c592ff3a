"""API, reproducibility, streaming, sensor noise and faults of the simulator core."""
import dataclasses

import numpy as np
import pytest

from ankle_sim.cohort import get_subject, make_cohort
from ankle_sim.sensors import Faults, SensorNoise
from ankle_sim.simulate import G, Simulator, simulate_trial
from ankle_sim.trial import Trial

QUIET = SensorNoise(enabled=False)
SUBJECT = get_subject(4)
FAULTS = Faults(dropout_windows=[(1.0, 2.5)], random_dropouts=2, dropout_s=0.5,
                stuck=[(4.02, 5.5)], saturate_n=650.0, nan_rate=0.02, jitter_s=0.002)


def arrays(trial):
    return {f.name: getattr(trial, f.name) for f in dataclasses.fields(trial)
            if isinstance(getattr(trial, f.name), np.ndarray)}


def assert_same(a, b):
    for name, x in arrays(a).items():
        np.testing.assert_array_equal(x, getattr(b, name), err_msg=name)


# ------------------------------------------------------------------------------------ cohort
def test_paper_cohort_spans_reported_ranges():
    cohort = make_cohort()
    assert len(cohort) == 13 and [s.id for s in cohort] == list(range(13))
    ages = [s.age for s in cohort]
    heights = [s.height_m for s in cohort]
    masses = [s.mass_kg for s in cohort]
    assert min(ages) == 20 and max(ages) == 27
    assert min(heights) == pytest.approx(1.51) and max(heights) == pytest.approx(1.83)
    assert min(masses) == pytest.approx(52.0) and max(masses) == pytest.approx(83.7)
    assert np.corrcoef(heights, masses)[0, 1] > 0.5


def test_cohort_deterministic_and_seeded():
    assert make_cohort(13, 0) == make_cohort(13, 0)
    assert make_cohort(5, 0) == make_cohort(13, 0)[:5]          # independent of n
    unseen = make_cohort(13, 1)
    assert unseen != make_cohort(13, 0)
    for s in unseen:
        assert 20 <= s.age <= 27 and 1.51 <= s.height_m <= 1.83 and 52.0 <= s.mass_kg <= 83.7


def test_get_subject_and_overrides():
    assert get_subject(3) == make_cohort()[3]
    heavy = get_subject(3, mass_kg=90.0, height_m=1.9)
    assert heavy.mass_kg == 90.0 and heavy.height_m == 1.9
    assert heavy.ankle_inertia > get_subject(3).ankle_inertia
    assert get_subject(20, seed=0).id == 20                       # beyond the paper cohort
    with pytest.raises(ValueError, match='index'):
        get_subject(-1)
    with pytest.raises(ValueError, match='mass_kg'):
        get_subject(0, mass_kg=5.0)


# ------------------------------------------------------------------------------------- trial
def test_trial_fields_are_complete():
    tr = simulate_trial(SUBJECT, 'walk', 3.0, duration_s=5.0, rate_hz=200.0, seed=1)
    assert isinstance(tr, Trial) and tr.n == 1000
    np.testing.assert_allclose(np.diff(tr.t), 1 / 200.0)
    for name, x in arrays(tr).items():
        assert len(x) == tr.n, name
        if x.dtype != bool:
            assert np.isfinite(x).all(), name
    assert tr.emg.shape == (tr.n, 4) and tr.emg_true.shape == (tr.n, 4)
    for mask in (tr.imu_published, tr.grf_published, tr.knee_published, tr.emg_published):
        assert mask.dtype == bool and mask.all()
    assert set(tr.noise_std) >= {'gyro', 'acc', 'force', 'knee', 'emg'}
    assert (tr.task, tr.speed_kmh, tr.subject_id, tr.seed, tr.rate_hz) == ('walk', 3.0, 4, 1, 200.0)
    assert tr.body_mass_kg == SUBJECT.mass_kg and tr.height_m == SUBJECT.height_m
    assert 0.0 <= tr.phase.min() and tr.phase.max() < 1.0
    assert tr.faults['dropout_windows'] == [] and tr.faults['nan_rate'] == 0.0


def test_sit_to_stand_ignores_speed():
    a = simulate_trial(SUBJECT, 'sit_to_stand', 99.0, duration_s=3.0, seed=2)
    b = simulate_trial(SUBJECT, 'sit_to_stand', 1.0, duration_s=3.0, seed=2)
    assert a.speed_kmh == 0.0
    assert_same(a, b)


@pytest.mark.parametrize('task', ['walk', 'run', 'sit_to_stand'])
def test_reproducible_from_seed(task):
    speed = 9.0 if task == 'run' else 2.0
    a = simulate_trial(SUBJECT, task, speed, 10.0, seed=7, faults=FAULTS)
    b = simulate_trial(SUBJECT, task, speed, 10.0, seed=7, faults=FAULTS)
    c = simulate_trial(SUBJECT, task, speed, 10.0, seed=8, faults=FAULTS)
    assert_same(a, b)
    assert not np.array_equal(a.theta, c.theta) and not np.array_equal(a.gyro_y, c.gyro_y)


@pytest.mark.parametrize('task', ['walk', 'run', 'sit_to_stand'])
def test_chunked_equals_one_shot(task):
    speed = 9.0 if task == 'run' else 2.0
    one = simulate_trial(SUBJECT, task, speed, duration_s=20.0, rate_hz=250.0, seed=3, faults=FAULTS)
    sim = Simulator(SUBJECT, task, speed, 250.0, 3, faults=FAULTS, duration_s=20.0)
    parts = [sim.chunk(n) for n in (1, 0, 17, 400, 1, 2581, 2000)]
    assert sum(p.n for p in parts) == one.n
    for name, x in arrays(one).items():
        joined = np.concatenate([getattr(p, name) for p in parts])
        np.testing.assert_array_equal(x, joined, err_msg=name)
    assert parts[-1].faults == one.faults and parts[-1].noise_std == one.noise_std


def test_streaming_beyond_any_duration():
    sim = Simulator(SUBJECT, 'walk', 3.0, 200.0, 0)
    last = None
    for _ in range(30):   # 30 x 20 s = 10 min, strides generated on demand
        last = sim.chunk(4000)
    assert last.t[-1] == pytest.approx(600.0 - 1 / 200.0)
    assert np.isfinite(last.grf_z_true).all() and last.grf_z_true.max() > 0


@pytest.mark.parametrize('kwargs, message', [
    ({'task': 'jump'}, "unknown task 'jump'"),
    ({'task': 'walk', 'speed_kmh': 0.2}, 'speed_kmh=0.2 out of range for walk'),
    ({'task': 'walk', 'speed_kmh': 6.5}, 'out of range for walk'),
    ({'task': 'run', 'speed_kmh': 5.0}, 'out of range for run'),
    ({'task': 'run', 'speed_kmh': 18.5}, 'out of range for run'),
    ({'rate_hz': 0.0}, 'rate_hz=0.0 must be in (0, 1000]'),
    ({'rate_hz': 1001.0}, 'rate_hz'),
    ({'duration_s': -1.0}, 'duration_s'),
    ({'speed_kmh': float('nan')}, 'speed_kmh'),
])
def test_bad_arguments_raise_value_error(kwargs, message):
    args = {'subject': SUBJECT, 'task': 'walk', 'speed_kmh': 3.0, 'duration_s': 1.0, 'rate_hz': 200.0}
    args.update(kwargs)
    with pytest.raises(ValueError) as err:
        simulate_trial(**args)
    assert message in str(err.value) and '\n' not in str(err.value)


def test_other_bad_arguments():
    with pytest.raises(ValueError, match='Subject'):
        simulate_trial('subject 0')
    with pytest.raises(ValueError, match='chunk size'):
        Simulator(SUBJECT).chunk(-1)
    with pytest.raises(ValueError, match='duration_s'):
        Simulator(SUBJECT, faults=Faults(random_dropouts=1))
    with pytest.raises(ValueError, match='nan_rate'):
        Faults(nan_rate=2.0)
    with pytest.raises(ValueError, match='t0 < t1'):
        Faults(dropout_windows=[(3.0, 2.0)])
    with pytest.raises(ValueError, match='force_std'):
        SensorNoise(force_std=-1.0)


# ----------------------------------------------------------------------------------- physics
@pytest.mark.parametrize('task, speed', [('walk', 1.0), ('walk', 5.0), ('run', 9.0), ('sit_to_stand', 0)])
def test_body_force_is_sum_of_both_legs(task, speed):
    """m acc_z = F_inst + F_other (+ seat) without noise: standing 9.81, flight 0."""
    tr = simulate_trial(SUBJECT, task, speed or 3.0, 20.0, seed=5, noise=QUIET)
    total = tr.grf_z_true + tr.grf_z_other + tr.grf_seat
    np.testing.assert_allclose(tr.acc_z * SUBJECT.mass_kg, total, rtol=1e-12, atol=1e-9)
    if task != 'sit_to_stand':
        assert np.all(tr.grf_seat == 0)


def test_ankle_inverse_dynamics():
    """ankle_moment = I theta'' + b theta' + k theta - r_COP F_z, theta'' from theta_dot."""
    tr = simulate_trial(SUBJECT, 'walk', 3.0, 10.0, 1000.0, seed=5, noise=QUIET)
    acc = np.gradient(tr.theta_dot, tr.t)
    expected = (SUBJECT.ankle_inertia * acc + SUBJECT.ankle_damping * tr.theta_dot
                + SUBJECT.ankle_stiffness * tr.theta - tr.grf_torque_true)
    late = (tr.phase > 0.35) & (tr.phase < 0.55)
    assert np.median(np.abs(expected - tr.ankle_moment)) < 0.02
    assert np.median(tr.ankle_moment[late] / SUBJECT.mass_kg) < -0.8   # plantarflexor push-off


# ------------------------------------------------------------------------------------ sensors
def test_noise_levels_and_bias():
    noise = SensorNoise()
    tr = simulate_trial(SUBJECT, 'walk', 3.0, 60.0, seed=9, noise=noise)
    bias = tr.faults['gyro_bias']
    assert abs(bias) < 5 * noise.gyro_bias_std
    gyro_err = tr.gyro_y - tr.theta_dot
    assert np.mean(gyro_err) == pytest.approx(bias, abs=0.002)
    assert np.std(gyro_err) == pytest.approx(noise.gyro_std, rel=0.05)
    assert np.std(tr.grf_z - tr.grf_z_true) == pytest.approx(noise.force_std, rel=0.05)
    assert np.std(tr.knee - tr.knee_true) == pytest.approx(noise.knee_std, rel=0.05)
    acc_true = (tr.grf_z_true + tr.grf_z_other) / SUBJECT.mass_kg
    assert np.std(tr.acc_z - acc_true) == pytest.approx(noise.acc_std, rel=0.05)
    assert tr.emg.min() >= 0.0
    assert tr.noise_std['force'] == noise.force_std and tr.noise_std['gyro'] == noise.gyro_std
    biases = {simulate_trial(SUBJECT, 'walk', 3.0, 1.0, seed=s).faults['gyro_bias'] for s in range(5)}
    assert len(biases) == 5


def test_noise_disabled_gives_truth():
    tr = simulate_trial(SUBJECT, 'run', 9.0, 5.0, seed=9, noise=QUIET)
    np.testing.assert_array_equal(tr.gyro_y, tr.theta_dot)
    np.testing.assert_array_equal(tr.grf_z, tr.grf_z_true)
    np.testing.assert_array_equal(tr.knee, tr.knee_true)
    np.testing.assert_array_equal(tr.stamp, tr.t)
    assert all(v == 0.0 for v in tr.noise_std.values())


def test_faults():
    tr = simulate_trial(SUBJECT, 'walk', 3.0, 20.0, seed=2, faults=FAULTS)
    windows = tr.faults['dropout_windows']
    assert len(windows) == 3 and windows[0] == (1.0, 2.5)
    for t0, t1 in windows[1:]:
        assert t1 - t0 == pytest.approx(0.5) and 0.0 <= t0 <= 19.5
    inside = np.zeros(tr.n, dtype=bool)
    for t0, t1 in windows:
        inside |= (tr.t >= t0) & (tr.t < t1)
    np.testing.assert_array_equal(tr.grf_published, ~inside)
    assert tr.imu_published.all() and tr.knee_published.all()
    stuck = (tr.t >= 4.02) & (tr.t < 5.5)
    first = np.flatnonzero(stuck)[0]
    for name in ('grf_z', 'grf_x', 'grf_torque_y'):
        values = getattr(tr, name)[stuck]
        values = values[np.isfinite(values)]
        assert np.all(values == getattr(tr, name)[first]), name
    assert np.nanmax(tr.grf_z) <= 650.0 and tr.grf_z_true.max() > 650.0
    nan_samples = np.isnan(tr.gyro_y) | np.isnan(tr.acc_z) | np.isnan(tr.grf_z) | np.isnan(tr.knee) \
        | np.isnan(tr.grf_x) | np.isnan(tr.grf_torque_y) | np.isnan(tr.emg).any(axis=1)
    assert nan_samples.mean() == pytest.approx(0.02, abs=0.006)
    assert np.isfinite(tr.theta).all() and np.isfinite(tr.grf_z_true).all()
    assert np.std(tr.stamp - tr.t) == pytest.approx(0.002, rel=0.1)


def test_the_documented_speed_limits_are_the_simulators():
    """The speed ranges written in the help texts and the YAML (which cannot import the
    simulator) are SPEED_LIMITS_KMH's."""
    from pathlib import Path

    from ankle_sim.simulate import SPEED_LIMITS_KMH
    (w0, w1), (r0, r1) = SPEED_LIMITS_KMH['walk'], SPEED_LIMITS_KMH['run']
    text = f'walk {w0:g}-{w1:g}, run {r0:g}-{r1:g}'
    root = Path(__file__).resolve().parents[1]
    for path in ('ankle_sim/sim_node.py', 'ankle_sim/sim_bag.py', 'ankle_sim/simulate.py',
                 'config/sim_node.yaml'):
        assert text in (root / path).read_text(), path
    assert f'({r0 / 3.6:g}-{r1 / 3.6:g} m/s)' in (root / 'ankle_sim/sim_bag.py').read_text()

"""LSTM: features and masking, causality, numpy streaming = torch forward, training, model files."""
import json

import numpy as np
import pytest
import torch

from ankle_estimator.contract import G
from ankle_estimator.interface import Measurement
from ankle_estimator.training import dataset as ds
from ankle_estimator.core.lstm.features import CASE_GROUPS, FeatureMap, feature_names
from ankle_estimator.core.lstm.infer import LSTMEstimator, LSTMPredictor
from ankle_estimator.core.lstm.io import ModelError, default_model_path, load_model, save_model
from ankle_estimator.core.lstm.model import AnkleLSTM
from ankle_estimator.training.train import fit_case, parse_args, train_model
from ankle_sim.trial import Trial

RATE = 100.0


pytestmark = pytest.mark.usefixtures('one_torch_thread')


def synthetic_trial(seconds=6.0, seed=0, subject=0, mass=70.0, rate=RATE) -> Trial:
    """A gait-like trial from sines (fast, no simulator): every field of Trial filled."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = np.arange(n) / rate
    phase = (t * rng.uniform(0.8, 1.0) + rng.uniform()) % 1.0
    w = 2 * np.pi * phase
    theta = 0.2 * np.sin(w) + 0.05 * np.sin(2 * w)
    theta_dot = np.gradient(theta, 1 / rate)
    stance = np.clip(np.sin(w), 0, None)
    fz = mass * G * 1.1 * stance
    other = mass * G * 1.1 * np.clip(-np.sin(w), 0, None)
    torque = fz * 0.1 * np.cos(w)
    knee = 0.5 * (1 - np.cos(w)) + 0.1
    emg = np.column_stack([np.clip(np.sin(w + k), 0, None) * 0.3 for k in range(4)])
    yes = np.ones(n, bool)
    grf_pub = yes.copy()
    grf_pub[n // 3:n // 3 + int(rate)] = False
    noise = rng.normal(0, 1, (6, n))
    return Trial(task='walk', speed_kmh=2.0, subject_id=subject, body_mass_kg=mass, height_m=1.7,
                 seed=seed, rate_hz=rate, t=t, stamp=t.copy(),
                 gyro_y=theta_dot + 0.02 * noise[0], acc_z=(fz + other) / mass + 0.05 * noise[1],
                 grf_z=fz + 3 * noise[2], grf_x=0.1 * fz + noise[3], grf_torque_y=torque,
                 knee=knee + 0.005 * noise[4], emg=emg, imu_published=yes, grf_published=grf_pub,
                 knee_published=yes, emg_published=yes, theta=theta, theta_dot=theta_dot,
                 ankle_moment=-torque, grf_z_true=fz, grf_z_other=other, grf_torque_true=torque,
                 knee_true=knee, phase=phase)


def measurement_at(trial: Trial, i: int) -> Measurement:
    grf = bool(trial.grf_published[i])
    return Measurement(stamp=float(trial.stamp[i]), gyro_y=float(trial.gyro_y[i]),
                       acc_z=float(trial.acc_z[i]),
                       grf_z=float(trial.grf_z[i]) if grf else None,
                       grf_x=float(trial.grf_x[i]) if grf else None,
                       grf_torque_y=float(trial.grf_torque_y[i]) if grf else None,
                       knee=float(trial.knee[i]), emg=trial.emg[i].copy())


def quick_model(tmp_path, case='IV', epochs=2, trials=None):
    """Train a tiny model through the CLI's fit_case and save it; returns its path."""
    trials = trials or [synthetic_trial(seed=s, subject=s % 2) for s in range(4)]
    args = parse_args(['--epochs', str(epochs), '--no-progress', '--seed', '0'])
    module, meta, _ = fit_case(trials, [0, 1, 2], [3], case, args, log=lambda m: None)
    return save_model(tmp_path / f'lstm_case{case}', module, meta)


# --- features ----------------------------------------------------------------------------------

def test_case_features_follow_the_paper():
    for case, groups in CASE_GROUPS.items():
        names = feature_names(case)
        assert 'gyro_y' in names and 'acc_z_g' in names and 'imu_missing' in names
        assert ('emg_TA' in names) == ('emg' in groups)
        assert ('grf_z_bw' in names) == ('grf' in groups)
        assert ('knee' in names) == ('knee' in groups)
    assert CASE_GROUPS['I'] == ('imu', 'emg', 'grf') and CASE_GROUPS['II'] == ('imu', 'emg', 'knee')
    assert CASE_GROUPS['III'] == ('imu', 'grf', 'knee')


def test_missing_inputs_are_masked_not_zero():
    trial = synthetic_trial()
    fmap = FeatureMap('IV')
    feat_norm, _ = ds.fit_normalization([trial], fmap)
    fmap.normalization = feat_norm
    names = fmap.names
    full = Measurement(stamp=0.0, gyro_y=0.1, acc_z=9.0, grf_z=600.0, grf_x=10.0,
                       grf_torque_y=5.0, knee=0.3, emg=np.array([0.1, 0.2, 0.3, 0.4]))
    x = fmap.from_measurement(full, 70.0).copy()
    assert all(x[names.index(g + '_missing')] == 0 for g in ('imu', 'emg', 'grf', 'knee'))
    gone = Measurement(stamp=0.0, gyro_y=0.1, acc_z=9.0, grf_z=None, knee=float('nan'),
                       emg=np.array([0.1, np.nan, 0.3, 0.4]))
    y = fmap.from_measurement(gone, 70.0).copy()
    for group, cols in (('grf', ('grf_z_bw', 'grf_x_bw', 'grf_torque_y_bw')), ('knee', ('knee',)),
                        ('emg', ('emg_TA', 'emg_GAS', 'emg_BF', 'emg_VL'))):
        assert y[names.index(group + '_missing')] == 1.0
        assert all(y[names.index(c)] == 0.0 for c in cols)
    assert y[names.index('gyro_y')] == x[names.index('gyro_y')]
    # a raw 0 N reading is a real value, distinct from "missing"
    zero = fmap.from_measurement(Measurement(stamp=0.0, gyro_y=0.1, acc_z=9.0, grf_z=0.0,
                                             grf_x=0.0, grf_torque_y=0.0), 70.0)
    assert zero[names.index('grf_missing')] == 0.0 and zero[names.index('grf_z_bw')] != 0.0


def test_trial_features_equal_per_sample_features():
    trial = synthetic_trial(seconds=3.0)
    trial.knee[5] = np.nan
    for case in CASE_GROUPS:
        fmap = FeatureMap(case)
        fmap.normalization = ds.fit_normalization([trial], fmap)[0]
        X = fmap.from_trial(trial)
        for i in (0, 5, trial.n // 3 + 3, trial.n - 1):      # incl. a NaN and a dropout sample
            np.testing.assert_allclose(fmap.from_measurement(measurement_at(trial, i), 70.0),
                                       X[i], atol=1e-6)


# --- model: causality and streaming inference --------------------------------------------------

def test_lstm_is_causal():
    torch.manual_seed(0)
    model = AnkleLSTM(12).eval()
    x = torch.randn(2, 300, 12)
    x2 = x.clone()
    x2[:, 150:] += torch.randn(2, 150, 12) * 5.0
    with torch.no_grad():
        m1, v1, _ = model(x)
        m2, v2, _ = model(x2)
    assert torch.equal(m1[:, :150], m2[:, :150]) and torch.equal(v1[:, :150], v2[:, :150])
    assert not torch.allclose(m1[:, 150:], m2[:, 150:])


def test_numpy_streaming_equals_torch_forward(tmp_path):
    path = quick_model(tmp_path, case='III', epochs=1)
    model = load_model(path)
    trial = synthetic_trial(seconds=4.0, seed=9)
    X = model.feature_map.from_trial(trial)
    with torch.no_grad():
        mean, logvar, _ = model.module(torch.from_numpy(X[None]))
    norm = model.output_normalization
    ref_mean = mean[0].numpy() * norm.std + norm.mean
    ref_var = np.exp(logvar[0].numpy()) * norm.std ** 2 * model.var_scale('new_subject')
    pred = LSTMPredictor(model)
    for _ in range(2):                 # and again after reset()
        out = [pred.step(x) for x in X]
        np.testing.assert_allclose(np.array([o[0] for o in out]), ref_mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.array([o[1] for o in out]), ref_var, rtol=1e-4, atol=1e-8)
        pred.reset()


# --- training ----------------------------------------------------------------------------------

def test_short_training_run_converges():
    trials = [synthetic_trial(seconds=10.0, seed=s, subject=s % 2) for s in range(5)]
    fmap = FeatureMap('IV')
    feat_norm, out_norm = ds.fit_normalization(trials[:4], fmap)
    fmap.normalization = feat_norm
    train = ds.SequenceData(trials[:4], fmap, out_norm)
    val = ds.SequenceData(trials[4:], fmap, out_norm)
    _, info = train_model(train, val, fmap, RATE, seed=1, max_epochs=12, minutes=60.0,
                          progress=False, log=lambda m: None)   # the epochs stop it, not the clock
    history = info['history']
    mse = [h['val_mse'] for h in history]
    assert len(history) == 12 and info['best_epoch'] >= 6 and info['stopped_by'] == 'epochs'
    assert min(mse) < 0.5 * mse[0], mse       # normalized units: clearly below "predict the mean"
    assert history[-1]['train_mse'] < 0.5 * history[0]['train_mse']


def test_mass_error_puts_forces_in_body_weights_of_another_mass():
    """--mass-error: trial i's force features and F_z / moment targets in body weights of
    factor_i x its mass (what an estimator sees before it knows the user's mass); the angle and
    the other inputs as without it."""
    trials = [synthetic_trial(seconds=2.0, seed=s, mass=70.0) for s in range(2)]
    fmap = FeatureMap('IV')
    fmap.normalization, out_norm = ds.fit_normalization(trials, fmap)
    factors = ds.mass_factors(2, 0.2, seed=5)
    assert factors == ds.mass_factors(2, 0.2, seed=5) and ds.mass_factors(3, 0.0, 1) == [1.0] * 3
    assert all(np.exp(-0.4) <= f <= np.exp(0.4) and f != 1.0 for f in factors)
    plain, off = ds.SequenceData(trials, fmap, out_norm), ds.SequenceData(trials, fmap, out_norm, factors)
    force = [i for i, name in enumerate(fmap.names) if name.startswith('grf_') and 'missing' not in name]
    other = [i for i, name in enumerate(fmap.names) if i not in force]
    for k, (t, f) in enumerate(zip(trials, factors)):
        assert np.array_equal(off.X[k], fmap.from_trial(t, 70.0 * f))
        assert np.array_equal(off.X[k][:, other], plain.X[k][:, other])
        assert not np.allclose(off.X[k][:, force], plain.X[k][:, force])
        y = off.Y[k] * out_norm.std + out_norm.mean
        np.testing.assert_allclose(y[:, 2], t.grf_z_true / (70.0 * f * G), atol=1e-5)
        np.testing.assert_allclose(y[:, 0], t.theta, atol=1e-6)
    args = parse_args(['--epochs', '1', '--no-progress', '--mass-error', '0.2'])
    for case, sd in (('III', 0.2), ('II', 0.0)):     # case II has no force input: nothing to do
        _, meta, _ = fit_case(trials, [0], [1], case, args, log=lambda m: None)
        assert meta['training']['mass_error_sd'] == sd


def test_training_is_reproducible_from_seed(tmp_path):
    a = load_model(quick_model(tmp_path / 'a', epochs=1)).module.state_dict()
    b = load_model(quick_model(tmp_path / 'b', epochs=1)).module.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


# --- model files -------------------------------------------------------------------------------

def test_save_load_round_trip(tmp_path):
    path = quick_model(tmp_path, case='I', epochs=1)
    assert path.suffix == '.safetensors' and path.with_suffix('.json').is_file()
    assert path.read_bytes()[8:9] == b'{'           # safetensors: 8-byte length, JSON header
    model = load_model(path)
    again = load_model(save_model(tmp_path / 'copy', model.module, model.meta))
    assert again.meta == model.meta and again.case == 'I'
    sd1, sd2 = model.module.state_dict(), again.module.state_dict()
    assert sd1.keys() == sd2.keys() and all(torch.equal(sd1[k], sd2[k]) for k in sd1)
    meta = model.meta
    for key in ('input_case', 'features', 'architecture', 'outputs', 'rate_hz', 'body_mass'):
        assert key in meta
    tr = meta['training']
    for key in ('data', 'seed', 'git_commit', 'history', 'torch_version'):
        assert key in tr
    assert meta['architecture'] == {'n_inputs': len(feature_names('I')), 'n_outputs': 4,
                                    'hidden': 50, 'layers': 2, 'dropout': 0.2}


def _expect_model_error(path, fragment):
    with pytest.raises(ModelError) as err:
        load_model(path)
    msg = str(err.value)
    assert '\n' not in msg and path.stem in msg and fragment in msg, msg
    assert isinstance(err.value, ValueError)


def test_bad_model_files_raise_model_error(tmp_path):
    good = quick_model(tmp_path, epochs=1)
    _expect_model_error(tmp_path / 'nothing.safetensors', 'does not exist')

    def variant(name):
        w, j = tmp_path / f'{name}.safetensors', tmp_path / f'{name}.json'
        w.write_bytes(good.read_bytes())
        j.write_text(good.with_suffix('.json').read_text())
        return w, j

    w, _ = variant('garbage')
    w.write_bytes(b'\x00\x01not a model at all')
    _expect_model_error(w, 'safetensors')
    w, _ = variant('truncated')
    w.write_bytes(good.read_bytes()[:500])
    _expect_model_error(w, 'safetensors')
    w, _ = variant('pickled')
    torch.save(load_model(good).module.state_dict(), w)   # a pickle is refused, never loaded
    _expect_model_error(w, 'safetensors')
    w, j = variant('badjson')
    j.write_text('{"input_case": "IV", ')
    _expect_model_error(w, 'sidecar')
    w, j = variant('nokey')
    meta = json.loads(j.read_text())
    del meta['features']
    j.write_text(json.dumps(meta))
    _expect_model_error(w, 'features')
    w, j = variant('wronghidden')
    meta = json.loads(j.read_text())
    meta['architecture']['hidden'] = 40
    j.write_text(json.dumps(meta))
    _expect_model_error(w, 'architecture')
    w, j = variant('badarch')
    meta = json.loads(j.read_text())
    meta['architecture']['bidirectional'] = True
    j.write_text(json.dumps(meta))
    _expect_model_error(w, 'architecture')
    w, j = variant('wrongcase')
    meta = json.loads(j.read_text())
    meta['input_case'] = 'II'
    j.write_text(json.dumps(meta))
    _expect_model_error(w, 'input case')
    w, _ = variant('missingkeys')
    sd = load_model(good).module.state_dict()
    del sd['head.bias']
    from safetensors.torch import save_file
    save_file({k: v.contiguous() for k, v in sd.items()}, str(w))
    _expect_model_error(w, 'head.bias')


# --- estimator ---------------------------------------------------------------------------------

def test_estimator_finds_the_body_mass_online(tmp_path):
    """Without a given mass the LSTM estimator learns it from the force sensor (see
    test_body_mass.py for the estimator itself) and scales F_z with it."""
    trial = synthetic_trial(seconds=30.0, rate=200.0, mass=58.0)
    est = LSTMEstimator(quick_model(tmp_path, epochs=1))
    assert est.body_mass_source == 'prior'
    for i in range(trial.n):
        e = est.step(measurement_at(trial, i))
    assert est.body_mass_source == 'estimated'
    assert est.body_mass_kg == pytest.approx(58.0, rel=0.02)
    assert e.covariance[2, 2] == pytest.approx(est._var[2] * (est.body_mass_kg * G) ** 2)
    est.reset()
    assert est.body_mass_source == 'prior'


def test_estimator_steps_the_lstm_at_the_model_rate(tmp_path):
    """At 5x the model rate the LSTM is stepped once per model period, not once per sample."""
    path = quick_model(tmp_path, epochs=1)
    est = LSTMEstimator(path, body_mass_kg=70.0)
    calls = []
    step = est.predictor.step
    est.predictor.step = lambda f: calls.append(1) or step(f)
    fast = synthetic_trial(seconds=2.0, rate=5 * RATE)
    for i in range(fast.n):
        e = est.step(measurement_at(fast, i))
        assert e.stamp == fast.stamp[i] and np.all(np.isfinite(e.covariance))
        assert e.covariance.shape == (3, 3) and np.all(np.diag(e.covariance) > 0)
    assert len(calls) == pytest.approx(2.0 * RATE, abs=2)
    est.reset()
    assert est.step(measurement_at(fast, 0)).stamp == 0.0


# --- shipped models ----------------------------------------------------------------------------

@pytest.mark.parametrize('case', list(CASE_GROUPS))
def test_shipped_models_load(case):
    model = load_model(default_model_path(case))
    assert model.case == case and model.rate_hz == 100.0
    assert model.meta['architecture']['hidden'] == 50 and model.meta['architecture']['layers'] == 2
    assert not model.meta['training']['quick']
    assert default_model_path(case).stat().st_size < 200_000


def test_lstm_estimator_on_a_simulated_walk_of_a_new_subject():
    """Shipped case IV model, 200 Hz stream, unknown body mass, a 1 s force dropout, on a subject
    of the suite's own cohort (conftest.SUITE_COHORT_SEED: no model was trained, tuned or
    published on it). Bounds ~1.3x the measured values; the F_z interval covers about 95 %."""
    from ankle_estimator.core import metrics
    from ankle_sim.cohort import make_cohort
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    from conftest import SUITE_COHORT_SEED
    subject = make_cohort(3, seed=SUITE_COHORT_SEED)[2]
    trial = simulate_trial(subject, task='walk', speed_kmh=3.5, duration_s=12.0, rate_hz=200.0,
                           seed=5, faults=Faults(dropout_windows=[(7.0, 8.0)]))
    est = LSTMEstimator(default_model_path('IV'))
    estimates = [est.step(measurement_at(trial, i)) for i in range(trial.n)]
    out = np.array([e.x for e in estimates])
    sd_fz = np.sqrt([e.covariance[2, 2] for e in estimates])
    assert np.all(np.isfinite(out))
    late = trial.t >= 2.0                              # after the start-up transient
    theta_err = out[late, 0] - trial.theta[late]
    fz_err = out[:, 2] - trial.grf_z_true
    drop = ~trial.grf_published
    span_theta, span_fz = np.ptp(trial.theta), np.ptp(trial.grf_z_true)
    assert np.std(theta_err) / span_theta < 0.024                      # offset-free; measured 0.0185
    assert np.sqrt(np.mean(fz_err[late] ** 2)) / span_fz < 0.020       # measured 0.0145
    assert np.sqrt(np.mean(fz_err[drop] ** 2)) / span_fz < 0.022       # measured 0.0166
    assert 0.90 <= metrics.coverage_95(trial.grf_z_true, out[:, 2], sd_fz, late) <= 0.98   # 0.958
    assert est.body_mass_kg == pytest.approx(subject.mass_kg, rel=0.005)   # measured 0.1 %


def test_ankle_train_bad_arguments_fail_with_one_line(capsys):
    from ankle_estimator.training.train import main
    with pytest.raises(SystemExit) as exit_:
        main(['--case', 'V'])
    assert exit_.value.code == 2 and "invalid choice: 'V'" in capsys.readouterr().err
    assert main(['--out', '/proc/no/such/dir', '--quick', '--no-progress']) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith('ankle_train: error:') and '/proc/no/such/dir' in err
    assert '\n' not in err

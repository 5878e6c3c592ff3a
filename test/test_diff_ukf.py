"""The differentiable UKF equals the hybrid's numpy filter; gradients reach the LSTM; a tiny
end-to-end fine-tuning lowers its loss."""
import numpy as np
import pytest
import torch

from ankle_estimator.contract import G
from ankle_estimator.training.diff_ukf import DiffUKF, FilterInputs, filter_inputs, hybrid_pseudo_measurements
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_estimator.core.hybrid import HybridConfig, HybridEstimator, hybrid_filter_config
from ankle_estimator.training.dataset import targets
from ankle_estimator.core.lstm.features import FeatureMap, Normalization, feature_names, value_names
from ankle_estimator.core.lstm.io import load_model, save_model
from ankle_estimator.core.lstm.model import AnkleLSTM
from ankle_estimator.core.lstm.spec import OUTPUTS
from ankle_estimator.training import train_e2e as te
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial


pytestmark = pytest.mark.usefixtures('one_torch_thread')


def _trial(duration=8.0, seed=3, speed=4.0):
    return simulate_trial(get_subject(0, seed=1000), 'walk', speed, duration, 100.0, seed=seed,
                          faults=Faults(dropout_windows=[(3.0, 5.0)]))


@pytest.fixture(scope='module')
def model_path(tmp_path_factory):
    """A small case-IV LSTM (untrained, seeded) in the lstm/io format, normalized on a trial."""
    torch.manual_seed(0)
    tr = simulate_trial(get_subject(1, seed=0), 'walk', 3.0, 10.0, 100.0, seed=1)
    fmap = FeatureMap('IV')
    values, missing = fmap.raw_arrays(tr)
    fnorm = Normalization.fit(values, missing)
    onorm = Normalization.fit(targets(tr), np.zeros((tr.n, len(OUTPUTS)), bool))
    module = AnkleLSTM(len(feature_names('IV')), hidden=16)
    meta = {'input_case': 'IV', 'rate_hz': 100.0,
            'features': {'names': feature_names('IV'), 'value_names': value_names('IV'),
                         'normalization': fnorm.to_json(value_names('IV'))},
            'outputs': {'names': list(OUTPUTS), 'normalization': onorm.to_json(OUTPUTS),
                        'var_scale': {k: {n: 1.0 for n in OUTPUTS} for k in ('seen_subject', 'new_subject')}},
            'body_mass': {'training_mean_kg': float(tr.body_mass_kg)}, 'training': {'git_commit': 'test'}}
    return save_model(tmp_path_factory.mktemp('m') / 'lstm_test', module, meta)


def _hybrid_run(model_path, trial):
    """States of HybridEstimator after each step, and the pseudo-measurements it fused. The
    differentiable filter models the hybrid without its online adaptations (the noise
    adaptation of the LSTM's variances, the adapted Q of theta_dot, the stride memory's F_z
    in dropouts): all off here."""
    hyb = HybridEstimator(model_path, 'IV', body_mass_kg=trial.body_mass_kg,
                          filter_config=hybrid_filter_config(q_theta_dot_adapt_max=1.0),
                          config=HybridConfig(noise_adaptation=False, stride_memory=False))
    fused, step_with = [], hyb.ukf.step_with

    def recording(m, extra=None, q_scale=1.0, variances=None):
        fused.append(dict(extra))
        return step_with(m, extra, q_scale, variances)

    hyb.ukf.step_with = recording
    states = []
    for m in measurements_from_trial(trial):
        hyb.step(m)
        states.append(hyb.ukf.state)
    return hyb, np.array([s[0] for s in states]), np.array([s[1] for s in states]), fused


def test_forward_equals_numpy_hybrid_filter(model_path):
    trial = _trial()
    hyb, x_np, P_np, fused = _hybrid_run(model_path, trial)
    assert hyb.ukf.health['bounded'] > 0          # the bounds are exercised, not only the updates
    z, r, m = np.zeros((1, trial.n, 2)), np.ones((1, trial.n, 2)), np.zeros((1, trial.n, 2), bool)
    for i, extra in enumerate(fused):
        for j, name in enumerate(('lstm_theta', 'lstm_grf')):
            if name in extra:
                z[0, i, j], r[0, i, j] = extra[name]
                m[0, i, j] = True
    assert m[0, :, 1].any() and not m[0, :, 1].all()
    inputs = filter_inputs(trial, hyb.ukf.cfg, trial.body_mass_kg, hyb.cfg)
    x, P = DiffUKF(hyb.ukf.cfg, hyb.cfg).run(inputs, torch.tensor(z), torch.tensor(r), torch.tensor(m))
    scale = np.abs(x_np).max(axis=0)
    np.testing.assert_allclose(x[0].numpy() / scale, x_np / scale, rtol=0, atol=1e-6)
    np.testing.assert_allclose(P[0].numpy(), P_np, rtol=1e-6, atol=1e-9 * np.abs(P_np).max())


def test_pseudo_measurements_equal_the_hybrid(model_path):
    trial = _trial(duration=4.0)
    hyb, _, _, fused = _hybrid_run(model_path, trial)
    model = load_model(model_path)
    model.module.double()
    e2e = te.EndToEnd(model, HybridConfig(), hyb.ukf.cfg, 1e-3, 3.0)
    with torch.no_grad():
        mean_n, logvar_n, _ = model.module(torch.as_tensor(model.feature_map.from_trial(trial), dtype=torch.float64))
    mean = mean_n * e2e.sd + e2e.mu
    var = logvar_n.exp() * e2e.var_factor
    inputs = filter_inputs(trial, hyb.ukf.cfg, trial.body_mass_kg, HybridConfig())
    z, r, m = hybrid_pseudo_measurements(mean[None, :, 0], var[None, :, 0], mean[None, :, 2], var[None, :, 2],
                                         inputs, HybridConfig())
    for i, extra in enumerate(fused):
        assert set(extra) == {name for name, on in zip(('lstm_theta', 'lstm_grf'), m[0, i].tolist()) if on}
        for j, name in enumerate(('lstm_theta', 'lstm_grf')):
            if name in extra:
                np.testing.assert_allclose([float(z[0, i, j]), float(r[0, i, j])], extra[name], rtol=1e-6)


def test_window_and_stack_keep_the_filter_consistent():
    cfg = hybrid_filter_config()
    trial = _trial(duration=4.0)
    full = filter_inputs(trial, cfg, trial.body_mass_kg, HybridConfig())
    w = FilterInputs.stack([full.window(100, 300), full.window(200, 400)])
    assert w.F.shape == (2, 200, 6, 6) and w.weight.tolist() == [trial.body_mass_kg * G] * 2
    np.testing.assert_array_equal(w.F[:, 0], np.broadcast_to(np.eye(6), (2, 6, 6)))
    assert not w.Q[:, 0].any() and not w.grf_missing[0].any() and w.grf_missing[1, 100:].all()


def test_gradients_reach_the_lstm(model_path):
    model = load_model(model_path)
    cfg = hybrid_filter_config()
    windows = te.make_windows(model, [0], seed=0, hybrid=HybridConfig(), fcfg=cfg, quick=True).take([0, 1])
    e2e = te.EndToEnd(model, HybridConfig(), cfg, kl_lambda=1e-3, dropout_weight=3.0)
    e2e.loss(windows)['loss'].backward()
    grads = [p.grad for p in model.module.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    assert float(model.module.head.weight.grad.abs().max()) > 0


def test_a_few_adam_steps_lower_the_end_to_end_loss(model_path):
    model = load_model(model_path)
    cfg = hybrid_filter_config()
    full = te.make_windows(model, [0], seed=0, hybrid=HybridConfig(), fcfg=cfg, quick=True).take([0, 1])
    windows = te.Windows(full.features[:, :300], full.inputs.window(0, 300), full.truth[:, :300], warm=100)
    e2e = te.EndToEnd(model, HybridConfig(), cfg, kl_lambda=1e-3, dropout_weight=3.0)
    opt = torch.optim.Adam(model.module.parameters(), lr=1e-2)
    losses = []
    for _ in range(8):
        loss = e2e.loss(windows)['loss']
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.8 * losses[0], losses


@pytest.mark.slow
def test_train_e2e_writes_a_loadable_fine_tuned_model(model_path, tmp_path):
    # (a wall-clock budget: one validated batch is all this asks for, even on a busy machine)
    section = te.train_e2e(model_path, tmp_path / 'e2e', minutes=0.3, seed=0, lr=3e-3, batch=3,
                           eval_every=1, val_subjects=1, train_subjects=1, quick=True, log=lambda m: None)
    assert section['batches_run'] >= 1 and len(section['history']) >= 2
    losses = [h['val']['loss'] for h in section['history']]
    assert section['best_val']['loss'] == min(losses) and section['start_val']['loss'] == losses[0]
    trained = load_model(tmp_path / 'e2e')
    # the file holds the best state (not the last one): its validation loss is best_val's
    val = te.make_windows(trained, [12], 1, HybridConfig(), hybrid_filter_config(), quick=True)
    again = te._evaluate(te.EndToEnd(trained, HybridConfig(), hybrid_filter_config(), 1e-3, 3.0), val, 3)
    assert again['loss'] == pytest.approx(section['best_val']['loss'], rel=1e-5)
    assert trained.meta['end_to_end']['fine_tuned'] is True
    assert trained.meta['end_to_end']['hybrid_config'] == HybridConfig().__dict__
    HybridEstimator(tmp_path / 'e2e.safetensors', 'IV').step(measurements_from_trial(_trial(duration=1.0))[0])

"""``ankle_train``: simulate training data, train the LSTM per input case, write model + sidecar.

Examples::

    ankle_train --case IV --out ankle_estimator/models          # a shipped default model
    ankle_train --case all --quick --out /tmp/m                  # smoke test of the pipeline
    ankle_train --case IV --validation loso --folds 4 --out /tmp/loso
    ankle_train --case III --bags bags/real --init ankle_estimator/models/lstm_caseIII \
        --sim-mix 0.5 --validation loso --out /tmp/real        # recorded bags (ankle_import)

With ``--bags`` the data are recorded bags with ground truth (:mod:`~ankle_estimator.training.
bag_trials`), split by subject (never one subject in training and validation); ``--sim-mix F``
adds simulated trials for a fraction F of the training duration; ``--init MODEL`` fine-tunes
from a model (its normalizations kept, learning rate 3e-4).

Training: Adam (lr 1e-3), truncated BPTT over 1 s chunks of 10 s segments (state carried across
the chunks of a segment), gradient norm clipped to 1, early stopping with patience 10 on the
validation loss, stopped at ``--minutes`` of training per model. Reproducible from ``--seed``
(same thread count).
"""
import argparse
import copy
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ankle_estimator.contract import G
from ankle_estimator.training import dataset as ds
from ankle_estimator.core.lstm.features import CASES, FeatureMap, Normalization
from ankle_estimator.core.lstm.io import git_commit, save_model
from ankle_estimator.core.lstm.model import AnkleLSTM, loss_terms
from ankle_estimator.core.lstm.spec import OUTPUT_UNITS, OUTPUTS
from ankle_sim.cohort import VARIATIONS

KL_LAMBDA = 1e-3
PATIENCE = 10
LR_PATIENCE = 4
SEGMENT_S, CHUNK_S = 10.0, 1.0
BATCH = 32


def _forward_full(module, data: ds.SequenceData):
    """Eval-mode full-sequence forward of every trial from zero state: [(mean, logvar)] arrays."""
    module.eval()
    out = []
    with torch.no_grad():
        for x in data.X:
            mean, logvar, _ = module(torch.from_numpy(x[None]))
            out.append((mean[0].numpy(), logvar[0].numpy()))
    return out


def _val_loss(module, data: ds.SequenceData, kl_lambda: float) -> dict:
    module.eval()
    segs = data.segments(int(1e9))          # whole trials, zero initial state
    X, Y, W = data.batch(segs)
    with torch.no_grad():
        mean, logvar, _ = module(torch.from_numpy(X))
        terms = loss_terms(mean, logvar, torch.from_numpy(Y), torch.from_numpy(W), kl_lambda)
    return {k: v.item() for k, v in terms.items()}


def train_model(train: ds.SequenceData, val: ds.SequenceData, feature_map: FeatureMap,
                rate_hz: float, seed: int = 0, max_epochs: int = 200, minutes: float = 12.0,
                kl_lambda: float = KL_LAMBDA, batch_size: int = BATCH, progress: bool = True,
                log=print, init=None):
    """Train an :class:`AnkleLSTM` on ``train``, early-stopped on ``val``.

    Whole epochs only: training ends after ``max_epochs``, after ``PATIENCE`` epochs without a
    better validation loss, or before an epoch that would end past ``minutes``. The learning
    rate is halved after ``LR_PATIENCE`` epochs without improvement. Returns ``(module at its
    best validation loss, info)`` with info ``history``, ``best_epoch``, ``epochs_run``,
    ``stopped_by`` ('epochs', 'early_stopping' or 'time_limit'). ``init``: a torch module to
    start from (fine-tuning, learning rate 3e-4) instead of random weights.
    """
    from tqdm import tqdm
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed + 1)
    module = AnkleLSTM(feature_map.n_features)
    if init is not None:
        module.load_state_dict(init.state_dict())
    opt = torch.optim.Adam(module.parameters(), lr=1e-3 if init is None else 3e-4)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=LR_PATIENCE,
                                                       min_lr=1e-5)
    seg_len, chunk = int(SEGMENT_S * rate_hz), int(CHUNK_S * rate_hz)
    segments = train.segments(seg_len)
    start = time.monotonic()
    history, best, best_state, best_epoch, stale = [], math.inf, None, 0, 0
    stopped_by = 'epochs'
    bar = tqdm(range(1, max_epochs + 1), desc=f'case {feature_map.case}', unit='epoch',
               disable=not progress, file=sys.stderr)
    for epoch in bar:
        t_epoch = time.monotonic()
        module.train()
        sums, count = {'loss': 0.0, 'mse': 0.0}, 0
        order = rng.permutation(len(segments))
        for b0 in range(0, len(order), batch_size):
            X, Y, W = train.batch([segments[k] for k in order[b0:b0 + batch_size]])
            ds.mask_random_windows(X, feature_map, rate_hz, rng)
            X, Y, W = torch.from_numpy(X), torch.from_numpy(Y), torch.from_numpy(W)
            state = None
            for c0 in range(0, X.shape[1], chunk):
                mean, logvar, state = module(X[:, c0:c0 + chunk], state)
                state = tuple(s.detach() for s in state)
                terms = loss_terms(mean, logvar, Y[:, c0:c0 + chunk], W[:, c0:c0 + chunk],
                                   kl_lambda)
                opt.zero_grad()
                terms['loss'].backward()
                torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
                opt.step()
                for k in sums:
                    sums[k] += terms[k].item()
                count += 1
        v = _val_loss(module, val, kl_lambda)
        row = {'epoch': epoch, 'train_loss': sums['loss'] / count, 'train_mse': sums['mse'] / count,
               'val_loss': v['loss'], 'val_mse': v['mse'], 'lr': opt.param_groups[0]['lr'],
               'time_s': round(time.monotonic() - t_epoch, 2)}
        history.append(row)
        sched.step(v['loss'])
        if v['loss'] < best:
            best, best_epoch, stale = v['loss'], epoch, 0
            best_state = copy.deepcopy(module.state_dict())
        else:
            stale += 1
        bar.set_postfix(train=f'{row["train_loss"]:.3f}', val=f'{v["loss"]:.3f}', best=best_epoch)
        log(f'case {feature_map.case} epoch {epoch}: train loss {row["train_loss"]:.4f} '
            f'(mse {row["train_mse"]:.4f})  val loss {v["loss"]:.4f} (mse {v["mse"]:.4f})  '
            f'lr {row["lr"]:.1e}  {row["time_s"]:.0f} s')
        elapsed = time.monotonic() - start
        if stale >= PATIENCE:
            stopped_by = 'early_stopping'
            log(f'case {feature_map.case}: early stop, no val improvement for {PATIENCE} epochs')
            break
        if epoch < max_epochs and elapsed * (epoch + 1) / epoch > 60.0 * minutes:
            stopped_by = 'time_limit'
            log(f'case {feature_map.case}: stop before exceeding {minutes:g} min of training')
            break
    bar.close()
    module.load_state_dict(best_state)
    module.eval()
    return module, {'history': history, 'best_epoch': best_epoch, 'epochs_run': len(history),
                    'stopped_by': stopped_by}


def variance_scale(module, val: ds.SequenceData) -> dict:
    """Per-output mean(err^2 / var) on validation data: makes the predicted variances calibrated."""
    num = np.zeros(len(OUTPUTS))
    n = 0
    for (mean, logvar), y, ok in zip(_forward_full(module, val), val.Y, val.valid):
        num += np.sum(((mean - y) ** 2 * np.exp(-logvar))[ok], axis=0)
        n += int(ok.sum())
    return {name: float(max(s / max(n, 1), 1e-3)) for name, s in zip(OUTPUTS, num)}


def nrmse(err, truth) -> float:
    """RMSE over the finite errors / range of the (finite) true signal [fraction]."""
    err, truth = err[np.isfinite(err)], truth[np.isfinite(truth)]
    span = float(np.ptp(truth)) if len(truth) else 0.0
    return float(np.sqrt(np.mean(err ** 2)) / span) if span > 0 and len(err) else float('nan')


def trial_metrics(trial, mean_n, logvar_n, output_norm, var_scale) -> dict:
    """Normalized RMSE (fractions) of theta and F_z on one trial, the prediction from zero state."""
    mean = mean_n * output_norm.std + output_norm.mean
    sd = np.sqrt(np.exp(logvar_n) * var_scale) * output_norm.std
    weight = trial.body_mass_kg * G
    theta_err = mean[:, 0] - trial.theta
    fz_hat = np.maximum(mean[:, 2], 0.0) * weight
    fz_err = fz_hat - trial.grf_z_true
    dropout = ~np.asarray(trial.grf_published, bool)
    return {
        'theta': nrmse(theta_err, trial.theta),
        'theta_offset_free': nrmse(theta_err - np.nanmean(theta_err), trial.theta),
        'grf_z': nrmse(fz_err, trial.grf_z_true),
        'grf_z_sensor_ok': nrmse(fz_err[~dropout], trial.grf_z_true),
        'grf_z_dropout': (nrmse(fz_err[dropout], trial.grf_z_true) if dropout.any()
                          else float('nan')),
        'theta_cover95': _cover(theta_err, 1.96 * sd[:, 0]),
        'grf_z_cover95': _cover(fz_err, 1.96 * sd[:, 2] * weight),
    }


def _cover(err, half_width) -> float:
    ok = np.isfinite(err)
    return float(np.mean(np.abs(err[ok]) <= half_width[ok])) if ok.any() else float('nan')


def evaluate(module, data: ds.SequenceData, output_norm, var_scale: dict) -> dict:
    """Per-trial metrics averaged over trials (NaN-free means): overall, per task, per speed."""
    vs = np.array([var_scale[n] for n in OUTPUTS])
    rows = [dict(trial_metrics(t, m, lv, output_norm, vs), task=t.task, speed=t.speed_kmh)
            for t, (m, lv) in zip(data.trials, _forward_full(module, data))]
    return aggregate(rows)


def aggregate(rows) -> dict:
    keys = [k for k in rows[0] if k not in ('task', 'speed')]

    def mean(rs):
        return {k: float(np.nanmean([r[k] for r in rs])) if any(np.isfinite(r[k]) for r in rs)
                else None for k in keys}
    out = {'all': mean(rows), 'n_trials': len(rows)}
    for task in sorted({r['task'] for r in rows}):
        out[task] = mean([r for r in rows if r['task'] == task])
    walks = [r for r in rows if r['task'] == 'walk']
    out['walk_by_speed_kmh'] = {f'{v:g}': mean([r for r in walks if r['speed'] == v])
                                for v in sorted({r['speed'] for r in walks})}
    return out


def _fmt(m: dict) -> str:
    pct = {k: ('  n/a' if v is None else f'{100 * v:5.2f}') for k, v in m.items()}
    return (f'theta {pct["theta"]} % (offset-free {pct["theta_offset_free"]} %), '
            f'F_z {pct["grf_z"]} % (sensor ok {pct["grf_z_sensor_ok"]} %, '
            f'dropout {pct["grf_z_dropout"]} %), 95 % cover theta {pct["theta_cover95"]} %, '
            f'F_z {pct["grf_z_cover95"]} %')


def fit_case(trials, train_idx, val_idx, case, args, log, calibration_trials=()):
    """Normalize, train and calibrate one model; returns (module, sidecar meta, val data).

    Variance calibration: ``seen_subject`` on the validation trials, ``new_subject`` on
    ``calibration_trials`` of subjects outside the training set (= seen_subject if none)."""
    rate_hz = float(trials[0].rate_hz)
    init = getattr(args, 'init_model', None)
    if init is not None:      # fine-tuning: the model's normalizations, so its weights fit
        fmap, out_norm = init.feature_map, init.output_normalization
        feat_norm = fmap.normalization
    else:
        fmap = FeatureMap(case)
        feat_norm, out_norm = ds.fit_normalization([trials[i] for i in train_idx], fmap)
        fmap.normalization = feat_norm
    # the mass error only matters where a force, in body weights, is an input
    sd = getattr(args, 'mass_error', 0.0) if 'grf' in fmap.groups else 0.0
    train = ds.SequenceData([trials[i] for i in train_idx], fmap, out_norm,
                            ds.mass_factors(len(train_idx), sd, args.seed + 1))
    val = ds.SequenceData([trials[i] for i in val_idx], fmap, out_norm,
                          ds.mass_factors(len(val_idx), sd, args.seed + 2))
    t0 = time.monotonic()
    module, info = train_model(train, val, fmap, rate_hz, seed=args.seed, max_epochs=args.epochs,
                               minutes=args.minutes, progress=not args.no_progress, log=log,
                               init=None if init is None else init.module)
    wall = time.monotonic() - t0
    seen = variance_scale(module, val)
    new = variance_scale(module, ds.SequenceData(list(calibration_trials), fmap, out_norm)) \
        if calibration_trials else seen
    train_trials = [trials[i] for i in train_idx]
    meta = {
        'input_case': case,
        'rate_hz': rate_hz,
        'features': {'names': fmap.names, 'value_names': fmap.value_names,
                     'normalization': feat_norm.to_json(fmap.value_names),
                     'missing_rule': 'value 0 after normalization and <group>_missing = 1',
                     'units': {'gyro_y': 'rad/s', 'acc_z_g': '1 (acc_z / g)',
                               'emg_*': 'fraction of MVC', 'grf_*_bw': 'BW (F / (m g))',
                               'grf_torque_y_bw': 'BW m', 'knee': 'rad'}},
        'outputs': {'names': list(OUTPUTS), 'units': OUTPUT_UNITS,
                    'normalization': out_norm.to_json(OUTPUTS),
                    'var_scale': {'seen_subject': seen, 'new_subject': new},
                    'var_scale_data': {'seen_subject': 'validation trials',
                                       'new_subject': ds.summary(calibration_trials)
                                       if calibration_trials else 'validation trials'}},
        'body_mass': {'training_mean_kg': float(np.mean([t.body_mass_kg for t in train_trials])),
                      'use': 'force features and F_z / torque outputs are in body weights (m g)'},
        'training': {'data': ds.summary(train_trials),
                     'validation_data': ds.summary([trials[i] for i in val_idx]),
                     'cohort_variation': getattr(args, 'cohort', 'paper'),
                     'mass_error_sd': sd,
                     'seed': args.seed, 'quick': args.quick, 'git_commit': git_commit(),
                     'init_model': None if init is None else str(init.path),
                     'recorded_bags': getattr(args, 'bag_provenance', None),
                     'torch_version': torch.__version__, 'threads': torch.get_num_threads(),
                     'optimizer': 'Adam lr 1e-3', 'batch_segments': BATCH,
                     'segment_s': SEGMENT_S, 'tbptt_chunk_s': CHUNK_S, 'patience': PATIENCE,
                     'loss': {'form': 'MSE(mean) + NLL(var | mean detached) '
                                      '+ lambda KL(N_t || N(0, 1))',
                              'kl_lambda': KL_LAMBDA,
                              'prior': 'N(0, 1) in normalized output units'},
                     'lr_schedule': f'halved after {LR_PATIENCE} epochs without improvement',
                     **info, 'wall_time_s': round(wall, 1)},
    }
    return module, meta, val


def simulate_default(args, log):
    from tqdm import tqdm
    specs = ds.default_specs(n_subjects=3 if args.quick else args.subjects, quick=args.quick,
                             seed=args.seed)
    t0 = time.monotonic()
    with tqdm(total=len(specs), desc='simulating', unit='trial', disable=args.no_progress,
              file=sys.stderr) as bar:
        trials = ds.simulate(specs, rate_hz=args.rate, progress=bar.update,
                             variation=args.cohort)
    log(f'simulated {len(trials)} trials, {sum(t.n for t in trials)} samples at {args.rate:g} Hz '
        f'in {time.monotonic() - t0:.0f} s')
    return trials


def new_subject_trials(n_subjects: int, cohort_seed: int, rate_hz: float,
                       variation: str = 'paper'):
    """Walks at 1-6 km/h, 20 s, 2 force dropouts, of ``n_subjects`` of cohort ``cohort_seed``
    (seed 0 is the training cohort: 1 = test subjects, 2 = variance-calibration subjects)."""
    specs = [ds.TrialSpec(subject_id=s, task='walk', speed_kmh=v, duration_s=20.0,
                          seed=1000 * s + int(v * 10), dropouts=2)
             for s in range(n_subjects) for v in ds.TEST_SPEEDS_KMH]
    return ds.simulate(specs, rate_hz=rate_hz, cohort_seed=cohort_seed, nan_rate=0.0,
                       variation=variation) \
        if specs else []


def evaluate_model(module, meta, trials, var_calibration: str) -> dict:
    """Metrics of a trained ``module`` (with its sidecar ``meta``) on ``trials``; intervals from
    the ``var_calibration`` ('seen_subject' or 'new_subject') variance scale."""
    out_norm = Normalization.from_json(meta['outputs']['normalization'], OUTPUTS)
    fmap = FeatureMap(meta['input_case'],
                      Normalization.from_json(meta['features']['normalization'],
                                              meta['features']['value_names']))
    data = ds.SequenceData(trials, fmap, out_norm)
    return evaluate(module, data, out_norm, meta['outputs']['var_scale'][var_calibration])


def _loss_png(model_path: Path) -> Path:
    """Where the loss curves of the model ``model_path`` go: ``<model>_loss.png`` beside it."""
    return model_path.with_name(model_path.stem + '_loss.png')


def _save(stem: Path, module, meta: dict) -> Path:
    """Save the model (weights and sidecar, :func:`save_model`) and its loss curves."""
    from ankle_estimator.training.loss_plot import plot_loss_curves
    path = save_model(stem, module, meta)
    training = meta['training']
    plot_loss_curves(training['history'], training['best_epoch'], _loss_png(path),
                     f'ankle_train: {path.name} (input case {meta["input_case"]})')
    return path


def run_subject(trials, case, args, log, calibration_trials=(), test_trials=()):
    """Subject-specific validation (the paper): train, validate, test on new subjects, save."""
    train_idx, val_idx, _ = ds.split_trials(trials, 'subject', seed=args.seed)
    module, meta, _ = fit_case(trials, train_idx, val_idx, case, args, log, calibration_trials)
    metrics = evaluate_model(module, meta, [trials[i] for i in val_idx], 'seen_subject')
    meta['validation'] = {'mode': 'subject (per subject 80/20 of trials)', 'metrics': metrics}
    log(f'case {case} validation (held-out trials of seen subjects): {_fmt(metrics["all"])}')
    if test_trials:
        metrics = evaluate_model(module, meta, test_trials, 'new_subject')
        meta['test_new_subjects'] = {
            'data': f'{args.test_subjects} subjects of make_cohort(seed=1), walking '
                    f'{ds.TEST_SPEEDS_KMH} km/h, 20 s each, 2 force dropouts of 1 s',
            'var_calibration': 'new_subject', 'metrics': metrics}
        log(f'case {case} new subjects (cross-subject): {_fmt(metrics["all"])}')
    path = _save(Path(args.out) / f'lstm_case{case}', module, meta)
    log(f'wrote {path}, {path.with_suffix(".json")} and its loss curves {_loss_png(path)}')


def run_loso(trials, case, args, log, calibration_trials=()):
    """Leave-one-subject-out: per held-out subject train on the others, test on it."""
    subjects = sorted({t.subject_id for t in trials})[:args.folds or None]
    folds = {}
    for s in subjects:
        train_idx, val_idx, test_idx = ds.split_trials(trials, 'loso', held_out_subject=s,
                                                      seed=args.seed)
        module, meta, _ = fit_case(trials, train_idx, val_idx, case, args, log,
                                   calibration_trials)
        metrics = evaluate_model(module, meta, [trials[i] for i in test_idx], 'new_subject')
        folds[int(s)] = {'metrics': metrics, 'best_epoch': meta['training']['best_epoch'],
                         'epochs_run': meta['training']['epochs_run'],
                         'wall_time_s': meta['training']['wall_time_s']}
        log(f'case {case} LOSO held-out subject {s}: {_fmt(metrics["all"])}')
    _write_loso(folds, case, args, log)


# --- recorded bags ------------------------------------------------------------------------------
SIM_SUBJECT_OFFSET = 1000     # simulated subjects' ids when mixed with recorded ones


def load_bags(args, log):
    """The recorded training bags (:class:`~ankle_estimator.training.bag_trials.BagTrials`)."""
    from ankle_estimator.training.bag_trials import trials_from_bags
    data = trials_from_bags(args.bags, args.rate, args.mass)
    s = data.summary()
    log(f'{s["bags"]} recorded bags, {len(s["subjects"])} subjects ({", ".join(s["datasets"])}), '
        f'{s["duration_s"]:.0f} s')
    args.bag_provenance = dict(s, paths=[str(p) for p in args.bags], sim_mix=args.sim_mix)
    return data


def simulated_mix(real_duration_s: float, args, log) -> list:
    """Simulated training trials (default trial list, random order) for a fraction
    ``args.sim_mix`` of the combined training duration; subject ids offset by 1000."""
    if not args.sim_mix:
        return []
    need = args.sim_mix / (1.0 - args.sim_mix) * real_duration_s
    specs = ds.default_specs(n_subjects=args.subjects, seed=args.seed)
    order = np.random.default_rng(args.seed).permutation(len(specs))
    picked, total = [], 0.0
    for k in order:
        if total >= need:
            break
        picked.append(specs[k])
        total += specs[k].duration_s
    trials = ds.simulate(picked, rate_hz=args.rate, n_subjects=args.subjects,
                         variation=args.cohort)
    for trial in trials:
        trial.subject_id += SIM_SUBJECT_OFFSET
    log(f'mixed in {len(trials)} simulated trials ({total:.0f} s)')
    return trials


def _fold_name(subject: str) -> str:
    return ''.join(ch if ch.isalnum() else '_' for ch in subject)


def run_bags(data, sim, case, args, log, held_out=None) -> dict:
    """Train on recorded bags (+ simulated trials): subject mode writes one model validated on
    held-out subjects; loso writes one model per held-out subject (``held_out``: those subjects
    only; default the first ``--folds``, or all) and the per-subject scores, returned as
    subject -> fold."""
    trials = data.trials + sim
    names = sorted(set(data.subjects))
    if len(names) < 2:
        raise ValueError('training on bags needs at least 2 subjects (validation is by subject)')
    by_subject = {s: [i for i, x in enumerate(data.subjects) if x == s] for s in names}
    sim_idx = list(range(len(data.trials), len(trials)))
    rng = np.random.default_rng(args.seed)
    if args.validation == 'subject':
        k = max(1, int(round(0.2 * len(names))))
        val_names = sorted(rng.choice(names, size=k, replace=False).tolist())
        val_idx = [i for s in val_names for i in by_subject[s]]
        train_idx = [i for s in names if s not in val_names for i in by_subject[s]] + sim_idx
        module, meta, _ = fit_case(trials, train_idx, val_idx, case, args, log,
                                   [trials[i] for i in val_idx])
        metrics = evaluate_model(module, meta, [trials[i] for i in val_idx], 'new_subject')
        meta['validation'] = {'mode': f'by subject: held out {val_names}', 'metrics': metrics}
        log(f'case {case} validation (held-out subjects {", ".join(val_names)}): '
            f'{_fmt(metrics["all"])}')
        path = _save(Path(args.out) / f'lstm_case{case}', module, meta)
        log(f'wrote {path}, {path.with_suffix(".json")} and its loss curves {_loss_png(path)}')
        return {}
    folds = {}
    for held in held_out if held_out is not None else names[:args.folds or None]:
        val_name = names[(names.index(held) + 1) % len(names)]
        train_idx = [i for s in names if s not in (held, val_name) for i in by_subject[s]] + sim_idx
        val_idx = by_subject[val_name]
        module, meta, _ = fit_case(trials, train_idx, val_idx, case, args, log,
                                   [trials[i] for i in val_idx])
        metrics = evaluate_model(module, meta, [trials[i] for i in by_subject[held]], 'new_subject')
        meta['validation'] = {'mode': f'leave one subject out: {held} held out, early '
                                      f'stopping on {val_name}', 'metrics': metrics}
        path = _save(Path(args.out) / 'loso' / f'lstm_case{case}_without_{_fold_name(held)}',
                     module, meta)
        folds[held] = {'metrics': metrics, 'model': str(path),
                       'best_epoch': meta['training']['best_epoch'],
                       'epochs_run': meta['training']['epochs_run']}
        log(f'case {case} LOSO held-out subject {held}: {_fmt(metrics["all"])}')
    _write_loso(folds, case, args, log)
    return folds


def _write_loso(folds: dict, case: str, args, log) -> None:
    first = next(iter(folds.values()))
    mean = {}
    for k in first['metrics']['all']:
        values = [f['metrics']['all'][k] for f in folds.values()]
        values = [v for v in values if v is not None and np.isfinite(v)]
        mean[k] = float(np.mean(values)) if values else None
    log(f'case {case} LOSO mean over {len(folds)} folds: {_fmt(mean)}')
    out = Path(args.out) / f'lstm_case{case}_loso.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'case': case, 'seed': args.seed, 'minutes_per_fold': args.minutes,
                               'epochs': args.epochs, 'quick': args.quick, 'mean': mean,
                               'bags': getattr(args, 'bag_provenance', None),
                               'folds': folds}, indent=1) + '\n')
    log(f'wrote {out}')


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog='ankle_train', description=__doc__.split('\n')[0])
    p.add_argument('--case', choices=list(CASES) + ['all'],
                   help="input case (default IV, or --init's)")
    p.add_argument('--out', default='.', help='output directory (default: current directory)')
    p.add_argument('--epochs', type=int, default=200, help='maximum epochs (default 200)')
    p.add_argument('--minutes', type=float, default=12.0,
                   help='training time limit per model [min] (default 12)')
    p.add_argument('--seed', type=int, default=0, help='seed of data, split and weights')
    p.add_argument('--quick', action='store_true',
                   help='3 subjects, short trials, at most 1 min: a smoke test')
    p.add_argument('--validation', default='subject', choices=['subject', 'loso'],
                   help='subject: per-subject 80/20 (writes the model); loso: leave one subject '
                        'out (writes lstm_case<C>_loso.json)')
    p.add_argument('--folds', type=int, default=0,
                   help='loso: hold out only the first N subjects (default all)')
    p.add_argument('--subjects', type=int, default=26,
                   help="training cohort size: the paper's 13 subjects, then more of the same cohort (default 26)")
    p.add_argument('--cohort', default='paper', choices=list(VARIATIONS),
                   help="simulated cohort variation (ankle_sim.cohort): paper (default) or broad, "
                        "the between-subject spread of real adults (docs/simulator.md)")
    p.add_argument('--mass-error', type=float, default=0.0, metavar='SD',
                   help='train with force features and targets in body weights of a mass off by '
                        'exp(N(0, SD^2)) per trial (the online mass before it converges is the '
                        "cohort's mean); cases with a force input only (default 0)")
    p.add_argument('--test-subjects', type=int, default=4,
                   help='subject mode: also test on N new subjects (cohort seed 1; default 4)')
    p.add_argument('--calibration-subjects', type=int, default=3,
                   help='calibrate the new-subject variance scale on N other subjects '
                        '(cohort seed 2; default 3)')
    p.add_argument('--rate', type=float, default=100.0,
                   help='training sample rate = LSTM step rate [Hz] (default 100)')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (default 1: on a shared CPU more threads stall)')
    p.add_argument('--bags', nargs='+', metavar='DIR',
                   help='train on recorded bags with ground truth (files or folders, e.g. from '
                        'ankle_import) instead of the simulator; split by subject')
    p.add_argument('--init', metavar='MODEL',
                   help='fine-tune from this model (its input case and normalizations)')
    p.add_argument('--sim-mix', type=float, default=0.0, metavar='FRACTION',
                   help='with --bags: this fraction of the training duration from simulated '
                        'trials (default 0)')
    p.add_argument('--mass', type=float, metavar='KG',
                   help='with --bags: body mass of bags that do not give one [kg]')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    args = p.parse_args(argv)
    if not 0.0 <= args.sim_mix < 1.0:
        p.error('--sim-mix must be in [0, 1)')
    if args.sim_mix and not args.bags:
        p.error('--sim-mix mixes simulated trials into --bags: give --bags')
    args.init_model = None
    if args.init:
        from ankle_estimator.core.lstm.io import ModelError, load_model
        try:
            args.init_model = load_model(args.init)
        except (ModelError, OSError) as err:
            p.error(f'--init: {err}')
        if args.case not in (None, args.init_model.case):
            p.error(f'--init: the model is for input case {args.init_model.case}, not {args.case}')
        args.case = args.init_model.case
    args.case = args.case or 'IV'
    if args.quick:
        args.minutes = min(args.minutes, 1.0)
        args.test_subjects = min(args.test_subjects, 1)
        args.calibration_subjects = min(args.calibration_subjects, 1)
    for name in ('epochs', 'minutes', 'subjects', 'rate', 'threads'):
        if not getattr(args, name) > 0:
            p.error(f'--{name} must be > 0')
    if min(args.folds, args.test_subjects, args.calibration_subjects) < 0:
        p.error('--folds, --test-subjects and --calibration-subjects must be >= 0')
    return args


def _print_usage(args) -> None:
    """How to use what was written."""
    if args.validation != 'subject':
        return
    case = args.case if args.case != 'all' else 'IV'
    model = Path(args.out) / f'lstm_case{case}.safetensors'
    print(f'ankle_train: use the model with: ankle_replay IN OUT --input-case {case} --model '
          f'{model}; ankle_eval BAGS --cases {case} --model {model}; hybrid_node --ros-args '
          f'-p input_case:={case} -p model_path:={model}')


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)

    def log(msg):
        from tqdm import tqdm
        tqdm.write(msg, file=sys.stdout)
        sys.stdout.flush()
    try:
        out = Path(args.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OSError(f'cannot create output directory {out}: {e.strerror}') from None
        if not os.access(out, os.W_OK):
            raise OSError(f'output directory {out} is not writable')
        if args.bags:
            data = load_bags(args, log)
            sim = simulated_mix(sum(t.n / t.rate_hz for t in data.trials), args, log)
            for case in (CASES if args.case == 'all' else (args.case,)):
                run_bags(data, sim, case, args, log)
            _print_usage(args)
            return 0
        trials = simulate_default(args, log)
        calibration = new_subject_trials(args.calibration_subjects, 2, args.rate, args.cohort)
        test = new_subject_trials(args.test_subjects, 1, args.rate, args.cohort) \
            if args.validation == 'subject' else []
        for case in (CASES if args.case == 'all' else (args.case,)):
            t0 = time.monotonic()
            if args.validation == 'loso':
                run_loso(trials, case, args, log, calibration)
            else:
                run_subject(trials, case, args, log, calibration, test)
            log(f'case {case}: done in {time.monotonic() - t0:.0f} s')
        _print_usage(args)
    except (OSError, ValueError) as e:
        print(f'ankle_train: error: {e}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('ankle_train: interrupted, nothing written for the current model', file=sys.stderr)
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())

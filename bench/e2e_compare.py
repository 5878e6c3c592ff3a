"""Two-stage vs end-to-end hybrid LSTM-UKF (and the LSTM and UKF alone) on unseen subjects.

Subjects of ``make_cohort(seed=1000)`` (never in training), walking 1-6 km/h, 40 s at 200 Hz,
force-sensor dropouts at 10-13 s and 25-28 s; the body mass is estimated online (cross-subject,
no calibration). Metrics after a 3 s warm-up: offset-free and raw ankle-angle NRMSE, F_z NRMSE
with the sensor working and inside the dropouts, 95 % coverage. Writes the sections
``## Results`` (the end-to-end training summary from the model's sidecar, the table) and
``## Verdict`` of docs/end_to_end.md, keeping its other sections (the method text is written
only into a new file).

    .venv/bin/python bench/e2e_compare.py --base BASE.safetensors --e2e E2E.safetensors
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from report import write_section

from ankle_estimator.core import metrics as M
from ankle_estimator.core.filters.estimators import make_estimator, measurements_from_trial
from ankle_estimator.core.hybrid import HybridConfig, HybridEstimator
from ankle_estimator.core.lstm.infer import LSTMEstimator
from ankle_estimator.core.lstm.io import load_model
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

SPEEDS_KMH = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
DROPOUTS = [(10.0, 13.0), (25.0, 28.0)]
COLUMNS = ('theta_off', 'theta_raw', 'grf_ok', 'grf_drop', 'cover_theta', 'cover_grf')
DEFAULT = 'hybrid (default: two-stage angle, end-to-end F_z)'


def score(est, trial) -> list:
    """The COLUMNS of ``est`` run over ``trial`` (percent NRMSE, coverage fractions)."""
    est.reset()
    out = [est.step(m) for m in measurements_from_trial(trial)]
    th = np.array([e.theta for e in out])
    f = np.array([e.grf_z for e in out])
    sd = np.sqrt(np.array([np.diag(e.covariance) for e in out]))
    warm, drop = trial.t > 3.0, ~np.asarray(trial.grf_published, bool)
    return [M.offset_free_nrmse_pct(trial.theta, th, warm), M.nrmse_pct(trial.theta, th, warm),
            M.nrmse_pct(trial.grf_z_true, f, warm & ~drop), M.nrmse_pct(trial.grf_z_true, f, warm & drop),
            M.coverage_95(trial.theta, th, sd[:, 0], warm), M.coverage_95(trial.grf_z_true, f, sd[:, 2], warm)]


def run(base: str, e2e: str, subjects: int, duration_s: float) -> dict:
    """{estimator: {speed: mean COLUMNS over subjects}}."""
    hybrid_cfg = load_model(e2e).meta['end_to_end']['hybrid_config']
    makers = {
        'ukf': lambda: make_estimator('ukf'),
        'lstm': lambda: LSTMEstimator(base, 'IV'),
        'hybrid (two-stage)': lambda: HybridEstimator(base, 'IV'),
        'hybrid (end-to-end)': lambda: HybridEstimator(e2e, 'IV', config=HybridConfig(**hybrid_cfg)),
        DEFAULT: lambda: HybridEstimator(base, 'IV', grf_model=e2e),
    }
    rows = {name: {v: [] for v in SPEEDS_KMH} for name in makers}
    for s in range(subjects):
        subject = get_subject(s, seed=1000)
        for v in SPEEDS_KMH:
            trial = simulate_trial(subject, 'walk', v, duration_s, 200.0, seed=7 + s,
                                   faults=Faults(dropout_windows=DROPOUTS))
            for name, make in makers.items():
                rows[name][v].append(score(make(), trial))
    return {name: {v: np.mean(r, axis=0).tolist() for v, r in by.items()} for name, by in rows.items()}


def table(results: dict) -> str:
    lines = ['| estimator | km/h | θ offset-free % | θ raw % | F_z sensor ok % | F_z in dropout % | cover θ | cover F_z |',
             '|---|---|---|---|---|---|---|---|']
    for name, by in results.items():
        for v, a in by.items():
            lines.append(f'| {name} | {v:.0f} | {a[0]:.2f} | {a[1]:.2f} | {a[2]:.2f} | {a[3]:.2f} | '
                         f'{a[4]:.2f} | {a[5]:.2f} |')
        mean = np.mean(list(by.values()), axis=0)
        lines.append(f'| **{name}** | **mean** | **{mean[0]:.2f}** | **{mean[1]:.2f}** | **{mean[2]:.2f}** | '
                     f'**{mean[3]:.2f}** | **{mean[4]:.2f}** | **{mean[5]:.2f}** |')
    return '\n'.join(lines)


METHOD = """# End-to-end training of the hybrid LSTM-UKF

The paper writes its loss on the filtered state, `L = MSE(x_hat_t, x_true) + lambda KL(N_t || N_prior)`.
The default hybrid (`ankle_estimator/core/hybrid.py`) is *two-stage*: the LSTM is trained alone
(`ankle_train`), then its outputs are fused by the UKF as pseudo-measurements (angle always, F_z
while the force sensor is missing, R_t from the predicted variances). The *end-to-end* variant
fine-tunes that trained LSTM through the filter, so that its outputs and variances are the ones
that are best after fusion:

* `ankle_estimator/training/diff_ukf.py`: the hybrid's UKF in torch, batched over sequences and unrolled
  over time: the same exact affine prediction, the same joint linear update (gyro, force sensor,
  accelerometer load, LSTM angle and F_z) with per-measurement NIS gating, the sigma-point update
  of the GRF moment with a guarded Cholesky, the physical bounds. On the same inputs it equals
  `HybridEstimator`'s numpy filter (`test/test_diff_ukf.py`: states to 1e-6 of their range, in
  practice ~1e-12). Not replicated: the online body-mass estimate (the mass is given in training),
  re-initialization on stamp gaps, the end-of-step SPD repair (never triggered on these data).
* `ankle_estimator/training/train_e2e.py` (`python -m ankle_estimator.training.train_e2e`): features -> LSTM ->
  pseudo-measurements -> DiffUKF -> loss on the filtered [theta, theta_dot, F_z] in normalized
  units: MSE weighted 3x inside force dropouts, plus lambda = 1e-3 times KL(N(x_hat_t, diag P_t) ||
  N(0, 1)) (the prior is the training population's distribution of each signal). Data: the
  paper's 13 subjects of the training cohort (make_cohort(13, seed=0)), walks 1-6 km/h and a run, 100 Hz, 7 s windows (3 s
  warm-up without gradient through the filter, 4 s in the loss), one random 1-3 s force dropout
  per window; 3 whole subjects held out for validation and early stopping (patience 10
  validations); Adam, gradient norm clipped to 1, wall-clock budget. The LSTM runs in eval mode.
  The result is an ordinary LSTM model file whose sidecar has an `end_to_end` section; the
  hybrid loads it unchanged.

Evaluation (`bench/e2e_compare.py`): both hybrids run through the same numpy `HybridEstimator`
(the only difference is the LSTM's weights) on subjects of make_cohort(seed=1000), never seen in
training, walking 1-6 km/h, 40 s at 200 Hz, force dropouts at 10-13 s and 25-28 s, body mass
estimated online. NRMSE in % of the signal's range after a 3 s warm-up.
"""


def verdict(results: dict) -> str:
    """Which hybrid wins, from the means over speeds of the offset-free and raw angle and F_z in
    dropouts (a change within 2 % counts as a tie)."""
    two = np.mean(list(results['hybrid (two-stage)'].values()), axis=0)
    e2e = np.mean(list(results['hybrid (end-to-end)'].values()), axis=0)
    parts = []
    for j, label in ((0, 'ankle angle (offset-free)'), (1, 'ankle angle (raw)'), (3, 'F_z in dropouts'),
                     (2, 'F_z with the sensor')):
        change = 100.0 * (e2e[j] - two[j]) / two[j]
        parts.append(f'{label}: two-stage {two[j]:.2f} %, end-to-end {e2e[j]:.2f} % ({change:+.1f} %)')
    better = sum(e2e[j] < two[j] * 0.98 for j in (0, 1, 3))
    worse = sum(e2e[j] > two[j] * 1.02 for j in (0, 1, 3))
    if better and not worse:
        word = 'The end-to-end variant scores better on unseen subjects.'
    elif worse and not better:
        word = 'The end-to-end variant scores worse on unseen subjects; the two-stage hybrid stays the default.'
    else:
        word = ('Neither variant is better on every signal (offset-free and raw angle, F_z in dropouts) by '
                'more than 2 %: a tie or a trade-off. The default hybrid (row "' + DEFAULT + '") takes '
                'its angle from the two-stage LSTM and its F_z in dropouts from the end-to-end one.')
    return '\n'.join(['- ' + p for p in parts]) + '\n\n' + word


def training_summary(e2e_path: str) -> str:
    s = load_model(e2e_path).meta['end_to_end']
    return (f"Fine-tuning run: {s['data']['train_windows']} training / {s['data']['val_windows']} validation "
            f"windows, {s['optimizer']}, {s['batches_run']} batches in {s['wall_time_s']:.0f} s "
            f"(stopped by {s['stopped_by']}); validation loss {s['start_val']['loss']:.5f} at the start "
            f"(the two-stage LSTM), best {s['best_val']['loss']:.5f} (MSE {s['start_val']['mse']:.5f} -> "
            f"{s['best_val']['mse']:.5f}).")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--base', required=True, help='two-stage LSTM model (.safetensors)')
    p.add_argument('--e2e', required=True, help='end-to-end fine-tuned model (.safetensors)')
    p.add_argument('--subjects', type=int, default=3)
    p.add_argument('--duration', type=float, default=40.0)
    p.add_argument('--json', default=None, help='also write the numbers here')
    p.add_argument('--doc', default=str(Path(__file__).resolve().parent.parent / 'docs' / 'end_to_end.md'),
                   help='markdown file to write')
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        results = run(args.base, args.e2e, args.subjects, args.duration)
    except (ValueError, OSError, KeyError) as e:
        print(f'e2e_compare: {e}', file=sys.stderr)
        return 1
    text = table(results)
    print(text)
    print(f'({time.perf_counter() - t0:.0f} s)')
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    doc = Path(args.doc)
    if not doc.exists():
        doc.write_text(METHOD)
    write_section(doc, f'## Results\n\n{training_summary(args.e2e)}\n\n'
                  f'Generated by `bench/e2e_compare.py --base {args.base} --e2e {args.e2e} '
                  f'--subjects {args.subjects}` (means over {args.subjects} unseen subjects per '
                  f'row).\n\n{text}')
    write_section(doc, f'## Verdict\n\n{verdict(results)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

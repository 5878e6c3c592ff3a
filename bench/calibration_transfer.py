"""Per-user calibration across speeds on the real development set (docs/real_data.md,
"Calibration across speeds"): for every person, calibrate on one trial and score the hybrid on
each of the person's OTHER trials (other speeds), never on the calibration walk itself.

Calibrations compared (each fitted on the calibration walk alone):

* ``uncalibrated`` -- the hybrid without a calibration;
* ``output offset`` -- the calibration before this bench (``calibration_from_bag(...,
  offset_on_lstm=False)``): one constant angle offset, the mean of (reference - the hybrid's
  output), the body mass, the variance scales;
* ``offset`` -- the shipped calibration (``calibration_from_bag``, as ``ankle_calibrate``): the
  same with the offset measured where it is applied, the mean of (reference - the LSTM's
  angle) after the LSTM's first ``LSTM_SETTLE_S``;
* candidates: the shipped LSTM of the case with its angle output changed, written as a model
  file, and the shipped calibration fitted on top of it (so the offset is refitted with it):

  - ``offset (model file)`` -- the control: the shipped weights unchanged, as ``offset``. A hybrid given a
    model file takes that model for both pseudo-measurements (F_z too, not the shipped F_z
    model), so the candidates compare with this line, not with ``offset``;
  - ``scale`` -- the LSTM's angle times a (about the walk's mean: theta' = a theta + (1-a)
    mean), a the least-squares slope of the reference on the LSTM's angle over the walk;
  - ``head refit`` -- the angle row of the LSTM's linear head on the last layer's hidden state
    (from the shipped model on the walk) refitted by ridge regression toward the shipped row
    (bias free, the ridge weight chosen by 5-fold blocked cross-validation on the walk).

Protocol: bench/real_data.py's (``PROTOCOL``: the force sensor removed for the second half of
each scored bag, the simulator's sensor noise; ``ankle_eval``'s scoring of every trial, the
first 0.3 s of a short bag not scored), input case the richest the bag's topics allow. The
calibration walk is the bag as imported (no added noise, no dropout), as ``ankle_eval
--calibration-dir`` does. Normalized RMSE in % of the trial's true range: the raw angle (the
calibration's point), the offset-free angle and F_z inside the dropout; mean over (calibration
trial, scored trial) pairs, per dataset. A walk too short to calibrate (fewer than 200 reference
samples) calibrates nothing and is listed.

    .venv/bin/python bench/calibration_transfer.py [--real ../shared/real-gait]
        [--work out/calibration_transfer] [--write-doc docs/real_data.md]
"""
import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_data import PROTOCOL, ROOT, import_bags, sidecar  # noqa: E402

from ankle_estimator.core.calibration import LSTM_SETTLE_S  # noqa: E402
from ankle_estimator.evaluation.real_headline import write_block  # noqa: E402

CANDIDATES = ('offset (model file)', 'scale', 'head refit')
LABELS = ('uncalibrated', 'output offset', 'offset', *CANDIDATES)
CONTROL = 'offset (model file)'      # what the candidates compare with
METRICS = (('ankle_nrmse', 'θ raw'), ('ankle_nrmse_offset_free', 'θ offset-free'),
           ('grf_nrmse_dropout', 'F_z in dropout'))
RIDGE_GRID = np.logspace(-4, 2, 13)   # ridge weights tried, times the mean diagonal of H'H
CV_FOLDS = 5
BEGIN, END = '<!-- calibration_transfer.py: begin -->', '<!-- calibration_transfer.py: end -->'
MIN_SAMPLES = 200                     # reference samples a fit needs (as the calibration)


def people(bags: list) -> dict:
    """(dataset, subject) -> that person's bags, for people with two trials or more."""
    out = {}
    for b in bags:
        info = sidecar(b)
        out.setdefault((info['dataset'], info['subject']), []).append(b)
    return {k: sorted(v) for k, v in sorted(out.items()) if len(v) > 1}


def _ridge(X: np.ndarray, y: np.ndarray, prior: np.ndarray, lam: float) -> np.ndarray:
    """argmin |y - X b|^2 + lam |b - prior|^2, the last column (the bias) not penalised."""
    penalty = np.full(X.shape[1], lam)
    penalty[-1] = 0.0
    return prior + np.linalg.solve(X.T @ X + np.diag(penalty), X.T @ (y - X @ prior))


def _cv_ridge(X: np.ndarray, y: np.ndarray, prior: np.ndarray) -> float:
    """The ridge weight of RIDGE_GRID (times the mean diagonal of X'X) with the least squared
    error over CV_FOLDS consecutive blocks of the walk."""
    scale = float(np.mean(np.sum(X[:, :-1] ** 2, axis=0)))
    folds = np.array_split(np.arange(len(y)), CV_FOLDS)

    def error(lam):
        total = 0.0
        for f in folds:
            train = np.setdiff1d(np.arange(len(y)), f)
            total += float(np.sum((y[f] - X[f] @ _ridge(X[train], y[train], prior, lam)) ** 2))
        return total
    return min(RIDGE_GRID * scale, key=error)


def lstm_on_walk(walk: Path, case: str):
    """The shipped LSTM of ``case`` on the calibration walk: (the LSTM, its angles [rad], its
    last layer's hidden states with a 1 appended, the reference angles [rad]), per sample after
    LSTM_SETTLE_S where the reference is known."""
    from ankle_estimator.core.lstm.infer import LSTMEstimator
    from ankle_estimator.replay.pipeline import calibration_walk, node_config
    _, measurements, truth, _ = calibration_walk(walk, node_config('hybrid', case))
    lstm = LSTMEstimator(case=case)
    hidden, theta = [], []
    for m in measurements:
        theta.append(lstm.step(m).theta)
        hidden.append(np.r_[lstm.predictor.net.h[-1], 1.0])
    stamps = np.array([m.stamp for m in measurements])
    ok = np.isfinite(truth) & np.isfinite(theta) & (stamps >= stamps[0] + LSTM_SETTLE_S)  # as the offset
    return lstm, np.array(theta)[ok], np.array(hidden)[ok], truth[ok]


def angle_model(walk: Path, case: str, kind: str, work: Path, log):
    """The shipped model of ``case`` with its angle head row for ``kind`` (the module
    docstring) fitted on ``walk``, saved in ``work``; its path (None: too little reference)."""
    from safetensors.numpy import save_file
    from ankle_estimator.core.lstm.io import default_model_path, sidecar_path, weights_path
    lstm, x, X, y = lstm_on_walk(walk, case)
    if len(y) < MIN_SAMPLES:
        log(f'  {walk.name}: {kind}: too little reference ({len(y)} samples)')
        return None
    net, mu, sd = lstm.predictor.net, lstm.predictor._mu[0], lstm.predictor._sd[0]
    prior = net.head_W[0] * sd
    prior[-1] += mu                              # the shipped angle row in rad
    if kind == 'scale':
        dx = x - x.mean()
        a = float(np.dot(dx, y - y.mean()) / np.dot(dx, dx))
        row = a * prior
        row[-1] += (1 - a) * x.mean()
        note = f'scale {a:.3f}'
    elif kind == 'head refit':
        lam = _cv_ridge(X, y, prior)
        row = _ridge(X, y, prior, lam)
        note = (f'ridge weight {lam:.3g}, row moved by '
                f'{np.linalg.norm(row[:-1] - prior[:-1]) / np.linalg.norm(prior[:-1]):.2f} of its norm')
    else:
        row, note = prior, 'shipped weights'
    weights = {k: np.array(v) for k, v in lstm.model.weights.items()}
    weights['head.weight'][0] = row[:-1] / sd
    weights['head.bias'][0] = (row[-1] - mu) / sd
    out = work / f'{walk.name}.{kind.replace(" ", "_").replace("(", "").replace(")", "")}.safetensors'
    save_file(weights, str(weights_path(out)))
    sidecar_path(out).write_text(sidecar_path(default_model_path(case)).read_text())
    log(f'  {walk.name} {kind}: {note}')
    return out


def transfer(walk: Path, others: list, work: Path, log, offsets: list) -> list:
    """Score rows of every calibration fitted on ``walk``, on the bags ``others``; appends
    (dataset, subject, speed [km/h], output offset, offset [deg]) of the walk to ``offsets``."""
    from ankle_estimator.evaluation import evaluate as ev
    from ankle_estimator.io.bags import read_sensor_bag
    from ankle_estimator.replay.pipeline import ReplayError, calibration_from_bag, node_config
    case = ev.auto_case(read_sensor_bag(walk, truth=False).topics)
    jobs, fitted = [], {}         # jobs: (runs, model path or None)
    for label, kind in (('output offset', None), ('offset', None), *((k, k) for k in CANDIDATES)):
        model = angle_model(walk, case, kind, work, log) if kind else None
        if kind and model is None:
            continue
        try:
            cal = calibration_from_bag(walk, node_config('hybrid', case, model and str(model)),
                                       offset_on_lstm=label != 'output offset')
        except ReplayError as err:
            log(f'  {walk.name}: {label}: no calibration ({err})')
            continue
        fitted[label] = np.degrees(cal.theta_offset_rad)
        path = cal.save(work / f'{walk.name}.{len(jobs)}.calibration.json')
        log(f'  {walk.name} {label}: {cal.summary().split(";")[0]}')
        jobs.append(([(label, 'hybrid', case, str(path))], model and str(model)))
    if not jobs:
        return []
    jobs[0][0].insert(0, ('uncalibrated', 'hybrid', case, None))
    if 'offset' in fitted:
        info = sidecar(walk)
        offsets.append((info['dataset'], info['subject'], info['speed_kmh'],
                        fitted['output offset'], fitted['offset']))
    protocol = ev.parse_args([*PROTOCOL, 'x'])
    rows = []
    for bag in others:
        for runs, model in jobs:
            result = ev.score_bag(ev.Job(str(bag), runs, main_case=case, model=model,
                                         grf_dropout=protocol.grf_dropout,
                                         sensor_noise=protocol.sensor_noise))
            for w in result.warnings:
                log(f'  {bag.name}: {w}')
            rows += [dict(r, calibration_walk=walk.name) for r in result.scores]
    return rows


def _pair(r: dict) -> tuple:
    return r['calibration_walk'], r['bag'], r['trial']


def table(rows: list) -> str:
    """Markdown: (dataset, calibration) x metric, mean over the pairs every calibration scored."""
    lines = ['| data (pairs) | calibration | ' + ' | '.join(m for _, m in METRICS) + ' |',
             '|' + '---|' * (2 + len(METRICS))]
    for d in sorted({r['dataset'] for r in rows}):
        mine = [r for r in rows if r['dataset'] == d]
        pairs = set.intersection(*({_pair(r) for r in mine if r['estimator'] == lab} for lab in LABELS))
        for lab in LABELS:
            scored = [r for r in mine if r['estimator'] == lab and _pair(r) in pairs]
            cells = []
            for metric, _ in METRICS:
                v = [float(r[metric]) for r in scored if np.isfinite(float(r[metric]))]
                cells.append(f'{np.mean(v):.2f}' if v else '–')
            lines.append(f'| {d} ({len(pairs)}) | {lab} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def wins(rows: list) -> str:
    """Per dataset: on how many pairs each calibration's raw angle is below the one it is
    compared with."""
    raw = {(r['dataset'], *_pair(r), r['estimator']): float(r['ankle_nrmse']) for r in rows}
    out = []
    for d in sorted({r['dataset'] for r in rows}):
        for lab, base in (('output offset', 'uncalibrated'), ('offset', 'output offset'),
                          *((c, CONTROL) for c in CANDIDATES[1:])):
            keys = [k[:-1] for k in raw if k[0] == d and k[-1] == base and (*k[:-1], lab) in raw]
            better = sum(raw[(*k, lab)] < raw[(*k, base)] for k in keys)
            out.append(f'{d}: {lab} below {base} on {better} of {len(keys)} pairs')
    return '; '.join(out) + '.\n'


def speed_slope(offsets: list) -> str:
    """Is the output offset a function of speed? Per dataset, the RMS over pairs of one
    person's walks of the offset error (the offset of the scored walk minus the calibration
    walk's) as it is, and with a speed term: the calibration walk's offset plus the slope
    [deg per km/h] of the offset on the true speed fitted on the other people (within-person
    deviations), times the speed difference. Also the largest gap between the output offset
    and the offset (on the LSTM) of a walk."""
    out = []
    for d in sorted({o[0] for o in offsets}):
        mine = [o for o in offsets if o[0] == d]
        plain, sloped = [], []
        for s in sorted({o[1] for o in mine}):
            dv, do = [], []
            for t in {o[1] for o in mine} - {s}:
                v, off = (np.array([o[k] for o in mine if o[1] == t]) for k in (2, 3))
                if len(v) > 1:
                    dv += list(v - v.mean())
                    do += list(off - off.mean())
            slope = float(np.dot(dv, do) / np.dot(dv, dv)) if dv else 0.0
            walks = [o for o in mine if o[1] == s]
            for a in walks:
                for b in walks:
                    if a is not b:
                        plain.append(b[3] - a[3])
                        sloped.append(b[3] - a[3] - slope * (b[2] - a[2]))
        gap = max(abs(o[3] - o[4]) for o in mine)
        if plain:
            out.append(f'{d}: output offset error across speeds '
                       f'{np.sqrt(np.mean(np.square(plain))):.2f}°, '
                       f'{np.sqrt(np.mean(np.square(sloped))):.2f}° with the speed term; '
                       f'output offset and offset of a walk up to {gap:.1f}° apart')
    return '; '.join(out) + '.\n'


def per_person(rows: list) -> str:
    """Raw angle error per person and calibration (mean over that person's pairs)."""
    lines = ['| person | ' + ' | '.join(LABELS) + ' |', '|' + '---|' * (1 + len(LABELS))]
    for d, s in sorted({(r['dataset'], r['subject']) for r in rows}):
        cells = []
        for lab in LABELS:
            v = [float(r['ankle_nrmse']) for r in rows
                 if (r['dataset'], r['subject'], r['estimator']) == (d, s, lab)]
            cells.append(f'{np.mean(v):.2f}' if v else '–')
        lines.append(f'| {d}/{s} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--real', default=str(ROOT.parent / 'shared' / 'real-gait'))
    p.add_argument('--work', default=str(ROOT / 'out' / 'calibration_transfer'))
    p.add_argument('--write-doc', metavar='MD', help='replace the calibration block of this file')
    args = p.parse_args()
    from ankle_estimator.io.bags import find_bags
    start = time.monotonic()
    work = Path(args.work)
    bags_dir = import_bags(Path(args.real), work / 'bags')
    (work / 'calibrations').mkdir(parents=True, exist_ok=True)
    rows, offsets = [], []
    for (dataset, subject), mine in people(find_bags([bags_dir])).items():
        print(f'{dataset}/{subject}: {len(mine)} trials', flush=True)
        for walk in mine:
            rows += transfer(walk, [b for b in mine if b != walk], work / 'calibrations', print,
                             offsets)
    (work / 'rows.json').write_text(json.dumps(rows, indent=1))
    text = '\n'.join([
        f'Measured by `python bench/calibration_transfer.py {shlex.join(sys.argv[1:])}` '
        f'({time.monotonic() - start:.0f} s): '
        "calibrated on one trial of a person, scored on each of that person's other trials.", '',
        table(rows), wins(rows), speed_slope(offsets), 'Raw angle error per person (mean over its pairs):', '',
        per_person(rows)])
    print(text)
    if args.write_doc:
        write_block(Path(args.write_doc), text, BEGIN, END)


if __name__ == '__main__':
    main()

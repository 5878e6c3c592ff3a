"""The estimators on the real development set (docs/real_data.md, "Results"), in one run:

(a) the shipped simulator-trained models, untouched: ``ankle_eval`` on every imported bag;
(b) the LSTM fine-tuned on the development set, leave one subject out: per held-out subject a
    model fine-tuned from the shipped one on the other subjects' bags (plus simulated trials,
    ``--sim-mix``), then ``ankle_eval`` of that subject's bags with it.

Protocol (both): every bag replayed as ``ankle_replay`` does; the force sensor removed for the
second half of each bag (``--grf-dropout 0.5:1``), so "F_z in dropout" is the second half and "F_z
with the sensor" the first; the simulator's sensor noise on the sensor topics (``--sensor-noise
1``: the imported IMU of Schreiber and Hamner is an exact derivative of the reference); the first 0.3 s (bags < 10 s) not scored; input case per dataset: the
richest the bag's topics allow (Schreiber IV with EMG, Hamner and Kuopio III). Normalized RMSE in %
of the trial's true range, mean over trials; walking (Schreiber, Kuopio) and running (Hamner)
apart. Kuopio is one stride: a check of real IMU signals, not a benchmark.

    .venv/bin/python bench/real_data.py [--real ../shared/real-gait] [--work out/real_data]
        [--sim-mix 0.5] [--minutes 10] [--models DIR] [--write-doc docs/real_data.md] [--shipped-only]

``--write-doc MD`` replaces the results block of MD (docs/real_data.md) and, for the shipped
models, writes table (a)'s means to ``results/real_data.csv`` beside MD and into the real-data
block of ``results.md`` there (``ankle_estimator.evaluation.real_headline``), the figures beside
the simulated headline.

``--models DIR``: candidate models ``DIR/lstm_case<C>.safetensors`` instead of the shipped ones,
in (a) and as the start of (b); the hybrid then takes its F_z from the same model (no
end-to-end model), as ``ankle_eval --model`` does.
"""
import argparse
import csv
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from ankle_estimator.evaluation import real_headline

ROOT = Path(__file__).resolve().parents[1]
METRICS = (('ankle_nrmse_offset_free', 'θ offset-free'), ('ankle_nrmse', 'θ raw'),
           ('grf_nrmse_sensor', 'F_z, sensor on'), ('grf_nrmse_dropout', 'F_z in dropout'))
ESTIMATORS = ('ukf', 'lstm', 'hybrid')
LABELS = {'ukf': 'UKF', 'lstm': 'LSTM', 'hybrid': 'hybrid'}
BEGIN, END = '<!-- real_data.py: begin -->', '<!-- real_data.py: end -->'
#: ankle_eval's options of the protocol (the module docstring): the second half of each bag
#: without the force sensor, the simulator's sensor noise on the sensor topics.
PROTOCOL = ['--grf-dropout', '0.5:1', '--sensor-noise', '1']


def import_bags(real: Path, out: Path) -> Path:
    from ankle_estimator.labdata.cli import main as ankle_import
    if not out.exists():
        if ankle_import([str(real), '--out', str(out)]) != 0:
            sys.exit('bench/real_data.py: the import failed')
    return out


def evaluate(bags: list, out: Path, estimators, cases, model=None) -> list:
    """Per-trial score rows of ``ankle_eval`` on ``bags``."""
    from ankle_estimator.evaluation import evaluate as ev
    argv = [str(b) for b in bags] + ['--estimators', *estimators, '--cases', *cases,
                                     *PROTOCOL, '--out', str(out), '--no-progress']
    if model:
        argv += ['--model', str(model)]
    ev.evaluate(ev.parse_args(argv), 'ankle_eval ' + shlex.join(argv))
    with open(out / 'results' / 'per_trial.csv') as f:
        return list(csv.DictReader(f))


def sidecar(bag: Path) -> dict:
    return json.loads(bag.with_name(bag.name + '.json').read_text())


def evaluate_models(bags: list, out: Path, models: Path) -> list:
    """(a) with the models of ``models``: each bag in its auto case, with that case's model."""
    from ankle_estimator.evaluation.evaluate import auto_case
    from ankle_estimator.io.bags import read_sensor_bag
    by_case = {}
    for b in bags:
        by_case.setdefault(auto_case(read_sensor_bag(b, truth=False).topics), []).append(b)
    rows = []
    for case, mine in sorted(by_case.items()):
        rows += evaluate(mine, out / case, ESTIMATORS, [case], models / f'lstm_case{case}.safetensors')
    return rows


def loso(bags_dir: Path, work: Path, sim_mix: float, minutes: float,
         models: Path = ROOT / 'ankle_estimator/models') -> list:
    """(b): per subject, the LSTM fine-tuned without it; its bags evaluated with that model."""
    from ankle_estimator.evaluation.evaluate import auto_case
    from ankle_estimator.io.bags import find_bags, read_sensor_bag
    from ankle_estimator.training import train
    bags = find_bags([bags_dir])
    subject_of = {b: f'{sidecar(b)["dataset"]}/{sidecar(b)["subject"]}' for b in bags}
    case_of = {b: auto_case(read_sensor_bag(b, truth=False).topics) for b in bags}
    rows = []
    for case in sorted(set(case_of.values())):
        held = sorted({subject_of[b] for b in bags if case_of[b] == case})
        args = train.parse_args(['--bags', str(bags_dir), '--init',
                                 str(models / f'lstm_case{case}.safetensors'),
                                 '--validation', 'loso', '--sim-mix', str(sim_mix), '--minutes',
                                 str(minutes), '--out', str(work / 'models'), '--no-progress'])
        data = train.load_bags(args, print)
        sim = train.simulated_mix(sum(t.n / t.rate_hz for t in data.trials), args, print)
        folds = train.run_bags(data, sim, case, args, print, held_out=held)
        for subject, fold in folds.items():
            mine = [b for b in bags if subject_of[b] == subject and case_of[b] == case]
            name = subject.replace('/', '_')
            rows += evaluate(mine, work / 'eval_loso' / name, ('lstm', 'hybrid'), [case],
                             fold['model'])
    return rows


def summary(rows: list) -> list:
    """Per (dataset, task, estimator): the trial count and every metric's mean over the trials
    (None where no trial has it); walking first, Kuopio after the other walks."""
    groups = sorted({(r['dataset'], r['task']) for r in rows},
                    key=lambda g: (g[1] != 'walk', g[0] == 'kuopio', g[0]))
    out = []
    for d, task in groups:
        for est in ESTIMATORS:
            mine = [r for r in rows if r['estimator'] == est and r['dataset'] == d and r['task'] == task]
            if not mine:
                continue
            means = {}
            for metric, _ in METRICS:
                v = [float(r[metric]) for r in mine if r[metric] not in ('', 'nan')]
                means[metric] = float(np.mean(v)) if v else None
            out.append({'dataset': d, 'task': task, 'trials': len(mine), 'estimator': est} | means)
    return out


def table(rows: list, title: str) -> str:
    """Markdown: (dataset, estimator) x metric, mean over trials (trial count in brackets)."""
    head = ['data', 'estimator'] + [label for _, label in METRICS]
    lines = [f'**{title}**', '', '| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for s in summary(rows):
        cells = ['–' if s[metric] is None else f'{s[metric]:.2f}' for metric, _ in METRICS]
        lines.append(f'| {s["dataset"]} ({s["task"]}, {s["trials"]}) | {LABELS[s["estimator"]]} | '
                     + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def per_trial_check(rows: list) -> str:
    """How often the hybrid's angle is at most the UKF's, per trial."""
    by = {}
    for r in rows:
        by.setdefault((r['bag'], r['trial']), {})[r['estimator']] = float(r['ankle_nrmse_offset_free'])
    pairs = [(v['hybrid'], v['ukf']) for v in by.values() if 'hybrid' in v and 'ukf' in v]
    worse = sum(h > u for h, u in pairs)
    return f'hybrid θ offset-free ≤ UKF on {len(pairs) - worse} of {len(pairs)} trials'


def per_trial_table(rows: list) -> str:
    """Markdown: per trial, θ offset-free and F_z in dropout of every estimator."""
    by = {}
    for r in rows:
        by.setdefault(r['bag'], {})[r['estimator']] = r
    lines = ['| trial | θ offset-free: ' + ' / '.join(ESTIMATORS) + ' | F_z in dropout: '
             + ' / '.join(ESTIMATORS) + ' |', '|---|---|---|']
    for bag, v in sorted(by.items()):
        cells = [' / '.join(f'{float(v[e][m]):.2f}' if e in v and v[e][m] not in ('', 'nan') else '–'
                            for e in ESTIMATORS)
                 for m in ('ankle_nrmse_offset_free', 'grf_nrmse_dropout')]
        lines.append(f'| {Path(bag).name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--real', default=str(ROOT.parent / 'shared' / 'real-gait'))
    p.add_argument('--work', default=str(ROOT / 'out' / 'real_data'))
    p.add_argument('--sim-mix', type=float, default=0.5)
    p.add_argument('--minutes', type=float, default=10.0,
                   help='fine-tuning limit per fold [min]: a cap, early stopping on the '
                        'validation subject ends a fold first (a time limit that binds would '
                        'make (b) depend on the machine\'s load)')
    p.add_argument('--models', metavar='DIR',
                   help='candidate models DIR/lstm_case<C>.safetensors instead of the shipped ones')
    p.add_argument('--write-doc', metavar='MD',
                   help='replace the results block of this file; beside it, write table (a) to '
                        'results/real_data.csv and into results.md\'s real-data block')
    p.add_argument('--shipped-only', action='store_true',
                   help='(a) only, with the per-trial angles and F_z (~1 min; no fine-tuning)')
    args = p.parse_args()
    work = Path(args.work)
    start = time.monotonic()
    bags_dir = import_bags(Path(args.real), work / 'bags')
    from ankle_estimator.io.bags import find_bags
    if args.models:
        models = Path(args.models)
        shipped = evaluate_models(find_bags([bags_dir]), work / 'eval_models', models)
    else:
        models = ROOT / 'ankle_estimator/models'
        shipped = evaluate(find_bags([bags_dir]), work / 'eval_shipped', ESTIMATORS, ['auto'])
    if args.shipped_only:
        print(table(shipped, '(a) ' + (f'models of {models}' if args.models else 'shipped simulator-trained models, untouched')))
        print(per_trial_check(shipped) + '.\n')
        print(per_trial_table(shipped))
        return
    ukf = [r for r in shipped if r['estimator'] == 'ukf']
    tuned = ukf + loso(bags_dir, work, args.sim_mix, args.minutes, models)
    text = '\n'.join([
        f'Measured by `{"python bench/real_data.py " + shlex.join(sys.argv[1:])}` '
        f'({time.monotonic() - start:.0f} s).', '',
        table(shipped, f'(a) {"the models of " + args.models if args.models else "shipped"} '
                       'simulator-trained models, untouched'),
        per_trial_check(shipped) + '.', '',
        table(tuned, f'(b) LSTM fine-tuned on the development set, leave one subject out '
                     f'(sim mix {args.sim_mix:g}; the UKF has nothing to train: as in (a))'),
        per_trial_check(tuned) + '.', ''])
    print(text)
    if args.write_doc:
        doc = Path(args.write_doc)
        real_headline.write_block(doc, text, BEGIN, END)
        if not args.models:             # the shipped models' figures: beside results.md's headline
            real_headline.write_csv(summary(shipped), doc.parent / 'results' / real_headline.CSV_NAME)
            if (doc.parent / 'results.md').is_file():
                real_headline.refresh(doc.parent / 'results.md')


if __name__ == '__main__':
    main()

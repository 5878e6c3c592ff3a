"""The real-data figures that stand beside results.md's simulated headline.

``bench/real_data.py --write-doc`` scores the shipped models on the imported real development set
(docs/real_data.md, table (a)) and keeps the means per dataset in ``results/real_data.csv`` beside
results.md. This module renders them as results.md's block "Beside it, on real recordings",
which both ``ankle_eval --out`` (when it writes results.md next to such a CSV) and
bench/real_data.py (when the figures change) put between the block's markers. Normalized RMSE in %
of the trial's true range, the mean over a dataset's trials.
"""
import csv
from pathlib import Path

CSV_NAME = 'real_data.csv'
BEGIN, END = '<!-- real data: begin -->', '<!-- real data: end -->'
#: (column of the CSV, row label): the metrics of the headline, in its order.
METRICS = (('grf_nrmse_sensor', 'F_z, force sensor working'),
           ('grf_nrmse_dropout', 'F_z, inside dropouts'),
           ('ankle_nrmse_offset_free', 'ankle angle, offset-free'),
           ('ankle_nrmse', 'ankle angle'))
ESTIMATORS = (('hybrid', 'hybrid, new user'), ('ukf', 'UKF'), ('lstm', 'LSTM'))
FIELDS = ('dataset', 'task', 'trials', 'estimator') + tuple(m for m, _ in METRICS)


def write_csv(rows: list, path: Path) -> Path:
    """Write ``rows`` (dicts with FIELDS; a metric None where not measured) to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ('' if r[k] is None else r[k]) for k in FIELDS})
    return path


def block(csv_path: Path) -> str:
    """The block (markers included) from the CSV at ``csv_path``; '' when there is none."""
    inner = _figures(csv_path)
    return f'{BEGIN}\n{inner}{END}\n' if inner else ''


def _figures(csv_path: Path) -> str:
    """What stands between the block's markers: heading, protocol, table; '' without the CSV."""
    if not csv_path.is_file():
        return ''
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    groups = list(dict.fromkeys((r['dataset'], r['task'], r['trials']) for r in rows))
    cell = {(r['dataset'], r['task'], r['estimator'], m): r[m] for r in rows for m, _ in METRICS}
    lines = ['### Beside it, on real recordings: the same shipped models on the real '
             'development set', '',
             'docs/real_data.md, table (a) (`bench/real_data.py --write-doc docs/real_data.md`): '
             'people no model was trained or tuned on, recorded in gait labs (the force sensor '
             'removed for the second half of each trial, the simulator\'s sensor noise added; '
             'trials of 1-10 s), mean over trials.', '',
             '| data | ' + ' | '.join(label for _, label in ESTIMATORS) + ' |',
             '|---|' + '---|' * len(ESTIMATORS)]
    for dataset, task, trials in groups:
        for metric, label in METRICS:
            values = [cell.get((dataset, task, est, metric), '') for est, _ in ESTIMATORS]
            if not any(values):
                continue
            lines.append(f'| {dataset} ({task}, {trials} trial{"s" * (trials != "1")}): {label} | '
                         + ' | '.join(f'{float(v):.2f}' if v else '–' for v in values) + ' |')
    return '\n'.join(lines) + '\n\n'


def refresh(results_md: Path) -> bool:
    """Rewrite the block of ``results_md`` from the CSV beside it; False (file untouched) when
    the file has no block or there is no CSV."""
    inner = _figures(results_md.parent / 'results' / CSV_NAME)
    text = results_md.read_text()
    if BEGIN not in text or END not in text or not inner:
        return False
    write_block(results_md, inner, BEGIN, END)
    return True


def write_block(doc: Path, text: str, begin: str, end: str) -> None:
    """Replace what is between the markers ``begin`` and ``end`` of ``doc`` by ``text`` (the
    generated blocks of the docs: this module's, bench/real_data.py's and others)."""
    old = doc.read_text()
    a, b = old.index(begin) + len(begin), old.index(end)
    doc.write_text(old[:a] + '\n' + text + old[b:])

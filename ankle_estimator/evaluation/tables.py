"""Tables of the evaluation: per-bag scores grouped into estimator x condition tables.

A *score* is one dict per (bag, estimator, input case) with identity keys (``bag``, ``subject``,
``task``, ``speed_kmh``, ``estimator``, ``case``) and metric keys (see
:data:`ankle_estimator.evaluation.evaluate.METRICS`). A table cell is the mean over the bags of its group,
with the standard deviation across bags and the bag count kept for the CSV.
"""
import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ankle_estimator.contract import INPUT_CASES


@dataclass
class Cell:
    mean: float
    std: float
    n: int

    def text(self, digits: int) -> str:
        if self.n == 0 or not np.isfinite(self.mean):
            return '–'
        if self.n == 1 or not np.isfinite(self.std):
            return f'{self.mean:.{digits}f}'
        return f'{self.mean:.{digits}f} ± {self.std:.{digits}f}'


@dataclass
class Table:
    """``rows`` x ``columns`` of :class:`Cell` (or preformatted strings), with a title."""
    name: str                     # file stem of the CSV
    title: str
    row_header: str
    columns: list
    rows: list                    # row labels
    cells: dict = field(default_factory=dict)   # (row, column) -> Cell | str
    digits: int = 2
    note: str = ''

    def text(self, row, column) -> str:
        cell = self.cells.get((row, column))
        if cell is None:
            return '–'
        return cell if isinstance(cell, str) else cell.text(self.digits)

    def markdown(self) -> str:
        lines = [f'### {self.title}', '']
        if self.note:
            lines += [self.note, '']
        lines.append('| ' + ' | '.join([self.row_header] + [str(c) for c in self.columns]) + ' |')
        lines.append('|' + '---|' * (len(self.columns) + 1))
        for row in self.rows:
            lines.append('| ' + ' | '.join([str(row)] + [self.text(row, c) for c in self.columns])
                         + ' |')
        return '\n'.join(lines) + '\n'

    def write_csv(self, directory: Path) -> Path:
        """One line per cell: row, column, mean, std, n (or text for preformatted cells)."""
        path = Path(directory) / f'{self.name}.csv'
        with open(path, 'w', newline='') as f:
            w = csv.writer(f, lineterminator='\n')
            w.writerow([self.row_header, 'column', 'mean', 'std', 'n'])
            for row in self.rows:
                for column in self.columns:
                    cell = self.cells.get((row, column))
                    if isinstance(cell, Cell):
                        w.writerow([row, column, _num(cell.mean), _num(cell.std), cell.n])
                    elif cell is not None:
                        w.writerow([row, column, cell, '', ''])
        return path


def _num(x: float) -> str:
    return '' if not np.isfinite(x) else f'{x:.6g}'


def aggregate(values: Sequence[float]) -> Cell:
    """Mean and standard deviation (ddof 0) of the finite values."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Cell(float('nan'), float('nan'), 0)
    return Cell(float(v.mean()), float(v.std()), int(v.size))


def pivot(scores: list, metric: str, row_key: Callable, column_key: Callable,
          rows: Sequence, columns: Sequence, where: Callable = lambda s: True) -> dict:
    """Cells ``(row, column) -> Cell`` of ``metric`` over the scores selected by ``where``."""
    groups = {}
    for s in scores:
        if where(s):
            groups.setdefault((row_key(s), column_key(s)), []).append(s.get(metric))
    return {(r, c): aggregate(groups[(r, c)]) for r in rows for c in columns if (r, c) in groups}


def relative_improvement(base: Cell, better: Cell) -> str:
    """``(base - better) / base`` in %, as text ('–' when either is missing)."""
    if base.n == 0 or better.n == 0 or not (base.mean > 0) or not np.isfinite(better.mean):
        return '–'
    return f'{100.0 * (base.mean - better.mean) / base.mean:+.1f} %'


# --- the evaluation's tables --------------------------------------------------------------------
LABEL_ORDER = ('kf', 'ekf', 'ukf', 'lstm', 'hybrid', 'hybrid+cal', 'recorded')
LABELS = {'kf': 'KF', 'ekf': 'EKF', 'ukf': 'UKF', 'lstm': 'LSTM', 'hybrid': 'LSTM+UKF',
          'hybrid+cal': 'LSTM+UKF calibrated', 'recorded': 'recorded (the estimates in the bag)'}
PAPER_TASKS = ('walk', 'sit_to_stand', 'run')     # the columns of the paper's tables
TASKS = PAPER_TASKS + ('unknown',)
TASK_LABELS = {'walk': 'Walking', 'sit_to_stand': 'Sitting', 'run': 'Running',
               'unknown': 'Unknown task'}
#: The real-data table: the metrics that matter, per dataset and task.
DATASET_METRICS = ('ankle_nrmse_offset_free', 'ankle_nrmse', 'grf_nrmse_sensor',
                   'grf_nrmse_dropout')

#: The paper's Table II (GRF) and Table III (ankle angle): RMSE (%) for walking, sitting, running.
PAPER = {
    'grf_nrmse': {'kf': (10.2, 12.5, 13.8), 'ekf': (9.6, 11.8, 12.9), 'ukf': (8.9, 10.7, 11.5),
                  'lstm': (7.2, 9.5, 10.1), 'hybrid': (6.8, 8.3, 9.4)},
    'ankle_nrmse': {'kf': (9.8, 11.2, 12.6), 'ekf': (9.1, 10.5, 11.7), 'ukf': (8.5, 9.6, 10.9),
                    'lstm': (6.8, 8.3, 9.4), 'hybrid': (6.2, 7.5, 8.7)},
}
#: The paper's claims of relative improvement (abstract).
PAPER_IMPROVEMENT = {
    'grf_nrmse': 'The paper: up to 18.6 % lower GRF RMSE than the LSTM, at 3 km/h.',
    'ankle_nrmse': 'The paper: up to 22.4 % lower ankle-angle RMSE than the UKF, at 1 km/h.',
    'ankle_nrmse_offset_free': 'The paper reports no offset-free figure.',
}
METRIC_TITLES = {
    'grf_nrmse': 'GRF F_z normalized RMSE (%)',
    'grf_r2': 'GRF F_z R²',
    'grf_nrmse_sensor': 'GRF F_z normalized RMSE (%) while the force sensor works',
    'grf_nrmse_dropout': 'GRF F_z normalized RMSE (%) inside force-dropout windows',
    'grf_cov95': 'GRF F_z 95 % interval coverage',
    'ankle_nrmse': 'ankle angle normalized RMSE (%)',
    'ankle_nrmse_offset_free': 'ankle angle normalized RMSE (%), offset-free',
    'ankle_r2': 'ankle angle R²',
    'ankle_nrmse_dropout': 'ankle angle normalized RMSE (%) inside force-dropout windows',
    'ankle_cov95': 'ankle angle 95 % interval coverage',
}


def _present(values, order):
    values = set(values)
    return [v for v in order if v in values]


def _speed(v: float) -> str:
    return f'{v:g} km/h'


def task_label(task: str) -> str:
    return TASK_LABELS.get(task, task)


def subject_label(score: dict) -> str:
    """'subject 3' (simulated), 'schreiber2019 2014001' (a dataset's own subject id)."""
    dataset = score.get('dataset', 'simulated')
    if dataset in ('simulated', 'unknown'):
        return f'subject {score["subject"]}'
    return f'{dataset} {score["subject"]}'


def dataset_label(score: dict) -> str:
    return f'{score.get("dataset", "simulated")}, {task_label(score["task"]).lower()}'


#: The README's headline table: (row label, metric, tasks it averages over), and its columns.
HEADLINE = 'Headline (README)'   # the section of the headline table
HEADLINE_ROWS = (('F_z, force sensor working', 'grf_nrmse_sensor', ('walk', 'run')),
                 ('F_z, inside dropouts', 'grf_nrmse_dropout', ('walk', 'run')),
                 ('ankle angle, offset-free', 'ankle_nrmse_offset_free', ('walk',)),
                 ('ankle angle', 'ankle_nrmse', ('walk',)))
HEADLINE_COLUMNS = {'hybrid': 'hybrid, new user', 'hybrid+cal': 'hybrid, calibrated',
                    'ukf': 'UKF', 'lstm': 'LSTM'}


def headline_table(main: list, main_case: str) -> Table:
    """The README's headline figures: normalized RMSE (%) of the hybrid (new user and
    calibrated), the UKF and the LSTM, the mean over the trials of the row's tasks (F_z over
    walking and running, the angle over walking)."""
    present = _present((s['estimator'] for s in main), LABEL_ORDER)
    columns = [HEADLINE_COLUMNS[x] for x in HEADLINE_COLUMNS if x in present]
    t = Table('headline', f'Headline: normalized RMSE (%), F_z over walking and running, the ankle '
              f'angle over walking (case {main_case}; mean over trials)', '', columns,
              [label for label, _, _ in HEADLINE_ROWS])
    for label, metric, tasks in HEADLINE_ROWS:
        cells = pivot(main, metric, lambda s: label, lambda s: HEADLINE_COLUMNS[s['estimator']],
                      [label], columns, where=lambda s: s['task'] in tasks
                      and s['estimator'] in HEADLINE_COLUMNS)
        t.cells.update({key: f'{cell.mean:.2f}' for key, cell in cells.items() if cell.n})
    return t


def build_tables(scores: list, main_case: str = 'IV') -> list:
    """(section, Table) pairs: the README's headline table, paper tables II/III beside ours, per
    task, speed, input case, subject, in dropout windows, interval coverage, and the hybrid's
    relative improvement.
    All but the input-case tables use the scores of ``main_case``."""
    main = [s for s in scores if s.get('main', s['case'] == main_case)]
    if not main:
        return []
    labels = _present((s['estimator'] for s in scores), LABEL_ORDER)
    tasks = _present((s['task'] for s in main), TASKS)
    walks = [s for s in main if s['task'] == 'walk']
    speeds = sorted({s['speed_kmh'] for s in walks if np.isfinite(s['speed_kmh'])})
    out = [(HEADLINE, headline_table(main, main_case))]
    label = lambda s: s['estimator']   # noqa: E731
    rows = [LABELS[x] for x in labels]
    relabel = lambda cells: {(LABELS[r], col): v for (r, col), v in cells.items()}   # noqa: E731

    # paper's Tables II and III beside ours
    for metric, number in (('grf_nrmse', 'II'), ('ankle_nrmse', 'III')):
        t = Table(f'paper_table_{number}', f'Table {number}: {METRIC_TITLES[metric]} per task, '
                  f'paper vs this implementation (input case {main_case})', 'model',
                  [f'{TASK_LABELS[k]} {w}' for k in PAPER_TASKS for w in ('paper', 'ours')], rows)
        cells = pivot(main, metric, label, lambda s: s['task'], labels, tasks)
        for x in labels:
            for j, task in enumerate(PAPER_TASKS):
                if x in PAPER[metric]:
                    t.cells[(LABELS[x], f'{TASK_LABELS[task]} paper')] = f'{PAPER[metric][x][j]:.1f}'
                if (x, task) in cells:
                    t.cells[(LABELS[x], f'{TASK_LABELS[task]} ours')] = cells[(x, task)]
        out.append(('Paper tables', t))

    for metric in ('grf_nrmse', 'ankle_nrmse', 'ankle_nrmse_offset_free', 'grf_r2', 'ankle_r2'):
        digits = 3 if metric.endswith('r2') else 2
        t = Table(f'task_{metric}', f'{METRIC_TITLES[metric]} per task (case {main_case})',
                  'model', [TASK_LABELS[k] for k in tasks], rows, digits=digits)
        cells = pivot(main, metric, label, lambda s: task_label(s['task']), labels,
                      t.columns)
        t.cells = relabel(cells)
        out.append(('Per task', t))

    datasets = sorted({dataset_label(s) for s in main if s.get('dataset', 'simulated') != 'simulated'})
    for metric in DATASET_METRICS if datasets else ():
        t = Table(f'dataset_{metric}', f'{METRIC_TITLES[metric]} per dataset (case '
                  f'{main_case})', 'model', datasets, rows)
        t.cells = relabel(pivot(main, metric, label, dataset_label, labels, datasets))
        out.append(('Per dataset', t))

    for metric in ('grf_nrmse', 'ankle_nrmse', 'ankle_nrmse_offset_free', 'grf_r2', 'ankle_r2'):
        digits = 3 if metric.endswith('r2') else 2
        t = Table(f'speed_{metric}', f'{METRIC_TITLES[metric]} per walking speed '
                  f'(case {main_case})', 'model', [_speed(v) for v in speeds], rows, digits=digits)
        t.cells = relabel(pivot(walks, metric, label, lambda s: _speed(s['speed_kmh']), labels,
                                t.columns))
        out.append(('Per walking speed', t))

    walk_all = [s for s in scores if s['task'] == 'walk']
    cases = _present((s['case'] for s in walk_all), INPUT_CASES)
    if len(cases) > 1:
        for metric in ('grf_nrmse', 'ankle_nrmse_offset_free', 'ankle_nrmse', 'grf_nrmse_dropout'):
            t = Table(f'case_{metric}', f'{METRIC_TITLES[metric]} per input case (walking; I '
                      f'EMG+GRF, II EMG+knee, III GRF+knee, IV all, imu_grf force sensor, '
                      f'imu_only IMU alone)', 'model', list(cases), rows)
            t.cells = relabel(pivot(walk_all, metric, label, lambda s: s['case'], labels, cases))
            out.append(('Per input case', t))

    subjects = sorted({subject_label(s) for s in walks})
    for metric in ('grf_nrmse', 'ankle_nrmse_offset_free', 'ankle_nrmse'):
        t = Table(f'subject_{metric}', f'{METRIC_TITLES[metric]} per subject (walking, case '
                  f'{main_case})', 'model', subjects, rows)
        t.cells = relabel(pivot(walks, metric, label, subject_label, labels, t.columns))
        out.append(('Per subject', t))

    gait = [s for s in main if s['task'] in ('walk', 'run')]
    columns = {'grf_nrmse_sensor': 'F_z, sensor present', 'grf_nrmse_dropout': 'F_z, in dropout',
               'ankle_nrmse_dropout': 'theta, in dropout',
               'ankle_nrmse_offset_free': 'theta offset-free, all'}
    t = Table('dropout', f'normalized RMSE (%) with the force sensor and inside force-dropout '
              f'windows (walking and running, case {main_case})', 'model',
              list(columns.values()), rows)
    for metric, col in columns.items():
        t.cells.update(relabel(pivot(gait, metric, label, lambda s: col, labels, [col])))
    out.append(('Force-sensor dropouts', t))

    signals = (('grf_cov95', 'F_z'), ('ankle_cov95', 'theta'))
    columns = [f'{name}, {TASK_LABELS[k]}' for _, name in signals for k in tasks] \
        + [f'{name}, all tasks' for _, name in signals]
    t = Table('coverage_95', f'fraction of true values inside the 95 % interval of the '
              f'estimate, per task and over all (case {main_case}; ideal 0.95)', 'model',
              columns, rows, digits=3)
    for metric, name in signals:
        cells = pivot(main, metric, label, lambda s: f'{name}, {task_label(s["task"])}', labels,
                      t.columns)
        cells.update(pivot(main, metric, label, lambda s: f'{name}, all tasks', labels, t.columns))
        t.cells.update(relabel(cells))
    out.append(('Interval coverage', t))

    out += [('Relative improvement', t) for t in _improvement_tables(main, labels, speeds, tasks)]
    return out


def _improvement_tables(main: list, labels: list, speeds: list, tasks: list) -> list:
    """(base - hybrid) / base of the mean normalized RMSE, per walking speed and task."""
    bases = [b for b in ('lstm', 'ukf') if b in labels]
    hybrids = [h for h in ('hybrid', 'hybrid+cal') if h in labels]
    if not bases or not hybrids:
        return []
    group = lambda s: (_speed(s['speed_kmh']) if s['task'] == 'walk'   # noqa: E731
                       else task_label(s['task']))
    columns = [_speed(v) for v in speeds] + [TASK_LABELS[k] for k in tasks if k != 'walk']
    out = []
    for metric, signal in (('grf_nrmse', 'GRF'), ('ankle_nrmse', 'ankle angle'),
                           ('ankle_nrmse_offset_free', 'ankle angle offset-free')):
        cells = pivot(main, metric, lambda s: s['estimator'], group, labels, columns)
        rows, t_cells = [], {}
        for h in hybrids:
            for b in bases:
                row = f'{LABELS[h]} vs {LABELS[b]}'
                rows.append(row)
                best = -math.inf
                for col in columns:
                    if (h, col) in cells and (b, col) in cells:
                        text = relative_improvement(cells[(b, col)], cells[(h, col)])
                        t_cells[(row, col)] = text
                        if text != '–':
                            best = max(best, float(text.split()[0]))
                t_cells[(row, 'up to')] = f'{best:+.1f} %' if best > -math.inf else '–'
        t = Table(f'improvement_{metric}', f'relative improvement of the hybrid: lower '
                  f'{signal} RMSE than the baseline (positive = hybrid better)', 'comparison',
                  columns + ['up to'], rows, cells=t_cells, note=PAPER_IMPROVEMENT[metric])
        out.append(t)
    return out


def write_scores_csv(scores: list, path: Path) -> Path:
    """Every score row (one per trial, estimator and input case)."""
    keys = ['bag', 'trial', 'subject', 'task', 'speed_kmh', 'estimator', 'case', 'n_imu',
            'n_estimates', 'n_scored', 'n_dropout']
    keys += [k for k in scores[0] if k not in keys] if scores else []
    with open(path, 'w', newline='') as f:
        w = csv.writer(f, lineterminator='\n')
        w.writerow(keys)
        for s in scores:
            w.writerow([_num(s[k]) if isinstance(s[k], float) else s[k] for k in keys])
    return path

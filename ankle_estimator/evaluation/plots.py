"""PNG plots of the evaluation (matplotlib, Agg backend, no display needed).

* ``results_traces.png``: estimate vs truth (theta [deg], F_z [N]) over a few strides of one
  walk (one with a force dropout when the evaluation has one), one row per estimator, with the
  95 % interval and force-dropout samples shaded;
* ``results_speed.png``: mean normalized RMSE per estimator and walking speed, error bars =
  standard deviation over trials;
* ``results_gait_cycle.png``: normalized RMSE over the gait cycle (heel strike to heel strike,
  from the true F_z), walking, all speeds: theta offset-free, F_z with the force sensor and
  inside dropout windows.

Estimators whose curves or bars are the same (KF, EKF and UKF often are: the same linear model
with the same noise; :func:`same_groups`) are drawn once and labelled ``KF = EKF = UKF``. Legends
sit outside the axes. In the dropout panel of the gait-cycle plot a curve more than
:data:`OFF_SCALE_FACTOR` times above all the others (the filters' F_z without a force model) runs
off the top, its label giving its range, so that the scale shows the estimators that work.
"""
from pathlib import Path

import numpy as np

from ankle_estimator.evaluation.tables import LABEL_ORDER, LABELS, aggregate
from ankle_estimator.core.metrics import Z95

DPI = 120
#: Curves or bars differing by no more than this are the same (traces: fraction of the true
#: signal's range; errors: percentage points of normalized RMSE).
SAME_TRACE_FRACTION = 1e-3
SAME_ERROR_POINTS = 0.01
OFF_SCALE_FACTOR = 3.0


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _colors(labels):
    palette = {'kf': '#8c8c8c', 'ekf': '#b07aa1', 'ukf': '#4e79a7', 'lstm': '#f28e2b',
               'hybrid': '#e15759', 'hybrid+cal': '#59a14f'}
    return [palette.get(x, 'C0') for x in labels]


def same_groups(labels, values, tolerance) -> list:
    """``labels`` grouped (in order) where ``values(label)`` (a float array) equals a group's
    first member's to within ``tolerance`` everywhere (NaN where both are NaN)."""
    groups = []
    for label in labels:
        v = np.asarray(values(label), float)
        for group in groups:
            w = np.asarray(values(group[0]), float)
            both = np.isfinite(v) & np.isfinite(w)
            if v.shape == w.shape and np.array_equal(np.isfinite(v), np.isfinite(w)) and \
                    np.all(np.abs(v[both] - w[both]) <= tolerance):
                group.append(label)
                break
        else:
            groups.append([label])
    return groups


def group_label(group) -> str:
    """'KF = EKF = UKF' for a group of estimators drawn as one."""
    return ' = '.join(LABELS[x] for x in group)


def _legend_outside(ax, **kwargs) -> None:
    ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def plot_traces(trace: dict, path: Path, case: str) -> Path:
    plt = _pyplot()
    labels = [x for x in LABEL_ORDER if x in trace['estimates']]
    est = trace['estimates']
    span = {key: max(np.nanmax(v) - np.nanmin(v), 1e-9)
            for key, v in (('theta', trace['truth_theta']), ('grf', trace['truth_grf']))}
    groups = same_groups(labels, lambda x: np.concatenate(
        [est[x][k] / span[k] for k in ('theta', 'grf')]), SAME_TRACE_FRACTION)
    fig, axes = plt.subplots(len(groups), 2, figsize=(12, 1.9 * len(groups) + 0.8),
                             sharex=True, squeeze=False)
    t = trace['t']
    drop = trace['dropout']
    info = trace['bag_info']
    for row, (group, color) in enumerate(zip(groups, _colors([g[0] for g in groups]))):
        e = est[group[0]]
        for col, (key, truth, scale, unit) in enumerate((
                ('theta', trace['truth_theta'], np.degrees(1.0), 'theta [deg]'),
                ('grf', trace['truth_grf'], 1.0, 'F_z [N]'))):
            ax = axes[row, col]
            value, std = e[key] * scale, e['std_' + key] * scale
            if drop.any():
                ax.fill_between(t, 0, 1, where=drop, transform=ax.get_xaxis_transform(),
                                color='0.9', step='mid', label='force dropout')
            ax.fill_between(t, value - Z95 * std, value + Z95 * std, color=color, alpha=0.25,
                            linewidth=0, label='95 % interval')
            ax.plot(t, truth * scale, color='k', linewidth=1.2, label='truth')
            ax.plot(t, value, color=color, linewidth=1.0, label=group_label(group))
            ax.set_ylabel(unit)
            if row == 0:
                ax.set_title(('ankle angle' if key == 'theta' else 'vertical GRF'))
        _legend_outside(axes[row, 1], fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel('time [s]')
    fig.suptitle(f'estimate vs truth, subject {info["subject"]}, {info["task"]} '
                 f'{info["speed_kmh"]:g} km/h (case {case})'
                 + ('' if drop.any() else ', no force dropout in the evaluated walks'))
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches='tight')
    plt.close(fig)
    return path


def plot_speed_bars(scores: list, path: Path, case: str) -> Path:
    plt = _pyplot()
    walks = [s for s in scores if s['task'] == 'walk' and s.get('main', s['case'] == case)]
    labels = [x for x in LABEL_ORDER if any(s['estimator'] == x for s in walks)]
    speeds = sorted({s['speed_kmh'] for s in walks if np.isfinite(s['speed_kmh'])})
    panels = (('grf_nrmse', 'vertical GRF'), ('ankle_nrmse_offset_free', 'ankle angle, offset-free'))
    cells = {(label, metric): [aggregate([s[metric] for s in walks if s['estimator'] == label
                                          and s['speed_kmh'] == v]) for v in speeds]
             for label in labels for metric, _ in panels}
    groups = same_groups(labels, lambda x: [c.mean for m, _ in panels for c in cells[x, m]] +
                         [c.std for m, _ in panels for c in cells[x, m]], SAME_ERROR_POINTS)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4))
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(speeds))
    for ax, (metric, title) in zip(axes, panels):
        for k, (group, color) in enumerate(zip(groups, _colors([g[0] for g in groups]))):
            row = cells[group[0], metric]
            ax.bar(x + (k - (len(groups) - 1) / 2) * width, [cc.mean for cc in row], width,
                   yerr=[cc.std for cc in row], color=color, label=group_label(group), capsize=2)
        ax.set_xticks(x, [f'{v:g}' for v in speeds])
        ax.set_xlabel('walking speed [km/h]')
        ax.set_ylabel('normalized RMSE [%]')
        ax.set_title(title)
    if groups:
        _legend_outside(axes[-1], fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches='tight')
    plt.close(fig)
    return path


def _rmse_curve(phase: dict, label: str, key: str) -> np.ndarray:
    total, count = phase[label][key]
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.sqrt(total / count)


def plot_gait_cycle(phase: dict, path: Path, case: str) -> Path:
    """``phase``: label -> {signal: (sum of squared normalized errors, count) per bin}."""
    plt = _pyplot()
    labels = [x for x in LABEL_ORDER if x in phase]
    panels = (('theta', 'ankle angle, offset-free'), ('grf_sensor', 'F_z, force sensor working'),
              ('grf_dropout', 'F_z, inside force dropouts'))
    groups = same_groups(labels, lambda x: np.concatenate(
        [_rmse_curve(phase, x, key) for key, _ in panels]), SAME_ERROR_POINTS)
    fig, axes = plt.subplots(1, len(panels), figsize=(16, 4))
    colors = _colors([g[0] for g in groups])
    for ax, (key, title) in zip(axes, panels):
        curves = [_rmse_curve(phase, g[0], key) for g in groups]
        peaks = [np.nanmax(c) if np.isfinite(c).any() else np.nan for c in curves]
        top = _scale_top(peaks) if key == 'grf_dropout' else None
        for group, color, curve, peak in zip(groups, colors, curves, peaks):
            name = group_label(group)
            if top is not None and peak > top:
                name += f' (off scale: {np.nanmin(curve):.3g}-{peak:.3g} %)'
            centre = 100.0 * (np.arange(len(curve)) + 0.5) / len(curve)
            ax.plot(centre, curve, color=color, label=name)
        if top is not None:
            ax.set_ylim(0.0, top)
        ax.set_xlabel('gait cycle [% from heel strike]')
        ax.set_ylabel('normalized RMSE [%]')
        ax.set_title(title, fontsize=10)
        if groups:
            ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.18), fontsize=8, ncol=2)
    fig.suptitle(f'error over the gait cycle (walking, all speeds, case {case})')
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches='tight')
    plt.close(fig)
    return path


def _scale_top(peaks) -> 'float | None':
    """The top of a panel's scale when its highest curves peak more than OFF_SCALE_FACTOR times
    above all the others (those are then drawn off scale): 1.25 x the others' highest peak;
    None when no curve stands out so."""
    finite = sorted(p for p in peaks if np.isfinite(p))
    for k in range(len(finite) - 1, 0, -1):
        if finite[k] > OFF_SCALE_FACTOR * finite[k - 1]:
            return 1.25 * finite[k - 1]
    return None

"""PNG plots of the evaluation (matplotlib, Agg backend, no display needed).

* ``results_traces.png``: estimate vs truth (theta [deg], F_z [N]) over a few strides of one
  walk, one row per estimator, with the 95 % interval and force-dropout samples shaded;
* ``results_speed.png``: mean normalized RMSE per estimator and walking speed, error bars =
  standard deviation over trials;
* ``results_gait_cycle.png``: normalized RMSE over the gait cycle (heel strike to heel strike,
  from the true F_z), walking, all speeds: theta offset-free, F_z with the force sensor and
  inside dropout windows.
"""
from pathlib import Path

import numpy as np

from ankle_estimator.evaluation.tables import LABEL_ORDER, LABELS, aggregate
from ankle_estimator.core.metrics import Z95


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _colors(labels):
    palette = {'kf': '#8c8c8c', 'ekf': '#b07aa1', 'ukf': '#4e79a7', 'lstm': '#f28e2b',
               'hybrid': '#e15759', 'hybrid+cal': '#59a14f'}
    return [palette.get(x, 'C0') for x in labels]


def plot_traces(trace: dict, path: Path, case: str) -> Path:
    plt = _pyplot()
    labels = [x for x in LABEL_ORDER if x in trace['estimates']]
    fig, axes = plt.subplots(len(labels), 2, figsize=(11, 1.9 * len(labels) + 0.8),
                             sharex=True, squeeze=False)
    t = trace['t']
    drop = trace['dropout']
    info = trace['bag_info']
    for row, (label, color) in enumerate(zip(labels, _colors(labels))):
        e = trace['estimates'][label]
        for col, (key, truth, scale, unit) in enumerate((
                ('theta', trace['truth_theta'], np.degrees(1.0), 'theta [deg]'),
                ('grf', trace['truth_grf'], 1.0, 'F_z [N]'))):
            ax = axes[row, col]
            est, std = e[key] * scale, e['std_' + key] * scale
            if drop.any():
                ax.fill_between(t, 0, 1, where=drop, transform=ax.get_xaxis_transform(),
                                color='0.9', step='mid', label='force dropout')
            ax.fill_between(t, est - Z95 * std, est + Z95 * std, color=color, alpha=0.25,
                            linewidth=0, label='95 % interval')
            ax.plot(t, truth * scale, color='k', linewidth=1.2, label='truth')
            ax.plot(t, est, color=color, linewidth=1.0, label=LABELS[label])
            ax.set_ylabel(unit)
            if row == 0:
                ax.set_title(('ankle angle' if key == 'theta' else 'vertical GRF'))
            ax.legend(loc='upper right', fontsize=7, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel('time [s]')
    fig.suptitle(f'estimate vs truth, subject {info["subject"]}, {info["task"]} '
                 f'{info["speed_kmh"]:g} km/h (case {case})')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_speed_bars(scores: list, path: Path, case: str) -> Path:
    plt = _pyplot()
    walks = [s for s in scores if s['task'] == 'walk' and s.get('main', s['case'] == case)]
    labels = [x for x in LABEL_ORDER if any(s['estimator'] == x for s in walks)]
    speeds = sorted({s['speed_kmh'] for s in walks if np.isfinite(s['speed_kmh'])})
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    width = 0.8 / max(len(labels), 1)
    x = np.arange(len(speeds))
    for ax, metric, title in zip(axes, ('grf_nrmse', 'ankle_nrmse_offset_free'),
                                 ('vertical GRF', 'ankle angle, offset-free')):
        for k, (label, color) in enumerate(zip(labels, _colors(labels))):
            cells = [aggregate([s[metric] for s in walks
                                if s['estimator'] == label and s['speed_kmh'] == v])
                     for v in speeds]
            ax.bar(x + (k - (len(labels) - 1) / 2) * width, [cc.mean for cc in cells], width,
                   yerr=[cc.std for cc in cells], color=color, label=LABELS[label], capsize=2)
        ax.set_xticks(x, [f'{v:g}' for v in speeds])
        ax.set_xlabel('walking speed [km/h]')
        ax.set_ylabel('normalized RMSE [%]')
        ax.set_title(title)
        if labels:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_gait_cycle(phase: dict, path: Path, case: str) -> Path:
    """``phase``: label -> {signal: (sum of squared normalized errors, count) per bin}."""
    plt = _pyplot()
    labels = [x for x in LABEL_ORDER if x in phase]
    panels = (('theta', 'ankle angle, offset-free'), ('grf_sensor', 'F_z, force sensor working'),
              ('grf_dropout', 'F_z, inside force dropouts'))
    fig, axes = plt.subplots(1, len(panels), figsize=(15, 4))
    for label, color in zip(labels, _colors(labels)):
        for ax, (key, _) in zip(axes, panels):
            total, count = phase[label][key]
            centre = 100.0 * (np.arange(len(count)) + 0.5) / len(count)
            with np.errstate(invalid='ignore', divide='ignore'):
                ax.plot(centre, np.sqrt(total / count), color=color, label=LABELS[label])
    for ax, (_, title) in zip(axes, panels):
        ax.set_xlabel('gait cycle [% from heel strike]')
        ax.set_ylabel('normalized RMSE [%]')
        ax.set_title(title, fontsize=10)
        if labels:
            ax.legend(fontsize=8)
    fig.suptitle(f'error over the gait cycle (walking, all speeds, case {case})')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

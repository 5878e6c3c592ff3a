"""ankle_demo: the whole pipeline on the built-in simulator and the shipped model.

Starts ``ankle_record``, ``hybrid_node`` and ``sim_node`` as three processes on a private ROS
domain (localhost only; ``ROS_DOMAIN_ID`` a random one of 1-101 unless set), lets the simulator
walk for ``--duration`` seconds with a force-sensor dropout in the middle, stops everything,
then scores the recorded bag. Every estimator (hybrid, UKF, EKF, KF, LSTM) is replayed on the
very same recorded sensor data through the node's pipeline (``ankle_replay``'s code), so they
compare on equal terms; the live hybrid's published estimates are scored beside them. The
default subject (26 of the paper's cohort) is one no shipped model was trained on (training:
indices 0-25); the output says so, or that a ``--subject`` given is a training subject. Prints a
table (normalized RMSE, R², the 95 % interval coverage of each estimator's covariance) and the
paths of the bag and of a plot of the estimates, their errors and 95 % bands.
"""
import argparse
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.core import metrics

BIN = Path(sys.executable).parent
ESTIMATE_TOPICS = (c.ANKLE_ESTIMATE, c.GRF_ESTIMATE)
REPLAYED = ('hybrid', 'ukf', 'ekf', 'kf', 'lstm')      # all replayed on the recorded sensors
PLOTTED = ('hybrid', 'ukf', 'lstm')                      # drawn with their 95 % bands
LIVE = 'hybrid (live node)'
DEFAULT_SUBJECT = 26           # of the paper cohort (seed 0): no shipped model trained on it
DOMAIN_IDS = (1, 101)          # ROS_DOMAIN_ID drawn from these (the ROS docs' safe 0-101)
WARMUP_S = 2.0                 # not scored at the start [s]
DPI = 150


class DemoError(Exception):
    """A step of the demo failed; the message says which."""


def _tool(name: str) -> str:
    path = BIN / name
    if not path.exists():
        raise DemoError(f'{path} not found: run `make setup` first')
    return str(path)


def _stop(proc: subprocess.Popen, name: str, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise DemoError(f'{name} did not stop on SIGINT within {timeout:.0f} s') from None
    return proc.returncode


def run_pipeline(out: Path, duration: float, speed: float, subject: int, rate: float) -> Path:
    """Record sim_node + hybrid_node for ``duration`` s into ``out/bag``; returns the bag."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(*DOMAIN_IDS)))
    bag = out / 'bag'
    t_drop = max(duration / 2 - 1.5, 0.0)
    logs = {name: open(out / f'{name}.log', 'w') for name in ('ankle_record', 'hybrid_node', 'sim_node')}
    procs = {}
    try:
        procs['ankle_record'] = subprocess.Popen(
            [_tool('ankle_record'), str(bag), '--topics', *ESTIMATE_TOPICS],
            env=env, stdout=logs['ankle_record'], stderr=subprocess.STDOUT)
        procs['hybrid_node'] = subprocess.Popen(
            [_tool('hybrid_node'), '--ros-args', '-p', 'estimator:=hybrid'],
            env=env, stdout=logs['hybrid_node'], stderr=subprocess.STDOUT)
        time.sleep(3.0)      # model loading and discovery
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise DemoError(f'{name} exited early (code {proc.returncode}); see {out / (name + ".log")}')
        procs['sim_node'] = subprocess.Popen(
            [_tool('sim_node'), '--ros-args', '-p', f'duration_s:={duration}', '-p', f'speed_kmh:={speed}',
             '-p', f'subject:={subject}', '-p', f'rate_hz:={rate}', '-p', 'wait_for_subscribers:=1',
             '-p', f'dropout_windows:=[{t_drop}, {t_drop + 3.0}]'],
            env=env, stdout=logs['sim_node'], stderr=subprocess.STDOUT)
        print(f'walking {duration:.0f} s at {speed:g} km/h (subject {subject}, {rate:g} Hz, '
              f'force sensor off {t_drop:.1f}-{t_drop + 3:.1f} s) ...', flush=True)
        code = procs['sim_node'].wait(duration + 60.0)
        if code != 0:
            raise DemoError(f'sim_node failed (code {code}); see {out / "sim_node.log"}')
        time.sleep(0.5)
        for name in ('hybrid_node', 'ankle_record'):
            if _stop(procs[name], name) != 0:
                raise DemoError(f'{name} failed (code {procs[name].returncode}); see {out / (name + ".log")}')
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        for f in logs.values():
            f.close()
    return bag


def read_estimates(bag: Path) -> dict:
    """``{stamp_ns: (theta, grf_z)}`` of the estimate topics recorded in ``bag``."""
    from rosbags.highlevel import AnyReader
    from ankle_estimator.io.messages import TYPESTORE
    theta, grf = {}, {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [x for x in reader.connections if x.topic in ESTIMATE_TOPICS]
        if not conns:         # (an empty list would make rosbags read every topic)
            return {}
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == c.ANKLE_ESTIMATE:
                theta[stamp] = msg.position[0]
            else:
                grf[stamp] = msg.wrench.force.z
    return {s: (theta[s], grf[s]) for s in theta if s in grf}


def _by_stamp(stamps, stamp_ns, *columns) -> np.ndarray:
    """``columns`` (rows at ``stamp_ns``) placed on the IMU ``stamps``, NaN where missing."""
    index = {s: k for k, s in enumerate(stamp_ns.tolist())}
    rows = [index.get(int(s), -1) for s in stamps]
    have = np.array([r >= 0 for r in rows])
    out = np.full((len(stamps), len(columns)), np.nan)
    take = np.array([r for r in rows if r >= 0], np.int64)
    for k, column in enumerate(columns):
        out[have, k] = np.asarray(column)[take]
    return out


def score(bag: Path, out: Path) -> tuple:
    """Rows of the demo table: every estimator replayed on the recorded sensor data, and the
    live hybrid's published estimates; the plot of the estimates, their errors and 95 % bands."""
    from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
    from ankle_estimator.replay.pipeline import node_config, build_estimator, replay_bagdata
    data = read_sensor_bag(bag, truth=True)
    aligned = align_to_imu(data)
    stamps = aligned.stamp_ns
    truth_theta, truth_grf = aligned.values['theta'], aligned.values['grf_z_true']
    dropout = ~aligned.present[c.GRF]
    rows = {}                 # label -> (n, 4): theta, F_z, std theta, std F_z
    for name in REPLAYED:     # the replay reads only the sensor topics of ``data``
        config = node_config(name)
        series = replay_bagdata(data, build_estimator(config), config, progress=False).series
        stamp_ns = series.stamp_sec.astype(np.int64) * 1_000_000_000 + series.stamp_nanosec
        cov = series.covariance
        rows[f'{name} (replayed)'] = _by_stamp(
            stamps, stamp_ns, series.theta, series.grf_z, np.sqrt(np.maximum(cov[:, 0, 0], 0)),
            np.sqrt(np.maximum(cov[:, 2, 2], 0)))
    live = read_estimates(bag)
    rows[LIVE] = np.column_stack([np.array([live.get(int(s), (np.nan, np.nan)) for s in stamps]),
                                  np.full((len(stamps), 2), np.nan)])
    warm = (stamps - stamps[0]) > WARMUP_S * 1e9
    table = []
    for label, est in rows.items():
        table.append((label, np.isfinite(est[:, 0]).sum(),
                      metrics.offset_free_nrmse_pct(truth_theta, est[:, 0], warm),
                      metrics.nrmse_pct(truth_theta, est[:, 0], warm),
                      metrics.nrmse_pct(truth_grf, est[:, 1], warm & ~dropout),
                      metrics.nrmse_pct(truth_grf, est[:, 1], warm & dropout),
                      metrics.r2(truth_grf, est[:, 1], warm),
                      _coverage(truth_theta, est[:, 0], est[:, 2], warm),
                      _coverage(truth_grf, est[:, 1], est[:, 3], warm)))
    _plot(out / 'demo.png', (stamps - stamps[0]) * 1e-9, truth_theta, truth_grf, rows, dropout)
    return table, len(stamps)


def _coverage(truth, estimate, std, mask) -> float:
    """Fraction of ``truth`` inside the estimate's 95 % interval; NaN without a covariance."""
    if not np.isfinite(std[mask]).any():
        return float('nan')
    return metrics.coverage_95(truth, estimate, std, mask)


def _plot(path: Path, t, truth_theta, truth_grf, rows, dropout) -> None:
    """Angle and F_z against the truth, and their errors with the 95 % bands (+-1.96 sigma of
    each estimator's covariance), for the estimators of PLOTTED and the live node. An error
    panel's scale is 1.5 x the largest 99th percentile of |error| after the warm-up with the
    force sensor on (what runs beyond it, the UKF's F_z without its sensor, is labelled off
    scale)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from ankle_estimator.core.metrics import Z95
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    warm = t > WARMUP_S
    usual = warm & ~dropout                 # what sets the error scale: warm, sensor on
    panels = ((axes[0], axes[1], 0, 2, np.degrees(1.0), truth_theta, 'ankle angle [deg]',
               'angle error [deg]'),
              (axes[2], axes[3], 1, 3, 1.0, truth_grf, 'vertical GRF [N]', 'GRF error [N]'))
    for value_ax, error_ax, col, std_col, scale, truth, unit, error_unit in panels:
        value_ax.plot(t, truth * scale, 'k', lw=2, label='truth')
        error_ax.axhline(0.0, color='k', lw=1)
        errors = {name: (rows[f'{name} (replayed)'][:, col] - truth) * scale for name in PLOTTED}
        bands = {name: Z95 * rows[f'{name} (replayed)'][:, std_col] * scale for name in PLOTTED}
        limit = 1.5 * max(np.nanpercentile(np.abs(errors[n][usual]), 99) for n in PLOTTED)
        for k, name in enumerate(PLOTTED):
            color, error, band = f'C{k}', errors[name], bands[name]
            on_top = 3 + len(PLOTTED) - k          # the first (the hybrid) drawn over the rest
            value_ax.plot(t, rows[f'{name} (replayed)'][:, col] * scale, color=color, lw=1,
                          label=f'{name} (replayed)', zorder=on_top)
            off = ' (off scale at times)' if np.nanmax(np.abs(error[warm])) > limit else ''
            error_ax.fill_between(t, error - band, error + band, color=color, alpha=0.2, lw=0,
                                  label=f'{name}: 95 % band')
            error_ax.plot(t, error, color=color, lw=0.8, label=f'{name}: error{off}',
                          zorder=on_top)
        error_ax.set_ylim(-limit, limit)
        live = rows[LIVE][:, col] * scale
        value_ax.plot(t, live, color='k', lw=0.8, ls='--', label=LIVE, zorder=9)
        value_ax.set_ylabel(unit)
        error_ax.set_ylabel(error_unit)
    for ax in axes:
        ax.fill_between(t, 0, 1, where=dropout, color='0.88', transform=ax.get_xaxis_transform(),
                        label='force sensor off', zorder=0)
        ax.grid(alpha=0.3)
        ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)
    axes[-1].set_xlabel('time [s]')
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches='tight')
    plt.close(fig)


def subject_note(subject: int) -> str:
    """Whether the shipped models were trained on ``subject`` of the paper cohort (from the
    default model's sidecar), and what that means for the table."""
    from ankle_estimator.core.lstm.io import default_model_path, load_model
    trained_on = load_model(default_model_path('IV')).meta['training']['data']['subjects']
    span = f'{min(trained_on)}-{max(trained_on)}'
    if subject in trained_on:
        return (f'subject {subject} of the paper cohort is a TRAINING subject of the shipped '
                f'LSTM (trained on indices {span}; other trials of the same person): the '
                "LSTM and the hybrid know this person, so their figures are optimistic, and the "
                "hybrid's angle may still trail the UKF's, whose error does not depend on who "
                f'walks; unseen people: --subject {max(trained_on) + 1} or docs/results.md')
    return (f'subject {subject} of the paper cohort: no shipped model was trained on this person '
            f'(training: indices {span}); a single 20 s walk, see docs/results.md for many')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='ankle_demo', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--out', default='out/demo', help='output folder')
    parser.add_argument('--duration', type=float, default=20.0, help='walk duration [s]')
    parser.add_argument('--speed', type=float, default=3.0, help='walking speed [km/h]')
    parser.add_argument('--subject', type=int, default=DEFAULT_SUBJECT,
                        help='subject index in the paper cohort (0-25: the shipped models\' '
                             'training subjects)')
    parser.add_argument('--rate', type=float, default=200.0, help='sensor rate [Hz]')
    args = parser.parse_args(argv)
    out = Path(args.out)
    stamp = time.strftime('%Y%m%d-%H%M%S')
    out = out / stamp
    out.mkdir(parents=True, exist_ok=False)
    try:
        bag = run_pipeline(out, args.duration, args.speed, args.subject, args.rate)
        table, n = score(bag, out)
        note = subject_note(args.subject)
    except (DemoError, ValueError, OSError) as err:
        print(f'ankle_demo: error: {err}', file=sys.stderr)
        return 1
    print(f'\nrecorded {bag} ({n} IMU samples); scored after a {WARMUP_S:g} s warm-up, normalized '
          'RMSE in % of the true range, no calibration. Every "replayed" row ran the node\'s '
          'code on the same recorded sensor data; the live row is what hybrid_node published. '
          f'95 % = fraction of the truth inside the estimate\'s 95 % interval.\n{note}\n')
    print('| estimator | estimates | ankle offset-free | ankle raw | GRF sensor on | GRF sensor off '
          '| GRF R² | ankle 95 % | GRF 95 % |')
    print('|---|---|---|---|---|---|---|---|---|')
    for label, count, th_off, th_raw, f_on, f_off, r2, cov_th, cov_f in table:
        covers = ' | '.join('-' if np.isnan(x) else f'{x:.2f}' for x in (cov_th, cov_f))
        print(f'| {label} | {count} | {th_off:.2f} | {th_raw:.2f} | {f_on:.2f} | {f_off:.2f} | '
              f'{r2:.3f} | {covers} |')
    print(f'\nplot: {out / "demo.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""ankle_demo: the whole pipeline on the built-in simulator and the shipped model.

Starts ``ankle_record``, ``hybrid_node`` and ``sim_node`` as three processes on a private ROS
domain (localhost only), lets the simulator walk for ``--duration`` seconds with a force-sensor
dropout in the middle, stops everything, then scores the recorded bag: the live hybrid
estimates against the simulator's ground truth, next to the UKF and the LSTM replayed offline on
the very same recorded sensor data. Prints a table and the paths of the bag and of a plot.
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
    env.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(120, 200)))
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
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == c.ANKLE_ESTIMATE:
                theta[stamp] = msg.position[0]
            else:
                grf[stamp] = msg.wrench.force.z
    return {s: (theta[s], grf[s]) for s in theta if s in grf}


def score(bag: Path, out: Path) -> list:
    """Rows of the demo table: the live hybrid and the offline ukf and lstm on the same bag."""
    from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
    from ankle_estimator.replay.pipeline import node_config, build_estimator, replay_bagdata
    data = read_sensor_bag(bag, truth=True)
    aligned = align_to_imu(data)
    stamps = aligned.stamp_ns
    truth_theta, truth_grf = aligned.values['theta'], aligned.values['grf_z_true']
    dropout = ~aligned.present[c.GRF]
    live = read_estimates(bag)
    rows = {'hybrid (live node)': np.array([live.get(int(s), (np.nan, np.nan)) for s in stamps])}
    for name in ('ukf', 'lstm'):     # the replay reads only the sensor topics of ``data``
        config = node_config(name)
        result = replay_bagdata(data, build_estimator(config), config, progress=False)
        series = result.series
        stamp_ns = series.stamp_sec.astype(np.int64) * 1_000_000_000 + series.stamp_nanosec
        by_stamp = dict(zip(stamp_ns.tolist(), zip(series.theta, series.grf_z)))
        rows[f'{name} (replayed)'] = np.array([by_stamp.get(int(s), (np.nan, np.nan)) for s in stamps])
    warm = (stamps - stamps[0]) > 2e9
    table = []
    for label, est in rows.items():
        table.append((label, np.isfinite(est[:, 0]).sum(),
                      metrics.offset_free_nrmse_pct(truth_theta, est[:, 0], warm),
                      metrics.nrmse_pct(truth_theta, est[:, 0], warm),
                      metrics.nrmse_pct(truth_grf, est[:, 1], warm & ~dropout),
                      metrics.nrmse_pct(truth_grf, est[:, 1], warm & dropout),
                      metrics.r2(truth_grf, est[:, 1], warm)))
    _plot(out / 'demo.png', (stamps - stamps[0]) * 1e-9, truth_theta, truth_grf, rows, dropout)
    return table, len(stamps)


def _plot(path: Path, t, truth_theta, truth_grf, rows, dropout) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax1.plot(t, np.degrees(truth_theta), 'k', lw=2, label='truth')
    ax2.plot(t, truth_grf, 'k', lw=2, label='truth')
    for label, est in rows.items():
        ax1.plot(t, np.degrees(est[:, 0]), lw=1, label=label)
        ax2.plot(t, est[:, 1], lw=1, label=label)
    for ax in (ax1, ax2):
        ax.fill_between(t, 0, 1, where=dropout, color='0.85', transform=ax.get_xaxis_transform(),
                        label='force sensor off')
        ax.grid(alpha=0.3)
    ax1.set_ylabel('ankle angle [deg]')
    ax2.set_ylabel('vertical GRF [N]')
    ax2.set_xlabel('time [s]')
    ax1.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='ankle_demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default='out/demo', help='output folder (default out/demo)')
    parser.add_argument('--duration', type=float, default=20.0, help='walk duration [s]')
    parser.add_argument('--speed', type=float, default=3.0, help='walking speed [km/h]')
    parser.add_argument('--subject', type=int, default=3, help='cohort subject index')
    parser.add_argument('--rate', type=float, default=200.0, help='sensor rate [Hz]')
    args = parser.parse_args(argv)
    out = Path(args.out)
    stamp = time.strftime('%Y%m%d-%H%M%S')
    out = out / stamp
    out.mkdir(parents=True, exist_ok=False)
    try:
        bag = run_pipeline(out, args.duration, args.speed, args.subject, args.rate)
        table, n = score(bag, out)
    except (DemoError, ValueError, OSError) as err:
        print(f'ankle_demo: error: {err}', file=sys.stderr)
        return 1
    print(f'\nrecorded {bag} ({n} IMU samples); scored after a 2 s warm-up, normalized RMSE in % of '
          f'the true range (no calibration; subject {args.subject} of the paper cohort, whose other '
          'trials the shipped LSTM was trained on: unseen subjects are in docs/results.md)\n')
    print('| estimator | estimates | ankle offset-free | ankle raw | GRF sensor on | GRF sensor off | GRF R² |')
    print('|---|---|---|---|---|---|---|')
    for label, count, th_off, th_raw, f_on, f_off, r2 in table:
        print(f'| {label} | {count} | {th_off:.2f} | {th_raw:.2f} | {f_on:.2f} | {f_off:.2f} | {r2:.3f} |')
    print(f'\nplot: {out / "demo.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

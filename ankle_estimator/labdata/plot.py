"""A figure of one imported bag against its source files, to look at an import:
``python -m ankle_estimator.labdata.plot BAG PNG`` (the sidecar ``BAG.json`` must be beside it).

Panels: ankle angle (bag truth; the source IK's angle and the knee's), ankle angular velocity
(/imu gyro vs d/dt of the truth), vertical GRF / body weight (/grf vs the raw plates or
OpenSim loads), r_COP = -torque.y / force.z (REP 103), /imu acc_z, and the EMG when the bag has it.
"""
import sys
from pathlib import Path

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.io.bags import read_sensor_bag, read_sidecar
from ankle_estimator.labdata import readers


def _source_curves(sidecar: dict) -> dict:
    """Raw source signals for comparison: ``name -> (t [s, bag time], values)``."""
    t0 = sidecar['source_start_s']
    side = sidecar['side'][0]
    out = {}
    for path in map(Path, sidecar['source_files']):
        rec = readers.read(path)
        if rec.angles is not None and f'ankle_angle_{side}' in rec.angles.angles:
            out['IK ankle'] = (rec.angles.t - t0, np.degrees(rec.angles.angles[f'ankle_angle_{side}']))
        if rec.plates is not None:
            for i, plate in enumerate(rec.plates.plates):
                out[f'plate {i + 1}'] = (rec.plates.t - t0, plate.force[:, 2])
        if rec.foot_loads is not None and sidecar['side'] in rec.foot_loads.force:
            out['OpenSim GRF'] = (rec.foot_loads.t - t0, rec.foot_loads.force[sidecar['side']][:, 2])
    return out


def plot_bag(bag, png, dpi: int = 100) -> Path:
    """Write the figure of ``bag`` (module doc) to ``png``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    bag = Path(bag)
    sidecar = read_sidecar(bag)
    data = read_sensor_bag(bag)
    t0 = data.imu.stamp_ns[0]

    def tt(series):
        return (series.stamp_ns - t0) / 1e9

    weight = sidecar['body_mass_kg'] * c.G
    curves = _source_curves(sidecar)
    emg = data.get(c.EMG)
    rows = 5 + (emg is not None)
    fig, ax = plt.subplots(rows, 1, figsize=(8, 1.7 * rows), sharex=True)
    truth, imu = data.get(c.ANKLE_TRUTH), data.imu
    ax[0].plot(tt(truth), np.degrees(truth['theta']), '.', ms=2, label='truth θ')
    if 'IK ankle' in curves:
        ax[0].plot(*curves['IK ankle'], 'k--', lw=1, label='source IK')
    knee = data.get(c.KNEE)
    if knee is not None:
        ax[0].plot(tt(knee), np.degrees(knee['position']), '.', ms=1, color='tab:green', label='/knee')
    ax[0].set_ylabel('angle [deg]')
    ax[1].plot(tt(imu), imu['gyro_y'], lw=1, label='/imu gyro_y')
    ax[1].plot(tt(truth), truth['theta_dot'], '.', ms=1.5, label='truth θ̇')
    ax[1].set_ylabel('[rad/s]')
    grf, grf_truth = data.get(c.GRF), data.get(c.GRF_TRUTH)
    for name, (ts, fz) in curves.items():
        if name.startswith(('plate', 'OpenSim')):
            ax[2].plot(ts, fz / weight, color='0.7', lw=0.8)
    if grf is not None:
        ax[2].plot(tt(grf), grf['force_z'] / weight, '.', ms=2, label='/grf F_z')
        loaded = grf['force_z'] > 0.05 * weight
        ax[3].plot(tt(grf)[loaded], c.GRF_TORQUE_Y_SIGN * grf['torque_y'][loaded]
                   / grf['force_z'][loaded], '.', ms=2)
    if grf_truth is not None:
        ax[2].plot(tt(grf_truth), np.full(len(grf_truth), -0.1), '|', ms=3, color='tab:red',
                   label='truth valid')
    ax[2].set_ylabel('F_z / BW')
    ax[3].set_ylabel('r_COP [m]')
    ax[4].plot(tt(imu), imu['acc_z'], lw=1)
    ax[4].axhline(c.G, color='0.6', lw=0.8)
    ax[4].set_ylabel('acc_z [m/s²]')
    if emg is not None:
        ax[5].plot(tt(emg), emg['data'], lw=1, label=list(c.EMG_MUSCLES))
        ax[5].set_ylabel('EMG [peak]')
    for a in ax:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=6, loc='upper right', ncol=4)
        a.grid(alpha=0.3)
    ax[0].set_xlim(0, sidecar['duration_s'])
    ax[-1].set_xlabel('time [s]')
    fig.suptitle(f'{sidecar["bag"]}: {sidecar["task"]} {sidecar["speed_kmh"]:.1f} km/h, '
                 f'{sidecar["body_mass_kg"]:.1f} kg', fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=dpi)
    plt.close(fig)
    return Path(png)


if __name__ == '__main__':
    if len(sys.argv) != 3:
        sys.exit('usage: python -m ankle_estimator.labdata.plot BAG PNG')
    print(plot_bag(sys.argv[1], sys.argv[2]))

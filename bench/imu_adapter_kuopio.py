"""The IMU adapter (ankle_estimator.core.imu_adapter) on the real Xsens recording of Kuopio,
against its motion capture.

    .venv/bin/ankle_import ../shared/real-gait/kuopio --out /tmp/kuopio
    .venv/bin/python bench/imu_adapter_kuopio.py ../shared/real-gait/kuopio /tmp/kuopio/kuopio_01_l_comf_01

The foot (00B42D48) and shank (00B42DAE) MTw sensors of the right leg are fed sample by sample
to :class:`~ankle_estimator.core.imu_adapter.ImuAdapter` as a device's driver would publish
them (body-frame gyro and specific force, with or without orientation). Their mountings are
what an installer would measure once: from the first ``--standing`` seconds of quiet standing,
the segment's z = the sensor's up (its orientation), y = the leg's left-pointing mediolateral
axis (the principal axis of the shank's horizontal rotation while walking, as the importer
finds it), x = y cross z. The reference is the importer's bag: the ankle rate of the motion
capture (``/ankle/ground_truth`` velocity, where the markers are valid) and the pelvis IMU's
vertical specific force (``/imu`` acc_z), with the shank at the same instant.
"""
import argparse
from pathlib import Path

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.core.metrics import nrmse_pct, rmse
from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
from ankle_estimator.labdata import xsens
from ankle_estimator.labdata.build import MARKER_CUTOFF_HZ
from ankle_estimator.labdata.imu import adapter_signals
from ankle_estimator.labdata.signals import lowpass

FOOT, SHANK = '00B42D48', '00B42DAE'


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('xsens_dir')
    p.add_argument('imported_bag')
    p.add_argument('--standing', type=float, default=1.5, help='quiet standing at the start [s]')
    args = p.parse_args(argv)
    files = {f.stem.rsplit('_', 1)[-1]: f for f in Path(args.xsens_dir).glob('*.txt')}
    foot, shank = (xsens.read(files[d]).imus[d] for d in (FOOT, SHANK))
    bag = read_sensor_bag(args.imported_bag, truth=True)
    ref = align_to_imu(bag)
    t_ref = (ref.stamp_ns - ref.stamp_ns[0]) * 1e-9
    valid = ref.present[c.ANKLE_TRUTH] & np.isfinite(ref.values['theta_dot'])
    truth = ref.values['theta_dot']
    print(f'Kuopio l_comf_01, right leg, foot {FOOT} - shank {SHANK}, 100 Hz; reference: motion '
          f'capture, {valid.sum()} samples at 200 Hz ({valid.sum() / 200:.2f} s); raw, and low-passed '
          f'at {MARKER_CUTOFF_HZ:g} Hz like the markers')
    pelvis = ref.values['acc_z']

    def report(label, rate, acc=None):
        for smooth in (False, True):
            r = lowpass(rate, 200.0, MARKER_CUTOFF_HZ) if smooth else rate
            line = (f'  {label + (" (low-passed)" if smooth else ""):50s} ankle rate RMSE '
                    f'{rmse(truth, r, valid):.3f} rad/s ({nrmse_pct(truth[valid], r[valid]):.1f} % '
                    f'of range), r = {np.corrcoef(truth[valid], r[valid])[0, 1]:.3f}')
            if acc is not None:
                a = lowpass(acc, 200.0, MARKER_CUTOFF_HZ) if smooth else acc
                p_ = lowpass(pelvis, 200.0, MARKER_CUTOFF_HZ) if smooth else pelvis
                line += (f'; vertical specific force vs the pelvis IMU RMSE {rmse(p_, a):.2f} '
                         f'm/s^2, r = {np.corrcoef(p_, a)[0, 1]:.3f}')
            print(line)
    report('importer (orientations, offline axis)', ref.values['gyro_y'])
    for with_orientation in (True, False):
        rate, acc = adapter_signals(foot, shank, t_ref, args.standing, with_orientation)
        print(f'  standing: vertical specific force {np.nanmean(acc[t_ref < args.standing]):.2f} m/s^2')
        report('adapter, ' + ('shank orientation' if with_orientation else 'gravity estimate'),
               rate, acc)


if __name__ == '__main__':
    main()

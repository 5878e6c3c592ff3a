"""Xsens MT Manager text export reader (``// ``-comment header, tab-separated columns).

Needs ``PacketCounter``, ``Acc_X..Z`` [m/s^2, specific force], ``Gyr_X..Z`` [rad/s] (sensor
frame) and the orientation as ``Mat[i][j]`` (the sensor-to-earth rotation, ``v_earth = R
v_sensor``, earth = the ``Coordinate system`` of the header: ENU, or NED turned into ENU).
Time is ``(PacketCounter - first) / rate`` [s] (the counter unwrapped at 65536; ``SampleTimeFine``
may be NaN and is not used); the rate is the header's ``Update Rate``/``Sample rate`` if it has
one, else MTw's 100 Hz. The device id is the header's ``DeviceId`` (else the file name's last
``_`` part).
"""
import io
import re
from pathlib import Path

import numpy as np

from ankle_estimator.labdata.recording import ImuStream, LabDataError, Recording

DEFAULT_RATE_HZ = 100.0
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_RATE = re.compile(r'(?:update|sample|output)\s*rate\s*[:=]\s*([0-9.]+)', re.I)


def detect(path: Path) -> bool:
    """An MT Manager export: a text file whose header has ``// `` lines then ``PacketCounter``."""
    try:
        with path.open('rt', errors='replace') as f:
            for _, line in zip(range(100), f):
                if line.startswith('PacketCounter'):
                    return True
                if not line.startswith('//'):
                    return False
    except OSError:
        return False
    return False


def read(path: Path) -> Recording:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise LabDataError(f'{path}: unreadable ({" ".join(str(err).split())})') from None
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith('PacketCounter')), None)
    if start is None:
        raise LabDataError(f'{path}: no PacketCounter column line (not an MT Manager export)')
    header, columns = lines[:start], lines[start].split('\t')
    need = (['PacketCounter'] + [f'Acc_{a}' for a in 'XYZ'] + [f'Gyr_{a}' for a in 'XYZ']
            + [f'Mat[{i}][{j}]' for i in (1, 2, 3) for j in (1, 2, 3)])
    missing = [c for c in need if c not in columns]
    if missing:
        raise LabDataError(f'{path}: missing columns {missing}')
    try:
        data = np.loadtxt(io.StringIO('\n'.join(lines[start + 1:])), delimiter='\t', ndmin=2)
    except ValueError as err:
        raise LabDataError(f'{path}: corrupt data rows ({" ".join(str(err).split())})') from None
    if data.shape[0] < 2 or data.shape[1] != len(columns):
        raise LabDataError(f'{path}: {data.shape[0]} rows of {data.shape[1]} values for '
                           f'{len(columns)} columns (truncated?)')
    col = {c: data[:, i] for i, c in enumerate(columns)}
    rate = next((float(m.group(1)) for h in header if (m := _RATE.search(h))), DEFAULT_RATE_HZ)
    counter = np.unwrap(col['PacketCounter'], period=65536)
    rotation = np.stack([np.stack([col[f'Mat[{i}][{j}]'] for j in (1, 2, 3)], axis=-1)
                         for i in (1, 2, 3)], axis=-2)
    if any('NED' in h for h in header if 'coordinate' in h.lower()):
        rotation = _NED_TO_ENU @ rotation
    device = next((h.split(':', 1)[1].strip() for h in header if 'DeviceId' in h),
                  path.stem.rsplit('_', 1)[-1])
    imu = ImuStream(t=(counter - counter[0]) / rate,
                    acc=np.stack([col[f'Acc_{a}'] for a in 'XYZ'], axis=1),
                    gyro=np.stack([col[f'Gyr_{a}'] for a in 'XYZ'], axis=1),
                    rotation=rotation, device_id=device)
    return Recording(files=[path], imus={device: imu})

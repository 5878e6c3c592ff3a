"""OpenSim storage reader: ``.mot`` / ``.sto``, plain or gzip-compressed.

A header ends with ``endheader``; the next line names the tab-separated columns, the first
being ``time`` [s]. Two kinds of file are recognised by their columns:

* inverse kinematics (coordinates): rotational coordinates in degrees when the header says
  ``inDegrees=yes`` or, as in SIMM-style headers without that line, says nothing; radians with
  ``inDegrees=no``. Columns ``NAME_tx/_ty/_tz`` other than the pelvis are marker positions
  (as IK writes them with ``otherdata``) [m], turned from OpenSim's y-up ground into the z-up
  lab frame; the pelvis translations are dropped.
* external loads (GRF): ``<prefix>ground_force_v{x,y,z}`` [N] and ``..._p{x,y,z}`` [m] per foot,
  the foot told by an ``R_``/``L_`` prefix or an ``_r_``/``_l_`` part of the name.
"""
import gzip
import io
import re
from pathlib import Path

import numpy as np

from ankle_estimator.labdata.recording import FootLoads, JointAngles, LabDataError, Markers, Recording

_GRF_COLUMN = re.compile(r'^(?P<prefix>.*?)ground_force_(?P<part>.*?)_?(?P<kind>[vp])(?P<axis>[xyz])$')


def _opener(path: Path):
    return gzip.open if path.name.endswith('.gz') else open


def detect(path: Path) -> bool:
    """An OpenSim storage: the name ends in .mot/.sto (optionally .gz) and it has ``endheader``."""
    name = path.name.lower().removesuffix('.gz')
    if not name.endswith(('.mot', '.sto')):
        return False
    try:
        with _opener(path)(path, 'rt', errors='replace') as f:
            return any(line.strip().lower() == 'endheader' for _, line in zip(range(200), f))
    except (OSError, EOFError):
        return False


def read_table(path: Path):
    """The header lines and ``{column: (n,) array}`` of an OpenSim storage file."""
    try:
        with _opener(path)(path, 'rt') as f:
            text = f.read()
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise LabDataError(f'{path}: unreadable ({" ".join(str(err).split())})') from None
    lines = text.splitlines()
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == 'endheader'), None)
    if end is None or end + 1 >= len(lines):
        raise LabDataError(f'{path}: no "endheader" line followed by column names')
    columns = [c.strip() for c in lines[end + 1].split('\t') if c.strip()]
    try:
        data = np.loadtxt(io.StringIO('\n'.join(lines[end + 2:])), ndmin=2)
    except ValueError as err:
        raise LabDataError(f'{path}: corrupt data rows ({" ".join(str(err).split())})') from None
    if data.shape[0] < 2 or data.shape[1] != len(columns) or columns[0].lower() != 'time':
        raise LabDataError(f'{path}: {data.shape[0]} rows of {data.shape[1]} values for '
                           f'{len(columns)} columns (truncated or not a time table)')
    return lines[:end], {c: data[:, i] for i, c in enumerate(columns)}


def to_lab(x, y, z) -> np.ndarray:
    """OpenSim ground (x forward, y up, z right) -> lab (x forward, y left, z up), ``(n, 3)``."""
    return np.stack([x, -z, y], axis=-1)


def read(path: Path) -> Recording:
    header, table = read_table(path)
    t = table.pop('time')
    if any(_GRF_COLUMN.match(c) for c in table):
        return Recording(files=[path], foot_loads=_foot_loads(path, t, table))
    in_degrees = not any(re.sub(r'\s', '', h).lower() == 'indegrees=no' for h in header)
    scale = np.pi / 180.0 if in_degrees else 1.0
    translation = re.compile(r'^(.*)_t[xyz]$')
    markers = sorted({m.group(1) for c in table if (m := translation.match(c))} - {'pelvis'})
    xyz = {m: to_lab(table[f'{m}_tx'], table[f'{m}_ty'], table[f'{m}_tz']) for m in markers
           if all(f'{m}_t{a}' in table for a in 'xyz')}
    angles = {c: v * scale for c, v in table.items() if not translation.match(c)}
    return Recording(files=[path], angles=JointAngles(t, angles),
                     markers=Markers(t, xyz) if xyz else None)


def _side(prefix: str, part: str) -> str:
    name = f'_{prefix}{part}_'.lower()
    if name.startswith(('_r_', '_right')) or '_r_' in name:
        return 'right'
    if name.startswith(('_l_', '_left')) or '_l_' in name:
        return 'left'
    return ''


def _foot_loads(path: Path, t: np.ndarray, table: dict) -> FootLoads:
    groups = {}
    for column, values in table.items():
        m = _GRF_COLUMN.match(column)
        if m:
            side = _side(m['prefix'], m['part'])
            if not side:
                raise LabDataError(f'{path}: cannot tell which foot column {column} belongs to '
                                   '(expected an R_/L_ prefix or _r_/_l_ in the name)')
            groups.setdefault(side, {})[m['kind'] + m['axis']] = values
    force, cop = {}, {}
    for side, cols in groups.items():
        missing = [k for k in ('vx', 'vy', 'vz', 'px', 'py', 'pz') if k not in cols]
        if missing:
            raise LabDataError(f'{path}: {side} foot GRF lacks columns {missing}')
        force[side] = to_lab(cols['vx'], cols['vy'], cols['vz'])
        cop[side] = to_lab(cols['px'], cols['py'], cols['pz'])
    return FootLoads(t, force, cop)

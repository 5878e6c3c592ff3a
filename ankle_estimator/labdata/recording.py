"""What a reader returns: the streams of one lab file, each on its own time base, in SI units.

Positions are in a lab frame with **z up** [m] (C3D files are taken as z-up; OpenSim's y-up
ground is turned into it: ``(x, y, z)_osim -> (x, -z, y)``). Times are [s] from the start of the
capture (C3D frame 1, OpenSim's ``time`` column, the first Xsens packet). A value that was not
measured is NaN. Readers fill only what their file holds; :func:`merge` puts the files of one
trial together.
"""
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np


#: Warnings of the import (a topic left out, a plate skipped): one line each, printed by the CLI.
log = logging.getLogger('ankle_import')


class LabDataError(ValueError):
    """An expected import problem; the message starts with the file it is about."""


@dataclass
class Markers:
    """Marker trajectories: ``xyz[name]`` is ``(n, 3)`` [m], NaN where the marker was not seen."""
    t: np.ndarray
    xyz: dict


@dataclass
class Plate:
    """One force plate: the ground reaction force on the body [N] and its centre of pressure [m]
    in the lab frame (COP NaN while unloaded), and the plate's surface corners ``(4, 3)`` [m]."""
    force: np.ndarray
    cop: np.ndarray
    corners: np.ndarray


@dataclass
class ForcePlates:
    t: np.ndarray
    plates: list
    loaded_threshold_n: float    # a plate carries a foot while its vertical force exceeds this [N]


@dataclass
class FootLoads:
    """GRF already split per foot (OpenSim external loads): ``force[side]`` ``(n, 3)`` [N] on the
    body, ``cop[side]`` ``(n, 3)`` [m], ``side`` in ``('right', 'left')``."""
    t: np.ndarray
    force: dict
    cop: dict


@dataclass
class Analogs:
    """Analog channels other than force plates (EMG): ``channels[label]`` [V], own rate."""
    t: np.ndarray
    rate_hz: float
    channels: dict


@dataclass
class JointAngles:
    """OpenSim coordinates: ``angles[name]`` [rad] (translations [m] are not kept)."""
    t: np.ndarray
    angles: dict


@dataclass
class ImuStream:
    """One inertial sensor: specific force ``acc`` and ``gyro`` in the sensor frame
    ``(n, 3)`` [m/s^2, rad/s], ``rotation`` ``(n, 3, 3)`` sensor -> a z-up earth frame."""
    t: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    rotation: np.ndarray
    device_id: str


@dataclass
class Event:
    time: float      # [s]
    label: str       # e.g. 'Foot Strike'
    context: str     # e.g. 'Right'


@dataclass
class Recording:
    """Everything read from the files of one trial."""
    files: list
    markers: Optional[Markers] = None
    plates: Optional[ForcePlates] = None
    foot_loads: Optional[FootLoads] = None
    analogs: Optional[Analogs] = None
    angles: Optional[JointAngles] = None
    imus: dict = field(default_factory=dict)      # device id -> ImuStream
    events: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)      # e.g. 'subject', 'body_mass_kg', 'processing'

    def file_of(self, kind: str) -> Path:
        """The file that gave the ``kind`` stream (for error messages)."""
        return Path(self.meta.get('source', {}).get(kind, self.files[0]))


_STREAMS = ('markers', 'plates', 'foot_loads', 'analogs', 'angles')


def merge(recordings: list) -> Recording:
    """One :class:`Recording` of several files (the first file providing a stream wins; the
    marker sets of an IK file and a C3D are not mixed: the C3D's, read first, win)."""
    out = Recording(files=[f for r in recordings for f in r.files])
    sources = {}
    for rec in recordings:
        for name in _STREAMS:
            if getattr(out, name) is None and getattr(rec, name) is not None:
                setattr(out, name, getattr(rec, name))
                sources[name] = str(rec.files[0])
        for device, imu in rec.imus.items():
            out.imus.setdefault(device, imu)
            sources.setdefault('imu', str(rec.files[0]))
        out.events.extend(rec.events)
        for key, value in rec.meta.items():
            out.meta.setdefault(key, value)
    out.meta['source'] = sources
    return out

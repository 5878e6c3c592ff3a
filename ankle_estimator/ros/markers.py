"""Geometry of the sagittal leg drawing (thigh, shank, foot and the GRF arrow), no ROS.

Drawn in the shank (ankle) frame, x forward, z up along the shank, ankle joint at the origin:
the shank goes up to the knee; the thigh leans forward from the knee by the knee flexion (90 deg
= horizontal, as when sitting); the foot is a triangle ankle-heel-toe rotated by the ankle angle
theta (dorsiflexion positive lifts the toe). The GRF arrow starts at the centre of pressure on
the sole, ``r_cop = M / F_z`` ahead of the ankle (M the GRF moment about the ankle, dorsiflexing
positive, which the estimated ankle torque balances: M ~ -torque), and points along +z with a length
proportional to F_z. Segment lengths are fractions of the body height (Winter, *Biomechanics and
Motor Control of Human Movement*, 4th ed., 2009, Fig. 4.1): thigh 0.245 H, shank 0.246 H, foot
length 0.152 H, ankle height 0.039 H; the heel is placed a quarter of the foot length behind the
ankle.
"""
from dataclasses import dataclass
import math
from typing import Dict, Optional, Tuple

import numpy as np

MIN_LOAD_N = 20.0          # below this F_z the centre of pressure is undefined (foot unloaded)
ARROW_M_PER_N = 0.0004     # GRF arrow length per newton [m/N] (800 N -> 0.32 m)


@dataclass(frozen=True)
class LegGeometry:
    """Segment lengths [m]."""
    thigh: float
    shank: float
    foot: float
    ankle_height: float
    heel_back: float

    @classmethod
    def from_height(cls, height_m: float) -> 'LegGeometry':
        foot = 0.152 * height_m
        return cls(thigh=0.245 * height_m, shank=0.246 * height_m, foot=foot,
                   ankle_height=0.039 * height_m, heel_back=0.25 * foot)


def _rotate(theta: float, x: float, z: float) -> Tuple[float, float]:
    """(x, z) rotated by theta [rad] in the sagittal plane, x toward z (toe up for theta > 0)."""
    c, s = math.cos(theta), math.sin(theta)
    return c * x - s * z, s * x + c * z


def centre_of_pressure(torque: float, grf_z: float) -> Optional[float]:
    """Lever arm r_COP = torque / F_z [m] ahead of the ankle, None while unloaded; ``torque``
    the GRF moment about the ankle [N m], dorsiflexing positive."""
    if not (math.isfinite(torque) and math.isfinite(grf_z)) or grf_z < MIN_LOAD_N:
        return None
    return torque / grf_z


def leg_points(theta: float, knee: float, geometry: LegGeometry) -> Dict[str, np.ndarray]:
    """Polyline vertices, each an (n, 3) array of (x, y=0, z) [m]: 'thigh' (knee, hip),
    'shank' (ankle, knee), 'foot' (ankle, heel, toe, ankle). ``theta`` ankle angle [rad],
    ``knee`` knee flexion [rad]."""
    g = geometry
    knee_pt = (0.0, g.shank)
    hip = (knee_pt[0] + g.thigh * math.sin(knee), knee_pt[1] + g.thigh * math.cos(knee))
    heel = _rotate(theta, -g.heel_back, -g.ankle_height)
    toe = _rotate(theta, g.foot - g.heel_back, -g.ankle_height)

    def poly(*pts):
        return np.array([(x, 0.0, z) for x, z in pts])
    return {'thigh': poly(knee_pt, hip), 'shank': poly((0.0, 0.0), knee_pt),
            'foot': poly((0.0, 0.0), heel, toe, (0.0, 0.0))}


def grf_arrow(theta: float, r_cop: float, grf_z: float,
              geometry: LegGeometry) -> Tuple[np.ndarray, np.ndarray]:
    """(start, end) [m] of the GRF arrow: from the centre of pressure on the sole (``r_cop`` [m]
    ahead of the ankle, clipped to the foot) upward, ``ARROW_M_PER_N * grf_z`` long."""
    g = geometry
    r = min(max(r_cop, -g.heel_back), g.foot - g.heel_back)
    x, z = _rotate(theta, r, -g.ankle_height)
    return np.array([x, 0.0, z]), np.array([x, 0.0, z + ARROW_M_PER_N * grf_z])

"""Leg landmarks and sagittal joint angles from markers.

Landmarks of one leg (side prefix ``S`` = ``R``/``L``), the first rule whose markers exist wins:

* ankle: midpoint of the malleoli ``S_FAL``/``S_TAM`` (ISB) or ``SLMAL``/``SMMAL``; else the
  SCoRE ankle centre of a Vicon cluster model (below); else estimated in the foot from the heel
  and toe markers (:data:`ANKLE_IN_FOOT`).
* knee: midpoint of the epicondyles ``S_FLE``/``S_FME``; else the SCoRE knee centre.
* hip: the greater trochanter ``S_FTC``; else the SCoRE hip centre.
* heel, toe: ``S_FCC``, ``S_FM2`` (or the midpoint of ``S_FM1``/``S_FM5``); ``SCAL``, ``STOE``;
  else the foot cluster's markers with the smallest and largest local x.

Vicon cluster models (``PROCESSING`` parameters ``<SEG><k>__<SEG>_OCST_X/Y/Z``: marker ``k`` of
segment ``SEG`` in its cluster frame, and ``<SEG>__<OTHER>_SCORE_X/Y/Z``: the joint centre with
``OTHER`` in that frame): every frame's cluster pose is the least-squares rigid fit (Kabsch) of
the cluster's visible markers (at least 3), in the cluster's own length unit (mm or m, found from
the marker distances).

Angles are sagittal: with ``f`` the walking direction (horizontal) and ``z`` up, a segment
vector ``v`` has the pitch ``atan2(v.z, v.f)`` (forward-pointing parts rotating up = positive,
i.e. a rotation about the body's right-pointing axis). Ankle = pitch(heel->toe) - pitch(ankle->knee)
+ pi/2 (0 with the shank vertical and the heel-toe line level; dorsiflexion positive); knee
flexion = pitch(knee->hip) - pitch(ankle->knee) (0 straight, flexion positive). The constant offset
of the marker ankle angle (the heel-toe line is not the sole) is set by the caller.
"""
import re

import numpy as np

#: Ankle centre in the foot's sagittal frame when only heel and toe markers exist: ``a`` along
#: heel->toe and ``b`` up from that line, in foot lengths (Hamner 2013 subject03's malleoli
#: over its RCAL/RTOE markers: a = 0.29 +- 0.02, b = 0.19 +- 0.01 over 4 trials).
ANKLE_IN_FOOT = (0.29, 0.19)
PROGRESSION_MIN_M = 0.5      # the pelvis must travel this far to give the walking direction [m]
_PELVIS = (('L_IAS', 'R_IAS', 'L_IPS', 'R_IPS'), ('LASI', 'RASI', 'LPSI', 'RPSI'))


class Landmarks:
    """Landmark trajectories ``(n, 3)`` [m] of one leg (None where a rule found nothing) and the
    rule each came from (``how``)."""

    def __init__(self, markers, side: str, processing: dict):
        self.t = markers.t
        self._xyz = {name.upper(): xyz for name, xyz in markers.xyz.items()}
        self._processing = {k.upper(): v for k, v in (processing or {}).items()}
        self.s = 'R' if side == 'right' else 'L'
        self.how = {}
        self.heel, self.toe = self._foot()
        self.knee = self._pick('knee', [('mid', f'{self.s}_FLE', f'{self.s}_FME')],
                               ('TIBIA', 'FEMUR'))
        self.hip = self._pick('hip', [('one', f'{self.s}_FTC')], ('FEMUR', 'PELVIS'))
        self.ankle = self._pick('ankle', [('mid', f'{self.s}_FAL', f'{self.s}_TAM'),
                                          ('mid', f'{self.s}LMAL', f'{self.s}MMAL')],
                                ('TIBIA', 'FOOT'))
        if self.ankle is None and self.heel is not None:
            self.ankle = ankle_from_foot(self.heel, self.toe, progression(markers))
            self.how['ankle'] = f'estimated from heel and toe, ANKLE_IN_FOOT={ANKLE_IN_FOOT}'

    def describe(self, *which: str) -> str:
        """The rules used, e.g. ``'ankle R_FAL+R_TAM, knee R_FLE+R_FME'`` (all, or ``which``)."""
        return ', '.join(f'{k} {v}' for k, v in self.how.items() if not which or k in which)

    def _get(self, name: str):
        return self._xyz.get(name.upper())

    def _rule(self, rule):
        kind, *names = rule
        xyz = [self._get(n) for n in names]
        if any(x is None for x in xyz):
            return None
        return xyz[0] if kind == 'one' else 0.5 * (xyz[0] + xyz[1])

    def _pick(self, what: str, rules: list, score):
        for rule in rules:
            xyz = self._rule(rule)
            if xyz is not None:
                self.how[what] = '+'.join(rule[1:])
                return xyz
        seg, other = score
        seg, other = self.s + seg, (other if other == 'PELVIS' else self.s + other)
        xyz = self._score(seg, other)
        if xyz is not None:
            self.how[what] = f'SCoRE {seg}__{other} (cluster {seg})'
        return xyz

    def _cluster(self, seg: str):
        """``(names, local (k, 3))`` of segment ``seg``'s cluster, or None."""
        pattern = re.compile(rf'^{seg}(\d+)__{seg}_OCST_X$')
        names, local = [], []
        for key in sorted(self._processing):
            m = pattern.match(key)
            name = f'{seg}{m.group(1)}' if m else None
            keys = [f'{name}__{seg}_OCST_{a}' for a in 'XYZ']
            if m and name in self._xyz and all(k in self._processing for k in keys):
                names.append(name)
                local.append([self._processing[k] for k in keys])
        return (names, np.array(local)) if len(names) >= 3 else None

    def _score(self, seg: str, other: str):
        keys = [f'{seg}__{other}_SCORE_{a}' for a in 'XYZ']
        cluster = self._cluster(seg)
        if cluster is None or not all(k in self._processing for k in keys):
            return None
        names, local = cluster
        point = np.array([self._processing[k] for k in keys])
        return rigid_fit(local, np.stack([self._xyz[n] for n in names], axis=1), point)

    def _foot(self):
        s = self.s
        for heel, toe in ((f'{s}_FCC', f'{s}_FM2'), (f'{s}CAL', f'{s}TOE'), (f'{s}HEE', f'{s}TOE')):
            if self._get(heel) is not None and self._get(toe) is not None:
                self.how['foot'] = f'{heel}->{toe}'
                return self._get(heel), self._get(toe)
        if all(self._get(f'{s}_{n}') is not None for n in ('FCC', 'FM1', 'FM5')):
            self.how['foot'] = f'{s}_FCC->mid({s}_FM1,{s}_FM5)'
            return self._get(f'{s}_FCC'), 0.5 * (self._get(f'{s}_FM1') + self._get(f'{s}_FM5'))
        cluster = self._cluster(f'{s}FOOT')
        if cluster is not None:
            names, local = cluster
            heel, toe = names[int(np.argmin(local[:, 0]))], names[int(np.argmax(local[:, 0]))]
            self.how['foot'] = f'{heel}->{toe} (foot cluster x axis)'
            return self._xyz[heel], self._xyz[toe]
        return None, None


def rigid_fit(local: np.ndarray, seen: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``point`` (cluster frame, cluster units) in the lab [m] at every frame: the rigid
    transform that best maps the cluster's ``local (k, 3)`` markers onto ``seen (n, k, 3)`` [m]
    (NaN = not seen; NaN where fewer than 3 are seen)."""
    pairs = np.array([(i, j) for i in range(len(local)) for j in range(i + 1, len(local))])
    lab_d = np.linalg.norm(seen[:, pairs[:, 0]] - seen[:, pairs[:, 1]], axis=-1)
    local_d = np.linalg.norm(local[pairs[:, 0]] - local[pairs[:, 1]], axis=-1)
    unit = 10.0 ** np.round(np.log10(np.nanmedian(lab_d / local_d)))      # mm -> m: 1e-3
    local, point = local * unit, point * unit
    w = np.isfinite(seen).all(axis=-1).astype(float)                      # (n, k)
    x = np.nan_to_num(seen)
    count = w.sum(axis=1, keepdims=True)
    cx = (w[..., None] * x).sum(axis=1) / np.maximum(count, 1)
    cl = (w[..., None] * local).sum(axis=1) / np.maximum(count, 1)
    h = np.einsum('nk,nki,nkj->nij', w, local[None] - cl[:, None], x - cx[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.transpose(vt, (0, 2, 1)) @ np.transpose(u, (0, 2, 1))))
    fix = np.stack([np.ones_like(d), np.ones_like(d), d], axis=1)
    rot = np.transpose(vt, (0, 2, 1)) @ (fix[:, :, None] * np.transpose(u, (0, 2, 1)))
    out = np.einsum('nij,nj->ni', rot, point[None] - cl) + cx
    out[count[:, 0] < 3] = np.nan
    return out


def pelvis_centre(markers):
    """Mean of the four pelvis landmarks (ISB or Plug-in Gait names), else of the cluster markers
    ``Pelvis<k>``; ``(None, '')`` when there are none."""
    xyz = {name.upper(): v for name, v in markers.xyz.items()}
    for names in _PELVIS:
        if all(n.upper() in xyz for n in names):
            return np.mean([xyz[n.upper()] for n in names], axis=0), '+'.join(names)
    cluster = sorted(n for n in xyz if re.fullmatch(r'PELVIS\d+', n))
    if cluster:
        return np.mean([xyz[n] for n in cluster], axis=0), '+'.join(cluster)
    return None, ''


def progression(markers) -> np.ndarray:
    """Unit horizontal walking direction in the lab: the pelvis' (else all markers') horizontal
    travel when it exceeds :data:`PROGRESSION_MIN_M` (overground), else the lab x axis (a
    treadmill's belt direction, as OpenSim's and most labs' x)."""
    centre, _ = pelvis_centre(markers)
    if centre is None:
        centre = np.nanmean(np.stack(list(markers.xyz.values())), axis=0)
    seen = np.flatnonzero(np.isfinite(centre).all(axis=1))
    if len(seen) >= 2:
        travel = centre[seen[-1], :2] - centre[seen[0], :2]
        if np.linalg.norm(travel) > PROGRESSION_MIN_M:
            return np.array([*travel / np.linalg.norm(travel), 0.0])
    return np.array([1.0, 0.0, 0.0])


def pitch(v: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Sagittal angle [rad] of vectors ``v (n, 3)`` above the forward direction, unwrapped."""
    angle = np.arctan2(v[:, 2], v @ forward)
    ok = np.isfinite(angle)
    angle[ok] = np.unwrap(angle[ok])
    return angle


def ankle_from_foot(heel: np.ndarray, toe: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """The ankle centre placed by :data:`ANKLE_IN_FOOT` in the sagittal plane of the heel->toe
    line (lateral position: the heel's) [m]."""
    a, b = ANKLE_IN_FOOT
    v = toe - heel
    along = np.stack([v @ forward, v[:, 2]], axis=1)
    up = np.stack([-along[:, 1], along[:, 0]], axis=1)
    fz = a * along + b * up
    return heel + fz[:, :1] * forward + fz[:, 1:] * np.array([0.0, 0.0, 1.0])


def marker_angles(marks: Landmarks, forward: np.ndarray) -> dict:
    """Sagittal ankle (raw offset) and knee flexion [rad] at the marker frames; a joint whose
    landmarks are missing is absent."""
    out = {}
    if marks.ankle is not None and marks.knee is not None:
        shank = pitch(marks.knee - marks.ankle, forward)
        if marks.heel is not None:
            out['ankle'] = pitch(marks.toe - marks.heel, forward) - shank + np.pi / 2
        if marks.hip is not None:
            out['knee'] = pitch(marks.hip - marks.knee, forward) - shank
    return out

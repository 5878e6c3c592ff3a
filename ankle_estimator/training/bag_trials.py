"""Training trials from recorded bags with ground truth (imported lab data or simulated bags).

A bag becomes one :class:`~ankle_sim.trial.Trial`, the structure the LSTM's training code takes:
every contract value attached to the IMU samples (:func:`ankle_estimator.io.bags.align_to_imu`),
decimated to the LSTM's step rate, a sensor sample that has no message marked not published (a
dropout to the features), and the truth NaN where the bag has none (an imported recording's
reference is valid only part of the time: those samples get no training weight).

Identity: :mod:`ankle_estimator.io.identity` (the rule of ``ankle_eval``: the bag's sidecar
``BAG.json``, ``ankle_import`` writes one, or its simulator metadata); the body mass from the
sidecar, the metadata or ``--mass``. Subjects are numbered in the order met
(``Trial.subject_id``); their names are kept in :attr:`BagTrials.subjects` for the splits and
the sidecar of the model.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.io.bags import BagError, align_to_imu, find_bags, read_sensor_bag
from ankle_estimator.io.identity import subject_name, trial_identities


@dataclass
class BagTrials:
    """Trials of a set of bags, with each trial's subject name (``dataset/subject``) and source."""
    trials: list = field(default_factory=list)
    subjects: list = field(default_factory=list)    # subject name per trial
    sources: list = field(default_factory=list)     # bag path per trial

    def summary(self) -> dict:
        names = sorted(set(self.subjects))
        return {'bags': len(self.trials), 'subjects': names,
                'datasets': sorted({s.split('/')[0] for s in names}),
                'duration_s': float(sum(t.n / t.rate_hz for t in self.trials))}


def _identity(path: Path, bag) -> dict:
    """The bag's first trial's identity (:mod:`ankle_estimator.io.identity`), ``subject`` the
    name that groups one subject's bags; ValueError for an unreadable sidecar."""
    try:
        info = trial_identities(path, bag.trials)[0]
    except BagError as err:
        raise ValueError(str(err)) from None
    mass = info['body_mass_kg']
    return {'dataset': info['dataset'], 'subject': subject_name(info, path), 'task': info['task'],
            'speed_kmh': float(info['speed_kmh']),
            'body_mass_kg': None if mass is None or not math.isfinite(mass) else float(mass)}


def _decimated(aligned, rate_hz: float) -> np.ndarray:
    """IMU sample indices at about ``rate_hz`` (every k-th sample, k = round(bag rate / rate))."""
    dt = float(np.median(np.diff(aligned.stamp_ns))) * 1e-9 if len(aligned) > 1 else 1.0 / rate_hz
    step = max(1, int(round(1.0 / (dt * rate_hz))))
    return np.arange(0, len(aligned), step)


def trial_from_bag(path, rate_hz: float, body_mass_kg: float = None):
    """(Trial, identity dict) of the bag at ``path``; raises ValueError naming the bag when it
    has no IMU, no ground truth or no body mass."""
    from ankle_sim.trial import Trial
    path = Path(path)
    try:
        bag = read_sensor_bag(path, truth=True)
    except BagError as err:
        raise ValueError(str(err)) from None
    if bag.imu is None or c.ANKLE_TRUTH not in bag.topics or c.GRF_TRUTH not in bag.topics:
        raise ValueError(f'{path}: a training bag needs {c.IMU}, {c.ANKLE_TRUTH} and {c.GRF_TRUTH}')
    who = _identity(path, bag)
    mass = body_mass_kg if body_mass_kg is not None else who['body_mass_kg']
    if mass is None or not 20.0 <= mass <= 300.0:
        raise ValueError(f'{path}: no plausible body mass (got {mass}); give --mass KG')
    a = align_to_imu(bag)
    k = _decimated(a, rate_hz)
    v = {name: col[k] for name, col in a.values.items()}
    p = {topic: have[k] for topic, have in a.present.items()}
    n = len(k)
    t = (a.stamp_ns[k] - a.stamp_ns[k[0]]) * 1e-9
    truth_ok = p.get(c.ANKLE_TRUTH, np.zeros(n, bool)) & p.get(c.GRF_TRUTH, np.zeros(n, bool))
    nan = np.full(n, np.nan)

    def truth(name):
        return np.where(truth_ok, v[name], np.nan) if name in v else nan.copy()
    trial = Trial(
        task=who['task'], speed_kmh=who['speed_kmh'], subject_id=-1, body_mass_kg=float(mass),
        height_m=float('nan'), seed=0, rate_hz=float(rate_hz), t=t, stamp=t.copy(),
        gyro_y=v['gyro_y'], acc_z=v['acc_z'], grf_z=v['grf_z'], grf_x=v['grf_x'],
        grf_torque_y=v['grf_torque_y'], knee=v['knee'], emg=v['emg'],
        imu_published=np.ones(n, bool), grf_published=p[c.GRF], knee_published=p[c.KNEE],
        emg_published=p[c.EMG], theta=truth('theta'), theta_dot=truth('theta_dot'),
        ankle_moment=truth('ankle_moment'), grf_z_true=truth('grf_z_true'), grf_z_other=nan.copy(),
        grf_torque_true=truth('grf_torque_true'), knee_true=v['knee'].copy(), phase=nan.copy())
    return trial, who


def trials_from_bags(paths, rate_hz: float, body_mass_kg: float = None) -> BagTrials:
    """Every bag of ``paths`` (folders searched recursively, ``calibration`` folders included)
    as a training trial; subjects numbered in order of first appearance."""
    out, numbers = BagTrials(), {}
    try:
        bags = find_bags(paths, skip_calibration=False)
    except BagError as err:
        raise ValueError(str(err)) from None
    for path in bags:
        trial, who = trial_from_bag(path, rate_hz, body_mass_kg)
        trial.subject_id = numbers.setdefault(who['subject'], len(numbers))
        out.trials.append(trial)
        out.subjects.append(who['subject'])
        out.sources.append(str(path))
    if not out.trials:
        raise ValueError(f'no bag found in {", ".join(map(str, paths))}')
    return out

"""ankle_eval: score the estimators on bags with ground truth; the paper's tables and plots.

``ankle_eval [BAGS_OR_DIRS...] [--generate-test-set DIR] [--estimators ...] [--cases ...]
[--calibration-dir DIR] [--out DIR] [--jobs N]``

Every bag is replayed exactly as ``ankle_replay`` does (:func:`ankle_estimator.replay.pipeline.
replay_bagdata`: the node's assembler, estimator and resets; the ground-truth topics are read
for scoring only and never reach the estimator), once per estimator and input case; the
calibrated hybrid (``hybrid+cal``) runs where a calibration walk of the bag's subject exists.
Bags run in parallel (one process per core), each trial of a bag is scored on its own.

Scores, per trial (:data:`METRICS`; :mod:`ankle_estimator.core.metrics`): normalized RMSE (% of the
range of the true signal over the trial) and R^2 of F_z and theta, the offset-free theta figure,
the same inside force-dropout windows (IMU samples without a /grf message) and with the sensor
present, and the 95 % interval coverage of the estimator's covariance. The first
:data:`WARMUP_S` seconds of every bag (the filters start from their prior) are not scored, only
the first :data:`SHORT_WARMUP_S` of a bag shorter than :data:`SHORT_BAG_S` (an overground lab
trial of one stride). Ground truth may cover only part of a bag (imported lab recordings: the
reference is valid only where the foot is on a force plate or in swing): only samples with truth
are scored. A table cell is the mean +- standard deviation over the trials of its group.

Trial identity (dataset, subject, task, speed, person): :mod:`ankle_estimator.io.identity` (a
sidecar ``BAG.json``, else the trial list of a simulated bag's metadata, else the bag's name;
what nothing says is "unknown"). Simulated bags are dataset "simulated".

``--estimators recorded`` scores the estimates already in each bag (``/ankle/estimate`` and
``/grf/estimate``, e.g. a live hybrid_node recorded by ``ankle_record --topics ...`` beside the
ground truth, or an ``ankle_replay`` output bag with its input's truth) instead of running an
estimator: each estimate is matched to the IMU sample of its stamp. ``--remap FROM:=TO`` reads
contract topics under other names (:mod:`ankle_estimator.io.remap`).

Force-sensor dropouts: simulated bags have their own; ``--grf-dropout A:B`` removes the /grf
messages between fractions A and B of every bag's duration before it is replayed (real
recordings have none), so that "in dropout" can be scored on any bag.

Directories are searched recursively for bags; a sub-folder named ``calibration`` is not
evaluated but is the default ``--calibration-dir`` (calibration walks, matched to bags by the
person: dataset and subject of a sidecar, cohort seed and index of a simulated bag; a walk of the
same subject number but another or an unrecorded person stops the evaluation with one line).
"""
import argparse
import math
import os
import shlex
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.core import metrics
from ankle_estimator.core.auto_case import AUTO
from ankle_estimator.core.factory import ESTIMATORS, INPUT_CASES
from ankle_estimator.evaluation import real_headline
from ankle_estimator.interface import one_line
from ankle_estimator.io.remap import add_remap_argument, parse_remaps

PROG = 'ankle_eval'
CALIBRATED = 'hybrid+cal'         # label of the hybrid calibrated on the subject's walk
RECORDED = 'recorded'             # the estimates a bag holds, scored as they are
WARMUP_S = 2.0                 # not scored at the start of every bag [s]
SHORT_WARMUP_S = 0.3           # ... of a bag shorter than SHORT_BAG_S [s]
SHORT_BAG_S = 10.0
AUTO_CASE = AUTO                # per bag, the richest input case its sensor topics allow
PHASE_BINS = 50                # gait-cycle bins of the error-over-the-cycle plot
HEEL_STRIKE_FRACTION = 0.05    # heel strike: true F_z rising through this fraction of its peak
TRACE_STRIDES = 3              # strides shown in the estimate-vs-truth plot
#: Errors accumulated over the gait cycle: theta offset-free, F_z with / without force sensor.
PHASE_SIGNALS = ('theta', 'grf_sensor', 'grf_dropout')
METRICS = ('grf_nrmse', 'grf_r2', 'grf_nrmse_sensor', 'grf_nrmse_dropout', 'grf_cov95',
           'ankle_nrmse', 'ankle_nrmse_offset_free', 'ankle_r2', 'ankle_nrmse_dropout',
           'ankle_cov95')


class EvalError(Exception):
    """An expected failure (no bags, bad folder); one-line message."""


# --- which bags, which trials -------------------------------------------------------------------
def find_bags(paths, skip_calibration: bool = True) -> list:
    """:func:`ankle_estimator.io.bags.find_bags`, its errors as EvalError."""
    from ankle_estimator.io.bags import BagError, find_bags as find
    try:
        return find(paths, skip_calibration)
    except BagError as err:
        raise EvalError(str(err)) from None


def default_calibration_dir(paths) -> Optional[Path]:
    """The first ``calibration`` sub-folder of a folder in ``paths``, if any."""
    from ankle_estimator.io.bags import is_bag
    for p in map(Path, paths):
        if p.is_dir() and not is_bag(p) and (p / 'calibration').is_dir():
            return p / 'calibration'
    return None


def trial_infos(bag) -> list:
    """Identity and stamp range of every trial in ``bag``
    (:func:`ankle_estimator.io.identity.trial_identities`); EvalError for an unreadable sidecar."""
    from ankle_estimator.io.bags import BagError
    from ankle_estimator.io.identity import trial_identities
    try:
        return trial_identities(bag.path, bag.trials)
    except BagError as err:
        raise EvalError(one_line(err)) from None


def auto_case(topics) -> str:
    """The richest input case (:data:`ankle_estimator.core.auto_case.CASE_ORDER`: IV, I, III,
    II, imu_grf, imu_only) whose sensor topics all have messages in ``topics``."""
    from ankle_estimator.core.auto_case import richest_case
    return richest_case(s for s, topic in (('grf', c.GRF), ('knee', c.KNEE), ('emg', c.EMG))
                        if topic in topics)


def with_sensor_noise(bag, seed: int):
    """A copy of ``bag`` whose sensor topics carry the simulator's default sensor noise
    (:class:`ankle_sim.sensors.SensorNoise`: white noise per sample, a constant gyro bias drawn per
    bag), for recordings whose sensors are derived from a lab reference and noise-free."""
    import zlib
    from ankle_estimator.io.bags import Series
    from ankle_sim.sensors import SensorNoise
    noise = SensorNoise()
    rng = np.random.default_rng([seed, zlib.crc32(Path(bag.path).name.encode())])
    std = {(c.IMU, 'gyro_y'): noise.gyro_std, (c.IMU, 'acc_z'): noise.acc_std,
           (c.GRF, 'force_z'): noise.force_std, (c.GRF, 'force_x'): noise.force_std,
           (c.GRF, 'torque_y'): noise.torque_std, (c.KNEE, 'position'): noise.knee_std,
           (c.EMG, 'data'): noise.emg_std}
    topics = dict(bag.topics)
    for topic, series in bag.topics.items():
        values = dict(series.values)
        for name, v in series.values.items():
            if (topic, name) in std:
                values[name] = v + rng.normal(0.0, std[(topic, name)], np.shape(v))
        if topic == c.IMU:
            values['gyro_y'] = values['gyro_y'] + rng.normal(0.0, noise.gyro_bias_std)
        if topic == c.EMG:
            values['data'] = np.clip(values['data'], 0.0, None)
        topics[topic] = Series(series.stamp_ns, series.log_ns, values)
    return replace(bag, topics=topics)


def without_grf(bag, start_fraction: float, end_fraction: float):
    """A copy of ``bag`` without the /grf messages stamped between fractions ``start_fraction``
    and ``end_fraction`` of the IMU's stamp span (a force-sensor dropout)."""
    from ankle_estimator.io.bags import Series
    grf = bag.get(c.GRF)
    if grf is None:
        return bag
    first, last = int(bag.imu.stamp_ns[0]), int(bag.imu.stamp_ns[-1])
    lo = first + start_fraction * (last - first)
    hi = first + end_fraction * (last - first)
    keep = (grf.stamp_ns < lo) | (grf.stamp_ns > hi)
    topics = dict(bag.topics)
    topics[c.GRF] = Series(grf.stamp_ns[keep], grf.log_ns[keep],
                           {k: v[keep] for k, v in grf.values.items()})
    return replace(bag, topics=topics)


# --- scoring one bag (runs in a worker process) -------------------------------------------------
@dataclass
class Job:
    path: str
    runs: list                   # (label, estimator name, input case, calibration or None)
    main_case: str = 'IV'        # the input case of the main tables, gait-cycle and trace plots
    trace: bool = False          # keep a few strides of signals for the plot
    warmup_s: Optional[float] = None   # None: WARMUP_S, SHORT_WARMUP_S for a short bag
    grf_dropout: Optional[tuple] = None  # (start, end) fractions of the bag without /grf
    model: Optional[str] = None  # LSTM model of lstm and hybrid (None: the shipped default)
    known_mass: bool = False     # configure each bag's body mass (its metadata) on the estimators
    sensor_noise: Optional[int] = None   # seed: add the simulator's sensor noise to the sensors
    remap: Optional[dict] = None  # {contract topic: its name in the bags}


@dataclass
class BagResult:
    path: str
    scores: list = field(default_factory=list)    # one dict per (trial, label, case)
    phase: dict = field(default_factory=dict)     # label -> {PHASE_SIGNALS: (sum_sq, count)}
    trace: Optional[dict] = None
    warnings: list = field(default_factory=list)
    seconds: float = 0.0


_ESTIMATORS = {}    # (name, case, calibration, model, mass) -> (estimator, config), per worker process


def _estimator(name: str, case: str, calibration: Optional[str], model: Optional[str] = None,
               body_mass_kg: Optional[float] = None):
    """The node's estimator (cached per worker process), calibrated on the walk ``calibration``
    (or with the calibration file ``calibration``);
    ``model``: the LSTM of lstm and hybrid (None: the shipped default of ``case``);
    ``body_mass_kg``: the user's mass as configured on the node (None: estimated online)."""
    from ankle_estimator.core.calibration import Calibration, CalibrationError
    from ankle_estimator.replay.pipeline import (ReplayError, build_estimator, calibration_from_bag,
                                                 is_bag_path, node_config)
    model = model if name in ('lstm', 'hybrid') else None
    key = (name, case, calibration, model, body_mass_kg)
    if key not in _ESTIMATORS:
        config = node_config(name, case, model, body_mass_kg=body_mass_kg)
        try:
            cal = None if not calibration else (
                calibration_from_bag(calibration, config) if is_bag_path(calibration)
                else Calibration.load(calibration))
            _ESTIMATORS[key] = (build_estimator(config, cal), config)
        except (ReplayError, CalibrationError) as err:
            _ESTIMATORS[key] = ReplayError(str(err))      # do not retry on every bag
        torch = sys.modules.get('torch')
        if torch is not None:
            torch.set_num_threads(1)    # one core per worker process
    if isinstance(_ESTIMATORS[key], ReplayError):
        raise _ESTIMATORS[key]
    return _ESTIMATORS[key]


def heel_strikes(grf_true: np.ndarray) -> np.ndarray:
    """Indices where the true F_z rises through HEEL_STRIKE_FRACTION of its peak."""
    f = np.nan_to_num(np.asarray(grf_true, float), nan=0.0)
    peak = float(f.max()) if f.size else 0.0
    if peak <= 0.0:
        return np.zeros(0, np.int64)
    above = f > HEEL_STRIKE_FRACTION * peak
    return np.flatnonzero(above[1:] & ~above[:-1]) + 1


def gait_phase(n: int, strikes: np.ndarray) -> np.ndarray:
    """Phase in [0, 1) between consecutive heel strikes (NaN outside complete strides)."""
    phase = np.full(n, np.nan)
    for a, b in zip(strikes[:-1], strikes[1:]):
        phase[a:b] = np.arange(b - a) / (b - a)
    return phase


def _std(cov: np.ndarray, i: int) -> np.ndarray:
    return np.sqrt(np.clip(cov[:, i, i], 0.0, None))


def _score(truth_theta, truth_grf, est_theta, est_grf, std_theta, std_grf, scored, dropout):
    sensor = scored & ~dropout
    drop = scored & dropout
    return {
        'grf_nrmse': metrics.nrmse_pct(truth_grf, est_grf, scored),
        'grf_r2': metrics.r2(truth_grf, est_grf, scored),
        'grf_nrmse_sensor': metrics.nrmse_pct(truth_grf, est_grf, sensor),
        'grf_nrmse_dropout': metrics.nrmse_pct(truth_grf, est_grf, drop),
        'grf_cov95': metrics.coverage_95(truth_grf, est_grf, std_grf, scored),
        'ankle_nrmse': metrics.nrmse_pct(truth_theta, est_theta, scored),
        'ankle_nrmse_offset_free': metrics.offset_free_nrmse_pct(truth_theta, est_theta, scored),
        'ankle_r2': metrics.r2(truth_theta, est_theta, scored),
        'ankle_nrmse_dropout': metrics.nrmse_pct(truth_theta, est_theta, drop),
        'ankle_cov95': metrics.coverage_95(truth_theta, est_theta, std_theta, scored),
        'n_scored': int(scored.sum()), 'n_dropout': int(drop.sum()),
    }


def score_bag(job: Job) -> BagResult:
    """Replay ``job.path`` with every run of the job and score each trial against the truth."""
    from ankle_estimator.io.bags import BagError, align_to_imu, read_sensor_bag
    from ankle_estimator.replay.pipeline import ReplayError, ReplayInput, replay_bagdata

    start = time.perf_counter()
    out = BagResult(job.path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            bag = read_sensor_bag(job.path, remap=job.remap)
        except BagError as err:
            out.warnings.append(f'skipped: {err}')
            return out
    out.warnings += [str(w.message) for w in caught]
    if c.ANKLE_TRUTH not in bag.topics or c.GRF_TRUTH not in bag.topics or bag.imu is None:
        out.warnings.append(f'skipped {job.path}: no ground truth ({c.ANKLE_TRUTH}, '
                            f'{c.GRF_TRUTH}) or no {c.IMU}')
        return out
    if job.sensor_noise is not None:
        bag = with_sensor_noise(bag, job.sensor_noise)
    if job.grf_dropout is not None:
        bag = without_grf(bag, *job.grf_dropout)
    aligned = align_to_imu(bag)
    truth_theta, truth_grf = aligned.values['theta'], aligned.values['grf_z_true']
    dropout_all = ~aligned.present[c.GRF]
    stamp_ns = aligned.stamp_ns
    warmup_s = job.warmup_s
    if warmup_s is None:
        short = (int(stamp_ns[-1]) - int(stamp_ns[0])) * 1e-9 < SHORT_BAG_S
        warmup_s = SHORT_WARMUP_S if short else WARMUP_S
    bag_case = auto_case(bag.topics)
    try:
        trials = trial_infos(bag)
    except EvalError as err:
        out.warnings.append(f'skipped: {err}')
        return out
    units = []
    first_ns = int(stamp_ns[0])
    for k, info in enumerate(trials):
        lo = info['start_ns'] if info['start_ns'] is not None else first_ns
        hi = info['end_ns'] if info['end_ns'] is not None else int(stamp_ns[-1]) + 1
        units.append((k, info, (stamp_ns >= lo) & (stamp_ns < hi),
                      stamp_ns >= first_ns + int(warmup_s * 1e9)))
    main_case = bag_case if job.main_case == AUTO_CASE else job.main_case
    prepared = None     # the bag as the node pipeline takes it: once for all runs
    for label, name, case, calibration in job.runs:
        case = bag_case if case == AUTO_CASE else case
        if name == RECORDED:
            recorded = _recorded(job, stamp_ns)
            if recorded is None:
                out.warnings.append(f'{job.path}: no {c.ANKLE_ESTIMATE} and {c.GRF_ESTIMATE} '
                                    f'in the bag, nothing recorded to score')
                continue
            case = main_case        # whatever case the recording's node ran: the main tables
            est_theta, est_grf, std_theta, std_grf = recorded
            _score_units(out, job, label, case, main_case, units, truth_theta, truth_grf,
                         est_theta, est_grf, std_theta, std_grf, dropout_all, stamp_ns)
            continue
        try:
            mass = trials[0].get('body_mass_kg') if job.known_mass else None
            if mass is not None and not math.isfinite(mass):
                mass = None
            est, config = _estimator(name, case, calibration, job.model, mass)
        except ReplayError as err:     # the same for every bag: reported once
            out.warnings.append(f'{label} (case {case}) not scored: {err}')
            continue
        try:
            prepared = prepared or ReplayInput(bag)
            result = replay_bagdata(prepared, est, config)
        except ReplayError as err:
            out.warnings.append(f'{label} (case {case}) not scored on {job.path}: {err}')
            continue
        idx = result.imu_index
        s = result.series
        est_theta = np.full(len(stamp_ns), np.nan)
        est_grf = np.full(len(stamp_ns), np.nan)
        std_theta = np.full(len(stamp_ns), np.nan)
        std_grf = np.full(len(stamp_ns), np.nan)
        est_theta[idx], est_grf[idx] = s.theta, s.grf_z
        std_theta[idx], std_grf[idx] = _std(s.covariance, 0), _std(s.covariance, 2)
        _score_units(out, job, label, case, main_case, units, truth_theta, truth_grf,
                     est_theta, est_grf, std_theta, std_grf, dropout_all, stamp_ns)
    out.seconds = time.perf_counter() - start
    return out


def _recorded(job: Job, stamp_ns: np.ndarray):
    """(theta, F_z, std theta, std F_z) per IMU sample of the estimates the bag holds (NaN
    where none has the sample's stamp), or None without estimate topics."""
    from ankle_estimator.io.estimate_bag import read_estimates
    rec = read_estimates(job.path, remap=job.remap)
    if rec is None:
        return None
    row = np.searchsorted(stamp_ns, rec['stamp_ns'])
    found = (row < len(stamp_ns)) & (stamp_ns[np.minimum(row, len(stamp_ns) - 1)] == rec['stamp_ns'])
    columns = []
    for key in ('theta', 'grf_z', 'std_theta', 'std_grf_z'):
        column = np.full(len(stamp_ns), np.nan)
        column[row[found]] = rec[key][found]
        columns.append(column)
    return tuple(columns)


def _score_units(out: BagResult, job: Job, label, case, main_case, units, truth_theta, truth_grf,
                 est_theta, est_grf, std_theta, std_grf, dropout_all, stamp_ns) -> None:
    """Score one run's estimates (arrays per IMU sample) on every trial of the bag."""
    for k, info, inside, warm in units:
        scored = warm[inside]
        row = _score(truth_theta[inside], truth_grf[inside], est_theta[inside],
                     est_grf[inside], std_theta[inside], std_grf[inside], scored,
                     dropout_all[inside])
        row.update(bag=Path(job.path).name, trial=k, dataset=info['dataset'],
                   task=info['task'],
                   speed_kmh=info['speed_kmh'], subject=info['subject'], estimator=label,
                   case=case, main=case == main_case, n_imu=int(inside.sum()),
                   n_estimates=int(np.isfinite(est_theta[inside]).sum()))
        out.scores.append(row)
        if info['task'] == 'walk' and case == main_case:
            _add_phase(out.phase, label, truth_theta[inside], truth_grf[inside],
                       est_theta[inside], est_grf[inside], scored, dropout_all[inside])
    if job.trace and case == main_case:
        out.trace = _add_trace(out.trace, label, units, stamp_ns, truth_theta, truth_grf,
                               est_theta, est_grf, std_theta, std_grf, dropout_all)


def _add_phase(phase: dict, label, truth_theta, truth_grf, est_theta, est_grf, scored, dropout):
    """Accumulate squared normalized errors [%^2] per gait-phase bin: theta offset-free (the
    trial's mean error removed), F_z with the force sensor, F_z inside dropout windows."""
    ph = gait_phase(len(truth_grf), heel_strikes(truth_grf))
    ok = scored & np.isfinite(ph) & np.isfinite(est_theta) & np.isfinite(est_grf)
    if not ok.any():
        return
    bins = np.minimum((ph[ok] * PHASE_BINS).astype(int), PHASE_BINS - 1)
    e_theta = est_theta[ok] - truth_theta[ok]
    e_theta = 100.0 * (e_theta - e_theta.mean()) / metrics.signal_range(truth_theta)
    e_grf = 100.0 * (est_grf[ok] - truth_grf[ok]) / metrics.signal_range(truth_grf)
    drop = dropout[ok]
    acc = phase.setdefault(label, {k: (np.zeros(PHASE_BINS), np.zeros(PHASE_BINS))
                                   for k in PHASE_SIGNALS})
    for key, err, where in (('theta', e_theta, np.ones_like(drop)), ('grf_sensor', e_grf, ~drop),
                            ('grf_dropout', e_grf, drop)):
        np.add.at(acc[key][0], bins[where], err[where] ** 2)
        np.add.at(acc[key][1], bins[where], 1.0)


def _add_trace(trace, label, units, stamp_ns, truth_theta, truth_grf, est_theta, est_grf,
               std_theta, std_grf, dropout):
    """A window of (up to) TRACE_STRIDES strides of the first walking trial, including a force
    dropout if the trial has one after the warm-up."""
    if trace is None:
        walk = [(info, inside, warm) for _, info, inside, warm in units if info['task'] == 'walk']
        if not walk:
            return None
        info, inside, warm = walk[0]
        where = np.flatnonzero(inside & warm)
        strikes = where[0] + heel_strikes(truth_grf[where[0]:where[-1] + 1]) if len(where) else []
        strides = min(TRACE_STRIDES, len(strikes) - 1)
        if strides < 1:
            return None
        drop = np.flatnonzero(dropout[where]) if len(where) else []
        first = 0
        if len(drop):
            first = max(0, int(np.searchsorted(strikes, where[drop[0]])) - 2)
        first = min(first, len(strikes) - strides - 1)
        a, b = int(strikes[first]), int(strikes[first + strides])
        trace = {'bag_info': info, 't': (stamp_ns[a:b] - stamp_ns[a]) * 1e-9,
                 'window': (a, b), 'truth_theta': truth_theta[a:b], 'truth_grf': truth_grf[a:b],
                 'dropout': dropout[a:b], 'estimates': {}}
    a, b = trace['window']
    trace['estimates'][label] = {'theta': est_theta[a:b], 'grf': est_grf[a:b],
                                 'std_theta': std_theta[a:b], 'std_grf': std_grf[a:b]}
    return trace


# --- planning and running the jobs --------------------------------------------------------------
class _MetadataOnly:
    """What :func:`trial_infos` needs, from a bag's metadata.yaml without reading messages."""

    def __init__(self, path: Path):
        from ankle_estimator.io.identity import metadata_trials
        self.path, self.trials = str(path), metadata_trials(path)


def calibration_bags(directory) -> list:
    """(identity of its first trial, path) of every calibration walk found in ``directory``."""
    if directory is None:
        return []
    return [(trial_infos(_MetadataOnly(path))[0], path)
            for path in find_bags([directory], skip_calibration=False)]


def calibration_for(info: dict, path, calibrations: list) -> Optional[Path]:
    """The calibration walk of the person of ``info`` (the first trial of bag ``path``) among
    ``calibrations`` (:func:`calibration_bags`), None when there is none; EvalError (one line)
    when a walk has the same dataset and subject number or name but another or an unrecorded
    person: a calibration is never applied to someone else."""
    from ankle_estimator.io.identity import describe_person
    same = [(walk, p) for walk, p in calibrations
            if (walk['dataset'], walk['subject']) == (info['dataset'], info['subject'])
            or (info['person'] is not None and walk['person'] == info['person'])]
    for walk, p in same:
        if info['person'] is not None and walk['person'] == info['person']:
            return p
    if same:
        walk, p = same[0]
        raise EvalError(f'calibration walk {p} is {describe_person(walk)} but {path} is '
                        f'{describe_person(info)}: not the same person, refusing to calibrate '
                        'with it (give the walks of these subjects as --calibration-dir, or '
                        'name the subject in a sidecar BAG.json)')
    return None


def plan_jobs(bags: list, estimators, cases, calibrations: list,
              warmup_s: Optional[float] = None, grf_dropout: Optional[tuple] = None,
              model: Optional[str] = None, known_mass: bool = False,
              sensor_noise: Optional[int] = None, remap: Optional[dict] = None) -> list:
    """One job per bag. The first of ``cases`` is the main one; the others run on bags with
    walking only; the calibrated hybrid (main case) where the person has a calibration walk
    (:func:`calibration_for`). Every bag with a walk keeps a trace for the plot
    (:func:`pick_trace` chooses one)."""
    jobs = []
    for path in bags:
        infos = trial_infos(_MetadataOnly(path))
        walking = any(i['task'] == 'walk' for i in infos)
        runs = [(name, name, case, None) for name in estimators
                for case in (cases if walking and name != RECORDED else cases[:1])]
        walk = calibration_for(infos[0], path, calibrations) if 'hybrid' in estimators else None
        if walk is not None:
            runs.append((CALIBRATED, 'hybrid', cases[0], str(walk)))
        jobs.append(Job(str(path), runs, main_case=cases[0], warmup_s=warmup_s,
                        grf_dropout=grf_dropout, model=model, known_mass=known_mass,
                        sensor_noise=sensor_noise, trace=walking, remap=remap))
    return jobs


def pick_trace(traces) -> Optional[dict]:
    """The trace to plot among ``traces`` (None for a bag without one): one with a force
    dropout if any has one, then the walk nearest 3 km/h, then the first."""
    def rank(k_trace):
        k, trace = k_trace
        speed = trace['bag_info']['speed_kmh']
        return (not trace['dropout'].any(), abs(speed - 3.0) if math.isfinite(speed) else math.inf, k)
    found = [(k, t) for k, t in enumerate(traces) if t is not None]
    return min(found, key=rank)[1] if found else None


def run_jobs(jobs: list, workers: int, progress: bool = True) -> list:
    """BagResults of ``jobs`` (in job order), ``workers`` processes in parallel."""
    from tqdm import tqdm
    results = {}
    bar = tqdm(total=len(jobs), desc=PROG, unit='bag', disable=not progress, file=sys.stderr)
    if workers <= 1 or len(jobs) <= 1:
        for k, job in enumerate(jobs):
            results[k] = score_bag(job)
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            futures = {pool.submit(score_bag, job): k for k, job in enumerate(jobs)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.update()
    bar.close()
    return [results[k] for k in range(len(jobs))]


# --- report -------------------------------------------------------------------------------------
def merge_phase(results: list) -> dict:
    """Sum the per-bag gait-cycle accumulators: label -> {signal: (sum_sq, count)}."""
    phase = {}
    for r in results:
        for label, signals in r.phase.items():
            mine = phase.setdefault(label, {k: (np.zeros(PHASE_BINS), np.zeros(PHASE_BINS))
                                            for k in PHASE_SIGNALS})
            for key, (total, count) in signals.items():
                mine[key] = (mine[key][0] + total, mine[key][1] + count)
    return phase


def tables_markdown(tables: list, after: dict = None) -> str:
    """The tables under their sections' headings; ``after``: text that ends a section, by name."""
    parts, section, after = [], None, after or {}
    for name, table in tables:
        if name != section:
            if section in after:
                parts.append(after[section])
            parts.append(f'## {name}\n')
            section = name
        parts.append(table.markdown())
    if section in after:
        parts.append(after[section])
    return '\n'.join(parts)


def write_report(out: Path, scores: list, tables: list, phase: dict, trace, command: str,
                 bags: list, seconds: float, main_case: str, test_set: str = '',
                 code: str = 'unknown', held_out_only: bool = False) -> dict:
    """results.md, results/*.csv and img/results_*.png under ``out``; returns the paths.
    results.md carries the real-data figures beside its headline when ``out/results`` holds
    bench/real_data.py's (``ankle_estimator.evaluation.real_headline``).
    ``code``: the git commit the results were computed with (taken before any output is
    written, so that rewriting tracked result files does not mark it dirty);
    ``held_out_only``: every bag is of the generated test set (the title says so)."""
    from ankle_estimator.evaluation.plots import plot_gait_cycle, plot_speed_bars, plot_traces
    from ankle_estimator.evaluation.tables import HEADLINE, write_scores_csv

    csv_dir, img_dir = out / 'results', out / 'img'
    csv_dir.mkdir(parents=True, exist_ok=True)
    img_dir.mkdir(parents=True, exist_ok=True)
    paths = {'csv': [write_scores_csv(scores, csv_dir / 'per_trial.csv')]}
    paths['csv'] += [t.write_csv(csv_dir) for _, t in tables]
    images = []
    if trace is not None:
        images.append(('Estimate vs truth over a few strides',
                       plot_traces(trace, img_dir / 'results_traces.png', main_case)))
    if any(s['task'] == 'walk' for s in scores):
        images.append(('Error per estimator and walking speed',
                       plot_speed_bars(scores, img_dir / 'results_speed.png', main_case)))
    if phase:
        images.append(('Error over the gait cycle',
                       plot_gait_cycle(phase, img_dir / 'results_gait_cycle.png', main_case)))
    paths['png'] = [p for _, p in images]
    real = real_headline.block(csv_dir / real_headline.CSV_NAME)   # bench/real_data.py's figures
    datasets = sorted({s.get('dataset', 'simulated') for s in scores})
    title = ('the estimators on held-out simulated subjects' if held_out_only
             else f'the estimators on {len(bags)} {", ".join(datasets)} bag{"s" * (len(bags) > 1)}'
             + (' (the held-out test set and other bags)' if test_set else ''))
    lines = [
        f'# Results: {title}', '',
        'Regenerate everything on this page (tables, CSV, plots) with:', '',
        '```', command, '```', '',
        f'{len(bags)} bags, {len({(s["bag"], s["trial"]) for s in scores})} trials, '
        f'evaluated in {seconds:.0f} s.' + (f' Test set: {test_set}' if test_set else ''), '',
        'Method: every bag is replayed through the node\'s estimator code exactly as '
        '`ankle_replay` does (the ground-truth topics are never given to the estimator). '
        'Normalized RMSE = RMSE / (max - min of the true signal in that trial), in %, the paper\'s '
        '"RMSE (%)"; offset-free = after removing the trial\'s mean error (a new user\'s constant '
        'ankle offset is not observable from these sensors); R² = 1 - SS_res / SS_tot. '
        f'The first {WARMUP_S:g} s of every bag are not scored (filters start from their prior; '
        f'{SHORT_WARMUP_S:g} s of bags shorter than {SHORT_BAG_S:g} s). '
        'Cells: mean ± standard deviation over trials. "In dropout" = IMU samples without a '
        '/grf message. The paper\'s numbers (its Tables II and III) come from its own '
        'recordings and protocol; they are shown for orientation, not as a like-for-like '
        'comparison. "LSTM+UKF calibrated" = the hybrid after the per-user calibration '
        '(`ankle_estimator.core.calibration`) on the subject\'s calibration walk, whose reference '
        'is the only ground truth any estimator sees.', '',
        f'Code: git {code}; models: the shipped defaults (`ankle_estimator/models/`).',
        '', 'CSV of every table and of every trial: `results/`. The estimators on real '
        'recordings: [real_data.md](real_data.md) (`bench/real_data.py`).', '',
        tables_markdown(tables, {HEADLINE: real} if real else {}), '## Plots', '']
    rel = lambda p: os.path.relpath(p, out)   # noqa: E731
    for title, p in images:
        lines += [f'### {title}', '', f'![{title}]({rel(p)})', '']
    paths['md'] = out / 'results.md'
    paths['md'].write_text('\n'.join(lines))
    return paths


# --- command line -------------------------------------------------------------------------------
def _fractions(text: str) -> tuple:
    try:
        a, b = (float(x) for x in text.split(':'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not A:B (two numbers)') from None
    if not 0.0 <= a < b <= 1.0:
        raise argparse.ArgumentTypeError(f'{text!r}: need 0 <= A < B <= 1')
    return a, b


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=(
        'Score the estimators on bags with ground truth: the paper\'s tables (Markdown, CSV) '
        'and plots.'))
    p.add_argument('bags', nargs='*', metavar='BAGS_OR_DIRS',
                   help='bags (rosbag2 folders, .mcap/.db3 files) or folders searched for bags')
    p.add_argument('--generate-test-set', metavar='DIR',
                   help='first write the default test set of held-out simulated subjects to DIR '
                        '(replacing an earlier test set there) and evaluate it')
    p.add_argument('--estimators', nargs='+', default=list(ESTIMATORS),
                   choices=ESTIMATORS + (RECORDED,), metavar='NAME',
                   help=f'estimators to score (default: all: {" ".join(ESTIMATORS)}); '
                        f'"{RECORDED}": the estimates already in each bag (/ankle/estimate and '
                        '/grf/estimate, e.g. a live hybrid_node recorded beside the ground truth, '
                        'matched to the IMU samples by stamp), scored without running anything')
    p.add_argument('--cases', nargs='+', default=['IV', 'I', 'II', 'III', 'imu_grf', 'imu_only'],
                   choices=list(INPUT_CASES) + [AUTO_CASE], metavar='C',
                   help='input cases; the first is the one of the main tables, the others run on '
                        'walking bags (default: IV I II III imu_grf imu_only); "auto": per bag the '
                        'richest case its sensor topics allow (IV, I, III, II, imu_grf, imu_only)')
    p.add_argument('--model', metavar='PATH',
                   help='LSTM model (.safetensors with its .json sidecar, e.g. from ankle_train) '
                        'of the lstm and hybrid estimators, instead of the shipped default; its '
                        'input case must be the case evaluated')
    p.add_argument('--known-mass', action='store_true',
                   help="give each bag's body mass (its metadata or sidecar) to the estimators, as "
                        "a device configured with the user's mass (default: estimated online)")
    p.add_argument('--sensor-noise', type=int, metavar='SEED',
                   help="add the simulator's sensor noise (ankle_sim.sensors.SensorNoise: gyro "
                        "0.025 rad/s and a bias, acc 0.08 m/s², force 3.5 N, ...) to the sensor "
                        "topics before replaying, for recordings whose sensors are derived from a "
                        "lab reference and so noise-free (the ground truth stays as it is)")
    p.add_argument('--grf-dropout', metavar='A:B', type=_fractions,
                   help='remove the /grf messages between fractions A and B of every bag\'s '
                        'duration before replaying it (e.g. 0.5:1: the second half), so that F_z '
                        'inside a force-sensor dropout is scored on recordings without one')
    p.add_argument('--calibration-dir', metavar='DIR',
                   help='calibration walks, matched to bags by the person (a sidecar\'s dataset '
                        'and subject, a simulated bag\'s cohort seed and subject index; a walk of '
                        'the same subject number but another person is refused) (default: a '
                        '"calibration" folder inside a given folder); adds the calibrated hybrid')
    p.add_argument('--out', default='ankle_eval_results', metavar='DIR',
                   help='where results.md, results/*.csv and img/*.png go '
                        '(default: ankle_eval_results)')
    p.add_argument('--jobs', type=int, default=os.cpu_count() or 1, metavar='N',
                   help='bags evaluated in parallel (default: the number of cores)')
    p.add_argument('--warmup', type=float, metavar='S',
                   help=f'seconds at the start of each bag not scored (default {WARMUP_S:g}, '
                        f'{SHORT_WARMUP_S:g} for bags shorter than {SHORT_BAG_S:g} s)')
    add_remap_argument(p)
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    args = p.parse_args(argv)
    try:
        args.remap = parse_remaps(args.remap)
    except ValueError as err:
        p.error(str(err))
    if not args.bags and not args.generate_test_set:
        p.error('give bags or folders, or --generate-test-set DIR')
    if args.jobs < 1:
        p.error('--jobs must be >= 1')
    if args.warmup is not None and not (args.warmup >= 0):
        p.error('--warmup must be >= 0')
    return args


def evaluate(args, command: str, spec=None) -> dict:
    """Run the evaluation described by ``args`` (``spec``: the test set to generate, default
    :class:`~ankle_estimator.evaluation.test_set.EvalSetSpec`); returns the written paths."""
    from ankle_estimator.evaluation.tables import build_tables
    from ankle_estimator.evaluation.test_set import EvalSetSpec, describe, generate_test_set

    start, code = time.perf_counter(), _git_commit()
    paths, test_set = list(args.bags), ''
    if args.generate_test_set:
        spec = spec or EvalSetSpec()
        try:
            generate_test_set(args.generate_test_set, spec, progress=not args.no_progress)
        except (FileExistsError, OSError, ValueError) as err:
            raise EvalError(one_line(err)) from None
        paths.insert(0, args.generate_test_set)
        test_set = describe(spec)
    bags = find_bags(paths)
    cal_dir = args.calibration_dir or default_calibration_dir(paths)
    if cal_dir is not None and not Path(cal_dir).is_dir():
        raise EvalError(f'{cal_dir}: calibration folder does not exist')
    calibrations = calibration_bags(cal_dir)
    cases = list(dict.fromkeys(args.cases))
    if args.model and AUTO_CASE in cases:   # a model fixes the case of lstm and hybrid
        from ankle_estimator.core.lstm.io import ModelError, load_model
        try:
            model_case = load_model(args.model).case
        except (ModelError, OSError) as err:
            raise EvalError(f'--model: {one_line(err)}') from None
        cases = list(dict.fromkeys(model_case if k == AUTO_CASE else k for k in cases))
    jobs = plan_jobs(bags, args.estimators, cases, calibrations, args.warmup, args.grf_dropout,
                     args.model, args.known_mass, args.sensor_noise, args.remap)
    results = run_jobs(jobs, args.jobs, progress=not args.no_progress)
    for message in dict.fromkeys(w for r in results for w in r.warnings):
        print(f'{PROG}: warning: {one_line(message)}', file=sys.stderr)
    scores = [s for r in results for s in r.scores]
    if not scores:
        raise EvalError('no bag could be scored (bags need /imu and the ground-truth topics)')
    tables = build_tables(scores, cases[0])
    print(tables_markdown(tables))
    trace = pick_trace(r.trace for r in results)
    out = Path(args.out)
    try:
        return write_report(out, scores, tables, merge_phase(results), trace, command, bags,
                            time.perf_counter() - start, cases[0], test_set, code,
                            held_out_only=bool(args.generate_test_set) and not args.bags)
    except OSError as err:
        raise EvalError(f'{out}: cannot write the results ({one_line(err)})') from None


def _git_commit() -> str:
    from ankle_estimator.core.lstm.io import git_commit
    return git_commit()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = shlex.join([PROG] + list(argv))
    try:
        paths = evaluate(args, command)
    except EvalError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    print(f'{PROG}: wrote {paths["md"]}, {len(paths["csv"])} CSV and {len(paths["png"])} PNG '
          f'files', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())

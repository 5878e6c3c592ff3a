"""Training data for the LSTM: simulated trials, targets, splits and truncated-BPTT batches.

The default set follows the paper's protocol (per subject of ``make_cohort(13, seed=0)``: 7 walking
trials at each of 1, 2 and 3 km/h) and widens it so that the model generalizes to paces and tasks
the paper did not cover: walking at 0.5-6 km/h, running at 2-5 m/s and sit-to-stand. Every trial
has force-sensor dropouts (the simulator's ``Faults(random_dropouts=...)``) and rare NaN samples;
during training random windows of each optional sensor group are masked as well
(:func:`mask_random_windows`).
"""
from dataclasses import dataclass

import numpy as np

from ankle_estimator.contract import G

from ankle_estimator.core.lstm.features import GROUP_SIGNALS, FeatureMap, Normalization
from ankle_estimator.core.lstm.spec import OUTPUTS

PAPER_SPEEDS_KMH = (1.0, 2.0, 3.0)
WIDE_SPEEDS_KMH = (0.5, 1.5, 2.5, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0)
RUNS_PER_SUBJECT = 4                # running trials per subject, each at a random speed of the
                                    # simulator's whole running range (2-5 m/s)
TEST_SPEEDS_KMH = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
NAN_RATE = 0.002                    # fraction of training samples with one NaN sensor field


@dataclass(frozen=True)
class TrialSpec:
    """One trial to simulate (arguments of ``simulate_trial``) with its force dropouts."""
    subject_id: int
    task: str
    speed_kmh: float
    duration_s: float
    seed: int
    dropouts: int          # force-sensor dropout windows (1 s each)


def default_specs(n_subjects: int = 13, quick: bool = False, seed: int = 0) -> list:
    """The trial list of the default training set (``quick``: 3 subjects, a few short trials)."""
    from ankle_sim.simulate import SPEED_LIMITS_KMH
    rng = np.random.default_rng(seed)
    specs = []
    for s in range(n_subjects):
        plan = []
        if quick:
            plan += [('walk', v, 8.0) for v in (1.0, 2.0, 3.0, 4.5)]
            plan += [('run', 9.0, 6.0), ('sit_to_stand', 0.0, 10.0)]
        else:
            plan += [('walk', v, 12.0) for v in PAPER_SPEEDS_KMH for _ in range(7)]
            plan += [('walk', v, 15.0) for v in WIDE_SPEEDS_KMH]
            plan += [('run', float(rng.uniform(*SPEED_LIMITS_KMH['run'])), 12.0)
                     for _ in range(RUNS_PER_SUBJECT)]
            plan += [('sit_to_stand', 0.0, 30.0)]
        for task, speed, duration in plan:
            specs.append(TrialSpec(subject_id=s, task=task, speed_kmh=round(speed, 2),
                                   duration_s=duration, seed=int(rng.integers(2 ** 31)),
                                   dropouts=max(1, int(round(duration / 8.0)))))
    return specs


def simulate(specs, rate_hz: float = 100.0, cohort_seed: int = 0, n_subjects: int = None,
             nan_rate: float = NAN_RATE, progress=None, variation: str = 'paper') -> list:
    """Simulate ``specs`` on ``make_cohort(n_subjects, seed=cohort_seed, variation=variation)``;
    returns Trials.
    Faults: the specs' force-sensor dropouts (1 s each) and NaN samples at ``nan_rate``."""
    from ankle_sim.cohort import make_cohort
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    n = n_subjects or (max(s.subject_id for s in specs) + 1)
    cohort = make_cohort(n, seed=cohort_seed, variation=variation)
    trials = []
    for spec in specs:
        trials.append(simulate_trial(cohort[spec.subject_id], task=spec.task,
                                     speed_kmh=spec.speed_kmh, duration_s=spec.duration_s,
                                     rate_hz=rate_hz, seed=spec.seed,
                                     faults=Faults(random_dropouts=spec.dropouts, dropout_s=1.0,
                                                   nan_rate=nan_rate)))
        if progress is not None:
            progress(1)
    return trials


def targets(trial, body_mass_kg: float = None) -> np.ndarray:
    """Training targets (n, 4) in :data:`OUTPUTS` order: theta [rad], theta_dot [rad/s],
    F_z / (m g) [BW], GRF moment about the ankle / (m g) [BW m]; m = ``body_mass_kg``, by default
    the trial's."""
    weight = (trial.body_mass_kg if body_mass_kg is None else body_mass_kg) * G
    return np.column_stack([trial.theta, trial.theta_dot, trial.grf_z_true / weight,
                            trial.grf_torque_true / weight])


def summary(trials) -> dict:
    """Counts of the data set for the sidecar."""
    tasks = {}
    for t in trials:
        tasks[t.task] = tasks.get(t.task, 0) + 1
    return {'trials': len(trials), 'subjects': sorted({int(t.subject_id) for t in trials}),
            'samples': int(sum(t.n for t in trials)),
            'duration_s': float(sum(t.n / t.rate_hz for t in trials)), 'tasks': tasks,
            'speeds_kmh': sorted({float(t.speed_kmh) for t in trials}),
            'rate_hz': sorted({float(t.rate_hz) for t in trials}),
            'body_mass_kg': [float(min(t.body_mass_kg for t in trials)),
                             float(max(t.body_mass_kg for t in trials))],
            'grf_missing_fraction': float(np.mean(np.concatenate(
                [~np.asarray(t.grf_published, bool) for t in trials])))}


def mass_factors(n: int, sd: float, seed: int) -> list:
    """``n`` factors ``exp(N(0, sd^2))``, clipped to 2 sd: how far the mass an estimator
    normalizes by may be from the user's (0: none)."""
    if sd <= 0:
        return [1.0] * n
    z = np.clip(np.random.default_rng(seed).standard_normal(n), -2.0, 2.0)
    return np.exp(sd * z).tolist()


def split_trials(trials, mode: str, held_out_subject: int = None, val_fraction: float = 0.2,
                 seed: int = 0):
    """Split trial indices into (train, val, test).

    * ``subject`` (the paper): per subject, ``val_fraction`` of its trials (whole trials) to
      validation, the rest to training; no test part.
    * ``loso``: all trials of ``held_out_subject`` to test; the others split as in ``subject``
      (validation for early stopping).
    """
    rng = np.random.default_rng(seed)
    train, val, test = [], [], []
    for s in sorted({t.subject_id for t in trials}):
        idx = [i for i, t in enumerate(trials) if t.subject_id == s]
        if mode == 'loso' and s == held_out_subject:
            test += idx
            continue
        idx = list(rng.permutation(idx))
        k = max(1, int(round(val_fraction * len(idx)))) if len(idx) > 1 else 0
        val += idx[:k]
        train += idx[k:]
    return sorted(train), sorted(val), sorted(test)


class SequenceData:
    """Normalized features X and targets Y of a set of trials, for training and evaluation;
    ``valid``: the samples with ground truth (a recorded trial's reference may cover only part
    of it: the others have target 0 and no weight). ``mass_factors`` (one per trial, default 1):
    the force features and targets of trial i in body weights of ``mass_factors[i]`` times its
    mass, as the estimators see a user whose mass they do not know yet."""

    def __init__(self, trials, feature_map: FeatureMap, output_norm: Normalization,
                 mass_factors=None):
        self.trials = trials
        masses = [t.body_mass_kg * f for t, f in zip(trials, mass_factors or [1.0] * len(trials))]
        self.X = [feature_map.from_trial(t, m) for t, m in zip(trials, masses)]
        y = [(targets(t, m) - output_norm.mean) / output_norm.std for t, m in zip(trials, masses)]
        self.valid = [np.isfinite(v).all(axis=1) for v in y]
        self.Y = [np.where(ok[:, None], v, 0.0).astype(np.float32) for v, ok in zip(y, self.valid)]

    def segments(self, length: int):
        """(trial index, start, stop) of consecutive segments of at most ``length`` samples."""
        return [(i, a, min(a + length, len(x)))
                for i, x in enumerate(self.X) for a in range(0, len(x), length)]

    def batch(self, segs):
        """Stack segments, zero-padded: X (B, T, F), Y (B, T, n_out), weight (B, T)."""
        T = max(b - a for _, a, b in segs)
        X = np.zeros((len(segs), T, self.X[0].shape[1]), np.float32)
        Y = np.zeros((len(segs), T, len(OUTPUTS)), np.float32)
        W = np.zeros((len(segs), T), np.float32)
        for k, (i, a, b) in enumerate(segs):
            X[k, :b - a], Y[k, :b - a], W[k, :b - a] = self.X[i][a:b], self.Y[i][a:b], self.valid[i][a:b]
        return X, Y, W


def fit_normalization(trials, feature_map: FeatureMap):
    """Feature and output normalization from training trials (missing samples excluded)."""
    raw = [feature_map.raw_arrays(t) for t in trials]
    features = Normalization.fit(np.concatenate([r[0] for r in raw]),
                                 np.concatenate([r[1] for r in raw]))
    y = np.concatenate([targets(t) for t in trials])
    outputs = Normalization.fit(np.nan_to_num(y), ~np.isfinite(y))
    return features, outputs


def mask_random_windows(X: np.ndarray, feature_map: FeatureMap, rate_hz: float,
                        rng: np.random.Generator, per_s: float = 0.1, window_s=(0.2, 3.0),
                        p_absent: float = 0.1):
    """In place: mark random windows of each non-IMU sensor group as missing (values 0, mask 1).

    Per segment (row of X) and group: with probability ``p_absent`` the sensor is absent for the
    whole segment; otherwise Poisson(``per_s`` * duration) windows of uniform length ``window_s``.
    """
    B, T, _ = X.shape
    n_values = feature_map.n_values
    start = 0
    for j, group in enumerate(feature_map.groups):
        cols = slice(start, start + len(GROUP_SIGNALS[group]))
        start = cols.stop
        if group == 'imu':
            continue
        for b in range(B):
            if rng.random() < p_absent:
                windows = [(0, T)]
            else:
                windows = []
                for _ in range(rng.poisson(per_s * T / rate_hz)):
                    a = int(rng.integers(T))
                    windows.append((a, a + int(rng.uniform(*window_s) * rate_hz)))
            for a, e in windows:
                X[b, a:e, cols] = 0.0
                X[b, a:e, n_values + j] = 1.0
    return X

"""The default evaluation test set: simulated subjects that training never saw.

Subjects come from ``make_cohort`` with :data:`COHORT_SEED` (training uses the paper cohort,
seed 0, and its own draws), each with walking at 1-6 km/h, running at 2.5 m/s and sit-to-stand,
with random force-sensor dropouts in the walking and running trials, plus one calibration walk
per subject (comfortable speed, no faults, its own seed) under ``calibration/``.

Layout of the folder (one rosbag2 MCAP bag per trial, written by
:func:`ankle_estimator.io.bags.write_trial_bag`, whose metadata ``custom_data`` holds the trial's
task, speed and subject)::

    DIR/test_set.json                 what was generated (the spec below)
    DIR/s00_walk_1.0kmh_t1/ ...       test bags (named as ankle_sim_bag names them)
    DIR/calibration/s00_calibration/  calibration walks
"""
import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ankle_sim.sim_bag import bag_name

MANIFEST = 'test_set.json'
CALIBRATION_DIR = 'calibration'
COHORT_SEED = 1000


@dataclass(frozen=True)
class EvalSetSpec:
    subjects: int = 3
    cohort_seed: int = COHORT_SEED
    duration_s: float = 15.0                  # per test trial [s]
    rate_hz: float = 200.0
    walk_speeds_kmh: tuple = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    run_speed_kmh: float = 9.0                # 2.5 m/s
    sit_to_stand: bool = True
    random_dropouts: int = 2                  # force-sensor dropout windows per walk / run
    dropout_s: float = 1.0                    # [s] each
    calibration_s: float = 40.0               # calibration walk [s]
    calibration_speed_kmh: float = 3.0
    trial_seed: int = 7000                    # base of the trials' seeds
    names: list = field(default_factory=list, compare=False)   # filled in the manifest


def _trials(spec: EvalSetSpec):
    """(name, task, speed, subject, seed, duration, with_dropouts, calibration) of every bag."""
    seed = spec.trial_seed
    for s in range(spec.subjects):
        tasks = [('walk', v) for v in spec.walk_speeds_kmh] + [('run', spec.run_speed_kmh)]
        if spec.sit_to_stand:
            tasks.append(('sit_to_stand', 0.0))
        for task, speed in tasks:
            seed += 1
            yield bag_name(s, task, speed, 1), task, speed, s, seed, spec.duration_s, True, False
        seed += 1
        yield (f'{CALIBRATION_DIR}/s{s:02d}_calibration', 'walk', spec.calibration_speed_kmh, s,
               seed, spec.calibration_s, False, True)


def generate_test_set(directory, spec: EvalSetSpec = EvalSetSpec(), progress: bool = True) -> Path:
    """Write the test set into ``directory`` (new, empty, or a previous test set, which is
    replaced). Returns the directory. Raises FileExistsError for a non-empty folder that is not
    a test set."""
    from ankle_sim.cohort import get_subject
    from ankle_sim.sensors import Faults
    from ankle_sim.simulate import simulate_trial
    from tqdm import tqdm

    from ankle_estimator.io.bags import write_trial_bag

    directory = Path(directory)
    if directory.exists() and any(directory.iterdir()):
        if not (directory / MANIFEST).is_file():
            raise FileExistsError(f'{directory}: not empty and not a test set ({MANIFEST} '
                                  f'missing), not overwriting')
        shutil.rmtree(directory)
    directory.mkdir(parents=True, exist_ok=True)
    trials = list(_trials(spec))
    names = []
    for name, task, speed, s, seed, duration, dropouts, _ in tqdm(
            trials, desc='test set', unit='bag', disable=not progress):
        faults = Faults(random_dropouts=spec.random_dropouts, dropout_s=spec.dropout_s) \
            if dropouts and task != 'sit_to_stand' else None
        trial = simulate_trial(get_subject(s, seed=spec.cohort_seed), task, speed,
                               duration_s=duration, rate_hz=spec.rate_hz, seed=seed, faults=faults)
        path = directory / name
        path.parent.mkdir(parents=True, exist_ok=True)
        write_trial_bag(path, trial)
        names.append(name)
    manifest = asdict(spec)
    manifest['names'] = names
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=1) + '\n')
    return directory


def describe(spec: EvalSetSpec) -> str:
    """One paragraph for docs/results.md."""
    walks = ', '.join(f'{v:g}' for v in spec.walk_speeds_kmh)
    return (f'{spec.subjects} simulated subjects of a cohort training never saw '
            f'(`make_cohort(seed={spec.cohort_seed})`), {spec.rate_hz:g} Hz; per subject '
            f'{spec.duration_s:g} s of walking at each of {walks} km/h, running at '
            f'{spec.run_speed_kmh:g} km/h' + (', sit-to-stand' if spec.sit_to_stand else '')
            + f'; {spec.random_dropouts} random force-sensor dropouts of {spec.dropout_s:g} s in '
            f'every walk and run; a {spec.calibration_s:g} s calibration walk at '
            f'{spec.calibration_speed_kmh:g} km/h per subject (no faults).')

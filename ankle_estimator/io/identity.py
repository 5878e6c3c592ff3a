"""Who and what a bag records: the one rule of ``ankle_eval``, ``ankle_train --bags`` and the
matching of calibration walks to bags.

Per trial of a bag (:func:`trial_identities`): ``dataset``, ``subject``, ``task``,
``speed_kmh``, ``body_mass_kg``, the trial's stamp range, and ``person``, the subject's identity
across bags, or None where nothing establishes it. In order of precedence:

* a sidecar ``BAG.json`` (``ankle_import`` writes one; keys ``dataset``, ``subject``, ``task``,
  ``speed_kmh``, ``body_mass_kg``): the person is ``"<dataset>/<subject>"``;
* the trial list :func:`ankle_estimator.io.bags.write_trial_bag` stores in a simulated bag's
  metadata: dataset ``simulated``, subject = the cohort index; the person is
  ``"simulated/cohort<seed>/s<index>"`` (a cohort is a seed of :func:`ankle_sim.cohort.
  make_cohort`: subject 0 of seed 0 and subject 0 of seed 1000 are different people). Bags written
  before the cohort seed was recorded have no person;
* the bag's name (``walk``/``run``/``sit``, ``<v>kmh``, ``s<N>``/``subject<N>``): task, speed
  and subject number, but no person (a number in a file name says nothing about who it is).

What nothing says is "unknown" (subject -1, speed NaN).
"""
import json
import math
import re
from pathlib import Path
from typing import Optional

from ankle_estimator.io.bags import TRIALS_KEY, read_sidecar

UNKNOWN = 'unknown'
_NAME_PATTERNS = {
    'task': re.compile(r'(walk|run|sit)', re.I),
    'speed_kmh': re.compile(r'(\d+(?:[.p]\d+)?)\s*kmh', re.I),
    'subject_id': re.compile(r'(?:^|[_\-/])(?:s|subj|subject)(\d+)', re.I),
}
_NAME_TASKS = {'walk': 'walk', 'run': 'run', 'sit': 'sit_to_stand'}


def _number(value, default=math.nan) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def metadata_trials(path) -> list:
    """The simulated trial list of a bag folder's metadata.yaml, without reading its messages
    ([] when there is none or it cannot be read)."""
    import yaml
    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        return []
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        custom = info.get('custom_data') or {}
        return json.loads(custom[TRIALS_KEY]) if TRIALS_KEY in custom else []
    except (OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return []


def _from_trials(trials: list) -> list:
    out = []
    for t in trials:
        seed = t.get('cohort_seed')
        subject = int(t['subject_id'])
        out.append({'dataset': 'simulated', 'task': t['task'], 'speed_kmh': float(t['speed_kmh']),
                    'subject': subject, 'start_ns': int(t['start_ns']),
                    'end_ns': int(t['start_ns']) + int(round(t['n'] / t['rate_hz'] * 1e9)),
                    'body_mass_kg': t.get('body_mass_kg'),
                    'person': None if seed is None else f'simulated/cohort{int(seed)}/s{subject}'})
    return out


def _from_name(path: Path) -> dict:
    name = path.stem if path.is_file() else path.name
    m = _NAME_PATTERNS['task'].search(name)
    task = _NAME_TASKS[m.group(1).lower()] if m else UNKNOWN
    m = _NAME_PATTERNS['speed_kmh'].search(name)
    speed = float(m.group(1).replace('p', '.')) if m else math.nan
    m = _NAME_PATTERNS['subject_id'].search(name)
    return {'dataset': UNKNOWN, 'task': task, 'speed_kmh': speed,
            'subject': int(m.group(1)) if m else -1, 'start_ns': None, 'end_ns': None,
            'body_mass_kg': None, 'person': None}


def trial_identities(path, trials: list, sidecar: Optional[dict] = None) -> list:
    """Identity and stamp range of every trial of the bag at ``path`` (see the module doc);
    ``trials``: its metadata trial list (``BagData.trials`` or :func:`metadata_trials`),
    ``sidecar``: its sidecar (None = read it; BagError when it is unreadable)."""
    path = Path(path)
    side = read_sidecar(path) if sidecar is None else sidecar
    out = _from_trials(trials) if trials else [_from_name(path)]
    if not side:
        return out
    for info in out:
        info['dataset'] = str(side.get('dataset', info['dataset']))
        info['task'] = str(side.get('task', info['task']))
        info['speed_kmh'] = _number(side.get('speed_kmh', info['speed_kmh']))
        subject = side.get('subject', side.get('subject_id'))
        if subject is not None:
            info['subject'] = subject if isinstance(subject, int) else str(subject)
            info['person'] = (f'{info["dataset"]}/{info["subject"]}'
                              if info['dataset'] != UNKNOWN else None)
        info['body_mass_kg'] = _number(side.get('body_mass_kg'), info['body_mass_kg'])
    return out


def subject_name(info: dict, path) -> str:
    """A name that groups the trials of one subject (training splits): the person where known,
    else ``"<dataset>/<subject>"``, else ``"<dataset>/<bag name>"``."""
    if info['person'] is not None:
        return info['person']
    subject = info['subject'] if info['subject'] != -1 else Path(path).name
    return f'{info["dataset"]}/{subject}'


def describe_person(info: dict) -> str:
    """The person of ``info`` for a message ('simulated subject 0 (identity not recorded)'
    when it has none)."""
    if info['person'] is not None:
        return info['person']
    return f'{info["dataset"]} subject {info["subject"]} (identity not recorded)'

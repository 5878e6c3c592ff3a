"""Which files make one trial, and what the dataset says about it (name, subject, task, speed,
body mass, sensor placement).

Trials: every C3D with, from its folder, ``<stem>_ik.mot``/``.sto`` (OpenSim IK of it) and the
Xsens exports ``<stem>-*.txt``; the OpenSim files left over grouped by name less their ``_ik`` /
``_grf`` ending (``Run_3_ik.mot.gz`` + ``Run_3_grf.mot.gz``). Datasets are recognised by their
file names: Schreiber 2019 (``<7 digits>_C<n>_<nn>.c3d``), Hamner 2013 (``subjectNN/Run_S_*``),
Kuopio (a C3D with Xsens exports); anything else is a generic lab trial.
"""
import csv
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from ankle_estimator.labdata import readers
from ankle_estimator.labdata.recording import LabDataError, log

#: Kuopio gait dataset: Xsens MTw device id -> (side, segment)
KUOPIO_PLACEMENT = {'00B42DAE': ('right', 'shank'), '00B42D48': ('right', 'foot'),
                    '00B42DA2': ('right', 'thigh'), '00B42D53': ('left', 'shank'),
                    '00B42D4E': ('left', 'foot'), '00B42D4D': ('left', 'thigh'),
                    '00B42DA3': ('', 'pelvis')}
_SCHREIBER = re.compile(r'^(?P<subject>\d{7})_(?P<cond>C\d)_(?P<nn>\d+)$')
_SCHREIBER_SPEED_KMH = {'C4': 4.0, 'C5': 5.4}   # self-selected ~1.1 m/s, fast ~1.5 m/s (Schreiber 2019)
_HAMNER = re.compile(r'^Run_(?P<speed>\d+)$')
_OPENSIM_SUFFIX = re.compile(r'(_ik|_grf)?\.(mot|sto)(\.gz)?$', re.I)
_KUOPIO_SPEED = {'comf': 'comfortable', 'slow': 'slow', 'fast': 'fast'}


@dataclass
class TrialFiles:
    """The files of one trial and what its dataset tells about it."""
    files: list
    name: str                       # bag name
    dataset: str
    subject: str
    task: str = 'walk'
    speed_kmh: float = None         # nominal, from the dataset (None: measured or unknown)
    speed_note: str = ''
    placement: dict = field(default_factory=dict)   # IMU device id -> (side, segment)
    anthropometrics: dict = field(default_factory=dict)   # 'mass_kg', 'height_m', 'source'

    @property
    def subject_id(self) -> int:
        """A stable non-negative int for the bag metadata (CRC-32 of dataset/subject)."""
        return zlib.crc32(f'{self.dataset}/{self.subject}'.encode()) & 0x7FFFFFFF


def _stem(path: Path) -> str:
    return _OPENSIM_SUFFIX.sub('', path.name) if _OPENSIM_SUFFIX.search(path.name) else path.stem


def candidate_files(sources: list, fmt: str) -> list:
    """``(path, format)`` of every lab file in ``sources`` (files as given, folders searched);
    other files in folders are ignored, a given file of unknown format is an error."""
    out = []
    for src in map(Path, sources):
        if src.is_dir():
            for path in sorted(p for p in src.rglob('*') if p.is_file()):
                try:
                    name = readers.detect_format(path)
                except LabDataError:
                    continue
                if fmt in ('auto', name):
                    out.append((path, name))
        else:
            name = readers.detect_format(src) if fmt == 'auto' else fmt
            if not readers.READERS[name].detect(src):
                raise LabDataError(f'{src}: not a {name} file')
            out.append((src, name))
    return out


def group_trials(files: list) -> list:
    """:class:`TrialFiles` of ``(path, format)`` pairs (module doc)."""
    remaining = dict(files)
    trials = []
    for path in [p for p, f in files if f == 'c3d']:
        remaining.pop(path)
        group = [path]
        for other, fmt in list(remaining.items()):
            if other.parent != path.parent:
                continue
            if (fmt == 'opensim' and _stem(other) == path.stem and '_ik' in other.name.lower()) or \
               (fmt == 'xsens' and other.name.startswith(path.stem + '-')):
                del remaining[other]
                group.append(other)
        trials.append(describe(group, dict(files)))
    by_name = {}
    for path, fmt in remaining.items():
        if fmt == 'xsens':
            log.warning('%s: an Xsens export without a C3D of its trial (%s-*.txt); skipped',
                        path, path.name.split('-')[0])
            continue
        by_name.setdefault((path.parent, _stem(path)), []).append(path)
    for (_, _), group in sorted(by_name.items()):
        trials.append(describe(sorted(group, key=lambda p: '_grf' in p.name.lower()), {}))
    return trials


def describe(group: list, formats: dict) -> TrialFiles:
    """Name, dataset and dataset facts of one trial's files (``group[0]`` names it; ``formats``:
    path -> format name)."""
    first = group[0]
    stem = _stem(first)
    if (m := _SCHREIBER.match(stem)) and first.suffix.lower() == '.c3d':
        trial = TrialFiles(group, f'schreiber2019_{stem}', 'schreiber2019', m['subject'],
                           speed_kmh=_SCHREIBER_SPEED_KMH.get(m['cond']),
                           speed_note=f'condition {m["cond"]}')
        trial.anthropometrics = _anthropometrics(first, m['subject'])
        return trial
    if (m := _HAMNER.match(stem)) and re.match(r'^subject\d+$', first.parent.name):
        return TrialFiles(group, f'hamner2013_{first.parent.name}_{stem}', 'hamner2013',
                          first.parent.name, task='run', speed_kmh=float(m['speed']) * 3.6,
                          speed_note=f'treadmill belt Run_{m["speed"]}: {m["speed"]} m/s')
    imus = [p for p in group if formats.get(p) == 'xsens']
    ids = {p.stem.rsplit('_', 1)[-1] for p in imus}
    if ids & set(KUOPIO_PLACEMENT):
        note = next((v for k, v in _KUOPIO_SPEED.items() if f'_{k}_' in f'_{stem}_'), '')
        return TrialFiles(group, '', 'kuopio', '', speed_note=f'{note} speed'.strip(),
                          placement=KUOPIO_PLACEMENT)
    return TrialFiles(group, '', 'lab', '', task='run' if 'run' in stem.lower() else 'walk')


def finish_name(trial: TrialFiles, subject_from_file: str) -> None:
    """Fill the subject (the C3D's SUBJECTS:NAMES, else the folder's name, when the dataset
    left it open) and the bag name."""
    if not trial.subject:
        trial.subject = subject_from_file or trial.files[0].parent.name or 'unknown'
    if not trial.name:
        trial.name = f'{trial.dataset}_{trial.subject}_{_stem(trial.files[0])}'
    trial.name = re.sub(r'[^A-Za-z0-9_.-]+', '_', trial.name)


def _anthropometrics(path: Path, subject: str) -> dict:
    """Mass [kg] and height [m] of ``subject`` from an ``anthropometrics.csv`` in the trial's
    folder or one of its two parents ({} if none lists it)."""
    for folder in (path.parent, path.parent.parent, path.parent.parent.parent):
        table = folder / 'anthropometrics.csv'
        if not table.is_file():
            continue
        with table.open(newline='') as f:
            for row in csv.DictReader(f):
                if row.get('subjectID', '').strip() == subject:
                    try:
                        return {'mass_kg': float(row['mass']), 'height_m': float(row['height']),
                                'source': str(table)}
                    except (KeyError, ValueError):
                        raise LabDataError(f'{table}: no numeric mass/height for {subject}') from None
    return {}

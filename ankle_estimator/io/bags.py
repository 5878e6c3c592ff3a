"""rosbag2 bags of the topic contract: write simulated trials, read sensor bags back (no rclpy).

Writing (:func:`write_trial_bag`) produces what ``ros2 bag record -s mcap`` writes on Jazzy: a
folder with ``metadata.yaml`` (version 9) and one ``.mcap`` file, every topic with the QoS a
sensor-data publisher offers (:data:`SENSOR_DATA_QOS`, as rosbag2 records it from discovery).
The folder appears only when complete: it is written as ``NAME.partial/NAME`` and renamed.

Reading (:func:`read_sensor_bag`) accepts a rosbag2 folder (MCAP or sqlite3 storage, metadata
versions 8 and 9, as Humble to Kilted record them) or a bare ``.mcap``/``.db3`` file, takes the
contract topics (optionally under a namespace) and ignores all others. A truncated MCAP is read
up to where it breaks, with a :class:`BagWarning`.

Alignment (:func:`align_to_imu`, :func:`iter_measurements`): the estimators step once per
``/imu`` message, in header-stamp order. Another sensor's message is attached to the IMU sample
whose stamp equals its own or, failing that, to the first IMU sample at most ``tolerance_s``
after it (default: half the median IMU period), so a message never serves two IMU samples and a
dropped force sample is a gap (``None``), never a repeat of the previous one. ``/emg`` has no
header: its stamp is that of the last ``/imu`` message logged at or before it (a sample's
messages are published IMU first, so this holds even when a recorder fell behind and logged a
burst), or, before the first IMU message, its log time shifted by the median IMU log-to-stamp
offset.
"""
import json
import shutil
import warnings
from collections import namedtuple
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer

from ankle_estimator import contract as c
from ankle_estimator.interface import Measurement, one_line
from ankle_estimator.io.mcap_chunks import append_to_rosbags, read_fixed_size
from ankle_estimator.io.messages import (TYPESTORE, DecodeError, decodable, decode, decode_rows,
                                         trial_rows)

#: Stamp of the first sample of a written bag [ns since the epoch] (2023-11-14T22:13:20Z), so
#: that bags are reproducible and carry plausible wall-clock stamps.
DEFAULT_START_NS = 1_700_000_000 * 1_000_000_000
#: Pause between consecutive trials written into one bag [s].
TRIAL_GAP_S = 1.0
#: Metadata key under which :func:`write_trial_bag` stores a JSON list describing its trials.
TRIALS_KEY = 'ankle_sim.trials'

_INFINITE = QosTime(9223372036, 854775807)   # RMW_DURATION_INFINITE as rosbag2 writes it
#: Offered QoS of an ``rclpy.qos.qos_profile_sensor_data`` publisher as ``ros2 bag record``
#: stores it (discovery reports neither history nor depth).
SENSOR_DATA_QOS = (Qos(QosHistory.UNKNOWN, 0, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
                       _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False),)
_MCAP_MAGIC = b'\x89MCAP0\r\n'
_SQLITE_MAGIC = b'SQLite format 3\x00'


class BagError(ValueError):
    """A bag that cannot be read or written; the message names the file and the problem."""


class BagWarning(UserWarning):
    """A bag was read only in part (truncated MCAP)."""


def topic_name(topic: str, namespace: str = '') -> str:
    """Contract ``topic`` under ``namespace`` (``'/robot1'`` or ``'robot1'`` -> ``/robot1/imu``)."""
    ns = namespace.strip('/')
    return f'/{ns}{topic}' if ns else topic


# --- sidecars -----------------------------------------------------------------------------------
def sidecar_path(path) -> Path:
    """The JSON sidecar of a bag (``ankle_import`` writes one): ``BAG.json`` beside a bag folder,
    ``NAME.json`` for a bare ``NAME.mcap``/``.db3``."""
    path = Path(path)
    return path.with_suffix('.json') if path.is_file() else path.with_name(path.name + '.json')


def read_sidecar(path) -> dict:
    """The sidecar of the bag at ``path`` as a dict ({} when there is none); BagError naming the
    file when it is unreadable or not a JSON object."""
    sidecar = sidecar_path(path)
    if not sidecar.is_file():
        return {}
    try:
        info = json.loads(sidecar.read_text())
    except (OSError, ValueError) as err:
        raise BagError(f'{sidecar}: unreadable sidecar ({err})') from None
    if not isinstance(info, dict):
        raise BagError(f'{sidecar}: the sidecar is not a JSON object')
    return info


# --- finding ------------------------------------------------------------------------------------
def is_bag(path: Path) -> bool:
    """A rosbag2 folder (with metadata.yaml) or a bare .mcap / .db3 file."""
    return (path.is_dir() and (path / 'metadata.yaml').is_file()) or \
        (path.is_file() and path.suffix in ('.mcap', '.db3'))


def find_bags(paths, skip_calibration: bool = True) -> list:
    """Bags named or found (recursively, sorted) under ``paths``; folders named
    ``calibration`` are skipped when ``skip_calibration``."""
    out = []
    for p in map(Path, paths):
        if not p.exists():
            raise BagError(f'{p}: no such file or directory')
        if is_bag(p):
            out.append(p)
        elif p.is_dir():
            found = _search(p, skip_calibration)
            if not found:
                raise BagError(f'{p}: no bag found in this folder')
            out += found
        else:
            raise BagError(f'{p}: not a bag (a rosbag2 folder, .mcap or .db3 file) or a folder')
    return out


def _search(folder: Path, skip_calibration: bool) -> list:
    out = []
    for child in sorted(folder.iterdir()):
        if is_bag(child):
            out.append(child)
        elif child.is_dir() and not child.name.endswith('.partial') and \
                not (skip_calibration and child.name == 'calibration'):
            out += _search(child, skip_calibration)
    return out


# --- writing ------------------------------------------------------------------------------------
def _trial_info(trial, start_ns: int) -> dict:
    return {'task': trial.task, 'speed_kmh': float(trial.speed_kmh), 'subject_id': int(trial.subject_id),
            'cohort_seed': int(trial.cohort_seed),
            'body_mass_kg': float(trial.body_mass_kg), 'height_m': float(trial.height_m),
            'seed': int(trial.seed), 'rate_hz': float(trial.rate_hz), 'n': int(trial.n),
            'start_ns': int(start_ns), 'noise_std': trial.noise_std, 'faults': trial.faults}


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f'cannot store {type(value).__name__} in bag metadata')


class StreamWriter:
    """A rosbag2 bag being written (MCAP by default), at ``NAME.partial/NAME`` until closed.

    ``add_topic(name, msgtype, qos)`` registers a topic (any time before its first message);
    ``write(name, log_ns, data)`` appends one raw CDR message; ``close()`` writes the index and
    metadata and renames the bag to its final path; ``abort()`` leaves the ``.partial`` folder.
    """

    def __init__(self, path, version: int = 9, storage: str = 'mcap', custom_data: dict = None,
                 compress: bool = False):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already, not overwriting')
        self.partial = self.path.with_name(self.path.name + '.partial')
        if self.partial.exists():
            raise BagError(f'{self.partial}: exists (an unfinished bag?), remove it first')
        self.partial.mkdir(parents=True)
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.partial / self.path.name, version=version, storage_plugin=plugin)
        if compress:   # zstd chunks inside the MCAP, as rosbag2's mcap storage presets do
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        self._writer.open()
        self.connections = {}
        self.count = 0

    def add_topic(self, name: str, msgtype: str, qos=SENSOR_DATA_QOS) -> None:
        """Register topic ``name`` of ``msgtype`` with its publishers' offered QoS profiles."""
        self.connections[name] = self._writer.add_connection(
            name, msgtype, typestore=TYPESTORE, offered_qos_profiles=tuple(qos))

    def write(self, name: str, log_ns: int, data) -> None:
        self._writer.write(self.connections[name], int(log_ns), data)
        self.count += 1

    def write_many(self, names: list, which: np.ndarray, log_ns: np.ndarray, payload: bytes,
                   starts: np.ndarray) -> None:
        """Append messages in this order: message ``k`` on topic ``names[which[k]]``, logged at
        ``log_ns[k]`` [ns], its CDR bytes ``payload[starts[k]:starts[k + 1]]``; as whole MCAP
        chunks when the storage allows it (:mod:`ankle_estimator.io.mcap_chunks`), else one by
        one."""
        ids = np.array([self.connections[n].id for n in names], np.int64)[which]
        if not append_to_rosbags(self._writer, ids, np.asarray(log_ns, np.int64), payload,
                                 starts):
            data = memoryview(payload)
            for k, (i, ts) in enumerate(zip(which.tolist(), log_ns.tolist())):
                self.write(names[i], ts, data[starts[k]:starts[k + 1]])
            return
        self.count += len(which)

    def close(self) -> Path:
        self._writer.close()
        (self.partial / self.path.name).rename(self.path)
        self.partial.rmdir()
        return self.path

    def abort(self) -> None:
        self._writer.abort()


def write_trial_bag(path, trials, truth: bool = True, namespace: str = '',
                    start_ns: int = DEFAULT_START_NS, storage: str = 'mcap',
                    version: int = 9, compress: bool = False) -> Path:
    """Write one trial or a list of trials (one after the other) as a rosbag2 bag folder.

    Trial ``k + 1`` starts ``TRIAL_GAP_S`` after the last sample of trial ``k``; the first at
    ``start_ns``. Messages are logged at their sample's true time ``trial.t`` (header stamps may
    carry the jitter fault). ``truth`` adds the ground-truth
    topics; ``namespace`` prefixes every contract topic; ``storage`` is ``'mcap'`` (default) or
    ``'sqlite3'``; ``version`` the metadata version (9 as Jazzy, or 8); ``compress`` zstd-compresses
    the MCAP chunks (smaller files, any MCAP reader handles it). The trials' identity is
    stored as JSON in the metadata's ``custom_data[TRIALS_KEY]``. Returns the bag folder; on an
    error (or Ctrl-C) nothing is left behind.
    """
    trials = list(trials) if isinstance(trials, (list, tuple)) else [trials]
    if not trials:
        raise BagError(f'{path}: no trials to write')
    starts, t0 = [], int(start_ns)
    for trial in trials:
        starts.append(t0)
        t0 += int(round((float(trial.t[-1]) + TRIAL_GAP_S) * 1e9)) if trial.n else 0
    info = json.dumps([_trial_info(t, s) for t, s in zip(trials, starts)], default=_jsonable)
    out = StreamWriter(path, version=version, storage=storage, custom_data={TRIALS_KEY: info},
                       compress=compress)
    try:
        rows = [trial_rows(trial, start, truth) for trial, start in zip(trials, starts)]
        used = {tr.topic for per_trial in rows for tr in per_trial if len(tr.stamp_ns)}
        for topic in c.SENSOR_TOPICS + (c.TRUTH_TOPICS if truth else ()):
            if topic in used:     # a topic without messages (no EMG in the source) is left out
                out.add_topic(topic_name(topic, namespace), c.TOPIC_TYPES[topic])
        for per_trial in rows:
            _write_rows(out, [tr for tr in per_trial if tr.topic in used], namespace)
    except BaseException:
        out.abort()
        shutil.rmtree(out.partial, ignore_errors=True)   # nothing half-written stays behind
        raise
    return out.close()


def _write_rows(out: StreamWriter, topic_rows: list, namespace: str) -> None:
    """Write the messages of several topics in log-time order (ties: contract topic order)."""
    stamps = np.concatenate([tr.log_ns for tr in topic_rows])
    which = np.concatenate([np.full(len(tr.stamp_ns), i) for i, tr in enumerate(topic_rows)])
    index = np.concatenate([np.arange(len(tr.stamp_ns)) for tr in topic_rows])
    order = np.lexsort((which, stamps))
    buffers = [memoryview(tr.rows.tobytes()) for tr in topic_rows]
    sizes = [tr.rows.shape[1] for tr in topic_rows]
    topics = [topic_name(tr.topic, namespace) for tr in topic_rows]
    write = out.write
    for k, i, ts in zip(which[order].tolist(), index[order].tolist(), stamps[order].tolist()):
        size = sizes[k]
        write(topics[k], ts, buffers[k][i * size:(i + 1) * size])


# --- reading ------------------------------------------------------------------------------------
@dataclass
class Series:
    """The messages of one contract topic, sorted by header stamp."""
    stamp_ns: np.ndarray                 # (n,) int64 header stamp [ns] (/emg: derived, see module)
    log_ns: np.ndarray                   # (n,) int64 bag log time [ns]
    values: dict                         # field name -> (n,) or (n, 4) array, see messages.FIELDS

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @property
    def stamp(self) -> np.ndarray:
        """Header stamps [s since the epoch], float64."""
        return self.stamp_ns / 1e9


@dataclass
class BagData:
    """Contract topics of one bag. ``topics`` maps contract topic names (without namespace) to
    :class:`Series` and holds only topics that have messages."""
    path: str
    topics: dict
    ignored_topics: list = field(default_factory=list)   # other topics in the bag
    custom_data: dict = field(default_factory=dict)      # metadata.yaml custom_data (folders)
    truncated: bool = False                              # read only up to a break in the file
    undecodable: dict = field(default_factory=dict)      # topic -> messages skipped (garbage)

    def get(self, topic: str) -> Optional[Series]:
        return self.topics.get(topic)

    @property
    def imu(self) -> Optional[Series]:
        return self.topics.get(c.IMU)

    @property
    def has_truth(self) -> bool:
        return c.ANKLE_TRUTH in self.topics or c.GRF_TRUTH in self.topics

    @property
    def trials(self) -> list:
        """Trial descriptions stored by :func:`write_trial_bag` (empty for other bags)."""
        return json.loads(self.custom_data[TRIALS_KEY]) if TRIALS_KEY in self.custom_data else []


def _bag_kind(path: Path) -> str:
    """'folder', 'mcap' or 'sqlite3'; raises BagError for anything else."""
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir():
        if (path / 'metadata.yaml').is_file():
            return 'folder'
        stray = sorted(path.rglob('*.mcap'))
        hint = f' (an unfinished recording? read {stray[0]} directly)' if stray else ''
        raise BagError(f'{path}: not a rosbag2 folder, it has no metadata.yaml{hint}')
    with path.open('rb') as f:
        head = f.read(16)
    if not head:
        raise BagError(f'{path}: empty file')
    if head.startswith(_MCAP_MAGIC):
        return 'mcap'
    if head.startswith(_SQLITE_MAGIC):
        return 'sqlite3'
    raise BagError(f'{path}: not a bag (neither a rosbag2 folder, an MCAP nor a sqlite3 file)')


def _metadata(path: Path) -> dict:
    """``rosbag2_bagfile_information`` of the folder ``path``'s metadata.yaml."""
    import yaml
    try:
        loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)    # libyaml's: 10x faster
        meta = yaml.load((path / 'metadata.yaml').read_text(), Loader=loader)
        meta = meta['rosbag2_bagfile_information']
        if not isinstance(meta, dict):
            raise TypeError('not a mapping')
        return meta
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(f'{path / "metadata.yaml"}: unreadable metadata ({one_line(err)})') from None


def _storage_files(path: Path, kind: str) -> list:
    if kind != 'folder':
        return [path]
    try:
        return [path / Path(p).name for p in _metadata(path)['relative_file_paths']]
    except (KeyError, TypeError) as err:
        raise BagError(f'{path / "metadata.yaml"}: unreadable metadata ({err})') from None


def _file_counts(path: Path, kind: str) -> dict:
    """File name -> (message count, end log time [ns]) as the folder's metadata.yaml lists
    them (rosbag2 writes both per file), for telling what a damaged file lost."""
    if kind != 'folder':
        return {}
    out = {}
    for f in _metadata(path).get('files') or ():
        try:
            end = (int(f['starting_time']['nanoseconds_since_epoch'])
                   + int(f['duration']['nanoseconds']))
            out[Path(f['path']).name] = (int(f['message_count']), end)
        except (KeyError, TypeError, ValueError):
            continue
    return out


def read_sensor_bag(path, namespace: str = '', truth: bool = True,
                    remap: Optional[dict] = None) -> BagData:
    """Read the contract topics of a bag (see the module doc) into numpy :class:`Series`.

    ``namespace`` selects contract topics under it (``/ns/imu``); ``truth=False`` skips the
    ground-truth topics; ``remap`` {contract topic: its name in the bag} reads those topics
    under other names (:mod:`ankle_estimator.io.remap`). Raises :class:`BagError` when the path
    is missing, is not a bag, is empty or corrupt, or holds no contract topic. What is read only
    in part (a truncated or corrupt file of the bag, a file its metadata names that is missing,
    a message that does not decode, a connection of another type on a contract topic) gives a
    :class:`BagWarning` saying what was lost; the rest is read.
    """
    path = Path(path)
    kind = _bag_kind(path)
    wanted = {(remap or {}).get(t) or topic_name(t, namespace): t
              for t in c.SENSOR_TOPICS + (c.TRUTH_TOPICS if truth else ())}
    files = _storage_files(path, kind)
    present = [f for f in files if f.is_file()]
    fast = _read_fixed_layouts(path, kind, files, wanted)
    if fast is not None:
        topics, ignored, custom = fast
        return BagData(str(path), _series(topics), sorted(ignored), custom, False, {})
    try:
        if len(present) < len(files):
            raise FileNotFoundError('a storage file is missing')
        raw, ignored, custom = _read_with_rosbags(path, wanted)
        truncated = False
    except BagError:
        raise
    except Exception as err:   # noqa: BLE001 - whatever a damaged file makes the reader raise
        _missing_files(path, files, present, _file_counts(path, kind))
        if kind == 'sqlite3' or not all(f.suffix == '.mcap' for f in files):
            raise BagError(f'{path}: corrupt bag ({one_line(err)})') from None
        raw, ignored, truncated = _read_mcap_stream(path, present, wanted, _file_counts(path, kind))
        truncated = truncated or len(present) < len(files)
        custom = dict(_metadata(path).get('custom_data') or {}) if kind == 'folder' else {}
    if not any(msgs for msgs, _ in raw.values()):
        found = ', '.join(sorted(ignored)) or 'no messages'
        raise BagError(f'{path}: no contract topic {sorted(wanted)} in the bag ({found})')
    undecodable = _drop_undecodable(path, raw)
    if not any(msgs for msgs, _ in raw.values()):
        raise BagError(f'{path}: no decodable contract message in the bag')
    try:
        topics = _series({topic: (decode(topic, msgs), np.asarray(logs, np.int64))
                          for topic, (msgs, logs) in raw.items() if msgs})
    except DecodeError as err:
        raise BagError(f'{path}: {err}') from None
    return BagData(str(path), topics, sorted(ignored), custom, truncated, undecodable)


def _missing_files(path: Path, files: list, present: list, counts: dict) -> None:
    """BagError if none of the storage ``files`` that metadata.yaml names exists, a BagWarning
    per missing one otherwise (its messages are lost, the others are read)."""
    missing = [f.name for f in files if f not in present]
    if not missing:
        return
    if not present:
        stray = sorted(p.name for p in path.glob('*.mcap')) + sorted(p.name for p in path.glob('*.db3'))
        hint = f'; the folder has {", ".join(stray)} (renamed? read it directly)' if stray else ''
        raise BagError(f'{path}: metadata.yaml names {", ".join(missing)}, which does not '
                       f'exist{hint}')
    for name in missing:
        lost = f'its {counts[name][0]} messages' if name in counts else 'its messages'
        warnings.warn(f'{path}: {name}, a part of the bag that metadata.yaml names, is missing: '
                      f'{lost} are lost, the other parts are read', BagWarning, stacklevel=3)


def _read_with_rosbags(path: Path, wanted: dict):
    raw = {}
    with Reader(path) as reader:
        conns, ignored, other_type = [], set(), []
        for conn in reader.connections:
            if conn.topic not in wanted:
                ignored.add(conn.topic)
            elif conn.msgtype == c.TOPIC_TYPES[wanted[conn.topic]]:
                conns.append(conn)
            else:
                other_type.append(conn)
        _check_other_types(path, other_type, {conn.topic for conn in conns},
                           lambda conn: conn.msgcount)
        for conn, log_ns, data in reader.messages(conns):
            msgs, logs = raw.setdefault(wanted[conn.topic], ([], []))
            msgs.append(data)
            logs.append(log_ns)
        custom = dict(getattr(reader.storage.metadata, 'custom', None) or {})
    return raw, ignored, custom


def _check_other_types(path: Path, other: list, good_topics: set, count) -> None:
    """Connections on a contract topic with another type than the contract's: ignored with a
    BagWarning when the topic also has a connection of the right type, else BagError."""
    for conn in other:
        expected = c.TOPIC_TYPES.get(next((t for t in c.TOPIC_TYPES if conn.topic.endswith(t)),
                                          ''), '?')
        if conn.topic not in good_topics:
            raise BagError(f'{path}: topic {conn.topic} has type {conn.msgtype}, '
                           f'the contract says {expected}')
        warnings.warn(f'{path}: topic {conn.topic} also has a connection of type {conn.msgtype} '
                      f'({count(conn)} messages), ignored: the contract says {expected}',
                      BagWarning, stacklevel=4)


def _read_mcap_stream(path: Path, files: list, wanted: dict, counts: dict):
    """Read MCAP files record by record, each up to where it breaks (truncated or corrupt),
    with a BagWarning per broken file saying how much of it was read and what was lost
    (``counts``: its message count and end time from metadata.yaml, where known).

    Returns ``(raw, ignored topics, whether a file broke off)``."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    raw, ignored, broke, problems, lost = {}, set(), False, [], []
    schemas, channels, other_type = {}, {}, {}
    for file in files:
        read, last_ns = 0, None
        with open(file, 'rb') as stream:
            try:
                for record in StreamReader(stream).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record.name
                    elif isinstance(record, Channel):
                        channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
                        if record.topic not in wanted:
                            ignored.add(record.topic)
                    elif isinstance(record, Message):
                        read, last_ns = read + 1, record.log_time
                        topic, msgtype = channels.get(record.channel_id, ('', ''))
                        if topic not in wanted:
                            continue
                        if msgtype == c.TOPIC_TYPES[wanted[topic]]:
                            msgs, logs = raw.setdefault(wanted[topic], ([], []))
                            msgs.append(record.data)
                            logs.append(record.log_time)
                        else:
                            other_type[(topic, msgtype)] = other_type.get((topic, msgtype), 0) + 1
            except Exception as err:   # noqa: BLE001 - any break ends the readable part
                broke = True
                problems.append(f'{file}: {one_line(err)}')
                lost.append(_lost(file, read, last_ns, counts.get(file.name), err))
    if not any(msgs for msgs, _ in raw.values()) and problems:
        raise BagError(f'{path}: corrupt or truncated MCAP with no readable contract message '
                       f'in any of its {len(files)} file(s) ({"; ".join(problems)})')
    for text in lost:
        warnings.warn(text, BagWarning, stacklevel=3)
    Conn = namedtuple('Conn', 'topic msgtype msgcount')
    _check_other_types(path, [Conn(t, m, n) for (t, m), n in other_type.items()],
                       {t for t in wanted if wanted[t] in raw}, lambda conn: conn.msgcount)
    return raw, ignored, broke


def _lost(file: Path, read: int, last_ns, listed, err) -> str:
    """One line: how much of the broken MCAP ``file`` was read, and what was lost."""
    text = f'{file}: truncated or corrupt MCAP ({one_line(err)}); read its first {read} messages'
    if listed is None:
        return text + ', the rest of this file is lost'
    total, end_ns = listed
    if last_ns is None:
        return text + f' of {total}: all of them lost'
    return text + (f' of {total}: {total - read} lost, the last '
                   f'{max(end_ns - last_ns, 0) * 1e-9:.2f} s of this file')


def _drop_undecodable(path: Path, raw: dict) -> dict:
    """Remove the messages of ``raw`` that do not deserialize (as the node skips them), with a
    BagWarning per topic; returns topic -> how many were skipped."""
    skipped = {}
    for topic, (msgs, logs) in raw.items():
        good, problems = decodable(topic, msgs)
        if not problems:
            continue
        raw[topic] = ([msgs[i] for i in good.tolist()], [logs[i] for i in good.tolist()])
        skipped[topic] = len(problems)
        warnings.warn(f'{path}: {topic}: skipped {len(problems)} of {len(msgs)} messages that do '
                      f'not decode as {c.TOPIC_TYPES[topic]} (first: message {problems[0]})',
                      BagWarning, stacklevel=3)
    return skipped


def _read_fixed_layouts(path: Path, kind: str, files: list, wanted: dict):
    """The fast path of :func:`read_sensor_bag` for a rosbag2 folder of MCAP files whose
    contract topics each have one fixed message layout (what recorders of the contract's
    publishers write): ``({topic: (decoded columns, log_ns)}, ignored topics, custom data)``,
    or None when anything does not fit (then the per-message path reads the bag and reports
    what is wrong with it)."""
    if kind != 'folder' or not files or not all(f.suffix == '.mcap' and f.is_file()
                                                 for f in files):
        return None
    types = {name: c.TOPIC_TYPES[topic] for name, topic in wanted.items()}
    parts, ignored = {}, set()
    for file in files:
        found = read_fixed_size(file, types)
        if found is None:
            return None
        topics, others = found
        ignored |= others
        for name, (rows, log_ns) in topics.items():
            parts.setdefault(wanted[name], []).append((rows, log_ns))
    decoded = {}
    for topic, found in parts.items():
        if len({rows.shape[1] for rows, _ in found}) != 1:
            return None
        log_ns = np.concatenate([t for _, t in found])
        order = np.argsort(log_ns, kind='stable')      # the files' messages merged by log time
        values = decode_rows(topic, np.concatenate([r for r, _ in found])[order])
        if values is None:
            return None
        decoded[topic] = (values, log_ns[order])
    if not decoded:
        return None
    return decoded, ignored, dict(_metadata(path).get('custom_data') or {})


def _series(decoded: dict) -> dict:
    """{topic: (decoded columns, log_ns)} -> {topic: Series sorted by stamp} (EMG stamped)."""
    topics = {}
    for topic, (values, log_ns) in decoded.items():
        values = dict(values)
        stamp_ns = values.pop('stamp_ns', None)
        topics[topic] = (stamp_ns, log_ns, values)
    if c.EMG in topics:
        _, log_ns, values = topics[c.EMG]
        topics[c.EMG] = (_emg_stamps(log_ns, topics.get(c.IMU)), log_ns, values)
    out = {}
    for topic, (stamp_ns, log_ns, values) in topics.items():
        order = np.argsort(stamp_ns, kind='stable')
        out[topic] = Series(stamp_ns[order], log_ns[order], {k: v[order] for k, v in values.items()})
    return out


def _emg_stamps(emg_log: np.ndarray, imu) -> np.ndarray:
    """Header-less /emg: the stamp of the last /imu message logged at or before it (module doc)."""
    if imu is None or not len(imu[0]):
        return emg_log.copy()
    imu_stamp, imu_log, _ = imu
    by_log = np.argsort(imu_log, kind='stable')
    imu_log, imu_stamp = imu_log[by_log], imu_stamp[by_log]
    j = np.searchsorted(imu_log, emg_log, side='right') - 1
    offset = int(np.median(imu_log - imu_stamp))
    return np.where(j >= 0, imu_stamp[np.maximum(j, 0)], emg_log - offset)


# --- per-IMU-sample alignment -------------------------------------------------------------------
@dataclass
class Aligned:
    """Every contract value at every IMU sample (``n`` = number of /imu messages).

    ``values[name]`` has shape ``(n,)`` (``emg``: ``(n, 4)``) and ``present[topic]`` says where
    ``topic`` had a message for that IMU sample (NaN elsewhere; a published NaN stays NaN with
    ``present`` True). Names: ``gyro_y acc_z grf_z grf_x grf_torque_y knee emg`` and, when the
    bag has them, ``theta theta_dot ankle_moment grf_z_true grf_x_true grf_torque_true``.
    """
    stamp_ns: np.ndarray
    values: dict
    present: dict

    def __len__(self) -> int:
        return len(self.stamp_ns)


_ALIGNED_NAMES = {
    c.GRF: {'grf_z': 'force_z', 'grf_x': 'force_x', 'grf_torque_y': 'torque_y'},
    c.KNEE: {'knee': 'position'},
    c.EMG: {'emg': 'data'},
    c.ANKLE_TRUTH: {'theta': 'theta', 'theta_dot': 'theta_dot', 'ankle_moment': 'moment'},
    c.GRF_TRUTH: {'grf_z_true': 'force_z', 'grf_x_true': 'force_x', 'grf_torque_true': 'torque_y'},
}


def _match(imu_ns: np.ndarray, other_ns: np.ndarray, tol_ns: int) -> np.ndarray:
    """For every IMU stamp the index of the other topic's message attached to it, or -1."""
    if not len(other_ns):
        return np.full(len(imu_ns), -1)
    # the IMU sample a message goes to: the first one not before it, if within the tolerance
    target = np.searchsorted(imu_ns, other_ns, side='left')
    ok = target < len(imu_ns)
    ok[ok] = imu_ns[target[ok]] - other_ns[ok] <= tol_ns
    index = np.full(len(imu_ns), -1)
    np.maximum.at(index, target[ok], np.flatnonzero(ok))   # the latest of several wins
    return index


def align_to_imu(bag: BagData, tolerance_s: Optional[float] = None) -> Aligned:
    """Attach every topic to the IMU samples by the rule in the module doc."""
    imu = bag.imu
    if imu is None:
        raise BagError(f'{bag.path}: has no {c.IMU} messages, nothing to step the estimators on')
    if tolerance_s is None:
        tolerance_s = 0.5 * float(np.median(np.diff(imu.stamp_ns))) * 1e-9 if len(imu) > 1 else 0.0
    tol_ns = int(round(tolerance_s * 1e9))
    values = {'gyro_y': imu['gyro_y'].astype(np.float64), 'acc_z': imu['acc_z'].astype(np.float64)}
    present = {c.IMU: np.ones(len(imu), bool)}
    for topic, names in _ALIGNED_NAMES.items():
        series = bag.get(topic)
        if series is None and topic in c.TRUTH_TOPICS:
            continue
        index = _match(imu.stamp_ns, series.stamp_ns if series else np.zeros(0, np.int64), tol_ns)
        have = index >= 0
        present[topic] = have
        for name, src in names.items():
            shape = (len(imu), len(c.EMG_MUSCLES)) if name == 'emg' else (len(imu),)
            column = np.full(shape, np.nan)
            if series is not None:
                column[have] = series[src][index[have]]
            if src == 'torque_y':        # the message's REP 103 sign -> dorsiflexing positive
                column *= c.GRF_TORQUE_Y_SIGN
            values[name] = column
    return Aligned(imu.stamp_ns.copy(), values, present)


def iter_measurements(bag: BagData, tolerance_s: Optional[float] = None) -> Iterator[Measurement]:
    """One :class:`Measurement` per /imu message in stamp order (rule: module doc).

    ``Measurement.stamp`` is the IMU header stamp in seconds since the epoch (float); the exact
    stamp of the ``i``-th measurement is ``align_to_imu(bag).stamp_ns[i]`` / ``bag.imu.stamp_ns[i]``.
    """
    a = align_to_imu(bag, tolerance_s)
    v, p = a.values, a.present
    cols = {name: v[name].tolist() for name in ('gyro_y', 'acc_z', 'grf_z', 'grf_x',
                                                'grf_torque_y', 'knee')}
    grf, knee, emg = p[c.GRF].tolist(), p[c.KNEE].tolist(), p[c.EMG].tolist()
    stamps = (a.stamp_ns / 1e9).tolist()
    for i, stamp in enumerate(stamps):
        yield Measurement(
            stamp=stamp, gyro_y=cols['gyro_y'][i], acc_z=cols['acc_z'][i],
            grf_z=cols['grf_z'][i] if grf[i] else None,
            grf_x=cols['grf_x'][i] if grf[i] else None,
            grf_torque_y=cols['grf_torque_y'][i] if grf[i] else None,
            knee=cols['knee'][i] if knee[i] else None,
            emg=v['emg'][i] if emg[i] else None)

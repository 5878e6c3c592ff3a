"""Contract messages (:mod:`ankle_estimator.contract`) to and from numpy, as raw CDR bytes.

No rclpy: messages are built with rosbags' ROS 2 Jazzy typestore and packed many at a time with
:class:`~ankle_estimator.io.cdr_layout.FixedLayout`. The same bytes go into bags
(:mod:`ankle_estimator.io.bags`) and, published raw, onto ROS topics (``sim_node``).

Message content per simulated sample ``k`` of a :class:`~ankle_sim.trial.Trial` (header stamp
``start_ns + round(trial.stamp[k] * 1e9)``, logged at ``trial.t[k]``; a sensor topic only where
its ``*_published`` mask is True; truth topics at every sample, or where ``truth_published`` /
``grf_truth_published`` is True when the trial has those masks):

* ``/imu`` Imu, frame ``imu``: ``angular_velocity = (0, gyro_y, 0)``, ``linear_acceleration =
  (0, 0, acc_z)``, covariances ``diag(sigma^2)`` from ``trial.noise_std['gyro'|'acc']`` (0 when
  the trial has no noise), orientation identity with ``orientation_covariance[0] = -1``.
* ``/grf`` WrenchStamped, frame ``ankle``: ``force = (grf_x, 0, grf_z)``, ``torque = (0,
  -grf_torque_y, 0)`` (``contract.GRF_TORQUE_Y_SIGN``: the trial's moment is dorsiflexing
  positive, the message's REP 103).
* ``/knee/joint_states`` JointState ``name=['knee']``, ``position=[knee]`` (no velocity, effort).
* ``/emg`` Float32MultiArray, one dimension labelled ``TA,GAS,BF,VL`` (size 4), ``data = emg[k]``.
  It has no header: its log time is the sample's, and readers give it the stamp of the ``/imu``
  message logged with it.
* ``/ankle/ground_truth`` JointState ``name=['ankle']``: ``[theta], [theta_dot], [ankle_moment]``.
* ``/grf/ground_truth`` WrenchStamped, frame ``ankle``: ``force = (grf_x_true or 0, 0,
  grf_z_true)``, ``torque.y = -grf_torque_true``.
"""
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from rosbags.typesys import Stores, get_typestore

from ankle_estimator import contract as c
from ankle_estimator.io.cdr_layout import FixedLayout, LayoutError, rows_of

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types
EMG_LABEL = ','.join(c.EMG_MUSCLES)


@dataclass
class TopicRows:
    """``n`` serialized messages of one topic: row ``i`` of ``rows`` is stamped ``stamp_ns[i]``."""
    topic: str                 # contract topic name (without namespace)
    stamp_ns: np.ndarray       # (n,) int64 header stamp [ns] (/emg has no header)
    log_ns: np.ndarray         # (n,) int64 true sample time [ns]: when a recorder would log it
    sample: np.ndarray         # (n,) index of each message's sample in the trial
    rows: np.ndarray           # (n, size) uint8, one CDR message per row

    def messages(self):
        """The messages as ``bytes``, in order."""
        return [row.tobytes() for row in self.rows]


# --- templates: one message of each contract layout ---------------------------------------------
def _header(frame_id: str):
    return _T['std_msgs/msg/Header'](_T['builtin_interfaces/msg/Time'](0, 0), frame_id)


def _vector3():
    return _T['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0)


def _wrench_stamped():
    wrench = _T['geometry_msgs/msg/Wrench'](_vector3(), _vector3())
    return _T['geometry_msgs/msg/WrenchStamped'](_header(c.GRF_FRAME), wrench)


def _joint_state(joint: str, fields: tuple):
    values = {f: np.zeros(1 if f in fields else 0) for f in ('position', 'velocity', 'effort')}
    return _T['sensor_msgs/msg/JointState'](_header(''), [joint], **values)


def _imu():
    orientation_cov = np.zeros(9)
    orientation_cov[0] = -1.0
    return _T['sensor_msgs/msg/Imu'](
        _header(c.IMU_FRAME), _T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0),
        orientation_cov, _vector3(), np.zeros(9), _vector3(), np.zeros(9))


def _emg():
    dim = _T['std_msgs/msg/MultiArrayDimension'](EMG_LABEL, len(c.EMG_MUSCLES), len(c.EMG_MUSCLES))
    layout = _T['std_msgs/msg/MultiArrayLayout']([dim], 0)
    return _T['std_msgs/msg/Float32MultiArray'](layout, np.zeros(len(c.EMG_MUSCLES), np.float32))


@lru_cache(maxsize=None)
def contract_layout(topic: str) -> FixedLayout:
    """The :class:`FixedLayout` this package writes on contract ``topic``."""
    templates = {
        c.IMU: _imu, c.GRF: _wrench_stamped, c.GRF_TRUTH: _wrench_stamped, c.EMG: _emg,
        c.KNEE: lambda: _joint_state(c.KNEE_JOINT, ('position',)),
        c.ANKLE_TRUTH: lambda: _joint_state(c.ANKLE_JOINT, ('position', 'velocity', 'effort')),
    }
    return FixedLayout(TYPESTORE, c.TOPIC_TYPES[topic], templates[topic]())


# --- Trial -> rows ------------------------------------------------------------------------------
def to_ns(seconds, start_ns: int) -> np.ndarray:
    """``start_ns + round(seconds * 1e9)`` as int64 [ns]."""
    return int(start_ns) + np.round(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)


def _stamp_columns(stamp: np.ndarray) -> dict:
    sec, nanosec = np.divmod(stamp, 1_000_000_000)
    return {'header.stamp.sec': sec, 'header.stamp.nanosec': nanosec}


def _variance(trial, key: str) -> float:
    return float(trial.noise_std.get(key, 0.0) or 0.0) ** 2


def trial_rows(trial, start_ns: int, truth: bool = True) -> list:
    """Serialized contract messages of every sample of ``trial`` as :class:`TopicRows`.

    Sensor topics hold only the samples whose ``*_published`` mask is True; truth topics (if
    ``truth``) hold every sample, or those of the trial's ``truth_published`` (/ankle/ground_truth)
    and ``grf_truth_published`` (/grf/ground_truth) masks where it has them (not None).
    ``start_ns`` is the time of ``trial.t == 0`` [ns]: header stamps
    are ``start_ns + trial.stamp`` (jitter included), log times ``start_ns + trial.t``.
    """
    stamp = to_ns(trial.stamp, start_ns)
    log = to_ns(trial.t, start_ns)
    sample = np.arange(trial.n)
    columns = {   # per-sample values
        c.IMU: {'angular_velocity.y': trial.gyro_y, 'linear_acceleration.z': trial.acc_z},
        c.GRF: {'wrench.force.z': trial.grf_z, 'wrench.force.x': trial.grf_x,
                'wrench.torque.y': c.GRF_TORQUE_Y_SIGN * trial.grf_torque_y},
        c.KNEE: {'position': trial.knee},
        c.EMG: {'data': trial.emg},
    }
    diag = np.eye(3).ravel()
    constants = {c.IMU: {'angular_velocity_covariance': diag * _variance(trial, 'gyro'),
                         'linear_acceleration_covariance': diag * _variance(trial, 'acc')}}
    masks = {c.IMU: trial.imu_published, c.GRF: trial.grf_published,
             c.KNEE: trial.knee_published, c.EMG: trial.emg_published}
    if truth:
        columns[c.ANKLE_TRUTH] = {'position': trial.theta, 'velocity': trial.theta_dot,
                                  'effort': trial.ankle_moment}
        columns[c.GRF_TRUTH] = {'wrench.force.z': trial.grf_z_true,
                                'wrench.torque.y': c.GRF_TORQUE_Y_SIGN * trial.grf_torque_true}
        if getattr(trial, 'grf_x_true', None) is not None:
            columns[c.GRF_TRUTH]['wrench.force.x'] = trial.grf_x_true
        for topic, name in ((c.ANKLE_TRUTH, 'truth_published'), (c.GRF_TRUTH, 'grf_truth_published')):
            if getattr(trial, name, None) is not None:
                masks[topic] = getattr(trial, name)
    out = []
    for topic, cols in columns.items():
        keep = np.asarray(masks[topic], bool) if topic in masks else np.ones(trial.n, bool)
        picked = {path: np.asarray(values)[keep] for path, values in cols.items()}
        picked.update(constants.get(topic, {}))
        if topic != c.EMG:
            picked.update(_stamp_columns(stamp[keep]))
        rows = contract_layout(topic).pack(int(keep.sum()), picked)
        out.append(TopicRows(topic, stamp[keep], log[keep], sample[keep], rows))
    return out


# --- raw messages -> numpy ----------------------------------------------------------------------
#: What :func:`decode` extracts per contract topic: ``name -> field path`` or, for a JointState,
#: ``name -> (sequence field, joint name)``.
FIELDS = {
    c.IMU: {'gyro_y': 'angular_velocity.y', 'acc_z': 'linear_acceleration.z'},
    c.GRF: {'force_z': 'wrench.force.z', 'force_x': 'wrench.force.x',
            'torque_y': 'wrench.torque.y'},
    c.KNEE: {'position': ('position', c.KNEE_JOINT)},
    c.EMG: {'data': 'data'},
    c.ANKLE_TRUTH: {'theta': ('position', c.ANKLE_JOINT), 'theta_dot': ('velocity', c.ANKLE_JOINT),
                    'moment': ('effort', c.ANKLE_JOINT)},
    c.GRF_TRUTH: {'force_z': 'wrench.force.z', 'force_x': 'wrench.force.x',
                  'torque_y': 'wrench.torque.y'},
}


class DecodeError(ValueError):
    """Messages that do not carry what the contract says (e.g. a JointState without its joint)."""


def _joint_index(msg, topic: str, seq: str, joint: str):
    """Index of ``joint`` in ``msg.name`` if ``msg.<seq>`` has a value for it, else None (also
    for a sensor JointState without the joint: the assembler rejects it)."""
    if joint not in msg.name:
        if topic in c.SENSOR_TOPICS:
            return None
        raise DecodeError(f'{topic} has a JointState without joint {joint!r} (names {msg.name})')
    i = msg.name.index(joint)
    return i if i < len(getattr(msg, seq)) else None


def _get(msg, path: str):
    for part in path.split('.'):
        msg = getattr(msg, part)
    return msg


def decodable(topic: str, raw: list) -> tuple:
    """``(good, problems)``: the indices (int array) of the messages of ``raw`` that deserialize
    as ``topic``'s type, and one line per message that does not (garbage or empty bytes, a cut
    message, an absurd sequence length, a string that is not UTF-8), ``'#index: reason'``.

    Messages with the structure of the first good one are accepted as a whole (vectorized);
    only the others are deserialized one by one."""
    msgtype = c.TOPIC_TYPES[topic]
    ok = np.zeros(len(raw), bool)
    problems = {}
    template = None
    for i, m in enumerate(raw):
        template = _deserialize(m, msgtype)
        if not isinstance(template, str):
            ok[i] = True
            break
        problems[i] = template
        template = None
    if template is not None:
        try:
            layout = FixedLayout(TYPESTORE, msgtype, template)
        except LayoutError:
            layout = None
        if layout is not None:
            same = np.flatnonzero([len(m) == layout.size for m in raw])
            if len(same):
                ok[same[layout.matching(rows_of([raw[i] for i in same], layout.size))]] = True
        for i in np.flatnonzero(~ok).tolist():
            if i not in problems:
                result = _deserialize(raw[i], msgtype)
                if isinstance(result, str):
                    problems[i] = result
                else:
                    ok[i] = True
    return np.flatnonzero(ok), [f'#{i}: {why}' for i, why in sorted(problems.items())]


def _deserialize(data, msgtype: str):
    """The message, or a one-line reason why ``data`` is not one."""
    try:
        return TYPESTORE.deserialize_cdr(bytes(data), msgtype)
    except Exception as err:   # noqa: BLE001 - rosbags raises SerdeError, struct/Unicode errors
        return ' '.join(f'{type(err).__name__}: {err}'.split())


def decode(topic: str, raw: list) -> dict:
    """Numpy columns (per :data:`FIELDS`, plus ``stamp_ns`` except for /emg) of raw CDR messages.

    Equal-length messages of one layout are decoded vectorized; anything else (mixed layouts,
    big-endian CDR) one message at a time with the typestore. A JointState value the message
    does not carry (e.g. an empty ``velocity``) is NaN.
    """
    msgtype = c.TOPIC_TYPES[topic]
    if not raw:
        empty = {k: np.zeros((0, len(c.EMG_MUSCLES)) if k == 'data' else 0) for k in FIELDS[topic]}
        return empty if topic == c.EMG else {'stamp_ns': np.zeros(0, np.int64), **empty}
    sizes = {len(m) for m in raw}
    if len(sizes) == 1:
        values = decode_rows(topic, rows_of(raw, sizes.pop()))
        if values is not None:
            return values
    return _decode_each(topic, raw)


def decode_rows(topic: str, rows: np.ndarray):
    """:func:`decode` of messages given as an ``(n, size)`` uint8 array (n >= 1), when all of
    them have the layout of the first (vectorized); None otherwise (or when the first does
    not deserialize)."""
    msgtype = c.TOPIC_TYPES[topic]
    first = _deserialize(rows[0], msgtype)
    if isinstance(first, str):
        return None
    try:
        layout = FixedLayout(TYPESTORE, msgtype, first)
    except LayoutError:
        return None
    return _decode_rows(topic, layout, rows, first) if layout.matches(rows) else None


def _objects(items) -> np.ndarray:
    """A 1-d object array of ``items`` (tuples stay elements, not rows of a 2-d array)."""
    return np.fromiter(items, dtype=object, count=len(items))


def _as_sent(topic: str, frames: list, joint_states=None, emg=None) -> dict:
    """What hybrid_node validates, per message: ``frame_id``; for /knee/joint_states
    ``joint_state`` = (names, position, velocity, effort); for /emg ``values`` (the array as
    sent; its ``data`` row is NaN when it does not hold 4 values)."""
    out = {} if topic == c.EMG else {'frame_id': _objects(frames)}
    if topic == c.KNEE:
        out['joint_state'] = _objects(joint_states)
    if topic == c.EMG:
        out['values'] = _objects(emg)
        n = len(c.EMG_MUSCLES)
        out['data'] = np.array([v if len(v) == n else (np.nan,) * n for v in emg], np.float64).reshape(-1, n)
    return out


def _decode_rows(topic: str, layout: FixedLayout, rows: np.ndarray, first) -> dict:
    out = {}
    if topic != c.EMG:
        out['stamp_ns'] = (layout.unpack(rows, 'header.stamp.sec').astype(np.int64) * 1_000_000_000
                           + layout.unpack(rows, 'header.stamp.nanosec'))
    for name, spec in FIELDS[topic].items():
        if isinstance(spec, tuple):
            seq, joint = spec
            i = _joint_index(first, topic, seq, joint)
            out[name] = (layout.unpack(rows, seq)[:, i].astype(np.float64) if i is not None
                         else np.full(len(rows), np.nan))
        elif not (topic == c.EMG and spec == 'data'):
            out[name] = layout.unpack(rows, spec)
    if topic in c.SENSOR_TOPICS:
        n = len(rows)
        frames = [] if topic == c.EMG else [first.header.frame_id] * n
        states = emg = None
        if topic == c.KNEE:
            names = tuple(first.name)
            seqs = [layout.unpack(rows, f).tolist() for f in ('position', 'velocity', 'effort')]
            states = [(names, *row) for row in zip(*seqs)]
        if topic == c.EMG:
            data = layout.unpack(rows, 'data')       # a tuple per row (by columns: faster)
            emg = list(zip(*data.T.tolist())) if data.shape[1] else [()] * n
        out.update(_as_sent(topic, frames, states, emg))
    elif topic == c.EMG:
        out['data'] = layout.unpack(rows, 'data')
    return out


def _decode_each(topic: str, raw: list) -> dict:
    msgs = [TYPESTORE.deserialize_cdr(bytes(m), c.TOPIC_TYPES[topic]) for m in raw]
    out = {}
    if topic != c.EMG:
        out['stamp_ns'] = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                                    for m in msgs], np.int64)
    for name, spec in FIELDS[topic].items():
        if isinstance(spec, tuple):
            seq, joint = spec
            values = []
            for m in msgs:
                i = _joint_index(m, topic, seq, joint)
                values.append(getattr(m, seq)[i] if i is not None else np.nan)
            out[name] = np.array(values, np.float64)
        elif not (topic == c.EMG and spec == 'data'):
            out[name] = np.array([_get(m, spec) for m in msgs])
    if topic in c.SENSOR_TOPICS:
        frames = [] if topic == c.EMG else [m.header.frame_id for m in msgs]
        states = ([(tuple(m.name), tuple(m.position), tuple(m.velocity), tuple(m.effort)) for m in msgs]
                  if topic == c.KNEE else None)
        emg = [tuple(float(v) for v in m.data) for m in msgs] if topic == c.EMG else None
        out.update(_as_sent(topic, frames, states, emg))
    return out

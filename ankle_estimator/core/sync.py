"""Turn the contract's sensor messages into one :class:`Measurement` per IMU sample (no ROS).

The node and replay both feed the assembler with already-decoded values:
``feed(sensor, stamp, values)`` for the force sensor (``'grf'``), the knee encoder (``'knee'``)
and EMG (``'emg'``), then ``on_imu(stamp, gyro_y, acc_z)`` once per IMU sample, which returns
the :class:`Measurement` for that sample's stamp. All stamps are in seconds.

Fusion rule. The other sensors are fused by their own stamps; they may come at other rates, a
little later than the IMU sample, or not at all. For an IMU sample at ``t`` each sensor
contributes the newest value whose stamp is not newer than ``t + allowance`` (``tolerance_s``
for stamped sensors, ``emg_tolerance_s`` for EMG). EMG's std_msgs message has no header: it is
placed on the IMU's timeline by its arrival time ``now``: the stamp of the latest IMU sample
plus the time since that sample arrived, at most one IMU period (so it works whatever clock the
IMU stamps come from: a played bag, a sensor's own clock). EMG arriving before any IMU sample
cannot be placed and is dropped. A value is used once (older queued values are superseded), or, for
sensors listed in ``hold``, reused until it is older than the sensor's timeout. Values newer than
``t + allowance`` stay queued for later IMU samples. A sensor whose newest value is older than
its timeout is *timed out*: it is reported, contributes nothing, and is used again as soon as it
returns.

Waiting. :meth:`MeasurementAssembler.is_complete` tells a live caller (the node) whether every
sensor expected for an IMU stamp has delivered: a sensor is expected when it is enabled, not
timed out, and its own rate says a value is due (by ``t`` plus the smaller of its allowance and
half an IMU period). The node holds the IMU sample until then or
until a short deadline, which keeps the stamp-to-estimate latency small without losing the
values that arrive just after the IMU message.

Validation. Every message is checked; a bad one is rejected, counted per sensor, and its reason
kept as one line (``rejected[sensor]``, ``last_reason[sensor]``):

* a stamp that is not finite, zero or negative, more than ``max_future_s`` ahead of ``now``
  on the device's clock (``now`` plus the sensor's estimated clock offset,
  :mod:`ankle_estimator.core.clock`: a wild stamp, not a device clock seconds away from the
  receiver's), equal to the previous one (duplicate) or slightly older than it (out of order);
* a stamp that jumps backward by more than ``time_jump_s`` (a looped bag, a restarted clock)
  starts a new timeline: for the IMU, all queued values are dropped and :attr:`jumped` is set so
  that the caller resets its estimator; an IMU gap longer than ``max_gap_s`` does the same;
* a value that is NaN/Inf or outside :class:`Limits` (e.g. force -1e6 N, gyro 1e4 rad/s);
  an invalid IMU *value* leaves that field ``None`` (the sample still gets its estimate),
  an invalid IMU *stamp* or frame yields no Measurement;
* a wrong ``frame_id`` (``frames``; ``''`` accepts any);
* a JointState without ``"knee"`` (the knee is looked up by name, so other joints may come
  first), or with ``position`` shorter than ``name`` or non-empty velocity/effort of another
  length; an EMG array of a size other than 4.
"""
from collections import deque
from dataclasses import dataclass, field
import math
from math import isfinite
from typing import Dict, FrozenSet, Optional, Tuple

import numpy as np

from ankle_estimator.contract import (CASE_SENSORS, EMG_MUSCLES, GRF_FRAME, GRF_TORQUE_Y_SIGN,
                                      IMU_FRAME, INPUT_CASES, KNEE_JOINT)
from ankle_estimator.core.auto_case import AUTO
from ankle_estimator.core.clock import ClockOffset
from ankle_estimator.interface import Measurement

SENSORS = ('grf', 'knee', 'emg')
#: The state of a sensor whose messages arrive while no IMU sample was accepted yet.
NOT_FUSED = 'not fused (no IMU sample accepted)'
QUEUE_LENGTH = 32          # values kept per sensor while waiting for their IMU sample


@dataclass(frozen=True)
class Limits:
    """Physically plausible ranges; a value outside is an absurd reading and rejected."""
    gyro_abs: float = 35.0                     # [rad/s], a 2000 deg/s gyro's full scale
    acc_abs: float = 160.0                     # [m/s^2], a 16 g accelerometer's full scale
    grf_z: Tuple[float, float] = (-500.0, 10000.0)   # [N], vertical force under one foot
    grf_x_abs: float = 5000.0                  # [N], AP shear
    torque_y_abs: float = 1000.0               # [N m], GRF moment about the ankle
    knee: Tuple[float, float] = (-1.0, 3.0)    # [rad], knee flexion
    emg: Tuple[float, float] = (-1.0, 10.0)    # [fraction of MVC]


@dataclass
class SyncConfig:
    """How sensor values are matched to IMU samples and validated. Times in seconds."""
    timeouts: Dict[str, float] = field(default_factory=lambda: {
        'grf': 0.05, 'knee': 0.1, 'emg': 0.1})
    tolerance_s: float = 0.0005        # a stamped value may be this much newer than its IMU sample
    emg_tolerance_s: float = 0.0005    # the same for EMG's arrival-derived stamp
    hold: FrozenSet[str] = frozenset()  # sensors whose last value is reused until its timeout
    enabled: Tuple[str, ...] = SENSORS  # sensors fused at all (see CASE_SENSORS)
    max_future_s: float = 0.5          # stamps further ahead of `now` + clock offset are rejected (<= 0: no check)
    time_jump_s: float = 0.1           # a backward step larger than this starts a new timeline
    max_gap_s: float = 1.0             # an IMU gap larger than this starts a new timeline
    frames: Dict[str, str] = field(default_factory=lambda: {'imu': IMU_FRAME, 'grf': GRF_FRAME})
    limits: Limits = Limits()

    def __post_init__(self):
        unknown = set(self.enabled) - set(SENSORS)
        if unknown:
            raise ValueError(f'unknown sensors {sorted(unknown)}; allowed: {", ".join(SENSORS)}')
        for name in SENSORS:
            if not self.timeouts.get(name, 0.0) > 0.0:
                raise ValueError(f'timeout of {name} must be > 0 s, got {self.timeouts.get(name)}')
        for name in ('tolerance_s', 'emg_tolerance_s', 'time_jump_s', 'max_gap_s'):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')


class _Channel:
    """Queue, timing and counters of one sensor."""

    def __init__(self, timeout: float, allowance: float, hold: bool):
        self.timeout, self.allowance, self.hold = timeout, allowance, hold
        self.queue: deque = deque(maxlen=QUEUE_LENGTH)
        self.newest: Optional[float] = None     # newest accepted stamp [s]
        self.period: Optional[float] = None     # smoothed interval between stamps [s]
        self.held: Optional[Tuple[float, object]] = None
        self.clock = ClockOffset()              # its stamps' offset from the receiving clock
        self.timed_out = True
        self.received = self.accepted = self.used = self.dropouts = 0

    def restart(self):
        """Forget queued values and timing (a new timeline; not counted as a dropout)."""
        self.queue.clear()
        self.newest = self.period = self.held = None
        self.timed_out = True

    def push(self, stamp: float, value):
        newest = self.newest
        if newest is not None and stamp - newest <= self.timeout:   # not across a dropout
            interval, period = stamp - newest, self.period    # _smooth(period, interval, 0.1)
            self.period = interval if period is None else period + 0.1 * (interval - period)
        self.newest = stamp
        self.queue.append((stamp, value))
        self.accepted += 1

    def take(self, t: float):
        """The value for the IMU sample at ``t``, or None."""
        limit = t + self.allowance
        fresh = None
        while self.queue and self.queue[0][0] <= limit:
            fresh = self.queue.popleft()
        if fresh is not None and t - fresh[0] <= self.timeout:
            self.held = fresh
            self.used += 1
            return fresh[1]
        if self.hold and self.held is not None and t - self.held[0] <= self.timeout:
            return self.held[1]
        return None

    def update_timeout(self, t: float):
        out = self.newest is None or t - self.newest > self.timeout
        if out and not self.timed_out:
            self.dropouts += 1
        self.timed_out = out

    def expected(self, t: float, imu_period: Optional[float]) -> bool:
        """True if this live sensor's value for the IMU sample ``t`` is due but has not arrived:
        its rate puts the next stamp within ``t + allowance`` and within half an IMU period."""
        if self.newest is None or self.period is None or t - self.newest > self.timeout:
            return False
        if self.newest >= t - self.allowance:
            return False
        horizon = self.allowance if imu_period is None else min(self.allowance, 0.5 * imu_period)
        return self.newest + self.period <= t + horizon


class MeasurementAssembler:
    """Validates sensor messages and assembles one :class:`Measurement` per IMU sample.

    Counters for diagnostics: ``rejected``/``last_reason`` per sensor (``'imu'`` included),
    ``resets`` (new timelines), and :meth:`report`.
    """

    def __init__(self, config: Optional[SyncConfig] = None):
        self.config = config or SyncConfig()
        c = self.config
        self._channels = {
            name: _Channel(c.timeouts[name],
                           c.emg_tolerance_s if name == 'emg' else c.tolerance_s,
                           name in c.hold)
            for name in c.enabled}
        self._imu_stamp: Optional[float] = None
        self._imu_period: Optional[float] = None   # smoothed IMU sample interval [s]
        self._imu_arrival: Optional[float] = None  # `now` given with the latest IMU sample [s]
        self.imu_clock = ClockOffset()             # the IMU stamps' offset from `now`
        self.imu_received = self.imu_accepted = 0
        self.rejected: Dict[str, int] = {name: 0 for name in ('imu',) + SENSORS}
        self.last_reason: Dict[str, str] = {name: '' for name in ('imu',) + SENSORS}
        self.resets = 0
        self.jumped = False   # set by on_imu: the returned sample starts a new timeline

    def reconfigure(self, config: SyncConfig) -> None:
        """Use ``config`` from the next message on (timeouts, tolerances, hold, stamp checks,
        frames), keeping the queued values and rates; its sensors must be the same."""
        if tuple(config.enabled) != tuple(self.config.enabled):
            raise ValueError(f'reconfigure: sensors {config.enabled} differ from '
                             f'{self.config.enabled}')
        self.config = config
        for name, channel in self._channels.items():
            channel.timeout = config.timeouts[name]
            channel.allowance = config.emg_tolerance_s if name == 'emg' else config.tolerance_s
            channel.hold = name in config.hold

    # ------------------------------------------------------------------ other sensors
    def feed(self, sensor: str, stamp: Optional[float], values, frame_id: Optional[str] = None,
             now: Optional[float] = None, checked: bool = False) -> bool:
        """Validate and queue one message of ``sensor``; returns True if accepted.

        ``values``: ``'grf'`` → (force_z [N], force_x [N], torque_y [N m]);
        ``'knee'`` → (names, positions[, velocities, efforts]) of a JointState;
        ``'emg'`` → the 4 activations [fraction of MVC]. ``stamp`` [s] is the header stamp;
        for EMG pass None and give ``now``, the arrival time [s] (see the fusion rule).
        ``frame_id`` None skips the frame check (a message without header). A sensor not in
        ``enabled``, and EMG before the first IMU sample, are ignored (returns False, not
        counted as rejected). ``checked``: ``values`` passed the value check already (done
        for a whole topic at once by :func:`valid_values`) and is the value it accepts: the
        (force_z, force_x, torque_y) floats, or the EMG array.
        """
        channel = self._channels.get(sensor)
        if channel is None:
            if sensor not in SENSORS:
                raise ValueError(f'unknown sensor {sensor!r}; allowed: {", ".join(SENSORS)}')
            return False
        channel.received += 1
        if stamp is None:   # stamped by arrival: only the stamp's own validity is checked
            if now is None:
                raise ValueError(f'{sensor}: a message without stamp needs its arrival time `now`')
            stamp = self._arrival_stamp(now)
            if stamp is None:
                return False
            if channel.newest is not None and stamp <= channel.newest:   # keep the queue in order
                stamp = math.nextafter(channel.newest, math.inf)
            reason = None
        else:
            reason = self._check_stamp(stamp, channel.newest, now, channel.clock)
        jump = reason == 'jump'
        if jump:
            reason = None
        if reason is None and frame_id is not None:
            reason = self._check_frame(sensor, frame_id)
        if checked:
            value = values
        elif reason is None:
            value, reason = _VALIDATORS[sensor](values, self.config.limits)
        if reason is not None:
            return self._reject(sensor, reason)
        if jump:
            channel.restart()
        channel.push(stamp, value)
        return True

    # ------------------------------------------------------------------ IMU
    def is_complete(self, stamp: float) -> bool:
        """True if no enabled, live sensor is still expected to deliver for IMU ``stamp``."""
        period = self._imu_period
        for ch in self._channels.values():
            if ch.expected(stamp, period):
                return False
        return True

    def waiting_for(self, stamp: float) -> list:
        """The enabled, live sensors still expected to deliver for IMU ``stamp`` (see Waiting)."""
        return [name for name, ch in self._channels.items()
                if ch.expected(stamp, self._imu_period)]

    def on_imu(self, stamp: float, gyro_y: float, acc_z: float, frame_id: Optional[str] = None,
               now: Optional[float] = None) -> Optional[Measurement]:
        """The Measurement for the IMU sample at ``stamp`` [s], or None if the sample's stamp or
        frame is invalid. ``gyro_y`` [rad/s], ``acc_z`` [m/s^2]; an invalid value becomes None.
        Afterwards :attr:`jumped` says whether this sample started a new timeline."""
        self.imu_received += 1
        self.jumped = False
        reason = self._check_stamp(stamp, self._imu_stamp, now, self.imu_clock)
        previous = self._imu_stamp
        jump = reason == 'jump' or (reason is None and previous is not None
                                    and stamp - previous > self.config.max_gap_s)
        if jump:
            reason = None
        if reason is None and frame_id is not None:
            reason = self._check_frame('imu', frame_id)
        if reason is not None:
            self._reject('imu', reason)
            return None
        if jump:
            self._new_timeline()
        elif previous is not None:
            self._imu_period = _smooth(self._imu_period, stamp - previous, 0.1)
        self._imu_stamp, self._imu_arrival = stamp, now
        self.imu_accepted += 1
        limits = self.config.limits
        gyro = self._imu_value('gyro_y', gyro_y, limits.gyro_abs, 'rad/s')
        acc = self._imu_value('acc_z', acc_z, limits.acc_abs, 'm/s^2')
        m = Measurement(stamp=stamp, gyro_y=gyro, acc_z=acc)
        for name, channel in self._channels.items():
            value = channel.take(stamp)
            channel.update_timeout(stamp)
            if value is None:
                continue
            if name == 'grf':       # torque.y (REP 103) -> the GRF moment, dorsiflexing +
                m.grf_z, m.grf_x, m.grf_torque_y = value[0], value[1], GRF_TORQUE_Y_SIGN * value[2]
            elif name == 'knee':
                m.knee = value
            else:
                m.emg = value
        return m

    # ------------------------------------------------------------------ diagnostics
    def set_counters(self, imu: tuple, sensors: dict) -> None:
        """Set what :meth:`report` reports, as computed elsewhere for the same messages (the
        replay's whole-bag sync): ``imu`` = (received, accepted, clock offset [s] or None);
        ``sensors`` = {name: (received, accepted, used, dropouts, timed out, clock offset or
        None)} of enabled sensors; nothing is rejected."""
        self.imu_received, self.imu_accepted, self.imu_clock.offset = imu
        for name, (received, accepted, used, dropouts, timed_out, offset) in sensors.items():
            channel = self._channels[name]
            channel.received, channel.accepted, channel.used = received, accepted, used
            channel.dropouts, channel.timed_out, channel.clock.offset = dropouts, timed_out, offset

    def timed_out(self, sensor: str) -> bool:
        """True if ``sensor`` is enabled and timed out (or never arrived) at the last IMU sample."""
        channel = self._channels.get(sensor)
        return channel is not None and channel.timed_out

    def report(self) -> Dict[str, Dict[str, object]]:
        """Per sensor: state ('ok' | 'timed out' | 'never received' | 'disabled' | 'all N
        rejected: <reason>' when none was accepted | NOT_FUSED, for the other sensors while no
        IMU sample was accepted) and counters."""
        imu_state = ('ok' if self.imu_accepted else _rejected_state(self.imu_received,
                                                                    self.last_reason['imu']))
        out = {'imu': {'state': imu_state,
                       'received': self.imu_received, 'accepted': self.imu_accepted,
                       'rejected': self.rejected['imu'],
                       'last_reason': self.last_reason['imu'], **_offset(self.imu_clock)}}
        for name in SENSORS:
            ch = self._channels.get(name)
            if ch is None:
                out[name] = {'state': 'disabled'}
                continue
            state = ('never received' if ch.received == 0
                     else NOT_FUSED if self.imu_accepted == 0
                     else _rejected_state(ch.received, self.last_reason[name]) if ch.accepted == 0
                     else 'timed out' if ch.timed_out else 'ok')
            out[name] = {'state': state, 'received': ch.received, 'accepted': ch.accepted,
                         'rejected': self.rejected[name], 'used': ch.used,
                         'dropouts': ch.dropouts, 'last_reason': self.last_reason[name],
                         **_offset(ch.clock)}
        return out

    # ------------------------------------------------------------------ internals
    def _check_stamp(self, stamp: float, previous: Optional[float], now: Optional[float],
                     clock: ClockOffset):
        """None if ``stamp`` is acceptable, 'jump' for a new timeline, else the reason; a valid
        stamp received at ``now`` updates the stream's ``clock`` offset. The future check takes
        the IMU's offset once there is one: the sensors fused by stamp share the IMU's clock, and
        the IMU's offset is current while a sensor that was out for a while has a stale one."""
        if not isfinite(stamp) or stamp <= 0.0:
            return f'invalid stamp {stamp!r} (zero, negative or not finite)'
        c = self.config
        if now is not None and isfinite(now):
            offset = clock.update(stamp, now)
            if self.imu_clock.offset is not None:
                clock = self.imu_clock
                offset = clock.offset
            ahead = stamp - now - offset            # clock.ahead(stamp, now), inlined
            if c.max_future_s > 0.0 and ahead > c.max_future_s:
                return (f'stamp {ahead:+.3f} s in the future (beyond the clock offset '
                        f'{clock.offset:+.3f} s)')
        if previous is None:
            return None
        if stamp == previous:
            return f'duplicate stamp {stamp:.6f}'
        if stamp < previous:
            if previous - stamp > c.time_jump_s:
                return 'jump'
            return f'stamp {stamp - previous:+.6f} s out of order'
        return None

    def _arrival_stamp(self, now: float) -> Optional[float]:
        """Stamp of a header-less message received at ``now`` on the IMU timeline (None before
        the first IMU sample)."""
        if self._imu_stamp is None:
            return None
        if self._imu_arrival is None or not math.isfinite(now):
            return self._imu_stamp
        return self._imu_stamp + min(max(now - self._imu_arrival, 0.0), self._imu_period or 0.0)

    def _check_frame(self, sensor: str, frame_id: str) -> Optional[str]:
        expected = self.config.frames.get(sensor, '')
        if expected and frame_id != expected:
            return f'frame_id {frame_id!r}, expected {expected!r}'
        return None

    def _imu_value(self, name: str, value: float, bound: float, unit: str) -> Optional[float]:
        if math.isfinite(value) and abs(value) <= bound:
            return float(value)
        self._reject('imu', f'{name} {value!r} {unit} outside +-{bound:g}')
        return None

    def _new_timeline(self):
        for channel in self._channels.values():
            channel.restart()
        self._imu_stamp = self._imu_period = self._imu_arrival = None
        self.resets += 1
        self.jumped = True

    def _reject(self, sensor: str, reason: str) -> bool:
        self.rejected[sensor] += 1
        self.last_reason[sensor] = reason
        return False


def report_rates(report: dict, estimates: int, previous: dict, elapsed_s: float) -> Tuple[dict, dict]:
    """(rates [1/s], counts) from a :meth:`MeasurementAssembler.report` and the ``estimates``
    published so far: what each sensor received and the estimates since the ``previous`` counts,
    ``elapsed_s`` ago (for the next call, keep the counts)."""
    counts = {s: report[s].get('received', 0) for s in report}
    counts['estimates'] = estimates
    return {s: (counts[s] - previous.get(s, 0)) / elapsed_s for s in counts}, counts


def _rejected_state(received: int, reason: str) -> str:
    return f'all {received} rejected: {reason}' if received else 'never received'


def report_problems(report: dict) -> list:
    """'<sensor> <state>' for each enabled sensor that is not ok (the IMU only when it is all
    rejected: its silence is the caller's to judge; the others not while they wait for an IMU
    sample)."""
    imu = report['imu']['state']
    return ([f'imu {imu}'] if imu.startswith('all ') else []) + [
        f'{s} {report[s]["state"]}' + _last_rejected(report[s]) for s in SENSORS
        if report[s]['state'] not in ('ok', 'disabled', NOT_FUSED)]


def _last_rejected(r: dict) -> str:
    """' (last rejected: why)' for a timed-out sensor that had rejected messages, else ''."""
    return f' (last rejected: {r["last_reason"]})' if r['state'] == 'timed out' and \
        r.get('rejected') else ''


def output_problems(report: dict, estimates: int, nonfinite: int, errors: int, previous: dict,
                    last_error: str = '') -> Tuple[list, dict]:
    """(problems, counts): why the estimator's output is not what its input allows since the
    ``previous`` counts (one diagnostics period), from a :meth:`MeasurementAssembler.report` and
    the ``estimates`` published, ``nonfinite`` estimates and estimator ``errors`` so far: no
    estimate while IMU messages arrive (with the cause: the IMU all rejected, non-finite output,
    estimator errors), and non-finite estimates. Each is an error; [] when all is well. Keep
    the counts for the next call."""
    counts = {'imu': report['imu']['received'], 'imu_accepted': report['imu']['accepted'],
              'estimates': estimates, 'nonfinite': nonfinite, 'errors': errors}
    delta = {k: v - previous.get(k, 0) for k, v in counts.items()}
    out = []
    if delta['imu'] > 0 and delta['estimates'] == 0:
        if delta['imu_accepted'] == 0:
            cause = f'all rejected (last: {report["imu"]["last_reason"] or "?"})'
        elif delta['nonfinite']:
            cause = (f'the estimator output was not finite {delta["nonfinite"]} times (a setting '
                     'or calibration that breaks it?)')
        elif delta['errors']:
            cause = f'{delta["errors"]} estimator errors (last: {last_error})'
        else:
            cause = 'no IMU sample was estimated'
        out.append(f'no estimate from {delta["imu"]} IMU messages: {cause}')
    elif delta['nonfinite']:
        out.append(f'{delta["nonfinite"]} non-finite estimates (not published, estimator reset)')
    return out, counts


def sensor_statuses(name: str, report: dict, rates: dict, imu_timed_out: bool = False) -> list:
    """``(f'{name}: {sensor}', level, state, values)`` per sensor, the IMU first, for
    /diagnostics: ok, or error for the IMU and warn for the others when not ok (warn also when
    an otherwise ok sensor had rejected values); ``imu_timed_out`` overrides the IMU's state."""
    out = []
    for sensor in ('imu',) + SENSORS:
        values = dict(report[sensor])
        state = values.pop('state')
        if sensor == 'imu' and imu_timed_out:
            state = 'timed out' if state == 'ok' else f'timed out; {state}'
        values['rate_hz'] = rates.get(sensor, 0.0)
        level = 'ok' if state in ('ok', 'disabled') else ('error' if sensor == 'imu' else 'warn')
        if values.get('rejected') and level == 'ok':
            level = 'warn'
        out.append((f'{name}: {sensor}', level, state, values))
    return out


def clock_offset(assembler: MeasurementAssembler) -> dict:
    """``{'clock_offset_s': ...}`` of the IMU stamps (the timeline), {} before any."""
    return _offset(assembler.imu_clock)


def _offset(clock: ClockOffset) -> dict:
    """``{'clock_offset_s': stamp - receive time [s]}`` once the stream has an estimate, as text
    to the microsecond (an offset from a boot-time clock is 1.7e9 s, too long for 6 digits)."""
    return {} if clock.offset is None else {'clock_offset_s': f'{clock.offset:+.6f}'}


def _smooth(average: Optional[float], value: float, weight: float) -> float:
    """Exponential moving average; the first value starts it."""
    return value if average is None else average + weight * (value - average)


# ---------------------------------------------------------------------- value validators
# Each returns (value, None) or (None, one-line reason).

def _grf_value(values, limits: Limits):
    try:
        fz, fx, ty = values
        fz, fx, ty = float(fz), float(fx), float(ty)
    except (TypeError, ValueError):
        return None, f'grf values {values!r} are not (force_z, force_x, torque_y)'
    lo, hi = limits.grf_z
    if not (isfinite(fz) and lo <= fz <= hi):
        return None, f'force.z {fz!r} N outside [{lo:g}, {hi:g}]'
    if not (isfinite(fx) and -limits.grf_x_abs <= fx <= limits.grf_x_abs):
        return None, f'force.x {fx!r} N outside +-{limits.grf_x_abs:g}'
    if not (isfinite(ty) and -limits.torque_y_abs <= ty <= limits.torque_y_abs):
        return None, f'torque.y {ty!r} N m outside +-{limits.torque_y_abs:g}'
    return (fz, fx, ty), None


def _knee_value(values, limits: Limits):
    names, positions = values[0], values[1]
    extra = values[2:]
    if KNEE_JOINT not in names:
        return None, f'JointState without {KNEE_JOINT!r} (names {list(names)})'
    if len(positions) != len(names):
        return None, f'JointState with {len(names)} names but {len(positions)} positions'
    for label, arr in zip(('velocities', 'efforts'), extra):
        if len(arr) not in (0, len(names)):
            return None, f'JointState with {len(names)} names but {len(arr)} {label}'
    knee = float(positions[list(names).index(KNEE_JOINT)])
    if not (isfinite(knee) and limits.knee[0] <= knee <= limits.knee[1]):
        return None, f'knee {knee!r} rad outside [{limits.knee[0]:g}, {limits.knee[1]:g}]'
    return knee, None


def _emg_value(values, limits: Limits):
    if len(values) != len(EMG_MUSCLES):
        return None, f'EMG of size {len(values)}, expected {len(EMG_MUSCLES)} {EMG_MUSCLES}'
    lo, hi = limits.emg
    for v in values:
        v = float(v)
        if not (isfinite(v) and lo <= v <= hi):
            return None, f'EMG {[float(v) for v in values]} not finite or outside [{lo:g}, {hi:g}]'
    return np.array(values, dtype=float), None


_VALIDATORS = {'grf': _grf_value, 'knee': _knee_value, 'emg': _emg_value}


def valid_values(sensor: str, rows: np.ndarray, limits: Limits) -> np.ndarray:
    """True for each row of ``rows`` (float, one message a row: ``'grf'`` force_z [N], force_x
    [N], torque_y [N m]; ``'emg'`` its activations) that the value check of
    :meth:`MeasurementAssembler.feed` accepts: the same test on a whole topic at once."""
    rows = np.asarray(rows, float)
    if sensor == 'grf':
        fz, fx, ty = rows.T
        lo, hi = limits.grf_z
        return (np.isfinite(rows).all(axis=1) & (lo <= fz) & (fz <= hi)
                & (-limits.grf_x_abs <= fx) & (fx <= limits.grf_x_abs)
                & (-limits.torque_y_abs <= ty) & (ty <= limits.torque_y_abs))
    if sensor == 'emg':
        lo, hi = limits.emg
        if rows.ndim != 2 or rows.shape[1] != len(EMG_MUSCLES):
            return np.zeros(len(rows), bool)
        return (np.isfinite(rows) & (lo <= rows) & (rows <= hi)).all(axis=1)
    raise ValueError(f'valid_values: no vectorised check for {sensor!r}')


def config_for_case(input_case: str, **overrides) -> SyncConfig:
    """SyncConfig fusing the sensors of ``input_case`` (contract.INPUT_CASES; ``'auto'``: every
    sensor), with other fields overridden."""
    if input_case == AUTO:
        return SyncConfig(enabled=SENSORS, **overrides)
    if input_case not in CASE_SENSORS:
        raise ValueError(f'input_case {input_case!r}; allowed: {", ".join(INPUT_CASES)}, {AUTO}')
    return SyncConfig(enabled=CASE_SENSORS[input_case], **overrides)


"""``input_case: auto``: the richest input case whose sensors are present, a smaller one while a
sensor it needs is lost, and back when it returns (no ROS; hybrid_node and replay use it).

The sensors present are given (replay: the topics the bag has) or are those that delivered a
value in the first :data:`STARTUP_S` of stamps (the node; meanwhile the richest case of the
sensors seen so far runs). After that a sensor is *lost* once it has been silent for its timeout
plus ``switch_after_s``, and *back* once it has delivered for :data:`BACK_AFTER_S` without timing
out; the case is always the richest of :data:`CASE_ORDER` whose sensors are not lost.

A sensor that drops out for a few seconds is better left to the richer case's LSTM, which is
trained with force-sensor dropouts and carries F_z through them: on walks of people no model saw
(bench/auto_case_outage.py, docs/hybrid_node.md), through a 5 s force-sensor outage F_z was
1.93 % (normalized RMSE) staying in imu_grf and 2.69 % switching to imu_only after 0.5 s; through
a 20 s outage 1.86 % staying and 1.75 % switching after 0.5 s or 5 s. hybrid_node's default
``case_switch_s`` is therefore 5 s.

A switch builds the estimator of the new case (with the body mass the previous one was using,
so that an IMU-only estimator does not fall back to the prior) and warms it up on the
measurements of the last :data:`HISTORY_S` (without the sensors the new case does not use), so
it starts from the state it would have had, had it run all along. Every switch is passed to
``on_switch`` as one line and counted in :attr:`AutoCaseEstimator.health`.
"""
from collections import deque
import dataclasses
from typing import Callable, Dict, Iterable, Optional

import numpy as np

from ankle_estimator.contract import CASE_SENSORS
from ankle_estimator.core.native import BATCH_FIELDS, MeasurementRows
from ankle_estimator.interface import Estimate, Measurement

AUTO = 'auto'
#: The input cases from the richest down: ``auto`` takes the first whose sensors are available.
CASE_ORDER = ('IV', 'I', 'III', 'II', 'imu_grf', 'imu_only')
STARTUP_S = 1.0     # [s] of stamps whose sensors choose the first case (the node)
HISTORY_S = 5.0     # [s] of measurements a new case's estimator is warmed up on
BACK_AFTER_S = 0.5  # [s] a lost sensor delivers without timing out before it counts again
_FIELDS = {'grf': ('grf_z', 'grf_x', 'grf_torque_y'), 'knee': ('knee',), 'emg': ('emg',)}


def richest_case(sensors: Iterable[str]) -> str:
    """The first case of :data:`CASE_ORDER` whose sensors (besides the IMU) are all in ``sensors``."""
    have = set(sensors)
    return next(case for case in CASE_ORDER if set(CASE_SENSORS[case]) <= have)


def delivered(m: Measurement) -> tuple:
    """The sensors besides the IMU that have a value in ``m``."""
    return ((('grf',) if m.grf_z is not None else ()) + (('knee',) if m.knee is not None else ())
            + (('emg',) if m.emg is not None else ()))


#: the column of step_many's ``present`` that says a sensor delivered (as :func:`delivered`)
_DELIVERED_COLUMN = {'grf': BATCH_FIELDS.index('grf_z'), 'knee': BATCH_FIELDS.index('knee'),
                     'emg': len(BATCH_FIELDS)}
#: per input case, the Measurement fields of the sensors it does not use, all None
_UNUSED = {case: {f: None for s, names in _FIELDS.items() if s not in sensors for f in names}
           for case, sensors in CASE_SENSORS.items()}
#: per input case, the columns of step_many's ``present`` it keeps (:func:`for_case` on arrays)
_KEPT_COLUMNS = {case: np.array([name not in unused for name in BATCH_FIELDS + ('emg',)])
                 for case, unused in _UNUSED.items()}


def for_case(m: Measurement, case: str) -> Measurement:
    """``m`` without the values of the sensors ``case`` does not use."""
    unused = _UNUSED[case]
    return dataclasses.replace(m, **unused) if unused else m


class SensorPresence:
    """Which sensors are available, from the values they deliver (stamps [s])."""

    def __init__(self, timeouts: Dict[str, float], switch_after_s: float):
        self.timeouts, self.switch_after_s = timeouts, switch_after_s
        self.available: set = set()
        self._last: Dict[str, float] = {}        # stamp of the sensor's latest value
        self._run: Dict[str, float] = {}         # start of its current run of values

    def start(self, sensors: Iterable[str], stamp: float) -> None:
        """Take ``sensors`` as available from ``stamp`` on (at start-up, or on a new timeline)."""
        self.available = set(sensors)
        self._last = {s: stamp for s in self.available}
        self._run = dict(self._last)

    def update(self, m: Measurement) -> set:
        """Account for ``m``; the available sensors (a new set object when they changed)."""
        t, last, timeouts = m.stamp, self._last, self.timeouts
        for s in delivered(m):
            if s not in last or t - last[s] > timeouts[s]:
                self._run[s] = t                  # a new run of values after a silence
            last[s] = t
        available = self.available
        for s, seen in last.items():
            silent = t - seen
            if s in available:
                if silent > timeouts[s] + self.switch_after_s:
                    self.available = available = available - {s}
            elif silent <= timeouts[s] and t - self._run[s] >= BACK_AFTER_S:
                self.available = available = available | {s}
        return available


    def scan(self, stamps: np.ndarray, present: np.ndarray) -> tuple:
        """What :meth:`update` would do on the rows of step_many arrays (stamps increasing, as
        on one timeline), without doing it: (the first row at which the available sensors
        would change, len(stamps) if none; per sensor its (latest stamp, start of its run)
        after each row, None where it has none yet)."""
        n = len(stamps)
        rows = np.arange(n)
        first_change, after = n, {}
        for s, column in _DELIVERED_COLUMN.items():
            got = present[:, column]
            if s not in self._last and not got.any():
                continue
            tracked = s in self._last
            latest = np.maximum.accumulate(np.where(got, rows, -1))
            last = np.where(latest >= 0, stamps[np.maximum(latest, 0)], self._last.get(s, np.nan))
            has = (latest >= 0) | tracked
            before = np.concatenate(([self._last.get(s, np.nan)], last[:-1]))
            known = np.concatenate(([tracked], has[:-1]))
            starts = got & (~known | (stamps - before > self.timeouts[s]))
            run_row = np.maximum.accumulate(np.where(starts, rows, -1))
            run = np.where(run_row >= 0, stamps[np.maximum(run_row, 0)], self._run.get(s, np.nan))
            silent = stamps - last
            if s in self.available:
                change = has & (silent > self.timeouts[s] + self.switch_after_s)
            else:
                change = has & (silent <= self.timeouts[s]) & (stamps - run >= BACK_AFTER_S)
            if change.any():
                first_change = min(first_change, int(np.argmax(change)))
            after[s] = (last, run, has)
        return first_change, after

    def advance(self, scanned: dict, row: int) -> None:
        """Take the state after ``row`` of a :meth:`scan` (its rows stepped, no change among
        them), as :meth:`update` on each would have left it."""
        for s, (last, run, has) in scanned.items():
            if has[row]:
                self._last[s], self._run[s] = float(last[row]), float(run[row])


class _History:
    """The measurements of the last :data:`HISTORY_S` of stamps (the newest one's minus at most
    that), oldest first: single Measurements (:meth:`add`) and ranges of rows of
    :class:`~ankle_estimator.core.native.MeasurementRows` (:meth:`add_rows`), which become
    Measurements only when iterated (a switch warms the new estimator up on them)."""

    def __init__(self):
        self._items: deque = deque()      # a Measurement, or [rows, start, stop]

    def clear(self) -> None:
        self._items.clear()

    def add(self, m: Measurement) -> None:
        self._items.append(m)
        self._forget_before(m.stamp)

    def add_rows(self, rows: MeasurementRows, start: int, stop: int) -> None:
        self._items.append([rows, start, stop])
        self._forget_before(float(rows.stamps[stop - 1]))

    def _forget_before(self, t: float) -> None:
        """Drop the oldest while ``t - stamp > HISTORY_S`` (up to the first that is not)."""
        items = self._items
        while items:
            first = items[0]
            if isinstance(first, Measurement):
                if not t - first.stamp > HISTORY_S:
                    return
                items.popleft()
                continue
            rows, start, stop = first
            old = t - rows.stamps[start:stop] > HISTORY_S
            if old.all():
                items.popleft()
                continue
            first[1] = start + int(np.argmin(old))       # the first row that is not
            return

    def __iter__(self):
        for item in self._items:
            if isinstance(item, Measurement):
                yield item
            else:
                rows, start, stop = item
                for k in range(start, stop):
                    yield rows[k]


class AutoCaseEstimator:
    """An estimator that runs the estimator ``make(case, body_mass_kg)`` of the richest case
    available (see the module). ``sensors``: the sensors present from the start (None: those of
    the first :data:`STARTUP_S`); ``timeouts``: per sensor [s]; ``on_switch``: called with one
    line per switch."""

    def __init__(self, make: Callable[[str, Optional[float]], object], timeouts: Dict[str, float],
                 switch_after_s: float, sensors: Optional[Iterable[str]] = None,
                 on_switch: Optional[Callable[[str], None]] = None):
        self._make, self._on_switch = make, on_switch
        self._given = None if sensors is None else set(sensors)
        self._presence = SensorPresence(timeouts, switch_after_s)
        self._history = _History()
        self.switches = 0
        self.last_switch = ''
        self._retired_resets = 0
        self.case = richest_case(self._given or ())
        self.active = make(self.case, None)
        self.name = self.active.name
        self._start: Optional[float] = None
        self._seen: set = set()
        self._chosen = False                       # start-up over, the first case announced

    def __getattr__(self, name: str):
        """Everything else (body mass, model, ...) is the running estimator's."""
        if name == 'active':
            raise AttributeError(name)
        return getattr(self.active, name)

    @property
    def health(self) -> dict:
        health = dict(getattr(self.active, 'health', None) or {})
        health['resets'] = int(health.get('resets', 0)) + self._retired_resets
        health.update(input_case=self.case, case_switches=self.switches,
                      last_case_switch=self.last_switch)
        return health

    def reset(self) -> None:
        """A new timeline: the active estimator reset, the history and the sensors' times
        forgotten (the available sensors stay available)."""
        self.active.reset()
        self._history.clear()
        self._start = None

    def step(self, m: Measurement) -> Estimate:
        t = m.stamp
        if self._start is None:                    # the first sample of a timeline
            self._start = t
            self._presence.start(self._given if self._given is not None
                                 else self._presence.available, t)
        before = self._presence.available             # replaced, not changed, by update
        if self._given is None and not self._chosen and t - self._start < STARTUP_S:
            self._seen.update(delivered(m))        # start-up: the sensors of the first second
            self._presence.start(self._seen, t)
            target = richest_case(self._seen)
        else:
            if not self._chosen:
                self._announce()
            now = self._presence.update(m)
            target = self.case if now is before else richest_case(now)
        if target != self.case:
            now = self._presence.available
            self._switch(target, t, ', '.join([f'{s} lost' for s in sorted(before - now)]
                                              + [f'{s} back' for s in sorted(now - before)]))
        self._history.add(m)
        return self.active.step(for_case(m, self.case))

    def step_many(self, stamps: np.ndarray, values: np.ndarray, present: np.ndarray,
                  emg: np.ndarray, out: np.ndarray, start: int = 0,
                  measurements: Optional[MeasurementRows] = None) -> tuple:
        """:meth:`step` on rows ``start``, ... of step_many arrays (those of ``measurements``,
        whose rows the history keeps), as the running estimator's ``step_many`` (which
        it must have; its return value and early stops). The rows over which the case cannot
        change go to it at once (the unused sensors' values masked as :func:`for_case`); a row
        at which it may change (the first of a timeline, start-up, a sensor lost or back) is
        stepped alone by :meth:`step`."""
        n = len(stamps)
        if start >= n:
            return start, None
        if self._start is None or not self._chosen:
            return self._step_one(measurements, out, start)
        change, scanned = self._presence.scan(stamps[start:], present[start:])
        if change == 0:
            return self._step_one(measurements, out, start)
        stop = start + change
        done, error = self.active.step_many(stamps[start:stop], values[start:stop],
                                            present[start:stop] & _KEPT_COLUMNS[self.case],
                                            emg[start:stop], out[start:stop])
        taken = done + (error is not None)      # rows the presence and history took already
        if taken:
            self._presence.advance(scanned, taken - 1)
            self._history.add_rows(measurements, start, start + taken)
        return start + done, error

    def _step_one(self, measurements, out: np.ndarray, row: int) -> tuple:
        """:meth:`step` on ``measurements[row]``, its estimate into ``out[row]``: (row + 1,
        None), or (row, the exception it raised)."""
        try:
            e = self.step(measurements[row])
        except Exception as exc:   # noqa: BLE001 -- returned as step_many returns it
            return row, exc
        out[row, :5] = e.stamp, e.theta, e.theta_dot, e.grf_z, e.torque
        out[row, 5:] = np.ravel(e.covariance)
        return row + 1, None

    def _switch(self, case: str, stamp: float, reason: str) -> None:
        source = getattr(self.active, 'body_mass_source', None)
        mass = self.active.body_mass_kg if source in ('estimated', 'config') else None
        self._retired_resets += int((getattr(self.active, 'health', None) or {}).get('resets', 0))
        estimator = self._make(case, mass)
        for old in self._history:                  # warm up on the recent past
            estimator.step(for_case(old, case))
        self.active, self.case = estimator, case
        if self._chosen:
            self.switches += 1
            self.last_switch = f'{stamp:.3f}: {reason} -> input case {case}'
            self._log(self.last_switch)

    def _announce(self) -> None:
        self._chosen = True
        sensors = ', '.join(sorted(self._presence.available)) or 'none'
        where = "the input's" if self._given is not None else 'received in the first second'
        self._log(f'input case {self.case} (sensors besides the IMU {where}: {sensors})')

    def _log(self, line: str) -> None:
        if self._on_switch is not None:
            self._on_switch(f'input case auto: {line}')

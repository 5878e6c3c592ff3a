"""The node's sync rules over a whole bag at once, for the bags where they reduce to arrays.

:class:`~ankle_estimator.replay.pipeline.NodePipeline` feeds the assembler one message at a time
(``--match stamp``). On a bag where nothing the assembler could do depends on more than the
order of the messages, the same Measurements, counters and reports follow from searches over
each topic's stamps (numpy), and :func:`run_whole_bag` computes them so. It does only where it
can show that nothing else could happen (else it returns False and the replay goes message by
message, the oracle, as before):

* every message is accepted: no frame to check (all as expected), the values pass the checks
  (:meth:`ReplayInput.passes <ankle_estimator.replay.pipeline.ReplayInput.passes>` for the
  whole topic; the IMU's within its limits), each topic's stamps finite, positive and strictly
  increasing in log order, the IMU's gaps at most ``max_gap_s`` (no new timeline), no stamp
  judged to be in the future (the offsets ``stamp - log time`` of all messages spread over less
  than half of ``max_future_s``, so no median of them is further away);
* the waiting rule never takes a message ahead of its log time: after each IMU message, the
  next message of each stamped sensor is not due (stamped after the IMU sample plus its
  tolerance, or before it minus its timeout), no
  message before the next IMU message is logged within ``max_wait_s``, and EMG logged before the
  next IMU message is never waited for (its rate does not make a value due then);
* every enabled sensor topic of the bag has messages (``ankle_eval --grf-dropout`` can empty one);
* no sensor is held (``hold_sensors``), and no more than the assembler's queue holds
  (:data:`~ankle_estimator.core.sync.QUEUE_LENGTH`) is ever queued for a sensor.

Then each IMU sample gets, per sensor, the newest message logged before it whose stamp is within
the tolerance after the sample and was not used before, if it is within the timeout (the
assembler's queue and ``take``); EMG is stamped by its arrival as the assembler stamps it.
The assembler's counters (received, used, dropouts, timed out, clock offsets: the median of the
last 51 offsets) are set at each diagnostics and at the end, so the statuses are the ones its
own ``report`` makes; the Measurements go to the estimator as the batch path steps them.
"""
import math
from typing import Optional

import numpy as np

from ankle_estimator.contract import EMG_MUSCLES, GRF_TORQUE_Y_SIGN
from ankle_estimator.core.clock import WINDOW
from ankle_estimator.core.native import BATCH_FIELDS, MeasurementRows
from ankle_estimator.core.sync import QUEUE_LENGTH

_IMU = 0
_SENSOR_KINDS = {'grf': 1, 'knee': 2, 'emg': 3}


def run_whole_bag(pipe, prepared, values: dict, events) -> bool:
    """Run ``pipe`` (a fresh NodePipeline with batch stepping) over the bag of ``prepared`` as
    its ``run_by_stamp`` would, if the bag meets the conditions of the module doc; False (and
    ``pipe`` untouched but for ``whole_bag_refusal``, the condition that does not hold) if not."""
    plan = _plan(pipe, prepared, values, events)
    if isinstance(plan, str):
        pipe.whole_bag_refusal = plan
        return False
    imu_index, logs_imu, pipe.sample_rows, state = plan
    index, logs = imu_index.tolist(), logs_imu.tolist()     # logs non-decreasing (log order)
    j = 0
    while j < len(index):
        stop = pipe.samples_before_diagnostics(logs, j)
        if stop > j:                    # none of them reports a /diagnostics period
            pipe.add_samples(index, logs, j, stop)
            j = stop
            continue
        state.restore(pipe.assembler, j)    # the assembler's counters as of this sample
        pipe.add_sample(index[j], j, logs[j])
        j += 1
    state.restore(pipe.assembler, None)
    pipe.last_diagnostics(int(events[2][-1]))
    return True


class _Channel:
    """One sensor over the bag: its accepted messages' stamps, offsets and per-IMU-sample counts."""

    def __init__(self, name, positions, stamps, offsets, accepted_from: int = 0):
        self.name, self.positions, self.stamps, self.offsets = name, positions, stamps, offsets
        self.accepted_from = accepted_from      # EMG logged before any IMU sample is dropped


class _State:
    """The assembler's counters after each IMU sample (or at the end), set on request."""

    def __init__(self, imu_offsets, channels: dict, fed: dict, used: dict, dropouts: dict,
                 timed_out: dict):
        self.imu_offsets, self.channels = imu_offsets, channels
        self.fed, self.used, self.dropouts, self.timed_out = fed, used, dropouts, timed_out

    def restore(self, assembler, j: Optional[int]) -> None:
        """Set ``assembler``'s counters to those after IMU sample ``j`` (None: the end)."""
        n = len(self.imu_offsets) if j is None else j + 1
        last = n - 1
        sensors = {}
        for name, ch in self.channels.items():
            fed = len(ch.positions) if j is None else int(self.fed[name][j])
            sensors[name] = (fed, max(fed - ch.accepted_from, 0), int(self.used[name][last]),
                             int(self.dropouts[name][last]), bool(self.timed_out[name][last]),
                             None if ch.offsets is None else _median_of_last(ch.offsets, fed))
        assembler.set_counters((n, n, _median_of_last(self.imu_offsets, n)), sensors)


def _median_of_last(offsets: np.ndarray, count: int) -> Optional[float]:
    """What ClockOffset.offset is after the first ``count`` offsets (the median of the last
    WINDOW of them), None before any."""
    if count == 0:
        return None
    window = sorted(offsets[max(0, count - WINDOW):count].tolist())
    mid = len(window) // 2
    return window[mid] if len(window) % 2 else 0.5 * (window[mid - 1] + window[mid])


def _increasing(stamps: np.ndarray) -> bool:
    return bool(np.isfinite(stamps).all() and (stamps > 0.0).all()
                and (len(stamps) < 2 or (np.diff(stamps) > 0.0).all()))


def _plan(pipe, prepared, values: dict, events):
    """(IMU row per sample, their log times, their Measurements as MeasurementRows, the
    _State), or the condition of the module doc that does not hold."""
    config, sync = pipe.config, pipe.config.sync
    if pipe.checks_frames or sync.hold or not pipe.batched:
        return 'frames to check, sensors held or no batch stepping'
    kinds, index, logs = (np.asarray(x) for x in events)
    if not len(kinds):
        return 'no messages'
    is_imu = kinds == _IMU
    imu_pos = np.flatnonzero(is_imu)
    imu_index = index[imu_pos]
    n = len(imu_pos)
    imu_stamp_s, _, imu_gyro, imu_acc, _ = prepared.imu
    t = imu_stamp_s[imu_index]
    logs_imu = logs[imu_pos]
    gyro = np.asarray(imu_gyro, float)[imu_index]
    acc = np.asarray(imu_acc, float)[imu_index]
    limits = sync.limits
    if n == 0 or not _increasing(t) or (n > 1 and np.diff(t).max() > sync.max_gap_s) or \
            not (np.isfinite(gyro).all() and np.isfinite(acc).all()
                 and (np.abs(gyro) <= limits.gyro_abs).all()
                 and (np.abs(acc) <= limits.acc_abs).all()):
        return 'IMU stamps not increasing, a gap, or IMU values outside the limits'
    now_imu = logs_imu.astype(float) * 1e-9
    imu_offsets = t - now_imu
    spread = [imu_offsets]
    # the waiting rule: no sensor message before the next IMU message logged within max_wait_s
    sensor_pos = np.flatnonzero(~is_imu)
    before = np.searchsorted(imu_pos, sensor_pos) - 1
    if ((before >= 0) & (logs[sensor_pos] - logs[imu_pos[np.maximum(before, 0)]]
                         <= pipe.max_wait_ns)).any():
        return 'a message logged within max_wait_s after an IMU message'
    columns = {}
    channels, fed, used, dropouts, timed_out = {}, {}, {}, {}, {}
    for name in sync.enabled:
        kind = _SENSOR_KINDS[name]
        if kind not in values:
            continue
        _, stamps, _, frames, passes = values[kind]
        if frames is not None or passes is None or not passes.all():
            return f'{name}: frames to check or values rejected'
        positions = np.flatnonzero(kinds == kind)
        if not len(positions):
            return f'{name}: no messages'
        rows = index[positions]
        now = logs[positions].astype(float) * 1e-9
        fed_before = np.searchsorted(positions, imu_pos)     # messages fed before each sample
        allowance = sync.emg_tolerance_s if name == 'emg' else sync.tolerance_s
        timeout = sync.timeouts[name]
        if stamps is None:
            period = _imu_periods(t)
            arrival = _arrival_stamps(positions, now, imu_pos, t, now_imu, period)
            if arrival is None:
                return 'emg: arrival stamps'
            accepted_from, stamp = arrival
            offsets = None
            if not _emg_never_waited(positions, imu_pos, fed_before, stamp, accepted_from, t,
                                     allowance, timeout, period):
                return 'emg: waited for at an IMU sample with EMG after it'
        else:
            stamp = np.asarray(stamps, float)[rows]
            if not _increasing(stamp):
                return f'{name}: stamps not increasing'
            accepted_from, offsets = 0, stamp - now
            spread.append(offsets)
            nxt = np.minimum(fed_before, len(stamp) - 1)
            due = (t - timeout < stamp[nxt]) & (stamp[nxt] <= t + allowance)
            if ((fed_before < len(stamp)) & due).any():
                return f'{name}: a message the waiting rule could take ahead'
        # the assembler's take: the newest message fed, not used before, within the allowance
        queued = np.maximum(fed_before - accepted_from, 0)      # accepted messages fed
        accepted_stamp = stamp[accepted_from:] if stamps is None else stamp
        if not len(accepted_stamp):     # EMG only before the first IMU sample: none accepted
            accepted_stamp = np.array([math.nan])
        popped = np.minimum(queued, np.searchsorted(accepted_stamp, t + allowance, 'right'))
        before_take = np.concatenate(([0], popped[:-1]))
        if (queued - before_take).max() > QUEUE_LENGTH:
            return f'{name}: more queued than the assembler keeps'
        fresh = popped > before_take
        newest = accepted_stamp[np.maximum(popped - 1, 0)]
        take = fresh & (t - newest <= timeout)
        latest = accepted_stamp[np.maximum(queued - 1, 0)]
        out = (queued == 0) | (t - latest > timeout)
        dropouts[name] = np.cumsum(out & ~np.concatenate(([True], out[:-1])))
        used[name], timed_out[name], fed[name] = np.cumsum(take), out, fed_before
        channels[name] = _Channel(name, positions, stamp, offsets, accepted_from)
        accepted_rows = rows[accepted_from:] if stamps is None else rows
        columns[name] = (take, accepted_rows[np.maximum(popped - 1, 0)] if len(accepted_rows)
                         else np.zeros(n, np.int64), prepared.value_rows(kind))
    if sync.max_future_s > 0.0:
        every = np.concatenate(spread)
        if every.max() - every.min() >= 0.5 * sync.max_future_s:
            return 'clock offsets spread over half of max_future_s'
    return imu_index, logs_imu, _sample_rows(t, gyro, acc, columns), _State(
        imu_offsets, channels, fed, used, dropouts, timed_out)


def _arrival_stamps(positions, now, imu_pos, t, now_imu, period):
    """(EMG messages dropped before the first IMU sample, the arrival stamps the assembler gives
    the others: the latest IMU stamp plus the time since it arrived, at most one smoothed IMU
    period (``period``: :func:`_imu_periods`), nudged past the previous stamp)."""
    previous = np.searchsorted(imu_pos, positions) - 1
    dropped = int((previous < 0).sum())
    if dropped and (previous[dropped:] < 0).any():
        return None
    j = previous[dropped:]
    cap = np.nan_to_num(period[j], nan=0.0)             # none yet after the first sample
    stamps = t[j] + np.minimum(np.maximum(now[dropped:] - now_imu[j], 0.0), cap)
    _nudge_increasing(stamps)
    return dropped, np.concatenate((np.full(dropped, math.nan), stamps))


def _nudge_increasing(stamps: np.ndarray) -> None:
    """Each stamp not after the one before it becomes the next float after that one (in place,
    in order, as the assembler stamps EMG one message at a time); only where needed."""
    done = 0
    for i in (np.flatnonzero(stamps[1:] <= stamps[:-1]) + 1).tolist():
        if i < done:
            continue
        newest = float(stamps[i - 1])
        while i < len(stamps) and stamps[i] <= newest:
            newest = math.nextafter(newest, math.inf)
            stamps[i] = newest
            i += 1
        done = i


def _imu_periods(t: np.ndarray) -> np.ndarray:
    """The assembler's smoothed IMU period after each sample (NaN after the first)."""
    return _rates(t.tolist(), math.inf)


def _emg_never_waited(positions, imu_pos, fed_before, stamp, dropped, t, allowance, timeout,
                      period) -> bool:
    """True if EMG is never expected (``_Channel.expected``: its rate says a value is due that
    has not come) at an IMU sample after which an EMG message comes before the next IMU message
    (which the waiting rule would then take ahead). ``period``: :func:`_imu_periods`."""
    after = np.concatenate((fed_before[1:], [len(positions)])) > fed_before
    accepted = np.maximum(fed_before - dropped, 0)
    stamps = stamp[dropped:]
    newest = stamps[np.maximum(accepted - 1, 0)] if len(stamps) else np.full(len(t), np.nan)
    rates = _rates(stamps.tolist(), timeout)
    waiting = np.concatenate(([math.nan], period[:-1]))
    j = np.flatnonzero(after & (accepted > 0))          # when the sample waits: before its own
    rate = rates[accepted[j] - 1]
    last, now = newest[j], t[j]
    horizon = np.where(np.isnan(waiting[j]), allowance, np.minimum(allowance, 0.5 * waiting[j]))
    expected = ~np.isnan(rate) & ~(now - last > timeout) & ~(last >= now - allowance)
    return not (expected & (last + rate <= now + horizon)).any()


def _rates(stamps: list, timeout: float) -> np.ndarray:
    """A sensor channel's smoothed interval after each accepted stamp (``_Channel.push``; NaN
    until it has one): the intervals up to ``timeout`` [s] count (the IMU's: every one)."""
    out, period, newest = [], math.nan, None
    for stamp in stamps:
        if newest is not None and stamp - newest <= timeout:
            interval = stamp - newest
            period = interval if math.isnan(period) else period + 0.1 * (interval - period)
        newest = stamp
        out.append(period)
    return np.array(out)


def _sample_rows(t: np.ndarray, gyro: np.ndarray, acc: np.ndarray, columns: dict) -> MeasurementRows:
    """The Measurement of each IMU sample (stamp ``t``, ``gyro``, ``acc``) as step_many's
    arrays, from the columns of :func:`_plan`: per sensor (whether the sample takes a message,
    which, the messages' values as rows)."""
    n = len(t)
    values, present = np.zeros((n, len(BATCH_FIELDS))), np.zeros((n, len(BATCH_FIELDS) + 1), bool)
    emg = np.zeros((n, len(EMG_MUSCLES)))
    values[:, 0], values[:, 1] = gyro, acc
    present[:, :2] = True
    for name, (take, rows, table) in columns.items():
        taken = table[rows[take]]
        if name == 'grf':
            values[take, 2], values[take, 3] = taken[:, 0], taken[:, 1]
            values[take, 4] = GRF_TORQUE_Y_SIGN * taken[:, 2]
            present[take, 2:5] = True
        elif name == 'knee':
            values[take, 5] = taken
            present[take, 5] = True
        else:
            emg[take] = taken
            present[take, 6] = True
    return MeasurementRows(np.array(t, float), values, present, emg)

"""The node's estimator over a recorded bag, without ROS (what ``ankle_replay`` runs).

IN is read with :func:`ankle_estimator.io.bags.read_sensor_bag` (rosbag2 folder, MCAP or sqlite3,
metadata v8/v9, or a bare ``.mcap``); the replay gets its sensor topics only, never its ground
truth (:func:`read_replay_input` keeps that apart for the score), so the estimator cannot see it. Its sensor messages go through what ``hybrid_node`` runs per message
(:class:`NodePipeline`): the same :class:`~ankle_estimator.core.sync.MeasurementAssembler`
(validation, fusion by stamp, waiting for the sensors due at an IMU stamp), the same estimator
from :func:`~ankle_estimator.nodes.node_estimator.node_estimator` (``input_case: auto``: starting
from the richest case of the sensors the bag has), the same resets (time jump, non-finite
estimate, estimator exception) and the node's parameters (:mod:`ankle_estimator.nodes.params`:
its defaults, or its YAML file with ``--params-file``).

Two ways to decide which sensor messages an IMU sample is fused with (``match``):

* ``'stamp'`` (default): what the live node fuses when every message it waits for arrives within
  its wait. Messages are taken in bag log-time order (= the order a recorder received them); for
  each IMU sample, the messages of every sensor the assembler expects at its stamp
  (:meth:`~ankle_estimator.core.sync.MeasurementAssembler.waiting_for`) are taken ahead of their
  log time while their header stamp is at most the sync tolerance newer than the IMU sample
  (EMG, which has no header: its next message if it was logged before the next IMU message).
  So a message the recorder logged late is fused as the node fused it; what stays log-time
  dependent is what the node's rule makes so live too: a sensor it does not expect yet (its
  first messages, its first after a timeout) counts only if logged before the IMU sample, and
  EMG is stamped by its arrival (the recorder's, not the node's).
* ``'log'``: the node's wait replayed on the recorder's log times: a pending IMU sample is
  estimated when its sensors have arrived, when the next IMU message arrives, or when a message
  logged more than ``max_wait_s`` after it arrives. Useful to see what a node that received the
  messages when the recorder did, with that ``max_wait_s``, would have missed.

The estimator: the node steps it once per sample; so does the replay for the Python estimators.
The native ones (``ukf``, ``hybrid``, and ``input_case: auto`` running them) it steps many samples
per C call (:meth:`NodePipeline._flush`, ``step_many``): the samples' Measurements are kept until
something needs their estimates (the next diagnostics, the end of the bag), then stepped as one
step per sample would step them (resets at a new timeline, a non-finite estimate or an estimator
error in the same places), so the output is the same (test/test_replay_batch.py,
``replay_bagdata(batch=False)`` the per-sample oracle). With ``'stamp'`` matching, a bag on which
the node's sync rules reduce to searches over each topic's stamps (every message accepted, none
taken ahead by the waiting rule: :mod:`ankle_estimator.replay.whole_bag`) is synced at once with
numpy, the same Measurements, counters and diagnostics; any other bag message by message
(``replay_bagdata(whole_bag=False)`` always).

The replay (written by ``ankle_replay`` as a rosbag2 MCAP bag, :mod:`ankle_estimator.io.estimate_bag`) has one
estimate per IMU sample that the node would estimate, with that sample's header stamp, and
``/diagnostics`` once per second of bag time and once at its end. The output depends only on
the inputs (no wall clock), so replaying twice gives the same bag.
"""
import bisect
import itertools
import sys
import warnings
from collections import deque
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.core.auto_case import AutoCaseEstimator
from ankle_estimator.core.native import ESTIMATE_COLUMNS, MeasurementRows, estimate_of_row
from ankle_estimator.core.sync import (SENSORS, MeasurementAssembler, clock_offset,
                                       output_problems, report_problems, report_rates,
                                       sensor_statuses, valid_values)
from ankle_estimator.interface import (Estimate, Measurement, estimate_is_finite, flatten_dotted,
                                       health_values, one_line)
from ankle_estimator.io.bags import BagData, BagError, align_to_imu, read_sensor_bag
from ankle_estimator.io.estimate_bag import DiagnosticsRecord, EstimateSeries
from ankle_estimator.nodes.node_estimator import node_estimator, pin_model_case
from ankle_estimator.nodes.params import DEFAULTS, ConfigError, NodeConfig, load_node_config
from ankle_estimator.replay.whole_bag import run_whole_bag

PROG = 'ankle_replay'
_IMU, _GRF, _KNEE, _EMG = 0, 1, 2, 3
_KIND_TOPIC = {_IMU: c.IMU, _GRF: c.GRF, _KNEE: c.KNEE, _EMG: c.EMG}
_SENSOR_KIND = {'grf': _GRF, 'knee': _KNEE, 'emg': _EMG}
_PROGRESS_MIN_SAMPLES = 20000     # show a progress bar from this many IMU samples on
_PROGRESS_EVERY = 2000            # IMU samples between progress-bar updates


class ReplayError(Exception):
    """An expected failure of a replay (bad input, model, output path); one-line message."""


@dataclass
class ReplayResult:
    """Estimates of one replay, one row per estimated IMU sample, and its diagnostics."""
    series: EstimateSeries
    imu_index: np.ndarray       # row of bag.imu (stamp-sorted) each estimate belongs to
    diagnostics: list           # DiagnosticsRecord, ~1 per second of bag time
    counters: dict              # final counters of the node pipeline
    report: dict = None         # the assembler's final report (per sensor: state, counts)

    def rejections(self) -> list:
        """One line per contract topic some of whose messages were rejected: how many, why."""
        topics = {'imu': c.IMU, 'grf': c.GRF, 'knee': c.KNEE, 'emg': c.EMG}
        return [f'{topics[s]}: {r["rejected"]} of {r["received"]} messages rejected (last: '
                f'{r["last_reason"]})' for s, r in (self.report or {}).items() if r.get('rejected')]

    def no_estimate_reason(self) -> str:
        """Why there is no estimate at all (the IMU rejected, non-finite output, errors)."""
        n = self.counters
        problems, _ = output_problems(self.report, 0, n['nonfinite_estimates'],
                                      n['callback_errors'], {}, n['last_error'])
        return problems[0] if problems else \
            f'no estimate ({n["samples_skipped"]} IMU samples skipped)'
    case_log: list = field(default_factory=list)   # input_case auto: its choice and switches
    truth_bag: Optional[BagData] = None   # the input with its ground truth, if read with it


def node_config(estimator: Optional[str] = None, input_case: Optional[str] = None,
                model: Optional[str] = None, calibration: Optional[str] = None,
                body_mass_kg: Optional[float] = None, parameters: Optional[dict] = None
                ) -> NodeConfig:
    """The node's configuration: hybrid_node's defaults, updated with ``parameters`` (node
    parameter name -> value, e.g. from its YAML file), then with the arguments not None."""
    values = dict(DEFAULTS, **(parameters or {}))
    given = {'estimator': estimator, 'input_case': input_case,
             'model_path': None if model is None else str(model),
             'calibration': None if calibration is None else str(calibration),
             'body_mass_kg': None if body_mass_kg is None else float(body_mass_kg)}
    values.update({k: v for k, v in given.items() if v is not None})
    config = load_node_config(values)
    try:
        return pin_model_case(config)
    except ValueError as err:
        if isinstance(err, ConfigError):
            raise
        raise ReplayError(one_line(err)) from None


def load_params_file(path) -> dict:
    """hybrid_node's parameters from a ROS 2 parameter YAML file (as ``config/hybrid_node.yaml``:
    ``<node name or /**>: ros__parameters: {...}``), nested names flattened with dots; values
    typed as ROS types them (:mod:`ankle_estimator.nodes.ros_yaml`: ``5e-4`` is a float)."""
    import yaml
    from ankle_estimator.nodes.ros_yaml import load_ros_yaml
    path = Path(path)
    try:
        data = load_ros_yaml(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ReplayError(f'{path}: cannot read the parameter file ({one_line(err)})') from None
    nodes = {k: v['ros__parameters'] for k, v in (data or {}).items()
             if isinstance(data, dict) and isinstance(v, dict)
             and isinstance(v.get('ros__parameters'), dict)} if isinstance(data, dict) else {}
    for key in ('hybrid_node', '/hybrid_node', '/**'):
        if key in nodes:
            break
    else:
        if len(nodes) != 1:
            raise ReplayError(f'{path}: no "hybrid_node: ros__parameters:" section')
        key = next(iter(nodes))
    return flatten_dotted(nodes[key])


class NodePipeline:
    """hybrid_node's per-message processing (``_on_imu``, ``_feed``, ``_process_pending``,
    diagnostics) on bag messages, without ROS: validation and matching by the assembler, one
    estimator step per accepted IMU sample, the node's resets and counters."""

    def __init__(self, estimator, config: NodeConfig, imu_stamp_s: np.ndarray,
                 imu_log_ns: np.ndarray, imu_gyro: list, imu_acc: list, imu_frames=None,
                 batch: bool = False):
        self.estimator, self.config = estimator, config
        # batch: the samples' Measurements are stepped later, many in one step_many call, when
        # something needs the estimates (diagnostics, the end); (imu index, Measurement, starts
        # a new timeline) of those not stepped yet
        self._deferred: Optional[list] = [] if batch else None
        self.assembler = MeasurementAssembler(config.sync)
        self._stamp = imu_stamp_s.tolist()        # header stamps [s] (stamp_seconds)
        self._log_ns = imu_log_ns.tolist()
        self._gyro, self._acc = imu_gyro, imu_acc
        self._frames = imu_frames
        self._estimator_resets = 0      # the estimator's own re-initializations before resets
        self.max_wait_ns = int(round(config.max_wait_s * 1e9))
        self.pending: Optional[int] = None
        self.rows = _Estimates()
        self.diagnostics: list = []
        self.skipped = self.nonfinite = self.time_jumps = self.errors = 0
        self.last_error = ''
        self._period_ns = int(round(config.diagnostics_period_s * 1e9))
        self._next_diag_ns: Optional[int] = None
        self._last_diag_ns: Optional[int] = None      # log time of the last diagnostics [ns]
        self._rate_counts, self._rate_ns = {}, None
        self._output_counts = {}
        self._allowance = config.sync.tolerance_s
        self._imu_positions, self._imu_cursor = None, 0
        # the whole-bag sync's Measurements of every sample, as arrays (add_sample)
        self.sample_rows: Optional[MeasurementRows] = None

    # --- messages, in log-time order, waits by header stamp ------------------------------------
    def run_by_stamp(self, events, sensor_values: dict, progress=None) -> None:
        """Process ``events`` (as :meth:`run`) with the ``'stamp'`` rule of the module doc: each
        IMU sample is estimated once the messages of the sensors it waits for are fed, taken
        ahead of their log time while their stamps are due (see :meth:`_take_due`)."""
        kinds, index, logs = events
        queues = {kind: deque(p for p, k in enumerate(kinds) if k == kind)
                  for kind in sensor_values}
        taken = bytearray(len(kinds))
        done = 0
        for p, (kind, i, log_ns) in enumerate(zip(kinds, index, logs)):
            if taken[p]:
                continue
            if kind != _IMU:
                queues[kind].popleft()
                self._feed(sensor_values[kind], index[p], log_ns)
                continue
            self.pending = i
            self._take_due(p, events, sensor_values, queues, taken)
            self.process_pending()
            done += 1
            if progress is not None and done % _PROGRESS_EVERY == 0:
                progress.update(_PROGRESS_EVERY)
        self.last_diagnostics(logs[-1] if logs else None)
        if progress is not None:
            progress.update(done - progress.n)

    def _take_due(self, p, events, sensor_values, queues, taken) -> None:
        """While the pending IMU sample (event ``p``) waits for a sensor whose next message is
        due at its stamp, receive every message up to that one (ahead of their log time); if
        it still waits for a message that never comes, those logged within ``max_wait_s``."""
        kinds, index, logs = events
        t = self._stamp[self.pending]
        next_imu = self._next_imu_position(p, kinds)
        received = p + 1                # the messages before this event have been fed
        while True:
            waiting = self.assembler.waiting_for(t)
            q = self._due_message(t, waiting, next_imu, sensor_values, queues, index)
            if q is None:
                break
            received = self._receive(events, sensor_values, queues, taken, received, q + 1)
        if waiting:
            end = received
            while end < next_imu and logs[end] - logs[p] <= self.max_wait_ns:
                end += 1
            self._receive(events, sensor_values, queues, taken, received, end)

    def _due_message(self, t, waiting, next_imu, sensor_values, queues, index) -> Optional[int]:
        """Event position of the next message of a sensor the IMU sample at ``t`` waits for
        (``waiting``, :meth:`MeasurementAssembler.waiting_for`), if it is due at ``t`` (a stamp
        within the sensor's timeout before ``t`` and the tolerance after it; EMG: logged before
        the next IMU message), else None."""
        for sensor in waiting:
            kind = _SENSOR_KIND[sensor]
            queue = queues.get(kind)
            if not queue:
                continue
            q = queue[0]
            stamps = sensor_values[kind][1]
            if stamps is None:
                if q < next_imu:
                    return q
            elif t - self.config.sync.timeouts[sensor] < stamps[index[q]] <= t + self._allowance:
                return q
        return None

    def _receive(self, events, sensor_values, queues, taken, start: int, stop: int) -> int:
        """Feed the sensor messages at event positions ``start`` to ``stop`` not fed yet."""
        kinds, index, logs = events
        for r in range(start, stop):
            if kinds[r] != _IMU and not taken[r]:
                queues[kinds[r]].popleft()
                taken[r] = 1
                self._feed(sensor_values[kinds[r]], index[r], logs[r])
        return max(start, stop)

    def _next_imu_position(self, p, kinds) -> int:
        if self._imu_positions is None:
            self._imu_positions = [q for q, k in enumerate(kinds) if k == _IMU] + [len(kinds)]
            self._imu_cursor = 0
        while self._imu_positions[self._imu_cursor] <= p:
            self._imu_cursor += 1
        return self._imu_positions[self._imu_cursor]

    def _feed(self, value_lists, i, log_ns) -> None:
        sensor, stamps, values, frames, checked = value_lists
        self.assembler.feed(sensor, None if stamps is None else stamps[i], values[i],
                            None if frames is None else frames[i], now=log_ns * 1e-9,
                            checked=checked is not None and checked[i])

    # --- messages, in log-time order, waits in log time ---------------------------------------
    def run(self, events, sensor_values: dict, progress=None) -> None:
        """Process ``events`` = (kind, index, log_ns) lists in log-time order: IMU messages as
        ``_on_imu``, the others as ``_feed`` (``sensor_values[kind]`` = (sensor name, stamps or
        None, values, frame ids or None, per message whether its value is checked already or
        None)); a pending IMU sample is processed when complete, when the next IMU
        message comes, or when a message logged more than ``max_wait_s`` after it arrives (the
        node's wait timer). ``progress``: a tqdm bar advanced by IMU samples."""
        assembler, log_of, stamp_of = self.assembler, self._log_ns, self._stamp
        wait_ns, never_wait = self.max_wait_ns, self.max_wait_ns <= 0
        feed, is_complete, process = assembler.feed, assembler.is_complete, self.process_pending
        done = 0
        for kind, i, log_ns in zip(*events):
            if self.pending is not None and log_ns - log_of[self.pending] > wait_ns:
                process()
            if kind == _IMU:
                if self.pending is not None:
                    process()
                self.pending = i
                if never_wait or is_complete(stamp_of[i]):
                    process()
                done += 1
                if progress is not None and done % _PROGRESS_EVERY == 0:
                    progress.update(_PROGRESS_EVERY)
            else:
                sensor, stamps, values, frames, checked = sensor_values[kind]
                feed(sensor, None if stamps is None else stamps[i], values[i],
                     None if frames is None else frames[i], now=log_ns * 1e-9,
                     checked=checked is not None and checked[i])
                if self.pending is not None and is_complete(stamp_of[self.pending]):
                    process()
        if self.pending is not None:
            process()
        self.last_diagnostics(log_ns if events[0] else None)
        if progress is not None:
            progress.update(done - progress.n)

    # --- for the whole-bag sync (replay/whole_bag.py), which matches the samples itself ---------
    @property
    def batched(self) -> bool:
        """Samples are stepped many at a time (``batch``): :meth:`add_sample` defers them."""
        return self._deferred is not None

    @property
    def checks_frames(self) -> bool:
        """The IMU messages' frame ids are checked sample by sample (a frame is configured)."""
        return self._frames is not None

    def samples_before_diagnostics(self, logs_ns: list, start: int) -> int:
        """The first of the samples ``start``, ``start + 1``, ... (logged at ``logs_ns`` [ns],
        non-decreasing) by whose log time a /diagnostics period has ended (that sample reports
        it, with the assembler's counters as of that sample), ``len(logs_ns)`` if none;
        ``start + 1`` before the first sample (which starts the periods)."""
        if self._next_diag_ns is None:
            return start + 1
        return bisect.bisect_left(logs_ns, self._next_diag_ns, start)

    def add_samples(self, index: list, logs_ns: list, start: int, stop: int) -> None:
        """:meth:`add_sample` of samples ``start`` to ``stop`` (IMU samples ``index[k]``, rows
        ``k`` of :attr:`sample_rows`, logged at ``logs_ns[k]``), none of them after the end of a
        /diagnostics period (:meth:`samples_before_diagnostics`)."""
        self._deferred.extend(zip(index[start:stop], range(start, stop), itertools.repeat(False)))
        self._maybe_diagnostics(logs_ns[stop - 1])

    def add_sample(self, i: int, row: int, log_ns: int) -> None:
        """IMU sample ``i`` logged at ``log_ns`` [ns], already matched into row ``row`` of
        :attr:`sample_rows` (the samples in order, no time jump): deferred for batch stepping
        (only when :attr:`batched`), then the diagnostics :meth:`process_pending` would
        publish after it."""
        self._deferred.append((i, row, False))
        self._maybe_diagnostics(log_ns)

    # --- one sample ----------------------------------------------------------------------------
    def process_pending(self) -> None:
        i, self.pending = self.pending, None
        log_ns = self._log_ns[i]
        m = self.assembler.on_imu(self._stamp[i], self._gyro[i], self._acc[i],
                                  None if self._frames is None else self._frames[i],
                                  now=log_ns * 1e-9)
        if m is None:
            self.skipped += 1
        elif self._deferred is not None:
            self._deferred.append((i, m, self.assembler.jumped))
        else:
            if self.assembler.jumped:
                self.time_jumps += 1
                self._reset()
            try:
                est = self.estimator.step(m)
            except Exception as exc:   # noqa: BLE001 -- the node survives any estimator failure
                self._reset()
                self.errors += 1
                self.skipped += 1
                self.last_error = f'imu: {type(exc).__name__}: {exc}'
                est = None
            if est is not None and not estimate_is_finite(est):
                self.nonfinite += 1
                self.skipped += 1
                self._reset()
            elif est is not None:
                self.rows.append(i, est)
        self._maybe_diagnostics(log_ns)

    def _flush(self) -> None:
        """Step the deferred samples as :meth:`process_pending` steps each, many at a time
        through the estimator's ``step_many``: a new timeline resets the estimator before its
        sample; an estimate that is not finite (``estimate_is_finite``, on the row at which
        step_many stopped early) and a step that raises are handled as there."""
        items, self._deferred = self._deferred, []
        if not items:
            return
        index = np.array([i for i, _, _ in items], np.int64)
        if self.sample_rows is None:
            measurements = MeasurementRows.of([m for _, m, _ in items])
        else:                           # rows of sample_rows, consecutive (add_sample)
            measurements = self.sample_rows.rows(items[0][1], items[-1][1] + 1)
        arrays = measurements.arrays
        out = np.empty((len(items), ESTIMATE_COLUMNS))
        step_many = self.estimator.step_many
        if isinstance(self.estimator, AutoCaseEstimator):
            step_many = partial(step_many, measurements=measurements)
        timelines = [k for k, (_, _, jumped) in enumerate(items) if jumped and k] + [len(items)]
        row = 0
        for end in timelines:
            if items[row][2]:
                self.time_jumps += 1
                self._reset()
            while row < end:
                stop, error = step_many(*(a[:end] for a in arrays), out[:end], row)
                if stop > row and not estimate_is_finite(estimate_of_row(out[stop - 1])):
                    self.rows.extend(index[row:stop - 1], out[row:stop - 1])
                    self.nonfinite += 1
                    self.skipped += 1
                    self._reset()
                else:
                    self.rows.extend(index[row:stop], out[row:stop])
                row = stop
                if error is not None:
                    self._reset()
                    self.errors += 1
                    self.skipped += 1
                    self.last_error = f'imu: {type(error).__name__}: {error}'
                    row += 1

    def _reset(self) -> None:
        """Reset the estimator, keeping the count of its own re-initializations (as the node)."""
        self._estimator_resets += int(health_values(self.estimator).get('resets', 0))
        self.estimator.reset()

    # --- diagnostics, once per diagnostics_period_s of bag time ---------------------------------
    def _maybe_diagnostics(self, log_ns: int) -> None:
        if self._next_diag_ns is None:
            self._next_diag_ns = log_ns + self._period_ns
            self._rate_ns = log_ns
            return
        if log_ns < self._next_diag_ns:
            return
        if self._deferred:
            self._flush()
        if not self.rows:
            return
        periods = (log_ns - self._next_diag_ns) // self._period_ns + 1
        self._next_diag_ns += periods * self._period_ns
        self.diagnostics.append(DiagnosticsRecord(len(self.rows) - 1, self.statuses(log_ns)))
        self._last_diag_ns = log_ns

    def last_diagnostics(self, log_ns: Optional[int]) -> None:
        """At the end of the bag: /diagnostics for what the last period did not report (the
        whole bag if it was shorter than one period); the deferred samples stepped first."""
        if self._deferred:
            self._flush()
        if log_ns is not None and self.rows and log_ns != self._last_diag_ns:
            self.diagnostics.append(DiagnosticsRecord(len(self.rows) - 1, self.statuses(log_ns)))

    @property
    def counters(self) -> dict:
        return {'estimator': self.config.estimator, 'input_case': self.config.input_case,
                'estimates_published': len(self.rows), 'samples_skipped': self.skipped,
                'nonfinite_estimates': self.nonfinite, 'time_jumps': self.time_jumps,
                'filter_resets': (self.time_jumps + self.nonfinite + self.errors + self._estimator_resets
                                  + int(health_values(self.estimator).get('resets', 0))),
                'callback_errors': self.errors, 'last_error': self.last_error,
                **clock_offset(self.assembler)}

    def statuses(self, log_ns: int) -> list:
        """``(name, level, message, values)`` per status: the sensor statuses as hybrid_node
        publishes them (rates in bag time); the estimator status with the replay's counters and
        the estimator's health unprefixed, without compute-time figures (which would make the
        output vary)."""
        report = self.assembler.report()
        elapsed = max((log_ns - self._rate_ns) * 1e-9, 1e-9)
        rates, self._rate_counts = report_rates(report, len(self.rows), self._rate_counts, elapsed)
        self._rate_ns = log_ns
        values = {'estimate_rate_hz': rates['estimates'], **self.counters,
                  **health_values(self.estimator)}
        output, self._output_counts = output_problems(report, len(self.rows), self.nonfinite,
                                                      self.errors, self._output_counts,
                                                      self.last_error)
        problems = output + report_problems(report)
        if self.errors:
            problems.append(f'{self.errors} estimator errors')
        level = 'error' if output else ('warn' if problems else 'ok')
        return [(f'{PROG}: estimator', level, '; '.join(problems) or 'ok',
                 values)] + sensor_statuses(PROG, report, rates)


def _events(bag: BagData, sensors) -> tuple:
    """(kind, index, log_ns) of every message the node would receive, in log-time order.

    Messages logged at the same time (a simulator publishing one sample on every topic) come
    as GRF, knee, EMG, IMU: the IMU sample, last, finds its sample's values already there."""
    kinds, index, logs = [], [], []
    for kind in tuple(_SENSOR_KIND[s] for s in SENSORS if s in sensors) + (_IMU,):
        series = bag.get(_KIND_TOPIC[kind])
        if series is None or not len(series):
            continue
        kinds.append(np.full(len(series), kind, np.int64))
        index.append(np.arange(len(series)))
        logs.append(series.log_ns)
    kinds, index, logs = (np.concatenate(x) for x in (kinds, index, logs))
    tie = np.where(kinds == _IMU, 1 + max(_SENSOR_KIND.values()), kinds)
    order = np.lexsort((index, tie, logs))
    return kinds[order], index[order], logs[order]


def stamp_seconds(stamp_ns: np.ndarray) -> np.ndarray:
    """Header stamps [ns] in seconds computed as the node does (``sec + nanosec * 1e-9``, not
    ``ns * 1e-9``, which differs by up to a float ulp, ~2e-7 s in 2026)."""
    sec, nanosec = np.divmod(np.asarray(stamp_ns, np.int64), 1_000_000_000)
    return sec.astype(float) + nanosec.astype(float) * 1e-9


MATCH_MODES = ('stamp', 'log')


class ReplayInput:
    """The sensor messages of a bag as :class:`NodePipeline` takes them (Python lists, the
    event order per set of enabled sensors), prepared once for any number of replays of the
    bag (``ankle_eval`` replays every bag with several estimators and input cases)."""

    def __init__(self, bag: BagData):
        self.bag = bag
        imu = bag.imu
        if imu is None or not len(imu):
            raise ReplayError(f'{bag.path}: no {c.IMU} messages, nothing to step the estimator on')
        frames = lambda s: s.values['frame_id'].tolist() if 'frame_id' in s.values else None  # noqa: E731
        # header stamps [s] as the node computes them, log times [ns], gyro, acc, frame ids
        self.imu = stamp_seconds(imu.stamp_ns), imu.log_ns, imu['gyro_y'].tolist(), \
            imu['acc_z'].tolist(), frames(imu)
        self.values = {}
        grf = bag.get(c.GRF)
        if grf is not None:
            self.values[_GRF] = 'grf', stamp_seconds(grf.stamp_ns).tolist(), list(zip(
                grf['force_z'].tolist(), grf['force_x'].tolist(), grf['torque_y'].tolist())), \
                frames(grf)
        knee = bag.get(c.KNEE)
        if knee is not None:
            self.values[_KNEE] = 'knee', stamp_seconds(knee.stamp_ns).tolist(), \
                knee['joint_state'].tolist(), None
        emg = bag.get(c.EMG)
        if emg is not None:     # no header: stamped by its arrival (log) time, as in the node
            self.values[_EMG] = 'emg', None, emg['values'].tolist(), None
        self._rows = {}         # the values checked for a whole topic at once: one row a message
        if grf is not None:
            self._rows[_GRF] = np.column_stack([grf[k] for k in ('force_z', 'force_x', 'torque_y')])
        if emg is not None and 'data' in emg.values:    # NaN rows where not 4 values
            self._rows[_EMG] = emg['data']
        if knee is not None:    # the knee position of the messages that hold only it, else NaN
            self._rows[_KNEE] = np.array([
                float(p[0]) if len(names) == 1 == len(p) and names[0] == c.KNEE_JOINT
                and len(v) == 0 == len(e) else np.nan for names, p, v, e in self.values[_KNEE][2]])
        self._events = {}

    def passes(self, kind: int, limits) -> Optional[np.ndarray]:
        """Per message of sensor ``kind``, whether it passes the assembler's value check with
        ``limits`` on the whole topic (a bool array: :func:`~ankle_estimator.core.sync.valid_values`;
        the knee's where a message names only the knee, with one position and no velocity or
        effort, its position within the limits); None for a topic checked per message."""
        rows = self._rows.get(kind)
        if rows is None:
            return None
        if kind == _KNEE:
            lo, hi = limits.knee
            return np.isfinite(rows) & (lo <= rows) & (rows <= hi)
        return valid_values('grf' if kind == _GRF else 'emg', rows, limits)

    def checked(self, kind: int, values: list, limits) -> tuple:
        """(values, checked) of the messages of sensor ``kind``: ``checked[i]`` True where
        message ``i`` passes the check on the whole topic (:meth:`passes`), its value then the
        one the check accepts; the others are checked per message."""
        ok = self.passes(kind, limits)
        if ok is None:
            return values, None
        if kind == _KNEE:
            accepted = self._rows[kind].tolist()
            return [a if good else v for a, good, v in zip(accepted, ok.tolist(), values)], \
                ok.tolist()
        if kind == _EMG:        # the arrays the check makes (the GRF's tuples are its values)
            accepted = list(np.array(self._rows[kind], float))
            values = [a if good else v for a, good, v in zip(accepted, ok.tolist(), values)]
        return values, ok.tolist()

    def value_rows(self, kind: int) -> np.ndarray:
        """The values of sensor ``kind``'s messages, one row a message (float64; the knee's
        positions 1-d): where :meth:`passes` passes every message, the numbers of the values
        :meth:`checked` returns."""
        return np.asarray(self._rows[kind], float)

    def events(self, sensors) -> tuple:
        """(kind, index, log_ns) lists of :func:`_events` for the enabled ``sensors``."""
        key = tuple(sorted(sensors))
        if key not in self._events:
            kinds, index, logs = _events(self.bag, sensors)
            self._events[key] = kinds.tolist(), index.tolist(), logs.tolist()
        return self._events[key]


def replay_bagdata(bag, estimator, config: NodeConfig, progress: bool = False,
                   match: str = 'stamp', batch: bool = True,
                   whole_bag: bool = True) -> ReplayResult:
    """Run ``estimator`` (reset first) over the sensor topics of ``bag`` (a BagData or its
    :class:`ReplayInput`) as the node would; ``match``: 'stamp' or 'log' (module doc).
    ``batch``: step an estimator that has ``step_many`` (the native ones, and ``input_case:
    auto`` running them) many samples at a time (the same estimates, see
    :meth:`NodePipeline._flush`); False: one ``step`` per sample, as the node. ``whole_bag``
    (with ``batch``, ``match='stamp'``): the sync rules computed over the whole bag at once
    where they reduce to arrays (:mod:`ankle_estimator.replay.whole_bag`, the same
    result); False: always message by message."""
    if match not in MATCH_MODES:
        raise ValueError(f'match {match!r}; allowed: {", ".join(MATCH_MODES)}')
    prepared = bag if isinstance(bag, ReplayInput) else ReplayInput(bag)
    estimator.reset()
    frames = config.sync.frames
    pipe = NodePipeline(estimator, config, *prepared.imu[:4],
                        _unless_all(prepared.imu[4], frames.get('imu', '')),
                        batch=batch and can_step_many(estimator))
    limits = config.sync.limits
    values = {kind: (sensor, stamps, data, _unless_all(ids, frames.get(sensor, '')),
                     prepared.passes(kind, limits))
              for kind, (sensor, stamps, data, ids) in prepared.values.items()}
    bar = _progress_bar(len(prepared.imu[0]), progress)
    try:
        events = prepared.events(config.sync.enabled)
        if match == 'stamp' and whole_bag and pipe.batched and \
                run_whole_bag(pipe, prepared, values, events):
            if bar is not None:
                bar.update(bar.total - bar.n)
        else:                   # message by message: the values as the check accepts them
            for kind, (sensor, stamps, data, ids, _) in values.items():
                data, checked = prepared.checked(kind, data, limits)
                values[kind] = sensor, stamps, data, ids, checked
            run = pipe.run_by_stamp if match == 'stamp' else pipe.run
            run(events, values, bar)
    finally:
        if bar is not None:
            bar.close()
    index, rows = pipe.rows.arrays()
    return ReplayResult(_series(index, rows, prepared.bag.imu), index, pipe.diagnostics,
                        pipe.counters, pipe.assembler.report())


def can_step_many(estimator) -> bool:
    """True if ``estimator`` steps arrays of measurements (a native estimator, or
    ``input_case: auto`` running one)."""
    return callable(getattr(getattr(estimator, 'active', estimator), 'step_many', None))


def _unless_all(frame_ids, expected: str):
    """The messages' ``frame_ids``, or None (no check per message) if the assembler would
    accept every one: all ``expected`` (or no frame expected)."""
    if frame_ids is None or not expected or set(frame_ids) <= {expected}:
        return None
    return frame_ids


def _progress_bar(total: int, enabled: bool):
    if not enabled or total < _PROGRESS_MIN_SAMPLES:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit='sample', desc=PROG, file=sys.stderr, mininterval=0.5,
                dynamic_ncols=True)


class _Estimates:
    """The estimates published, in order: one (imu index, Estimate) at a time or many as an
    array of step_many's rows (:data:`~ankle_estimator.core.native.ESTIMATE_COLUMNS`)."""

    def __init__(self):
        self._chunks: list = []     # (imu index, Estimate) or (imu indices, rows)
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, i: int, est: Estimate) -> None:
        self._chunks.append((i, est))
        self._count += 1

    def extend(self, index: np.ndarray, rows: np.ndarray) -> None:
        if len(index):
            self._chunks.append((index, rows))
            self._count += len(index)

    def arrays(self) -> tuple:
        """(imu index (n,), rows (n, 14)) of every estimate."""
        index, rows = [np.zeros(0, np.int64)], [np.zeros((0, ESTIMATE_COLUMNS))]
        for i, x in self._chunks:
            if isinstance(x, np.ndarray):
                index.append(i)
                rows.append(x)
            else:
                index.append(np.array([i], np.int64))
                rows.append(np.array([[x.stamp, x.theta, x.theta_dot, x.grf_z, x.torque,
                                       *np.ravel(x.covariance)]], float))
        return np.concatenate(index), np.concatenate(rows)


def _series(index: np.ndarray, rows: np.ndarray, imu) -> EstimateSeries:
    stamp = imu.stamp_ns[index]
    sec, nanosec = np.divmod(stamp, 1_000_000_000)
    column = {k: rows[:, 1 + j].copy() for j, k in enumerate(('theta', 'theta_dot', 'grf_z',
                                                               'torque'))}
    return EstimateSeries(sec.astype(np.int32), nanosec.astype(np.uint32),
                          imu.log_ns[index].astype(np.int64),
                          covariance=rows[:, 5:].reshape(len(rows), 3, 3).copy(), **column)


def build_estimator(config: NodeConfig, calibration=None, sensors=None, on_switch=None):
    """The node's estimator for ``config`` (with a :class:`~ankle_estimator.core.calibration.
    Calibration` object if given; ``input_case: auto``: ``sensors`` = the bag's, ``on_switch``
    gets every case switch as one line); a bad model or calibration -> ReplayError."""
    try:
        return node_estimator(config, calibration, sensors, on_switch)
    except (ValueError, OSError) as err:
        raise ReplayError(one_line(err)) from None
    except NotImplementedError as err:
        raise ReplayError(f'estimator {config.estimator!r} is not available yet ({err})') from None


class _MeasurementRecorder:
    """Stands in for the estimator to collect the Measurements the node's pipeline makes."""
    name = 'recorder'

    def __init__(self):
        self.measurements = []
        self._estimate = Estimate(0.0, 0.0, 0.0, 0.0, 0.0, np.eye(3))

    def reset(self) -> None:
        pass

    def step(self, m):
        self.measurements.append(m)
        return self._estimate


def is_bag_path(path) -> bool:
    """A rosbag2 folder or an .mcap/.db3 file (as opposed to a calibration file)."""
    path = Path(path)
    return (path.is_dir() and (path / 'metadata.yaml').is_file()) or \
        path.suffix in ('.mcap', '.db3') or (path.is_dir() and any(path.glob('*.mcap')))


def calibration_walk(path, config: NodeConfig, namespace: str = '', remap=None):
    """The calibration walk ``path`` (a bag with the ground-truth topics) through the node's
    pipeline: (bag, the Measurements the estimator gets, the reference angle [rad] and F_z [N]
    at those samples)."""
    bag = read_input(path, namespace, remap, truth=True, what='calibration walk: ')
    if c.ANKLE_TRUTH not in bag.topics or c.GRF_TRUTH not in bag.topics:
        raise ReplayError(f'{path}: a calibration walk needs {c.ANKLE_TRUTH} and {c.GRF_TRUTH}')
    recorder = _MeasurementRecorder()
    index = replay_bagdata(bag, recorder, config).imu_index
    truth = align_to_imu(bag).values
    return bag, recorder.measurements, truth['theta'][index], truth['grf_z_true'][index]


def calibration_from_bag(path, config: NodeConfig, namespace: str = '', remap=None,
                         offset_on_lstm: bool = True):
    """Per-user calibration of ``config``'s estimator from the calibration walk ``path``
    (:func:`calibration_walk`), the truth serving as the reference and the LSTM of ``config``
    (its case and model, run alone on the walk) giving the angles the offset is measured on
    (:func:`ankle_estimator.core.calibration.calibrate`; ``offset_on_lstm`` False: on the
    estimate, the calibration before the offset moved to the LSTM)."""
    from ankle_estimator.core.calibration import calibrate
    bag, measurements, truth_theta, truth_grf = calibration_walk(path, config, namespace, remap)
    make = lambda cal: build_estimator(config, cal, bag_sensors(bag))   # noqa: E731
    lstm_theta = None
    if offset_on_lstm:
        lstm = build_estimator(replace(config, estimator='lstm', estimator_params={}), None,
                               bag_sensors(bag))
        lstm_theta = np.array([lstm.step(m).theta for m in measurements])
    try:
        return calibrate(make, measurements, truth_theta, truth_grf, source=str(path),
                         lstm_theta=lstm_theta)
    except ValueError as err:
        raise ReplayError(one_line(err)) from None


def truth_score(path, result: ReplayResult, namespace: str = '', remap=None,
                bag: Optional[BagData] = None) -> Optional[dict]:
    """The replay's estimates against the ground truth of its input bag ``path``, if it has
    both truth topics (``bag``: the input read with its truth already, :func:`read_replay_input`;
    else read only now, after the replay): normalized RMSE [% of the truth's range] of theta
    (and offset-free) and of F_z (and inside force dropouts, IMU samples without a /grf
    message), over every estimate; None without truth."""
    from ankle_estimator.core import metrics
    if bag is None:
        with warnings.catch_warnings():     # reported when the sensors were read
            warnings.simplefilter('ignore')
            bag = read_sensor_bag(path, namespace=namespace, truth=True, remap=remap)
    if c.ANKLE_TRUTH not in bag.topics or c.GRF_TRUTH not in bag.topics:
        return None
    aligned = align_to_imu(bag)
    rows, s = result.imu_index, result.series
    theta, fz = aligned.values['theta'][rows], aligned.values['grf_z_true'][rows]
    dropout = ~aligned.present[c.GRF][rows]
    return {'ankle_nrmse': metrics.nrmse_pct(theta, s.theta),
            'ankle_nrmse_offset_free': metrics.offset_free_nrmse_pct(theta, s.theta),
            'grf_nrmse': metrics.nrmse_pct(fz, s.grf_z),
            'grf_nrmse_dropout': metrics.nrmse_pct(fz, s.grf_z, dropout) if dropout.any()
            else float('nan')}


def bag_sensors(bag: BagData) -> tuple:
    """The sensors besides the IMU whose topics have messages in ``bag``."""
    return tuple(s for s in SENSORS if bag.get(_KIND_TOPIC[_SENSOR_KIND[s]]) is not None
                 and len(bag.get(_KIND_TOPIC[_SENSOR_KIND[s]])))


def read_replay_input(path, namespace: str = '', remap=None) -> Tuple[BagData, Optional[BagData]]:
    """(the sensor topics of bag ``path``, as :func:`read_input` gives them; the bag with its
    ground truth too, for :func:`truth_score`, or None). One read of the bag with its truth
    where that changes nothing: when it gives neither a warning nor an error; otherwise the
    sensors alone are read as :func:`read_input` reads them (its warnings, its errors) and the
    truth is left to :func:`truth_score`."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            full = read_sensor_bag(path, namespace=namespace, truth=True, remap=remap)
        except BagError:
            full = None
    if full is None or caught:
        return read_input(path, namespace, remap), None
    sensors = BagData(full.path, {t: s for t, s in full.topics.items()
                                  if t not in c.TRUTH_TOPICS}, full.ignored_topics,
                      full.custom_data, full.truncated, full.undecodable)
    return sensors, full


def read_input(path, namespace: str = '', remap=None, truth: bool = False,
               what: str = '') -> BagData:
    """The sensor topics of bag ``path`` (and its ground truth with ``truth``; ``remap``:
    {contract topic: name in the bag}); its warnings go to stderr as one line each, errors
    become ReplayError; ``what`` prefixes both."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            bag = read_sensor_bag(path, namespace=namespace, truth=truth, remap=remap)
        except BagError as err:
            raise ReplayError(what + one_line(err)) from None
    for w in caught:
        print(f'{PROG}: warning: {what}{one_line(w.message)}', file=sys.stderr)
    return bag

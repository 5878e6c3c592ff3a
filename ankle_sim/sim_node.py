"""``sim_node``: the simulated prosthesis, publishing the topic contract at the sensor rate.

Samples come from :class:`ankle_sim.simulate.Simulator` a short chunk at a time; every chunk is
serialized at once (:func:`ankle_sim.sim_process.serialized_rows`) and its messages are published
as raw CDR bytes, so publishing a sample costs only the publish calls. Sample ``k`` carries the
header stamp ``t0 + stamp_k`` on the node clock (``t0`` = the node clock when publishing starts,
``START_LEAD_S`` after the start is decided; ``stamp_k`` = ``k / rate_hz`` plus the jitter
fault) and is published at its deadline ``t0 + k / rate_hz``: no drift.

In its own process (the ``sim_node`` console script, ``publish_thread=True``) a publishing
thread sleeps to each deadline on the monotonic clock (absolute deadlines: the time a publish
takes never shifts the next one) while a process of its own simulates and serializes the chunks
ahead (:mod:`ankle_sim.sim_process`: in a thread its numpy calls held the GIL and made the
publishing thread late) and a second thread receives them; ``summary()`` reports how late after
its deadline each sample went out. Under
``use_sim_time`` (the clock from ``/clock``), and when the node shares an executor with other
nodes of the process (the class's default: its readers there are served by the same executor,
which a thread would outpace), an rclpy timer on the node clock publishes instead. Either way a late wake-up catches up on the samples it
missed at most ``MAX_PER_TICK`` per period, so that a stall (a busy CPU) never turns into a
burst that overflows the readers' transport buffers. All topics use sensor-data QoS; Fast DDS
gets larger shared-memory buffers (:func:`ankle_estimator.ros.runtime.use_large_dds_buffers`).
``wait_for_subscribers`` holds the start until every topic has that many subscribers (then
``SETTLE_S`` more), so that a recorder started first gets sample 0; the node logs which topics
it waits for, and after ``wait_timeout_s`` without them it exits (code 1) with one line naming
the topics that still lack a subscriber.
"""
import sys
from dataclasses import dataclass

USAGE = """\
usage: sim_node [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE]]

Publishes a simulated ankle prosthesis on the topic contract (/imu, /grf, /knee/joint_states,
/emg and, if publish_truth, /ankle/ground_truth and /grf/ground_truth) at rate_hz, with header
stamps on the node clock and sensor-data QoS. Stops after duration_s (0 = until SIGINT/SIGTERM).

parameters (defaults in config/sim_node.yaml):
{params}
"""

CHUNK_S = 0.2           # simulated at once (the simulator's cost is mostly per chunk) [s]
MAX_PER_TICK = 3        # samples a late wake-up may publish: catch up in steps, never in a burst
CHUNKS_AHEAD = 2        # chunks kept ready for the publishing thread
START_LEAD_S = 0.05     # from the first chunk's simulation to t0: time to serialize it [s]
ON_TIME_NS = 1_000_000  # an IMU sample published within this of its deadline is on time [ns]
GIL_SWITCH_S = 0.0001   # the receiving thread yields the GIL to the publishing one this fast [s]
LATENESS_BIN_NS = 100_000   # resolution of the lateness histogram [ns]; last bin: >= 100 ms
SETTLE_S = 0.5          # after wait_for_subscribers is met, so that every reader has matched [s]
LINGER_S = 0.3          # after the last sample, before leaving the graph [s]
TASKS = ('walk', 'run', 'sit_to_stand')


@dataclass(frozen=True)
class Param:
    default: object
    help: str


PARAMS = {
    'rate_hz': Param(200.0, 'sample rate [Hz], (0, 1000]'),
    'task': Param('walk', 'walk | run | sit_to_stand'),
    'speed_kmh': Param(3.0, 'speed [km/h]: walk 0.5-6, run 7.2-18 (2-5 m/s); sit_to_stand ignores it'),
    'subject': Param(0, 'cohort index (0-12 = the paper cohort)'),
    'mass_kg': Param(0.0, 'body mass override [kg], 0 = the cohort value'),
    'height_m': Param(0.0, 'height override [m], 0 = the cohort value'),
    'duration_s': Param(0.0, 'stop after this many seconds, 0 = run until stopped'),
    'seed': Param(0, 'random seed of the trial (gait variability, noise, faults)'),
    'noise': Param(True, 'add sensor noise and gyro bias'),
    'noise_scale': Param(1.0, 'multiplies every noise standard deviation, >= 0'),
    'dropout_windows': Param([], 'force-sensor dropouts, flat [t0, t1, t0, t1, ...] [s from start]'),
    'random_dropouts': Param(0, 'extra dropouts at random times (needs duration_s > 0)'),
    'dropout_s': Param(1.0, 'length of each random dropout [s]'),
    'nan_rate': Param(0.0, 'fraction of samples with one sensor field NaN, [0, 1]'),
    'jitter_s': Param(0.0, 'standard deviation of header-stamp jitter [s]'),
    'publish_truth': Param(True, 'also publish /ankle/ground_truth and /grf/ground_truth'),
    'wait_for_subscribers': Param(0, 'start only when every topic has this many subscribers'),
    'wait_timeout_s': Param(30.0, 'give up (exit 1) after waiting this long for the subscribers '
                                  '[s], 0 = wait forever'),
}


class ParameterError(ValueError):
    """A parameter value outside what the node accepts (one line, names the parameter)."""


class SubscriberTimeout(RuntimeError):
    """``wait_for_subscribers`` not met within ``wait_timeout_s`` (one line, names the topics)."""


def usage() -> str:
    width = max(map(len, PARAMS)) + 2
    lines = [f'  {name:<{width}}{p.help} (default {p.default!r})' for name, p in PARAMS.items()]
    lines.append(f'  {"use_sim_time":<{width}}take the clock from /clock (default False)')
    return USAGE.format(params='\n'.join(lines))


# --- parameters -> simulator ----------------------------------------------------------------------
def _number(name, value, kind):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            kind is int and not isinstance(value, int)):
        raise ParameterError(f'parameter {name!r} must be {"an integer" if kind is int else "a number"},'
                             f' got {value!r}')
    return kind(value)


def _check(name, ok, value, allowed):
    if not ok:
        raise ParameterError(f'parameter {name!r} = {value!r} is invalid: allowed {allowed}')


def read_config(values: dict) -> dict:
    """Validated parameter values (``values``: name -> raw parameter value); ParameterError."""
    import math
    cfg = {}
    for name, spec in PARAMS.items():
        value = values.get(name, spec.default)
        if isinstance(spec.default, bool):
            _check(name, isinstance(value, bool), value, 'true or false')
        elif isinstance(spec.default, str):
            _check(name, isinstance(value, str), value, 'a string')
        elif isinstance(spec.default, list):
            value = [] if value is None else list(value)
            value = [_number(name, v, float) for v in value]
        else:
            value = _number(name, value, type(spec.default))
        cfg[name] = value
    finite = {k: v for k, v in cfg.items() if isinstance(v, float)}
    for name, value in finite.items():
        _check(name, math.isfinite(value), value, 'a finite number')
    _check('rate_hz', 0.0 < cfg['rate_hz'] <= 1000.0, cfg['rate_hz'], '0 < rate_hz <= 1000')
    _check('task', cfg['task'] in TASKS, cfg['task'], ', '.join(TASKS))
    _check('subject', cfg['subject'] >= 0, cfg['subject'], 'an index >= 0')
    _check('mass_kg', cfg['mass_kg'] == 0 or 20 <= cfg['mass_kg'] <= 200, cfg['mass_kg'],
           '0 (cohort value) or 20-200 kg')
    _check('height_m', cfg['height_m'] == 0 or 1.0 <= cfg['height_m'] <= 2.3, cfg['height_m'],
           '0 (cohort value) or 1.0-2.3 m')
    for name in ('duration_s', 'noise_scale', 'jitter_s', 'wait_timeout_s'):
        _check(name, cfg[name] >= 0, cfg[name], 'a number >= 0')
    _check('dropout_s', cfg['dropout_s'] > 0, cfg['dropout_s'], 'a number > 0')
    _check('nan_rate', 0 <= cfg['nan_rate'] <= 1, cfg['nan_rate'], '0 <= nan_rate <= 1')
    for name in ('random_dropouts', 'wait_for_subscribers'):
        _check(name, cfg[name] >= 0, cfg[name], 'an integer >= 0')
    w = cfg['dropout_windows']
    _check('dropout_windows', len(w) % 2 == 0 and all(a < b for a, b in zip(w[::2], w[1::2])), w,
           'pairs t0 < t1, flat: [t0, t1, t0, t1, ...]')
    _check('random_dropouts', cfg['random_dropouts'] == 0 or cfg['duration_s'] > 0,
           cfg['random_dropouts'], '0 unless duration_s > 0')
    return cfg


def make_simulator(cfg: dict):
    """The :class:`Simulator` of a validated config; ParameterError for values it rejects."""
    from dataclasses import fields, replace

    from ankle_sim.cohort import get_subject
    from ankle_sim.sensors import Faults, SensorNoise
    from ankle_sim.simulate import SPEED_LIMITS_KMH, Simulator

    if cfg['task'] in SPEED_LIMITS_KMH:
        lo, hi = SPEED_LIMITS_KMH[cfg['task']]
        _check('speed_kmh', lo <= cfg['speed_kmh'] <= hi, cfg['speed_kmh'],
               f'{lo:g}-{hi:g} km/h for {cfg["task"]}')
    subject = get_subject(cfg['subject'], mass_kg=cfg['mass_kg'] or None,
                          height_m=cfg['height_m'] or None)
    noise = SensorNoise(enabled=cfg['noise'])
    noise = replace(noise, **{f.name: getattr(noise, f.name) * cfg['noise_scale']
                              for f in fields(noise) if f.name.endswith('_std')})
    w = cfg['dropout_windows']
    faults = Faults(dropout_windows=list(zip(w[::2], w[1::2])), random_dropouts=cfg['random_dropouts'],
                    dropout_s=cfg['dropout_s'], nan_rate=cfg['nan_rate'], jitter_s=cfg['jitter_s'])
    try:
        return Simulator(subject, cfg['task'], cfg['speed_kmh'], cfg['rate_hz'], cfg['seed'],
                         noise, faults, duration_s=cfg['duration_s'] or None)
    except ValueError as err:
        raise ParameterError(str(err)) from None


# --- the node ------------------------------------------------------------------------------------
def sim_node_class():
    """SimNode, defined on first use so that ``--help`` needs no rclpy."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data

    import queue
    import threading
    import time

    import numpy as np

    from ankle_estimator import contract as c
    from ankle_estimator.ros.runtime import message_class
    from ankle_sim.sim_process import SimulationError, chunk_lengths, serialized_rows

    class SimNode(Node):
        """Publishes the contract from a Simulator; ``done`` turns True after ``duration_s``.
        ``publish_thread``: publish from a thread of its own on the system clock (see the
        module), else from an rclpy timer of the executor the node is added to."""

        def __init__(self, publish_thread: bool = False, **kwargs):
            super().__init__('sim_node', **kwargs)
            self._publish_thread = publish_thread
            dynamic = ParameterDescriptor(dynamic_typing=True)
            raw = {name: self.declare_parameter(name, spec.default, dynamic).value
                   for name, spec in PARAMS.items()}
            self.cfg = read_config(raw)
            self.sim = make_simulator(self.cfg)
            self.rate = self.cfg['rate_hz']
            duration = self.cfg['duration_s']
            self.total = round(duration * self.rate) if duration > 0 else None
            topics = c.SENSOR_TOPICS + (c.TRUTH_TOPICS if self.cfg['publish_truth'] else ())
            self.pubs = {t: self.create_publisher(message_class(c.TOPIC_TYPES[t]), t.lstrip('/'),
                                                  qos_profile_sensor_data) for t in topics}
            self.done = False
            self.k = 0                       # next sample to publish
            self.t0_ns = None
            self._lengths = chunk_lengths(self.rate, CHUNK_S, self.total)   # of the chunks to come
            self._chunk_start = self._chunk_end = 0   # samples of the current chunk
            self._queue = []                 # the current chunk: [(publish, position, rows)]
            self._chunks = None              # serialized chunks from the receiving thread
            self._threads = []               # receiving and publishing threads (system clock)
            self._process = None             # the simulating process (publishing thread only)
            if publish_thread and not self.get_parameter('use_sim_time').value:
                from ankle_sim.sim_process import SimulatingProcess
                self._process = SimulatingProcess(self.cfg, CHUNKS_AHEAD, CHUNK_S, self.total)
            else:                            # serialized here: build the serializers now
                serialized_rows(make_simulator(self.cfg).chunk(2), 0, True)
            self._deadline0 = None           # monotonic deadline of sample 0 [ns] (threads)
            self._lateness = [0] * 1001      # IMU publish after its deadline, LATENESS_BIN_NS bins
            self.on_time = 0                 # IMU samples published within ON_TIME_NS
            self.latest_ns = 0               # the latest an IMU sample went out [ns]
            self.late_ticks = 0
            self.max_behind = 0           # most samples a wake-up found due
            self._settle_until = None
            self._wait_started = None        # time.monotonic() of the first start poll [s]
            self._timer = None
            self.failure = None              # an exception raised in a callback ends the node
            self._start_poll = self.create_timer(0.02, self._guarded(self._try_start))

        def _guarded(self, callback):
            """``callback`` that records its exception and stops the node (executors only log it)."""
            def run():
                try:
                    callback()
                except Exception as err:   # noqa: BLE001 - re-raised by main()
                    self.failure, self.done = err, True
            return run

        # start: subscribers, settle time, a running clock
        def _missing_subscribers(self) -> list:
            """Topics with fewer than ``wait_for_subscribers`` subscribers, as 'topic (n of N)'."""
            need = self.cfg['wait_for_subscribers']
            return [f'{t} ({p.get_subscription_count()} of {need})' for t, p in self.pubs.items()
                    if p.get_subscription_count() < need]

        def _keep_waiting(self, missing: list) -> None:
            """Wait on for the subscribers of ``missing``: log what the node waits for (once);
            SubscriberTimeout after ``wait_timeout_s``."""
            import time
            if self._wait_started is None:
                self._wait_started = time.monotonic()
                timeout = self.cfg['wait_timeout_s']
                self.get_logger().info(
                    f'waiting for {self.cfg["wait_for_subscribers"]} subscriber(s) on each of '
                    f'{", ".join(self.pubs)}' + (f' (at most {timeout:g} s, wait_timeout_s)'
                                                 if timeout > 0 else ' (no timeout)'))
            timeout = self.cfg['wait_timeout_s']
            if timeout > 0 and time.monotonic() - self._wait_started > timeout:
                raise SubscriberTimeout(
                    f'no subscriber after {timeout:g} s on {", ".join(missing)}: start the reader '
                    'first, publish fewer topics (publish_truth:=false for a recorder with '
                    '--no-truth) or lower wait_for_subscribers')

        def _try_start(self) -> None:
            now = self.get_clock().now().nanoseconds
            need = self.cfg['wait_for_subscribers']
            missing = self._missing_subscribers() if need else []
            if missing:
                self._keep_waiting(missing)
                return
            if now == 0:
                return
            if self._settle_until is None:
                self._settle_until = now + (int(SETTLE_S * 1e9) if need else 0)
            if now < self._settle_until or not (self._process is None or self._process.ready()):
                return
            self._start_poll.cancel()
            self.destroy_timer(self._start_poll)
            self._chunks = queue.Queue(maxsize=CHUNKS_AHEAD)
            # before t0: the first strides take a while; simulated ahead, they never hold up
            # the first samples (the process has them ready: it serializes them from t0)
            ahead = [self._simulate() for _ in range(CHUNKS_AHEAD)] if self._process is None else []
            lead_ns = int(START_LEAD_S * 1e9)
            self.t0_ns = self.get_clock().now().nanoseconds + lead_ns
            deadline0 = time.monotonic_ns() + lead_ns      # t0 on the monotonic clock
            if self._process is None:
                self._make_current(self._serialize(ahead[0]))
                for chunk in ahead[1:]:
                    if chunk.n:
                        self._chunks.put(self._serialize(chunk))
            else:
                self._process.start(self.t0_ns)
                self._make_current(self._publishable(self._process.next_chunk()))
            task = self.cfg['task']
            speed = '' if task == 'sit_to_stand' else f' {self.cfg["speed_kmh"]:g} km/h'
            until = f'for {self.cfg["duration_s"]:g} s' if self.total else 'until stopped'
            self.get_logger().info(f'publishing {task}{speed}, subject {self.cfg["subject"]}, '
                                   f'{self.rate:g} Hz, {until}')
            if self.get_parameter('use_sim_time').value or not self._publish_thread:
                self._timer = self.create_timer(1.0 / self.rate, self._guarded(self._tick))
                return
            self._threads = [threading.Thread(target=self._guarded(target), name=name, daemon=True)
                             for target, name in ((self._receive_ahead, 'sim_node receive'),
                                                  (lambda: self._publish_loop(deadline0),
                                                   'sim_node publish'))]
            for thread in self._threads:
                thread.start()

        def _simulate(self):
            """The next chunk of samples (CHUNK_S long, cut at the end of duration_s; none after
            it)."""
            return self.sim.chunk(next(self._lengths, 0))

        def _serialize(self, chunk) -> tuple:
            """``chunk`` (stamped from t0) ready to publish (:meth:`_publishable`)."""
            return self._publishable(serialized_rows(chunk, self.t0_ns, self.cfg['publish_truth']))

        def _publishable(self, serialized: tuple) -> tuple:
            """``(n, [(publish, position, rows)])`` of a chunk's
            :func:`~ankle_sim.sim_process.serialized_rows`: per topic, ``position[i]`` is the row
            of sample ``i``'s message (-1: none). A few numpy calls per topic: the receiving
            thread leaves the GIL and the cores to the publishing one."""
            n, topic_rows = serialized
            out = []
            for topic, sample, rows in topic_rows:
                position = np.full(n, -1)
                position[sample] = np.arange(len(sample))
                out.append((self.pubs[topic].publish, position.tolist(), rows))
            return n, out

        def _make_current(self, chunk: tuple) -> None:
            """Make ``chunk`` (:meth:`_publishable`) the one being published."""
            n, self._queue = chunk
            self._chunk_start, self._chunk_end = self._chunk_end, self._chunk_end + n

        def _next_chunk(self) -> bool:
            """Make the next chunk current: from the queue (the receiving thread's, or one
            simulated before t0), else simulated here (timer, use_sim_time). False if the node
            ended (done) before the receiving thread delivered it."""
            if not (self._threads or not self._chunks.empty()):
                self._make_current(self._serialize(self._simulate()))
                return True
            while not self.done:
                try:
                    self._make_current(self._chunks.get(timeout=0.1))
                    return True
                except queue.Empty:
                    continue
            return False

        def _receive_ahead(self) -> None:
            """Receiving thread: keep CHUNKS_AHEAD chunks of the simulating process ready until
            its last (or the node's end)."""
            while not self.done:
                try:
                    serialized = self._process.next_chunk()
                except SimulationError:
                    if self.done:         # stop() ended the process
                        return
                    raise
                if serialized is None:
                    return
                chunk = self._publishable(serialized)
                while not self.done:
                    try:
                        self._chunks.put(chunk, timeout=0.1)
                        break
                    except queue.Full:
                        continue

        def _publish_due(self, elapsed_ns: int) -> bool:
            """Publish the samples due ``elapsed_ns`` after t0 (at most MAX_PER_TICK of them);
            True if more were due than that (still behind)."""
            due = int(elapsed_ns * self.rate // 1e9) + 1
            if self.total is not None:
                due = min(due, self.total)
            if due - self.k > 1:
                self.late_ticks += 1
                self.max_behind = max(self.max_behind, due - self.k)
            end = min(due, self.k + MAX_PER_TICK)
            while self.k < end:
                if self.k == self._chunk_end and not self._next_chunk():
                    break
                i = self.k - self._chunk_start
                for publish, position, rows in self._queue:
                    if position[i] >= 0:
                        publish(rows[position[i]].tobytes())
                if self._deadline0 is not None:
                    self._record_lateness(time.monotonic_ns() - self._deadline_ns(self.k))
                self.k += 1
            if self.total is not None and self.k >= self.total:
                self.done = True
            return end < due

        def _deadline_ns(self, k: int) -> int:
            """Monotonic deadline of sample ``k`` [ns]."""
            return self._deadline0 + round(k * 1e9 / self.rate)

        def _record_lateness(self, late_ns: int) -> None:
            self._lateness[min(max(late_ns, 0) // LATENESS_BIN_NS, len(self._lateness) - 1)] += 1
            self.on_time += late_ns <= ON_TIME_NS
            self.latest_ns = max(self.latest_ns, late_ns)

        def _publish_loop(self, deadline0: int) -> None:
            """Publishing thread: sleep to the next sample's deadline (when behind: one period
            after this wake-up), publish what is due, until the end."""
            self._deadline0 = deadline0
            period_ns = round(1e9 / self.rate)
            wake = deadline0
            while not self.done and self.context.ok():
                delay = wake - time.monotonic_ns()
                if delay > 0:
                    time.sleep(delay * 1e-9)
                now = time.monotonic_ns()
                behind = self._publish_due(now - deadline0)
                wake = now + period_ns if behind else self._deadline_ns(self.k)

        def _tick(self) -> None:
            """Timer tick (use_sim_time): publish what is due on the node clock."""
            self._publish_due(self.get_clock().now().nanoseconds - self.t0_ns)
            if self.done:
                self._timer.cancel()
            elif self.k == self._chunk_end:
                self._next_chunk()     # after publishing, so that the next tick is ready

        def stop(self) -> None:
            """End the publishing and receiving threads and the simulating process (done),
            waiting for them."""
            self.done = True
            if self._process is not None:
                self._process.close()
            for thread in self._threads:
                thread.join()

        def destroy_node(self):
            self.stop()
            super().destroy_node()

        def summary(self) -> str:
            text = (f'published {self.k} samples; {self.late_ticks} late wake-ups, at most '
                    f'{self.max_behind} samples behind')
            n = sum(self._lateness)
            if not n:
                return text
            cumulative = np.cumsum(self._lateness)
            p50, p99 = (LATENESS_BIN_NS * (1 + int(np.searchsorted(cumulative, q * n)))
                        for q in (0.5, 0.99))
            return (f'{text}; IMU published after its deadline: {100 * self.on_time / n:.2f} % '
                    f'within {ON_TIME_NS / 1e6:g} ms, p50 < {p50 / 1e6:.1f} ms, '
                    f'p99 < {p99 / 1e6:.1f} ms, max {self.latest_ns / 1e6:.1f} ms')

    return SimNode


def main(argv=None) -> int:
    """Console entry point; returns the exit code (0 ok, 1 no subscribers within wait_timeout_s
    or the simulating process failed, 2 bad arguments or parameters)."""
    args = sys.argv[1:] if argv is None else list(argv)
    ours = args[:args.index('--ros-args')] if '--ros-args' in args else args
    if '-h' in ours or '--help' in ours:
        print(usage())
        return 0
    if ours:
        print(f'sim_node: unexpected argument {ours[0]!r} (see --help)', file=sys.stderr)
        return 2
    import gc

    import rclpy

    from ankle_estimator.ros.runtime import init_ros, make_executor
    from ankle_sim.sim_process import SimulationError

    sys.setswitchinterval(GIL_SWITCH_S)
    stop = init_ros('sim_node', args, large_dds_buffers=True)
    if stop is None:
        return 2
    try:
        try:
            node = sim_node_class()(publish_thread=True)
        except ParameterError as err:
            print(f'sim_node: {err}', file=sys.stderr)
            return 2
        executor = make_executor(node)
        gc.freeze()      # what start-up made is never garbage: a full collection skips it
        while not (stop or node.done):
            executor.spin_once(timeout_sec=0.1)
        node.stop()
        if isinstance(node.failure, (SubscriberTimeout, SimulationError)):
            print(f'sim_node: {node.failure}', file=sys.stderr)
            node.destroy_node()
            return 1
        if node.failure is not None:
            raise node.failure
        node.get_logger().info(node.summary())
        _linger(executor)
        node.destroy_node()
        return 0
    finally:
        rclpy.try_shutdown()


def _linger(executor) -> None:
    """Keep serving the graph a moment so that readers get the last samples."""
    import time
    end = time.monotonic() + LINGER_S
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


if __name__ == '__main__':
    sys.exit(main())

"""hybrid_node: the real-time ROS 2 ankle estimator, one estimate per IMU sample.

A thin rclpy wrapper: messages are decoded by :mod:`ankle_estimator.ros.convert`, validated and
matched to IMU samples by :class:`ankle_estimator.core.sync.MeasurementAssembler`, and stepped
through the estimator that :func:`ankle_estimator.nodes.node_estimator.node_estimator` builds
(``input_case: auto``: the case switches with the sensors present). Parameters:
:mod:`ankle_estimator.nodes.params` (``hybrid_node --help`` prints them).

Subscribes (relative names, sensor-data QoS): ``imu``, ``grf``, ``knee/joint_states``, ``emg``
(only the sensors of the input case). Publishes (reliable): ``ankle/estimate``,
``grf/estimate``, ``ankle/estimate/covariance`` (see :mod:`ankle_estimator.ros.convert`),
``ankle/markers`` (visualization_msgs/MarkerArray) and ``/diagnostics``.

An IMU sample is held until the other sensors due at its stamp have arrived, at most
``max_wait_s``, then estimated and published with its own header stamp. No callback lets an
exception out: an unexpected one is logged once per kind, counted, the estimator reset and the
sample skipped; a non-finite estimate is never published (the estimator is reset instead).
"""
import functools
import math
import sys
import time
from typing import Dict, Optional, Tuple

import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import yaml

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float32MultiArray, Float64MultiArray
from visualization_msgs.msg import MarkerArray

from ankle_estimator.interface import estimate_is_finite, health_values, one_line
from ankle_estimator.ros.markers import LegGeometry
from ankle_estimator.nodes.params import (DEFAULTS, load_node_config, parameter_table,
                                         unknown_parameters)
from ankle_estimator.ros.runtime import init_ros, make_executor, spin_until_stopped
from ankle_estimator.ros.convert import (EstimateMessages, LegMarkers, diagnostic_array,
                                         read_float32_array, read_grf, read_imu,
                                         read_joint_state)
from ankle_estimator.core.sync import MeasurementAssembler, report_problems, report_rates, sensor_statuses
from ankle_estimator.nodes.node_estimator import node_estimator, pin_model_case
from ankle_estimator.nodes.timing import DurationStats, stamp_latency_ns

NODE_NAME = 'hybrid_node'
USAGE = """\
usage: hybrid_node [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]

Estimates the ankle angle, angular velocity, torque and vertical GRF once per IMU sample from
the contract's sensor topics. Parameters (defaults in config/hybrid_node.yaml). A params file's
top-level key must be the node's fully qualified name (`/left/other:` after -r __ns:=/left
-r __node:=other; a bare `other:` matches only in the root namespace) or a wildcard (`/**:`):

"""
# Sensor-data QoS (best effort, volatile) with a deeper queue: 0.2 s of a 1000 Hz topic, so that
# a short stall of the process (a busy machine) delays samples instead of losing them. Fast DDS
# keeps its default transport buffers here (unlike sim_node and the recorder): under a sustained
# overload old samples are dropped rather than queued for seconds, so the latency stays bounded.
SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST, depth=200)
OUTPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST, depth=50)
TOPICS = {'imu': 'imu', 'grf': 'grf', 'knee': 'knee/joint_states', 'emg': 'emg'}
MSG_TYPES = {'imu': Imu, 'grf': WrenchStamped, 'knee': JointState, 'emg': Float32MultiArray}
#: The decoders of the stamped sensor messages: raw CDR -> (sec, nanosec, values, frame_id).
_STAMPED_READERS = {'grf': read_grf, 'knee': read_joint_state}


class HybridNode(Node):
    """The estimator node. ``estimator``: use this object instead of building one from the
    parameters (tests). Raises ConfigError (bad parameter) or ValueError (bad model file)."""

    def __init__(self, estimator=None, node_name: str = NODE_NAME, **node_kwargs):
        super().__init__(node_name, automatically_declare_parameters_from_overrides=True,
                         **node_kwargs)
        for name, default in DEFAULTS.items():
            if not self.has_parameter(name):
                self.declare_parameter(name, default)
        values = {n: p.value for n, p in self.get_parameters_by_prefix('').items()}
        unknown = unknown_parameters(values)
        if unknown:
            self.get_logger().warning(f'ignoring unknown parameter(s): {", ".join(unknown)}')
        self.config = cfg = pin_model_case(load_node_config(values))
        self._estimator = (estimator if estimator is not None
                           else node_estimator(cfg, on_switch=self.get_logger().info))
        self._assembler = MeasurementAssembler(cfg.sync)
        self._sim_time = self.get_parameter('use_sim_time').value
        self._out = EstimateMessages()
        self._pub_joint = self.create_publisher(JointState, 'ankle/estimate', OUTPUT_QOS)
        self._pub_wrench = self.create_publisher(WrenchStamped, 'grf/estimate', OUTPUT_QOS)
        self._pub_cov = self.create_publisher(Float64MultiArray, 'ankle/estimate/covariance',
                                              OUTPUT_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # --- state and statistics
        self._pending = None              # IMU sample (read_imu) waiting for the sensors due
        self._pending_stamp = 0.0
        self._pending_arrival = 0.0
        self._last_estimate = None
        self._last_knee = None
        self._markers_at = 0              # estimates published when the markers last were
        self._last_imu_arrival = None     # time.monotonic() [s]
        self._published = self._skipped = self._nonfinite = self._time_jumps = 0
        self._errors = 0
        self._node_resets = 0             # resets the node did (time jump, NaN, exception)
        self._estimator_resets = 0        # the estimator's own re-initializations before those
        self._error_kinds = set()
        self._last_error = ''
        self._step_stats, self._step_cpu_stats = DurationStats(), DurationStats()
        self._proc_stats, self._lat_stats = DurationStats(), DurationStats()
        self._last_diagnostics = -math.inf
        self._rate_counts = {}
        self._rate_time = time.monotonic()
        # --- inputs, only the sensors the input case uses
        self.create_subscription(Imu, TOPICS['imu'], self._on_imu, SENSOR_QOS, raw=True)
        for sensor in cfg.sync.enabled:
            self.create_subscription(MSG_TYPES[sensor], TOPICS[sensor],
                                     functools.partial(self._on_sensor, sensor), SENSOR_QOS,
                                     raw=True)
        self._wait_timer = self.create_timer(max(cfg.max_wait_s, 1e-6), self._on_wait_timeout)
        self._wait_timer.cancel()
        self.create_timer(cfg.diagnostics_period_s, self._publish_diagnostics)
        if cfg.publish_markers:
            self._markers = LegMarkers(cfg.marker_frame_id,
                                       LegGeometry.from_height(cfg.body_height_m))
            self._pub_markers = self.create_publisher(MarkerArray, 'ankle/markers', 5)
            self.create_timer(1.0 / cfg.marker_rate_hz, self._publish_markers)
        self.get_logger().info(
            f'estimator {self._estimator.name}, input case {cfg.input_case} '
            f'(sensors imu, {", ".join(cfg.sync.enabled)}); '
            f'publishing {self.resolve_topic_name("ankle/estimate")}')

    # ------------------------------------------------------------------ inputs
    def _now(self) -> float:
        """Node time [s] to judge stamps by (system time, or /clock under use_sim_time)."""
        if self._sim_time:
            return self.get_clock().now().nanoseconds * 1e-9
        return time.time()

    def _on_imu(self, data: bytes):
        try:
            if self._pending is not None:
                self._process_pending()
            self._last_imu_arrival = time.monotonic()
            self._pending = sample = read_imu(data)
            self._pending_arrival = self._now()
            self._pending_stamp = sample[0] + sample[1] * 1e-9
            if self.config.max_wait_s <= 0.0 or self._assembler.is_complete(self._pending_stamp):
                self._process_pending()
            else:
                self._wait_timer.reset()
        except Exception as exc:   # noqa: BLE001 -- the node must survive any message
            self._failed('imu', exc)

    def _feed(self, sensor, stamp, values, frame_id):
        try:
            self._assembler.feed(sensor, stamp, values, frame_id, now=self._now())
            if self._pending is not None and self._assembler.is_complete(self._pending_stamp):
                self._process_pending()
        except Exception as exc:   # noqa: BLE001
            self._failed(sensor, exc)

    def _on_sensor(self, sensor: str, data: bytes):
        """A raw /grf, /knee/joint_states or /emg message: decode it, then fuse it. EMG has no
        header; the assembler stamps it by its arrival."""
        try:
            if sensor == 'emg':
                stamp, values, frame = None, read_float32_array(data), None
            else:
                sec, nanosec, values, frame = _STAMPED_READERS[sensor](data)
                stamp = sec + nanosec * 1e-9
        except Exception as exc:   # noqa: BLE001
            self._failed(sensor, exc)
            return
        self._feed(sensor, stamp, values, frame)

    def _on_wait_timeout(self):
        self._wait_timer.cancel()
        if self._pending is not None:
            try:
                self._process_pending()
            except Exception as exc:   # noqa: BLE001
                self._failed('imu', exc)

    # ------------------------------------------------------------------ one sample
    def _process_pending(self):
        """Estimate and publish the held IMU sample; an exception skips it (and resets)."""
        sample, self._pending = self._pending, None
        self._wait_timer.cancel()
        try:
            self._estimate_and_publish(*sample)
        except Exception as exc:   # noqa: BLE001
            self._skipped += 1
            self._failed('sample', exc)
            try:
                self._reset_estimator()
            except Exception as again:   # noqa: BLE001
                self._failed('reset', again)

    def _reset_estimator(self):
        """Reset the estimator, keeping the count of its own re-initializations."""
        self._node_resets += 1
        self._estimator_resets += int(health_values(self._estimator).get('resets', 0))
        self._estimator.reset()

    def _estimate_and_publish(self, sec: int, nanosec: int, gyro: float, acc: float, frame: str):
        t0 = time.perf_counter_ns()
        stamp = sec + nanosec * 1e-9
        m = self._assembler.on_imu(stamp, gyro, acc, frame, now=self._pending_arrival)
        if m is None:
            self._skipped += 1
            return
        if self._assembler.jumped:
            self._time_jumps += 1
            self._reset_estimator()
        if m.knee is not None:
            self._last_knee = m.knee
        c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
        est = self._estimator.step(m)
        t2, c2 = time.perf_counter_ns(), time.thread_time_ns()
        if not estimate_is_finite(est):
            self._nonfinite += 1
            self._skipped += 1
            self._reset_estimator()
            return
        out = self._out
        out.fill(est, sec, nanosec)
        self._pub_cov.publish(out.covariance)
        self._pub_joint.publish(out.joint)
        self._pub_wrench.publish(out.wrench)
        self._published += 1
        self._last_estimate = est
        t3 = time.perf_counter_ns()
        self._step_stats.record_ns(t2 - t1)
        self._step_cpu_stats.record_ns(c2 - c1)
        self._proc_stats.record_ns(t3 - t0)
        if not self._sim_time:
            self._lat_stats.record_ns(stamp_latency_ns(time.time_ns(), sec * 1_000_000_000 + nanosec,
                                                       self._assembler.imu_clock.offset))

    def warn_unmatched_params_files(self, params_files: Dict[str, dict]) -> None:
        """Warn about a ``--params-file`` ({path: its content}) with no section for this node
        (e.g. the key is ``hybrid_node:`` but the node was renamed with ``-r __node:=other``)."""
        fq_name = self.get_fully_qualified_name()     # a bare name matches in / only
        names = {fq_name, fq_name.lstrip('/')}
        for path, content in params_files.items():
            keys = list(content)
            if not any(k in names or '*' in k for k in map(str, keys)):
                self.get_logger().warning(
                    f'{path} has no section for node {fq_name} (keys: '
                    f'{", ".join(map(str, keys))}): its parameters are not applied; name the '
                    f'section {fq_name}: or /**:')

    def _failed(self, where: str, exc: Exception):
        """Count an unexpected exception; log it the first time its kind occurs."""
        self._errors += 1
        self._last_error = f'{where}: {type(exc).__name__}: {exc}'
        kind = (where, type(exc).__name__)
        if kind not in self._error_kinds:
            self._error_kinds.add(kind)
            self.get_logger().error(f'unexpected error, {where} skipped (logged once, counted in '
                                    f'diagnostics): {self._last_error}')

    # ------------------------------------------------------------------ outputs at lower rates
    def _publish_markers(self):
        """The leg drawing of the latest estimate, if there is a new one since the last."""
        if self._published == self._markers_at:
            return
        self._markers_at = self._published
        try:
            self._pub_markers.publish(self._markers.update(
                self._last_estimate, self._last_knee, self._out.joint.header.stamp))
        except Exception as exc:   # noqa: BLE001
            self._failed('markers', exc)

    def _publish_diagnostics(self):
        now = time.monotonic()
        if now - self._last_diagnostics < 0.5 * self.config.diagnostics_period_s:
            return                 # a timer that fires in a burst after a stall
        self._last_diagnostics = now
        try:
            self._pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(),
                                                    self._diagnostic_statuses(), self.get_name()))
        except Exception as exc:   # noqa: BLE001
            self._failed('diagnostics', exc)

    def _diagnostic_statuses(self):
        cfg, asm = self.config, self._assembler
        now = time.monotonic()
        elapsed = max(now - self._rate_time, 1e-9)
        report = asm.report()
        rates, self._rate_counts = report_rates(report, self._published, self._rate_counts, elapsed)
        self._rate_time = now
        name = self.get_name()
        imu_silent = (self._last_imu_arrival is None
                      or now - self._last_imu_arrival > cfg.imu_timeout_s)
        values = {'estimator': self._estimator.name, 'input_case': cfg.input_case,
                  'estimate_rate_hz': rates['estimates'], 'estimates_published': self._published,
                  'samples_skipped': self._skipped, 'nonfinite_estimates': self._nonfinite,
                  'time_jumps': self._time_jumps, 'callback_errors': self._errors,
                  'last_error': self._last_error}
        health = health_values(self._estimator)
        values['filter_resets'] = (self._node_resets + self._estimator_resets
                                   + int(health.get('resets', 0)))
        values.update({f'estimator.{k}': v for k, v in health.items()})
        values.update(self._step_stats.roll('compute'))
        values.update(self._step_cpu_stats.roll('compute_cpu'))
        values.update(self._proc_stats.roll('processing'))
        if not self._sim_time:
            values.update(self._lat_stats.roll('latency'))
        problems = []
        if imu_silent:
            problems.append('no IMU' if self._last_imu_arrival is None
                            else f'IMU silent for {now - self._last_imu_arrival:.2f} s')
        problems += report_problems(report)
        if self._errors:
            problems.append(f'{self._errors} callback errors')
        level = 'error' if imu_silent else ('warn' if problems else 'ok')
        return [(f'{name}: estimator', level, '; '.join(problems) or 'ok', values)] + sensor_statuses(
            name, report, rates, imu_timed_out=imu_silent and self._last_imu_arrival is not None)


def read_params_files(args) -> Tuple[Dict[str, dict], Optional[str]]:
    """The ``--params-file`` s in ``args``, parsed ({path: mapping}), and None; or ({}, one line
    naming the first that is missing or not a YAML mapping)."""
    files = {}
    for flag, path in zip(args, args[1:]):
        if flag != '--params-file':
            continue
        try:
            with open(path, encoding='utf-8') as f:
                content = yaml.safe_load(f)
        except OSError as exc:
            return {}, f'--params-file {path}: {exc.strerror}'
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            return {}, f'--params-file {path}: not valid YAML: {one_line(exc)}'
        if not isinstance(content, dict):
            return {}, f'--params-file {path}: expected a mapping of node names to ros__parameters'
        files[path] = content
    return files, None


def main(argv=None) -> int:
    """Console entry point: 0 after SIGINT/SIGTERM, 2 for a bad parameter, argument or model."""
    args = sys.argv[1:] if argv is None else list(argv)
    ours = args[:args.index('--ros-args')] if '--ros-args' in args else args
    if '-h' in ours or '--help' in ours:
        print(USAGE + parameter_table())
        return 0
    if ours:
        print(f'{NODE_NAME}: unexpected argument {ours[0]!r} (see --help)', file=sys.stderr)
        return 2
    params_files, problem = read_params_files(args)
    if problem:
        print(f'{NODE_NAME}: {problem}', file=sys.stderr)
        return 2
    stop = init_ros(NODE_NAME, args)
    if stop is None:
        return 2
    try:
        try:
            node = HybridNode()
        except (ValueError, OSError) as exc:     # ConfigError, ModelError, unreadable files
            print(f'{NODE_NAME}: {one_line(exc)}', file=sys.stderr)
            return 2
        except Exception as exc:   # noqa: BLE001
            if type(exc).__module__.startswith('rclpy'):   # rclpy's own parameter errors
                print(f'{NODE_NAME}: {one_line(exc)}', file=sys.stderr)
                return 2
            raise
        node.warn_unmatched_params_files(params_files)
        return spin_until_stopped(make_executor(node, kind=node.config.executor), node, stop)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())

"""Small rclpy helpers shared by sim_node, hybrid_node and ankle_record (start-up with signal
handling, message classes, executor, QoS, Fast DDS buffers)."""
import importlib
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import List, Optional

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from ankle_estimator.interface import one_line


def init_ros(prog: str, ros_args: List[str], large_dds_buffers: bool = False) -> Optional[list]:
    """``rclpy.init`` for the console script ``prog`` with the ROS arguments ``ros_args``.

    rclpy's own signal handlers are left out: SIGINT and SIGTERM append True to the returned
    list instead, for the script's spin loop to stop on, so that it can shut down cleanly (and
    exit 0). Bad ROS arguments print one line ``prog: bad ROS arguments: ...`` and return None.
    ``large_dds_buffers``: see :func:`use_large_dds_buffers`.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    try:
        if large_dds_buffers:
            use_large_dds_buffers()
        rclpy.init(args=[prog] + list(ros_args), signal_handler_options=SignalHandlerOptions.NO)
    except Exception as err:   # noqa: BLE001 - rcl's argument errors have no common base class
        print(f'{prog}: bad ROS arguments: {one_line(err)}', file=sys.stderr)
        return None
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    return stop


def spin_until_stopped(executor, node, stop: list, farewell=None) -> int:
    """Spin ``executor`` until ``stop`` (from :func:`init_ros`) is set, call ``farewell()`` (if
    given: the node's last words), then shut the executor down and destroy ``node``; returns 0,
    the exit code of a clean stop."""
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    if farewell is not None:
        farewell()
    executor.shutdown()
    node.destroy_node()
    return 0


def message_class(msgtype: str):
    """The rclpy message class of ``'pkg/msg/Name'`` (e.g. ``sensor_msgs/msg/Imu``)."""
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def make_executor(*nodes, kind: str = 'events', context=None):
    """An executor with ``nodes`` added: rclpy's EventsExecutor for ``kind='events'`` (about 3x
    less overhead per message; drive it with ``spin_once``: its ``spin`` in these wheels
    busy-waits without timers or signal handlers), the SingleThreadedExecutor for 'single' or
    when this rclpy has no EventsExecutor."""
    executor = None
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor(context=context)
        except ImportError:   # pragma: no cover - rclpy older than Jazzy
            pass
    if executor is None:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor


def _duration(d) -> QosTime:
    ns = d.nanoseconds
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def rosbags_qos(profile) -> Qos:
    """An rclpy QoSProfile (e.g. a publisher's, from graph discovery) as rosbags records it."""
    def enum(cls, policy):
        return cls.__members__.get(policy.name.upper(), cls.UNKNOWN)
    return Qos(enum(QosHistory, profile.history), int(profile.depth),
               enum(QosReliability, profile.reliability), enum(QosDurability, profile.durability),
               _duration(profile.deadline), _duration(profile.lifespan),
               enum(QosLiveliness, profile.liveliness), _duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


# Fast DDS' default shared-memory transport buffers about 0.1 s of a 1000 Hz, 6-topic stream
# (512 queued messages per reader process, a 512 KiB payload segment per writer process): a
# reader descheduled for longer on a busy machine loses best-effort samples. These buffer 2-3 s
# (measured: a recorder stopped for 0.4 s lost 659 of 6000 samples with the defaults, none with
# these, and both sides need them). UDPv4 stays available for other hosts.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ankle_shm</transport_id>
        <type>SHM</type>
        <segment_size>8388608</segment_size>
        <port_queue_capacity>16384</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>ankle_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ankle_estimator_high_rate" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ankle_shm</transport_id>
          <transport_id>ankle_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def use_large_dds_buffers() -> None:
    """Before ``rclpy.init``: give Fast DDS the larger buffers of :data:`FASTDDS_PROFILE`.

    Does nothing when the user chose a Fast DDS profile (``FASTDDS_DEFAULT_PROFILES_FILE``) or
    another RMW than rmw_fastrtps_cpp.
    """
    if os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE') or \
            os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return
    path = Path(tempfile.gettempdir()) / f'ankle_estimator_fastdds_{os.getuid()}.xml'
    if not path.is_file() or path.read_text() != FASTDDS_PROFILE:
        tmp = path.with_suffix(f'.{os.getpid()}.tmp')
        tmp.write_text(FASTDDS_PROFILE)
        tmp.replace(path)
    os.environ['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)

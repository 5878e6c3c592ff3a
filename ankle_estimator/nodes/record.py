"""``ankle_record BAG``: record the topic contract to a rosbag2 MCAP bag, as ``ros2 bag record``.

Subscribes to the contract's sensor and ground-truth topics (under ``--namespace``) plus any
``--topics`` (their type is taken from the graph once they appear), raw (the CDR bytes as they
came, no re-serialization) with a best-effort, volatile, deep-history QoS that matches
sensor-data and reliable publishers alike. Every message is written as it arrives, logged at
the node clock's time of arrival (``use_sim_time`` follows ``/clock``); each topic is recorded
with the QoS profiles its publishers offer. The bag is written as ``BAG.partial/BAG`` and renamed
to ``BAG`` once complete, on Ctrl-C, SIGTERM or after ``--duration``: a ``BAG`` folder is always
a finished bag, a leftover ``BAG.partial`` an interrupted one.
"""
import argparse
import shutil
import signal
import sys
import time
from pathlib import Path

from ankle_estimator.io.remap import add_remap_argument, parse_remaps

DEPTH = 1000            # subscriber history: 1 s at 1000 Hz before an unserved reader drops
DISCOVERY_S = 0.2       # how often to look for the types of --topics
DRAIN_S = 0.2           # spin this long after a stop request for messages already received


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog='ankle_record', description='Record the ankle_estimator topic contract to a rosbag2 '
        'MCAP bag (metadata version 9). Stops on Ctrl-C, SIGTERM or after --duration.',
        epilog='ROS arguments (e.g. --ros-args -p use_sim_time:=true) go after --ros-args. '
        'Exit codes: 0 recorded, 1 nothing recorded (the empty bag is still written), 2 bad '
        'arguments or output.')
    parser.add_argument('bag', metavar='BAG', help='bag folder to create (must not exist)')
    parser.add_argument('--duration', type=float, metavar='S', help='stop after S seconds')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='extra topics to record as well (any message type)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='record the contract topics under this namespace (/NS/imu, ...)')
    parser.add_argument('--no-truth', action='store_true', help='leave out the ground-truth topics')
    add_remap_argument(parser)
    args = parser.parse_args(argv)
    try:
        args.remap = parse_remaps(args.remap)
    except ValueError as err:
        parser.error(str(err))
    if args.duration is not None and not args.duration > 0:
        parser.error(f'--duration must be > 0, got {args.duration}')
    return args


def bad_topic(args) -> str:
    """One line naming the first topic to record (contract topics under ``--namespace``,
    ``--topics``) that is not a valid ROS topic name, or ''."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name

    from ankle_estimator import contract as c
    from ankle_estimator.io.bags import topic_name
    named = [('--namespace', topic_name(t, args.namespace)) for t in c.SENSOR_TOPICS]
    for option, topic in named + [('--topics', t) for t in args.topics]:
        try:
            validate_topic_name(topic)
        except InvalidTopicNameException:
            return (f'{option}: {topic!r} is not a valid ROS topic name (letters, digits, _ '
                    'and / only, not starting with a digit)')
    return ''


def recorder_class():
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ankle_estimator import contract as c
    from ankle_estimator.io.bags import topic_name
    from ankle_estimator.ros.runtime import message_class, rosbags_qos

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                     reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.VOLATILE)

    class Recorder(Node):
        """Writes every message of its topics to ``writer`` (a :class:`StreamWriter`)."""

        def __init__(self, writer, namespace='', truth=True, extra=(), remap=None, **kwargs):
            super().__init__('ankle_record', **kwargs)
            self.writer = writer
            contract = c.SENSOR_TOPICS + (c.TRUTH_TOPICS if truth else ())
            remap = remap or {}
            # subscribed topic -> the name it is recorded under (the contract's, for remapped ones)
            self.bag_names = {remap.get(t, topic_name(t, namespace)): topic_name(t, namespace)
                              for t in contract}
            self.types = {topic: c.TOPIC_TYPES[t] for t, topic in
                          zip(contract, self.bag_names)}
            self.pending = [t for t in extra if t not in self.types]   # types still unknown
            self.failure = None              # an exception raised while writing ends the recording
            self.subs = [self._subscribe(t, m) for t, m in self.types.items()]
            self._clock = self.get_clock()
            if self.pending:
                self._discovery = self.create_timer(DISCOVERY_S, self._discover)

        def _subscribe(self, topic: str, msgtype: str):
            name = self.bag_names.get(topic, topic)

            def on_message(data, topic=topic, name=name):
                try:
                    if name not in self.writer.connections:
                        offered = [rosbags_qos(info.qos_profile)
                                   for info in self.get_publishers_info_by_topic(topic)]
                        self.writer.add_topic(name, msgtype, offered)
                    self.writer.write(name, self._clock.now().nanoseconds, data)
                except Exception as err:   # noqa: BLE001 - executors only log it; main() raises
                    self.failure = self.failure or err
            return self.create_subscription(message_class(msgtype), topic, on_message, qos, raw=True)

        def _discover(self) -> None:
            known = dict(self.get_topic_names_and_types())
            for topic in list(self.pending):
                if known.get(topic):
                    self.types[topic] = known[topic][0]
                    self.subs.append(self._subscribe(topic, known[topic][0]))
                    self.pending.remove(topic)
                    self.get_logger().info(f'recording {topic} ({known[topic][0]})')
            if not self.pending:
                self._discovery.cancel()

    return Recorder


def main(argv=None) -> int:
    """Console entry point; returns the exit code (0 ok, 1 nothing recorded, 2 bad arguments)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    args = parse_args(argv[:len(argv) - len(ros_args)])

    import rclpy

    from ankle_estimator.io.bags import BagError, StreamWriter
    from ankle_estimator.ros.runtime import init_ros, make_executor

    if Path(args.bag).exists():
        print(f'ankle_record: {args.bag}: exists already, not overwriting', file=sys.stderr)
        return 2
    problem = bad_topic(args)
    if problem:
        print(f'ankle_record: {problem}', file=sys.stderr)
        return 2
    stop = init_ros('ankle_record', ros_args, large_dds_buffers=True)
    if stop is None:
        return 2
    try:
        writer = StreamWriter(args.bag)
    except (BagError, OSError) as err:
        rclpy.try_shutdown()
        print(f'ankle_record: {err}', file=sys.stderr)
        return 2
    try:
        node = recorder_class()(writer, args.namespace, not args.no_truth, args.topics,
                                args.remap)
        executor = make_executor(node)
        node.get_logger().info(f'recording {", ".join(node.types)} to {writer.path}')
        end = None if args.duration is None else time.monotonic() + args.duration
        while not stop and node.failure is None and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.05)
        if node.failure is not None:
            raise node.failure
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)   # finish the bag whatever comes now
        drain_end = time.monotonic() + DRAIN_S
        while time.monotonic() < drain_end:
            executor.spin_once(timeout_sec=0.02)
        node.destroy_node()
        path = writer.close()
        print(f'ankle_record: wrote {writer.count} messages on {len(writer.connections)} topics '
              f'to {path}', flush=True)
        if writer.count == 0:
            print(f'ankle_record: warning: recorded nothing: no message on '
                  f'{", ".join(node.types)}; check the topic names, --namespace and that the '
                  f'publishers run (same ROS_DOMAIN_ID)', file=sys.stderr)
            return 1
        return 0
    except BaseException:
        writer.abort()
        if writer.count == 0:      # nothing recorded: leave no BAG.partial to refuse the next try
            shutil.rmtree(writer.partial, ignore_errors=True)
        raise
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())

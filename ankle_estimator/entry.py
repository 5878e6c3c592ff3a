"""The console scripts' entry points: each imports its tool and runs its ``main``, so that a
Ctrl-C while the tool is still starting (importing rclpy, numpy, torch: the first ~0.3 s,
before the tool's own handling of SIGINT is in place) ends it with one line instead of a
KeyboardInterrupt traceback, with the tool's exit code for SIGINT (0 for the nodes, which exit
0 on SIGINT; 130 for the others)."""
import sys
from contextlib import contextmanager


@contextmanager
def _quiet_interrupt(prog: str, code: int):
    try:
        yield
    except KeyboardInterrupt:
        print(f'{prog}: interrupted', file=sys.stderr)
        raise SystemExit(code) from None


def hybrid_node() -> int:
    with _quiet_interrupt('hybrid_node', 0):
        from ankle_estimator.nodes.hybrid_node import main
        return main()


def sim_node() -> int:
    with _quiet_interrupt('sim_node', 0):
        from ankle_sim.sim_node import main
        return main()


def imu_adapter_node() -> int:
    with _quiet_interrupt('imu_adapter_node', 0):
        from ankle_estimator.nodes.imu_adapter_node import main
        return main()


def ankle_record() -> int:
    with _quiet_interrupt('ankle_record', 130):
        from ankle_estimator.nodes.record import main
        return main()


def ankle_replay() -> int:
    with _quiet_interrupt('ankle_replay', 130):
        from ankle_estimator.replay.cli import main
        return main()


def ankle_imu_adapt() -> int:
    with _quiet_interrupt('ankle_imu_adapt', 130):
        from ankle_estimator.replay.imu_adapt import main
        return main()


def ankle_eval() -> int:
    with _quiet_interrupt('ankle_eval', 130):
        from ankle_estimator.evaluation.evaluate import main
        return main()


def ankle_calibrate() -> int:
    with _quiet_interrupt('ankle_calibrate', 130):
        from ankle_estimator.replay.calibrate import main
        return main()

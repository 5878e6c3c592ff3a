"""The console scripts' entry points: each imports its tool and runs its ``main``, so that a
Ctrl-C while the tool is still starting (importing rclpy, numpy, torch: the first ~0.3 s,
before the tool's own handling of SIGINT is in place) ends it with one line instead of a
KeyboardInterrupt traceback, with the tool's exit code for SIGINT (0 for the nodes, which exit
0 on SIGINT; 130 for the others).

While the tool's modules import, a SIGINT is only noted and acted on once the import is done:
raised inside an extension module's import, a KeyboardInterrupt can come out as an ImportError
(numpy: "PyCapsule_Import could not import module datetime"), and a library that imports an
optional dependency under ``except ImportError`` then carries on as if nothing had happened.
A SIGINT that was ignored when the tool started (a background job, ``nohup``) stays ignored.

``ankle_replay`` runs numpy's BLAS on one thread (``OPENBLAS_NUM_THREADS=1`` unless set): its
matrices are a few states wide, and the worker threads OpenBLAS starts for them spun on the other
core after every call, about 3 % of the replay's CPU (bench/bench_replay.py)."""
import importlib
import os
import signal
import sys


def _import_deferring_sigint(module: str):
    """Import ``module``; a SIGINT meanwhile raises KeyboardInterrupt after the import."""
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return importlib.import_module(module)
    received = []
    signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        tool = importlib.import_module(module)
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if received:
        raise KeyboardInterrupt
    return tool


def _entry(prog: str, module: str, interrupted_code: int, one_blas_thread: bool = False):
    """The entry point of tool ``prog``: import ``module`` and return its ``main()``."""
    def run() -> int:
        if one_blas_thread:             # before numpy is imported
            os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
        try:
            return _import_deferring_sigint(module).main()
        except KeyboardInterrupt:
            print(f'{prog}: interrupted', file=sys.stderr)
            raise SystemExit(interrupted_code) from None
    run.__name__ = prog
    return run


hybrid_node = _entry('hybrid_node', 'ankle_estimator.nodes.hybrid_node', 0)
sim_node = _entry('sim_node', 'ankle_sim.sim_node', 0)
imu_adapter_node = _entry('imu_adapter_node', 'ankle_estimator.nodes.imu_adapter_node', 0)
ankle_record = _entry('ankle_record', 'ankle_estimator.nodes.record', 130)
ankle_replay = _entry('ankle_replay', 'ankle_estimator.replay.cli', 130, one_blas_thread=True)
ankle_imu_adapt = _entry('ankle_imu_adapt', 'ankle_estimator.replay.imu_adapt', 130)
ankle_eval = _entry('ankle_eval', 'ankle_estimator.evaluation.evaluate', 130)
ankle_calibrate = _entry('ankle_calibrate', 'ankle_estimator.replay.calibrate', 130)

"""sim_node's simulating process: the chunks ahead, simulated and serialized outside the node.

Simulating a chunk runs numpy and scipy calls of a millisecond and more that hold the GIL. In a
thread of the publishing process they made its publishing thread late: at 1 kHz for 30 s,
98.0-99.2 % of the IMU samples went out within 1 ms of their deadline against 99.96 % with the
whole run simulated before the start (same machine, same minutes). In a process of its own the
simulation costs the publishing thread nothing but receiving the finished chunks, provided numpy's
BLAS there runs on one thread (``ONE_THREAD``): its worker threads spin on every core after a
call, and with them the sample after each chunk's receipt was late by 1.4 ms.

:class:`SimulatingProcess` (the node's side) starts ``python -m ankle_sim.sim_process`` (a new
interpreter: neither a fork of a process whose DDS threads are running nor multiprocessing's
spawn, which would run the caller's main script again) and talks to it by pickles over its stdin
and stdout. The child (:func:`main`) reads its arguments, simulates ``CHUNKS_AHEAD`` chunks,
says it is ready, waits for the start time ``t0`` [ns] on the node clock, then sends every chunk
serialized (:func:`serialized_rows`), in order, until ``total`` samples (or forever); the pipe's
buffer and the node's bounded queue hold it back to a few chunks ahead. The samples are those of
the in-process simulation exactly: the same Simulator, chunk by chunk of the same lengths.
The child ignores SIGINT (a Ctrl-C reaches the whole process group; the node decides when to
stop) and ends when the node closes it or goes away.
"""
import itertools
import os
import pickle
import select
import signal
import subprocess
import sys

class SimulationError(RuntimeError):
    """The simulating process failed or ended before its last chunk (one line)."""


ONE_THREAD = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


def chunk_lengths(rate_hz: float, chunk_s: float, total=None):
    """Lengths of the successive chunks [samples]: ``chunk_s`` each, the last cut at ``total``
    (None: forever)."""
    n = max(1, round(chunk_s * rate_hz))
    done = 0
    while total is None or done < total:
        step = n if total is None else min(n, total - done)
        done += step
        yield step


def serialized_rows(chunk, start_ns: int, truth: bool) -> tuple:
    """``(n, [(topic, sample, rows)])`` of a simulated chunk of ``n`` samples: per topic its
    messages' sample indices in the chunk and their CDR bytes, one message per row (uint8
    array); :func:`ankle_estimator.io.messages.trial_rows` with header stamps from ``start_ns``."""
    from ankle_estimator.io.messages import trial_rows
    return chunk.n, [(r.topic, r.sample, r.rows) for r in trial_rows(chunk, start_ns, truth=truth)]


def main() -> int:
    """The child: see the module."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr               # a stray print must not break the pickles

    def send(kind, value):
        pickle.dump((kind, value), sink, protocol=pickle.HIGHEST_PROTOCOL)
        sink.flush()

    try:
        cfg, chunks_ahead, chunk_s, total = pickle.load(source)
        from ankle_sim.sim_node import make_simulator
        sim = make_simulator(cfg)
        lengths = chunk_lengths(cfg['rate_hz'], chunk_s, total)
        ahead = [sim.chunk(n) for n in itertools.islice(lengths, chunks_ahead)]
        serialized_rows(make_simulator(cfg).chunk(2), 0, True)   # warm-up: build the serializers
        send('ready', None)
        start_ns = pickle.load(source)
        for chunk in itertools.chain(ahead, (sim.chunk(n) for n in lengths)):
            send('chunk', serialized_rows(chunk, start_ns, cfg['publish_truth']))
        send('end', None)
    except (EOFError, OSError):           # the node closed its end or went away
        return 0
    except Exception as err:              # noqa: BLE001 - reported to the node, which ends
        send('error', f'{type(err).__name__}: {err}')
        return 1
    return 0


def _child_environment() -> dict:
    """This process's environment, BLAS on ONE_THREAD, and the packages first on the path from
    where this process imported them (the child runs the same code, whatever the install)."""
    import ankle_estimator
    import ankle_sim
    roots = [os.path.dirname(os.path.dirname(os.path.abspath(m.__file__)))
             for m in (ankle_sim, ankle_estimator)]
    path = os.pathsep.join(dict.fromkeys(roots + [p for p in [os.environ.get('PYTHONPATH')] if p]))
    return {**os.environ, **ONE_THREAD, 'PYTHONPATH': path}


class SimulatingProcess:
    """The node's handle on the simulating process (see the module); ``total`` samples or
    None for no end."""

    def __init__(self, cfg: dict, chunks_ahead: int, chunk_s: float, total=None):
        self._process = subprocess.Popen([sys.executable, '-m', 'ankle_sim.sim_process'],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         env=_child_environment())
        self._send((dict(cfg), chunks_ahead, chunk_s, total))
        self._ready = False

    def _send(self, value) -> None:
        pickle.dump(value, self._process.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self._process.stdin.flush()

    def ready(self) -> bool:
        """True once the child has its first chunks (never blocks)."""
        if not self._ready and select.select([self._process.stdout], [], [], 0)[0]:
            self._ready = self._receive() == 'ready'
        return self._ready

    def start(self, start_ns: int) -> None:
        """Begin sending chunks, stamped from ``start_ns`` [ns, node clock]."""
        self._send(int(start_ns))

    def next_chunk(self):
        """The next chunk's :func:`serialized_rows`, waiting for it; None after the last."""
        return self._receive()

    def _receive(self):
        try:
            kind, value = pickle.load(self._process.stdout)
        except (EOFError, OSError, ValueError, pickle.UnpicklingError):   # ValueError: closed
            raise SimulationError('the simulating process ended unexpectedly '
                                  f'(exit code {self._process.poll()})') from None
        if kind == 'error':
            raise SimulationError(f'the simulating process failed: {value}')
        return kind if kind == 'ready' else value

    def close(self) -> None:
        """End the child (at once: what it has not sent is not needed) and wait for it; a
        :meth:`next_chunk` waiting meanwhile raises SimulationError."""
        if self._process.poll() is None:
            self._process.terminate()
        try:
            self._process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        for pipe in (self._process.stdin, self._process.stdout):
            try:
                pipe.close()
            except OSError:            # stdin's unsent rest: the child is gone
                pass


if __name__ == '__main__':
    sys.exit(main())

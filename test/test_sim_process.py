"""sim_node's simulating process (ankle_sim.sim_process): the chunks it sends are the in-process
simulation's, in order, to the last; its failures reach the node as one-line errors. No ROS."""
import itertools
import os
import signal
import time

import numpy as np
import pytest

from ankle_sim.sim_node import make_simulator, read_config
from ankle_sim.sim_process import (SimulatingProcess, SimulationError, chunk_lengths,
                                  serialized_rows)

START_NS = 1_700_000_000_123_456_789


def wait_ready(process, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while not process.ready():
        assert time.monotonic() < end, 'the simulating process never got ready'
        time.sleep(0.01)


def test_chunk_lengths_cut_the_last_chunk_at_the_total():
    assert list(chunk_lengths(1000.0, 0.2, 450)) == [200, 200, 50]
    assert list(chunk_lengths(200.0, 0.2, 80)) == [40, 40]
    assert list(itertools.islice(chunk_lengths(200.0, 0.2), 3)) == [40, 40, 40]


def test_chunks_are_the_in_process_simulation_to_the_last_sample():
    cfg = read_config({'rate_hz': 200.0, 'duration_s': 0.5, 'seed': 3, 'jitter_s': 1e-4,
                       'dropout_windows': [0.1, 0.3]})
    total = 100
    process = SimulatingProcess(cfg, 2, 0.2, total)
    try:
        wait_ready(process)
        process.start(START_NS)
        received = []
        while (chunk := process.next_chunk()) is not None:
            received.append(chunk)
    finally:
        process.close()
    sim = make_simulator(cfg)
    expected = [serialized_rows(sim.chunk(n), START_NS, True) for n in chunk_lengths(200.0, 0.2, total)]
    assert [n for n, _ in received] == [40, 40, 20] == [n for n, _ in expected]
    for (_, got), (_, want) in zip(received, expected):
        assert [t for t, _, _ in got] == [t for t, _, _ in want]
        for (_, s1, r1), (_, s2, r2) in zip(got, want):
            assert np.array_equal(s1, s2) and np.array_equal(r1, r2)
    grf = [rows for _, topics in received for topic, _, rows in topics if topic == '/grf']
    assert sum(len(r) for r in grf) < total         # the dropout window holds back /grf


def test_a_failing_simulation_is_one_line_for_the_node():
    cfg = read_config({'rate_hz': 200.0})
    cfg['speed_kmh'] = 99.0                        # past read_config: the simulator refuses it
    process = SimulatingProcess(cfg, 2, 0.2)
    try:
        with pytest.raises(SimulationError, match=r"^the simulating process failed: ParameterError: "
                                               r"parameter 'speed_kmh' = 99.0 is invalid") as err:
            wait_ready(process)
        assert '\n' not in str(err.value)
    finally:
        process.close()


def test_it_ignores_sigint_and_close_ends_it():
    """A Ctrl-C reaches the whole process group: the node decides when the child ends."""
    process = SimulatingProcess(read_config({'rate_hz': 200.0}), 2, 0.2)
    try:
        wait_ready(process)
        os.kill(process._process.pid, signal.SIGINT)
        time.sleep(0.3)
        assert process._process.poll() is None
        process.start(START_NS)
        n, topics = process.next_chunk()
        assert n == 40 and topics
    finally:
        process.close()
    assert process._process.poll() is not None
    with pytest.raises(SimulationError, match='^the simulating process ended unexpectedly'):
        while True:
            process.next_chunk()

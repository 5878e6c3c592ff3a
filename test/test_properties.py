"""Issue 6, property-based: random message sequences through what the node and replay run per
message (:class:`~ankle_estimator.core.sync.MeasurementAssembler`, then the estimator, reset when the
assembler starts a new timeline) for each estimator: kf, ekf, ukf, lstm, hybrid.

Two kinds of sequences: a real walk's messages with random faults laid over it (gaps,
reordering, duplicates, backward and forward time jumps, bursts at 10x the rate, NaN/Inf/absurd
values, wrong frames and shapes, sensors that stop or never start), and plain random messages.
Properties: no exception; every Measurement within the sensors' limits; every estimate finite,
within the physical bounds (theta within the filter's bounds, |theta_dot| bounded, 0 <= F_z <=
its maximum), its covariance symmetric positive definite. (test_sync.py checks the assembler
alone on random input, test_filters.py the filters alone on random Measurements.)
"""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.model import FilterConfig
from ankle_estimator.interface import Measurement
from ankle_estimator.core.sync import MeasurementAssembler, config_for_case
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial
from test_faults import MODEL_IV

ESTIMATORS = ('kf', 'ekf', 'ukf', 'lstm', 'hybrid')
T0 = 1_700_000_000.0
BOUNDS = FilterConfig()            # the filters' (and the hybrid's UKF's) physical bounds
WALK = simulate_trial(get_subject(4), 'walk', 3.5, duration_s=1.5, seed=7)
PROPERTY = settings(max_examples=15, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope='module')
def estimators():
    """One estimator of each kind, reset before every example; the hybrid as deployed (native,
    the shipped LSTM and end-to-end F_z model)."""
    return {name: make_estimator(name, **({'model_path': str(MODEL_IV)} if name == 'lstm' else {}))
            for name in ESTIMATORS}


# ------------------------------------------------------------------------------ messages
def walk_events():
    """The walk as messages ``[sensor, stamp [s], values, frame, arrival [s]]`` in the order a
    simulator sends them (GRF, knee, EMG, IMU of each sample)."""
    out = []
    for k in range(WALK.n):
        t = T0 + float(WALK.stamp[k])
        out += [['grf', t, [float(WALK.grf_z[k]), float(WALK.grf_x[k]), float(WALK.grf_torque_y[k])],
                 'ankle', t],
                ['knee', t, (['knee'], [float(WALK.knee[k])]), '', t],
                ['emg', None, [float(v) for v in WALK.emg[k]], None, t],
                ['imu', t, [float(WALK.gyro_y[k]), float(WALK.acc_z[k])], 'imu', t]]
    return out


BAD_VALUES = st.sampled_from([math.nan, math.inf, -math.inf, 1e4, -1e6, 1e5, 0.0, 1e300])
SENSOR = st.sampled_from(['imu', 'grf', 'knee', 'emg'])
FAULT = st.one_of(
    st.tuples(st.just('value'), SENSOR, st.integers(0, 4), BAD_VALUES),
    st.tuples(st.just('drop'), SENSOR, st.integers(1, 300)),                # sensor stops
    st.tuples(st.just('duplicate'), st.integers(1, 20)),
    st.tuples(st.just('swap'), st.integers(1, 20)),                         # out of order
    st.tuples(st.just('shift'), st.sampled_from([-1000.0, -20.0, -1.0, -0.2, -0.05, -0.003,
                                                  0.003, 0.3, 2.0, 100.0])),  # jumps and gaps
    st.tuples(st.just('stamp'), SENSOR, st.sampled_from([0.0, -1.0, 1e6, 0.4, 3.0])),
    st.tuples(st.just('burst'), st.integers(2, 50)),                        # 10x the rate
    st.tuples(st.just('frame'), st.sampled_from(['imu', 'grf']), st.sampled_from(['map', ''])),
    st.tuples(st.just('shape'), st.sampled_from(['knee', 'emg']), st.integers(0, 6)),
)


def apply(events, position: int, fault) -> list:
    """``events`` with ``fault`` from message ``position`` on (see FAULT)."""
    e = [list(x) for x in events]
    n = len(e)
    i = position % n
    kind, args = fault[0], fault[1:]
    if kind == 'value':
        sensor, field, value = args
        for x in e[i:]:
            if x[0] == sensor:
                if sensor == 'knee':
                    x[2] = (x[2][0], [value])
                else:
                    x[2] = list(x[2])
                    x[2][field % len(x[2])] = value
                break
    elif kind == 'drop':
        sensor, count = args
        later = [j for j in range(i, n) if e[j][0] == sensor][:count]
        e = [x for j, x in enumerate(e) if j not in set(later)]
    elif kind == 'duplicate':
        e[i:i] = [list(x) for x in e[i:i + args[0]]]
    elif kind == 'swap':
        j = min(i + 4 * args[0], n - 1)
        e[i], e[j] = e[j], e[i]
    elif kind == 'shift':
        for x in e[i:]:
            if x[1] is not None:
                x[1] += args[0]
    elif kind == 'stamp':
        sensor, stamp = args
        for x in e[i:]:
            if x[0] == sensor and x[1] is not None:
                x[1] = stamp if stamp <= 0.0 else x[1] + stamp
                break
    elif kind == 'burst':
        chunk = e[i:i + 4 * args[0]]
        t0 = next((x[1] for x in chunk if x[1] is not None), None)
        for x in chunk:
            if x[1] is not None and t0 is not None:
                x[1] = t0 + (x[1] - t0) / 10.0
            x[4] = chunk[0][4] + (x[4] - chunk[0][4]) / 10.0
    elif kind == 'frame':
        sensor, frame = args
        for x in e[i:]:
            if x[0] == sensor:
                x[3] = frame
                break
    elif kind == 'shape':
        sensor, size = args
        for x in e[i:]:
            if x[0] == sensor:
                x[2] = ((['hip', 'ankle', 'knee'][:size % 4], [0.3] * (size // 2))
                        if sensor == 'knee' else [0.1] * size)
                break
    return e


def run(estimator, case: str, events) -> int:
    """Feed ``events`` through a fresh assembler into ``estimator`` as the node does; check
    every Measurement and every estimate; return the number of estimates."""
    estimator.reset()
    assembler = MeasurementAssembler(config_for_case(case))
    lim = assembler.config.limits
    steps = 0
    for sensor, stamp, values, frame, now in events:
        if sensor != 'imu':
            assembler.feed(sensor, stamp, values, frame, now=now)
            continue
        m = assembler.on_imu(stamp, values[0], values[1], frame, now=now)
        if m is None:
            continue
        check_measurement(m, lim)
        if assembler.jumped:
            estimator.reset()
        check_estimate(estimator.step(m), estimator.name)
        steps += 1
    return steps


def check_measurement(m: Measurement, lim) -> None:
    assert math.isfinite(m.stamp) and m.stamp > 0
    for v, bound in ((m.gyro_y, lim.gyro_abs), (m.acc_z, lim.acc_abs)):
        assert v is None or (math.isfinite(v) and abs(v) <= bound)
    assert m.grf_z is None or lim.grf_z[0] <= m.grf_z <= lim.grf_z[1]
    assert m.knee is None or lim.knee[0] <= m.knee <= lim.knee[1]
    assert m.emg is None or (m.emg.shape == (4,) and np.isfinite(m.emg).all())


def check_estimate(est, name: str) -> None:
    values = (est.theta, est.theta_dot, est.grf_z, est.torque)
    assert all(math.isfinite(v) for v in values), (name, values)
    cov = est.covariance
    assert cov.shape == (3, 3) and np.isfinite(cov).all(), (name, cov)
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0.0, (name, cov)
    assert est.grf_z >= 0.0
    if name != 'lstm':    # the LSTM alone has no state bounds: it is a regression
        lo, hi = BOUNDS.theta_bounds_rad
        assert lo <= est.theta <= hi and abs(est.theta_dot) <= BOUNDS.theta_dot_max
        assert est.grf_z <= BOUNDS.grf_max_n


# ------------------------------------------------------------------------------ properties
@pytest.mark.parametrize('name', ESTIMATORS)
@PROPERTY
@given(faults=st.lists(st.tuples(st.integers(0, 10**6), FAULT), min_size=1, max_size=10),
       case=st.sampled_from(['I', 'II', 'III', 'IV']))
def test_a_walk_with_random_faults_never_breaks_the_pipeline(estimators, name, faults, case):
    events = walk_events()
    for position, fault in faults:
        events = apply(events, position, fault)
    run(estimators[name], case, events)


NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-50, 1500),
                   st.sampled_from([0.0, 9.81, 700.0]))
MESSAGE = st.tuples(SENSOR, st.floats(-0.2, 0.6),        # stamp step [s]: backward to a gap
                    st.lists(NUMBER, min_size=0, max_size=6),
                    st.sampled_from(['imu', 'ankle', '', 'map']),
                    st.floats(0.0, 0.02))                # arrival step [s]


@pytest.mark.parametrize('name', ESTIMATORS)
@PROPERTY
@given(messages=st.lists(MESSAGE, min_size=1, max_size=150),
       case=st.sampled_from(['I', 'II', 'III', 'IV']))
def test_random_messages_never_break_the_pipeline(estimators, name, messages, case):
    t = now = T0
    events = []
    for sensor, step, numbers, frame, arrival in messages:
        t, now = t + step, now + arrival
        vals = (numbers + [0.0] * 6)[:6]
        if sensor == 'imu':
            events.append(['imu', t, vals[:2], frame, now])
        elif sensor == 'grf':
            events.append(['grf', t, numbers[:3], frame, now])
        elif sensor == 'knee':
            events.append(['knee', t, (['hip', 'knee'][:len(numbers) % 3], numbers[:2]), '', now])
        else:
            events.append(['emg', None, numbers[:len(numbers) % 6], None, now])
    run(estimators[name], case, events)


def test_an_unfaulted_walk_is_estimated_at_every_sample(estimators):
    """The baseline of the properties above: without faults, one estimate per IMU sample."""
    for name in ESTIMATORS:
        assert run(estimators[name], 'IV', walk_events()) == WALK.n

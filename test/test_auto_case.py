"""Issue 14, ``input_case: auto``: the richest case of the sensors present, a smaller one while a
sensor it needs is out, back when it returns; every switch logged and in the diagnostics.
Unit tests on a recording test double, then replays of IMU + force-sensor bags with the shipped
models, then the live node (ROS domain 63)."""
import dataclasses
import math
import re

import numpy as np
import pytest

from ankle_estimator import contract as c
from ankle_estimator.core.auto_case import (CASE_ORDER, HISTORY_S, AutoCaseEstimator,
                                            SensorPresence, richest_case)
from ankle_estimator.core.metrics import nrmse_pct
from ankle_estimator.interface import Estimate, Measurement

TIMEOUTS = {'grf': 0.05, 'knee': 0.1, 'emg': 0.1}
DT = 0.005


@pytest.mark.parametrize('sensors, case', [
    (('grf', 'knee', 'emg'), 'IV'), (('grf', 'emg'), 'I'), (('grf', 'knee'), 'III'),
    (('knee', 'emg'), 'II'), (('grf',), 'imu_grf'), (('knee',), 'imu_only'), ((), 'imu_only')])
def test_the_richest_case_whose_sensors_are_all_present(sensors, case):
    assert richest_case(sensors) == case
    assert set(CASE_ORDER) == set(c.INPUT_CASES)


class Recorder:
    """Test double: records the measurements it is stepped with; its case and mass in the name."""
    name = 'recorder'

    def __init__(self, case, body_mass_kg):
        self.case, self.body_mass_kg = case, body_mass_kg or 70.0 + len(case)
        self.body_mass_source = 'config' if body_mass_kg else 'estimated'
        self.steps, self.health = [], {'resets': 0}

    def reset(self):
        self.steps.clear()

    def step(self, m):
        self.steps.append(m)
        return Estimate(m.stamp, 0.0, 0.0, -1.0 if m.grf_z is None else m.grf_z, 0.0, np.eye(3))


def measurement(k, grf=True, knee=False):
    return Measurement(stamp=100.0 + k * DT, gyro_y=0.1, acc_z=9.8,
                       grf_z=500.0 if grf else None, grf_x=0.0 if grf else None,
                       grf_torque_y=0.0 if grf else None, knee=0.3 if knee else None)


def run(auto, ks, **kw):
    return [auto.step(measurement(k, **kw)) for k in ks]


def test_node_start_up_then_down_while_a_sensor_is_out_and_up_when_it_is_back():
    """Start-up: the sensors of the first second (force sensor and knee: case III). The force
    sensor stops at 2 s: after its timeout + 0.5 s the richest case without it (II needs EMG,
    so imu_only); it returns at 4 s: after delivering for 0.5 s back to III."""
    made, log = [], []

    def make(case, mass):
        made.append(Recorder(case, mass))
        return made[-1]
    auto = AutoCaseEstimator(make, TIMEOUTS, 0.5, on_switch=log.append)
    run(auto, range(0, 400), knee=True)                        # 0-2 s: grf and knee
    assert auto.case == 'III' and auto.switches == 0
    assert log == ['input case auto: input case III (sensors besides the IMU received in the '
                   'first second: grf, knee)']
    est = run(auto, range(400, 800), grf=False, knee=True)     # 2-4 s: knee only
    switched = 400 + int(math.ceil((0.05 + 0.5) / DT))
    assert [e.grf_z for e in est[:switched - 400]] == [-1.0] * (switched - 400)
    assert auto.case == 'imu_only' and auto.switches == 1
    assert made[-1].case == 'imu_only'
    assert re.fullmatch(r'input case auto: 10[0-9.]+: grf lost -> input case imu_only', log[1])
    # the new estimator was warmed up on the history (here all 2.55 s, less than HISTORY_S)
    # without the sensors its case does not use, then stepped on
    warm = made[-1].steps
    assert [m.stamp for m in warm] == [measurement(k).stamp for k in range(800)]
    assert all(m.grf_z is None and m.knee is None for m in warm)
    assert made[-1].body_mass_kg == made[-2].body_mass_kg     # the mass carried over
    run(auto, range(800, 1000), knee=True)                     # 4-5 s: both again
    assert auto.case == 'III' and auto.switches == 2
    assert log[2].endswith('grf back -> input case III')
    health = auto.health
    assert (health['input_case'], health['case_switches']) == ('III', 2)
    assert health['last_case_switch'].endswith('grf back -> input case III')


def test_the_history_is_the_last_history_s():
    made = []

    def make(case, mass):
        made.append(Recorder(case, mass))
        return made[-1]
    auto = AutoCaseEstimator(make, TIMEOUTS, 0.5, sensors=('grf',))
    run(auto, range(0, 2000))                                  # 10 s with the force sensor
    run(auto, range(2000, 2200), grf=False)                    # out: switch after 0.55 s
    assert made[-1].case == 'imu_only'
    switched = measurement(2000 + int(math.ceil((0.05 + 0.5) / DT))).stamp
    assert made[-1].steps[0].stamp == pytest.approx(switched - HISTORY_S, abs=2 * DT)


def test_given_sensors_choose_the_case_from_the_start():
    """Replay: the bag's sensors (force sensor only) choose imu_grf before any value arrives."""
    log = []
    auto = AutoCaseEstimator(Recorder, TIMEOUTS, 0.5, sensors=('grf',), on_switch=log.append)
    assert auto.case == 'imu_grf'
    run(auto, range(50))
    assert auto.case == 'imu_grf' and log == [
        "input case auto: input case imu_grf (sensors besides the IMU the input's: grf)"]


def test_a_short_dropout_does_not_switch():
    presence = SensorPresence(TIMEOUTS, 0.5)
    presence.start({'grf'}, 100.0)
    for k in range(1, 300):
        assert presence.update(measurement(k, grf=not 100 <= k < 200)) == {'grf'}   # 0.5 s out


# ------------------------------------------------------------------------------ replays
OUTAGE = (2.5, 7.5)      # [s] the force sensor out for the middle half of the 10 s walk


@pytest.fixture(scope='module')
def walk():
    """The issue's bag: 10 s walk of a subject no model was trained on (the evaluation cohort),
    IMU and force sensor only, the force sensor out for the middle half."""
    from ankle_estimator.evaluation.test_set import COHORT_SEED
    from ankle_sim.cohort import make_cohort
    from ankle_sim.simulate import simulate_trial
    return simulate_trial(make_cohort(3, seed=COHORT_SEED)[1], 'walk', 3.0, duration_s=10.0, seed=4)


def imu_grf_messages(trial, outage=OUTAGE):
    from test_faults import trial_messages
    return [m for m in trial_messages(trial) if m.topic == c.IMU or (
        m.topic == c.GRF and not outage[0] <= trial.stamp[m.k] < outage[1])]


def replayed(tmp_path, msgs, name, **kwargs):
    from ankle_estimator.replay.cli import replay
    from test_faults import read_output, write_bag
    result = replay(write_bag(tmp_path / name, msgs), tmp_path / f'{name}_out', progress=False,
                    **kwargs)
    out = read_output(tmp_path / f'{name}_out')
    out.update(counters=result.counters, case_log=result.case_log)
    return out


def second_half_fz(out, trial) -> float:
    """F_z normalized RMSE [%] over the second half of the walk (the issue's figure)."""
    from test_faults import START_NS
    k = np.round((out['stamp'] - START_NS) * 1e-9 * trial.rate_hz).astype(int)
    return nrmse_pct(trial.grf_z_true[k], out['grf_z'], trial.stamp[k] >= 5.0)


@pytest.fixture(scope='module')
def replays(walk, tmp_path_factory):
    tmp = tmp_path_factory.mktemp('auto')
    msgs = imu_grf_messages(walk)
    # auto switching down 0.5 s into the outage (the default waits 5 s: a 5 s outage stays in
    # imu_grf), so that the switch and the IMU-only path are what is tested
    params = tmp / 'switch.yaml'
    params.write_text('hybrid_node:\n  ros__parameters:\n    case_switch_s: 0.5\n')
    runs = {'auto': {'params_file': str(params)}, 'auto_default': {},
            'IV': {'input_case': 'IV'}, 'imu_only': {'input_case': 'imu_only'}}
    return {case: replayed(tmp, msgs, case, **kwargs) for case, kwargs in runs.items()}


def test_auto_picks_imu_grf_and_bridges_the_outage_with_the_imu_only_path(walk, replays):
    """Every IMU sample estimated; the case log: imu_grf from the bag's topics, imu_only 0.55 s
    into the outage, imu_grf 0.5 s after the force sensor is back; the F_z error in the second
    half no worse than the IMU-only model's on the same data (the issue's target; measured 3.05
    against 3.68 %: the IMU-only path starts from the body mass the force sensor gave)."""
    auto = replays['auto']
    assert len(auto['stamp']) == walk.n
    log = auto['case_log']
    assert log[0] == "input case auto: input case imu_grf (sensors besides the IMU the input's: grf)"
    down, up = (float(re.search(r'auto: ([0-9.]+):', line).group(1)) - 1.7e9 for line in log[1:])
    assert log[1].endswith('grf lost -> input case imu_only') and down == pytest.approx(3.05, abs=0.01)
    assert log[2].endswith('grf back -> input case imu_grf') and up == pytest.approx(8.0, abs=0.01)
    assert len(log) == 3
    cases = [s['estimator'][2]['input_case'] for s in auto['statuses']]   # replay: health unprefixed
    assert cases[:2] == ['imu_grf'] * 2 and 'imu_only' in cases and cases[-1] == 'imu_grf'
    assert auto['status']['estimator'][2]['case_switches'] == '2'
    errors = {case: second_half_fz(out, walk) for case, out in replays.items()}
    assert errors['auto'] <= errors['imu_only'], errors


def test_by_default_a_5_s_outage_stays_in_the_richer_case_and_does_as_well_as_switching(walk, replays):
    """The default case_switch_s (5 s) leaves a 5 s force-sensor outage to imu_grf's LSTM: no
    switch, and F_z in the second half about the switching run's (measured 1.31 vs 1.28 %; 1.95
    vs 3.05 % before the body mass converged from the first stance, when the switched-to
    estimator started from the prior mass)."""
    default = replays['auto_default']
    assert len(default['case_log']) == 1 and 'input case imu_grf' in default['case_log'][0]
    errors = {case: second_half_fz(replays[case], walk) for case in ('auto_default', 'auto')}
    assert errors['auto_default'] <= 1.1 * errors['auto'], errors


def test_an_explicit_input_case_pins_it(replays):
    pinned = replays['IV']
    assert pinned['case_log'] == [] and pinned['counters']['input_case'] == 'IV'
    assert 'case_switches' not in pinned['status']['estimator'][2]


# ------------------------------------------------------------------------------ the live node
@pytest.mark.ros
def test_the_node_switches_down_while_the_force_sensor_is_out_and_back_when_it_returns():
    """hybrid_node with its defaults (input_case auto, the shipped models) and a device sending
    IMU and force sensor stamped at 100 Hz (sent at half real time, so that the node keeps up
    on a busy machine: a force sensor whose messages are fused too late is out for the node):
    1.5 s both, 2 s without the force sensor, 2 s both again. Its diagnostics show imu_grf,
    imu_only, imu_grf and two switches."""
    import time
    from ankle_estimator.nodes.hybrid_node import SENSOR_QOS
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import Imu
    from ankle_sim.simulate import simulate_trial
    from test_faults import trial_messages
    from test_hybrid_node import NodeRig, _settled
    from test_node_faults import ros_message

    class Rig(NodeRig):
        def __init__(self):
            super().__init__(63, 'device', 1000, None, {'diagnostics_period_s': 0.25,
                                                        'publish_markers': False,
                                                        'case_switch_s': 0.5})
            self.pub = {c.IMU: self.io.create_publisher(Imu, 'imu', SENSOR_QOS),
                        c.GRF: self.io.create_publisher(WrenchStamped, 'grf', SENSOR_QOS)}
            assert self.spin_until(lambda: self.io.count_subscribers('grf') > 0, 10.0)

        def cases(self):
            return [{kv.key: kv.value for s in d.status if s.name.endswith(': estimator')
                     for kv in s.values} for d in self.diagnostics]

    from ankle_estimator.evaluation.test_set import COHORT_SEED
    from ankle_sim.cohort import make_cohort
    trial = simulate_trial(make_cohort(3, seed=COHORT_SEED)[1], 'walk', 3.0, duration_s=5.5,
                           rate_hz=100.0, seed=4)
    rig = Rig()
    try:
        t0_ns = time.time_ns() + 200_000_000
        msgs = [m for m in trial_messages(trial, t0_ns) if m.topic == c.IMU or (
            m.topic == c.GRF and not 1.5 <= trial.stamp[m.k] < 3.5)]
        for k in range(trial.n):
            due = (t0_ns + k * 20_000_000) * 1e-9      # half real time: a busy machine keeps up
            rig.spin_until(lambda: time.time() >= due, 1.0)
            for m in (m for m in msgs if m.k == k):
                rig.pub[m.topic].publish(ros_message(m))
            rig.executor.spin_once(timeout_sec=0.0)
        # a busy machine: let the node work through what it has queued, then one more report
        assert rig.spin_until(_settled(rig.estimates, 1.0), 30.0)
        n = len(rig.diagnostics)
        assert rig.spin_until(lambda: len(rig.diagnostics) > n + 1, 3.0)
    finally:
        rig.close()
    values = [v for v in rig.cases() if int(v['estimates_published']) > 0]
    sequence = [v['estimator.input_case'] for v in values if 'estimator.input_case' in v]
    changes = [case for i, case in enumerate(sequence) if i == 0 or case != sequence[i - 1]]
    if changes[:2] == ['imu_only', 'imu_grf']:
        changes = changes[1:]     # start-up: the first sample came before its force value
    # (a node that falls behind on a loaded machine may see the force sensor out once more)
    assert changes[:3] == ['imu_grf', 'imu_only', 'imu_grf'], sequence
    assert int(values[-1]['estimator.case_switches']) >= 2
    assert [v['estimator.last_case_switch'].split(': ', 1)[1] for v in values
            if v['estimator.last_case_switch']][:1] == ['grf lost -> input case imu_only']
    assert any(v['estimator.last_case_switch'].endswith('grf back -> input case imu_grf')
               for v in values)
    assert values[-1]['input_case'] == 'auto'
    assert rig.node._published >= 0.99 * trial.n

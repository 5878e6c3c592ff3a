"""Issue 14, real IMUs: a foot and a shank IMU (or a shank IMU and an ankle encoder) as a driver
publishes them, to the contract's /imu (ankle dorsiflexion rate, vertical specific force):
the transform on a synthetic hinge with arbitrary mountings, on the real Xsens recording of
Kuopio against its motion capture (skipped without ../shared/real-gait), and the node (ROS
domain 64)."""
import math
from pathlib import Path

import numpy as np
import pytest

from ankle_estimator import contract as c
from ankle_estimator.core.imu_adapter import (GravityEstimate, ImuAdapter, ImuSample,
                                              mounting_from_axes, rotation_from_quaternion,
                                              rotation_from_rpy)

REAL = Path(__file__).resolve().parents[1].parent / 'shared' / 'real-gait' / 'kuopio'
DT = 0.005
FOOT_MOUNT = rotation_from_rpy(0.3, -1.2, 2.0)       # sensors strapped on at odd angles
SHANK_MOUNT = rotation_from_rpy(-1.6, 0.2, 0.7)


def ry(a):
    return rotation_from_rpy(0.0, a, 0.0)


def hinge_walk(n=400):
    """A shank swinging about its mediolateral (y) axis and the foot on a hinge at dorsiflexion
    theta(t) (a negative rotation about y), heading 30 degrees off north; both sensors'
    body-frame gyro and specific force, the truth theta_dot."""
    t = np.arange(n) * DT
    phi, theta = 0.4 * np.sin(2 * np.pi * t), 0.2 * np.sin(2 * np.pi * t + 1.0)
    phi_dot = 0.4 * 2 * np.pi * np.cos(2 * np.pi * t)
    theta_dot = 0.2 * 2 * np.pi * np.cos(2 * np.pi * t + 1.0)
    heading = rotation_from_rpy(0.0, 0.0, math.radians(30))
    out = []
    for k in range(n):
        shank_world = heading @ ry(phi[k])                  # segment -> world
        foot_world = shank_world @ ry(-theta[k])
        w_shank = np.array([0.0, phi_dot[k], 0.0])          # segment frames
        w_foot = np.array([0.0, phi_dot[k] - theta_dot[k], 0.0])
        f_world = np.array([0.0, 0.0, c.G + 2.0 * math.sin(4 * np.pi * t[k])])
        samples = []
        for seg_world, w, mount in ((foot_world, w_foot, FOOT_MOUNT),
                                    (shank_world, w_shank, SHANK_MOUNT)):
            sensor_world = seg_world @ mount                 # sensor -> world
            samples.append(ImuSample(t[k], mount.T @ w, sensor_world.T @ f_world, sensor_world))
        out.append(samples)
    return t, theta_dot, out, np.array([c.G + 2.0 * math.sin(4 * np.pi * x) for x in t])


def test_foot_minus_shank_about_the_hinge_is_the_dorsiflexion_rate_whatever_the_mounting():
    _, theta_dot, samples, vertical = hinge_walk()
    adapter = ImuAdapter(FOOT_MOUNT, SHANK_MOUNT)
    out = np.array([adapter.from_imus(foot, shank) for foot, shank in samples])
    np.testing.assert_allclose(out[:, 0], theta_dot, atol=1e-9)
    np.testing.assert_allclose(out[:, 1], vertical, atol=1e-9)       # from the orientation
    wrong = ImuAdapter(np.eye(3), np.eye(3))                          # mountings ignored: wrong
    assert np.abs(np.array([wrong.ankle_rate(f, s) for f, s in samples]) - theta_dot).max() > 0.5


def test_without_orientation_the_gravity_estimate_gives_the_vertical_specific_force():
    """The shank's vertical specific force from its gyro and accelerometer alone, the shank
    swinging +-0.4 rad: after 3 s (3 time constants) within 1 mm/s^2 of the truth (measured
    0.2 mm/s^2; the specific force here is vertical, so its direction is exactly up)."""
    _, _, samples, vertical = hinge_walk(1200)
    adapter = ImuAdapter(FOOT_MOUNT, SHANK_MOUNT, gravity_time_constant_s=1.0)
    acc = np.array([adapter.vertical(ImuSample(s.stamp, s.gyro, s.acc)) for _, s in samples])
    assert np.abs(acc[600:] - vertical[600:]).max() < 1e-3


def test_gravity_estimate_follows_a_rotating_sensor_standing_still():
    g = GravityEstimate(1.0)
    up = None
    for k in range(1000):                     # turning at 1 rad/s about x, the specific force
        a = k * DT                            # of standing still seen in the turning frame
        acc = c.G * np.array([0.0, math.sin(a), math.cos(a)])
        up = g.update((1.0, 0.0, 0.0), acc, DT)
    assert up @ acc / c.G == pytest.approx(1.0, abs=1e-6)


def test_encoder_and_mounting_helpers():
    adapter = ImuAdapter()
    shank = ImuSample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, c.G))
    assert adapter.from_encoder(shank, 1.5, sign=-1.0) == (-1.5, pytest.approx(c.G))
    m = mounting_from_axes(up=(0.0, 0.0, 2.0), left=(0.1, 1.0, 0.3))
    np.testing.assert_allclose(m, np.eye(3), atol=0.11)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotation_from_quaternion(0.0, 0.0, math.sin(0.5), math.cos(0.5)),
                               rotation_from_rpy(0.0, 0.0, 1.0), atol=1e-12)
    with pytest.raises(ValueError, match='foot mounting is not a 3x3 rotation'):
        ImuAdapter(np.diag([1.0, 1.0, 2.0]))


# ------------------------------------------------------------------------------ real IMUs
def test_on_the_kuopio_xsens_recording_against_its_motion_capture(tmp_path):
    """Foot 00B42D48 and shank 00B42DAE, mountings from the first 1.5 s of standing: the ankle
    rate, low-passed like the markers, against the motion capture's (measured: r 0.955, RMSE
    0.483 rad/s, as the importer's offline method, 0.485); at standing the vertical specific
    force is g (measured 9.84 m/s^2)."""
    if not REAL.is_dir():
        pytest.skip(f'the real recording {REAL} is absent (a clone without ../shared/real-gait)')
    from ankle_estimator.core.metrics import rmse
    from ankle_estimator.io.bags import align_to_imu, read_sensor_bag
    from ankle_estimator.labdata import xsens
    from ankle_estimator.labdata.build import MARKER_CUTOFF_HZ
    from ankle_estimator.labdata.cli import main as ankle_import
    from ankle_estimator.labdata.imu import adapter_signals
    from ankle_estimator.labdata.signals import lowpass
    assert ankle_import([str(REAL), '--out', str(tmp_path)]) == 0
    ref = align_to_imu(read_sensor_bag(tmp_path / 'kuopio_01_l_comf_01', truth=True))
    t = (ref.stamp_ns - ref.stamp_ns[0]) * 1e-9
    files = {f.stem.rsplit('_', 1)[-1]: f for f in REAL.glob('*.txt')}
    foot, shank = (xsens.read(files[d]).imus[d] for d in ('00B42D48', '00B42DAE'))
    for orientation in (True, False):
        rate, acc = adapter_signals(foot, shank, t, 1.5, orientation)
        smooth = lowpass(rate, 200.0, MARKER_CUTOFF_HZ)
        valid = ref.present[c.ANKLE_TRUTH] & np.isfinite(ref.values['theta_dot'])
        assert valid.sum() > 600
        truth = ref.values['theta_dot'][valid]
        assert np.corrcoef(truth, smooth[valid])[0, 1] > 0.93
        assert rmse(truth, smooth[valid]) < 0.63
        assert np.nanmean(acc[t < 1.5]) == pytest.approx(c.G, abs=0.15)


# ------------------------------------------------------------------------------ bags
def test_a_bag_of_foot_and_shank_imus_gets_the_contract_imu_and_replays(tmp_path, capsys):
    """ankle_imu_adapt on a bag with /foot/imu, /shank/imu (no orientations) and /grf: /imu with
    the hinge's dorsiflexion rate and the vertical specific force at every shank stamp; that bag
    replays with the default hybrid; bad input is one line with exit code 1."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from ankle_estimator.io.messages import TYPESTORE
    from ankle_estimator.replay.cli import main as ankle_replay
    from ankle_estimator.replay.imu_adapt import main as adapt
    T = TYPESTORE.types
    _, theta_dot, samples, vertical = hinge_walk(800)
    start = 1_700_000_000
    with Writer(tmp_path / 'raw', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, 'sensor_msgs/msg/Imu', typestore=TYPESTORE)
                 for t in ('/foot/imu', '/shank/imu')}
        grf = w.add_connection(c.GRF, c.TOPIC_TYPES[c.GRF], typestore=TYPESTORE)
        for k, pair in enumerate(samples):
            ns = start * 10**9 + k * 5_000_000
            header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](ns // 10**9, ns % 10**9), '')
            vec = lambda v: T['geometry_msgs/msg/Vector3'](*map(float, v))   # noqa: E731
            for topic, s in zip(('/foot/imu', '/shank/imu'), pair):
                msg = T['sensor_msgs/msg/Imu'](header, T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0),
                                               np.array([-1.0] + [0.0] * 8), vec(s.gyro), np.zeros(9),
                                               vec(s.acc), np.zeros(9))
                w.write(conns[topic], ns, TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/Imu'))
            wrench = T['geometry_msgs/msg/WrenchStamped'](
                T['std_msgs/msg/Header'](header.stamp, c.GRF_FRAME),
                T['geometry_msgs/msg/Wrench'](vec((0, 0, 400.0 + 300.0 * math.sin(k * 0.03))), vec((0, 0, 0))))
            w.write(grf, ns, TYPESTORE.serialize_cdr(wrench, c.TOPIC_TYPES[c.GRF]))

    def rpy(m):
        return [str(x) for x in (math.atan2(m[2, 1], m[2, 2]), -math.asin(m[2, 0]), math.atan2(m[1, 0], m[0, 0]))]
    args = [str(tmp_path / 'raw'), str(tmp_path / 'adapted'), '--foot-mounting-rpy', *rpy(FOOT_MOUNT),
            '--shank-mounting-rpy', *rpy(SHANK_MOUNT)]
    assert adapt(args) == 0
    assert 'wrote' in capsys.readouterr().out
    with Reader(tmp_path / 'adapted') as r:
        imu = [TYPESTORE.deserialize_cdr(raw, conn.msgtype) for conn, _, raw in r.messages()
               if conn.topic == c.IMU]
        assert {conn.topic for conn in r.connections} == {'/foot/imu', '/shank/imu', c.GRF, c.IMU}
    assert len(imu) == len(samples)
    np.testing.assert_allclose([m.angular_velocity.y for m in imu], theta_dot, atol=1e-6)
    np.testing.assert_allclose([m.linear_acceleration.z for m in imu[200:]], vertical[200:], atol=1e-3)
    assert ankle_replay([str(tmp_path / 'adapted'), str(tmp_path / 'est'), '--no-progress']) == 0
    assert '800 estimates' in capsys.readouterr().out
    assert adapt(args) == 1 and 'exists already' in capsys.readouterr().err
    assert adapt([str(tmp_path / 'adapted'), str(tmp_path / 'again')]) == 1
    assert capsys.readouterr().err.strip().endswith('has /imu already')
    assert not (tmp_path / 'again').exists()


# ------------------------------------------------------------------------------ the node
@pytest.mark.ros
def test_the_adapter_node_publishes_the_contract_imu_from_foot_and_shank_imus():
    """imu_adapter_node with the mountings as parameters; a driver publishing the hinge walk's
    foot and shank sensor_msgs/Imu (orientation marked absent on the shank: gravity estimate)."""
    import time
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu
    from ankle_estimator.nodes.hybrid_node import SENSOR_QOS
    from ankle_estimator.nodes.imu_adapter_node import ImuAdapterNode

    def rpy(m):          # roll, pitch, yaw of a rotation (no gimbal lock here)
        return [math.atan2(m[2, 1], m[2, 2]), -math.asin(m[2, 0]), math.atan2(m[1, 0], m[0, 0])]
    context = Context()
    rclpy.init(context=context, domain_id=64)
    node = ImuAdapterNode(context=context, parameter_overrides=[
        Parameter('foot_mounting_rpy', value=rpy(FOOT_MOUNT)),
        Parameter('shank_mounting_rpy', value=rpy(SHANK_MOUNT))])
    io = rclpy.create_node('driver', context=context)
    received = []
    io.create_subscription(Imu, 'imu', received.append, SENSOR_QOS)
    pubs = {name: io.create_publisher(Imu, f'{name}/imu', SENSOR_QOS) for name in ('foot', 'shank')}
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(io)
    _, theta_dot, samples, vertical = hinge_walk(800)
    try:
        end = time.monotonic() + 10.0
        while io.count_subscribers('shank/imu') == 0 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        for foot, shank in samples:
            for name, s in (('foot', foot), ('shank', shank)):
                msg = Imu()
                msg.header.stamp.sec = 100 + int(s.stamp)
                msg.header.stamp.nanosec = int(round((s.stamp % 1.0) * 1e9))
                (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z) = s.gyro
                (msg.linear_acceleration.x, msg.linear_acceleration.y,
                 msg.linear_acceleration.z) = s.acc
                msg.orientation_covariance[0] = -1.0
                pubs[name].publish(msg)
            before = node.published + node.unpaired
            while node.published + node.unpaired == before and time.monotonic() < end + 20:
                executor.spin_once(timeout_sec=0.01)
        while len(received) < node.published and time.monotonic() < end + 25:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        io.destroy_node()
        rclpy.shutdown(context=context)
    assert node.published >= 0.99 * len(samples) and len(received) == node.published
    stamp = {round(m.header.stamp.sec - 100 + m.header.stamp.nanosec * 1e-9, 6): m for m in received}
    k = [i for i in range(len(samples)) if round(samples[i][1].stamp, 6) in stamp]
    out = [stamp[round(samples[i][1].stamp, 6)] for i in k]
    np.testing.assert_allclose([m.angular_velocity.y for m in out], theta_dot[k], atol=1e-6)
    late = [j for j, i in enumerate(k) if i >= 600]
    np.testing.assert_allclose([out[j].linear_acceleration.z for j in late],
                               vertical[[k[j] for j in late]], atol=1e-3)
    assert all(m.orientation_covariance[0] == -1.0 and m.header.frame_id == 'imu' for m in out)

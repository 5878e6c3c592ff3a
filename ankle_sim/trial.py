"""A simulated recording: the sensor streams of the contract plus ground truth, as numpy arrays.

This is the one data structure shared by the simulator core, the bag writers, the ROS node and
the estimators' training code. All arrays have length ``n`` (one entry per sample at
``rate_hz``); ``emg`` is ``(n, 4)``. A sensor value that a fault made invalid is stored as it
would be published (NaN, stuck, saturated); a sample where a topic is *not published at all*
(e.g. a force-sensor dropout) is marked False in the ``*_published`` masks.
"""
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Trial:
    # --- identity ------------------------------------------------------------------------------
    task: str                 # 'walk' | 'run' | 'sit_to_stand'
    speed_kmh: float          # walking/running speed [km/h] (0 for sit_to_stand)
    subject_id: int           # index into the cohort
    body_mass_kg: float       # subject mass incl. prosthesis [kg]
    height_m: float           # subject height [m]
    seed: int                 # seed that reproduces this trial
    rate_hz: float            # sample rate [Hz]
    # --- time ----------------------------------------------------------------------------------
    t: np.ndarray             # true sample time from the start [s], uniform at rate_hz
    stamp: np.ndarray         # header stamp of each sample [s] from the start (t + jitter fault)
    # --- sensors, as published -----------------------------------------------------------------
    gyro_y: np.ndarray        # /imu angular_velocity.y [rad/s], ankle angular velocity, dorsiflexion +
    acc_z: np.ndarray         # /imu linear_acceleration.z [m/s^2], body vertical specific force g + z''
    grf_z: np.ndarray         # /grf force.z [N], instrumented foot
    grf_x: np.ndarray         # /grf force.x [N], anterior-posterior shear
    grf_torque_y: np.ndarray  # GRF moment about the ankle [N m], dorsiflexing + (/grf torque.y = -this)
    knee: np.ndarray          # /knee/joint_states position [rad], flexion +
    emg: np.ndarray           # /emg (n, 4) TA, GAS, BF, VL activation [fraction of MVC]
    imu_published: np.ndarray   # bool: an /imu message exists for this sample
    grf_published: np.ndarray   # bool: a /grf message exists (False inside dropout windows)
    knee_published: np.ndarray  # bool
    emg_published: np.ndarray   # bool
    # --- ground truth --------------------------------------------------------------------------
    theta: np.ndarray         # ankle angle [rad], dorsiflexion +
    theta_dot: np.ndarray     # ankle angular velocity [rad/s]
    ankle_moment: np.ndarray  # net ankle moment [N m] (effort of /ankle/ground_truth)
    grf_z_true: np.ndarray    # true vertical GRF, instrumented foot [N]
    grf_z_other: np.ndarray   # true vertical GRF, other foot [N]
    grf_torque_true: np.ndarray  # true GRF moment about the ankle [N m]
    knee_true: np.ndarray     # true knee flexion [rad]
    phase: np.ndarray         # gait phase of the instrumented leg in [0, 1), 0 = heel strike
    # --- sensor model (to fill message covariances) --------------------------------------------
    noise_std: dict = field(default_factory=dict)  # {'gyro': rad/s, 'acc': m/s^2, 'force': N, 'knee': rad, 'emg': 1}
    faults: dict = field(default_factory=dict)     # description of injected faults (for docs/tests)
    # --- extra ground truth (added by the simulator core; None when not available) -------------
    grf_x_true: np.ndarray | None = None  # true AP shear, instrumented foot [N]
    grf_seat: np.ndarray | None = None    # true seat reaction force [N] (sit_to_stand; else 0)
    emg_true: np.ndarray | None = None    # (n, 4) noise-free activation [fraction of MVC]
    cohort_seed: int = 0      # seed of the cohort the subject belongs to (ankle_sim.cohort)
    # --- where the ground truth is valid (imported lab data; None = every sample) -------------
    truth_published: np.ndarray | None = None      # bool: an /ankle/ground_truth message exists
    grf_truth_published: np.ndarray | None = None  # bool: a /grf/ground_truth message exists

    @property
    def n(self) -> int:
        return len(self.t)

# Parameters of hybrid_node (ros2 run ankle_estimator hybrid_node --ros-args --params-file THIS).
# The top-level key is the node's name. If you rename or namespace the node (-r __node:=other,
# -r __ns:=/left), make the key its fully qualified name (`/left/other:`; a bare `other:` matches
# only in the root namespace) or the wildcard `/**:`. `hybrid_node --help` lists every parameter.
hybrid_node:
  ros__parameters:
    estimator: hybrid          # hybrid | ukf | ekf | kf | lstm
    backend: native            # native (C step of hybrid and ukf) | python (reference classes)
    input_case: auto           # I EMG+GRF | II EMG+knee | III GRF+knee | IV all | imu_grf | imu_only | auto (richest present)
    model_path: ''             # '' = shipped default model of the input case (+ the end-to-end one for F_z, case IV)
    calibration: ''            # per-user calibration file; '' = none
    body_mass_kg: 0.0          # [kg]; 0 = estimate online
    imu_timeout_s: 0.1         # IMU silent this long = error in diagnostics [s]
    grf_timeout_s: 0.05        # a silent sensor is left out after this [s] ...
    knee_timeout_s: 0.1
    emg_timeout_s: 0.1
    case_switch_s: 5.0         # auto: timed out this much longer -> smaller case (back after 0.5 s of values) [s]
    hold_sensors: ''           # e.g. 'emg': reuse its last value until the timeout
    sync_tolerance_s: 0.0005   # stamped value up to this much newer than the IMU sample fuses [s]
    emg_tolerance_s: 0.0005    # the same for EMG (no header: stamped by arrival vs the IMU) [s]
    max_wait_s: 0.001          # longest wait for sensors due at an IMU stamp [s]; 0 = never wait
    max_future_s: 0.5          # stamps further ahead of the clock + the IMU stamps' clock offset are rejected [s]; 0 = no check
    time_jump_s: 0.1           # backward stamp step beyond this resets the estimator [s]
    max_gap_s: 1.0             # IMU gap beyond this resets the estimator [s]
    imu_frame_id: imu          # required frame_id ('' = any)
    grf_frame_id: ankle
    publish_uncertainty: true  # the std and covariance topics (false: the estimates only)
    publish_markers: true
    marker_rate_hz: 30.0
    marker_frame_id: ankle
    body_height_m: 1.70        # sets the drawn segment lengths [m]
    diagnostics_period_s: 1.0
    executor: events           # events | single

"""The topic contract shared by the simulator, the recorder, the estimator node and replay.

Units follow REP 103 (SI, radians), IMU conventions REP 145. Every message of one simulated
sample carries the same ``header.stamp``; consumers must not assume that every topic is
present at every sample.

Sensor topics (inputs of the estimators):

* ``/imu`` sensor_msgs/msg/Imu: ``angular_velocity.y`` = ankle joint angular velocity [rad/s],
  dorsiflexion positive; ``linear_acceleration.z`` = the body's vertical specific force [m/s^2]
  (about +9.81 standing still); ``orientation_covariance[0] = -1`` (no orientation).
* ``/grf`` geometry_msgs/msg/WrenchStamped, frame ``ankle``: ``force.z`` = vertical GRF under the
  instrumented foot [N]; ``force.x`` = anterior-posterior shear [N]; ``torque.y`` = moment of the
  GRF about the ankle axis [N m], dorsiflexing positive (``r_COP = torque.y / force.z``).
* ``/knee/joint_states`` sensor_msgs/msg/JointState: name ``["knee"]``, position = knee flexion [rad].
* ``/emg`` std_msgs/msg/Float32MultiArray: ``[TA, GAS, BF, VL]`` activation, fraction of MVC (optional).

Ground truth (simulator only, never read by an estimator):

* ``/ankle/ground_truth`` sensor_msgs/msg/JointState name ``["ankle"]``: position theta [rad],
  velocity theta_dot [rad/s], effort = net ankle moment [N m].
* ``/grf/ground_truth`` geometry_msgs/msg/WrenchStamped: true ``force.z`` [N] (and torque.y).

Estimator outputs:

* ``/ankle/estimate`` sensor_msgs/msg/JointState name ``["ankle"]`` (theta, theta_dot, torque).
* ``/grf/estimate`` geometry_msgs/msg/WrenchStamped, frame ``ankle`` (force.z = F_z [N]).
"""

IMU = '/imu'
GRF = '/grf'
KNEE = '/knee/joint_states'
EMG = '/emg'
ANKLE_TRUTH = '/ankle/ground_truth'
GRF_TRUTH = '/grf/ground_truth'
ANKLE_ESTIMATE = '/ankle/estimate'
GRF_ESTIMATE = '/grf/estimate'

GRF_FRAME = 'ankle'
IMU_FRAME = 'imu'
KNEE_JOINT = 'knee'
ANKLE_JOINT = 'ankle'
EMG_MUSCLES = ('TA', 'GAS', 'BF', 'VL')

#: ROS message type names (rosbags / rosbag2 spelling) of every contract topic.
TOPIC_TYPES = {
    IMU: 'sensor_msgs/msg/Imu',
    GRF: 'geometry_msgs/msg/WrenchStamped',
    KNEE: 'sensor_msgs/msg/JointState',
    EMG: 'std_msgs/msg/Float32MultiArray',
    ANKLE_TRUTH: 'sensor_msgs/msg/JointState',
    GRF_TRUTH: 'geometry_msgs/msg/WrenchStamped',
}
SENSOR_TOPICS = (IMU, GRF, KNEE, EMG)
TRUTH_TOPICS = (ANKLE_TRUTH, GRF_TRUTH)

#: The input cases: which sensors besides the IMU the estimators use. I-IV are the paper's
#: (EMG for its force plates); ``imu_grf`` (IMU + force sensor, the most common powered-prosthesis
#: sensor set) and ``imu_only`` are the devices without knee encoder and EMG.
INPUT_CASES = ('I', 'II', 'III', 'IV', 'imu_grf', 'imu_only')
CASE_SENSORS = {'I': ('grf', 'emg'), 'II': ('emg', 'knee'), 'III': ('grf', 'knee'),
                'IV': ('grf', 'knee', 'emg'), 'imu_grf': ('grf',), 'imu_only': ()}

DEFAULT_RATE_HZ = 200.0
MAX_RATE_HZ = 1000.0
G = 9.80665  # standard gravity [m/s^2]

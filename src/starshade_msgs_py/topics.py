"""Topic names, message types, frame ids and QoS: the one place that knows them."""
from __future__ import annotations

from dataclasses import dataclass

FRAME_ICRF = 'icrf'
FRAME_FORMATION = 'formation'
FRAME_BODY = 'starshade_body'


# Node names (also the keys of the scenario YAML).
NODE_ENV = 'starshade_env'
NODE_SHEAR = 'shear_sensor'
NODE_RANGE = 'range_sensor'
NODE_ATTITUDE = 'attitude_sensor'
NODE_ESTIMATOR = 'estimator'
NODE_CONTROLLER = 'deadband_controller'
NODE_ALLOCATOR = 'thrust_allocator'
NODE_RECORDER = 'recorder'
# Not of the graph: scripts/inject_fault.py's node, heard only by a run that opts in
# (the common parameter `accept_fault_injector`).
NODE_FAULT_INJECTOR = 'fault_injector'


@dataclass(frozen=True)
class Topic:
    """One topic of the contract: name, message type, publisher and what it carries."""
    name: str
    type: str           # ROS 2 type name as in rosbag2 metadata
    frame: str
    publisher: str      # node name
    description: str


CLOCK = Topic('/clock', 'rosgraph_msgs/msg/Clock', '', NODE_ENV, 'sim time, one per tick')
TRUTH_TELESCOPE = Topic('/truth/telescope', 'nav_msgs/msg/Odometry', FRAME_ICRF, NODE_ENV,
                        'telescope barycentric position (m) and velocity (m/s), ICRF axes')
TRUTH_RELATIVE = Topic('/truth/relative', 'nav_msgs/msg/Odometry', FRAME_FORMATION, NODE_ENV,
                       'starshade relative to telescope in F: x, y lateral, z along the LOS (m, m/s)')
TRUTH_RELATIVE_ACCEL = Topic('/truth/relative_accel', 'geometry_msgs/msg/AccelStamped', FRAME_FORMATION,
                             NODE_ENV, 'true non-thrust relative acceleration in F (m/s²)')
TRUTH_ATTITUDE = Topic('/truth/attitude', 'sensor_msgs/msg/Imu', FRAME_FORMATION, NODE_ENV,
                       'starshade attitude body→F (quaternion) and body rates (rad/s, body frame)')
SENSOR_SHEAR = Topic('/sensors/shear', 'geometry_msgs/msg/PoseWithCovarianceStamped', FRAME_FORMATION,
                     NODE_SHEAR, 'measured shear in position.x/y (m), variances in covariance; '
                     'stamp = time tag')
SENSOR_RANGE = Topic('/sensors/range', 'geometry_msgs/msg/PoseWithCovarianceStamped', FRAME_FORMATION,
                     NODE_RANGE, 'measured telescope–starshade distance in position.z (m); stamp = time tag')
SENSOR_ATTITUDE = Topic('/sensors/attitude', 'sensor_msgs/msg/Imu', FRAME_FORMATION, NODE_ATTITUDE,
                        'measured attitude body→F and body rates, with covariances')
GNC_ESTIMATE = Topic('/gnc/estimate', 'nav_msgs/msg/Odometry', FRAME_FORMATION, NODE_ESTIMATOR,
                     'estimated relative position/velocity in F with 6x6 covariance')
GNC_ACCEL_ESTIMATE = Topic('/gnc/accel_estimate', 'geometry_msgs/msg/AccelWithCovarianceStamped',
                           FRAME_FORMATION, NODE_ESTIMATOR, 'estimated non-thrust relative acceleration in F')
GNC_DELTA_V = Topic('/gnc/delta_v_cmd', 'geometry_msgs/msg/Vector3Stamped', FRAME_FORMATION,
                    NODE_CONTROLLER, 'Δv to realise one nominal delay after stamp (m/s, F); zero = no burn')
GNC_THRUSTER = Topic('/gnc/thruster_cmd', 'std_msgs/msg/Float64MultiArray', '', NODE_ALLOCATOR,
                     '16 thruster on-times (s), layout dim label "thruster"; all zero = no burn')
DIAGNOSTICS = Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', '', 'all nodes',
                    'faults, rejected inputs, burn reasons')

ALL_TOPICS: tuple[Topic, ...] = (
    CLOCK, TRUTH_TELESCOPE, TRUTH_RELATIVE, TRUTH_RELATIVE_ACCEL, TRUTH_ATTITUDE,
    SENSOR_SHEAR, SENSOR_RANGE, SENSOR_ATTITUDE, GNC_ESTIMATE, GNC_ACCEL_ESTIMATE,
    GNC_DELTA_V, GNC_THRUSTER, DIAGNOSTICS,
)
TOPIC_BY_NAME = {t.name: t for t in ALL_TOPICS}

GRAPH_NODES = (NODE_ENV, NODE_SHEAR, NODE_RANGE, NODE_ATTITUDE, NODE_ESTIMATOR, NODE_CONTROLLER,
               NODE_ALLOCATOR)



def publishers_of(topic: str) -> tuple[str, ...]:
    """The node(s) the graph assigns to publish `topic` (every node of the graph and the recorder
    for /diagnostics): the only senders a node of the graph accepts on it."""
    if topic == DIAGNOSTICS.name:
        return (*GRAPH_NODES, NODE_RECORDER)
    return (TOPIC_BY_NAME[topic].publisher,)


# QoS: reliable, keep-last deep enough that a slow recorder loses nothing in lockstep (a tick
# publishes at most a few messages per topic and the loop waits for the allocator each tick).
QOS_DEPTH = 1000


# Who subscribes to what (besides optional tools such as echo): the start-up handshake waits until
# every publisher sees at least this many matched subscriptions.
SUBSCRIBERS: dict[str, tuple[str, ...]] = {
    CLOCK.name: (NODE_ESTIMATOR, NODE_RECORDER),
    TRUTH_TELESCOPE.name: (NODE_RECORDER,),
    TRUTH_RELATIVE.name: (NODE_SHEAR, NODE_RANGE, NODE_RECORDER),
    TRUTH_RELATIVE_ACCEL.name: (NODE_SHEAR, NODE_RANGE, NODE_RECORDER),
    TRUTH_ATTITUDE.name: (NODE_ATTITUDE, NODE_RECORDER),
    SENSOR_SHEAR.name: (NODE_ESTIMATOR, NODE_RECORDER),
    SENSOR_RANGE.name: (NODE_ESTIMATOR, NODE_RECORDER),
    SENSOR_ATTITUDE.name: (NODE_ALLOCATOR, NODE_RECORDER),
    GNC_ESTIMATE.name: (NODE_CONTROLLER, NODE_RECORDER),
    GNC_ACCEL_ESTIMATE.name: (NODE_CONTROLLER, NODE_RECORDER),
    GNC_DELTA_V.name: (NODE_ESTIMATOR, NODE_ALLOCATOR, NODE_RECORDER),
    GNC_THRUSTER.name: (NODE_ENV, NODE_RECORDER),
    DIAGNOSTICS.name: (NODE_ENV, NODE_RECORDER),
}

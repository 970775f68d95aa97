"""The project's vocabulary: dataclasses (types), topic names and QoS (topics), parameter specs
(params), and the only module that knows ROS message classes (ros)."""

"""The ROS shell kit every node shell uses: the node base and `run_node` (`node`), and the
dataclass → rclpy message builders (`messages`). The vocabulary it builds on, `starshade_msgs_py`,
needs no ROS."""

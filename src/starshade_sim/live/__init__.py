"""Fed a live graph: topic echo and list, bag replay, fault injection (rclpy)."""

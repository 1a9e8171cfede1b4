"""ROS message <-> core types; reads fields by name and imports no rclpy."""

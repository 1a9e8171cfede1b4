"""The method's core: numpy/torch only, no rclpy and no *_msgs imports."""

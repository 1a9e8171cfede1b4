"""The loopback rule for DDS: rclpy may start only with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain id."""
from __future__ import annotations

import os


def loopback_ros_env_problem() -> str | None:
    """Why rclpy must not start in this environment, or None if DDS stays on loopback."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return "ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST (run the suite via scripts/test.sh)"
    if not os.environ.get("ROS_DOMAIN_ID", "").isdigit():
        return "ROS_DOMAIN_ID must be set to a number (run the suite via scripts/test.sh)"
    return None


def guarded_init(real_init):
    def init(*args, **kwargs):
        problem = loopback_ros_env_problem()
        if problem:
            raise RuntimeError(f"refusing to start rclpy: {problem}")
        return real_init(*args, **kwargs)

    return init

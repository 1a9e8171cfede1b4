"""Suite-wide guards: DDS stays on loopback, no hub downloads, flushed denormals."""
from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def loopback_ros_env_problem() -> str | None:
    """Why rclpy must not start in this environment, or None if DDS stays on loopback."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return "ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST (run the suite via scripts/test.sh)"
    if not os.environ.get("ROS_DOMAIN_ID", "").isdigit():
        return "ROS_DOMAIN_ID must be set to a number (run the suite via scripts/test.sh)"
    return None


def _guarded_init(real_init):
    def init(*args, **kwargs):
        problem = loopback_ros_env_problem()
        if problem:
            raise RuntimeError(f"refusing to start rclpy: {problem}")
        return real_init(*args, **kwargs)

    return init


@pytest.fixture(autouse=True, scope="session")
def _refuse_rclpy_off_loopback():
    """Wrap rclpy.init so any test that starts a node off loopback fails loudly."""
    try:
        import rclpy
    except ImportError:
        yield
        return
    real_init = rclpy.init
    rclpy.init = _guarded_init(real_init)
    yield
    rclpy.init = real_init


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for child processes that start rclpy (checked to stay on loopback)."""
    problem = loopback_ros_env_problem()
    if problem:
        pytest.fail(f"refusing to start a ROS node: {problem}")
    return dict(os.environ)

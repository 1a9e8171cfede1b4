"""Suite-wide guards: DDS stays on loopback, no hub downloads, flushed denormals."""
from __future__ import annotations

import os
import sys

import poseprobe_ros  # noqa: F401 -- first: it sets numpy's BLAS thread count before numpy loads

import pytest

from ros_guard import guarded_init, loopback_ros_env_problem

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """Hypothesis needs subnormal floats; the torch code flushes them (MEASURED.md: 80x slower matmuls
    otherwise), a process-wide switch. Lift it for the duration of each property test only."""
    torch = sys.modules.get("torch")
    if torch is None or not getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
        return (yield)
    torch.set_flush_denormal(False)
    try:
        return (yield)
    finally:
        torch.set_flush_denormal(True)


@pytest.fixture(autouse=True, scope="session")
def _refuse_rclpy_off_loopback():
    """Wrap rclpy.init so any test that starts a node off loopback fails loudly."""
    try:
        import rclpy
    except ImportError:
        yield
        return
    real_init = rclpy.init
    rclpy.init = guarded_init(real_init)
    yield
    rclpy.init = real_init


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for child processes that start rclpy (checked to stay on loopback)."""
    problem = loopback_ros_env_problem()
    if problem:
        pytest.fail(f"refusing to start a ROS node: {problem}")
    return dict(os.environ)

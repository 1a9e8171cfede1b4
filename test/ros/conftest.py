"""Fixtures of the node tests: an in-process rclpy listener on the loopback-only UDPv4 profile."""
from __future__ import annotations

import pytest

import rosutil


@pytest.fixture
def dds(ros_env, tmp_path, monkeypatch):
    """(child env, listener node, executor): the env carries the UDPv4-loopback profile for children too."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    env = rosutil.loopback_env(ros_env, tmp_path)
    for key in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        monkeypatch.setenv(key, env[key])
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("probe_node_test_listener", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield env, node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)

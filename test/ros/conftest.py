"""Fixtures of the node tests: an in-process rclpy listener on the loopback-only UDPv4 profile."""
from __future__ import annotations

import pytest

import rosutil


@pytest.fixture
def dds(ros_env, tmp_path, monkeypatch):
    """(child env, listener node, executor): the env carries the UDPv4-loopback profile for children too."""
    yield from _listener(rosutil.loopback_env(ros_env, tmp_path), monkeypatch)


@pytest.fixture(params=["udp_loopback", "shm"])
def dds_shm_on_off(request, ros_env, tmp_path, monkeypatch):
    """As `dds`, once with UDPv4 loopback only and once with Fast DDS shared memory in front of it."""
    yield from _listener(rosutil.loopback_env(ros_env, tmp_path, shm=request.param == "shm"), monkeypatch)


def _listener(env, monkeypatch):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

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

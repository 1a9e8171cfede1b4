"""The suite refuses to start rclpy unless DDS is confined to loopback."""
from __future__ import annotations

import ros_guard


def test_guard_rejects_missing_range(monkeypatch):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "5")
    assert "LOCALHOST" in ros_guard.loopback_ros_env_problem()


def test_guard_rejects_missing_domain(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert "ROS_DOMAIN_ID" in ros_guard.loopback_ros_env_problem()


def test_guarded_init_raises_off_loopback(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    called = []
    init = ros_guard.guarded_init(lambda *a, **k: called.append(1))
    try:
        init()
    except RuntimeError as err:
        assert "refusing" in str(err)
    else:
        raise AssertionError("rclpy.init was allowed off loopback")
    assert not called


def test_suite_runs_on_loopback():
    assert ros_guard.loopback_ros_env_problem() is None

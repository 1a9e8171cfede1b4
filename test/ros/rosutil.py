"""Helpers for the node tests: loopback-only Fast DDS profile, child processes, steady-clock waits."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PYTHON = str(REPO / ".venv" / "bin" / "python")
FIXTURES = Path(__file__).resolve().parent / "fixtures"
SHARED_BAGS = SHARED_BAGS_DIR

# UDPv4 on 127.0.0.1 only, no shared memory: data arrives even where processes do not share /dev/shm.
FASTDDS_UDP_LOOPBACK = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_loopback_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_loopback</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


# The same, with shared memory first: Fast DDS sends between local processes through /dev/shm where it can.
FASTDDS_SHM_UDP_LOOPBACK = FASTDDS_UDP_LOOPBACK.replace(
    "  </transport_descriptors>",
    "    <transport_descriptor>\n      <transport_id>shm</transport_id>\n      <type>SHM</type>\n"
    "    </transport_descriptor>\n  </transport_descriptors>",
).replace(
    "<userTransports><transport_id>udp_loopback</transport_id></userTransports>",
    "<userTransports><transport_id>shm</transport_id><transport_id>udp_loopback</transport_id></userTransports>",
)


def loopback_env(base: dict[str, str], tmp_path: Path, shm: bool = False) -> dict[str, str]:
    """`base` (the ros_env fixture) plus the UDPv4-loopback Fast DDS profile (with `shm`, shared memory too)."""
    profile = tmp_path / ("fastdds_shm_udp_loopback.xml" if shm else "fastdds_udp_loopback.xml")
    profile.write_text(FASTDDS_SHM_UDP_LOOPBACK if shm else FASTDDS_UDP_LOOPBACK)
    env = dict(base)
    env.update(
        FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
        FASTDDS_DEFAULT_PROFILES_FILE=str(profile),
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        PYTHONUNBUFFERED="1",
        HF_HUB_OFFLINE="1",
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
        PYTHONPATH=os.pathsep.join(p for p in (str(REPO), base.get("PYTHONPATH", "")) if p),
    )
    return env


def start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Start a child (stdout+stderr into `log`) in its own process group."""
    handle = open(log, "wb")
    return subprocess.Popen(
        ["nice", "-n", "10", *args], env=env, stdout=handle, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True
    )


# The node's relative input names remapped onto the capture contract's topics.
CONTRACT_REMAPS = ("image:=/camera/image_raw", "probe_mask:=/probe/mask", "camera_info:=/camera/camera_info")


def start_node(env: dict[str, str], log: Path, *params: str) -> subprocess.Popen:
    """probe_node with the shipped params file, `-p name:=value` overrides and the contract remaps."""
    ros_args = ["--ros-args", "--params-file", str(REPO / "config" / "probe_node.yaml")]
    for p in params:
        ros_args += ["-p", p]
    for r in CONTRACT_REMAPS:
        ros_args += ["-r", r]
    return start([PYTHON, "-m", "poseprobe_ros.node", *ros_args], env, log)


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
    """Send `sig` to the child itself and wait for its exit code (kill after `timeout`)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            return -9
    return proc.returncode


def wait_for(predicate, timeout: float, poll: float = 0.05) -> bool:
    """Poll `predicate` on the steady clock until true or `timeout` seconds passed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())


def rss_mb(pid: int) -> tuple[float, float]:
    """(current RSS, peak RSS) in MiB of a process, from /proc."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value.strip()
    return int(fields["VmRSS"].split()[0]) / 1024.0, int(fields["VmHWM"].split()[0]) / 1024.0


def tail(log: Path, n: int = 40) -> str:
    try:
        return "\n".join(log.read_text(errors="replace").splitlines()[-n:])
    except FileNotFoundError:
        return "(no log)"


def spin_until(executor, predicate, timeout: float) -> bool:
    """Spin an rclpy executor until `predicate()` or `timeout` (steady clock)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if predicate():
            return True
    return bool(predicate())


class LatestDiagnostics:
    """The latest value of every /diagnostics key ('_message': the status message), from a subscription on `node`."""

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from msg_conventions.qos import RELIABLE, to_rclpy

        self._lock = threading.Lock()
        self._values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, to_rclpy(RELIABLE))

    def _on_diag(self, msg) -> None:
        with self._lock:
            self._values.update({kv.key: kv.value for kv in msg.status[0].values})
            self._values["_message"] = msg.status[0].message

    def get(self, key: str) -> str:
        """The latest value of `key`, '' before it arrived."""
        with self._lock:
            return self._values.get(key, "")

    def snapshot(self) -> dict[str, str]:
        with self._lock:
            return dict(self._values)


def python_cmd(script: Path, *args: str) -> list[str]:
    return [PYTHON, str(script), *args]

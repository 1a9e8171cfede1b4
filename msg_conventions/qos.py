"""QoS profiles of the capture contract and of the node, as plain data (no rclpy needed).

Convention: a `QosSpec` is what rosbag2 records as `offered_qos_profiles`; `to_rclpy`
builds the matching `rclpy.qos.QoSProfile` and is the only place that imports rclpy.
Durations that rosbag2 writes as "infinite" are (9223372036, 854775807) sec/nsec.
"""
from __future__ import annotations

from dataclasses import dataclass

# rosbag2's spelling of an unset (infinite) duration: INT64_MAX nanoseconds split in sec/nsec.
INFINITE_DURATION = (9223372036, 854775807)


@dataclass(frozen=True)
class QosSpec:
    """One QoS profile, field names as rosbag2 writes them."""

    history: str = "keep_last"
    """'keep_last' or 'keep_all'."""
    depth: int = 10
    """Queue depth for keep_last."""
    reliability: str = "reliable"
    """'reliable' or 'best_effort'."""
    durability: str = "volatile"
    """'volatile' or 'transient_local' (latched)."""

    def __post_init__(self) -> None:
        if self.history not in ("keep_last", "keep_all"):
            raise ValueError(f"history must be keep_last or keep_all, got {self.history!r}")
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be reliable or best_effort, got {self.reliability!r}")
        if self.durability not in ("volatile", "transient_local"):
            raise ValueError(f"durability must be volatile or transient_local, got {self.durability!r}")
        if self.depth < 0:
            raise ValueError(f"depth must be >= 0, got {self.depth}")


# Sensor streams: drop rather than queue (ROS `qos_profile_sensor_data`).
SENSOR_DATA = QosSpec(history="keep_last", depth=5, reliability="best_effort", durability="volatile")
# Latched values published once (a camera_info, a mesh): late joiners still get the last one.
LATCHED = QosSpec(history="keep_last", depth=1, reliability="reliable", durability="transient_local")
# Results (keyframe poses, renders): reliable, late joiners get the last ten.
RESULTS = QosSpec(history="keep_last", depth=10, reliability="reliable", durability="transient_local")
# The arm's flange poses: reliable, deep enough for a 500 Hz stream between two spins of the node.
ARM_STREAM = QosSpec(history="keep_last", depth=100, reliability="reliable", durability="volatile")
# The rclpy default for a publisher (what `ros2 bag record` shows for an ordinary topic).
RELIABLE = QosSpec(history="keep_last", depth=10, reliability="reliable", durability="volatile")

PROFILES: dict[str, QosSpec] = {
    "reliable": RELIABLE,
    "sensor_data": SENSOR_DATA,
    "transient_local": LATCHED,
    "latched": LATCHED,
    "results": RESULTS,
}


def qos_spec(name_or_spec: str | QosSpec) -> QosSpec:
    """The spec named 'reliable', 'sensor_data', 'transient_local'/'latched' or 'results' (or a spec itself)."""
    if isinstance(name_or_spec, QosSpec):
        return name_or_spec
    try:
        return PROFILES[name_or_spec]
    except KeyError:
        raise ValueError(f"unknown QoS profile {name_or_spec!r}; expected one of {sorted(PROFILES)}") from None


def offered_qos_profiles_yaml(spec: QosSpec | str, indent: int = 0) -> str:
    """The `offered_qos_profiles` YAML text rosbag2 (Jazzy) stores for one publisher with `spec`.

    Example: offered_qos_profiles_yaml("reliable").splitlines()[0] == "- history: keep_last"
    """
    spec = qos_spec(spec)
    sec, nsec = INFINITE_DURATION
    lines = [
        f"- history: {spec.history}",
        f"  depth: {spec.depth}",
        f"  reliability: {spec.reliability}",
        f"  durability: {spec.durability}",
    ]
    for name in ("deadline", "lifespan"):
        lines += [f"  {name}:", f"    sec: {sec}", f"    nsec: {nsec}"]
    lines += ["  liveliness: automatic", "  liveliness_lease_duration:", f"    sec: {sec}", f"    nsec: {nsec}"]
    lines += ["  avoid_ros_namespace_conventions: false"]
    pad = " " * indent
    return "\n".join(pad + line for line in lines)


def to_rclpy(spec: QosSpec | str):
    """An `rclpy.qos.QoSProfile` for `spec` (rclpy imported here only)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = qos_spec(spec)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST if spec.history == "keep_last" else HistoryPolicy.KEEP_ALL,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local" else DurabilityPolicy.VOLATILE
        ),
    )


@dataclass(frozen=True)
class OfferedQos:
    """What a discovered publisher offers, as lower-case policy names (rclpy's enum names, lower-cased)."""

    reliability: str
    durability: str

    def line(self) -> str:
        return f"{self.reliability}/{self.durability}"


def adapted_reliability(offered: list[OfferedQos]) -> str | None:
    """rosbag2's rule: 'reliable' when every publisher offers reliable, else 'best_effort' (it matches all);
    None while no publisher is discovered (the caller asks again later)."""
    if not offered:
        return None
    return "reliable" if all(o.reliability == "reliable" for o in offered) else "best_effort"


def adapted_stream(offered: list[OfferedQos], base: QosSpec = SENSOR_DATA) -> QosSpec | None:
    """`base` with the adapted reliability (volatile: it matches latched publishers too); None while none is offered."""
    reliability = adapted_reliability(offered)
    if reliability is None:
        return None
    return QosSpec(history=base.history, depth=base.depth, reliability=reliability, durability="volatile")


def adopted_latched(offered: list[OfferedQos]) -> QosSpec | None:
    """LATCHED once a transient-local publisher is discovered (its last value then reaches us), else None."""
    return LATCHED if any(o.durability == "transient_local" for o in offered) else None


def describe_offered(offered: list[OfferedQos]) -> str:
    """'2 publishers offer reliable/volatile, best_effort/volatile' or 'no publisher discovered'."""
    if not offered:
        return "no publisher discovered"
    lines = ", ".join(o.line() for o in offered)
    return f"{len(offered)} publisher{'s' if len(offered) > 1 else ''} offer{'' if len(offered) > 1 else 's'} {lines}"

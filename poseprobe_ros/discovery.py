"""Subscriptions made once a publisher is discovered, adopting the QoS it offers (as rosbag2 and camera_calibration
do); the decisions are plain functions in `msg_conventions.qos`, rclpy's default callbacks warn on a later mismatch."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions

from msg_conventions.qos import OfferedQos, QosSpec, describe_offered, to_rclpy


def offered_qos(node: Node, topic: str) -> list[OfferedQos]:
    """What every discovered publisher of `topic` (a resolved name) offers."""
    return [
        OfferedQos(info.qos_profile.reliability.name.lower(), info.qos_profile.durability.name.lower())
        for info in node.get_publishers_info_by_topic(topic)
    ]


def explicit_override(node: Node, topic: str, policy: str = "reliability") -> bool:
    """True when the user set qos_overrides.<topic>.subscription.<policy> (command line or params file)."""
    # rclpy keeps the start-up overrides here; a declared parameter cannot tell an explicit value from its default
    return f"qos_overrides.{topic}.subscription.{policy}" in getattr(node, "_parameter_overrides", {})


@dataclass
class _Pending:
    msg_type: Any
    name: str
    callback: Callable[[Any], None]
    decide: Callable[[list[OfferedQos]], QosSpec | None]
    overridable: bool


class DiscoveredSubscriptions:
    """Subscriptions that wait for their publishers: `poll()` creates each once `decide(offered)` names a QoS."""

    def __init__(self, node: Node, group: Any, log: Callable[[str, str], None]) -> None:
        self._node = node
        self._group = group
        self._log = log
        self._pending: list[_Pending] = []
        self.reliability: dict[str, str] = {}
        """Resolved topic -> the reliability subscribed with (after qos_overrides), once subscribed."""

    def subscribe(self, msg_type: Any, name: str, callback: Callable[[Any], None], spec: QosSpec,
                  overridable: bool = True):
        """Subscribe now with `spec`; qos_overrides.<topic>.subscription.* apply when `overridable`."""
        options = QoSOverridingOptions.with_default_policies() if overridable else None
        sub = self._node.create_subscription(msg_type, name, callback, to_rclpy(spec), callback_group=self._group,
                                             qos_overriding_options=options)
        self.reliability[self._node.resolve_topic_name(name)] = sub.qos_profile.reliability.name.lower()
        return sub

    def when_discovered(self, msg_type: Any, name: str, callback: Callable[[Any], None],
                        decide: Callable[[list[OfferedQos]], QosSpec | None], overridable: bool = True) -> None:
        """Subscribe once `decide(what the publishers offer)` is not None (checked at each `poll()`)."""
        self._pending.append(_Pending(msg_type, name, callback, decide, overridable))

    def poll(self) -> None:
        """Create the subscriptions whose publishers are now discovered (the node's poll timer calls this)."""
        for pending in list(self._pending):
            topic = self._node.resolve_topic_name(pending.name)
            offered = offered_qos(self._node, topic)
            spec = pending.decide(offered)
            if spec is None:
                continue
            self._pending.remove(pending)
            self.subscribe(pending.msg_type, pending.name, pending.callback, spec, pending.overridable)
            self._log("info", f"{topic}: {describe_offered(offered)}; subscribed {spec.reliability} {spec.durability}")

    def hint(self, topic: str) -> str:
        """What the publishers of `topic` offer and how we subscribed: the cause part of a 'no input' warning."""
        offered = describe_offered(offered_qos(self._node, topic))
        mine = self.reliability.get(topic)
        if mine is None:
            return f"{offered}; not subscribed yet (waiting for a publisher)"
        if mine == "best_effort":
            return (f"{offered}; subscribed best_effort (a large image sent best effort loses fragments: "
                    "publish reliable, a smaller image, or over shared memory)")
        return f"{offered}; subscribed {mine}"

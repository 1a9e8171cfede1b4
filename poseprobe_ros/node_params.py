"""probe_node's parameters, generated from the configuration tree (config_tree.py); no rclpy.

Every leaf whose field metadata has "param" is a parameter (its field's name or the alias given); its
default, description, range and read-only flag come from the tree. `probe_size` (the pipeline's, metres)
is a double array: [side] for a cube, [x, y, z] for a box, [0.0] (the default) = unknown.
`python -m poseprobe_ros.node_params > config/probe_node.yaml` writes the shipped parameters file.
"""
from __future__ import annotations

import json
import re
import sys
import typing
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from msg_conventions import topics
from poseprobe_ros.config_tree import Leaf, leaves, set_leaf
from poseprobe_ros.session.config import SessionConfig

NODE_NAME = "probe_node"
UNKNOWN_SIZE = [0.0]
"""A tuple-or-None leaf (probe_size) as a parameter: this array means None (unknown)."""


@dataclass
class NodeConfig:
    """The node's own settings, beside the session's."""

    output_dir: str = field(default="poseprobe_results", metadata={"param": True})
    """Folder ~/save writes the results into."""
    diagnostics_period_s: float = field(default=1.0, metadata={"param": True, "above": 0.0, "read_only": True})
    """Period of /diagnostics (s)."""
    arm_pose_topic: str = field(default=topics.ARM_POSE, metadata={"param": True, "read_only": True})
    """T_base_flange (geometry_msgs/PoseStamped) of the arm cell."""
    publish_tf_static: bool = field(default=True, metadata={"param": True, "read_only": True})
    """The arm calibration on /tf_static too: flange -> camera, base -> probe (needs tf2_msgs)."""


@dataclass
class ProbeNodeConfig:
    """The node's whole tree: the session's settings and its own."""

    session: SessionConfig = field(default_factory=SessionConfig)
    """The anytime session (session/config.py)."""
    node: NodeConfig = field(default_factory=NodeConfig)
    """The node's own settings."""


def _first_sentence(text: str) -> str:
    """Up to the first '. ' that ends a sentence (the yaml's comment)."""
    match = re.search(r"\.\s+(?=[A-Z(])", text)
    return text if match is None else text[:match.start() + 1]


def _is_array(leaf: Leaf) -> bool:
    """True for a leaf that travels as a double array (a tuple in its type, e.g. probe_size)."""
    return any(typing.get_origin(a) is tuple for a in typing.get_args(leaf.type))


@dataclass(frozen=True)
class NodeParameter:
    """One declared parameter: its name and the tree leaf it sets."""

    name: str
    leaf: Leaf

    @property
    def read_only(self) -> bool:
        return self.leaf.read_only

    @property
    def default(self) -> Any:
        """The default as a ROS parameter value."""
        return self.to_ros(self.leaf.default)

    @property
    def description(self) -> str:
        """The field's docstring, with the array convention and 'Fixed at start-up.' where they apply."""
        return self.summary(self.leaf.description)

    def summary(self, text: str | None = None) -> str:
        """`text` (default: the docstring's first sentence) with the array convention and read-only note."""
        text = _first_sentence(self.leaf.description) if text is None else text
        if _is_array(self.leaf):
            text += " As a parameter: [side] or [x, y, z]; [0.0] = unknown."
        return text + (" Fixed at start-up." if self.read_only else "")

    def to_ros(self, value: Any) -> Any:
        """A tree value as a parameter value (None -> [0.0], a scalar or tuple -> a list for array leaves)."""
        if not _is_array(self.leaf):
            return value
        if value is None:
            return list(UNKNOWN_SIZE)
        return [float(v) for v in (value if isinstance(value, (tuple, list)) else [value])]

    def from_ros(self, value: Any) -> Any:
        """A parameter value as the tree's ([0.0] -> None, [x] -> x, [x, y, z] -> a tuple)."""
        if not _is_array(self.leaf):
            return value
        items = [float(v) for v in value]
        if items == UNKNOWN_SIZE:
            return None
        return items[0] if len(items) == 1 else tuple(items)


@lru_cache(maxsize=None)
def node_parameters() -> dict[str, NodeParameter]:
    """Parameter name -> NodeParameter, in the tree's order; a name given twice is an error."""
    params: dict[str, NodeParameter] = {}
    for leaf in leaves(ProbeNodeConfig):
        if leaf.param is None:
            continue
        if leaf.param in params:
            raise RuntimeError(f"parameter {leaf.param} names both {params[leaf.param].leaf.path} and {leaf.path}")
        params[leaf.param] = NodeParameter(leaf.param, leaf)
    return params


def config_from_values(values: dict[str, Any]) -> ProbeNodeConfig:
    """The node's tree from parameter values (validated; ConfigError names the parameter)."""
    params = node_parameters()
    config = ProbeNodeConfig()
    for name, value in values.items():
        config = set_leaf(config, params[name].leaf.path, params[name].from_ros(value))
    config.session.validate()
    return config


def _yaml_value(value: Any) -> str:
    """A parameter value in YAML (strings quoted: YAML reads a bare y/n/on/off as a boolean)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, (str, list)) else repr(value)


_YAML_TAIL = """\
    # image and probe_mask adapt to their publishers (reliable when every publisher is, else best_effort;
    # keep_last 5, volatile); an explicit override wins, e.g.:
    # qos_overrides./image.subscription.reliability: "best_effort"
    # qos_overrides./probe_mask.subscription.depth: 10
"""


def params_yaml() -> str:
    """config/probe_node.yaml: every parameter at its default, its description as the comment."""
    lines = [
        "# probe_node parameters (defaults), generated by `python -m poseprobe_ros.node_params` from the config",
        "# dataclasses' fields and docstrings. Strings are quoted: YAML reads a bare y/n/on/off as a boolean. Run:",
        "# ros2 run poseprobe_ros probe_node --ros-args --params-file config/probe_node.yaml",
        f"{NODE_NAME}:", "  ros__parameters:",
    ]
    for p in node_parameters().values():
        lines.append(f"    {p.name}: {_yaml_value(p.default)}  # {p.summary()}")
    return "\n".join(lines) + "\n" + _YAML_TAIL


if __name__ == "__main__":
    sys.stdout.write(params_yaml())

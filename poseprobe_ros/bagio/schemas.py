"""ROS 2 message definitions for MCAP schemas, concatenated the way rosbag2 stores them.

Convention: the schema data of a `ros2msg` schema is the root `.msg` text followed,
for every (transitive) dependency, by a blank line, 80 `=` characters and
`MSG: pkg/Type`, then that dependency's `.msg` text. Dependencies of one type are
visited in sorted name order, depth first, each type written once (this is the
order rosbag2's message-definition cache produces). The `.msg` files come from the
installed ROS wheels' `share/` folders, never from the network.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from poseprobe_ros.core.errors import BagError

DELIMITER = "=" * 80 + "\n"

# Built-in field types of the .msg language (anything else names a message).
PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)

_ARRAY_OR_BOUND = re.compile(r"(\[[^\]]*\])|(<=\d+)")


def split_type_name(msgtype: str) -> tuple[str, str]:
    """('sensor_msgs', 'Image') from 'sensor_msgs/msg/Image' or 'sensor_msgs/Image'."""
    parts = msgtype.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"message type {msgtype!r}: expected 'pkg/msg/Type' or 'pkg/Type'")


def full_type_name(msgtype: str) -> str:
    """'pkg/msg/Type' (the name rosbag2 stores in schemas and metadata)."""
    pkg, name = split_type_name(msgtype)
    return f"{pkg}/msg/{name}"


def share_dirs() -> list[Path]:
    """Folders that may hold `<pkg>/msg/<Type>.msg`: ament prefixes, then this interpreter's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


def _find_interface_file(msgtype: str, suffix: str) -> Path | None:
    pkg, name = split_type_name(msgtype)
    for share in share_dirs():
        candidate = share / pkg / "msg" / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


@lru_cache(maxsize=None)
def msg_text(msgtype: str) -> str:
    """The `.msg` file text of one type, exactly as installed."""
    path = _find_interface_file(msgtype, ".msg")
    if path is None:
        dirs = ", ".join(str(d) for d in share_dirs()) or "(none)"
        raise BagError(f"no .msg definition for {msgtype!r} in the installed share folders {dirs}")
    return path.read_text(encoding="utf-8")


def msg_dependencies(msgtype: str, text: str) -> list[str]:
    """Sorted 'pkg/Type' names of the message types one `.msg` text uses directly."""
    pkg, _ = split_type_name(msgtype)
    deps: set[str] = set()
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant, not a field
        field_type = _ARRAY_OR_BOUND.sub("", tokens[0])
        if field_type in PRIMITIVE_TYPES:
            continue
        if "/" in field_type:
            dep_pkg, dep_name = split_type_name(field_type)
        else:
            dep_pkg, dep_name = pkg, field_type
        deps.add(f"{dep_pkg}/{dep_name}")
    return sorted(deps)


@lru_cache(maxsize=None)
def concatenated_definition(msgtype: str) -> str:
    """Schema data for `msgtype`: its `.msg` text with all dependencies appended (rosbag2 layout)."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_text(name)
        out = text
        for dep in msg_dependencies(name, text):
            if dep in seen:
                continue
            seen.add(dep)
            out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep)
        return out

    return append(msgtype)


@lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str | None:
    """The RIHS01 type hash from the installed `<Type>.json`, or None where not installed."""
    path = _find_interface_file(msgtype, ".json")
    if path is None:
        return None
    try:
        hashes = json.loads(path.read_text(encoding="utf-8")).get("type_hashes", [])
    except (OSError, ValueError):
        return None
    wanted = full_type_name(msgtype)
    for entry in hashes:
        if entry.get("type_name") == wanted:
            return entry.get("hash_string")
    return None

"""`--set SECTION.FIELD=VALUE` for the benchmark scripts: override one field of a (nested) dataclass config."""
from __future__ import annotations

import json


def apply_override(config, item: str) -> None:
    """SECTION.FIELD=VALUE onto config, VALUE parsed as JSON (numbers, true/false) or kept as a string."""
    path, _, raw = item.partition("=")
    *sections, name = path.split(".")
    target = config
    for sec in sections:
        target = getattr(target, sec)
    if not hasattr(target, name):
        raise SystemExit(f"--set {item}: no field {path!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    setattr(target, name, value)

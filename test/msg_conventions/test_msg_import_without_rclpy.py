"""msg_conventions (and the core it uses) import and convert with rclpy and every *_msgs package blocked."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import sys
    for name in ("rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "builtin_interfaces",
                 "visualization_msgs", "diagnostic_msgs", "rosidl_runtime_py"):
        sys.modules[name] = None  # any import of these now raises ImportError
    import importlib, pkgutil
    import msg_conventions
    names = [m.name for m in pkgutil.iter_modules(msg_conventions.__path__)]
    for name in names:
        importlib.import_module(f"msg_conventions.{name}")
    from types import SimpleNamespace
    import numpy as np
    from msg_conventions.image import image_to_rgb8
    msg = SimpleNamespace(height=1, width=2, encoding="bgr8", is_bigendian=0, step=8, data=bytes([1, 2, 3, 4, 5, 6, 0, 0]))
    assert image_to_rgb8(msg).tolist() == [[[3, 2, 1], [6, 5, 4]]]
    loaded = sorted(m for m in sys.modules if sys.modules[m] is not None and (m.startswith("rclpy") or m.endswith("_msgs")))
    assert not loaded, loaded
    print("OK", ",".join(sorted(names)))
    """
)


def test_imports_with_rclpy_blocked():
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    imported = set(result.stdout.split()[-1].split(","))
    assert {"camera_info", "fields", "frames", "image", "pose", "qos", "stamp", "topics", "tum"} <= imported

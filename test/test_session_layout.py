"""Size limits (issue 21): no class in the package over 300 lines, no function over 80; the session facade under 250."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "poseprobe_ros"
PACKAGE = ROOT / "session"
MAX_CLASS, MAX_FUNCTION, MAX_FACADE = 300, 80, 250


def _definitions():
    """(file, node) of every class and function definition in poseprobe_ros/, nested ones included."""
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                yield str(path.relative_to(ROOT)), node


def _lines(node: ast.AST) -> int:
    start = min([node.lineno] + [d.lineno for d in getattr(node, "decorator_list", [])])
    return node.end_lineno - start + 1


def test_the_package_is_where_the_importers_look():
    assert (PACKAGE / "__init__.py").is_file() and not (PACKAGE.parent / "session.py").exists()


def test_no_class_over_300_lines():
    big = [f"{f}:{n.name} {_lines(n)}" for f, n in _definitions() if isinstance(n, ast.ClassDef)
           and _lines(n) > MAX_CLASS]
    assert not big, big


def test_no_function_over_80_lines():
    big = [f"{f}:{n.name} {_lines(n)}" for f, n in _definitions() if not isinstance(n, ast.ClassDef)
           and _lines(n) > MAX_FUNCTION]
    assert not big, big


def test_facade_under_250_lines():
    facade = [n for f, n in _definitions() if isinstance(n, ast.ClassDef) and n.name == "ProbeSession"]
    assert len(facade) == 1 and _lines(facade[0]) < MAX_FACADE, [_lines(n) for n in facade]


def test_every_name_importers_use_is_exported():
    import poseprobe_ros.session as session

    for name in ("ProbeSession", "SessionConfig", "SessionState", "SessionStatus", "KeyframePose", "RenderOutput",
                 "pose_moved", "scaled_camera"):
        assert hasattr(session, name), name

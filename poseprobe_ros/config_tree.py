"""One configuration tree: the leaves of nested config dataclasses, read and set by dotted path.

A leaf carries its path (`selection.max_keyframes`), type, default, description (the string literal right
after the field in its class's source) and what its field's `metadata` says:

- `"param"`: True or a name: a node parameter, named by the field or by this alias (`pair_buffer_size`);
- `"range"`: (lo, hi) inclusive bounds, None = open; `"above"`: a strict lower bound (> above);
- `"choices"`: the allowed values; `"read_only"`: fixed at start-up;
- `"leaf"`: (on an option dataclass such as replay's) the tree path the option sets.

A dataclass may name `CONFIG_ALIASES = {"sub.path": "other.path"}`: the sub path is set through the other one
(the session's `device` is the pipeline's) and is not listed. The node's parameters, replay's flags and
`replay_bag --set` all come from here. No rclpy.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from dataclasses import dataclass
from typing import Any, Mapping

from poseprobe_ros.core.errors import ConfigError

_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")
_NONE = ("none", "null", "")


@dataclass(frozen=True)
class Leaf:
    """One setting of the tree: where it is, what it holds and what it may hold."""

    path: str
    type: Any
    default: Any
    description: str
    meta: Mapping[str, Any]

    @property
    def name(self) -> str:
        """The field's own name (the last part of the path)."""
        return self.path.rsplit(".", 1)[-1]

    @property
    def param(self) -> str | None:
        """The node parameter's name, or None when the leaf is not a node parameter."""
        param = self.meta.get("param")
        return None if not param else (self.name if param is True else str(param))

    @property
    def read_only(self) -> bool:
        return bool(self.meta.get("read_only", False))

    @property
    def choices(self) -> tuple | None:
        return self.meta.get("choices")

    @property
    def range(self) -> tuple | None:
        return self.meta.get("range")

    @property
    def above(self) -> float | None:
        return self.meta.get("above")

    def type_name(self) -> str:
        """The type as a reader writes it: `int`, `float | None`, `tuple[float, float, float]`."""
        return type_name(self.type)

    def constraint(self) -> str:
        """The allowed values in words ('' when any value of the type goes)."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        lo, hi = self.range or (None, None)
        if self.above is not None:
            return f"> {self.above}" + (f" and <= {hi}" if hi is not None else "")
        if lo is not None and hi is not None:
            return f"{lo}..{hi}"
        return f">= {lo}" if lo is not None else (f"<= {hi}" if hi is not None else "")

    def check(self, value: Any, label: str | None = None) -> None:
        """Raise ConfigError naming the leaf when `value` is outside its choices or range (None passes)."""
        if value is None or isinstance(value, (tuple, list)):
            return
        lo, hi = self.range or (None, None)
        bad = (self.choices is not None and value not in self.choices) or (lo is not None and value < lo) or (
            hi is not None and value > hi) or (self.above is not None and value <= self.above)
        if bad:
            raise ConfigError(f"{label or self.param or self.path}: {value!r}, expected {self.constraint()}")

    def convert(self, value: Any) -> Any:
        """`value` (text, or a Python value) as this leaf's type, checked; ConfigError names the path."""
        try:
            converted = convert(self.type, value)
        except (TypeError, ValueError):
            raise ConfigError(f"{self.path}: {value!r} is not a {self.type_name()}") from None
        self.check(converted, self.path)
        return converted


def type_name(tp: Any) -> str:
    """`tp` written as in an annotation, without the `typing.` prefixes."""
    return tp.__name__ if isinstance(tp, type) and not typing.get_args(tp) else str(tp).replace("typing.", "")


def convert(tp: Any, value: Any) -> Any:
    """`value` as type `tp` (bool, int, float, str, tuples, unions with None); text is parsed. ValueError if not."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return _convert_union(args, value)
    if origin is tuple:
        items = [s.strip() for s in value.split(",")] if isinstance(value, str) else list(value)
        if args and args[-1] is Ellipsis:
            return tuple(convert(args[0], item) for item in items)
        if len(items) != len(args):
            raise ValueError(f"{len(items)} values, expected {len(args)}")
        return tuple(convert(a, item) for a, item in zip(args, items))
    if isinstance(value, str):
        return _parse_text(tp, value.strip())
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(tp, type) and type(value) is tp:
        return value
    raise TypeError(f"{value!r} is not a {type_name(tp)}")


def _convert_union(args: tuple, value: Any) -> Any:
    """The first member of a union that takes `value` (None for 'none'/'null'/'' where None is a member)."""
    if type(None) in args and (value is None or (isinstance(value, str) and value.strip().lower() in _NONE)):
        return None
    for member in (a for a in args if a is not type(None)):
        try:
            return convert(member, value)
        except (TypeError, ValueError):
            continue
    raise ValueError(f"{value!r} fits none of {args}")


def _parse_text(tp: Any, text: str) -> Any:
    """A scalar from its text: bool (true/false/1/0/yes/no/on/off), int, float or str."""
    if tp is bool:
        if text.lower() in _TRUE + _FALSE:
            return text.lower() in _TRUE
        raise ValueError(text)
    if tp in (int, float, str):
        return tp(text)
    raise TypeError(f"cannot parse {type_name(tp)} from text")


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> the docstring written right after the field in `cls`'s source (one line, '' when none)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr) \
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
            docs[node.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs


def _walk(obj: Any, prefix: str, skip: frozenset[str]) -> list[Leaf]:
    """Leaves below the dataclass instance `obj`, defaults read from it; paths in `skip` left out."""
    cls = type(obj)
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    skip = skip | {prefix + k for k in getattr(cls, "CONFIG_ALIASES", {})}
    out: list[Leaf] = []
    for f in dataclasses.fields(cls):
        path, value = prefix + f.name, getattr(obj, f.name)
        if path in skip:
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            out += _walk(value, path + ".", skip)
        else:
            out.append(Leaf(path, hints[f.name], value, docs.get(f.name, ""), types.MappingProxyType(dict(f.metadata))))
    return out


@functools.lru_cache(maxsize=None)
def leaves(root: type) -> tuple[Leaf, ...]:
    """Every leaf of the dataclass `root` (defaults = a default-built `root()`), in field order."""
    return tuple(_walk(root(), "", frozenset()))


def find(root: type, path: str) -> Leaf:
    """The leaf at `path` (an alias path gives its target); ConfigError naming an unknown path."""
    path = resolve(root, path)
    for leaf in leaves(root):
        if leaf.path == path:
            return leaf
    raise ConfigError(f"{path}: unknown setting")


def resolve(root: type, path: str) -> str:
    """`path` with any CONFIG_ALIASES along the way replaced by their targets."""
    cls, prefix = root, ""
    for part in path.split("."):
        aliases = getattr(cls, "CONFIG_ALIASES", {})
        rest = path[len(prefix):]
        if rest in aliases:
            return prefix + aliases[rest]
        hints = typing.get_type_hints(cls) if dataclasses.is_dataclass(cls) else {}
        if part not in hints or not dataclasses.is_dataclass(hints[part]):
            return path
        cls, prefix = hints[part], prefix + part + "."
    return path


def get_leaf(obj: Any, path: str) -> Any:
    """The value at `path` in the dataclass instance `obj`."""
    for part in resolve(type(obj), path).split("."):
        obj = getattr(obj, part)
    return obj


def set_leaf(obj: Any, path: str, value: Any) -> Any:
    """A copy of `obj` with the leaf at `path` set to `value` (text is converted); ConfigError names the path."""
    leaf = find(type(obj), path)
    try:
        return _replaced(obj, leaf.path.split("."), leaf.convert(value))
    except ConfigError as exc:  # a dataclass's own check (__post_init__): say which leaf
        raise ConfigError(str(exc) if str(exc).startswith(leaf.path) else f"{leaf.path}: {exc}") from None


def _replaced(obj: Any, parts: list[str], value: Any) -> Any:
    """dataclasses.replace down the tree: `obj` with the field at `parts` set to `value`."""
    head = parts[0]
    new = value if len(parts) == 1 else _replaced(getattr(obj, head), parts[1:], value)
    return dataclasses.replace(obj, **{head: new})


def parse_assignment(text: str) -> tuple[str, str]:
    """'key.path=value' -> ('key.path', 'value'); ConfigError without an '='."""
    path, eq, value = text.partition("=")
    if not eq or not path.strip():
        raise ConfigError(f"--set {text!r}: expected key.path=value")
    return path.strip(), value


def check_leaves(obj: Any) -> None:
    """Raise ConfigError for the first leaf of `obj` outside its choices or range (validate()'s common part)."""
    for leaf in leaves(type(obj)):
        if leaf.choices or leaf.range or leaf.above is not None:
            leaf.check(get_leaf(obj, leaf.path))


def describe(root: type, indent: str = "  ") -> str:
    """Every leaf of `root` as 'path (type, default D, constraint)' over its description: a --help epilog."""
    lines = []
    for leaf in leaves(root):
        extra = ", ".join(x for x in (leaf.type_name(), f"default {leaf.default!r}", leaf.constraint()) if x)
        lines.append(f"{indent}{leaf.path} ({extra})")
        if leaf.description:
            lines += textwrap.wrap(leaf.description, 100, initial_indent=indent * 3, subsequent_indent=indent * 3)
    return "\n".join(lines)

"""Generic tools for dataclass configuration trees.

A config is a tree of dataclasses. Leaves are addressed by dotted keys
(``splat.iterations``, ``prior.kind``), the same names the ROS node declares as
parameters and ``--set key=value`` accepts. Values given as strings are coerced
to the field's declared type (bool, int, float, str, enums, optional values,
tuples and lists of those).
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Callable, Iterator
from typing import Any

from panoimager_ros.core.errors import ConfigError

_NONE_WORDS = ("none", "null", "~", "")


def _hints(obj: Any) -> dict[str, Any]:
    return typing.get_type_hints(type(obj))


def iter_leaves(cfg: Any, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    """Yield (dotted_key, value, declared_type) for every leaf of a dataclass tree."""
    hints = _hints(cfg)
    for f in dataclasses.fields(cfg):
        if not f.init or f.name.startswith("_"):
            continue
        value = getattr(cfg, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from iter_leaves(value, key + ".")
        else:
            yield key, value, hints.get(f.name, Any)


def flatten(cfg: Any) -> dict[str, Any]:
    """{dotted_key: plain value} with enums as their values and tuples as lists."""
    return {k: plain(v) for k, v, _ in iter_leaves(cfg)}


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict of a dataclass tree (for report.json / YAML)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        if not f.init or f.name.startswith("_"):
            continue
        v = getattr(cfg, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else plain(v)
    return out


def plain(v: Any) -> Any:
    """A config value as plain JSON data: enums by value, tuples as lists, dataclasses as dicts."""
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, (tuple, list)):
        return [plain(x) for x in v]
    return v


def set_value(cfg: Any, key: str, value: Any) -> None:
    """Set a leaf by dotted key, coercing ``value`` to the field type; unknown keys list the valid ones."""
    parts = key.split(".")
    node = cfg
    for part in parts[:-1]:
        child = getattr(node, part, None) if _has_field(node, part) else None
        if not dataclasses.is_dataclass(child):
            raise _unknown(cfg, key)
        node = child
    leaf = parts[-1]
    if not _has_field(node, leaf) or dataclasses.is_dataclass(getattr(node, leaf)):
        raise _unknown(cfg, key)
    typ = _hints(node)[leaf]
    try:
        setattr(node, leaf, coerce(value, typ))
    except (ValueError, TypeError) as exc:
        raise ConfigError(key, f"cannot use {value!r}: {exc}") from exc


def revalidate(cfg: Any, prefix: str = "") -> None:
    """Validate every node of the tree, children first; a ConfigError names the full dotted key.

    A node is checked by its ``validate()`` method when it has one, else by ``__post_init__``
    (the check a dataclass runs on construction), so values set by :func:`set_value` after
    construction are checked the same way. A node's error key is made a full dotted path from the
    root (``splat.iterations``, ``prior.classical.ratio_test``), whatever prefix the node gave it.
    """
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            revalidate(v, f"{prefix}{f.name}.")
    check = getattr(cfg, "validate", None) or getattr(cfg, "__post_init__", None)
    if check is None:
        return
    try:
        check()
    except ConfigError as exc:
        key = full_key(prefix.rstrip("."), exc.key)
        if key == exc.key:
            raise
        raise ConfigError(key, exc.problem) from None


def full_key(path: str, key: str) -> str:
    """The dotted key from the root of an error ``key`` raised by the node at ``path``.

    ``key`` may already be full (``charts.size`` at ``charts``), start at some ancestor
    (``classical.ratio_test`` at ``prior.classical``) or be relative (``iterations`` at ``splat``).
    """
    if not path:
        return key
    parts = path.split(".")
    for i in range(len(parts)):  # the longest tail of the path that the key starts with
        tail = ".".join(parts[i:])
        if key == tail or key.startswith(tail + "."):
            return ".".join(parts[:i] + [key])
    return f"{path}.{key}"


def apply_dict(cfg: Any, values: dict[str, Any], prefix: str = "") -> None:
    """Apply a nested (or dotted-key) dict of overrides to a config tree."""
    for k, v in values.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            apply_dict(cfg, v, key + ".")
        else:
            set_value(cfg, key, v)


def apply_overrides(cfg: Any, assignments: list[str]) -> None:
    """Apply ``key=value`` strings (the CLI's ``--set``)."""
    for a in assignments:
        if "=" not in a:
            raise ConfigError(a, "expected key=value")
        k, v = a.split("=", 1)
        set_value(cfg, k.strip(), v.strip())
    revalidate(cfg)


def _has_field(node: Any, name: str) -> bool:
    return dataclasses.is_dataclass(node) and any(f.name == name for f in dataclasses.fields(node))


def _unknown(cfg: Any, key: str) -> ConfigError:
    valid = ", ".join(k for k, _, _ in iter_leaves(cfg))
    return ConfigError(key, f"unknown key; valid keys: {valid}")


def coerce(value: Any, typ: Any) -> Any:
    """Coerce ``value`` (often a string) to the declared type ``typ``."""
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(value, typing.get_args(typ))
    if origin in (list, tuple):
        return _coerce_sequence(value, origin, typing.get_args(typ))
    if typ is Any:
        return value
    if isinstance(typ, type) and issubclass(typ, enum.Enum):
        return _coerce_enum(value, typ)
    if typ in _SCALARS:
        return _SCALARS[typ](value)
    return value


def _coerce_union(value: Any, args: tuple[Any, ...]) -> Any:
    if value is None or (isinstance(value, str) and value.strip().lower() in _NONE_WORDS and type(None) in args):
        if type(None) in args:
            return None
    errors = []
    for a in args:
        if a is type(None):
            continue
        try:
            return coerce(value, a)
        except (ValueError, TypeError) as exc:
            errors.append(str(exc))
    raise ValueError("; ".join(errors))


def _coerce_sequence(value: Any, origin: Any, args: tuple[Any, ...]) -> list[Any] | tuple[Any, ...]:
    items = value
    if isinstance(value, str):
        items = [s for s in (x.strip() for x in value.strip("[]()").split(",")) if s]
    inner = args[0] if args else Any
    conv = [coerce(x, inner) for x in items]
    return tuple(conv) if origin is tuple else conv


def _coerce_int(value: Any) -> int:
    if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
        raise ValueError(f"expected an integer, got {value!r}")
    return int(value)


def _coerce_float(value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"expected a number, got {value!r}")
    return float(value)


def _coerce_enum(value: Any, typ: type[enum.Enum]) -> enum.Enum:
    if isinstance(value, typ):
        return value
    s = str(value).strip()
    for m in typ:
        if s == m.value or s.lower() == str(m.value).lower() or s.upper() == m.name:
            return m
    raise ValueError(f"expected one of {', '.join(str(m.value) for m in typ)}")


def _coerce_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    s = str(value).strip().lower()
    if s in ("1", "true", "yes", "on"):
        return True
    if s in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected a boolean (true/false), got {value!r}")


_SCALARS: dict[Any, Callable[[Any], Any]] = {bool: _coerce_bool, int: _coerce_int, float: _coerce_float, str: str}

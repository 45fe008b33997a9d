"""Benchmark caches without pickles: a private cache folder and a safe ``.npz`` codec.

* :func:`cache_dir` is ``$XDG_CACHE_HOME/panoimager/<name>`` (default ``~/.cache``), or the
  folder an environment variable names; it is created with mode 0700 and refused when another
  user owns it or others may write into it (a predictable shared path must not feed us files).
* :func:`save` / :func:`load` store a tree of dataclasses, enums, lists, tuples, dicts, strings,
  numbers, numpy arrays and torch tensors as one ``.npz``: the arrays as entries, the structure
  as a JSON entry. Loading uses ``allow_pickle=False`` and rebuilds only dataclasses and enums
  defined in ``panoimager_ros`` modules, so a cache file can hold data, never code.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import json
import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError

PRIVATE_MODE = 0o700  # cache folders: owner only
STRUCTURE_KEY = "__structure__"  # npz entry holding the JSON structure
TRUSTED_PREFIX = "panoimager_ros."  # only classes of these modules are rebuilt


def cache_dir(name: str, env_var: str | None = None) -> Path:
    """The private cache folder ``name`` (created 0700); ``env_var`` may name another folder."""
    override = os.environ.get(env_var) if env_var else None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "panoimager"
    path = Path(override) if override else base / name
    for folder in ([base] if not override else []) + [path]:
        folder.mkdir(mode=PRIVATE_MODE, parents=True, exist_ok=True)
    st = path.stat()
    if st.st_uid != os.getuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise InputError(f"cache folder {path}", "expected a folder owned by this user that others cannot write "
                                                 f"(mode {oct(st.st_mode & 0o777)}, owner uid {st.st_uid})")
    if st.st_mode & 0o777 != PRIVATE_MODE:
        os.chmod(path, PRIVATE_MODE)
    return path


def _encode(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    import torch

    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, torch.Tensor):
        key = f"a{len(arrays)}"
        arrays[key] = obj.detach().cpu().numpy()
        return {"__tensor__": key}
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise InputError("cache value", "arrays of numbers, not of Python objects")
        key = f"a{len(arrays)}"
        arrays[key] = obj
        return {"__array__": key}
    if isinstance(obj, enum.Enum):
        return {"__enum__": _class_name(type(obj)), "value": _encode(obj.value, arrays)}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: _encode(getattr(obj, f.name), arrays) for f in dataclasses.fields(obj)}
        return {"__dataclass__": _class_name(type(obj)), "fields": fields}
    if isinstance(obj, (list, tuple)):
        return {"__list__" if isinstance(obj, list) else "__tuple__": [_encode(x, arrays) for x in obj]}
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise InputError("cache value", "dicts with string keys")
        return {"__dict__": {k: _encode(v, arrays) for k, v in obj.items()}}
    raise InputError("cache value", f"dataclasses, enums, containers, numbers and arrays, got {type(obj).__name__}")


def _class_name(cls: type) -> str:
    if not cls.__module__.startswith(TRUSTED_PREFIX):
        raise InputError(f"class {cls.__module__}.{cls.__qualname__}", f"a class of a {TRUSTED_PREFIX}* module")
    return f"{cls.__module__}:{cls.__qualname__}"


def _trusted_class(name: str) -> type:
    module, _, qualname = name.partition(":")
    if not module.startswith(TRUSTED_PREFIX) or not qualname:
        raise InputError(f"cache class {name!r}", f"a class of a {TRUSTED_PREFIX}* module")
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    if not isinstance(obj, type) or not (dataclasses.is_dataclass(obj) or issubclass(obj, enum.Enum)):
        raise InputError(f"cache class {name!r}", "a dataclass or an enum")
    return obj


def _decode(node: Any, arrays: Any) -> Any:
    import torch

    if not isinstance(node, dict):
        return node
    if "__array__" in node:
        return arrays[node["__array__"]]
    if "__tensor__" in node:
        return torch.from_numpy(np.array(arrays[node["__tensor__"]]))
    if "__enum__" in node:
        return _trusted_class(node["__enum__"])(_decode(node["value"], arrays))
    if "__dataclass__" in node:
        cls = _trusted_class(node["__dataclass__"])
        values = {k: _decode(v, arrays) for k, v in node["fields"].items()}
        init = {f.name for f in dataclasses.fields(cls) if f.init}
        obj = cls(**{k: v for k, v in values.items() if k in init})
        for k, v in values.items():
            if k not in init:
                setattr(obj, k, v)
        return obj
    if "__list__" in node:
        return [_decode(x, arrays) for x in node["__list__"]]
    if "__tuple__" in node:
        return tuple(_decode(x, arrays) for x in node["__tuple__"])
    if "__dict__" in node:
        return {k: _decode(v, arrays) for k, v in node["__dict__"].items()}
    raise InputError("cache structure", f"a known node kind, got keys {sorted(node)}")


def save(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` (see module doc) as one ``.npz``, atomically."""
    from panoimager_ros.io.atomic import atomic_path

    arrays: dict[str, np.ndarray] = {}
    structure = json.dumps(_encode(obj, arrays))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays, **{STRUCTURE_KEY: np.array(structure)})
    return Path(path)


def load(path: str | os.PathLike[str]) -> Any:
    """Read what :func:`save` wrote (no pickles, only panoimager_ros dataclasses and enums)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"cache file {path}", f"a readable .npz written by npz_cache.save ({exc})") from exc
    if STRUCTURE_KEY not in arrays:
        raise InputError(f"cache file {path}", f"an .npz with a {STRUCTURE_KEY} entry")
    return _decode(json.loads(str(arrays.pop(STRUCTURE_KEY))), arrays)

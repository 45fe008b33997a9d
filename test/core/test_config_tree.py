"""Tests of panoimager_ros/core/config_tree.py: dotted keys, coercion, validation."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import pytest

from panoimager_ros.core.config_tree import (
    apply_dict,
    apply_overrides,
    coerce,
    flatten,
    full_key,
    revalidate,
    set_value,
    to_dict,
)
from panoimager_ros.core.errors import ConfigError


class Color(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass
class Inner:
    sigma: float = 0.25  # a float
    kind: Color = Color.RED  # an enum
    scale: float | None = None  # optional

    def __post_init__(self) -> None:
        if self.sigma <= 0:
            raise ConfigError("inner.sigma", "must be > 0")


@dataclass
class Outer:
    n: int = 3  # an int
    flag: bool = False  # a bool
    states: tuple[str, ...] = ("A", "B")  # a tuple of strings
    inner: Inner = field(default_factory=Inner)


def test_flatten_and_to_dict_known_values() -> None:
    cfg = Outer()
    assert flatten(cfg) == {"n": 3, "flag": False, "states": ["A", "B"], "inner.sigma": 0.25,
                            "inner.kind": "red", "inner.scale": None}
    assert to_dict(cfg)["inner"] == {"sigma": 0.25, "kind": "red", "scale": None}


def test_set_value_coerces_strings() -> None:
    cfg = Outer()
    apply_overrides(cfg, ["n=5", "flag=true", "inner.kind=blue", "inner.scale=1.5", "states=X,Y,Z"])
    assert (cfg.n, cfg.flag, cfg.inner.kind, cfg.inner.scale, cfg.states) == (5, True, Color.BLUE, 1.5, ("X", "Y", "Z"))
    set_value(cfg, "inner.scale", "none")
    assert cfg.inner.scale is None


def test_unknown_key_lists_valid_keys() -> None:
    with pytest.raises(ConfigError, match=r"config 'inner\.nope'") as err:
        apply_overrides(Outer(), ["inner.nope=1"])
    assert "inner.sigma" in str(err.value) and "inner.nope" in str(err.value)
    with pytest.raises(ConfigError, match="config 'inner'"):
        set_value(Outer(), "inner", "3")  # a subtree is not a leaf


def test_bad_values_and_revalidation() -> None:
    with pytest.raises(ConfigError, match="config 'n'"):
        apply_overrides(Outer(), ["n=abc"])
    with pytest.raises(ConfigError, match=r"config 'inner\.kind'"):
        apply_overrides(Outer(), ["inner.kind=green"])
    with pytest.raises(ConfigError, match="sigma"):
        apply_overrides(Outer(), ["inner.sigma=-1"])
    with pytest.raises(ConfigError, match="config 'novalue'"):
        apply_overrides(Outer(), ["novalue"])


def test_apply_dict_round_trip() -> None:
    a = Outer(n=9, inner=Inner(sigma=0.5, kind=Color.BLUE))
    b = Outer()
    apply_dict(b, to_dict(a))
    assert flatten(a) == flatten(b)


def test_coerce_rejects_lossy_ints() -> None:
    with pytest.raises(ValueError, match=r"^expected an integer, got 1\.5$"):
        coerce(1.5, int)
    assert coerce("7", int) == 7 and coerce(True, bool) is True


@dataclass
class Leaf:
    steps: int = 1  # checked by a validate() method with a key relative to this node

    def validate(self) -> None:
        if self.steps < 1:
            raise ConfigError("steps", f"must be >= 1, got {self.steps}")


@dataclass
class Mid:
    leaf: Leaf = field(default_factory=Leaf)  # a nested node


@dataclass
class Root:
    mid: Mid = field(default_factory=Mid)  # two levels down
    inner: Inner = field(default_factory=Inner)  # raises "inner.sigma" (already full)


def test_revalidate_runs_validate_methods_and_names_the_full_key() -> None:
    cfg = Root()
    set_value(cfg, "mid.leaf.steps", 0)  # no check on set
    with pytest.raises(ConfigError, match=r"config 'mid\.leaf\.steps'") as info:
        revalidate(cfg)
    assert info.value.key == "mid.leaf.steps" and "got 0" in info.value.problem
    cfg = Root()
    with pytest.raises(ConfigError, match=r"config 'inner\.sigma'") as info:
        apply_overrides(cfg, ["inner.sigma=-1"])
    assert info.value.key == "inner.sigma"


@pytest.mark.parametrize("path, key, full", [
    ("", "n", "n"),
    ("splat", "iterations", "splat.iterations"),
    ("splat.lr", "lr.colors", "splat.lr.colors"),
    ("prior.classical", "classical.ratio_test", "prior.classical.ratio_test"),
    ("charts", "charts.size", "charts.size"),
    ("completion.diffusion", "completion.diffusion.steps", "completion.diffusion.steps"),
])
def test_full_key_known_values(path, key, full) -> None:
    assert full_key(path, key) == full

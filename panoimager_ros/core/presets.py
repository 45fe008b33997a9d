"""The named presets of the pipeline configuration (no heavy imports: the node's config uses them).

The dataclass defaults of :class:`panoimager_ros.core.config.PipelineConfig` ARE the ``default``
preset. ``fast`` and ``quality`` are named overrides on top of them: dotted keys, applied with
:func:`panoimager_ros.core.config_tree.set_value` exactly like ``--set key=value``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any


class Preset(enum.Enum):
    """Named sets of config overrides on top of the dataclass defaults."""

    FAST = "fast"  # the demo, the node and CI: small charts, few iterations (minutes on 2 cores)
    DEFAULT = "default"  # balanced quality for offline refinement: the dataclass defaults
    QUALITY = "quality"  # larger charts and longer optimisation


PRESET_OVERRIDES: Mapping[Preset, Mapping[str, Any]] = MappingProxyType({
    Preset.FAST: MappingProxyType({
        "max_pano_height": 256, "charts.size": 96,
        "completion.num_targets": 8, "completion.size": 96,
        "splat.iterations": 900, "splat.init_budget": 12000, "splat.max_gaussians": 25000,
        "splat.densify.start_iter": 300,
        "output.render_height": 128,
    }),
    Preset.DEFAULT: MappingProxyType({}),
    Preset.QUALITY: MappingProxyType({
        "max_pano_height": 1024, "charts.size": 256,
        "completion.num_targets": 16, "completion.size": 256,
        "splat.iterations": 5000, "splat.init_budget": 100000, "splat.max_gaussians": 300000,
        "splat.densify.start_iter": 500,
        "output.render_height": 512,
    }),
})


def parse_preset(name: Preset | str) -> Preset:
    """The preset named ``name``; a ConfigError lists the valid names."""
    from panoimager_ros.core.errors import ConfigError

    if isinstance(name, Preset):
        return name
    try:
        return Preset(str(name).strip())
    except ValueError:
        raise ConfigError("preset", f"expected one of {', '.join(p.value for p in Preset)}, got {name!r}") from None


def preset_choices() -> list[str]:
    """The preset names, for the CLI's ``choices``."""
    return [p.value for p in Preset]

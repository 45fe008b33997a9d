"""The pipeline's configuration tree and its named presets.

``PipelineConfig`` gathers each stage's dataclass config. Every leaf has a
dotted key (``splat.iterations``) usable with ``panoimager refine --set``,
a YAML ``--config`` file, and the node's ``pipeline_overrides``.

Presets:
  * ``fast``    — the demo and CI: small charts, few iterations (minutes on 2 cores);
  * ``default`` — balanced quality for offline refinement;
  * ``quality`` — larger charts and longer optimisation.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from panoimager_ros.completion.config import CompletionConfig, CompletionKind
from panoimager_ros.core.config_tree import apply_dict, apply_overrides, revalidate, set_value
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.charts import ChartConfig
from panoimager_ros.prior.factory import PriorConfig, PriorKind
from panoimager_ros.prior.regime import RegimeConfig
from panoimager_ros.core.selfcheck import SelfCheckConfig
from panoimager_ros.splat.config import SplatConfig


class Preset(enum.Enum):
    FAST = "fast"
    DEFAULT = "default"
    QUALITY = "quality"


@dataclass
class OutputConfig:
    render_height: int = 256  # height of the ERP renders in renders/ (width = 2 x height)
    cloud_min_opacity: float = 0.3  # Gaussians at least this opaque go into cloud.ply
    write_bag: bool = False  # also write the results as results.mcap (Foxglove)
    write_completed: bool = True  # write the completed panoramas of the completion stage as PNG

    def __post_init__(self) -> None:
        if self.render_height < 8:
            raise ConfigError("output.render_height", f"must be >= 8, got {self.render_height}")


@dataclass
class PipelineConfig:
    num_panoramas: int = 4  # N_p keyframes selected from the input (2-6; 3-6 recommended)
    max_pano_height: int = 512  # panoramas are downscaled to at most this height before processing
    seed: int = 0  # global seed: copied into the stages that draw random numbers
    charts: ChartConfig = field(default_factory=ChartConfig)  # Ω1→Ω2 decomposition
    prior: PriorConfig = field(default_factory=PriorConfig)  # geometry prior backend
    completion: CompletionConfig = field(default_factory=CompletionConfig)  # Ω2→Ω3 view completion
    splat: SplatConfig = field(default_factory=SplatConfig)  # Ω4 Gaussian optimisation
    output: OutputConfig = field(default_factory=OutputConfig)  # what is written
    regime: RegimeConfig = field(default_factory=RegimeConfig)  # motion-regime label (prior/regime.py)
    selfcheck: SelfCheckConfig = field(default_factory=SelfCheckConfig)  # re-render check after the fit (selfcheck.py)

    def __post_init__(self) -> None:
        if not 2 <= self.num_panoramas <= 6:
            raise ConfigError("num_panoramas", f"must be 2-6, got {self.num_panoramas}")
        if self.max_pano_height < 32:
            raise ConfigError("max_pano_height", f"must be >= 32, got {self.max_pano_height}")


_PRESETS: dict[Preset, dict[str, Any]] = {
    Preset.FAST: {
        "max_pano_height": 256, "charts.size": 96,
        "completion.num_targets": 8, "completion.size": 96,
        "splat.iterations": 900, "splat.init_budget": 12000, "splat.max_gaussians": 25000,
        "splat.densify.start_iter": 300,
        "output.render_height": 128,
    },
    Preset.DEFAULT: {
        "max_pano_height": 512, "charts.size": 160,
        "completion.num_targets": 16, "completion.size": 160,
        "splat.iterations": 1500, "splat.init_budget": 40000, "splat.max_gaussians": 80000,
        "splat.densify.start_iter": 100,
        "output.render_height": 256,
    },
    Preset.QUALITY: {
        "max_pano_height": 1024, "charts.size": 256,
        "completion.num_targets": 16, "completion.size": 256,
        "splat.iterations": 5000, "splat.init_budget": 100000, "splat.max_gaussians": 300000,
        "output.render_height": 512,
    },
}


def preset_values(preset: Preset) -> dict[str, Any]:
    """The dotted-key values a preset sets (on top of the dataclass defaults)."""
    return dict(_PRESETS[preset])


def make_config(
    preset: Preset | str = Preset.DEFAULT,
    config_file: Optional[str | Path] = None,
    overrides: Optional[list[str]] = None,
    prior: Optional[str] = None,
    completion: Optional[str] = None,
) -> PipelineConfig:
    """Build a config: defaults < preset < YAML file < --prior/--completion < --set overrides."""
    preset = preset if isinstance(preset, Preset) else _parse_preset(preset)
    cfg = PipelineConfig()
    for key, value in _PRESETS[preset].items():
        set_value(cfg, key, value)
    if config_file is not None:
        apply_dict(cfg, _load_yaml(Path(config_file)))
    if prior is not None:
        set_value(cfg, "prior.kind", prior)
    if completion is not None:
        set_value(cfg, "completion.backend", completion)
    apply_overrides(cfg, list(overrides or []))
    _propagate_seed(cfg)
    revalidate(cfg)
    try:  # SplatConfig checks by method, not __post_init__: check it here, before any work
        cfg.splat.validate()
    except ConfigError as exc:
        raise ConfigError(f"splat.{exc.key}", exc.problem) from None
    return cfg


def _parse_preset(name: str) -> Preset:
    try:
        return Preset(name)
    except ValueError:
        raise ConfigError("preset", f"expected one of {', '.join(p.value for p in Preset)}, got {name!r}") from None


def _propagate_seed(cfg: PipelineConfig) -> None:
    cfg.splat.seed = cfg.seed
    cfg.completion.dropout_seed = cfg.seed
    cfg.completion.diffusion.seed = cfg.seed


def _load_yaml(path: Path) -> dict[str, Any]:
    import yaml

    if not path.exists():
        raise ConfigError(str(path), "config file does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "expected a mapping of config keys")
    return data


__all__ = ["PipelineConfig", "OutputConfig", "Preset", "make_config", "preset_values", "PriorKind", "CompletionKind"]

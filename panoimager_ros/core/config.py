"""The pipeline's configuration tree and its named presets.

``PipelineConfig`` gathers each stage's dataclass config. Every leaf has a
dotted key (``splat.iterations``) usable with ``panoimager refine --set``,
a YAML ``--config`` file, and the node's ``pipeline_overrides``.

Presets (panoimager_ros/core/presets.py): the dataclass defaults ARE the ``default`` preset
(balanced quality for offline refinement); ``fast`` (the demo, the node and CI: small charts,
few iterations) and ``quality`` (larger charts, longer optimisation) are named dotted-key
overrides on top of them. Validation runs on construction and after every layer of overrides
(preset, ``--config`` file, ``--prior``/``--completion``, ``--set``); an error names the full
dotted key (``config 'splat.iterations': must be >= 1, got 0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from panoimager_ros.completion.config import CompletionConfig, CompletionKind
from panoimager_ros.core.config_tree import apply_dict, apply_overrides, revalidate
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.core.frames_config import FramesConfig
from panoimager_ros.core.presets import PRESET_OVERRIDES, Preset, parse_preset
from panoimager_ros.core.selfcheck_config import SelfCheckConfig
from panoimager_ros.geometry.charts import ChartConfig
from panoimager_ros.prior.factory import PriorConfig
from panoimager_ros.prior.kinds import PriorKind
from panoimager_ros.prior.regime import RegimeConfig
from panoimager_ros.splat.blend_config import PhotoBlendConfig
from panoimager_ros.splat.config import SplatConfig


@dataclass
class OutputConfig:
    """What the output folder holds besides the map itself."""

    render_height: int = 256  # height of the ERP renders in renders/ (width = 2 x height)
    cloud_min_opacity: float = 0.3  # Gaussians at least this opaque go into cloud.ply
    write_bag: bool = False  # also write the results as results.mcap (Foxglove)
    write_completed: bool = True  # write the completed panoramas of the completion stage as PNG
    photo_blend: PhotoBlendConfig = field(default_factory=PhotoBlendConfig)  # novel views from the photos

    def __post_init__(self) -> None:
        if self.render_height < 8:
            raise ConfigError("output.render_height", f"must be >= 8, got {self.render_height}")


@dataclass
class PipelineConfig:
    """The whole configuration of a refinement: one field per stage plus the run-wide settings."""

    num_panoramas: int = 4  # N_p keyframes selected from the input (2-6; 3-6 recommended)
    max_pano_height: int = 512  # panoramas are downscaled to at most this height before processing
    seed: int = 0  # global seed: copied into the stages that draw random numbers
    charts: ChartConfig = field(default_factory=ChartConfig)  # Ω1→Ω2 decomposition
    prior: PriorConfig = field(default_factory=PriorConfig)  # geometry prior backend
    completion: CompletionConfig = field(default_factory=CompletionConfig)  # Ω2→Ω3 view completion
    splat: SplatConfig = field(default_factory=SplatConfig)  # Ω4 Gaussian optimisation
    output: OutputConfig = field(default_factory=OutputConfig)  # what is written
    regime: RegimeConfig = field(default_factory=RegimeConfig)  # motion-regime label (prior/regime.py)
    selfcheck: SelfCheckConfig = field(default_factory=SelfCheckConfig)  # re-render check (pipeline/selfcheck.py)
    frames: FramesConfig = field(default_factory=FramesConfig)  # the z-up map frame, its scale (pipeline/map_frame.py)

    def __post_init__(self) -> None:
        revalidate(self)  # the whole tree, errors keyed by full dotted paths

    def validate(self) -> None:
        """The checks of this node's own fields (``revalidate`` runs the children's first)."""
        if not 2 <= self.num_panoramas <= 6:
            raise ConfigError("num_panoramas", f"must be 2-6, got {self.num_panoramas}")
        if self.max_pano_height < 32:
            raise ConfigError("max_pano_height", f"must be >= 32, got {self.max_pano_height}")


def preset_values(preset: Preset | str) -> dict[str, Any]:
    """The dotted-key values a preset sets on top of the dataclass defaults (none for ``default``)."""
    return dict(PRESET_OVERRIDES[parse_preset(preset)])


def make_config(
    preset: Preset | str = Preset.DEFAULT,
    config_file: str | Path | None = None,
    overrides: list[str] | None = None,
    prior: str | None = None,
    completion: str | None = None,
) -> PipelineConfig:
    """Build a config: defaults < preset < YAML file < --prior/--completion < --set overrides."""
    preset = parse_preset(preset)
    cfg = PipelineConfig()
    layers: list[dict[str, Any]] = [dict(PRESET_OVERRIDES[preset])]
    if config_file is not None:
        layers.append(_load_yaml(Path(config_file)))
    flags = {"prior.kind": prior, "completion.backend": completion}
    layers.append({k: v for k, v in flags.items() if v is not None})
    for values in layers:  # each layer is validated before the next is applied
        apply_dict(cfg, values)
        revalidate(cfg)
    apply_overrides(cfg, list(overrides or []))  # validates after the --set values
    _propagate_seed(cfg)
    revalidate(cfg)
    return cfg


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

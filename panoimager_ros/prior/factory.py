"""Choosing and building a geometry-prior backend from configuration.

``make_prior(PriorConfig(kind=PriorKind.DA3, da3=Da3Config(checkpoint_dir=...)))`` returns an
object with ``name`` and ``estimate(panoramas, charts) -> PriorResult`` (the
:class:`panoimager_ros.core.types.PriorBackend` protocol). Learned backends check their package and
checkpoint files here, so a bad configuration fails before any work starts; weights load on the
first ``estimate``. Importing this module imports no torch.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field

from panoimager_ros.core.errors import BackendUnavailableError, ConfigError
from panoimager_ros.core.types import PriorBackend
from panoimager_ros.prior.consistency import ConsistencyConfig
from panoimager_ros.prior.da3 import Da3Config
from panoimager_ros.prior.kinds import PriorKind as PriorKind  # re-exported: its home before prior/kinds.py
from panoimager_ros.prior.mask import MaskConfig
from panoimager_ros.prior.oracle import OracleConfig
from panoimager_ros.prior.vggt import VggtConfig, vggt_unavailable_reason

_CLASSICAL_MODULE = "panoimager_ros.prior.classical"

try:
    from panoimager_ros.prior.classical import ClassicalConfig
except ModuleNotFoundError as _exc:  # the classical backend module is not written yet
    if _exc.name != _CLASSICAL_MODULE:
        raise

    @dataclass
    class ClassicalConfig:  # type: ignore[no-redef]
        """Placeholder until panoimager_ros.prior.classical exists (make_prior(CLASSICAL) then fails clearly)."""


@dataclass
class PriorConfig:
    """Which geometry prior runs, and the options of each backend."""

    kind: PriorKind = PriorKind.CLASSICAL  # backend to run
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)  # options of the classical backend
    da3: Da3Config = field(default_factory=Da3Config)  # options of the Depth Anything 3 backend
    vggt: VggtConfig = field(default_factory=VggtConfig)  # options of the VGGT backend
    oracle: OracleConfig = field(default_factory=OracleConfig)  # options of the ground-truth backend
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)  # free-space check of the depth
    mask: MaskConfig = field(default_factory=MaskConfig)  # pixels of the capture rig every panorama ignores

    def __post_init__(self) -> None:
        if not isinstance(self.kind, PriorKind):
            raise ConfigError("prior.kind", f"expected one of {[k.value for k in PriorKind]}, got {self.kind!r}")


def _make_classical(cfg: PriorConfig) -> PriorBackend:
    try:
        from panoimager_ros.prior.classical import ClassicalPrior
    except ModuleNotFoundError as exc:
        if exc.name != _CLASSICAL_MODULE:
            raise
        raise BackendUnavailableError("classical", f"module {_CLASSICAL_MODULE} is missing") from exc
    return ClassicalPrior(cfg.classical, cfg.mask)


def _make_da3(cfg: PriorConfig) -> PriorBackend:
    from panoimager_ros.prior.da3 import Da3Prior, check_checkpoint_dir

    if importlib.util.find_spec("depth_anything_3") is None:
        raise BackendUnavailableError("da3", "package depth_anything_3 is not installed (pip install "
                                             "--no-deps depth-anything-3)")
    check_checkpoint_dir(cfg.da3.checkpoint_dir)
    return Da3Prior(cfg.da3)


def _make_vggt(cfg: PriorConfig) -> PriorBackend:
    from panoimager_ros.prior.vggt import VggtPrior

    reason = vggt_unavailable_reason(cfg.vggt)
    if reason is not None:
        raise BackendUnavailableError("vggt", reason)
    return VggtPrior(cfg.vggt)


def _make_oracle(cfg: PriorConfig) -> PriorBackend:
    from panoimager_ros.prior.oracle import OraclePrior

    return OraclePrior(cfg.oracle)


_BUILDERS = {
    PriorKind.CLASSICAL: _make_classical,
    PriorKind.DA3: _make_da3,
    PriorKind.VGGT: _make_vggt,
    PriorKind.ORACLE: _make_oracle,
}


def make_prior(cfg: PriorConfig) -> PriorBackend:
    """The backend selected by ``cfg.kind``; BackendUnavailableError says why it cannot run here."""
    if not isinstance(cfg, PriorConfig):
        raise ConfigError("prior", f"expected a PriorConfig, got {type(cfg).__name__}")
    if cfg.kind not in _BUILDERS:
        raise ConfigError("prior.kind", f"expected one of {[k.value for k in PriorKind]}, got {cfg.kind!r}")
    return _BUILDERS[cfg.kind](cfg)

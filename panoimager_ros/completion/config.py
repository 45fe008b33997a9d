"""Configuration of the view-completion stage (Ω2 → Ω3).

Every field is validated at construction; a bad value raises
:class:`~panoimager_ros.core.errors.ConfigError` naming the key and the allowed range.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from panoimager_ros.core.errors import ConfigError


class CompletionKind(enum.Enum):
    """Backend that synthesises the target views."""

    WARP_INPAINT = "warp_inpaint"  # embedded: pooled depth warps + hole filling (no weights needed)
    DIFFUSION = "diffusion"  # MVGenMaster-style latent diffusion from a local checkpoint
    NONE = "none"  # no synthesis: the pooled warp itself, holes left black (reliability 0)


class InpaintMethod(enum.Enum):
    """Hole-filling method of the warp_inpaint backend."""

    TELEA = "telea"  # OpenCV fast-marching inpainting (Telea 2004)
    NS = "ns"  # OpenCV Navier-Stokes inpainting
    PUSH_PULL = "push_pull"  # mask-weighted image pyramid, holes filled from coarser levels
    DEPTH_GUIDED = "depth_guided"  # 4-direction scan: each hole pixel takes its far (background) neighbours


class TargetLayout(enum.Enum):
    """How the virtual target views are oriented along the path."""

    FIBONACCI = "fibonacci"  # N directions on a Fibonacci sphere in the path frame (see targets.py)
    FORWARD = "forward"  # every target looks along the interpolated input rotation (no offsets)


@dataclass
class DiffusionConfig:
    """The optional diffusion backend; the checkpoint layout is documented in diffusion.py."""

    checkpoint_dir: str | None = None  # local diffusers-format folder (unet/, vae/, scheduler/); None = unavailable
    steps: int = 25  # DDIM denoising steps
    guidance_scale: float = 1.0  # classifier-free guidance on the geometric conditions; 1 = off
    device: str = "cpu"  # torch device string ("cpu", "cuda", "cuda:0")
    seed: int = 0  # initial-noise seed (per target: seed + target index)
    half_precision: bool = False  # run the UNet/VAE in float16 (CUDA only)

    def __post_init__(self) -> None:
        if int(self.steps) < 1:
            raise ConfigError("completion.diffusion.steps", f"must be >= 1, got {self.steps}")
        if not float(self.guidance_scale) >= 0.0:
            raise ConfigError("completion.diffusion.guidance_scale", f"must be >= 0, got {self.guidance_scale}")
        if not str(self.device).startswith(("cpu", "cuda", "mps")):
            raise ConfigError("completion.diffusion.device", f"expected cpu / cuda[:i] / mps, got {self.device!r}")


@dataclass
class CompletionConfig:
    """View completion: target sampling, geometric conditions, reliability, backend, blending."""

    num_targets: int = 16  # N virtual pinhole targets (paper: 16)
    views_per_position: int = 4  # targets sharing one spline position (N / V positions, rounded up)
    layout: TargetLayout = TargetLayout.FIBONACCI  # how viewing directions are assigned
    include_endpoints: bool = False  # positions at s = L k/(P-1) (True) or at mid-cells s = L (k+.5)/P
    fov_deg: float = 90.0  # horizontal = vertical FoV of every target (paper: 90)
    size: int = 160  # target width = height, pixels (the default preset; fast 96, quality 256)
    backend: CompletionKind = CompletionKind.WARP_INPAINT  # which completion backend fills the targets
    inpaint: InpaintMethod = InpaintMethod.NS  # hole filler of the embedded backend (best hole PSNR on the bench)
    inpaint_radius: float = 3.0  # neighbourhood radius (px) of the OpenCV inpainting methods
    alpha: float = 0.1  # ω_t sensitivity to the mean reprojection residual R̄_t (per pixel)
    beta: float = 2.0  # ω_t sensitivity to the mean relative depth disagreement Δ̄_t
    tau_R: float = 2.0  # τ_R (pixels): scale of the reprojection error in ω_i = v_i exp(-R_i / (τ_R + ε))
    eps: float = 1e-6  # ε of the dropout weight
    residual_cap_px: float = 10.0  # per-pixel reprojection residuals are truncated here (robustness)
    disagreement_cap: float = 0.5  # per-pixel relative depth disagreements are truncated here
    pool_rel_tol: float = 0.03  # references within this relative depth of the nearest surface are blended
    dropout_enabled: bool = True  # Bernoulli gating of the target-side conditions (rgb, pose, depth)
    dropout_seed: int = 0  # seed of the gating; per target the stream is (seed, target index)
    edge_rel_thresh: float = 0.05  # drop warped pixels whose 4-neighbour depth jump > thresh * d_max
    max_references: int = 4  # at most this many reference panoramas per target (nearest centres)
    erp_supersample: int = 2  # ERP references emit s x s sub-pixel rays per pixel (fewer splatting holes)
    chart_ownership: bool = False  # per-chart route: keep a pixel only in the chart whose axis is nearest
    #   (no overlap duplicates / z-fighting between charts; faster, but ~7 % fewer splats on the orbit bench)
    chart_overlap_probe: int = 8  # per chart, a probe x probe grid of depth samples tests frustum overlap
    filled_reliability: float = 0.15  # pixel reliability of a hole pixel right next to a warped pixel
    filled_decay_px: float = 8.0  # filled reliability decays as exp(-distance / decay) into the hole
    blend_sigma: float = 0.25  # Gaussian σ of W_i (normalised chart coords) for spherical blending
    blend_eps: float = 1e-8  # ε of the normalised spherical blending
    pano_height: int = 256  # height of the completed ERP panoramas (width = 2 height)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)  # diffusion backend settings

    def __post_init__(self) -> None:
        self._check_enums()
        _positive_int("num_targets", self.num_targets, 1)
        _positive_int("views_per_position", self.views_per_position, 1)
        _positive_int("size", self.size, 8)
        _positive_int("max_references", self.max_references, 1)
        _positive_int("chart_overlap_probe", self.chart_overlap_probe, 2)
        _positive_int("erp_supersample", self.erp_supersample, 1)
        _positive_int("pano_height", self.pano_height, 2)
        if not 0.0 < float(self.fov_deg) < 180.0:
            raise ConfigError("completion.fov_deg", f"must lie in (0, 180) degrees, got {self.fov_deg}")
        for key in ("blend_sigma", "tau_R", "eps", "filled_decay_px", "residual_cap_px", "disagreement_cap"):
            if not float(getattr(self, key)) > 0.0:
                raise ConfigError(f"completion.{key}", f"must be > 0, got {getattr(self, key)}")
        for key in ("alpha", "beta", "pool_rel_tol", "inpaint_radius", "blend_eps"):
            if not float(getattr(self, key)) >= 0.0:
                raise ConfigError(f"completion.{key}", f"must be >= 0, got {getattr(self, key)}")
        for key in ("edge_rel_thresh", "filled_reliability"):
            if not 0.0 <= float(getattr(self, key)) <= 1.0:
                raise ConfigError(f"completion.{key}", f"must lie in [0, 1], got {getattr(self, key)}")
        if not isinstance(self.diffusion, DiffusionConfig):
            raise ConfigError("completion.diffusion",
                              f"expected a DiffusionConfig, got {type(self.diffusion).__name__}")

    def _check_enums(self) -> None:
        for key, kind in (("backend", CompletionKind), ("inpaint", InpaintMethod), ("layout", TargetLayout)):
            value = getattr(self, key)
            if not isinstance(value, kind):
                allowed = ", ".join(m.name for m in kind)
                raise ConfigError(f"completion.{key}", f"expected a {kind.__name__} ({allowed}), got {value!r}")

    @property
    def num_positions(self) -> int:
        """P = ceil(N / V) spline positions."""
        return -(-int(self.num_targets) // int(self.views_per_position))


def _positive_int(key: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"completion.{key}", f"must be an integer >= {minimum}, got {value!r}")

"""Configuration of the Ω4 depth-constrained Gaussian optimisation.

Symbols follow the paper's "Depth-Constrained 3D Gaussian Optimization":
``L = lambda_c L_c + lambda_d L_d + lambda_g L_g + lambda_a L_a``.
Lengths (``huber_delta``, ``tau_d``, ``lambda_D``'s unit) are in metres of a room-sized world:
the fit runs in a world rescaled so that the median confident prior depth is
``reference_depth`` (see splat/scale.py), so they mean the same for up-to-scale priors.
``tau`` is in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.splat.densify import DensifyPolicy
from panoimager_ros.splat.init_fallback import InitFallback
from panoimager_ros.splat.pose_refine import PoseRefineConfig
from panoimager_ros.splat.rasterize import RasterBackend


@dataclass
class LearningRates:
    """Adam learning rates per parameter group."""

    means_init: float = 1.6e-4  # means lr at step 0, multiplied by the scene extent
    means_final: float = 1.6e-6  # means lr at the last step (exponential decay), times the scene extent
    log_scales: float = 5e-3  # log-scale lr
    quats: float = 1e-3  # quaternion lr
    opacity_logits: float = 5e-2  # opacity-logit lr
    colors: float = 1e-2  # colour-logit lr (the colour is sigmoid(logit)); 4x 3DGS's 2.5e-3, which is tuned
    #   for 30k steps: here a view is drawn every ~1/80 steps and a Gaussian is seen in ~1/4 of them

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError (full dotted key) unless every learning rate is finite and >= 0."""
        for f in fields(self):
            val = getattr(self, f.name)
            if not (math.isfinite(val) and val >= 0.0):
                raise ConfigError(f"lr.{f.name}", f"must be a finite number >= 0, got {val}")
        if self.means_init > 0 and self.means_final <= 0:
            raise ConfigError("lr.means_final", "must be > 0 when means_init > 0 (exponential decay)")


@dataclass
class LossWeights:
    """Weights and thresholds of the four loss terms."""

    lambda_c: float = 1.0  # weight of the photometric term L_c
    lambda_d: float = 0.1  # weight of the depth anchoring term L_d
    lambda_g: float = 0.05  # weight of the multi-view geometric consistency term L_g
    lambda_a: float = 0.05  # weight of the anti-floater term L_a
    lambda_syn: float = 0.5  # strength of the synthesized-view photometric prior inside L_c
    lambda_d_syn: float = 0.5  # strength of the synthesized-view proxy-depth prior inside L_d
    lambda_dssim: float = 0.2  # l_pho = (1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM)
    tau: float = 1.0  # forward-backward reprojection threshold of L_g (pixels); w = 0 at phi >= tau
    huber_delta: float = 0.1  # Huber parameter delta of L_g (scene units)
    tau_d: float = 0.2  # L_a: a pixel is suspicious when |D_hat - D| > tau_d (scene units)
    a0: float = 0.5  # L_a: ... and the rendered alpha exceeds a0
    # L_a weights. The depth part is what tells a floater (in front: lowering its opacity moves
    # D_hat towards D) from the surface behind it (raising it does); the alpha part alone also
    # erodes the occluded surface, so it is kept small (see test_losses' floater test).
    lambda_alpha: float = 0.2  # L_a: weight of the rendered alpha on suspicious pixels
    lambda_D: float = 1.0  # L_a: weight of |D_hat - D| on suspicious pixels (per scene unit)
    depth_conf_threshold: float = 0.5  # confidence a prior-depth pixel needs for L_a, L_g sources and init
    reference_depth: float = 2.0  # the fit's world is scaled so the median confident depth is this (0 = no scaling)

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError (full dotted key) unless every weight is finite and >= 0."""
        for f in fields(self):
            val = getattr(self, f.name)
            if not (math.isfinite(val) and val >= 0.0):
                raise ConfigError(f"loss.{f.name}", f"must be a finite number >= 0, got {val}")
        for key in ("lambda_dssim", "a0", "depth_conf_threshold"):
            if getattr(self, key) > 1.0:
                raise ConfigError(f"loss.{key}", f"must lie in [0, 1], got {getattr(self, key)}")
        for key in ("tau", "huber_delta"):
            if getattr(self, key) <= 0.0:
                raise ConfigError(f"loss.{key}", f"must be > 0, got {getattr(self, key)}")


@dataclass
class LossSwitches:
    """Enable flags per term, for the paper's ablation columns (L_c is always on)."""

    use_l_d: bool = True  # depth anchoring L_d
    use_l_g: bool = True  # geometric consistency L_g
    use_l_a: bool = True  # anti-floater L_a
    use_synthetic: bool = True  # False drops synthesized views entirely ("w/o Diffusion")


@dataclass
class ConvergenceStop:
    """Stop the fit before ``splat.iterations`` when the loss no longer improves (off by default).

    An epoch is one pass over the views: every ``n_views`` rendered views (of good steps) close one, and
    its mean total loss is compared with the previous epoch's (views differ in loss, so single steps say
    little). Epochs are judged only from ``min_fraction`` of the steps on and after the coarse steps
    (``splat.coarse_fraction``); an epoch with an opacity reset starts the count over. Stopping early
    leaves the means' learning rate where its decay (defined against ``splat.iterations``) has got to,
    and the last densification may be up to ``densify.interval`` steps before the stop.
    """

    enabled: bool = False  # master switch; False: the fit runs all splat.iterations steps
    min_fraction: float = 0.5  # never stop before this fraction of splat.iterations
    tolerance: float = 0.002  # an epoch is flat when its mean total loss fell by less than this (relative)
    patience: int = 2  # stop after this many consecutive flat epochs

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        if not isinstance(self.enabled, bool):
            raise ConfigError("splat.convergence.enabled", f"must be true or false, got {self.enabled!r}")
        if not (math.isfinite(self.min_fraction) and 0.0 <= self.min_fraction <= 1.0):
            raise ConfigError("splat.convergence.min_fraction", f"must lie in [0, 1], got {self.min_fraction}")
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0.0):
            raise ConfigError("splat.convergence.tolerance", f"must be a finite number >= 0, got {self.tolerance}")
        if not isinstance(self.patience, int) or isinstance(self.patience, bool) or self.patience < 1:
            raise ConfigError("splat.convergence.patience", f"must be an integer >= 1, got {self.patience!r}")


@dataclass
class SplatConfig:
    """Everything `fit_gaussians` needs besides the views."""

    iterations: int = 1500  # optimiser (Adam) steps, each of views_per_step views; the default preset (fast 900,
    #   quality 5000). The densify schedule, the means' lr decay and pose_refine.start_fraction count these steps
    views_per_step: int = 1  # views rendered per optimiser step: their losses are averaged (one backward per view,
    #   the gradients summed), then one Adam step and one pose-refiner step; 1 = one view per step. Clamped to the
    #   number of views; densification statistics are gathered from every rendered view
    convergence: ConvergenceStop = field(default_factory=ConvergenceStop)  # stop early on a flat loss (off)
    seed: int = 0  # seeds torch and the numpy Generator (init sampling, view order)
    init_budget: int = 40_000  # at most this many Gaussians from the back-projected depth
    init_opacity: float = 0.5  # opacity of the initial Gaussians (paper range 0.1-0.5; the top end covers the
    #   surfaces at once; with lr.colors 1e-2 it gave +0.6 dB captured PSNR on the fast preset, BENCHMARKS.md)
    init_normal_ratio: float = 0.5  # initial Gaussians are discs on the depth's surface: thickness along the local
    #   normal = this x their in-plane scale (1 = isotropic, as 3DGS). 0.5: +0.1 dB captured and held-out PSNR,
    #   +0.006 SSIM, a tenth as many Gaussians > 5 cm off the surfaces (fast preset, 3 seeds, BENCHMARKS.md)
    init_fill_holes: bool = False  # also initialise pixels without confident depth, at depth inpainted from the
    #   confident ones. A trade-off, off by default (classical prior, line, BENCHMARKS.md §4.3): +1.1 dB on the
    #   captured views but -0.7 dB held-out and a worse rendered depth, as the inpainted depth is wrong across
    #   edges. The anchors (L_d, L_a, L_g) use confident depth only either way
    fallback: InitFallback = field(default_factory=InitFallback)  # initial Gaussians for the directions without
    #   confident depth (propagated / room layout / background sphere / median shell), splat/init_fallback.py
    pose_refine: PoseRefineConfig = field(default_factory=PoseRefineConfig)  # per-panorama pose corrections
    #   learnt with the Gaussians (splat/pose_refine.py)
    max_gaussians: int = 80_000  # hard cap on the set size (copied into densify.max_gaussians when smaller)
    image_downscale: int = 1  # integer factor the training images (and K, depth) are reduced by
    coarse_fraction: float = 0.0  # the first this fraction of the steps draw the views at half resolution
    #   (coarse to fine: a quarter of the pixels per step); 0 = off
    lr: LearningRates = field(default_factory=LearningRates)  # Adam learning rates
    loss: LossWeights = field(default_factory=LossWeights)  # loss weights / thresholds
    switches: LossSwitches = field(default_factory=LossSwitches)  # ablation switches
    densify: DensifyPolicy = field(default_factory=DensifyPolicy)  # adaptive density control
    lg_neighbors: int = 2  # L_g: sources per view (its 1-2 most overlapping other views with depth)
    lg_cache_mb: float = 128.0  # L_g: memory for its kept forward warps (MB, ~40 B per landed pixel; the fast
    #   preset needs ~50, default ~100). Beyond it a warp is recomputed every step (same result, slower); 0 = never
    max_bad_steps: int = 5  # stop after this many consecutive non-finite steps
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)  # render background colour (RGB in [0, 1])
    backend: RasterBackend = RasterBackend.AUTO  # rasterizer backend
    device: str = "cpu"  # torch device ("cpu", "cuda", "cuda:0")
    log_every: int = 1  # record the per-term loss history every this many steps

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> SplatConfig:
        """Raise ConfigError naming the first bad field; returns self for chaining."""
        ints = {"iterations": self.iterations, "init_budget": self.init_budget, "max_gaussians": self.max_gaussians,
                "image_downscale": self.image_downscale, "lg_neighbors": self.lg_neighbors,
                "max_bad_steps": self.max_bad_steps, "log_every": self.log_every}
        for key, val in ints.items():
            if not isinstance(val, int) or isinstance(val, bool):
                raise ConfigError(key, f"must be an integer, got {val!r}")
        for key in ("iterations", "init_budget", "max_gaussians", "image_downscale", "max_bad_steps", "log_every"):
            if getattr(self, key) < 1:
                raise ConfigError(key, f"must be >= 1, got {getattr(self, key)}")
        if not (math.isfinite(self.lg_cache_mb) and self.lg_cache_mb >= 0.0):
            raise ConfigError("lg_cache_mb", f"must be a finite number >= 0, got {self.lg_cache_mb}")
        if self.lg_neighbors < 0:
            raise ConfigError("lg_neighbors", f"must be >= 0, got {self.lg_neighbors}")
        if not (math.isfinite(self.coarse_fraction) and 0.0 <= self.coarse_fraction < 1.0):
            raise ConfigError("coarse_fraction", f"must lie in [0, 1), got {self.coarse_fraction}")
        if not 0.0 < self.init_opacity < 1.0:
            raise ConfigError("init_opacity", f"must lie in (0, 1), got {self.init_opacity}")
        if not 0.0 < self.init_normal_ratio <= 1.0:
            raise ConfigError("init_normal_ratio", f"must lie in (0, 1], got {self.init_normal_ratio}")
        if len(self.background) != 3 or not all(0.0 <= c <= 1.0 for c in self.background):
            raise ConfigError("background", f"three values in [0, 1], got {self.background}")
        if not isinstance(self.backend, RasterBackend):
            raise ConfigError("backend", f"a RasterBackend, got {self.backend!r}")
        self.lr.validate()
        self.loss.validate()
        self.densify.validate()
        self.fallback.validate()
        self.pose_refine.validate()
        self._validate_step_policy()
        return self

    def _validate_step_policy(self) -> None:
        vps = self.views_per_step
        if not isinstance(vps, int) or isinstance(vps, bool) or vps < 1:
            raise ConfigError("splat.views_per_step", f"must be an integer >= 1, got {vps!r}")
        self.convergence.validate()

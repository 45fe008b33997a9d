"""Photometric refinement of the panorama poses inside the Gaussian fit.

The prior's poses are not exact: a scan in place that the prior reads as a pure rotation keeps
no translation at all (the few centimetres of wobble are dropped), and real photographs carry a
little rotation error. Every captured chart of one panorama shares that panorama's centre, so
one correction per panorama is learnt together with the Gaussians: a rotation ``R_d``
(axis-angle ``omega``) about the panorama's centre ``c`` and a shift ``tau`` of that centre.

In the fit's world a refined panorama has ``world_from_cam' = [R_d R | c + tau]``; for every
view cut from it ``cam_from_world' = cam_from_world @ M`` with

    M = [R_d^T | c - R_d^T (c + tau)]          (4, 4), world -> world

so a view needs only its own pose and the group's centre. The gauge (``PoseGauge``): with
``anchor`` (the default) the first panorama is never corrected; with ``mean`` every panorama is
corrected and, after each step, the mean rotation and the mean shift over the panoramas are
taken out, so the corrections as a whole neither turn nor move the map. ``mean`` can move a
first panorama that is the odd one out, which ``anchor`` leaves to the other panoramas and the
map; with the pose pass the two give the same result within the seed spread (BENCHMARKS §8.6).
Synthesized views (no panorama) are not refined. ``M`` is handed back in the caller's world
units; the pipeline applies ``world_from_cam' = inv(M) @ world_from_cam`` to each panorama.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from torch import Tensor

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.prior.layout_planes import LayoutPlanesConfig
from panoimager_ros.prior.layout_walls import LayoutWallsConfig
from panoimager_ros.splat.optim import Adam


class PoseGauge(enum.Enum):
    """What fixes the corrections' common rotation and shift (the map can absorb those)."""

    ANCHOR = "anchor"  # the first panorama is never corrected (the default)
    MEAN = "mean"  # every panorama is corrected; the mean correction is held at zero


class PosePassMode(enum.Enum):
    """Whether the pose pass runs before a fit that refines the poses (pipeline/pose_pass.py)."""

    OFF = "off"  # never
    ON = "on"  # whenever the fit refines the poses
    AUTO = "auto"  # where the fit refines the poses and some of the prior's registered pairs are explained by a
    #   rotation alone (their centres pinned together, or every translation dropped): the prior's poses are
    #   known to be partly unmeasured there. Scans whose pairs all have a measured translation keep the prior's
    #   poses as the fit's start (on ZInD the pass made them worse, BENCHMARKS §8.6)


class PassWarmStart(enum.Enum):
    """Whether the fit starts from the pose pass's map instead of Gaussians seeded from the prior's depth."""

    OFF = "off"  # never: the fit seeds its Gaussians from the prior's depth (re-measured where it applies)
    ON = "on"  # whenever the pass ran
    AUTO = "auto"  # where the prior measured no depth (a pure rotation): there the fit would start from a
    #   median-depth shell, and the pass's map is the only geometry already fitted to the images (+0.3 dB on the
    #   worst panorama at j5 and j6, BENCHMARKS §8.7). Where depth was re-measured, that depth is the better start


class PoseRefineMode(enum.Enum):
    """Whether the fit refines the panorama poses."""

    OFF = "off"  # the prior's poses are final
    ON = "on"  # learn one rotation + centre shift per panorama (see PoseGauge)
    AUTO = "auto"  # ON when the prior's motion regime is pure rotation or weak parallax, or its pairs are partly
    #   rotation-only models (the pipeline decides: there the prior dropped or barely measured the
    #   translations); fit_gaussians alone: OFF


@dataclass
class PosePassConfig:
    """The pose pass: before the fit, a short fit on coarse captured views that only serves the poses.

    Where pose refinement is on (and, with ``mode: auto``, where some of the prior's registered pairs
    are explained by a rotation alone), the pass refines the prior's poses against a small, coarse map
    (coarse views keep the photometric gradient of a pose coherent, BENCHMARKS §8.4). Where the
    prior had triangulated depth from its own (wrong) poses, that depth is measured again with the
    pass's poses (``remeasure_depth``), so the fit's depth anchors, its initialisation and the
    completion's warps agree with the poses it starts from. The fit then refines the poses further.
    Where the prior measured no depth (a pure rotation), the fit starts from the pass's map instead
    (``warm_start``), its floor and ceiling Gaussians first moved onto planes swept with the pass's poses
    (``layout_planes``, prior/layout_planes.py; BENCHMARKS §8.7). Where the depth was re-measured instead,
    the walls are swept as one facet per azimuth sector and the fit's fallback puts the walls' unmeasured
    pixels on them (``layout_walls``, prior/layout_walls.py; BENCHMARKS §8.8).
    """

    mode: PosePassMode = PosePassMode.AUTO  # off | on | auto (where some registered pairs are rotation-only)
    fraction: float = 0.4  # steps of the pass, as a fraction of splat.iterations (0 = no pass; default 600)
    image_downscale: int = 2  # the captured views are reduced by this factor (default preset: 160 -> 80 px)
    init_budget: int = 12000  # initial Gaussians of the pass's map
    max_gaussians: int = 25000  # cap of the pass's map
    remeasure_depth: bool = True  # sweep the prior's depth again with the pass's poses, where the prior had
    #   triangulated it (the classical prior; not a pure rotation, whose depth the prior never measured)
    warm_start: PassWarmStart = PassWarmStart.AUTO  # off | on | auto (where the prior measured no depth)
    layout_planes: LayoutPlanesConfig = field(default_factory=LayoutPlanesConfig)  # a warm start of a pure
    #   rotation: the floor and the ceiling swept as planes with the pass's poses, the map moved onto them
    layout_walls: LayoutWallsConfig = field(default_factory=LayoutWallsConfig)  # a fit seeded from the
    #   re-measured depth: wall facets swept with the pass's poses, for the fallback of the walls' unmeasured pixels

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        if not isinstance(self.mode, PosePassMode):
            raise ConfigError("splat.pose_refine.pre_pass.mode", f"expected off|on|auto, got {self.mode!r}")
        frac = self.fraction
        if isinstance(frac, bool) or not isinstance(frac, (int, float)) or not 0.0 <= frac <= 1.0:
            raise ConfigError("splat.pose_refine.pre_pass.fraction", f"expected a number in [0, 1], got {frac!r}")
        for key in ("image_downscale", "init_budget", "max_gaussians"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ConfigError(f"splat.pose_refine.pre_pass.{key}", f"expected an integer >= 1, got {val!r}")
        if self.init_budget > self.max_gaussians:
            raise ConfigError("splat.pose_refine.pre_pass.init_budget",
                              f"expected <= max_gaussians ({self.max_gaussians}), got {self.init_budget}")
        if not isinstance(self.warm_start, PassWarmStart):
            raise ConfigError("splat.pose_refine.pre_pass.warm_start", f"expected off|on|auto, got {self.warm_start!r}")
        self.layout_planes.validate()
        self.layout_walls.validate()
        if not isinstance(self.remeasure_depth, bool):
            raise ConfigError("splat.pose_refine.pre_pass.remeasure_depth",
                              f"expected true|false, got {self.remeasure_depth!r}")


@dataclass
class PoseRefineConfig:
    """Per-panorama pose corrections learnt with the Gaussians (BENCHMARKS §8.2)."""

    mode: PoseRefineMode = PoseRefineMode.AUTO  # off | on | auto (on where the prior's translations are partly
    #   unmeasured: pure rotation, weak parallax, or pairs partly rotation-only)
    lr_rotation: float = 5e-4  # Adam lr of the axis-angle correction (rad per step)
    lr_translation: float = 5e-4  # Adam lr of the centre shift (fit-world units per step: median depth = 2)
    start_fraction: float = 0.1  # corrections start after this fraction of the steps (first a coarse model)
    max_rotation_deg: float = 5.0  # a correction is clamped to this rotation ...
    max_translation: float = 0.25  # ... and this centre shift (fit-world units), so a bad step cannot run away
    gauge: PoseGauge = PoseGauge.ANCHOR  # anchor: the first panorama fixed | mean: all panoramas corrected, the mean
    #   correction zero (+1 dB on j6 without the pose pass; with it, no result either way, and -0.3 dB on ZInD,
    #   BENCHMARKS §8.6)
    pre_pass: PosePassConfig = field(default_factory=PosePassConfig)  # a short coarse fit for the poses
    #   alone before the fit, and the prior's depth measured again with its poses (pipeline/pose_pass.py)

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name == "mode":
                if not isinstance(val, PoseRefineMode):
                    raise ConfigError("splat.pose_refine.mode", f"expected off|on|auto, got {val!r}")
            elif f.name == "gauge":
                if not isinstance(val, PoseGauge):
                    raise ConfigError("splat.pose_refine.gauge", f"expected mean|anchor, got {val!r}")
            elif f.name == "pre_pass":
                val.validate()
            elif not (math.isfinite(val) and val >= 0.0):
                raise ConfigError(f"splat.pose_refine.{f.name}", f"expected a finite number >= 0, got {val}")
        if self.start_fraction >= 1.0:
            raise ConfigError("splat.pose_refine.start_fraction", f"expected < 1, got {self.start_fraction}")


def axis_angle_to_matrix(omega: Tensor) -> Tensor:  # [3] -> [3, 3]
    """Rodrigues' formula, differentiable at 0 (series for small angles)."""
    theta2 = (omega * omega).sum()
    theta = torch.sqrt(theta2 + 1e-24)
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta2 + 1e-24))
    zero = omega.new_zeros(())
    k = torch.stack([torch.stack([zero, -omega[2], omega[1]]),
                     torch.stack([omega[2], zero, -omega[0]]),
                     torch.stack([-omega[1], omega[0], zero])])
    return torch.eye(3, dtype=omega.dtype, device=omega.device) + a * k + b * (k @ k)


def correction_matrix(omega: Tensor, tau: Tensor, centre: Tensor) -> Tensor:  # [3], [3], [3] -> [4, 4]
    """``M = [R_d^T | c - R_d^T (c + tau)]``: the world motion that moves a view of the panorama."""
    rt = axis_angle_to_matrix(omega).T
    top = torch.cat([rt, (centre - rt @ (centre + tau))[:, None]], dim=1)
    bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=top.dtype, device=top.device)
    return torch.cat([top, bottom], dim=0)


def camera_centre(cam_from_world: Tensor) -> Tensor:  # [4, 4] -> [3]
    """The world position of a camera: ``-R^T t``."""
    return -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]


class PoseRefiner:
    """The learnt corrections of the panoramas in ``groups`` (view -> panorama index, -1 = not refined)."""

    def __init__(self, groups: Sequence[int], cams: Sequence[Tensor], cfg: PoseRefineConfig,
                 device: torch.device) -> None:
        self.cfg = cfg
        self.group_of_view = list(groups)
        self.base = [cam.detach() for cam in cams]  # the prior's cam_from_world of every view
        ids = sorted({g for g in groups if g >= 0})
        self.anchor = ids[0] if ids and cfg.gauge is PoseGauge.ANCHOR else None
        self.slot = {g: k for k, g in enumerate(ids)}
        centres = torch.zeros(len(ids), 3, dtype=torch.float32, device=device)
        for g, cam in zip(groups, cams):
            if g >= 0:
                centres[self.slot[g]] = camera_centre(cam.detach().to(torch.float32))
        self.centres = centres  # [G, 3] fit-world centres of the panoramas
        self.omega = torch.zeros(len(ids), 3, dtype=torch.float32, device=device, requires_grad=True)  # [G, 3]
        self.tau = torch.zeros(len(ids), 3, dtype=torch.float32, device=device, requires_grad=True)  # [G, 3]
        self.optimizer = Adam([{"params": [self.omega], "lr": cfg.lr_rotation},
                               {"params": [self.tau], "lr": cfg.lr_translation}], eps=1e-15)

    def active(self, view: int) -> bool:
        """True when the view's pose is corrected (a captured view of a panorama, not the anchor)."""
        g = self.group_of_view[view]
        return g >= 0 and g != self.anchor

    def refined_cam(self, view: int) -> Tensor:  # -> [4, 4]
        """The view's cam_from_world under its panorama's current correction (differentiable)."""
        if not self.active(view):
            return self.base[view]
        k = self.slot[self.group_of_view[view]]
        return self.base[view] @ correction_matrix(self.omega[k], self.tau[k], self.centres[k])

    def step(self) -> None:
        """Adam step on the corrections (skipped when a gradient is not finite), the gauge, then the clamps."""
        grads = [p.grad for p in (self.omega, self.tau) if p.grad is not None]
        if grads and all(bool(torch.isfinite(g).all()) for g in grads):
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        with torch.no_grad():
            if self.anchor is None:  # PoseGauge.MEAN: no common turn or shift of all the panoramas
                self.omega.sub_(self.omega.mean(dim=0, keepdim=True))
                self.tau.sub_(self.tau.mean(dim=0, keepdim=True))
            _clamp_rows(self.omega, math.radians(self.cfg.max_rotation_deg))
            _clamp_rows(self.tau, self.cfg.max_translation)
            if not (torch.isfinite(self.omega).all() and torch.isfinite(self.tau).all()):
                self.omega.zero_()
                self.tau.zero_()
                self.optimizer.state.clear()

    def corrections(self, world_scale: float) -> dict[int, np.ndarray]:
        """Panorama index -> M (4, 4) float64 in the caller's world (the fit ran in x' = s x)."""
        out = {}
        with torch.no_grad():
            for g, k in self.slot.items():
                m = correction_matrix(self.omega[k].double(), self.tau[k].double() / world_scale,
                                      self.centres[k].double() / world_scale)
                out[g] = m.cpu().numpy()
        return out


def make_refiner(groups: Sequence[int], cams: Sequence[Tensor], cfg: PoseRefineConfig,
                 device: torch.device) -> PoseRefiner | None:
    """The corrections when the mode is ON and at least two panoramas have captured views, else None."""
    if cfg.mode is not PoseRefineMode.ON or len({g for g in groups if g >= 0}) < 2:
        return None
    return PoseRefiner(groups, cams, cfg, device)


def _clamp_rows(x: Tensor, limit: float) -> None:  # [G, 3], in place
    norm = x.norm(dim=1, keepdim=True)
    x.mul_(torch.where(norm > limit, limit / norm.clamp_min(1e-12), torch.ones_like(norm)))


def pose_change(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """(rotation angle in degrees, centre distance in world units) between two world_from_cam poses."""
    b, a = np.asarray(before, np.float64), np.asarray(after, np.float64)
    cos = (np.trace(b[:3, :3].T @ a[:3, :3]) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0)))), float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


def refine_world_from_cam(world_from_cam: np.ndarray, m: np.ndarray | None) -> np.ndarray:
    """``inv(M) @ world_from_cam`` (the refined pose), or the pose unchanged without a correction."""
    if m is None:
        return np.asarray(world_from_cam, np.float64)
    return np.linalg.inv(np.asarray(m, np.float64)) @ np.asarray(world_from_cam, np.float64)

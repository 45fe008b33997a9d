"""Photometric refinement of the panorama poses inside the Gaussian fit.

The prior's poses are not exact: a scan in place that the prior reads as a pure rotation keeps
no translation at all (the few centimetres of wobble are dropped), and real photographs carry a
little rotation error. Every captured chart of one panorama shares that panorama's centre, so
one correction per panorama is learnt together with the Gaussians: a rotation ``R_d``
(axis-angle ``omega``) about the panorama's centre ``c`` and a shift ``tau`` of that centre.

In the fit's world a refined panorama has ``world_from_cam' = [R_d R | c + tau]``; for every
view cut from it ``cam_from_world' = cam_from_world @ M`` with

    M = [R_d^T | c - R_d^T (c + tau)]          (4, 4), world -> world

so a view needs only its own pose and the group's centre. The first refined panorama is the
anchor (no correction): the Gaussians fix the rest of the gauge. Synthesized views (no panorama)
are not refined. ``M`` is handed back in the caller's world units; the pipeline applies
``world_from_cam' = inv(M) @ world_from_cam`` to each panorama.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.splat.optim import Adam


class PoseRefineMode(enum.Enum):
    """Whether the fit refines the panorama poses."""

    OFF = "off"  # the prior's poses are final
    ON = "on"  # learn one rotation + centre shift per panorama (the first is the anchor)
    AUTO = "auto"  # ON when the prior's motion regime is pure rotation or weak parallax, or its pairs are partly
    #   rotation-only models (the pipeline decides: there the prior dropped or barely measured the
    #   translations); fit_gaussians alone: OFF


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

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name == "mode":
                if not isinstance(val, PoseRefineMode):
                    raise ConfigError("splat.pose_refine.mode", f"expected off|on|auto, got {val!r}")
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
        self.anchor = ids[0] if ids else None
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
        """True when the view's pose is corrected (a captured view of a panorama other than the anchor)."""
        g = self.group_of_view[view]
        return g >= 0 and g != self.anchor

    def refined_cam(self, view: int) -> Tensor:  # -> [4, 4]
        """The view's cam_from_world under its panorama's current correction (differentiable)."""
        if not self.active(view):
            return self.base[view]
        k = self.slot[self.group_of_view[view]]
        return self.base[view] @ correction_matrix(self.omega[k], self.tau[k], self.centres[k])

    def step(self) -> None:
        """Adam step on the corrections (skipped when a gradient is not finite), then clamp them."""
        grads = [p.grad for p in (self.omega, self.tau) if p.grad is not None]
        if grads and all(bool(torch.isfinite(g).all()) for g in grads):
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        with torch.no_grad():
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

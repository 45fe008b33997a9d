"""Evaluation views of the benchmark: alignment, renderers, held-out views and their coverage.

Frames. The pipeline reconstructs in its own world (``est``): the ground-truth world for the
oracle prior, a similarity of it for the others. :func:`align_trajectory` fits
``x_gt = s R x_est + t`` (a :class:`~panoimager_ros.prior.rig.Sim3`, "gt_from_est") on the
panorama centres with Umeyama (Sim(3)); for a pure rotation (``rotation_only``, or centres that
cannot fix a rotation) it keeps the rotation-only alignment of
:func:`panoimager_ros.eval.metrics.ate` and takes the scale from depth (or 1 when metric).
Held-out views are defined at ground-truth poses; a model is rendered at
``est_from_gt(pose)`` and its depth multiplied by ``s`` into metres.

Renderers (:class:`ViewRenderer`) draw pinhole and ERP views in the est frame: the Gaussian
model (:class:`GaussianRenderer`), or the ground-truth scene seen through a similarity
(:class:`SceneRenderer`, the "perfect reconstruction" stand-in of the tests).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama
from panoimager_ros.eval.metrics import ate
from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations
from panoimager_ros.geometry.se3 import average_rotations, invert_pose, make_pose
from panoimager_ros.geometry.warp import warp_erp_to_pinhole
from panoimager_ros.prior.rig import Sim3, apply_world_sim3_to_world_from_cam
from panoimager_ros.synthetic.scenes import render_scene_erp, render_scene_pinhole

NONVISIBLE_COVERAGE = 0.35  # the paper's non-visible protocol: max warp coverage from any input below this

RenderTriple = tuple[np.ndarray, np.ndarray, np.ndarray]  # rgb (h, w, 3) float [0, 1], depth (h, w), alpha (h, w)


def invert_sim3(sim: Sim3) -> Sim3:
    """The inverse similarity (``x_old = s' R' x_new + t'``)."""
    r_t = np.asarray(sim.rotation).T
    return Sim3(1.0 / sim.scale, r_t, -(r_t @ np.asarray(sim.translation)) / sim.scale)


def transform_pose(sim: Sim3, world_from_cam: np.ndarray) -> np.ndarray:
    """A world_from_cam (4, 4) expressed in the world ``x_new = s R x + t`` (rotation rigid, centre moved)."""
    return apply_world_sim3_to_world_from_cam(sim, world_from_cam)


@dataclass
class Alignment:
    """How the estimated trajectory maps onto the ground truth."""

    gt_from_est: Sim3  # x_gt = s R x_est + t
    rotation_only: bool  # True: rotation + centroid (+ depth scale), centres not used for R
    note: str | None = None  # why the alignment was reduced, or None

    def est_pose(self, world_from_cam_gt: np.ndarray) -> np.ndarray:
        """A ground-truth world_from_cam (4, 4) in the est frame."""
        return transform_pose(invert_sim3(self.gt_from_est), world_from_cam_gt)

    def gt_pose(self, world_from_cam_est: np.ndarray) -> np.ndarray:
        """An est world_from_cam (4, 4) in the ground-truth frame."""
        return transform_pose(self.gt_from_est, world_from_cam_est)


def align_trajectory(est: Sequence[np.ndarray], gt: Sequence[np.ndarray], rotation_only: bool = False,
                     depth_scale: float | None = None) -> Alignment:
    """Sim(3) gt_from_est of world_from_cam (4, 4) lists; see the module docstring.

    ``depth_scale`` (GT metres per est unit, e.g. a median depth ratio) is the scale used by the
    rotation-only alignment; None keeps 1.
    """
    res = ate(est, gt, with_scale=True)
    e, g = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    r = average_rotations(g[:, :3, :3] @ np.transpose(e[:, :3, :3], (0, 2, 1)))
    if not rotation_only and res.degenerate is None:
        if rotation_error_deg_between(np.asarray(res.rotation), r) <= MAX_CENTRE_ROTATION_GAP_DEG:
            return Alignment(Sim3(res.scale, res.rotation, res.translation), False)
        return _centres_with_rotation(e[:, :3, 3], g[:, :3, 3], r)
    s = 1.0 if depth_scale is None or not np.isfinite(depth_scale) or depth_scale <= 0 else float(depth_scale)
    t = g[:, :3, 3].mean(0) - s * r @ e[:, :3, 3].mean(0)
    note = res.degenerate or "pure rotation: rotation-only alignment"
    return Alignment(Sim3(s, r, t), True, note + ("" if depth_scale is None else ", scale from depth"))


MAX_CENTRE_ROTATION_GAP_DEG = 1.0  # Umeyama's rotation farther than this from the cameras' own: centres can't fix it


def rotation_error_deg_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle (deg) between two rotations."""
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def align_orientations_then_centres(est: Sequence[np.ndarray], gt: Sequence[np.ndarray]) -> Alignment:
    """gt_from_est: the rotation is the mean of the cameras' gt R est^T, then scale and translation fit the centres.

    ``est``, ``gt``: world_from_cam (4, 4) lists of equal length, at least 2 with distinct centres.
    """
    e, g = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if e.shape != g.shape or e.ndim != 3 or len(e) < 2:
        raise InputError("trajectories", f"expected two equal lists of >= 2 (4, 4) poses, got {e.shape}, {g.shape}")
    r = average_rotations(g[:, :3, :3] @ np.transpose(e[:, :3, :3], (0, 2, 1)))
    al = _centres_with_rotation(e[:, :3, 3], g[:, :3, 3], r)
    return Alignment(al.gt_from_est, False, "rotation of the camera orientations, then scale and centres")


def _centres_with_rotation(ce: np.ndarray, cg: np.ndarray, r: np.ndarray) -> Alignment:
    """Scale and translation fitted to the centres for a rotation fixed by the camera orientations.

    Near-collinear centres leave Umeyama's rotation about their line free (seen: 3.4 deg off on
    a 0.3 m line while the cameras agree to 0.02 deg); the orientations pin it down.
    """
    de, dg = ce - ce.mean(0), cg - cg.mean(0)
    s = float(np.sum(dg * (de @ r.T)) / max(float(np.sum(de * de)), 1e-12))
    t = cg.mean(0) - s * r @ ce.mean(0)
    return Alignment(Sim3(s, r, t), False, "sim3 with the rotation of the camera orientations (centres near-collinear)")


class ViewRenderer(Protocol):
    """Draws views of a reconstruction in its own (est) frame."""

    def pinhole(self, cam_from_world: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderTriple:
        """Pinhole view: rgb, z-depth (0 = empty), alpha."""
        ...

    def erp(self, world_from_cam: np.ndarray, height: int) -> RenderTriple:
        """ERP view (H, 2H): rgb, ray depth (0 = empty), alpha."""
        ...


class GaussianRenderer:
    """Renders a splat GaussianModel (anything with means, quats_normalized, scales, opacities, colors)."""

    def __init__(self, model: Any, background: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.model = model
        self.background = torch.as_tensor(list(background), dtype=torch.float32)

    def pinhole(self, cam_from_world: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderTriple:
        """Pinhole render (rgb, depth, alpha) at ``cam_from_world``."""
        from panoimager_ros.splat.rasterize import render

        m = self.model
        with torch.no_grad():
            dt, dev = m.means.dtype, m.means.device
            out = render(m.means, m.quats_normalized, m.scales, m.opacities, m.colors,
                         torch.as_tensor(np.asarray(cam_from_world), dtype=dt, device=dev),
                         torch.as_tensor(np.asarray(K), dtype=dt, device=dev), int(width), int(height),
                         background=self.background.to(dev, dt))
        return tuple(x.detach().cpu().numpy().astype(np.float32) for x in (out.rgb, out.depth, out.alpha))  # type: ignore[return-value]

    def erp(self, world_from_cam: np.ndarray, height: int) -> RenderTriple:
        """ERP render (rgb, depth, alpha) at ``world_from_cam``."""
        from panoimager_ros.splat.erp_render import render_erp

        m = self.model
        with torch.no_grad():
            return render_erp(m.means, m.quats_normalized, m.scales, m.opacities, m.colors,
                              np.asarray(world_from_cam, dtype=np.float64), int(height), 2 * int(height),
                              background=self.background.to(m.means.device, m.means.dtype))


class SceneRenderer:
    """The ground-truth scene seen from the est frame ``x_gt = s R x_est + t`` (a perfect reconstruction)."""

    def __init__(self, scene: object, gt_from_est: Sim3 | None = None, supersample: int = 2) -> None:
        self.scene = scene
        self.sim = gt_from_est or Sim3.identity()
        self.supersample = supersample

    def pinhole(self, cam_from_world: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderTriple:
        """Ground-truth pinhole render (rgb, depth, alpha) at an estimated-frame pose."""
        world_from_gt = transform_pose(self.sim, invert_pose(np.asarray(cam_from_world, dtype=np.float64)))
        rgb, z = render_scene_pinhole(self.scene, invert_pose(world_from_gt), K, height, width, self.supersample)
        return rgb.astype(np.float32) / 255.0, z / self.sim.scale, (z > 0).astype(np.float32)

    def erp(self, world_from_cam: np.ndarray, height: int) -> RenderTriple:
        """Ground-truth ERP render (rgb, depth, alpha) at an estimated-frame pose."""
        pose = transform_pose(self.sim, world_from_cam)
        rgb, d = render_scene_erp(self.scene, pose, height, 2 * height, self.supersample)
        return rgb.astype(np.float32) / 255.0, d / self.sim.scale, (d > 0).astype(np.float32)


@dataclass
class EvalView:
    """A pinhole view at a ground-truth pose with its ground-truth render."""

    cam_from_world_gt: np.ndarray  # (4, 4) OpenCV, ground-truth world
    K: np.ndarray  # (3, 3)
    rgb_gt: np.ndarray  # (h, w, 3) uint8
    depth_gt: np.ndarray  # (h, w) float32 z-depth metres, 0 = nothing hit
    coverage: float  # max over inputs of the forward-warp coverage (fraction of pixels)
    source: int  # index of the held-out pose it belongs to

    @property
    def nonvisible(self) -> bool:
        """True when too little of the view is seen by the inputs to judge it."""
        return self.coverage < NONVISIBLE_COVERAGE


def warp_coverage(panoramas: Sequence[Panorama], cam_from_world: np.ndarray, fov_deg: float, size: int) -> float:
    """Max over inputs of the fraction of a (size x size) pinhole view that their GT RGB-D warps cover.

    Uses ground-truth depth and poses (the protocol selects views independently of the method);
    ``size`` should be coarse enough (about the inputs' angular resolution) that forward splatting
    leaves no magnification holes.
    """
    k = chart_intrinsics(ChartConfig(size=size, fov_deg=fov_deg))
    best = 0.0
    for i, p in enumerate(panoramas):
        if p.depth_gt is None or p.world_from_cam_gt is None:
            raise InputError(f"panorama {i}", "expected depth_gt and world_from_cam_gt for the coverage protocol")
        res = warp_erp_to_pinhole(p.image[..., :1], p.depth_gt, invert_pose(p.world_from_cam_gt), k,
                                  cam_from_world, (size, size))
        best = max(best, float(res.mask.mean()))
    return best


def held_out_views(capture: Any, chart_cfg: ChartConfig, coverage_size: int | None = None,
                   directions: Sequence[int] | None = None) -> list[EvalView]:
    """Pinhole views at every SceneCapture.held_out pose, one per chart direction of ``chart_cfg``.

    ``directions`` picks chart indices (default: all). GT renders are supersampled 2x.
    """
    rots = chart_rotations(chart_cfg)
    k = chart_intrinsics(chart_cfg)
    idx = list(range(len(rots))) if directions is None else list(directions)
    h_in = capture.panoramas[0].image.shape[0]
    cov = coverage_size or max(8, h_in // 4)
    views = []
    for s, pose in enumerate(capture.held_out):
        for d in idx:
            cam = invert_pose(np.asarray(pose, dtype=np.float64) @ make_pose(rots[d], np.zeros(3)))
            rgb, z = render_scene_pinhole(capture.scene, cam, k, chart_cfg.size, chart_cfg.size, 2)
            views.append(EvalView(cam, k, rgb, z, warp_coverage(capture.panoramas, cam, chart_cfg.fov_deg, cov), s))
    return views


@dataclass
class RenderedView:
    """A model render of an EvalView, in ground-truth units."""

    view: EvalView
    rgb: np.ndarray  # (h, w, 3) float32 in [0, 1]
    depth: np.ndarray  # (h, w) float32 z-depth, GT metres (0 = empty)
    alpha: np.ndarray  # (h, w) float32


def render_eval_views(renderer: ViewRenderer, views: Sequence[EvalView], align: Alignment) -> list[RenderedView]:
    """Render each view at ``align.est_pose`` of its GT pose; depth scaled into GT metres."""
    out = []
    for v in views:
        cam_est = invert_pose(align.est_pose(invert_pose(v.cam_from_world_gt)))
        h, w = v.depth_gt.shape
        rgb, depth, alpha = renderer.pinhole(cam_est, v.K, w, h)
        out.append(RenderedView(v, np.clip(rgb, 0, 1), depth * align.gt_from_est.scale, alpha))
    return out


LpipsFn = Callable[[np.ndarray, np.ndarray], float]


def lpips_function() -> tuple[LpipsFn | None, str | None]:
    """(lpips(a, b) on (h, w, 3) float [0, 1] images, None) when eval/lpips.py can run, else (None, why)."""
    try:
        from panoimager_ros.eval import lpips as mod  # optional: AlexNet weights may be missing
    except ImportError as exc:
        return None, f"LPIPS skipped: panoimager_ros.eval.lpips not importable ({exc})"
    try:
        if not mod.available():
            return None, "LPIPS skipped: no AlexNet backbone weights here (see eval/lpips.py find_weights)"
        model = mod.LpipsAlex.load()
    except Exception as exc:  # noqa: BLE001 - an optional metric must not stop the benchmark
        return None, f"LPIPS skipped: {type(exc).__name__}: {exc}"
    min_size = int(getattr(mod, "MIN_SIZE", 1))

    def fn(a: np.ndarray, b: np.ndarray) -> float:
        if min(a.shape[:2]) < min_size:
            return float("nan")  # too small for AlexNet's receptive field
        return float(mod.lpips(a, b, model))

    return fn, None

"""Geometric conditions of a target view: pooled warps, reliability, condition dropout.

For target ``t`` every reference panorama ``r`` (the ``max_references`` nearest
centres) is forward-warped into the target with the prior's depth:

* the ERP ``pano_depth`` (ray depth) when the prior provides it, else
* the per-chart ``ChartGeometry`` z-depths, using only the charts whose frustum
  overlaps the target (a ``probe x probe`` grid of depth samples is projected);

all with the z-buffer and depth-edge rule of :mod:`panoimager_ros.geometry.warp`.
Points of a reference are cached once (:class:`ReferenceCloud`), then splatted per
target with :func:`~panoimager_ros.geometry.warp.forward_warp_points`. The warped
colours carry a fourth channel, the prior confidence. Pixels where a far surface
shows through a splatting gap of a nearer one (>= 3 of the 8 neighbours nearer by
more than ``edge_rel_thresh``) are dropped.

Pooling: per pixel the nearest warped surface wins; references whose depth is
within ``pool_rel_tol`` (relative) of it are blended, weighted by confidence.

Reliability, on pixels seen by >= 2 references:

* ``R(p)``: mean over references of the reprojection residual, i.e. the angle
  at the reference centre between its own warped point and the pooled point,
  in target pixels (angle * f_t), truncated at ``residual_cap_px``;
* ``δ(p) = (D_2nd - D_nearest) / D_nearest`` truncated at ``disagreement_cap``;
* ``ω_t = exp(-α R̄_t - β Δ̄_t)`` with the means over those pixels (0 if none),
  ``ω_t = 0`` when the target has no valid warped pixel;
* dropout weight ``ω_i = v_i exp(-R̄_t / (τ_R + ε))``, ``v_i`` = coverage;
* pixel reliability of warped pixels ``conf(p) exp(-R(p)/τ_R) exp(-β δ(p))``.

Dropout: ``z ~ Bernoulli(ω_i)`` for each of (rgb, pose, depth), drawn from
``numpy.random.default_rng([dropout_seed, target_index])`` (order-independent);
fallbacks: mean RGB of the warp (0.5 grey if empty), zero depth, identity pose.
The proxy depth ``D̃_t`` is the pooled warped depth only (0 = unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from panoimager_ros.completion.config import CompletionConfig
from panoimager_ros.completion.targets import TargetCamera
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart, ChartGeometry, Panorama, PriorResult
from panoimager_ros.geometry.charts import resample_erp_to_pinhole
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import camera_center, invert_pose, make_pose, transform_points
from panoimager_ros.geometry.warp import WarpResult, depth_edge_mask, forward_warp_points

_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


@dataclass
class ReferenceCloud:
    """World points of one reference panorama, split by source (one ERP or one per chart)."""

    pano_index: int
    centre: np.ndarray  # (3,) world camera centre
    points: list[np.ndarray]  # per source (M_s, 3) world points
    colors: list[np.ndarray]  # per source (M_s, 4) float32: RGB in [0, 1], prior confidence
    probes: list[np.ndarray]  # per source (q, 3) world probe points for frustum culling
    is_erp: bool = False  # True: one ERP source, never culled


@dataclass
class GateSample:
    """Bernoulli gates of the target-side conditions (True = keep the condition)."""

    rgb: bool = True
    pose: bool = True
    depth: bool = True


@dataclass
class TargetConditions:
    """Everything a completion backend may use for one target."""

    target: TargetCamera
    index: int  # target index in the stage
    warp_rgb: np.ndarray  # (h, w, 3) float32 in [0, 1], 0 where mask is False
    warp_depth: np.ndarray  # (h, w) float32 pooled z-depth = proxy depth D̃_t, 0 = unknown
    mask: np.ndarray  # (h, w) bool, pooled valid warp
    pixel_reliability: np.ndarray  # (h, w) float32 in [0, 1], 0 outside the mask
    coverage: float  # v_i, fraction of pixels with a warped reference pixel
    omega_t: float  # scalar reliability of the target
    omega_i: float  # dropout keep-probability of the target-side conditions
    residual_px: float  # R̄_t
    disagreement: float  # Δ̄_t
    gate: GateSample
    fallback_rgb: np.ndarray  # (3,) float32 mean RGB used when the rgb gate is closed
    reference_index: int = -1  # pano index of the best-covering reference (-1 if none)
    per_reference_coverage: dict[int, float] = field(default_factory=dict)
    diagnostics: list[str] = field(default_factory=list)
    reference_rgb: np.ndarray | None = None  # (h, w, 3) float32 [0, 1], best reference at the target rotation
    reference_cam_from_world: np.ndarray | None = None  # (4, 4) of that reference view

    def gated_rgb(self) -> np.ndarray:
        """(h, w, 3) float32 warped RGB, or the mean-RGB image when the rgb gate is closed."""
        if self.gate.rgb:
            return self.warp_rgb
        return np.broadcast_to(self.fallback_rgb, self.warp_rgb.shape).astype(np.float32) * self.mask[..., None]

    def gated_depth(self) -> np.ndarray:
        """(h, w) float32 warped depth, or zeros when the depth gate is closed."""
        return self.warp_depth if self.gate.depth else np.zeros_like(self.warp_depth)


# ------------------------------------------------------------ reference clouds

def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def _probe(points_cam: np.ndarray, keep: np.ndarray, q: int) -> np.ndarray:
    h, w = keep.shape
    rows = np.linspace(0, h - 1, q).astype(int)
    cols = np.linspace(0, w - 1, q).astype(int)
    sub = keep[np.ix_(rows, cols)]
    return points_cam[np.ix_(rows, cols)][sub]


def _erp_cloud(p: int, pano: Panorama, prior: PriorResult, cfg: CompletionConfig) -> ReferenceCloud:
    assert prior.pano_depth is not None  # build_reference_clouds takes this path only with ERP depth
    depth = np.asarray(prior.pano_depth[p], dtype=np.float64)
    h, w = depth.shape
    if depth.ndim != 2 or w != 2 * h:
        raise InputError(f"prior.pano_depth[{p}]", f"expected an (H, 2H) ray-depth map, got {depth.shape}")
    rgb = cv2.resize(pano.image, (w, h), interpolation=cv2.INTER_AREA) if pano.image.shape[:2] != (h, w) else pano.image
    conf = np.ones((h, w), np.float32)
    if prior.pano_confidence is not None:
        conf = np.clip(np.nan_to_num(np.asarray(prior.pano_confidence[p], np.float32)), 0.0, 1.0)
    keep = _valid(depth) & ~depth_edge_mask(np.nan_to_num(depth), cfg.edge_rel_thresh, wrap_columns=True)
    s = cfg.erp_supersample  # s x s sub-pixel rays per ERP pixel, parent depth, bilinear colour
    if s > 1:
        rgb = cv2.resize(rgb, (w * s, h * s), interpolation=cv2.INTER_LINEAR)
        conf = cv2.resize(conf, (w * s, h * s), interpolation=cv2.INTER_NEAREST)
        depth = np.repeat(np.repeat(np.where(keep, depth, 0.0), s, axis=0), s, axis=1)
        keep = np.repeat(np.repeat(keep, s, axis=0), s, axis=1)
    world_from_cam = np.asarray(prior.pano_world_from_cam[p], dtype=np.float64)
    pts = transform_points(world_from_cam, erp_directions(h * s, w * s)[keep] * depth[keep][:, None])
    col = np.concatenate([rgb[keep].astype(np.float32) / 255.0, conf[keep][:, None]], axis=1)
    return ReferenceCloud(p, world_from_cam[:3, 3].copy(), [pts], [col], [pts[:0]], is_erp=True)


def _owned(chart: Chart, axes: np.ndarray, K: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: pixels whose pano-frame ray is closest to this chart's axis (no overlap duplicates)."""
    rays = pixel_rays(K, *hw) @ np.asarray(chart.pano_from_chart, np.float64).T
    own = np.asarray(chart.pano_from_chart, np.float64)[:, 2]
    return rays @ own >= (rays @ axes.T).max(axis=-1) - 1e-12


def _chart_source(chart: Chart, geo: ChartGeometry, axes: np.ndarray,
                  cfg: CompletionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    depth = np.asarray(geo.depth, dtype=np.float64)
    if depth.shape != chart.image.shape[:2]:
        raise InputError(f"chart ({chart.pano_index}, {chart.chart_index}) depth",
                         f"expected shape {chart.image.shape[:2]}, got {depth.shape}")
    K = np.asarray(geo.K, np.float64)
    keep = _valid(depth) & ~depth_edge_mask(np.nan_to_num(depth), cfg.edge_rel_thresh)
    if cfg.chart_ownership:
        keep &= _owned(chart, axes, K, depth.shape)
    if chart.valid is not None:
        keep &= np.asarray(chart.valid, dtype=bool)
    cam = pixel_rays(K, *depth.shape) * np.where(keep, depth, 0.0)[..., None]
    world_from_cam = invert_pose(np.asarray(geo.cam_from_world, np.float64))
    conf = np.clip(np.nan_to_num(np.asarray(geo.confidence, np.float32)), 0.0, 1.0)
    col = np.concatenate([chart.image[keep].astype(np.float32) / 255.0, conf[keep][:, None]], axis=1)
    probe = transform_points(world_from_cam, _probe(cam, keep, cfg.chart_overlap_probe))
    return transform_points(world_from_cam, cam[keep]), col, probe


def build_reference_clouds(
    panoramas: list[Panorama], charts: list[Chart], prior: PriorResult, cfg: CompletionConfig
) -> list[ReferenceCloud]:
    """One cached point cloud per panorama (ERP pano_depth if present, else per-chart depth)."""
    if len(prior.pano_world_from_cam) != len(panoramas):
        raise InputError("prior.pano_world_from_cam",
                         f"expected {len(panoramas)} poses (one per panorama), got {len(prior.pano_world_from_cam)}")
    if prior.pano_depth is not None:
        return [_erp_cloud(p, pano, prior, cfg) for p, pano in enumerate(panoramas)]
    if len(prior.charts) != len(charts):
        raise InputError("prior.charts",
                         f"expected {len(charts)} ChartGeometry (one per chart), got {len(prior.charts)}")
    clouds = [ReferenceCloud(p, np.asarray(w, np.float64)[:3, 3].copy(), [], [], [])
              for p, w in enumerate(prior.pano_world_from_cam)]
    axes = {p: np.asarray([np.asarray(c.pano_from_chart, np.float64)[:, 2] for c in charts if c.pano_index == p])
            for p in range(len(clouds))}
    for chart, geo in zip(charts, prior.charts):
        if not 0 <= chart.pano_index < len(clouds):
            raise InputError(f"chart {chart.chart_index}",
                             f"expected pano_index in [0, {len(clouds)}), got {chart.pano_index}")
        pts, col, probe = _chart_source(chart, geo, axes[chart.pano_index], cfg)
        c = clouds[chart.pano_index]
        c.points.append(pts)
        c.colors.append(col)
        c.probes.append(probe)
    return clouds


# ------------------------------------------------------------ warping + pooling

def _overlaps(probe: np.ndarray, target: TargetCamera) -> bool:
    if len(probe) == 0:
        return False
    cam = transform_points(target.cam_from_world, probe)
    z = cam[:, 2]
    front = z > 1e-6
    if not front.any():
        return False
    u = target.K[0, 0] * cam[front, 0] / z[front] + target.K[0, 2]
    v = target.K[1, 1] * cam[front, 1] / z[front] + target.K[1, 2]
    mu, mv = 0.5 * target.width, 0.5 * target.height  # margin: probes are sparse
    return bool(np.any((u > -mu) & (u < target.width + mu) & (v > -mv) & (v < target.height + mv)))


def _in_frustum(points: np.ndarray, target: TargetCamera) -> np.ndarray:
    """(M,) bool pre-cull (1 px margin) with a (3, M) product, cheaper than an (M, 3) one under BLAS threading."""
    cam = target.cam_from_world[:3, :3] @ np.ascontiguousarray(points.T) + target.cam_from_world[:3, 3:4]
    z = cam[2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = target.K[0, 0] * cam[0] / zs + target.K[0, 1] * cam[1] / zs + target.K[0, 2]
    v = target.K[1, 1] * cam[1] / zs + target.K[1, 2]
    return front & (u > -1.5) & (u < target.width + 0.5) & (v > -1.5) & (v < target.height + 0.5)


def warp_reference(cloud: ReferenceCloud, target: TargetCamera, rel_tol: float) -> WarpResult:
    """Splat one reference into the target, culling non-overlapping charts and see-through pixels."""
    sel = [i for i in range(len(cloud.points)) if cloud.is_erp or _overlaps(cloud.probes[i], target)]
    hw = (target.height, target.width)
    if not sel:
        return WarpResult(np.zeros(hw + (4,), np.float32), np.zeros(hw, np.float32), np.zeros(hw, bool))
    pts = np.concatenate([cloud.points[i] for i in sel])
    col = np.concatenate([cloud.colors[i] for i in sel])
    inside = _in_frustum(pts, target)
    res = forward_warp_points(pts[inside], col[inside], target.cam_from_world, target.K, hw)
    res.mask &= ~see_through_mask(res.depth, res.mask, rel_tol)
    res.depth[~res.mask] = 0.0
    res.image[~res.mask] = 0.0
    return res


def see_through_mask(depth: np.ndarray, mask: np.ndarray, rel_tol: float, min_count: int = 3) -> np.ndarray:
    """(h, w) bool: valid pixels with >= min_count valid 8-neighbours nearer by more than rel_tol."""
    d = np.where(mask, depth, np.inf).astype(np.float64)
    pad = np.pad(d, 1, constant_values=np.inf)
    h, w = d.shape
    count = np.zeros((h, w), np.int32)
    for dy, dx in _NEIGHBOURS:
        nb = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        count += (nb < d * (1.0 - rel_tol)).astype(np.int32)
    return mask & (count >= min_count)


def pool_warps(warps: list[WarpResult], rel_tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest surface wins, ties within rel_tol blended by confidence.

    Returns (rgb (h, w, 3), depth (h, w), confidence (h, w), tie weights (R, h, w)).
    """
    depth = np.stack([np.where(w.mask, w.depth, np.inf) for w in warps])  # (R, h, w)
    d_min = depth.min(axis=0)
    tie = np.isfinite(depth) & (depth <= d_min * (1.0 + rel_tol))
    conf = np.stack([w.image[..., 3] for w in warps])
    wgt = tie * (conf + 1e-3)
    den = wgt.sum(axis=0)
    safe = np.where(den > 0, den, 1.0)
    rgb = np.einsum("rhw,rhwc->hwc", wgt, np.stack([w.image[..., :3] for w in warps])) / safe[..., None]
    pooled_depth = np.where(den > 0, (wgt * np.where(tie, depth, 0.0)).sum(0) / safe, 0.0)
    pooled_conf = np.where(den > 0, (wgt * conf).sum(0) / safe, 0.0)
    return rgb.astype(np.float32), pooled_depth.astype(np.float32), pooled_conf.astype(np.float32), wgt


def consistency_maps(
    warps: list[WarpResult], centres_cam: list[np.ndarray], pooled_depth: np.ndarray, K: np.ndarray,
    cfg: CompletionConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel reprojection residual R(p) (px), disagreement δ(p), and the >= 2-reference mask."""
    h, w = pooled_depth.shape
    rays = pixel_rays(K, h, w)  # (h, w, 3), z = 1
    depth = np.stack([np.where(wr.mask, wr.depth, np.inf) for wr in warps])
    valid = np.isfinite(depth)
    multi = valid.sum(0) >= 2
    if not multi.any():
        return np.zeros((h, w), np.float32), np.zeros((h, w), np.float32), multi
    srt = np.sort(depth, axis=0)
    gap = np.where(multi, srt[1] - np.where(multi, srt[0], 0.0), 0.0)
    delta = np.where(multi, gap / np.where(multi, srt[0], 1.0), 0.0)
    delta = np.minimum(delta, cfg.disagreement_cap)
    x_pool = rays * pooled_depth[..., None]
    err_sum = np.zeros((h, w))
    for r, c in enumerate(centres_cam):
        x_r = rays * np.where(valid[r], depth[r], 0.0)[..., None]
        a, b = x_r - c, x_pool - c
        cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
        err = np.arccos(np.clip(cos, -1.0, 1.0)) * K[0, 0]
        err_sum += np.where(valid[r], np.minimum(err, cfg.residual_cap_px), 0.0)
    resid = np.where(multi, err_sum / np.maximum(valid.sum(0), 1), 0.0)
    return resid.astype(np.float32), delta.astype(np.float32), multi


# ------------------------------------------------------------ per target

def _nearest_clouds(clouds: list[ReferenceCloud], target: TargetCamera, k: int) -> list[ReferenceCloud]:
    c = camera_center(target.cam_from_world)
    order = np.argsort([np.linalg.norm(cl.centre - c) for cl in clouds], kind="stable")
    return [clouds[i] for i in order[:k]]


def sample_gate(omega_i: float, index: int, cfg: CompletionConfig) -> GateSample:
    """Seeded Bernoulli(ω_i) gates for (rgb, pose, depth); all open when dropout is disabled."""
    if not cfg.dropout_enabled:
        return GateSample()
    z = np.random.default_rng([int(cfg.dropout_seed), int(index)]).random(3) < float(omega_i)
    return GateSample(rgb=bool(z[0]), pose=bool(z[1]), depth=bool(z[2]))


def build_conditions(
    clouds: list[ReferenceCloud], target: TargetCamera, index: int, cfg: CompletionConfig
) -> TargetConditions:
    """Warp the nearest references into ``target``, pool them and score their reliability."""
    refs = _nearest_clouds(clouds, target, cfg.max_references)
    warps = [warp_reference(cl, target, cfg.edge_rel_thresh) for cl in refs]
    rgb, depth, conf, _ = pool_warps(warps, cfg.pool_rel_tol)
    mask = depth > 0
    centres_cam = [transform_points(target.cam_from_world, cl.centre[None])[0] for cl in refs]
    resid, delta, multi = consistency_maps(warps, centres_cam, depth, target.K, cfg)
    coverage = float(mask.mean())
    per_ref = {cl.pano_index: float(wr.mask.mean()) for cl, wr in zip(refs, warps)}
    diags: list[str] = []
    r_bar = float(resid[multi].mean()) if multi.any() else 0.0
    d_bar = float(delta[multi].mean()) if multi.any() else 0.0
    if not mask.any():
        diags.append(f"target {index}: no valid warped pixel from {len(refs)} references; omega_t = 0")
        omega_t = 0.0
    else:
        omega_t = float(np.exp(-cfg.alpha * r_bar - cfg.beta * d_bar))
        if not multi.any():
            diags.append(f"target {index}: seen by a single reference only; no consistency check")
    omega_i = coverage * float(np.exp(-r_bar / (cfg.tau_R + cfg.eps)))
    rel = np.where(mask, conf * np.exp(-resid / cfg.tau_R) * np.exp(-cfg.beta * delta), 0.0).astype(np.float32)
    fallback = rgb[mask].mean(axis=0) if mask.any() else np.full(3, 0.5, np.float32)
    best = max(per_ref, key=lambda k: per_ref[k]) if per_ref and max(per_ref.values()) > 0 else -1
    return TargetConditions(
        target=target, index=index, warp_rgb=rgb * mask[..., None],
        warp_depth=np.where(mask, depth, 0.0).astype(np.float32),
        mask=mask, pixel_reliability=np.clip(rel, 0.0, 1.0), coverage=coverage, omega_t=omega_t,
        omega_i=float(np.clip(omega_i, 0.0, 1.0)), residual_px=r_bar, disagreement=d_bar,
        gate=sample_gate(omega_i, index, cfg), fallback_rgb=np.asarray(fallback, np.float32),
        reference_index=int(best), per_reference_coverage=per_ref, diagnostics=diags,
    )


def attach_reference(cond: TargetConditions, panoramas: list[Panorama], prior: PriorResult) -> None:
    """Set the reference view I_r: the best-covering panorama rendered at the target's rotation."""
    r = cond.reference_index
    if r < 0:
        return
    t = cond.target
    world_from_pano = np.asarray(prior.pano_world_from_cam[r], np.float64)
    pano_from_cam = world_from_pano[:3, :3].T @ invert_pose(t.cam_from_world)[:3, :3]
    img = resample_erp_to_pinhole(panoramas[r].image, t.K, pano_from_cam, t.height, t.width)
    cond.reference_rgb = np.clip(img / 255.0, 0.0, 1.0).astype(np.float32)
    world_from_ref = make_pose(world_from_pano[:3, :3] @ pano_from_cam, world_from_pano[:3, 3])
    cond.reference_cam_from_world = invert_pose(world_from_ref)


def fill_from_coincident_reference(cond: TargetConditions, panoramas: list[Panorama], prior: PriorResult,
                                   cfg: CompletionConfig, rel_tol: float = 1e-3) -> int:
    """Fill unwarped pixels from a panorama whose centre coincides with the target's.

    Seen from the same optical centre, a new viewing direction is a pure rotation of the
    panorama: its colours need no depth at all. This is what makes targets useful under pure
    rotation, where the prior has no depth to warp with. The filled pixels keep depth 0
    (unknown) and full reliability; returns how many pixels were filled.
    """
    t = cond.target
    c_t = camera_center(t.cam_from_world)
    centres = [np.asarray(m, np.float64)[:3, 3] for m in prior.pano_world_from_cam]
    spread = max((float(np.linalg.norm(a - b)) for a in centres for b in centres), default=0.0)
    dists = [float(np.linalg.norm(c - c_t)) for c in centres]
    r = int(np.argmin(dists)) if dists else -1
    hole = ~cond.mask
    if r < 0 or dists[r] > 1e-9 + rel_tol * spread or not hole.any():
        return 0
    world_from_pano = np.asarray(prior.pano_world_from_cam[r], np.float64)
    pano_from_cam = world_from_pano[:3, :3].T @ invert_pose(t.cam_from_world)[:3, :3]
    img = resample_erp_to_pinhole(panoramas[r].image, t.K, pano_from_cam, t.height, t.width) / 255.0
    cond.warp_rgb = np.where(hole[..., None], img, cond.warp_rgb).astype(np.float32)
    cond.pixel_reliability = np.where(hole, 1.0, cond.pixel_reliability).astype(np.float32)
    cond.mask = cond.mask | hole
    cond.coverage = float(cond.mask.mean())
    if cond.omega_t == 0.0:  # nothing was warped: no residual or disagreement to penalise
        cond.omega_t = 1.0
    cond.omega_i = float(np.clip(cond.coverage * np.exp(-cond.residual_px / (cfg.tau_R + cfg.eps)), 0.0, 1.0))
    cond.gate = sample_gate(cond.omega_i, cond.index, cfg)
    cond.per_reference_coverage[r] = max(cond.per_reference_coverage.get(r, 0.0), cond.coverage)
    cond.reference_index = r if cond.reference_index < 0 else cond.reference_index
    cond.fallback_rgb = cond.warp_rgb[cond.mask].mean(axis=0).astype(np.float32)
    cond.diagnostics.append(f"target {cond.index}: {int(hole.sum())} pixels filled by rotation from coincident "
                            f"panorama {r} (depth unknown)")
    return int(hole.sum())


__all__ = ["attach_reference", "fill_from_coincident_reference",
    "ReferenceCloud", "GateSample", "TargetConditions", "build_reference_clouds", "warp_reference",
    "see_through_mask", "pool_warps", "consistency_maps", "sample_gate", "build_conditions",
]

"""The motion regime of a scan: how much of its depth the camera motion can observe.

A pixel's depth is *observable* when the rays to its 3D point from its own panorama and from
the best other panorama meet at an angle of at least ``min_triangulation_deg`` (the threshold
the classical prior uses for confident depth). Per panorama we report the observable fraction of
its directions; per pair the baseline, the median ray angle and the observable fraction. The
scan gets one label:

* ``pure_rotation`` — (almost) no direction is observable: depth and translation are unknown,
  the map is a textured shell, views away from the capture centre are not trustworthy;
* ``weak_parallax`` — some directions (near objects) are observable, most (walls, far things)
  are not: the map is complete only thanks to the fallback initialisation, and novel views
  more than a few centimetres from the capture centre show depth errors in the unobserved parts;
* ``well_conditioned`` — most directions are observable: depth is measured, novel views within
  the capture's extent are reliable.

Only pixels the prior triangulated can count as observable: a pixel whose depth the images do not
determine is not observable in practice, whatever its true distance. Its filled depth is a guess,
and placing it at a typical depth overstates the parallax: the near objects that are measured set
that typical depth (jitter sweep, row j6: counting filled depth gives 0.88 of the directions
against 0.47 on ground truth). A prior that says which pixels its images triangulate
(``PriorResult.pano_triangulated_depth``: the classical plane sweep's pixels with a good match,
texture and ray angle) is judged on those, *whether or not they passed its cross-check*: that
check asks two panoramas' depth maps to agree within 5 %, finer than the sweep resolves depth at
the ray angles that decide the label (a pixel spans 1.4 deg at its 128 rows; half a pixel at 2-4
deg of ray angle is 18-35 % of depth), so it drops correct low-parallax pixels, exactly the ones
near ``min_triangulation_deg`` (jitter sweep, 10 cm: 0.25-0.28 of all directions, their depth
0.72-1.09 of ground truth, 10-90 %; BENCHMARKS §8.5). Neither set guards against depth made
wrong by a pose error, which the prior's geometry shows at a larger ray angle than the truth:
there the fraction comes out above ground truth's (§8.5). Other priors are judged on their
confident depth. Ground truth has depth everywhere but the sky, which lies at infinity and is never
observable. World frame and units are the prior's; the angles do not depend on its scale. With
no depth at all, points are assumed 20 camera spreads away.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import pixel_to_dir


class MotionRegime(enum.Enum):
    """How much of a scan's depth its motion can observe."""

    PURE_ROTATION = "pure_rotation"  # nothing observable: a shell
    WEAK_PARALLAX = "weak_parallax"  # near things observable, the rest from the fallback init
    WELL_CONDITIONED = "well_conditioned"  # most depth observable


IMPLICATIONS = {
    MotionRegime.PURE_ROTATION: "pure rotation: depth and translation are not observable; the map is a textured "
                                "shell, faithful from the capture centre only",
    MotionRegime.WEAK_PARALLAX: "weak parallax: only nearby surfaces have measured depth; the rest of the map is "
                                "filled at assumed depth, so views away from the capture centre show errors there",
    MotionRegime.WELL_CONDITIONED: "well conditioned: most depth is measured; novel views within the capture's "
                                   "extent are reliable",
}


@dataclass
class RegimeConfig:
    """Thresholds of the motion-regime label (``regime.*`` keys)."""

    min_triangulation_deg: float = 2.0  # a pixel's depth is observable when its best ray angle reaches this
    rotation_fraction: float = 0.02  # observable fraction (mean over panoramas) below which: pure rotation
    weak_fraction: float = 0.45  # ... below which: weak parallax; at or above: well conditioned (GT of the jitter
    #   sweep: 5 cm of wobble 0.35-0.37, 10 cm 0.75-0.81; the classical prior measures 0.50-0.74 at 10 cm)
    feature_parallax_deg: float = 1.0  # a "pure rotation" whose matched features still show this much median
    #   parallax on some pair (prior diagnostics extra["parallax_deg"]) is weak parallax
    #   (sweep: 2 cm <= 0.56, 5 cm >= 1.26)
    conf_threshold: float = 0.5  # prior confidence at which its depth places a pixel's point (priors without
    #   triangulated depth; the classical prior's triangulated depth counts whatever its confidence)
    grid_height: int = 32  # ERP height of the direction grid the angles are evaluated on

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_triangulation_deg) and 0.0 < self.min_triangulation_deg < 90.0):
            raise ConfigError("regime.min_triangulation_deg", f"must lie in (0, 90), got {self.min_triangulation_deg}")
        for key in ("rotation_fraction", "weak_fraction", "conf_threshold"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ConfigError(f"regime.{key}", f"must lie in [0, 1], got {getattr(self, key)}")
        if not (math.isfinite(self.feature_parallax_deg) and self.feature_parallax_deg > 0.0):
            raise ConfigError("regime.feature_parallax_deg", f"must be > 0, got {self.feature_parallax_deg}")
        if self.rotation_fraction > self.weak_fraction:
            raise ConfigError("regime.rotation_fraction", f"must be <= regime.weak_fraction ({self.weak_fraction})")
        if not isinstance(self.grid_height, int) or self.grid_height < 4:
            raise ConfigError("regime.grid_height", f"must be an integer >= 4, got {self.grid_height!r}")


@dataclass
class RegimeResult:
    """The label and the figures behind it."""

    label: MotionRegime
    observable_fraction: list[float]  # per panorama: fraction of directions with observable depth
    mean_observable: float  # mean of observable_fraction
    pairs: list[dict[str, Any]] = field(default_factory=list)  # i, j, baseline, median_angle_deg, observable
    min_triangulation_deg: float = 2.0  # the threshold used
    note: str | None = None  # why the label differs from the geometric rule, or None

    @property
    def implication(self) -> str:
        """What the regime means for the map, in one sentence."""
        return IMPLICATIONS[self.label]

    def to_dict(self) -> dict[str, Any]:
        """The regime as JSON-ready data (report.json ``regime``)."""
        return {"label": self.label.value, "implication": self.implication, "note": self.note,
                "observable_fraction": self.observable_fraction, "mean_observable": self.mean_observable,
                "min_triangulation_deg": self.min_triangulation_deg, "pairs": self.pairs}

    def summary_line(self) -> str:
        """The regime in one line for the CLI and the node's status."""
        per = ", ".join(f"{f:.0%}" for f in self.observable_fraction)
        note = f" ({self.note})" if self.note else ""
        return (f"motion regime {self.label.value}{note}: depth observable "
                f"(ray angle >= {self.min_triangulation_deg:g} deg) "
                f"on {self.mean_observable:.0%} of directions (per panorama {per}). {self.implication[0].upper()}"
                f"{self.implication[1:]}.")


def _grid_depth(depth: np.ndarray | None, conf: np.ndarray | None, h: int, threshold: float) -> np.ndarray:
    """(h, 2h) ray depth on the grid, 0 where not confidently known."""
    if depth is None:
        return np.zeros((h, 2 * h))
    d = np.asarray(depth, np.float32)
    ok = np.isfinite(d) & (d > 0)
    if conf is not None:
        ok &= np.asarray(conf, np.float32) >= threshold
    d = np.where(ok, d, 0.0).astype(np.float32)
    return cv2.resize(d, (2 * h, h), interpolation=cv2.INTER_NEAREST).astype(np.float64)


def ray_angles(centre_i: np.ndarray, points: np.ndarray, centre_j: np.ndarray) -> np.ndarray:  # -> (N,) deg
    """Angle (deg) at each point (N, 3) between the rays from centre_i (3,) and from centre_j (3,)."""
    a, b = points - centre_i, points - centre_j
    cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def motion_regime(world_from_cams: Sequence[np.ndarray], depths: Sequence[np.ndarray | None] | None,
                  confidences: Sequence[np.ndarray | None] | None, cfg: RegimeConfig) -> RegimeResult:
    """The regime of panoramas at world_from_cam (4, 4) with ERP ray depth (H, W) (0 unknown) and confidence."""
    n = len(world_from_cams)
    if n < 2:
        raise InputError("world_from_cams", f"at least 2 panoramas, got {n}")
    h = cfg.grid_height
    v, u = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(2 * h, dtype=np.float64), indexing="ij")
    cam_dirs = pixel_to_dir(u, v, 2 * h, h).reshape(-1, 3)  # (M, 3) optical frame
    grids = [_grid_depth(None if depths is None else depths[i], None if confidences is None else confidences[i], h,
                         cfg.conf_threshold).reshape(-1) for i in range(n)]
    centres = [np.asarray(p, np.float64)[:3, 3] for p in world_from_cams]
    if depths is None:  # nothing measured: assume a far scene everywhere
        grids = [np.full(cam_dirs.shape[0], _no_depth_radius(centres)) for _ in range(n)]
    angles = np.zeros((n, n, cam_dirs.shape[0]))
    for i, pose in enumerate(world_from_cams):
        pts = centres[i] + grids[i][:, None] * (cam_dirs @ np.asarray(pose, np.float64)[:3, :3].T)
        for j in range(n):
            if j != i:
                angles[i, j] = np.where(grids[i] > 0, ray_angles(centres[i], pts, centres[j]), 0.0)
    thr = cfg.min_triangulation_deg
    per = [float(np.mean(angles[i].max(axis=0) >= thr)) for i in range(n)]
    pairs = [{"i": i, "j": j, "baseline": float(np.linalg.norm(centres[i] - centres[j])),
              "median_angle_deg": float(np.median(np.maximum(angles[i, j], angles[j, i]))),
              "observable": float(np.mean(np.maximum(angles[i, j], angles[j, i]) >= thr))}
             for i in range(n) for j in range(i + 1, n)]
    mean = float(np.mean(per))
    label = (MotionRegime.PURE_ROTATION if mean < cfg.rotation_fraction else
             MotionRegime.WEAK_PARALLAX if mean < cfg.weak_fraction else MotionRegime.WELL_CONDITIONED)
    return RegimeResult(label, per, mean, pairs, thr)


def _no_depth_radius(centres: Sequence[np.ndarray]) -> float:
    """Without any depth: assume points 20 baselines away (an unmeasurable scene is far compared to the motion)."""
    c = np.asarray(centres)
    spread = float(np.max(np.linalg.norm(c - c.mean(0), axis=1))) if len(c) else 0.0
    return max(20.0 * spread, 1e-6)


def pano_depth_from_charts(prior: Any, height: int, conf_threshold: float) -> list[np.ndarray]:
    """Per panorama (height, 2 height) ray depth splatted from its charts' confident depth (0 elsewhere).

    Charts are panorama-major, the same number per panorama (pipeline order).
    """
    from panoimager_ros.geometry.erp import dir_to_pixel
    from panoimager_ros.geometry.pinhole import pixel_rays

    n = len(prior.pano_world_from_cam)
    per = max(1, len(prior.charts) // n)
    out = [np.zeros((height, 2 * height)) for _ in range(n)]
    for k, geo in enumerate(prior.charts):
        i = min(k // per, n - 1)
        ok = (geo.depth > 0) & (geo.confidence >= conf_threshold)
        if not ok.any():
            continue
        rays = pixel_rays(np.asarray(geo.K, np.float64), *geo.depth.shape)[ok]  # (M, 3), z = 1
        world_from_chart = np.linalg.inv(np.asarray(geo.cam_from_world, np.float64))
        pano_from_chart = np.asarray(prior.pano_world_from_cam[i], np.float64)[:3, :3].T @ world_from_chart[:3, :3]
        d = rays @ pano_from_chart.T
        norm = np.linalg.norm(d, axis=1)
        u, v = dir_to_pixel(d / norm[:, None], 2 * height, height)
        cols, rows = np.clip(u.astype(int), 0, 2 * height - 1), np.clip(v.astype(int), 0, height - 1)
        out[i][rows, cols] = geo.depth[ok] * norm
    return out


def prior_regime(prior: Any, cfg: RegimeConfig) -> RegimeResult:
    """The regime of a PriorResult: its panorama poses with its triangulated or confident panorama depth.

    A prior with triangulated depth (classical) is judged on it (module docstring); one without
    panorama depth (the learned backends) on its charts' confident depth.
    """
    if prior.pano_triangulated_depth is not None:
        res = motion_regime(prior.pano_world_from_cam, prior.pano_triangulated_depth, None, cfg)
    elif prior.pano_depth is None:
        depth = pano_depth_from_charts(prior, cfg.grid_height, cfg.conf_threshold)
        res = motion_regime(prior.pano_world_from_cam, depth, None, cfg)
    else:
        res = motion_regime(prior.pano_world_from_cam, prior.pano_depth, prior.pano_confidence, cfg)
    return with_feature_parallax(res, prior.diagnostics.extra.get("parallax_deg"), cfg)


def with_feature_parallax(res: RegimeResult, parallax_deg: Sequence[float] | None, cfg: RegimeConfig
                          ) -> RegimeResult:
    """A pure rotation by the poses is weak parallax when the features show parallax the prior discarded.

    ``parallax_deg``: per pair, the median rotation-compensated parallax of the matched features.
    """
    par = max((float(p) for p in parallax_deg or [] if np.isfinite(p)), default=0.0)
    if res.label is MotionRegime.PURE_ROTATION and par >= cfg.feature_parallax_deg:
        res.label = MotionRegime.WEAK_PARALLAX
        res.note = (f"the poses carry no usable translation, but the matched features show up to {par:.2f} deg "
                    f"of parallax (>= {cfg.feature_parallax_deg:g}): the camera moved, depth was not measured")
    return res


def with_measured_depth(res: RegimeResult, world_from_cams: Sequence[np.ndarray], depths: Sequence[np.ndarray],
                        cfg: RegimeConfig, source: str) -> RegimeResult:
    """``res``, or the regime of ``depths`` (ERP ray depth, 0 unknown) measured later at ``world_from_cams``
    where it finds more observable directions: a label only ever rises from what the prior showed.

    ``source`` names what measured the depth (the result's ``note``).
    """
    later = motion_regime(world_from_cams, depths, None, cfg)
    if later.mean_observable <= res.mean_observable:
        return res
    later.note = (f"{source} measured depth the prior did not: {later.mean_observable:.0%} of directions observable "
                  f"(the prior's: {res.label.value}, {res.mean_observable:.0%})")
    return later


def ground_truth_regime(panoramas: Sequence[Any], cfg: RegimeConfig) -> RegimeResult:
    """The regime of panoramas with ground-truth poses and depth (benchmarks: the label to expect)."""
    return motion_regime([p.world_from_cam_gt for p in panoramas], [p.depth_gt for p in panoramas], None, cfg)

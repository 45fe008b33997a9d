"""Oracle prior: ground-truth poses and depth, to isolate the later stages.

The paper evaluates view completion and 3DGS with ground-truth poses; this backend
does the same. For panorama ``p`` with ``world_from_cam_gt`` W_p (4, 4) and ERP
ray depth ``depth_gt`` (H, W), chart ``c`` gets

* ``cam_from_world = inverse(W_p @ [pano_from_chart | 0])`` (OpenCV optical);
* ``depth`` = the chart's z-depth resampled from the ERP ray depth
  (:func:`panoimager_ros.geometry.charts.erp_ray_depth_to_pinhole_z`, nearest sampling);
* ``confidence`` = 1 where the depth is valid (> 0), else 0.

The world frame is the ground-truth world and the scale is metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart, ChartGeometry, Panorama, PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.geometry.charts import erp_ray_depth_to_pinhole_z
from panoimager_ros.prior.rig import chart_cam_from_world, check_pano_count


@dataclass
class OracleConfig:
    """Options of the ground-truth prior."""

    require_depth: bool = True  # raise when a panorama has no depth_gt; False: poses only, depth 0 / confidence 0


def _gt_pose(pano: Panorama, p: int) -> np.ndarray:
    w = pano.world_from_cam_gt
    if w is None:
        raise InputError(f"panorama {p}", "expected world_from_cam_gt (4, 4) for the oracle prior, got None")
    w = np.asarray(w, dtype=np.float64)
    if w.shape != (4, 4) or not np.all(np.isfinite(w)):
        raise InputError(f"panorama {p}", f"expected a finite (4, 4) world_from_cam_gt, got shape {w.shape}")
    return w


def _gt_depth(pano: Panorama, p: int, require: bool) -> np.ndarray | None:
    d = pano.depth_gt
    if d is None:
        if require:
            raise InputError(f"panorama {p}", "expected depth_gt (H, W) ray depth for the oracle prior, got None")
        return None
    d = np.asarray(d, dtype=np.float32)
    if d.ndim != 2 or d.shape[1] != 2 * d.shape[0]:
        raise InputError(f"panorama {p}", f"expected depth_gt of shape (H, 2H), got {d.shape}")
    return d


class OraclePrior:
    """Ground-truth geometry prior (benchmarks only: needs Panorama.world_from_cam_gt and depth_gt)."""

    name = "oracle"

    def __init__(self, config: OracleConfig | None = None) -> None:
        self.config = config or OracleConfig()

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        """Ground-truth poses and depth of the panoramas (Panorama.world_from_cam_gt / depth_gt)."""
        check_pano_count(panoramas, charts)
        poses = [_gt_pose(pano, p) for p, pano in enumerate(panoramas)]
        erp_depths = [_gt_depth(pano, p, self.config.require_depth) for p, pano in enumerate(panoramas)]
        geoms = [self._chart(c, poses[c.pano_index], erp_depths[c.pano_index]) for c in charts]
        diag = PriorDiagnostics(extra={"backend": self.name})
        known = [d for d in erp_depths if d is not None]
        have_depth = len(known) == len(erp_depths)
        if not have_depth:
            diag.warnings.append("oracle: some panoramas have no depth_gt; their chart depth is 0")
        return PriorResult(
            charts=geoms,
            pano_world_from_cam=[p.copy() for p in poses],
            scale=ScaleKind.METRIC,
            diagnostics=diag,
            pano_depth=[np.where(d > 0, d, 0).astype(np.float32) for d in known] if have_depth else None,
            pano_confidence=[(d > 0).astype(np.float32) for d in known] if have_depth else None,
        )

    @staticmethod
    def _chart(chart: Chart, world_from_pano: np.ndarray, erp_depth: np.ndarray | None) -> ChartGeometry:
        h, w = chart.image.shape[:2]
        if erp_depth is None:
            depth = np.zeros((h, w), np.float32)
        else:
            depth = erp_ray_depth_to_pinhole_z(erp_depth, chart.K, chart.pano_from_chart, h, w).astype(np.float32)
        return ChartGeometry(
            cam_from_world=chart_cam_from_world(world_from_pano, chart.pano_from_chart),
            K=np.asarray(chart.K, dtype=np.float64).copy(),
            depth=depth,
            confidence=(depth > 0).astype(np.float32),
        )


__all__ = ["OracleConfig", "OraclePrior"]

"""Data passed between the pipeline stages (ROS-free).

Conventions, named once here and in each field:

* images are RGB ``uint8`` (H, W, 3) unless a field says float;
* panoramas are ERP images in the convention of :mod:`panoimager_ros.geometry.erp`;
* camera frames are OpenCV optical (x right, y down, z forward);
* ``cam_from_world`` (4, 4) maps world points into the camera, ``world_from_cam`` is its inverse;
* pinhole depth is z-depth; ERP depth is ray depth; 0 means "unknown".
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from panoimager_ros.core.errors import CancelledError


@dataclass
class Panorama:
    """One input frame of the Ω1 domain."""

    image: np.ndarray  # (H, W, 3) uint8 RGB, ERP, W == 2 H
    stamp: float = 0.0  # seconds (message stamp, or the image index for folders)
    index: int = 0  # position in the selected keyframe list
    frame_id: str = "camera_optical"  # optical frame of the panorama camera
    world_from_cam_gt: np.ndarray | None = None  # (4, 4), ground truth when known (benchmarks, oracle)
    depth_gt: np.ndarray | None = None  # (H, W) float32 ray depth, ground truth when known
    depth: np.ndarray | None = None  # (H, W) float32 metric ray depth from a supplied sensor, 0 = unknown
    feature_image: np.ndarray | None = None  # (H', W', 3) uint8 ERP at input resolution for features (None: image)


@dataclass
class Chart:
    """One perspective chart of the Ω2 domain, cut from a panorama."""

    pano_index: int  # which panorama
    chart_index: int  # which of the N_v directions
    image: np.ndarray  # (h, w, 3) uint8 RGB
    K: np.ndarray  # (3, 3) pinhole intrinsics
    pano_from_chart: np.ndarray  # (3, 3) rotation: X_pano_optical = R @ X_chart_optical (same centre)
    valid: np.ndarray | None = None  # (h, w) bool, pixels that came from the panorama


class ScaleKind(enum.Enum):
    """Units of the reconstruction."""

    METRIC = "metric"  # metres, from a user scale or a metric model
    UP_TO_SCALE = "up_to_scale"  # first baseline fixed to 1 (or arbitrary model units)


@dataclass
class ChartGeometry:
    """Prior output for one chart."""

    cam_from_world: np.ndarray  # (4, 4) OpenCV cam_from_world
    K: np.ndarray  # (3, 3)
    depth: np.ndarray  # (h, w) float32 z-depth, 0 = unknown
    confidence: np.ndarray  # (h, w) float32 in [0, 1]


@dataclass
class PriorDiagnostics:
    """What the prior measured and why it may be unreliable."""

    inlier_counts: list[int] = field(default_factory=list)  # per panorama pair used
    residuals: list[float] = field(default_factory=list)  # per pair, robust angular residual (deg)
    degenerate: str | None = None  # why depth / translation is unobservable, or None
    warnings: list[str] = field(default_factory=list)
    model_selection: list[str] = field(default_factory=list)  # per pair: "rotation" | "essential"
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def pure_rotation(self) -> bool:
        """True when the prior declared the scan a pure rotation (translations and depth unmeasured)."""
        return (self.degenerate or "").startswith("pure rotation")


@dataclass
class PriorResult:
    """Geometry prior for a chart set: one scaffold of poses and depths."""

    charts: list[ChartGeometry]  # parallel to the chart list
    pano_world_from_cam: list[np.ndarray]  # per panorama (4, 4), world_from_cam of its optical frame
    scale: ScaleKind
    diagnostics: PriorDiagnostics
    pano_depth: list[np.ndarray] | None = None  # per panorama (H', W') float32 ray depth, 0 = unknown
    pano_confidence: list[np.ndarray] | None = None  # per panorama (H', W') float32 in [0, 1]
    pano_triangulated_depth: list[np.ndarray] | None = None  # per panorama (H', W') float32 ray depth where the
    #   images triangulate the pixel, confident or not (the plane sweep's match, texture and ray-angle tests), 0
    #   elsewhere, never filled; None = not given (the motion regime then counts the confident depth)


@dataclass
class TargetView:
    """A synthesized (completed) virtual view of the Ω3 domain."""

    cam_from_world: np.ndarray  # (4, 4)
    K: np.ndarray  # (3, 3)
    image: np.ndarray  # (h, w, 3) uint8 RGB, completed
    proxy_depth: np.ndarray  # (h, w) float32 z-depth from warped reference depth only, 0 = unknown
    pixel_reliability: np.ndarray  # (h, w) float32 in [0, 1]; inpainted pixels are low
    omega: float  # ω_t in [0, 1], scalar reliability of the whole target
    coverage: float  # fraction of pixels that received a warped reference pixel
    spline_index: int = 0  # index of the spline position this target belongs to


@dataclass
class CompletionResult:
    """The completion stage's target views and the completed panoramas."""

    targets: list[TargetView]
    completed_panoramas: list[np.ndarray] = field(default_factory=list)  # (H, W, 3) uint8 ERP per spline position
    diagnostics: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------- progress / cancel

ProgressCallback = Callable[[str, float, str], None]  # (stage, fraction in [0, 1], message)


class CancelToken:
    """Thread-safe cancellation flag, checked by the pipeline between steps.

    The flag is ``event`` (anything with ``set()`` and ``is_set()``: a ``multiprocessing.Event``
    shares it with another process), a new ``threading.Event`` by default.
    """

    def __init__(self, event: Any | None = None) -> None:
        self._event = event if event is not None else threading.Event()

    def cancel(self) -> None:
        """Request cancellation; the job stops at its next check."""
        self._event.set()

    @property
    def cancelled(self) -> bool:
        """True once cancellation was requested."""
        return self._event.is_set()

    def raise_if_cancelled(self, where: str = "") -> None:
        """Raise CancelledError (naming ``where``) once cancellation was requested."""
        if self._event.is_set():
            raise CancelledError(f"cancelled{' at ' + where if where else ''}")


class PriorBackend(Protocol):
    """A geometry-prior backend (classical, da3, vggt, oracle)."""

    name: str

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        """Per-chart poses and depth for the panoramas and their charts."""


class CompletionBackend(Protocol):
    """Fills a target view from its geometric conditions."""

    name: str

    def complete(self, conditions: Any) -> tuple[np.ndarray, np.ndarray]:
        """Return (rgb (h, w, 3) uint8, pixel_reliability (h, w) float32)."""
        ...

"""The fit's views: :class:`TrainView` (what a caller supplies), its checks and downscaling, and
:class:`PreparedView` (the same as tensors on the training device, with what stays constant
through a fit: the confident depth, the SSIM statistics, the C++ loss terms' target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import losses as L
from panoimager_ros.splat import losses_cpp
from panoimager_ros.splat.config import SplatConfig
from panoimager_ros.splat.losses_cpp import PhotoTarget
from panoimager_ros.splat.rasterize import RasterBackend, resolve_backend


@dataclass
class TrainView:
    """One supervising view (captured chart or synthesized target)."""

    image: Any  # (h, w, 3) float32 RGB in [0, 1], numpy or tensor
    cam_from_world: Any  # (4, 4) OpenCV cam_from_world
    K: Any  # (3, 3) pinhole intrinsics, pixel centres at integer coordinates
    depth: Any = None  # (h, w) float32 z-depth, 0 = unknown (prior depth D, or proxy D~ when synthetic), or None
    depth_conf: Any = None  # (h, w) float32 confidence of `depth` in [0, 1], or None (= all 1)
    weight: float = 1.0  # 1 for a captured view, omega_t for a synthesized one
    synthetic: bool = False  # True for a synthesized (completed) target
    pixel_weight: Any = None  # (h, w) per-pixel photometric weight (e.g. pixel reliability), or None
    world_up: Any = None  # (3,) unit "up" of the panorama the view was cut from (world frame), for the layout prior
    pano_index: int = -1  # the panorama a captured chart was cut from (its pose is refined as one), -1 = none


@dataclass
class PreparedView:
    """A TrainView as tensors on the training device."""

    image: Tensor  # [h, w, 3]
    cam: Tensor  # [4, 4] float32 cam_from_world
    K: Tensor  # [3, 3] float32
    depth: Tensor | None  # [h, w] or None
    conf: Tensor | None  # [h, w] or None
    pixel_weight: Tensor | None  # [h, w] or None
    confident_depth: Tensor | None  # [h, w] depth where conf >= threshold, else 0 (captured only)
    weight: float
    synthetic: bool
    hw: tuple[int, int]
    sources: list[int] = field(default_factory=list)  # L_g source views (indices into the prepared list)
    ssim: L.SsimTarget | None = None  # the image's SSIM statistics (constant), when L_c uses the SSIM
    photo: PhotoTarget | None = None  # the same for the C++ photometric term (CPP backend), else None

    @property
    def fused(self) -> bool:
        """Whether L_c and L_g run as the C++ kernels of losses_cpp (CPP backend); losses.py is their oracle."""
        return self.photo is not None


# ------------------------------------------------------------ view preparation
def _arr(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)


def validate_view(v: TrainView, i: int) -> None:
    """Raise InputError naming the first bad field of view i."""
    img = _arr(v.image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"view {i} image", f"(h, w, 3) float RGB, got shape {img.shape}")
    if not np.isfinite(img).all():
        raise InputError(f"view {i} image", "finite values in [0, 1], got NaN/Inf")
    for name, shape in (("cam_from_world", (4, 4)), ("K", (3, 3))):
        m = _arr(getattr(v, name))
        if m.shape != shape or not np.isfinite(m).all():
            raise InputError(f"view {i} {name}", f"finite {shape} matrix, got shape {m.shape}")
    for name in ("depth", "depth_conf", "pixel_weight"):
        val = getattr(v, name)
        if val is not None and _arr(val).shape != img.shape[:2]:
            raise InputError(f"view {i} {name}", f"shape {img.shape[:2]} like the image, got {_arr(val).shape}")
    if not (math.isfinite(v.weight) and 0.0 <= v.weight):
        raise InputError(f"view {i} weight", f"finite omega >= 0, got {v.weight}")


def downscale_view(v: TrainView, factor: int) -> TrainView:
    """Reduce a view by an integer factor: area-averaged image, strided depth/weights, matching K."""
    if factor == 1:
        return v
    img = _arr(v.image).astype(np.float32)
    h, w = img.shape[0] // factor, img.shape[1] // factor
    k = _arr(v.K).astype(np.float64).copy()
    k[0, 0] /= factor
    k[1, 1] /= factor
    k[0, 2] = (k[0, 2] + 0.5) / factor - 0.5
    k[1, 2] = (k[1, 2] + 0.5) / factor - 0.5

    def pick(m: Any) -> Any:
        return None if m is None else np.ascontiguousarray(_arr(m)[factor // 2::factor, factor // 2::factor][:h, :w])

    small = cv2.resize(img[:h * factor, :w * factor], (w, h), interpolation=cv2.INTER_AREA)
    return replace(v, image=small, K=k, depth=pick(v.depth), depth_conf=pick(v.depth_conf),
                   pixel_weight=pick(v.pixel_weight))


def prepare_view(v: TrainView, cfg: SplatConfig, dev: torch.device) -> PreparedView:
    """The view as tensors on ``dev``, with its constant SSIM statistics (and, on the CPP backend,
    the C++ loss terms' target).
    """
    def req(x: Any) -> Tensor:
        return torch.as_tensor(np.asarray(_arr(x), np.float32), device=dev)

    def t(x: Any) -> Tensor | None:
        return None if x is None else req(x)

    depth, conf = t(v.depth), t(v.depth_conf)
    confident = None
    if depth is not None and not v.synthetic:
        ok = torch.isfinite(depth) & (depth > 0)
        if conf is not None:
            ok &= conf >= cfg.loss.depth_conf_threshold
        confident = torch.where(ok, depth, torch.zeros_like(depth))
    img = req(v.image)
    ssim = L.ssim_target(img) if cfg.loss.lambda_dssim > 0 else None
    fused = resolve_backend(cfg.backend, dev) is RasterBackend.CPP and losses_cpp.available()
    return PreparedView(img, req(v.cam_from_world), req(v.K), depth, conf, t(v.pixel_weight), confident,
                     float(v.weight), bool(v.synthetic), (int(img.shape[0]), int(img.shape[1])), ssim=ssim,
                     photo=losses_cpp.photo_target(img, ssim) if fused else None)

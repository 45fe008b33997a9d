"""VGGT prior (optional): used when the ``vggt`` package is importable and a local checkpoint is set.

VGGT predicts, for ``S`` views in one pass, a pose encoding ``pose_enc`` [B, S, 9]
("absT_quaR_FoV"), z-depth ``depth`` [B, S, H, W, 1] and its confidence ``depth_conf``
[B, S, H, W] (``1 + exp(logit)``). The pose encoding of view ``i`` is

    [t_x, t_y, t_z, q_x, q_y, q_z, q_w, fov_h, fov_w]

with ``(R(q), t)`` the OpenCV **camera-from-world** extrinsic (world = the first view's
camera), ``q`` scalar-last (``quat_xyzw``) and the field of view in radians:
``f_y = (H / 2) / tan(fov_h / 2)``, ``f_x = (W / 2) / tan(fov_w / 2)``. VGGT puts the principal
point at ``(W / 2, H / 2)`` with pixel (0, 0) covering [0, 1]^2; our K has pixel centres at
integers, so the same image centre is ``((W - 1) / 2, (H - 1) / 2)``: the conversion shifts it by -0.5.

Checkpoints (never downloaded): a ``model.pt`` state dict file, or a ``from_pretrained``
directory with ``config.json`` + ``model.safetensors``.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import BackendUnavailableError, ConfigError, InputError
from panoimager_ros.core.types import Chart, Panorama, PriorResult, ScaleKind
from panoimager_ros.geometry.se3 import matrix_to_quat_wxyz, quat_wxyz_to_matrix, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from panoimager_ros.prior.da3 import expp1_to_unit, network_side, resize_maps
from panoimager_ros.prior.rig import assemble_learned_result, check_pano_count

_INSTALL_HINT = "install it from https://github.com/facebookresearch/vggt (pip install --no-deps)"


@dataclass
class VggtConfig:
    """VGGT backend options."""

    checkpoint: str | None = None  # model.pt state-dict file, or a from_pretrained dir; None = unavailable
    input_size: int = 518  # network input side (px), rounded to a multiple of 14; charts are resized to it
    device: str = "cpu"  # torch device, e.g. "cpu", "cuda"
    autocast: bool = True  # bf16/fp16 autocast on CUDA (ignored on CPU)
    max_views: int = 400  # refuse more charts than this in one forward pass (memory guard)

    def __post_init__(self) -> None:
        if int(self.input_size) < 14:
            raise ConfigError("prior.vggt.input_size", f"must be >= 14, got {self.input_size}")
        if int(self.max_views) < 1:
            raise ConfigError("prior.vggt.max_views", f"must be >= 1, got {self.max_views}")


# ------------------------------------------------------------ conversions

def _check_hw(image_hw: tuple[int, int]) -> tuple[float, float]:
    h, w = (float(v) for v in image_hw)
    if h <= 0 or w <= 0:
        raise InputError("image_hw", f"expected positive (H, W), got {image_hw}")
    return h, w


def pose_encoding_to_cam_from_world_and_K(
    enc: np.ndarray,  # [S, 9] absT_quaR_FoV: t (3), quat_xyzw (4), fov_h, fov_w (rad)
    image_hw: tuple[int, int],  # (H, W) of the images the FoV refers to
) -> tuple[np.ndarray, np.ndarray]:
    """VGGT pose encoding -> (cam_from_world [S, 4, 4] OpenCV, K [S, 3, 3] with centred principal point)."""
    e = np.asarray(enc, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 9 or not np.all(np.isfinite(e)):
        raise InputError("pose_enc", f"expected a finite [S, 9] array, got shape {e.shape}")
    if np.any(np.linalg.norm(e[:, 3:7], axis=1) < 1e-12):
        raise InputError("pose_enc", "expected non-zero quaternions in columns 3..6")
    h, w = _check_hw(image_hw)
    s = len(e)
    cam_from_world = np.tile(np.eye(4), (s, 1, 1))
    K = np.tile(np.eye(3), (s, 1, 1))
    for i in range(s):
        cam_from_world[i, :3, :3] = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(e[i, 3:7]))
        cam_from_world[i, :3, 3] = e[i, :3]
    tan_h = np.maximum(np.tan(e[:, 7] / 2.0), 1e-6)
    tan_w = np.maximum(np.tan(e[:, 8] / 2.0), 1e-6)
    K[:, 0, 0] = (w / 2.0) / tan_w
    K[:, 1, 1] = (h / 2.0) / tan_h
    K[:, 0, 2] = w / 2.0 - 0.5
    K[:, 1, 2] = h / 2.0 - 0.5
    return cam_from_world, K


def cam_from_world_and_K_to_pose_encoding(
    cam_from_world: np.ndarray,  # [S, 4, 4] (or [S, 3, 4]) OpenCV cam_from_world
    K: np.ndarray,  # [S, 3, 3]; only the focal lengths are encoded
    image_hw: tuple[int, int],  # (H, W) of the images K refers to
) -> np.ndarray:
    """Inverse of :func:`pose_encoding_to_cam_from_world_and_K`: [S, 9], quat_xyzw with w >= 0."""
    p = np.asarray(cam_from_world, dtype=np.float64)
    k = np.asarray(K, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] not in ((3, 4), (4, 4)) or k.shape != (len(p), 3, 3):
        raise InputError("cam_from_world/K", f"expected [S, 4, 4] and [S, 3, 3], got {p.shape} and {k.shape}")
    h, w = _check_hw(image_hw)
    enc = np.zeros((len(p), 9))
    for i in range(len(p)):
        enc[i, :3] = p[i, :3, 3]
        enc[i, 3:7] = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(p[i, :3, :3]))
    enc[:, 7] = 2.0 * np.arctan((h / 2.0) / k[:, 1, 1])
    enc[:, 8] = 2.0 * np.arctan((w / 2.0) / k[:, 0, 0])
    return enc


# ------------------------------------------------------------------ loading

def vggt_installed() -> bool:
    """Whether the optional ``vggt`` package is importable (nothing is imported)."""
    return importlib.util.find_spec("vggt") is not None


def vggt_unavailable_reason(config: VggtConfig) -> str | None:
    """Why the VGGT backend cannot run here, or None when it can (package importable, checkpoint present)."""
    if not vggt_installed():
        return f"package vggt is not installed; {_INSTALL_HINT}"
    if config.checkpoint is None:
        return "no checkpoint configured (prior.vggt.checkpoint); weights are never downloaded"
    path = Path(config.checkpoint)
    if path.is_dir():
        for name in ("config.json", "model.safetensors"):
            if not (path / name).is_file():
                return f"checkpoint directory {path} has no {name} (expected a from_pretrained directory)"
        return None
    if not path.is_file():
        return f"checkpoint {path} does not exist (expected a model.pt file or a from_pretrained directory)"
    return None


def load_vggt_model(config: VggtConfig) -> Any:
    """The VGGT module with the configured local weights, eval mode, on ``config.device``."""
    reason = vggt_unavailable_reason(config)
    if reason is not None:
        raise BackendUnavailableError("vggt", reason)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch
    from vggt.models.vggt import VGGT

    path = Path(str(config.checkpoint))
    if path.is_dir():
        model = VGGT.from_pretrained(str(path), local_files_only=True)
    else:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
        model = VGGT()
        missing, unexpected = model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise BackendUnavailableError(
                "vggt", f"{path} does not match VGGT: {len(missing)} missing, "
                        f"{len(unexpected)} unexpected keys (e.g. {(missing + unexpected)[:2]})")
    return model.eval().to(config.device)


# ---------------------------------------------------------------- backend

class VggtPrior:
    """Geometry prior from VGGT (camera + depth heads over all charts), snapped to the chart rigs."""

    name = "vggt"

    def __init__(self, config: VggtConfig | None = None, model: Any = None) -> None:
        """``model``: an already-built VGGT-like module (tests); otherwise loaded lazily from the checkpoint."""
        self.config = config or VggtConfig()
        self._model = model

    def _module(self) -> Any:
        if self._model is None:
            self._model = load_vggt_model(self.config)
        return self._model

    def predict(self, charts: list[Chart]) -> dict[str, np.ndarray]:
        """Raw outputs at chart resolution: depth, conf (S, h, w); cam_from_world (S, 4, 4); K_pred at net res."""
        import torch
        import torch.nn.functional as F

        if not charts:
            raise InputError("charts", "expected at least one chart")
        if len(charts) > self.config.max_views:
            raise ConfigError("prior.vggt.max_views", f"{len(charts)} charts exceed the limit {self.config.max_views}; "
                                                      "use fewer panoramas or raise the limit")
        model = self._module()
        side = network_side(self.config.input_size)
        device = next(model.parameters()).device
        x = torch.from_numpy(np.stack([c.image for c in charts])).to(device).permute(0, 3, 1, 2).float() / 255.0
        if x.shape[-2:] != (side, side):
            x = F.interpolate(x, size=(side, side), mode="bilinear", align_corners=False, antialias=True)
        use_amp = self.config.autocast and device.type == "cuda"
        dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16
        with torch.inference_mode(), torch.autocast(device_type=device.type, dtype=dtype, enabled=use_amp):
            out = model(x[None])  # images [1, S, 3, side, side] in [0, 1]
        h, w = charts[0].image.shape[:2]
        cam_from_world, k_pred = pose_encoding_to_cam_from_world_and_K(
            out["pose_enc"][0].float().cpu().numpy(), (side, side))
        depth = out["depth"][0]
        depth = depth[..., 0] if depth.ndim == 4 else depth
        return {
            "depth": resize_maps(depth, h, w),
            "conf": resize_maps(out["depth_conf"][0], h, w),
            "cam_from_world": cam_from_world,
            "K_pred": k_pred,
        }

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        """Poses and depth of the panoramas from one VGGT forward pass, snapped to the rig."""
        check_pano_count(panoramas, charts)
        pred = self.predict(charts)
        depth = np.where(np.isfinite(pred["depth"]) & (pred["depth"] > 0), pred["depth"], 0.0)
        result = assemble_learned_result(charts, list(pred["cam_from_world"]), list(depth),
                                         list(expp1_to_unit(pred["conf"])), ScaleKind.UP_TO_SCALE, self.name)
        side = float(network_side(self.config.input_size))
        known = np.array([c.K[0, 0] * side / c.image.shape[1] for c in charts])
        result.diagnostics.extra["focal_ratio_pred_over_known"] = (pred["K_pred"][:, 0, 0] / known).tolist()
        return result

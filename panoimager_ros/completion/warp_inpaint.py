"""Embedded completion backend: the pooled warp, holes filled by inpainting.

Hole fillers (:class:`~panoimager_ros.completion.config.InpaintMethod`):

* ``TELEA`` / ``NS``: OpenCV ``cv2.inpaint`` on the 8-bit warp;
* ``PUSH_PULL``: a mask-weighted image pyramid (each coarser level is the
  weighted 2x2 mean; coming back up, a pixel keeps its own value in proportion
  to its confidence and takes the coarser value for the rest);
* ``DEPTH_GUIDED``: a hole is mostly a disocclusion, so it is filled
  from its far (background) side: along the 4 axis directions each hole pixel
  finds the nearest warped pixel; of those candidates only the ones whose depth
  is within ``BACKGROUND_TOL`` of the farthest are kept and averaged with
  inverse-distance weights. Pixels with no candidate fall back to push-pull.

Measured (``python -m panoimager_ros.eval.bench_completion --scene orbit``, oracle
prior, 16 x 256 px targets): hole-pixel PSNR NS 24.7 > Telea 24.2 > push-pull 23.7 >
depth-guided 22.6 dB; the holes there are mostly splatting gaps and dropped depth-edge
bands rather than wide disocclusions, so NS is the default.

Filled pixels get pixel reliability ``filled_reliability * exp(-dist / filled_decay_px)``
with ``dist`` the distance (px) to the nearest warped pixel. The backend ignores
the dropout gates (it has no learned fallback; gating is for the diffusion model).
"""

from __future__ import annotations

import cv2
import numpy as np

from panoimager_ros.completion.conditions import TargetConditions
from panoimager_ros.completion.config import CompletionConfig, InpaintMethod
from panoimager_ros.core.errors import InputError

BACKGROUND_TOL = 0.1  # candidates within this relative depth of the farthest one count as background


def _down(values: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted 2x2 reduction (odd sizes padded by edge replication): values, weight sum, count."""
    h, w = weights.shape
    ph, pw = h % 2, w % 2
    if ph or pw:
        values = np.pad(values, ((0, ph), (0, pw), (0, 0)), mode="edge")
        weights = np.pad(weights, ((0, ph), (0, pw)), mode="constant")
    hh, ww = values.shape[0] // 2, values.shape[1] // 2
    wv = (values * weights[..., None]).reshape(hh, 2, ww, 2, -1).sum(axis=(1, 3))
    ws = weights.reshape(hh, 2, ww, 2).sum(axis=(1, 3))
    return wv / np.maximum(ws, 1e-20)[..., None], ws, ws > 0


def push_pull(values: np.ndarray, confidence: np.ndarray, avg_weight: np.ndarray | None = None) -> np.ndarray:
    """Fill pixels of ``values`` (h, w, C) where ``confidence`` (h, w) in [0, 1] is low.

    ``avg_weight`` (h, w) (default: the confidence) weights the coarse averages only;
    known pixels (confidence 1) keep their values exactly.
    """
    v = np.asarray(values, dtype=np.float64)
    c = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    if v.ndim != 3 or c.shape != v.shape[:2]:
        raise InputError("push_pull", f"expected values (h, w, C) and confidence (h, w), got {v.shape}, {c.shape}")
    a = c if avg_weight is None else np.asarray(avg_weight, dtype=np.float64) * (c > 0)
    levels = []
    while True:
        levels.append((v, c))
        if max(v.shape[:2]) <= 1 or c.min() >= 1.0:
            break
        v_next, a_next, _ = _down(v, a)  # background-biased (or plain) weighted mean
        _, c_sum, _ = _down(v, c)
        v, c, a = v_next, np.minimum(c_sum, 1.0), a_next
    out = levels[-1][0]
    for lv, lc in reversed(levels[:-1]):
        up = np.repeat(np.repeat(out, 2, axis=0), 2, axis=1)[: lv.shape[0], : lv.shape[1]]
        out = lc[..., None] * lv + (1.0 - lc[..., None]) * up
    return out


def _scan(mask: np.ndarray, reverse: bool) -> np.ndarray:
    """(h, w) column index of the nearest mask pixel to the left (or right), -1 / w if none."""
    w = mask.shape[1]
    cols = np.broadcast_to(np.arange(w), mask.shape)
    if not reverse:
        return np.maximum.accumulate(np.where(mask, cols, -1), axis=1)
    return np.minimum.accumulate(np.where(mask, cols, w)[:, ::-1], axis=1)[:, ::-1]


def _candidates(rgb: np.ndarray, mask: np.ndarray, depth: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """Per direction (left, right, up, down): (colour (h, w, 3), depth, distance, valid)."""
    out = []
    for transpose in (False, True):
        m = mask.T if transpose else mask
        c = rgb.transpose(1, 0, 2) if transpose else rgb
        d = depth.T if transpose else depth
        rows = np.arange(m.shape[0])[:, None]
        cols = np.arange(m.shape[1])[None, :]
        for reverse in (False, True):
            idx = _scan(m, reverse)
            ok = (idx >= 0) & (idx < m.shape[1])
            j = np.clip(idx, 0, m.shape[1] - 1)
            cand = (c[rows, j], d[rows, j], np.abs(cols - j).astype(np.float64), ok)
            out.append(tuple(a.transpose(1, 0, 2) if (transpose and a.ndim == 3) else (a.T if transpose else a)
                             for a in cand))
    return out


def _depth_guided(rgb: np.ndarray, mask: np.ndarray, depth: np.ndarray) -> np.ndarray:
    cands = _candidates(rgb, mask, depth)
    d_far = np.max([np.where(ok, d, 0.0) for _, d, _, ok in cands], axis=0)
    num = np.zeros(rgb.shape)
    den = np.zeros(mask.shape)
    for col, d, dist, ok in cands:
        wgt = ok * (d >= d_far * (1.0 - BACKGROUND_TOL)) / np.maximum(dist, 1.0)
        num += wgt[..., None] * col
        den += wgt
    fallback = push_pull(rgb, mask.astype(np.float64))
    return np.where((den > 0)[..., None], num / np.maximum(den, 1e-12)[..., None], fallback)


def fill_holes(
    rgb: np.ndarray,  # (h, w, 3) float32 in [0, 1]
    mask: np.ndarray,  # (h, w) bool, known pixels
    depth: np.ndarray,  # (h, w) z-depth, 0 = unknown
    method: InpaintMethod,
    radius: float = 3.0,
) -> np.ndarray:
    """(h, w, 3) float32 in [0, 1] with every ``~mask`` pixel filled; known pixels unchanged."""
    if rgb.shape[:2] != mask.shape or depth.shape != mask.shape:
        raise InputError("fill_holes", f"expected matching (h, w), got {rgb.shape}, {mask.shape}, {depth.shape}")
    if mask.all():
        return rgb.astype(np.float32)
    if not mask.any():
        return np.full(rgb.shape, 0.5, np.float32)
    if method in (InpaintMethod.TELEA, InpaintMethod.NS):
        flag = cv2.INPAINT_TELEA if method is InpaintMethod.TELEA else cv2.INPAINT_NS
        img8 = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
        out = cv2.inpaint(img8, (~mask).astype(np.uint8), float(radius), flag).astype(np.float32) / 255.0
    elif method is InpaintMethod.PUSH_PULL:
        out = push_pull(rgb, mask.astype(np.float64)).astype(np.float32)
    elif method is InpaintMethod.DEPTH_GUIDED:
        out = _depth_guided(rgb.astype(np.float64), mask, np.where(mask, depth, 0.0)).astype(np.float32)
    else:
        raise InputError("method", f"expected an InpaintMethod, got {method!r}")
    return np.where(mask[..., None], rgb, out).astype(np.float32)


def filled_reliability(mask: np.ndarray, base: float, decay_px: float) -> np.ndarray:
    """(h, w) float32: ``base * exp(-dist / decay)`` on holes, 0 on known pixels."""
    if mask.all():
        return np.zeros(mask.shape, np.float32)
    if not mask.any():
        return np.zeros(mask.shape, np.float32)
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    return np.where(mask, 0.0, base * np.exp(-dist / decay_px)).astype(np.float32)


class WarpInpaintBackend:
    """Default embedded backend: pooled warp + hole filling (see the module docstring)."""

    name = "warp_inpaint"

    def __init__(self, cfg: CompletionConfig | None = None) -> None:
        self.cfg = cfg or CompletionConfig()

    def complete(self, conditions: TargetConditions) -> tuple[np.ndarray, np.ndarray]:
        """Return (rgb (h, w, 3) uint8, pixel_reliability (h, w) float32)."""
        c = conditions
        rgb = fill_holes(c.warp_rgb, c.mask, c.warp_depth, self.cfg.inpaint, self.cfg.inpaint_radius)
        rel = np.where(c.mask, c.pixel_reliability,
                       filled_reliability(c.mask, self.cfg.filled_reliability, self.cfg.filled_decay_px))
        img = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
        return img, rel.astype(np.float32)


class PassThroughBackend:
    """``CompletionKind.NONE``: the pooled warp itself; holes black with reliability 0."""

    name = "none"

    def complete(self, conditions: TargetConditions) -> tuple[np.ndarray, np.ndarray]:
        """Pass the pooled warp through: (uint8 RGB, reliability that is 0 in the holes)."""
        img = np.clip(np.rint(conditions.warp_rgb * 255.0), 0, 255).astype(np.uint8)
        return img, np.where(conditions.mask, conditions.pixel_reliability, 0.0).astype(np.float32)

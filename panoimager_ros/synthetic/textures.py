"""Deterministic procedural surface textures for the ground-truth scenes.

A texture is a function of a *surface id* (an integer naming a face), the 2-D
surface coordinates of the hit point in metres and the pixel footprint on the
surface (metres). It is a base colour plus a few zero-mean layers of hashed
rectangles at decreasing cell sizes. Each layer fades out (towards its mean, so
the average colour is unchanged) as its cells shrink below a few pixels: the
texture is band-limited for the resolution it is rendered at and does not
alias, while still offering corners and edges to feature matchers and stereo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RectLayer:
    """One layer of hashed rectangles, one (or none) per square cell."""

    cell: float  # cell size, metres
    amplitude: float  # colour delta range: each channel moves by U(-a/2, a/2)
    grey: bool = False  # same delta on the three channels (brightness only)
    fill: float = 0.8  # probability that a cell holds a rectangle


DEFAULT_LAYERS: tuple[RectLayer, ...] = (
    RectLayer(cell=0.8, amplitude=0.55),
    RectLayer(cell=0.27, amplitude=0.45),
    RectLayer(cell=0.09, amplitude=0.35, grey=True),
    RectLayer(cell=0.03, amplitude=0.25, grey=True, fill=0.6),
)

def hash_u32(*keys: np.ndarray | int) -> np.ndarray:
    """Integer hash of broadcastable integer arrays (any sign) -> uint32 array."""
    h = np.asarray(np.uint32(0x9E3779B9))
    for k in keys:
        k32 = np.asarray(k).astype(np.int64).astype(np.uint32)  # two's complement wrap of negatives
        h = _mix32(h ^ k32)
    return np.asarray(h, dtype=np.uint32)


def _mix32(x: np.ndarray) -> np.ndarray:
    """A 32-bit avalanche mix (lowbias32 constants); uint32 products wrap modulo 2**32."""
    x = np.asarray(x, dtype=np.uint32)
    with np.errstate(over="ignore"):
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x7FEB352D)
        x = x ^ (x >> np.uint32(15))
        x = x * np.uint32(0x846CA68B)
        return x ^ (x >> np.uint32(16))


def hash_unit(h: np.ndarray, k: int) -> np.ndarray:
    """k-th uniform float32 in [0, 1) derived from a uint32 hash array."""
    x = _mix32(np.asarray(h, dtype=np.uint32) ^ np.uint32((k * 0x68E31DA4 + 0x1B56C4E9) & 0xFFFFFFFF))
    return (x >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)


def base_colour(surface_id: np.ndarray, seed: int) -> np.ndarray:
    """Per-surface base colour (N, 3) float32 in [0, 1]: mid value, moderate saturation."""
    h = hash_u32(surface_id, seed, 7)
    hue = hash_unit(h, 0) * 6.0
    sat = 0.25 + 0.35 * hash_unit(h, 1)
    val = 0.45 + 0.25 * hash_unit(h, 2)
    return _hsv_to_rgb(hue, sat, val)


def _hsv_to_rgb(hue6: np.ndarray, sat: np.ndarray, val: np.ndarray) -> np.ndarray:
    """Hue in [0, 6), saturation, value (N,) -> RGB (N, 3)."""
    k = np.stack([(5.0 + hue6) % 6.0, (3.0 + hue6) % 6.0, (1.0 + hue6) % 6.0], axis=-1)
    f = np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return (val[:, None] * (1.0 - sat[:, None] * f)).astype(np.float32)


def layer_weight(cell: float, footprint: np.ndarray) -> np.ndarray:
    """Fade factor (N,): 1 when a cell spans >= 4 footprints, 0 at <= 2, linear between."""
    return np.clip((cell / np.maximum(footprint, 1e-9) - 2.0) / 2.0, 0.0, 1.0).astype(np.float32)


def _rect_delta(layer: RectLayer, li: int, surface_id: np.ndarray, uv: np.ndarray, seed: int) -> np.ndarray:
    """Colour delta (N, 3) of one rectangle layer at surface points uv (N, 2) metres."""
    off = hash_unit(hash_u32(li, seed, 11), 0) * layer.cell
    q = (uv + off) / layer.cell
    cell = np.floor(q)
    frac = (q - cell).astype(np.float32)
    h = hash_u32(surface_id, cell[:, 0].astype(np.int64), cell[:, 1].astype(np.int64), li, seed)
    x0 = 0.05 + 0.35 * hash_unit(h, 0)
    x1 = 0.60 + 0.35 * hash_unit(h, 1)
    y0 = 0.05 + 0.35 * hash_unit(h, 2)
    y1 = 0.60 + 0.35 * hash_unit(h, 3)
    inside = (frac[:, 0] > x0) & (frac[:, 0] < x1) & (frac[:, 1] > y0) & (frac[:, 1] < y1)
    inside &= hash_unit(h, 4) < layer.fill
    if layer.grey:
        d = np.repeat((hash_unit(h, 5) - 0.5)[:, None], 3, axis=1)
    else:
        d = np.stack([hash_unit(h, 5), hash_unit(h, 6), hash_unit(h, 7)], axis=-1) - 0.5
    return d * (layer.amplitude * inside)[:, None]


def layers_delta(
    surface_id: np.ndarray,  # (N,) int, which surface each point lies on
    uv: np.ndarray,  # (N, 2) float, surface coordinates in metres
    footprint: np.ndarray,  # (N,) float, pixel footprint on the surface in metres
    seed: int = 0,
    layers: tuple[RectLayer, ...] = DEFAULT_LAYERS,
) -> np.ndarray:
    """Sum (N, 3) float32 of the zero-mean rectangle layers, each faded by the footprint."""
    sid = np.asarray(surface_id, dtype=np.int64)
    out = np.zeros((len(sid), 3), dtype=np.float32)
    for li, layer in enumerate(layers):
        w = layer_weight(layer.cell, footprint)
        live = w > 0
        if not np.any(live):
            continue
        if np.all(live):
            out += _rect_delta(layer, li, sid, uv, seed) * w[:, None]
            continue
        idx = np.nonzero(live)[0]
        out[idx] += _rect_delta(layer, li, sid[idx], uv[idx], seed) * w[idx, None]
    return out


def surface_texture(
    surface_id: np.ndarray,  # (N,) int, which surface each point lies on
    uv: np.ndarray,  # (N, 2) float, surface coordinates in metres
    footprint: np.ndarray,  # (N,) float, pixel footprint on the surface in metres
    seed: int = 0,
    layers: tuple[RectLayer, ...] = DEFAULT_LAYERS,
) -> np.ndarray:
    """Procedural RGB (N, 3) float32 in [0, 1]: hashed base colour plus band-limited layers."""
    sid = np.asarray(surface_id, dtype=np.int64)
    table = base_colour(np.arange(int(sid.max(initial=0)) + 1), seed)  # one colour per surface id
    rgb = table[np.maximum(sid, 0)] + layers_delta(sid, uv, footprint, seed, layers)
    return np.clip(rgb, 0.0, 1.0)

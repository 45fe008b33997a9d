"""The captures' exposure and white balance, made to agree before a novel view blends them.

Real photos of one room differ by a camera's auto exposure and white balance: ZInD's differ by up
to a quarter in a channel. Blended as they are, a view stitches those levels into patches wherever the
photo that lends the most weight changes. :func:`source_gains` finds one gain per capture and
colour channel from the pixels of the view that several captures see: each capture's colour is
scaled towards the weighted mean of all of them (the median ratio, twice). The gains are then
expressed relative to the captures nearest to the view (weights ``1 / (distance + floor) ** 4``),
so a view next to a capture keeps that capture's levels, and a captured view is drawn unchanged.
"""

from __future__ import annotations

import numpy as np

from panoimager_ros.core.errors import InputError

SHARED = 0.2  # a pixel takes part for a capture when the others hold at least this share of its weight
DARK, BRIGHT = 0.03, 0.97  # colours outside (DARK, BRIGHT) in any channel are clipped or noise: left out
SAMPLE_PIXELS = 2 ** 15  # the view's pixels are thinned by a stride in rows and columns to about this many
MIN_PIXELS = 500  # a capture with fewer shared (thinned) pixels keeps its gain
ROUNDS = 6  # at most this many median-ratio rounds
SETTLED = 1e-3  # they stop once no gain moves by more than this (relative)
NEAREST_POWER = 4.0  # the reference leans on the captures nearest to the view by 1 / (distance + floor) ** this
MAX_GAIN = 2.0  # gains are clipped to [1 / this, this]


def source_gains(weights: np.ndarray, colours: np.ndarray, distances: np.ndarray,
                 distance_floor: float) -> np.ndarray:
    """(n, 3) per-channel gains that bring the n captures' colours to agree.

    ``weights`` (n, h, w): each capture's blend weight at the view's pixels (0: it does not see
    there); ``colours`` (n, h, w, 3) float [0, 1]: what it lends there; ``distances`` (n,): each
    capture's distance from the view's centre, in map units, and ``distance_floor`` added to it.
    The gains' reference is the nearest judged captures' levels (see the module text); a capture that
    shares fewer than MIN_PIXELS clean pixels with the others keeps its own (gain 1).
    """
    w = np.asarray(weights, np.float64)
    c = np.asarray(colours)
    n = w.shape[0] if w.ndim == 3 else 0
    if w.ndim != 3 or c.shape != (*w.shape, 3) or np.shape(distances) != (n,):
        raise InputError("blend gains", f"expected weights (n, h, w), colours (n, h, w, 3), distances (n,); got "
                         f"{w.shape}, {c.shape}, {np.shape(distances)}")
    stride = max(1, int(np.sqrt(w[0].size / SAMPLE_PIXELS))) if n else 1
    w, c = w[:, ::stride, ::stride], c[:, ::stride, ::stride]  # 12 numbers need no more
    gains = np.ones((n, 3))
    valid = np.where((c.min(-1) > DARK) & (c.max(-1) < BRIGHT), w, 0.0)  # (n, h, w): clipped colours weigh 0
    total = valid.sum(0)  # (h, w)
    clean = [(valid[i] > 0) & (total - valid[i] >= SHARED * total) for i in range(n)]
    judged = np.array([np.count_nonzero(m) >= MIN_PIXELS for m in clean])
    for _ in range(ROUNDS):
        mean = np.einsum("nhw,nhwc->hwc", valid, c * gains[:, None, None].astype(c.dtype)) / np.maximum(
            total, 1e-12)[..., None]  # (h, w, 3)
        step = np.ones((n, 3))
        for i in np.flatnonzero(judged):
            step[i] = np.median(mean[clean[i]] / np.maximum(c[i][clean[i]] * gains[i], 1e-3), axis=0)
        gains = np.clip(gains * step, 1.0 / MAX_GAIN, MAX_GAIN)
        if np.max(np.abs(step - 1.0)) < SETTLED:
            break
    gains = gains / nearest_reference(gains, judged, distances, distance_floor)
    return np.where(judged[:, None], gains, 1.0)  # a capture too little shared keeps its own levels


def nearest_reference(gains: np.ndarray, use: np.ndarray, distances: np.ndarray, distance_floor: float) -> np.ndarray:
    """(3,) the geometric mean of the ``gains`` (n, 3) of the captures that ``seen`` (n,) marks, weighted by
    ``1 / (distance + distance_floor) ** NEAREST_POWER``; ones when none is marked.
    """
    if not np.any(use):
        return np.ones(3)
    lean = np.where(use, (1.0 / (np.asarray(distances, np.float64) + distance_floor)) ** NEAREST_POWER, 0.0)
    lean = lean / lean.sum()
    return np.asarray(np.exp(lean @ np.log(gains)))

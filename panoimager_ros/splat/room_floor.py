"""The photo blend's room floor put where the captured photos agree on it (a per-pixel floor sweep).

:func:`~panoimager_ros.splat.photo_blend.room_of_model` places the room's floor at a quantile of
the map's opaque points seen steeply below the captures. Where the map's floor is biased, so is
every floor pixel the blend draws from it: on ZInD's carpet the room's floor came out up to 15 % too
deep, because the plane sweep's confident floor pixels are a deep-biased few.

:func:`swept_floor` searches the floor's distance over ``1 ± output.photo_blend.floor_sweep`` times
the map's. Each capture's directions between ``MIN_BELOW_DEG`` below its horizon and
``floor_nadir_deg`` from its nadir (a tripod or a robot body moves with the camera, so it is left
out, as are the directions ``prior.mask`` ignores) meet the candidate plane, and every other
capture that sees the point in the same band lends its colour there (bilinear, at
``floor_sweep_height`` rows). A candidate's cost is the mean over the ordered capture pairs of
their mean squared colour difference, each pair weighted alike. The cheapest candidate wins when
it lies inside the range and costs ``MIN_CONTRAST`` less than the median candidate, after a
parabola through it and its neighbours. Otherwise (no texture, no parallax: the cost is flat or
falls towards an end), the map's floor stays. Unlike the pose pass's ZNCC sweep
(``prior/layout_planes.py``), single pixels are compared, so a fine carpet texture seen from
metres apart still votes. ROS-free; numpy, cv2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions, sample_erp

MIN_BELOW_DEG = 30.0  # floor directions start this far below a capture's horizon (walls sit above)
CANDIDATES = 25  # floor distances tried over the range
MIN_PAIR_PIXELS = 200  # a capture pair votes with at least this many shared floor pixels
MIN_CONTRAST = 0.05  # the cheapest candidate must cost at least this fraction less than the median one


@dataclass
class FloorSweep:
    """The swept floor: its distance below the captures' mean centre (None: keep the map's) and why not."""

    distance: float | None  # world units along -up from the mean centre, or None
    distances: np.ndarray  # (CANDIDATES,) the candidates tried
    costs: np.ndarray  # (CANDIDATES,) their costs (inf: no pair voted)
    why: str | None = None  # why the map's floor stays, or None


def _small(image: np.ndarray, height: int) -> np.ndarray:
    img = np.asarray(image)
    img = img.astype(np.float32) / np.float32(255.0) if img.dtype == np.uint8 else img.astype(np.float32)
    return cv2.resize(img, (2 * height, height), interpolation=cv2.INTER_AREA) if img.shape[0] != height else img


def _band(elevation_deg: np.ndarray, nadir_deg: float) -> np.ndarray:
    return (elevation_deg < -MIN_BELOW_DEG) & (elevation_deg > nadir_deg - 90.0)


def floor_cost(images: Sequence[np.ndarray], poses: Sequence[np.ndarray], up: np.ndarray, offset: float,
               nadir_deg: float, ignore: np.ndarray | None = None) -> float:
    """Mean over ordered capture pairs of the mean squared colour difference on the floor ``up . X = offset``.

    ``images``: (h, 2h, 3) float ERP photos of equal size; ``poses``: their world_from_cam (4, 4);
    ``ignore``: (h, 2h) bool, True = the directions of every capture that lend nothing (``prior.mask``);
    inf when no pair shares ``MIN_PAIR_PIXELS`` floor pixels.
    """
    h = images[0].shape[0]
    dirs = erp_directions(h, 2 * h).astype(np.float64).reshape(-1, 3)
    keep = np.ones((h, 2 * h), bool) if ignore is None else ~np.asarray(ignore, bool)
    costs = []
    for j, pj in enumerate(poses):
        dw = dirs @ pj[:3, :3].T  # world directions of capture j's pixels
        sel = _band(np.degrees(np.arcsin(np.clip(dw @ up, -1.0, 1.0))), nadir_deg) & keep.reshape(-1)
        centre = pj[:3, 3]
        t = (offset - float(centre @ up)) / np.minimum(dw[sel] @ up, -1e-9)
        points = centre + t[:, None] * dw[sel]
        own = images[j].reshape(-1, 3)[sel]
        for i, pi in enumerate(poses):
            if i == j:
                continue
            local = (points - pi[:3, 3]) @ pi[:3, :3]  # R^T (X - C)
            v = local / np.maximum(np.linalg.norm(local, axis=1, keepdims=True), 1e-12)
            u, vv = dir_to_pixel(v, 2 * h, h)
            seen = keep[np.clip(np.floor(vv + 0.5).astype(np.int64), 0, h - 1),
                        np.mod(np.floor(u + 0.5).astype(np.int64), 2 * h)]
            ok = _band(np.degrees(np.arcsin(np.clip((v @ pi[:3, :3].T) @ up, -1.0, 1.0))), nadir_deg) & seen
            if int(ok.sum()) < MIN_PAIR_PIXELS:
                continue
            colour = sample_erp(np.asarray(images[i], np.float64), u[ok], vv[ok])
            costs.append(float(np.mean(np.sum((colour - own[ok]) ** 2, axis=-1))))
    return float(np.mean(costs)) if costs else float("inf")


def swept_floor(images: Sequence[np.ndarray], poses: Sequence[np.ndarray], up: np.ndarray, centre: np.ndarray,
                distance: float, sweep: float, nadir_deg: float, height: int,
                ignore: np.ndarray | None = None) -> FloorSweep:
    """The floor distance (below ``centre`` along ``-up``) the photos agree on best, searched over
    ``distance x [1 - sweep, 1 + sweep]``; see the module doc. ``images``: uint8 or float [0, 1] ERP photos;
    ``ignore``: an (h, 2h) bool ERP of any size, True = directions no capture lends (``prior.mask``).
    """
    if len(images) != len(poses) or len(images) < 2:
        raise InputError("floor sweep", f"two or more photos with one pose each, got {len(images)} and {len(poses)}")
    if not (np.isfinite(distance) and distance > 0 and 0.0 < sweep < 1.0):
        raise InputError("floor sweep", f"a floor distance > 0 and a sweep in (0, 1), got {distance}, {sweep}")
    small = [_small(im, height) for im in images]
    ps = [np.asarray(p, np.float64) for p in poses]
    up = np.asarray(up, np.float64)
    base = float(up @ np.asarray(centre, np.float64))
    cands = distance * np.linspace(1.0 - sweep, 1.0 + sweep, CANDIDATES)
    ign = None if ignore is None else cv2.resize(np.asarray(ignore, np.uint8), (2 * height, height),
                                                 interpolation=cv2.INTER_NEAREST) > 0
    costs = np.array([floor_cost(small, ps, up, base - d, nadir_deg, ign) for d in cands])
    k = int(np.argmin(costs))
    if not np.isfinite(costs[k]):
        return FloorSweep(None, cands, costs, "no two photos share floor pixels")
    median = float(np.median(costs[np.isfinite(costs)]))
    if not costs[k] < (1.0 - MIN_CONTRAST) * median - 1e-9:  # 1e-9: colours equal to rounding everywhere
        return FloorSweep(None, cands, costs, "the photos agree alike on every candidate (no texture, no parallax)")
    if k in (0, len(cands) - 1):
        return FloorSweep(None, cands, costs, "the photos agree best at an end of the range")
    c0, c1, c2 = costs[k - 1], costs[k], costs[k + 1]
    den = c0 - 2.0 * c1 + c2
    step = float(cands[1] - cands[0])
    shift = 0.5 * (c0 - c2) / den if den > 0 else 0.0
    return FloorSweep(float(cands[k] + np.clip(shift, -0.5, 0.5) * step), cands, costs)

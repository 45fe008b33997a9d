"""L_g's sources: which views lend their confident depth to which, and the kept forward warps.

:func:`lg_sources` picks, for each view, the other views whose confident depth overlaps it most;
:class:`WarpCache` keeps each (source, view) forward warp (:func:`.losses.forward_splat`) while
neither pose moves, so only the cheap backward check runs at each step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from panoimager_ros.geometry.se3 import camera_center
from panoimager_ros.splat import losses as L
from panoimager_ros.splat import losses_cpp


class DepthView(Protocol):
    """What these functions read of a prepared training view (splat/views.py's PreparedView)."""

    cam: Tensor  # [4, 4] float32 cam_from_world
    K: Tensor  # [3, 3] float32
    hw: tuple[int, int]  # (h, w)
    confident_depth: Tensor | None  # [h, w] z-depth where confident, else 0; None without depth


def _depth_samples(v: DepthView, samples: int) -> Tensor | None:  # -> [M, 3] float64 world points, or None
    """Up to ``samples`` of view v's confident depth pixels, evenly spaced in raster order, lifted to the world."""
    if v.confident_depth is None:
        return None
    vs, us = torch.nonzero(v.confident_depth > 0, as_tuple=True)
    if len(vs) == 0:
        return None
    sel = torch.linspace(0, len(vs) - 1, min(samples, len(vs))).long()
    uv = torch.stack([us[sel], vs[sel]], 1).double()
    return L._lift(v.confident_depth[vs[sel], us[sel]].double(), uv, v.K.double(), torch.linalg.inv(v.cam.double()))


def lg_sources(views: Sequence[DepthView], k: int, samples: int = 400) -> list[list[int]]:
    """For each view, the k other views with confident depth that overlap it most (ties: nearest centre).

    Overlap = fraction of a subsample of the source's confident depth pixels that project inside the view.
    All sources' samples are projected into a view at once; the fractions are exact (counts of 0/1).
    """
    centres = [camera_center(v.cam.double().cpu().numpy()) for v in views]
    points = [_depth_samples(v, samples) if k > 0 else None for v in views]
    kept = [(j, pts) for j, pts in enumerate(points) if pts is not None]
    srcs = [j for j, _ in kept]
    out: list[list[int]] = [[] for _ in views]
    if not kept:
        return out
    stacked = torch.cat([pts for _, pts in kept])  # [sum M_j, 3] world
    owner = torch.cat([torch.full((len(pts),), n, dtype=torch.long) for n, (_, pts) in enumerate(kept)])  # [sum M_j]
    counts = torch.bincount(owner, minlength=len(srcs)).double()
    for i, dst in enumerate(views):
        q, z = L._project(stacked, dst.K.double(), dst.cam.double())
        h, w = dst.hw
        inside = (z > 0) & (q[:, 0] > -0.5) & (q[:, 0] < w - 0.5) & (q[:, 1] > -0.5) & (q[:, 1] < h - 0.5)
        frac = torch.bincount(owner[inside], minlength=len(srcs)).double() / counts
        scored = [(-float(frac[n]), float(np.linalg.norm(centres[i] - centres[j])), j)
                  for n, j in enumerate(srcs) if j != i and float(frac[n]) > 0.05]
        out[i] = [j for _, _, j in sorted(scored)[:k]]
    return out


class WarpCache:
    """L_g's forward warps (source depth into a view), kept while neither pose moves and the memory
    budget allows: the warp needs no rendered depth, so only its backward check runs per step.
    """

    def __init__(self, budget_mb: float, use_kernel: bool = False) -> None:
        self.budget_bytes = int(budget_mb * 1e6)  # keep warps up to this many bytes in all
        self.use_kernel = use_kernel  # compute warps with the C++ kernel (losses_cpp.forward_splat; the CPP
        #   backend's fit), else with losses.forward_splat, its oracle
        self.used_bytes = 0
        self.kept: dict[tuple[int, int], tuple[Tensor, Tensor, L.ForwardSplat]] = {}  # (id(dst), j) ->
        #   (source cam, destination cam, warp)
        self.hits = 0  # warps served from the cache
        self.misses = 0  # warps computed

    def get(self, dst: DepthView, src: DepthView, j: int) -> L.ForwardSplat:
        """The forward warp of source view j's confident depth into dst."""
        assert src.confident_depth is not None  # lg_sources picks only views with confident depth
        key = (id(dst), j)
        kept = self.kept.get(key)
        if kept is not None and torch.equal(kept[0], src.cam) and torch.equal(kept[1], dst.cam):
            self.hits += 1
            return kept[2]
        self.misses += 1
        warp = losses_cpp.forward_splat if self.use_kernel else L.forward_splat
        fs = warp(src.confident_depth, src.K, src.cam, dst.K, dst.cam, dst.hw)
        if kept is not None:
            self.used_bytes -= kept[2].nbytes()
            del self.kept[key]
        if self.used_bytes + fs.nbytes() <= self.budget_bytes:
            self.kept[key] = (src.cam.detach().clone(), dst.cam.detach().clone(), fs)
            self.used_bytes += fs.nbytes()
        return fs

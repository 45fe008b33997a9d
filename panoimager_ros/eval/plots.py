"""Small cv2 plotting helpers for the benchmark PNGs (matplotlib is not a dependency).

:class:`Axes` maps data coordinates (x right, y up) into a pixel rectangle of an
RGB canvas and draws axes with ticks, points, polylines and a text legend.
:func:`trajectory_plot` draws a top view (world x, y; z up) of an estimated
trajectory against the ground truth; :func:`error_map_panel` puts a ground-truth
image, a render and their |render - GT| heat map side by side; :func:`depth_error_panel`
does the same for depth maps. Colours are RGB tuples of uint8.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError

Color = tuple[int, int, int]
GT_COLOR: Color = (40, 160, 40)  # green: ground truth
EST_COLOR: Color = (220, 60, 30)  # red: estimate
HELD_COLOR: Color = (40, 90, 220)  # blue: held-out views
TEXT_COLOR: Color = (20, 20, 20)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    """Round tick values (step 1, 2 or 5 x 10^k) covering [lo, hi], about ``count`` of them."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        raise InputError("tick range", f"expected finite lo < hi, got {lo}, {hi}")
    raw = (hi - lo) / max(count - 1, 1)
    mag = 10.0 ** np.floor(np.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    ticks = np.arange(np.ceil(lo / step), np.floor(hi / step) + 1) * step
    return np.where(np.abs(ticks) < 1e-9 * step, 0.0, ticks)  # no "-0" labels


@dataclass
class Axes:
    """A data rectangle ``[x0, x1] x [y0, y1]`` drawn into ``canvas`` inside a pixel margin."""

    canvas: np.ndarray  # (H, W, 3) uint8 RGB, drawn in place
    xlim: tuple[float, float]  # data x range (left, right)
    ylim: tuple[float, float]  # data y range (bottom, top)
    margin: tuple[int, int, int, int] = (50, 20, 20, 40)  # pixels left, right, top, bottom
    legend: list[tuple[str, Color]] = field(default_factory=list)  # entries drawn by draw_legend

    def __post_init__(self) -> None:
        h, w = self.canvas.shape[:2]
        ml, mr, mt, mb = self.margin
        if self.xlim[1] <= self.xlim[0] or self.ylim[1] <= self.ylim[0] or w - ml - mr < 2 or h - mt - mb < 2:
            raise InputError("axes", f"expected increasing limits and room inside the margins, got {self.xlim}, "
                                     f"{self.ylim} on {w}x{h}")

    @property
    def box(self) -> tuple[int, int, int, int]:
        """Plot rectangle (left, top, right, bottom) in pixels."""
        h, w = self.canvas.shape[:2]
        ml, mr, mt, mb = self.margin
        return ml, mt, w - 1 - mr, h - 1 - mb

    def to_pixel(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Data (x, y) -> pixel (column, row) floats; y grows upwards on screen."""
        left, top, right, bottom = self.box
        fx = (np.asarray(x, dtype=np.float64) - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (np.asarray(y, dtype=np.float64) - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return left + fx * (right - left), bottom - fy * (bottom - top)

    def _ipix(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        c, r = self.to_pixel(x, y)
        return np.stack([np.round(np.atleast_1d(c)), np.round(np.atleast_1d(r))], -1).astype(np.int32)

    def draw_frame(self, xlabel: str = "", ylabel: str = "", ticks: int = 5) -> None:
        """Box, tick marks with values, and axis labels."""
        left, top, right, bottom = self.box
        cv2.rectangle(self.canvas, (left, top), (right, bottom), TEXT_COLOR, 1)
        for tx in nice_ticks(*self.xlim, ticks):
            c = int(round(float(self.to_pixel(tx, self.ylim[0])[0])))
            cv2.line(self.canvas, (c, bottom), (c, bottom + 4), TEXT_COLOR, 1)
            cv2.putText(self.canvas, f"{tx:g}", (c - 12, bottom + 16), FONT, 0.35, TEXT_COLOR, 1, cv2.LINE_AA)
        for ty in nice_ticks(*self.ylim, ticks):
            r = int(round(float(self.to_pixel(self.xlim[0], ty)[1])))
            cv2.line(self.canvas, (left - 4, r), (left, r), TEXT_COLOR, 1)
            cv2.putText(self.canvas, f"{ty:g}", (2, r + 4), FONT, 0.35, TEXT_COLOR, 1, cv2.LINE_AA)
        if xlabel:
            cv2.putText(self.canvas, xlabel, ((left + right) // 2 - 10, bottom + 32), FONT, 0.4, TEXT_COLOR, 1,
                        cv2.LINE_AA)
        if ylabel:
            cv2.putText(self.canvas, ylabel, (2, top - 6 if top > 10 else 10), FONT, 0.4, TEXT_COLOR, 1, cv2.LINE_AA)

    def points(self, x: Sequence[float], y: Sequence[float], color: Color, radius: int = 3,
               label: str | None = None) -> None:
        """Filled circles at data points (centre pixel = :meth:`to_pixel` rounded)."""
        for c, r in self._ipix(x, y):
            cv2.circle(self.canvas, (int(c), int(r)), radius, color, -1, cv2.LINE_AA if radius > 1 else cv2.LINE_8)
        if label:
            self.legend.append((label, color))

    def line(self, x: Sequence[float], y: Sequence[float], color: Color, thickness: int = 1,
             label: str | None = None) -> None:
        """Polyline through data points."""
        pts = self._ipix(x, y)
        if len(pts) > 1:
            cv2.polylines(self.canvas, [pts.reshape(-1, 1, 2)], False, color, thickness,
                          cv2.LINE_AA if thickness > 1 else cv2.LINE_8)
        if label:
            self.legend.append((label, color))

    def draw_legend(self) -> None:
        """Colour swatch + label per entry, top-right inside the plot box."""
        _, top, right, _ = self.box
        for i, (text, color) in enumerate(self.legend):
            (tw, _), _ = cv2.getTextSize(text, FONT, 0.4, 1)
            row = top + 14 + 14 * i
            cv2.rectangle(self.canvas, (right - tw - 24, row - 8), (right - tw - 14, row), color, -1)
            cv2.putText(self.canvas, text, (right - tw - 8, row), FONT, 0.4, TEXT_COLOR, 1, cv2.LINE_AA)


def blank_canvas(height: int, width: int, value: int = 255) -> np.ndarray:
    """(H, W, 3) uint8 canvas filled with ``value``."""
    if height < 8 or width < 8:
        raise InputError("canvas size", f"expected at least 8x8 pixels, got {width}x{height}")
    return np.full((height, width, 3), value, dtype=np.uint8)


def _padded_limits(values: np.ndarray, pad: float = 0.1, min_span: float = 0.2) -> tuple[float, float]:
    lo, hi = float(np.min(values)), float(np.max(values))
    mid, span = 0.5 * (lo + hi), max(hi - lo, min_span) * (1.0 + 2 * pad)
    return mid - span / 2, mid + span / 2


def trajectory_plot(est_xy: np.ndarray, gt_xy: np.ndarray, held_out_xy: np.ndarray | None = None,
                    title: str = "", size: int = 480) -> np.ndarray:
    """Top view (world x right, y up, metres) of an aligned estimate (N, 2) vs ground truth (N, 2).

    Corresponding poses are joined by thin grey error segments. Returns an (size, size, 3) uint8 RGB image.
    """
    est, gt = np.asarray(est_xy, dtype=np.float64), np.asarray(gt_xy, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != 2 or est.shape != gt.shape or len(est) == 0:
        raise InputError("est_xy/gt_xy", f"expected two equal (N, 2) arrays, got {est.shape}, {gt.shape}")
    every = [est, gt] + ([np.asarray(held_out_xy, dtype=np.float64)] if held_out_xy is not None else [])
    allp = np.concatenate(every)
    xl, yl = _padded_limits(allp[:, 0]), _padded_limits(allp[:, 1])
    span = max(xl[1] - xl[0], yl[1] - yl[0])  # equal aspect
    xl = (0.5 * sum(xl) - span / 2, 0.5 * sum(xl) + span / 2)
    yl = (0.5 * sum(yl) - span / 2, 0.5 * sum(yl) + span / 2)
    ax = Axes(blank_canvas(size, size), xl, yl, margin=(50, 20, 28, 40))
    ax.draw_frame("x [m]", "y [m]")
    for e, g in zip(est, gt):
        ax.line([e[0], g[0]], [e[1], g[1]], (150, 150, 150))
    ax.line(gt[:, 0], gt[:, 1], GT_COLOR, 1)
    ax.points(gt[:, 0], gt[:, 1], GT_COLOR, 4, label="ground truth")
    ax.line(est[:, 0], est[:, 1], EST_COLOR, 1)
    ax.points(est[:, 0], est[:, 1], EST_COLOR, 3, label="estimate (aligned)")
    if held_out_xy is not None and len(held_out_xy):
        ax.points(every[2][:, 0], every[2][:, 1], HELD_COLOR, 2, label="held-out views")
    ax.draw_legend()
    if title:
        cv2.putText(ax.canvas, title[:60], (50, 16), FONT, 0.45, TEXT_COLOR, 1, cv2.LINE_AA)
    return ax.canvas


def heat_map(values: np.ndarray, vmax: float | None = None, valid: np.ndarray | None = None) -> np.ndarray:
    """(H, W) non-negative values -> (H, W, 3) uint8 RGB inferno colours, 0 .. vmax (default: 99th pct).

    Pixels outside ``valid`` are drawn black.
    """
    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0, posinf=0.0)
    if v.ndim != 2:
        raise InputError("values", f"expected an (H, W) array, got shape {v.shape}")
    ok = np.ones(v.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    top = vmax if vmax is not None else (float(np.percentile(v[ok], 99)) if ok.any() else 1.0)
    scaled = np.clip(v / max(top, 1e-12), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255 + 0.5).astype(np.uint8), cv2.COLORMAP_INFERNO)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~ok] = 0
    return rgb


def _to_u8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype == np.uint8:
        return a
    return (np.clip(np.nan_to_num(a.astype(np.float64)), 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


MIN_TILE_WIDTH = 160  # small tiles are enlarged (nearest neighbour) to at least this width


def _labelled_row(tiles: list[np.ndarray], labels: list[str]) -> np.ndarray:
    up = max(1, -(-MIN_TILE_WIDTH // max(t.shape[1] for t in tiles)))
    tiles = [cv2.resize(t, (t.shape[1] * up, t.shape[0] * up), interpolation=cv2.INTER_NEAREST) for t in tiles]
    h = max(t.shape[0] for t in tiles)
    out = []
    for t, text in zip(tiles, labels):
        pad = np.full((h + 18, t.shape[1] + 4, 3), 255, np.uint8)
        pad[18:18 + t.shape[0], 2:2 + t.shape[1]] = t
        cv2.putText(pad, text[:40], (3, 13), FONT, 0.38, TEXT_COLOR, 1, cv2.LINE_AA)
        out.append(pad)
    return np.concatenate(out, axis=1)


def error_map_panel(gt: np.ndarray, render: np.ndarray, title: str = "") -> np.ndarray:
    """[GT | render | mean-channel |render - GT| heat map], images (H, W, 3) uint8 or float in [0, 1]."""
    g, r = _to_u8(gt), _to_u8(render)
    if g.shape != r.shape or g.ndim != 3:
        raise InputError("gt/render", f"expected two equal (H, W, 3) images, got {g.shape}, {r.shape}")
    err = np.abs(g.astype(np.float64) - r.astype(np.float64)).mean(-1) / 255.0
    return _labelled_row([g, r, heat_map(err, vmax=0.25)], [f"GT {title}", "render", "|render-GT| (0..0.25)"])


def depth_error_panel(gt_depth: np.ndarray, pred_depth: np.ndarray, title: str = "") -> np.ndarray:
    """[GT depth | predicted depth | |pred - GT| / GT heat map (0..0.25)], depths (H, W) metres, 0 = unknown."""
    g = np.nan_to_num(np.asarray(gt_depth, dtype=np.float64))
    p = np.nan_to_num(np.asarray(pred_depth, dtype=np.float64))
    if g.shape != p.shape or g.ndim != 2:
        raise InputError("gt_depth/pred_depth", f"expected two equal (H, W) maps, got {g.shape}, {p.shape}")
    both = (g > 0) & (p > 0)
    dmax = float(np.percentile(g[g > 0], 99)) if (g > 0).any() else 1.0
    rel = np.where(both, np.abs(p - g) / np.maximum(g, 1e-9), 0.0)
    return _labelled_row([heat_map(g, dmax, g > 0), heat_map(p, dmax, p > 0), heat_map(rel, 0.25, both)],
                         [f"GT depth {title}", "pred depth", "AbsRel (0..0.25)"])

"""Benchmark of the classical prior on real photos (ZInD, React360 Chester) and the Bitterli mesh.

``OPENBLAS_NUM_THREADS=1 python -m panoimager_ros.eval.bench_real --data ../shared/data
[--which zind mesh chester] [--height 512]`` prints markdown tables. Every data set lives
outside the repository (its licence forbids copying ZInD and Chester images in); a missing
folder is reported and skipped.

ZInD frame conversion (from ZInD's ``transformations.py``): a pano-local point (x, y, z),
z up, has azimuth atan2(-x, y) at the image column (azimuth + pi) / 2 pi * W, so the image
centre looks along local +y and the local (x, y, z) triple is mirrored with respect to the
photo (the "x-axis flip" of that file). Local -> floor plan is p = scale * R(yaw) p_local + t
with R(yaw) a counter-clockwise rotation. Un-mirroring the floor plan by x -> -x gives a
right-handed z-up world in which the camera sits at (-x_m, y_m, cam_height) and looks along
the world yaw pi/2 - yaw (from +x, counter-clockwise), i.e. ``level_pose`` of that yaw.
"""

from __future__ import annotations

import argparse
import csv
import enum
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama, PriorResult
from panoimager_ros.eval.metrics import ate, rotation_error_deg
from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior
from panoimager_ros.synthetic.trajectories import TrajectoryKind, level_pose

ZIND_DIR = "zind_living"  # folder of the ZInD living room under --data
CHESTER_DIR = "chester"  # folder of the React360 Chester photos under --data
MESH_DIR = "bitterli_living_room"  # folder of the Bitterli mesh under --data
ZIND_COLUMNS = ("pano", "x_m", "y_m", "yaw_deg", "cam_height_m", "image")  # required poses_metric.csv columns


class Dataset(enum.Enum):
    """Real-photo data sets of the benchmark."""

    ZIND = "zind"  # 5 real ZInD photos with annotated floor poses
    MESH = "mesh"  # rendered Bitterli living room with exact poses and depth
    CHESTER = "chester"  # 4 real React360 photos, no poses


@dataclass
class ZindPano:
    """One row of ZInD's ``poses_metric.csv`` (ZInD's own floor-plan frame, metres)."""

    name: str  # e.g. "pano_2"
    x_m: float  # floor-plan x (m)
    y_m: float  # floor-plan y (m)
    yaw_deg: float  # ZInD floor_plan_transformation rotation (deg, local -> floor plan, CCW in ZInD axes)
    cam_height_m: float  # camera height above the floor (m)
    image: str  # image path relative to the csv folder


@dataclass
class Run:
    """One classical-prior run: the inputs, the result and its timings."""

    panoramas: list[Panorama]  # inputs (world_from_cam_gt set when known)
    result: PriorResult  # prior output
    times: dict[str, float]  # seconds per stage (load, charts, features, relpose, planesweep, total)


# ------------------------------------------------------------------ pure helpers

def parse_zind_csv(text: str) -> list[ZindPano]:
    """Rows of a ``poses_metric.csv`` text (raises InputError on a missing column or a bad number)."""
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise InputError("poses_metric.csv", "expected a header and at least one row")
    missing = [c for c in ZIND_COLUMNS if c not in rows[0]]
    if missing:
        raise InputError("poses_metric.csv", f"expected columns {list(ZIND_COLUMNS)}, missing {missing}")
    out = []
    for k, r in enumerate(rows):
        try:
            out.append(ZindPano(r["pano"], float(r["x_m"]), float(r["y_m"]), float(r["yaw_deg"]),
                                float(r["cam_height_m"]), r["image"]))
        except ValueError as e:
            raise InputError(f"poses_metric.csv row {k + 1}",
                             f"expected numbers in x_m/y_m/yaw_deg/cam_height_m: {e}") from e
    return out


def zind_world_from_cam(x_m: float, y_m: float, yaw_deg: float, cam_height_m: float) -> np.ndarray:
    """world_from_cam (4, 4) of a ZInD pano in a right-handed z-up world (see module doc), optical frame."""
    return level_pose(np.array([-x_m, y_m, cam_height_m]), np.pi / 2 - np.radians(yaw_deg))


def md_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A markdown table; floats are printed with 3 significant decimals, None as '-'."""
    def cell(v: object) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.3g}"
        return str(v).replace("|", "/")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def pair_index(n: int, i: int, j: int) -> int:
    """Position of pair (i, j), i < j, in the order of ``rotation_error_deg`` ((0,1), (0,2), ..., (1,2), ...)."""
    if not 0 <= i < j < n:
        raise InputError("pair", f"expected 0 <= i < j < {n}, got ({i}, {j})")
    return i * n - i * (i + 1) // 2 + (j - i - 1)


def translation_direction_error_deg(est_i: np.ndarray, est_j: np.ndarray, gt_i: np.ndarray,
                                    gt_j: np.ndarray) -> float | None:
    """Angle (deg) between the estimated and true direction of centre j seen from camera i (world_from_cam (4, 4)).

    Gauge-free (rotation, translation and scale of the world drop out); None when either baseline is zero.
    """
    e = est_i[:3, :3].T @ (est_j[:3, 3] - est_i[:3, 3])
    g = gt_i[:3, :3].T @ (gt_j[:3, 3] - gt_i[:3, 3])
    ne, ng = float(np.linalg.norm(e)), float(np.linalg.norm(g))
    if ne < 1e-12 or ng < 1e-12:
        return None
    return float(np.degrees(np.arccos(np.clip(e @ g / (ne * ng), -1.0, 1.0))))


def confident_fraction(result: PriorResult, threshold: float = 0.5) -> float | None:
    """Mean fraction of panorama depth pixels with confidence >= threshold (None without depth)."""
    if not result.pano_confidence:
        return None
    return float(np.mean([np.mean(c >= threshold) for c in result.pano_confidence]))


# ------------------------------------------------------------------ running the prior

def load_erp(path: Path, height: int) -> np.ndarray:
    """(height, 2 height, 3) uint8 RGB of an ERP photo, area-downsampled (never upsampled past the file)."""
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(str(path), "expected a readable image file")
    h = min(height, bgr.shape[0])
    return cv2.cvtColor(cv2.resize(bgr, (2 * h, h), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)


def run_prior(panoramas: list[Panorama], chart_size: int, config: ClassicalConfig) -> Run:
    """Decompose into charts and run the classical prior, timing each stage."""
    t0 = time.perf_counter()
    charts = [c for p in panoramas for c in decompose(p.image, p.index, ChartConfig(size=chart_size))]
    t_charts = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = ClassicalPrior(config).estimate(panoramas, charts)
    times = {"charts": t_charts, **res.diagnostics.extra.get("times_s", {}), "prior": time.perf_counter() - t0}
    return Run(panoramas, res, times)


def pair_rows(run: Run, names: Sequence[str]) -> list[list[object]]:
    """Per estimated pair: names, model, inliers, parallax, and (with ground truth) rotation error / baseline."""
    res, n = run.result, len(run.panoramas)
    gt = [p.world_from_cam_gt for p in run.panoramas]
    has_gt = all(g is not None for g in gt)
    rot = rotation_error_deg(res.pano_world_from_cam, gt) if has_gt else None
    d = res.diagnostics
    rows = []
    for k, (i, j) in enumerate(d.extra.get("pairs", [])):
        row: list[object] = [f"{names[i]}-{names[j]}", d.model_selection[k], d.inlier_counts[k],
                             float(d.extra["parallax_deg"][k])]
        if has_gt:
            row += [float(rot[pair_index(n, i, j)]),
                    translation_direction_error_deg(res.pano_world_from_cam[i], res.pano_world_from_cam[j],
                                                    gt[i], gt[j]),
                    float(np.linalg.norm(gt[i][:3, 3] - gt[j][:3, 3]))]
        rows.append(row)
    return rows


def scale_to_gt(run: Run) -> float | None:
    """S with GT centres ~= s * estimated centres: Sim(3) ATE scale, or the baseline ratio for 2 panoramas."""
    est = [m[:3, 3] for m in run.result.pano_world_from_cam]
    gt = [p.world_from_cam_gt for p in run.panoramas]
    if any(g is None for g in gt):
        return None
    if len(gt) >= 3:
        a = ate(run.result.pano_world_from_cam, gt)
        return None if a.degenerate else a.scale
    ne = float(np.linalg.norm(est[1] - est[0]))
    return float(np.linalg.norm(gt[1][:3, 3] - gt[0][:3, 3])) / ne if ne > 1e-12 else None


def summary_row(label: str, run: Run) -> list[object]:
    """Label, rotation error, ATE (Sim3 and, when metric, SE3), scales, confident fraction, degenerate, time."""
    res = run.result
    gt = [p.world_from_cam_gt for p in run.panoramas]
    rot_max = ate_sim3 = ate_se3 = extent = None
    if all(g is not None for g in gt):
        rot_max = float(rotation_error_deg(res.pano_world_from_cam, gt).max())
        centres = np.array([g[:3, 3] for g in gt])
        extent = float(max(np.linalg.norm(a - b) for a in centres for b in centres))
        if len(gt) >= 3:
            ate_sim3 = ate(res.pano_world_from_cam, gt).rmse
        if res.scale.value == "metric":
            ate_se3 = ate(res.pano_world_from_cam, gt, with_scale=False).rmse
    s, h = scale_to_gt(run), nadir_height(res)
    return [label, rot_max, ate_sim3, ate_se3, extent, res.scale.value, s,
            None if (s is None or h is None) else s * h, confident_fraction(res),
            res.diagnostics.degenerate or "none", run.times["prior"]]


SUMMARY_HEADER = ["run", "rot err max (deg)", "ATE Sim3 (m)", "ATE SE3 metric (m)", "extent (m)", "scale",
                  "GT/est scale", "nadir cam height x GT/est (m)", "confident frac", "degenerate", "prior s"]
PAIR_HEADER = ["pair", "model", "inliers", "parallax (deg)"]
PAIR_GT_HEADER = PAIR_HEADER + ["rot err (deg)", "t dir err (deg)", "GT baseline (m)"]


# ------------------------------------------------------------------ data sets

def bench_zind(root: Path, height: int, chart_size: int, cfg: dict) -> str:
    """All 5 ZInD panos, the pano_2/pano_3 pair, and both again with camera_height metric scale."""
    rows = parse_zind_csv((root / "poses_metric.csv").read_text())
    panos = [Panorama(load_erp(root / r.image, height), index=k,
                      world_from_cam_gt=zind_world_from_cam(r.x_m, r.y_m, r.yaw_deg, r.cam_height_m))
             for k, r in enumerate(rows)]
    names = [r.name for r in rows]
    pair = [k for k, r in enumerate(rows) if r.name in ("pano_2", "pano_3")]
    out, summaries = [f"### ZInD living room ({len(panos)} panos, {2 * panos[0].image.shape[0]}x"
                      f"{panos[0].image.shape[0]}, charts {chart_size})"], []
    for label, sel in (("all", list(range(len(panos)))), ("pano_2+pano_3", pair)):
        for height_m in (None, rows[0].cam_height_m):
            sub = [Panorama(panos[k].image, index=i, world_from_cam_gt=panos[k].world_from_cam_gt)
                   for i, k in enumerate(sel)]
            run = run_prior(sub, chart_size, ClassicalConfig(camera_height=height_m, **cfg))
            tag = label + ("" if height_m is None else f", camera_height={height_m}")
            summaries.append(summary_row(tag, run))
            if height_m is None:
                out += [f"\nPairs ({tag}):", md_table(PAIR_GT_HEADER, pair_rows(run, [names[k] for k in sel]))]
                out.append(_diag_lines(run))
    return "\n".join(out + ["", md_table(SUMMARY_HEADER, summaries)])


def bench_mesh(root: Path, height: int, chart_size: int, cfg: dict) -> str:
    """Rotation / line / orbit renders of the Bitterli living room with GT poses and depth."""
    from panoimager_ros.eval.bench_prior import evaluate
    from panoimager_ros.synthetic.mesh_scene import make_mesh_capture, mesh_scene_available

    if not mesh_scene_available(root):
        return f"### Bitterli mesh: skipped ({root} absent or trimesh/embreex missing)"
    header = ["trajectory", "rot err max (deg)", "ATE (m)", "extent (m)", "ATE/extent", "AbsRel conf",
              "delta1 conf", "AbsRel all", "confident frac", "models", "degenerate", "times (s)"]
    rows = []
    for kind in TrajectoryKind:
        t0 = time.perf_counter()
        cap = make_mesh_capture(kind, num_panos=4, height=height, root=root)
        t_render = time.perf_counter() - t0
        run = run_prior(cap.panoramas, chart_size, ClassicalConfig(**cfg))
        m = evaluate(run.result, cap.panoramas)
        times = {"render": t_render, **run.times}
        rows.append([kind.value, m["rot_err_max_deg"], m["ate_rmse"], m["extent"], m["ate_frac"],
                     m.get("depth_absrel"), m.get("depth_delta1"), m.get("depth_absrel_all"),
                     m.get("confident_frac"), "/".join(x[0].upper() for x in run.result.diagnostics.model_selection),
                     m["degenerate"] or "none", " ".join(f"{k}={v:.1f}" for k, v in times.items())])
    return "\n".join([f"### Bitterli living room mesh (4 panos, {2 * height}x{height}, charts {chart_size})",
                      md_table(header, rows)])


def bench_chester(root: Path, height: int, chart_size: int, cfg: dict) -> str:
    """The 4 Chester photos (no poses): does the prior register them?"""
    files = sorted(root.glob("*.jpg"))
    if len(files) < 2:
        return f"### Chester: skipped (fewer than 2 photos in {root})"
    panos = [Panorama(load_erp(f, height), index=k) for k, f in enumerate(files)]
    run = run_prior(panos, chart_size, ClassicalConfig(**cfg))
    names = [f"c{k}" for k in range(len(files))]
    legend = ", ".join(f"c{k}={f.name}" for k, f in enumerate(files))
    return "\n".join([f"### React360 Chester ({len(files)} photos, {2 * panos[0].image.shape[0]}x"
                      f"{panos[0].image.shape[0]}, charts {chart_size}; {legend})",
                      md_table(PAIR_HEADER, pair_rows(run, names)), _diag_lines(run),
                      md_table(SUMMARY_HEADER, [summary_row("all", run)])])


def _diag_lines(run: Run) -> str:
    d = run.result.diagnostics
    warn = "; ".join(d.warnings) if d.warnings else "none"
    return (f"\nfeatures per pano: {d.extra.get('num_features')}; baseline_ratio: {d.extra.get('baseline_ratio')}; "
            f"degenerate: {d.degenerate or 'none'}; warnings: {warn}; "
            f"times_s: {', '.join(f'{k}={v:.1f}' for k, v in run.times.items())}")


def nadir_height(res: PriorResult, cone_deg: float = 25.0) -> float | None:
    """Median vertical (+y) distance of pano 0's confident depth within ``cone_deg`` of the nadir (result units)."""
    if not res.pano_depth:
        return None
    d, c = res.pano_depth[0], res.pano_confidence[0]
    dirs = erp_directions(*d.shape)
    near = (dirs[..., 1] > np.cos(np.radians(cone_deg))) & (c >= 0.5) & (d > 0)
    return float(np.median(d[near] * dirs[..., 1][near])) if near.sum() >= 10 else None


def main(argv: list[str] | None = None) -> None:
    """Run the classical prior on the real data sets and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[3] / "shared" / "data")
    ap.add_argument("--which", nargs="+", choices=[d.value for d in Dataset], default=[d.value for d in Dataset])
    ap.add_argument("--height", type=int, default=512, help="max panorama height (width = 2 height)")
    ap.add_argument("--mesh-height", type=int, default=256, help="render height of the mesh panoramas")
    ap.add_argument("--chart-size", type=int, default=256)
    ap.add_argument("--depth-height", type=int, default=128)
    args = ap.parse_args(argv)
    cfg = dict(depth_height=args.depth_height)
    runners = {Dataset.ZIND: (ZIND_DIR, bench_zind), Dataset.MESH: (MESH_DIR, bench_mesh),
               Dataset.CHESTER: (CHESTER_DIR, bench_chester)}
    for which in args.which:
        folder, fn = runners[Dataset(which)]
        root = args.data / folder
        if not root.is_dir():
            print(f"### {which}: skipped ({root} absent)\n")
            continue
        height = args.mesh_height if Dataset(which) is Dataset.MESH else args.height
        print(fn(root, height, args.chart_size, cfg) + "\n", flush=True)


if __name__ == "__main__":
    main()

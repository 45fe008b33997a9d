"""Novel views of real rooms (ZInD leave-one-out) and of the rendered scenes, against the nearest photo.

    OMP_NUM_THREADS=1 python -m panoimager_ros.eval.bench_novel_real -o OUT [--data ../shared/data]
        [--preset fast] [--height 512] [--eval-height 512] [--margin 0.1] [--rows line orbit]
        [--rendered-eval-height 256] [--seed 0] [--render gaussian photos] [--set KEY=VALUE ...] [--captured]

``zind``: for every panorama of ``zind_living/poses_metric.csv`` whose centre lies inside the
floor-plane box of the other centres (grown by ``--margin`` metres), the others are refined at
``--height`` (2H x H input; the preset's max_pano_height applies), the map is aligned to the
floor-plan GT by the camera orientations and then the centres
(:func:`~panoimager_ros.eval.eval_views.align_orientations_then_centres`), and the left-out photo
is rendered at its GT pose with :func:`~panoimager_ros.io.outputs.render_panorama` (what
``panoimager render`` draws) at ``--eval-height``. ``zind_captured`` (``--captured``): each fit's
registered photos rendered at their estimated poses, judged against themselves (no baseline).
``rendered``: each ``--rows`` scene of :mod:`panoimager_ros.eval.bench_jitter` (default ``line``
and ``orbit``) is refined once and its held-out views (novel yaws from the capture centre, poses
20-30 cm from the nearest input: :func:`~panoimager_ros.eval.bench_jitter.novel_poses`) are
rendered against the scene's GT renders at ``--rendered-eval-height``.

Every view is scored by :func:`~panoimager_ros.eval.view_metrics.score_view` (latitudes -60..75
deg; PSNR, SSIM, ZNCC, LPIPS where installed), and so is the nearest-photo baseline: the capture
closest to the target, turned to the target's GT orientation, no geometry. OUT receives
``results.json``, ``results.md`` and one ``<set>_<view>.png`` per view (GT | render | nearest);
OUT must be new or empty.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError, PanoImagerError
from panoimager_ros.eval.eval_views import Alignment, align_orientations_then_centres
from panoimager_ros.eval.view_metrics import (
    LpipsFn,
    inside_extent,
    nearest_index,
    reorient_erp,
    score_view,
    side_by_side,
)

RENDERS = ("gaussian", "photos")  # the map's Gaussians; its photos blended by its depth (splat.photo_blend)
RenderFn = Callable[[np.ndarray, int], np.ndarray]  # (est world_from_cam, height) -> (h, 2h, 3) float rgb
DEFAULT_ROWS = ("line", "orbit")  # rendered scenes of bench_jitter judged beside the real photos


@dataclass
class Photo:
    """One captured panorama with its ground-truth pose."""

    name: str  # e.g. "pano_3"
    image: np.ndarray  # (H, 2H, 3) uint8 RGB at the refine height
    world_from_cam_gt: np.ndarray  # (4, 4) optical frame, metres
    eval_image: np.ndarray | None = None  # (h, 2h, 3) uint8 at the eval height (None: ``image``)

    def at_eval(self) -> np.ndarray:
        """The photo at the eval height as float [0, 1]."""
        return (self.image if self.eval_image is None else self.eval_image).astype(np.float64) / 255.0


@dataclass
class FitResult:
    """A map built from some photos: their registered poses and a renderer in the map's frame."""

    registered: list[int]  # positions (in the fitted list) of the registered photos
    est: list[np.ndarray]  # their estimated world_from_cam (4, 4), same order
    render: RenderFn  # the Gaussian render
    seconds: float  # wall time of the fit
    info: dict[str, Any] = field(default_factory=dict)  # anything worth reporting (regime, Gaussians)
    others: dict[str, RenderFn] = field(default_factory=dict)  # further renderers by name (e.g. "photos")

    def renders(self) -> dict[str, RenderFn]:
        """Every renderer by name, "gaussian" (``render``) first."""
        return {"gaussian": self.render, **self.others}


FitFn = Callable[[list[Photo]], FitResult]


def load_zind(root: Path, height: int, eval_height: int) -> list[Photo]:
    """The photos of ``root/poses_metric.csv`` at ``height`` (and ``eval_height``) with their GT poses."""
    from panoimager_ros.eval.bench_real import load_erp, parse_zind_csv, zind_world_from_cam

    csv_path = root / "poses_metric.csv"
    if not csv_path.is_file():
        raise InputError(str(csv_path), "expected a ZInD poses_metric.csv")
    photos = []
    for r in parse_zind_csv(csv_path.read_text()):
        img = load_erp(root / r.image, height)
        ev = None if eval_height == height else load_erp(root / r.image, eval_height)
        photos.append(Photo(r.name, img, zind_world_from_cam(r.x_m, r.y_m, r.yaw_deg, r.cam_height_m), ev))
    return photos


def extra_renders(model: Any, photos: Sequence[tuple[np.ndarray, np.ndarray]],
                  names: Sequence[str], params: Any = None, mask: Any = None) -> dict[str, RenderFn]:
    """The renderers of ``names`` beyond "gaussian" for a fitted model and its (image, est world_from_cam), as
    ``panoimager render`` draws them with the run's ``output.photo_blend`` ``params`` (None: the defaults) and
    its ``prior.mask`` (a MaskConfig; None: nothing masked).
    """
    from panoimager_ros.prior.mask import ignore_mask
    from panoimager_ros.splat.photo_blend import model_blender

    out: dict[str, RenderFn] = {}
    if "photos" in names:
        h = photos[0][0].shape[0]
        blender = model_blender(model, photos, params, None if mask is None else ignore_mask(mask, h, 2 * h))
        out["photos"] = lambda pose, height: blender.render(pose, height).image
    return out


def pipeline_fit(preset: str, seed: int, overrides: Sequence[str], renders: Sequence[str] = ("gaussian",)) -> FitFn:
    """A FitFn that runs the whole pipeline (``preset``, ``--set`` overrides) on the photos; ``renders`` beyond
    "gaussian" become FitResult.others, drawn from the photos at the eval height they are asked for.
    """
    def fit(photos: list[Photo]) -> FitResult:
        from panoimager_ros.core.config import make_config
        from panoimager_ros.core.types import Panorama
        from panoimager_ros.pipeline.run import run_pipeline
        from panoimager_ros.splat.erp_render import render_panorama

        cfg = make_config(preset, None, [f"seed={seed}", *overrides], None, None)
        t0 = time.perf_counter()
        res = run_pipeline([Panorama(p.image, float(i), i) for i, p in enumerate(photos)], cfg)
        seconds = time.perf_counter() - t0
        model = res.fit.model

        def render(pose: np.ndarray, height: int) -> np.ndarray:
            return np.asarray(render_panorama(model, pose, height)[0], np.float64)

        info = {"gaussians": int(model.num_gaussians), "warnings": len(res.warnings),
                "regime": res.regime.label.value if res.regime else None}
        est = [np.asarray(m, np.float64) for m in res.prior.pano_world_from_cam]
        full = [(photos[p.index].at_eval(), e) for p, e in zip(res.panoramas, est)]
        ran = res.config if res.config is not None else cfg  # with the rig mask the run set itself
        return FitResult([p.index for p in res.panoramas], est, render, seconds, info,
                         extra_renders(model, full, renders, ran.output.photo_blend, ran.prior.mask))

    return fit


def centre_residual_m(align: Alignment, est: Sequence[np.ndarray], gt: Sequence[np.ndarray]) -> float:
    """RMS distance (GT metres) between the aligned estimated centres and the GT centres."""
    s = align.gt_from_est
    ce = np.array([p[:3, 3] for p in est])
    cg = np.array([p[:3, 3] for p in gt])
    return float(np.sqrt(np.mean(np.sum((s.scale * ce @ np.asarray(s.rotation).T + s.translation - cg) ** 2, 1))))


def judge_view(gt: np.ndarray, render: np.ndarray, nearest: np.ndarray | None, lpips_fn: LpipsFn | None,
               png: Path | None) -> dict[str, Any]:
    """Scores of the render and of the nearest photo (float [0, 1] ERP images; None: no baseline, as at a
    captured view); the side-by-side PNG.
    """
    out: dict[str, Any] = score_view(gt, render, lpips_fn).as_dict("render")
    images, labels = [gt, render], ["GT", "render"]
    if nearest is not None:
        out.update(score_view(gt, nearest, lpips_fn).as_dict("nearest"))
        images, labels = [*images, nearest], [*labels, "nearest photo"]
    if png is not None:
        from panoimager_ros.io.atomic import atomic_write_png

        atomic_write_png(png, side_by_side(images, labels))
        out["png"] = png.name
    return out


def captured_views(train: list[Photo], fr: FitResult, held_out: str, eval_height: int,
                   lpips_fn: LpipsFn | None, out_dir: Path | None) -> list[dict[str, Any]]:
    """Each registered photo of a fit rendered at its estimated pose (the map's own frame, no alignment) and
    judged against itself: set ``zind_captured``, one row per photo and renderer.
    """
    out = []
    for j, est in zip(fr.registered, fr.est):
        view = f"{train[j].name} (fit without {held_out})"
        for name, render_fn in fr.renders().items():
            t0 = time.perf_counter()
            render = render_fn(est, eval_height)
            seconds = time.perf_counter() - t0
            stem = f"zind_captured_{train[j].name}_wo_{held_out}{_suffix(name)}"
            png = None if out_dir is None else out_dir / f"{stem}.png"
            out.append({"set": "zind_captured", "view": view, "render": name, "render_s": seconds,
                        **judge_view(train[j].at_eval(), render, None, lpips_fn, png)})
    return out


def leave_one_out_view(photos: list[Photo], k: int, fit_fn: FitFn, eval_height: int,
                       lpips_fn: LpipsFn | None, out_dir: Path | None, captured: bool = False) -> list[dict[str, Any]]:
    """Fit the photos other than k, render photo k at its GT pose, judge it against the nearest photo: one row
    per renderer of the fit (:meth:`FitResult.renders`); ``captured``: then the fit's :func:`captured_views`.
    """
    train = [p for i, p in enumerate(photos) if i != k]
    target = photos[k].world_from_cam_gt
    row: dict[str, Any] = {"set": "zind", "view": photos[k].name}
    fr = fit_fn(train)
    row.update(fit_s=fr.seconds, registered=len(fr.registered), **fr.info)
    if len(fr.registered) < 2:
        return [{**row, "skipped": f"only {len(fr.registered)} of {len(train)} photos registered"}]
    gt_train = [train[j].world_from_cam_gt for j in fr.registered]
    align = align_orientations_then_centres(fr.est, gt_train)
    near = nearest_index([p.world_from_cam_gt[:3, 3] for p in train], target[:3, 3])
    nearest = reorient_erp(train[near].at_eval(), train[near].world_from_cam_gt, target)
    row.update(nearest=train[near].name,
               nearest_dist_m=float(np.linalg.norm(train[near].world_from_cam_gt[:3, 3] - target[:3, 3])),
               align_scale=float(align.gt_from_est.scale), centre_rms_m=centre_residual_m(align, fr.est, gt_train))
    out = []
    for name, render_fn in fr.renders().items():
        t0 = time.perf_counter()
        render = render_fn(align.est_pose(target), eval_height)
        seconds = time.perf_counter() - t0
        png = None if out_dir is None else out_dir / f"zind_{photos[k].name}{_suffix(name)}.png"
        out.append({**row, "render": name, "render_s": seconds,
                    **judge_view(photos[k].at_eval(), render, nearest, lpips_fn, png)})
    if captured:
        out += captured_views(train, fr, photos[k].name, eval_height, lpips_fn, out_dir)
    return out


def _suffix(render: str) -> str:
    return "" if render == "gaussian" else f"_{render}"


def leave_one_out(photos: list[Photo], fit_fn: FitFn, eval_height: int, margin: float,
                  lpips_fn: LpipsFn | None, out_dir: Path | None,
                  progress: Callable[[dict[str, Any]], None] | None = None, captured: bool = False,
                  ) -> list[dict[str, Any]]:
    """:func:`leave_one_out_view` for every photo inside the others' extent (see :func:`inside_extent`)."""
    centres = np.array([p.world_from_cam_gt[:3, 3] for p in photos])
    picked = [k for k in range(len(photos)) if inside_extent(centres, k, margin)]
    if not picked:
        raise InputError("photos", f"expected at least one centre inside the others' extent (margin {margin} m)")
    rows = []
    for k in picked:
        new = leave_one_out_view(photos, k, fit_fn, eval_height, lpips_fn, out_dir, captured)
        rows += new
        if progress is not None:
            for r in new:
                progress(r)
    return rows


def rendered_rows(rows: Sequence[str], preset: str, height: int, eval_height: int, seed: int,
                  overrides: Sequence[str], lpips_fn: LpipsFn | None, out_dir: Path | None,
                  renders: Sequence[str] = ("gaussian",)) -> list[dict[str, Any]]:
    """The held-out views of bench_jitter's rendered scenes, judged like the real photos (one row per renderer)."""
    import cv2

    from panoimager_ros.eval.bench_jitter import fit_row, novel_poses
    from panoimager_ros.splat.erp_render import render_panorama
    from panoimager_ros.synthetic.scenes import render_scene_erp

    out: list[dict[str, Any]] = []
    for name in rows:
        fit = fit_row(name, preset, height, "classical", seed, list(overrides))
        if isinstance(fit, str):
            out.append({"set": name, "view": "-", "skipped": fit})
            continue
        gts = [p.world_from_cam_gt for p in fit.capture.panoramas]
        inputs = [cv2.resize(p.image, (2 * eval_height, eval_height), interpolation=cv2.INTER_AREA) / 255.0
                  for p in fit.capture.panoramas]
        model = fit.result.fit.model
        ran = fit.result.config if fit.result.config is not None else fit.cfg  # with a rig mask the run set itself
        fns: dict[str, RenderFn] = {
            "gaussian": lambda pose, h, m=model: np.asarray(render_panorama(m, pose, h)[0]),
            **extra_renders(model, [(p.image, e) for p, e in zip(fit.result.panoramas, fit.est)], renders,
                            ran.output.photo_blend, ran.prior.mask)}
        yaw, trans = novel_poses(fit.capture, seed)
        for kind, poses in (("yaw", yaw), ("trans", trans)):
            for j, pose in enumerate(poses):
                gt = render_scene_erp(fit.capture.scene, pose, eval_height, 2 * eval_height, 2)[0] / 255.0
                near = nearest_index([g[:3, 3] for g in gts], pose[:3, 3])
                nearest = reorient_erp(inputs[near], gts[near], pose)
                for rname, fn in fns.items():
                    t0 = time.perf_counter()
                    rgb = np.clip(fn(fit.align.est_pose(pose), eval_height), 0, 1)
                    png = None if out_dir is None else out_dir / f"{name}_{kind}{j}{_suffix(rname)}.png"
                    out.append({"set": name, "view": f"{kind}{j}", "render": rname,
                                "render_s": time.perf_counter() - t0, "fit_s": fit.t_pipe,
                                "ate_m": fit.traj.get("ate_rmse_m"), "nearest": f"input {near}",
                                "nearest_dist_m": float(np.linalg.norm(gts[near][:3, 3] - pose[:3, 3])),
                                **judge_view(gt, rgb, nearest, lpips_fn, png)})
    return out


def _f(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def table(rows: Sequence[dict[str, Any]], preset: str) -> str:
    """Markdown table of the views, then the mean of each set."""
    head = ("| set | view | render | preset | PSNR dB | SSIM | ZNCC | LPIPS | nearest PSNR | nearest SSIM | "
            "nearest ZNCC | nearest LPIPS | PSNR gain dB | nearest m | fit s |")
    lines = [head, "|---|---|---|---|" + "---:|" * 11]
    keys = ("render_psnr", "render_ssim", "render_zncc", "render_lpips", "nearest_psnr", "nearest_ssim",
            "nearest_zncc", "nearest_lpips")
    fmts = (".2f", ".3f", ".3f", ".3f", ".2f", ".3f", ".3f", ".3f")

    def line(r: dict[str, Any], label: str) -> str:
        cells = [_f(r.get(k), f) for k, f in zip(keys, fmts)]
        psnr, base = r.get("render_psnr"), r.get("nearest_psnr")
        gain = None if psnr is None or base is None else psnr - base
        return (f"| {r['set']} | {label} | {r.get('render', 'gaussian')} | {preset} | " + " | ".join(cells) +
                f" | {_f(gain, '+.2f')} | {_f(r.get('nearest_dist_m'), '.2f')} | {_f(r.get('fit_s'), '.0f')} |")

    for r in rows:
        lines.append(f"| {r['set']} | {r['view']} | – | {preset} | skipped: {r['skipped']} |" + " |" * 10
                     if "skipped" in r else line(r, r["view"]))
    for s, rn in dict.fromkeys((r["set"], r.get("render", "gaussian")) for r in rows):
        done = [r for r in rows if r["set"] == s and r.get("render", "gaussian") == rn and "skipped" not in r]
        if len(done) > 1:
            mean = {k: (float(np.mean([r[k] for r in done])) if all(r.get(k) is not None for r in done) else None)
                    for k in (*keys, "nearest_dist_m")}
            lines.append(line({"set": s, "render": rn, **mean}, f"**mean of {len(done)}**"))
    return "\n".join(lines)


def _check_output(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(str(out), "expected a new or empty folder (files there are never replaced)")
    out.mkdir(parents=True, exist_ok=True)


def main(argv: list[str] | None = None) -> int:
    """Run both benchmarks and write OUT/results.{json,md} and the side-by-side PNGs."""
    from panoimager_ros.eval.bench_real import ZIND_DIR
    from panoimager_ros.eval.eval_views import lpips_function

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, required=True, help="folder for results and PNGs")
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[3] / "shared" / "data")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--height", type=int, default=512, help="refine input height (width = 2 H)")
    ap.add_argument("--eval-height", type=int, default=512, help="ERP height of the real comparisons")
    ap.add_argument("--rendered-eval-height", type=int, default=256, help="ERP height of the rendered comparisons")
    ap.add_argument("--margin", type=float, default=0.1, help="metres the others' extent is grown by")
    ap.add_argument("--rows", nargs="*", default=list(DEFAULT_ROWS), help="bench_jitter rows (none: real only)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--render", nargs="+", default=["gaussian"], choices=RENDERS,
                    help="renderers judged on the same fits (gaussian always; photos: splat.photo_blend)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--captured", action="store_true",
                    help="also render each fit's registered photos at their estimated poses (set zind_captured)")
    args = ap.parse_args(argv)
    try:
        return _run(args, lpips_function, ZIND_DIR)
    except PanoImagerError as exc:
        print(f"bench_novel_real: error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, lpips_function: Callable[[], tuple[LpipsFn | None, str | None]],
         zind_dir: str) -> int:
    _check_output(args.output)
    lpips_fn, why = lpips_function()
    meta: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()}, "lpips": why or "AlexNet LPIPS",
                            "load_start": os.getloadavg()}
    rows: list[dict[str, Any]] = []

    def save(new: Sequence[dict[str, Any]] = ()) -> None:
        for r in new:
            rows.append(r)
            print(table([r], args.preset).splitlines()[-1], file=sys.stderr, flush=True)
        (args.output / "results.json").write_text(json.dumps({**meta, "rows": rows}, indent=1, default=str))

    root = args.data / zind_dir
    if root.is_dir():
        photos = load_zind(root, args.height, args.eval_height)
        fit_fn = pipeline_fit(args.preset, args.seed, args.overrides, args.render)
        leave_one_out(photos, fit_fn, args.eval_height, args.margin, lpips_fn, args.output, lambda r: save([r]),
                      args.captured)
    else:
        save([{"set": "zind", "view": "-", "skipped": f"{root} absent"}])
    for name in args.rows:
        save(rendered_rows([name], args.preset, args.height, args.rendered_eval_height, args.seed, args.overrides,
                           lpips_fn, args.output, args.render))
    meta["load_end"] = os.getloadavg()
    save()
    load = " -> ".join("/".join(f"{x:.1f}" for x in meta[k]) for k in ("load_start", "load_end"))
    text = table(rows, args.preset) + f"\n\n{meta['lpips']}; load (1/5/15 min) {load}\n"
    (args.output / "results.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

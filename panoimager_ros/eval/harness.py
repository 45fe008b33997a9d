"""``panoimager bench``: run the ground-truth scenes through the pipeline and tabulate the metrics.

For every scene (``rotation``, ``line``, ``orbit``: the procedural room; ``mesh``: the Bitterli
living room on an orbit, only when ``../shared/data`` holds it) and every ``--prior``, one
pipeline run with the chosen preset is evaluated by :func:`evaluate_capture` (metric keys:
:mod:`panoimager_ros.eval.evaluate`). ``--ablation`` adds the paper's columns (L_c+L_d,
+L_g, +L_a, all, w/o completion); ``--colmap`` adds a pycolmap SfM baseline row per scene
(``eval/colmap_baseline.py``, when importable).

Output folder: ``metrics.json`` (rows, notes, arguments), ``metrics.md`` (the tables of
:func:`metrics_table_markdown`), ``traj/<tag>_{est,gt}.tum`` (``evo_ape tum <tag>_gt.tum
<tag>_est.tum -as`` recomputes the ATE), ``plots/<tag>_{traj,heldout_err,visible_err}.png``.
Timings are wall seconds per stage; ``peak_rss_mib`` is the process's peak resident memory so
far (``resource.getrusage`` ru_maxrss, so it never decreases across the runs of one bench).
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import ProgressCallback
from panoimager_ros.eval.eval_views import GaussianRenderer, LpipsFn, held_out_views, lpips_function
from panoimager_ros.eval.evaluate import ROTATION_SPREAD_M, EvalOptions, evaluate_result, trajectory_metrics
from panoimager_ros.eval.metrics import rotation_error_deg
from panoimager_ros.synthetic.trajectories import TrajectoryKind

ABLATIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Lc+Ld", ("splat.switches.use_l_g=false", "splat.switches.use_l_a=false")),
    ("Lc+Ld+Lg", ("splat.switches.use_l_a=false",)),
    ("Lc+Ld+La", ("splat.switches.use_l_g=false",)),
    ("all", ()),
    ("w/o completion", ("splat.switches.use_synthetic=false", "completion.backend=none")),
)  # the paper's ablation columns: (variant name, config overrides on top of the user's)
PROCEDURAL_SCENES = ("rotation", "line", "orbit")
MESH_TRAJECTORY = TrajectoryKind.ORBIT  # trajectory of the "mesh" scene


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports ru_maxrss in KiB)."""
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(kib) / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)


def evaluate_capture(capture: Any, cfg: Any, progress: ProgressCallback | None = None,
                     out_dir: Path | None = None, tag: str | None = None, views: Sequence[Any] | None = None,
                     opts: EvalOptions | None = None, lpips_fn: LpipsFn | None = None) -> dict[str, Any]:
    """One pipeline run on a SceneCapture plus every metric; returns the row (see evaluate.py)."""
    from panoimager_ros.pipeline.run import run_pipeline

    tag = tag or f"{capture.name}_{cfg.prior.kind.value}"
    t0 = time.perf_counter()
    result = run_pipeline(capture.panoramas, cfg, progress=progress)
    t_pipe = time.perf_counter() - t0
    if progress:
        progress("eval", 0.0, f"evaluating {tag}")
    row = evaluate_result(capture, result, cfg, GaussianRenderer(result.fit.model, cfg.splat.background),
                          views=views, opts=opts, lpips_fn=lpips_fn, out_dir=out_dir, tag=tag)
    t_eval = time.perf_counter() - t0 - t_pipe
    if progress:
        progress("eval", 1.0, f"{tag} evaluated in {t_eval:.1f}s")
    row.update({f"t_{k}_s": float(v) for k, v in result.timings.items()})
    row.update(t_pipeline_s=t_pipe, t_eval_s=t_eval, peak_rss_mib=peak_rss_mib(),
               num_gaussians=int(result.fit.model.num_gaussians), num_warnings=len(result.warnings),
               prior_degenerate=result.prior.diagnostics.degenerate)
    return row


def make_scene(name: str, num_panos: int, height: int, seed: int) -> tuple[Any | None, str | None]:
    """(SceneCapture, None), or (None, why) for a mesh scene that is not present here."""
    from panoimager_ros.synthetic.scenes import make_capture

    if name in PROCEDURAL_SCENES:
        return make_capture(TrajectoryKind(name), num_panos, height, seed), None
    if name == "mesh":
        from panoimager_ros.synthetic.mesh_scene import DEFAULT_ROOT, make_mesh_capture, mesh_scene_available

        if not mesh_scene_available():
            return None, f"mesh scene skipped: {DEFAULT_ROOT} (or trimesh/embreex) not available"
        return make_mesh_capture(MESH_TRAJECTORY, num_panos, height, seed), None
    raise InputError("--scenes", f"expected rotation, line, orbit or mesh, got {name!r}")


def variants(ablation: bool) -> list[tuple[str, tuple[str, ...]]]:
    """The configurations to run per (scene, prior): 'all' alone, or every ablation column."""
    return list(ABLATIONS) if ablation else [("all", ())]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_").lower()


def colmap_row(capture: Any, out_dir: Path, progress: ProgressCallback | None) -> tuple[dict | None, str]:
    """The pycolmap baseline row of a scene (trajectory metrics over its registered panoramas), or (None, why)."""
    try:
        from panoimager_ros.eval.colmap_baseline import run_colmap_baseline
    except ImportError as exc:
        return None, f"COLMAP baseline skipped: panoimager_ros.eval.colmap_baseline not importable ({exc})"
    if progress:
        progress("colmap", 0.0, f"pycolmap baseline on {capture.name}")
    try:
        res = run_colmap_baseline(capture.panoramas, workdir=out_dir / "colmap" / capture.name)
    except Exception as exc:  # noqa: BLE001 - a failing baseline is a table note, not a crash
        return None, f"COLMAP baseline failed on {capture.name}: {type(exc).__name__}: {exc}"
    row: dict[str, Any] = {"registered_fraction": res.registered_fraction, "num_points3d": res.num_points3d,
                           "t_pipeline_s": res.time_s}
    pairs = [(e, p.world_from_cam_gt) for e, p in zip(res.world_from_cam, capture.panoramas) if e is not None]
    est, gt = [e for e, _ in pairs], [g for _, g in pairs]
    if len(pairs) >= 3:
        row.update(trajectory_metrics(est, gt, _centre_spread(gt) < ROTATION_SPREAD_M)[0])
    elif len(pairs) == 2:  # the relative rotation is still gauge free
        row["rot_err_deg"] = float(rotation_error_deg(est, gt)[0])
    if progress:
        progress("colmap", 1.0, f"registered {res.registered_fraction:.0%}")
    why = res.error or (f"{len(pairs)} panoramas registered (< 3: no Sim(3) metrics)" if len(pairs) < 3 else "ok")
    return row, f"COLMAP baseline on {capture.name} ({res.mode.value}): {why}"


def _centre_spread(poses: Sequence[Any]) -> float:
    import numpy as np

    c = np.array([np.asarray(p)[:3, 3] for p in poses])
    return float(np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, axis=1))))


def _run_one(capture: Any, args: argparse.Namespace, prior: str, variant: tuple[str, tuple[str, ...]],
             views: Any, lpips_fn: LpipsFn | None, progress: ProgressCallback) -> dict[str, Any]:
    from panoimager_ros.core.config import make_config

    name, extra = variant
    cfg = make_config(args.preset, None, list(args.overrides) + list(extra), prior, None)
    tag = _slug(f"{capture.name}_{prior}_{name}")
    base = {"scene": capture.name, "prior": prior, "variant": name, "method": "panoimager", "tag": tag}
    try:
        return {**base, **evaluate_capture(capture, cfg, progress, Path(args.output), tag, views, lpips_fn=lpips_fn)}
    except Exception as exc:  # noqa: BLE001 - one failing run must not lose the others
        traceback.print_exc(file=sys.stderr)
        return {**base, "error": f"{type(exc).__name__}: {exc}"}


def run_bench(args: argparse.Namespace, progress: ProgressCallback | None = None) -> list[dict[str, Any]]:
    """The ``bench`` subcommand (arguments of cli._bench_parser); returns the metric rows."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.progress import ProgressPrinter
    from panoimager_ros.io.atomic import atomic_write_json, atomic_write_text, ensure_writable_dir

    out = ensure_writable_dir(Path(args.output), "bench output directory")
    report = progress or ProgressPrinter()
    base_cfg = make_config(args.preset, None, list(args.overrides), None, None)
    lpips_fn, note = lpips_function()
    notes = [note] if note else []
    rows: list[dict[str, Any]] = []
    plan = [(s, p, v) for s in args.scenes for p in args.prior for v in variants(args.ablation)]
    done = 0
    for scene in args.scenes:
        capture, why = make_scene(scene, base_cfg.num_panoramas, args.height, base_cfg.seed)
        if capture is None:
            notes.append(str(why))
            done += sum(1 for s, _, _ in plan if s == scene)
            continue
        views = held_out_views(capture, base_cfg.charts)
        for prior in args.prior:
            for variant in variants(args.ablation):
                report("bench", done / len(plan), f"run {done + 1}/{len(plan)}: {scene} {prior} {variant[0]}")
                rows.append(_run_one(capture, args, prior, variant, views, lpips_fn, report))
                done += 1
                _write(out, rows, notes, args, atomic_write_json, atomic_write_text)
        if getattr(args, "colmap", False):
            row, msg = colmap_row(capture, out, report)
            notes.append(msg)
            if row is not None:
                rows.append({"scene": capture.name, "prior": "-", "variant": "colmap", "method": "colmap", **row})
    notes += [f"{r['tag']}: {r['error']}" for r in rows if "error" in r]
    report("bench", 1.0, f"{len(rows)} rows")
    _write(out, rows, notes, args, atomic_write_json, atomic_write_text)
    print(metrics_table_markdown(rows, notes))
    print(f"bench: metrics in {out / 'metrics.md'} and {out / 'metrics.json'}")
    return rows


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _write(out: Path, rows: list[dict[str, Any]], notes: list[str], args: argparse.Namespace,
           write_json: Callable[..., Any], write_text: Callable[..., Any]) -> None:
    from panoimager_ros.io.outputs import software_versions

    clean = [{k: _finite(v) for k, v in r.items()} for r in rows]
    arg_dict = {k: v for k, v in vars(args).items() if k != "func"}
    write_json(out / "metrics.json", {"rows": clean, "notes": notes, "args": arg_dict, "versions": software_versions()})
    write_text(out / "metrics.md", metrics_table_markdown(rows, notes))


Column = tuple[str, str, str]  # (header, row key, format spec)
TABLES: tuple[tuple[str, tuple[Column, ...]], ...] = (
    ("Trajectory and depth", (
        ("rot° ", "rot_err_deg", ".2f"), ("ATE m", "ate_rmse_m", ".3f"), ("s", "ate_scale", ".3f"),
        ("RPE m", "rpe_trans_m", ".3f"), ("RPE°", "rpe_rot_deg", ".2f"), ("AbsRel", "depth_abs_rel", ".3f"),
        ("δ<1.25", "depth_delta1", ".3f"), ("conf", "depth_conf_frac", ".2f"),
        ("render AbsRel", "render_depth_abs_rel", ".3f"), ("render δ", "render_depth_delta1", ".3f"))),
    ("Appearance", (
        ("vis PSNR", "vis_psnr", ".2f"), ("vis SSIM", "vis_ssim", ".3f"), ("vis LPIPS", "vis_lpips", ".3f"),
        ("HO PSNR", "ho_psnr", ".2f"), ("HO SSIM", "ho_ssim", ".3f"), ("HO LPIPS", "ho_lpips", ".3f"),
        ("HO cov", "ho_coverage_mean", ".2f"), ("NV n", "nv_count", "d"), ("NV PSNR", "nv_psnr", ".2f"),
        ("NV SSIM", "nv_ssim", ".3f"), ("NV LPIPS", "nv_lpips", ".3f"))),
    ("Geometry proxies and cost", (
        ("E_reproj m", "e_reproj_m", ".3f"), ("NV E_reproj m", "nv_e_reproj_m", ".3f"),
        ("FS-IoU", "free_iou", ".3f"), ("prior s", "t_prior_s", ".1f"), ("completion s", "t_completion_s", ".1f"),
        ("splat s", "t_splat_s", ".1f"), ("eval s", "t_eval_s", ".1f"), ("total s", "t_pipeline_s", ".1f"),
        ("peak MiB", "peak_rss_mib", ".0f"), ("Gaussians", "num_gaussians", "d"),
        ("registered", "registered_fraction", ".2f"))),
)


def _cell(row: dict[str, Any], key: str, fmt: str) -> str:
    v = row.get(key)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    try:
        return format(v, fmt)
    except (TypeError, ValueError):
        return str(v)


def metrics_table_markdown(rows: Sequence[dict[str, Any]], notes: Sequence[str] = ()) -> str:
    """Markdown tables of the rows (one per TABLES entry, an ablation table when variants ran), then notes."""
    lines: list[str] = []
    for title, cols in TABLES:
        lines += [f"### {title}", "", "| scene | prior | variant | " + " | ".join(c[0] for c in cols) + " |",
                  "|---|---|---|" + "---:|" * len(cols)]
        for r in rows:
            cells = [_cell(r, k, f) for _, k, f in cols]
            lines.append(f"| {r.get('scene', '?')} | {r.get('prior', '?')} | {r.get('variant', '?')} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    lines += ablation_table(rows)
    if notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def ablation_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The paper's ablation layout: per (scene, prior), visible / held-out 'PSNR / SSIM / LPIPS' per variant."""
    names = [n for n, _ in ABLATIONS if any(r.get("variant") == n for r in rows)]
    if len(names) < 2:
        return []
    out = []
    for label, pre in (("visible", "vis"), ("held-out", "ho")):
        out += [f"### Ablation ({label} PSNR / SSIM / LPIPS)", "", "| scene | prior | " + " | ".join(names) + " |",
                "|---|---|" + "---|" * len(names)]
        keys = sorted({(r["scene"], r["prior"]) for r in rows if r.get("variant") in names})
        for scene, prior in keys:
            cells = []
            for n in names:
                r = next((x for x in rows if (x.get("scene"), x.get("prior"), x.get("variant")) == (scene, prior, n)),
                         {})
                cells.append(" / ".join(_cell(r, f"{pre}_{m}", f) for m, f in (("psnr", ".2f"), ("ssim", ".3f"),
                                                                                ("lpips", ".3f"))))
            out.append(f"| {scene} | {prior} | " + " | ".join(cells) + " |")
        out.append("")
    return out

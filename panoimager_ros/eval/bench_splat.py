"""Small Ω4 tuning benchmark: one pipeline run on a ground-truth scene, splat metrics only.

``python -m panoimager_ros.eval.bench_splat --scene orbit --prior oracle --preset default [--set k=v ...]``

Prints, per configuration (and per seed with ``--seeds``): captured-view PSNR / SSIM (every input
chart rendered at its prior pose vs the chart image), held-out PSNR / SSIM (pinhole FoV-90 views at
``capture.held_out`` poses, several directions each, vs ground-truth renders), iterations/s (wall and
per CPU second), the views rendered and why the fit stopped (``splat.views_per_step``,
``splat.convergence``; the ``--json`` rows also hold the epoch mean losses), the fit's wall time, the
pipeline's wall and CPU time, peak RSS and the Gaussian count. ``--ablation`` runs the columns
L_c+L_d, +L_g, +L_a, all and w/o completion. Held-out poses are in the ground-truth world, so the
numbers mean something only for a prior whose world is the ground truth (``oracle``).

Not the full harness (``panoimager bench``): no alignment, no LPIPS, no plots.
Captures, held-out ground truth and (``--reuse-stages``) stages are cached as ``.npz`` (no pickles,
eval/npz_cache.py) in ``$XDG_CACHE_HOME/panoimager/bench_splat`` (or ``$BENCH_SPLAT_CACHE``), a
folder created private (0700). ``--reuse-stages`` caches charts / prior / completion on disk (tuning only: the
fit is then called directly, the stage timings are those recorded when the cache was written). On a shared, loaded
machine use ``--threads 1``: two intra-op threads on oversubscribed cores ran ~7x slower per step
than one, and "fit CPU ms/step" with one thread is then the best proxy for the idle cost.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import resource
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from panoimager_ros.core.presets import Preset
from panoimager_ros.eval import npz_cache
from panoimager_ros.eval.metrics import psnr, ssim
from panoimager_ros.eval.seed_stats import markdown_table, paired_summary
from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations
from panoimager_ros.geometry.se3 import invert_pose, make_pose

ABLATION_COLUMNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Lc+Ld", ("splat.switches.use_l_g=false", "splat.switches.use_l_a=false")),
    ("+Lg", ("splat.switches.use_l_a=false",)),
    ("+La", ("splat.switches.use_l_g=false",)),
    ("all", ()),
    ("w/o completion", ("completion.backend=none",)),
)  # (column name, overrides on top of the user's --set)
HELD_OUT_DIRECTIONS = (0, 2, 4, 6, 9, 14)  # RINGS chart indices: 4 equator, one up, one down (per pose)
CACHE_NAME = "bench_splat"  # folder under $XDG_CACHE_HOME/panoimager ($BENCH_SPLAT_CACHE overrides it)


def cache_dir() -> Path:
    """The private (0700) cache folder of captures, held-out ground truth and stages."""
    return npz_cache.cache_dir(CACHE_NAME, "BENCH_SPLAT_CACHE")


def _capture(scene: str, num_panos: int, height: int, seed: int) -> Any:
    """The SceneCapture (cached on disk: rendering 1024x512 panoramas takes a while)."""
    from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture

    path = cache_dir() / f"{scene}_{num_panos}_{height}_{seed}.npz"
    if path.exists():
        return npz_cache.load(path)
    cap = make_capture(TrajectoryKind[scene.upper()], num_panos, height, seed)
    npz_cache.save(path, cap)
    return cap


def _held_out_gt(capture: Any, size: int, key: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(cam_from_world, K, GT rgb uint8) per held-out pose x direction, cached like the capture."""
    from panoimager_ros.synthetic.scenes import render_scene_pinhole

    path = cache_dir() / f"{key}_heldout_{size}.npz"
    if path.exists():
        return npz_cache.load(path)
    ccfg = ChartConfig(size=size)
    rots, k = chart_rotations(ccfg), chart_intrinsics(ccfg)
    out = []
    for pose in capture.held_out:
        for d in HELD_OUT_DIRECTIONS:
            cam = invert_pose(np.asarray(pose, np.float64) @ make_pose(rots[d], np.zeros(3)))
            rgb, _ = render_scene_pinhole(capture.scene, cam, k, size, size, 2)
            out.append((cam, k, rgb))
    npz_cache.save(path, out)
    return out


def _render(model: Any, cam: np.ndarray, k: np.ndarray, size: int, bg: Sequence[float]) -> np.ndarray:
    """Model render (h, w, 3) float in [0, 1]."""
    from panoimager_ros.splat.rasterize import render

    m = model
    with torch.no_grad():
        out = render(m.means, m.quats_normalized, m.scales, m.opacities, m.colors,
                     torch.as_tensor(cam, dtype=torch.float32), torch.as_tensor(k, dtype=torch.float32),
                     size, size, background=torch.as_tensor(list(bg), dtype=torch.float32))
    return out.rgb.clamp(0, 1).numpy().astype(np.float64)


def _scores(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """Mean per-view PSNR and SSIM of (render in [0, 1], GT uint8) pairs."""
    ps = [psnr(r, g.astype(np.float64) / 255.0, data_range=1.0) for r, g in pairs]
    ss = [ssim(r, g.astype(np.float64) / 255.0, data_range=1.0) for r, g in pairs]
    return float(np.mean(ps)), float(np.mean(ss))


def evaluate(capture: Any, result: Any, cfg: Any, key: str, heldout_size: int) -> dict[str, float]:
    """Splat metrics of one run: captured-view and held-out PSNR / SSIM."""
    model, bg = result.fit.model, cfg.splat.background
    cap_pairs = [(_render(model, g.cam_from_world, g.K, c.image.shape[0], bg), c.image)
                 for c, g in zip(result.charts, result.prior.charts)]
    held = _held_out_gt(capture, heldout_size, key)
    held_pairs = [(_render(model, cam, k, heldout_size, bg), rgb) for cam, k, rgb in held]
    cp, cs = _scores(cap_pairs)
    hp, hs = _scores(held_pairs)
    return {"captured_psnr": cp, "captured_ssim": cs, "heldout_psnr": hp, "heldout_ssim": hs,
            "off_surface_5cm": off_surface_fraction(capture.scene, model.means.detach().cpu().numpy())}


def off_surface_fraction(scene: Any, means: np.ndarray, tol_m: float = 0.05) -> float | None:
    """Fraction of Gaussian centres (N, 3) farther than tol_m from every surface of a procedural room
    (None for scenes without ``clearances``, e.g. meshes). Only meaningful in the ground-truth world.
    """
    if not hasattr(scene, "clearances") or len(means) == 0:
        return None
    return float((np.abs(scene.clearances(means)) > tol_m).mean())


def _stages_then_fit(capture: Any, cfg: Any, key: str, progress: Any) -> tuple[Any, float, float]:
    """Tuning shortcut: charts, prior and completion from a disk cache (keyed by their config), then
    ``fit_gaussians``; returns (PipelineResult, CPU seconds of the stages when they were computed, of the fit).
    """
    import hashlib

    from panoimager_ros.core.config_tree import flatten
    from panoimager_ros.core.types import CancelToken
    from panoimager_ros.geometry.charts import decompose
    from panoimager_ros.pipeline import run as P
    from panoimager_ros.pipeline import stages as S
    from panoimager_ros.splat.train import fit_gaussians

    stage_cfg = {k: v for k, v in flatten(cfg).items() if not k.startswith(("splat.", "output."))}
    stage_cfg["use_synthetic"] = cfg.splat.switches.use_synthetic
    digest = hashlib.sha1(repr(sorted(stage_cfg.items())).encode()).hexdigest()[:12]
    path = cache_dir() / f"{key}_stages_{digest}.npz"
    progress = progress or P._noop_progress
    if path.exists():
        panos, charts, prior, completion, timings, cpu = npz_cache.load(path)
    else:
        c0 = time.process_time()
        panos = P.prepare_panoramas(capture.panoramas, cfg.max_pano_height)
        charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
        timings = {}
        panos, charts, prior = S.prior_stage(panos, charts, cfg, progress, timings, [])
        completion = S.run_completion_stage(panos, charts, prior, cfg, progress, CancelToken(), timings)
        cpu = time.process_time() - c0
        npz_cache.save(path, (panos, charts, prior, completion, timings, cpu))
    t0, c0 = time.perf_counter(), time.process_time()
    fit = fit_gaussians(S.train_views(charts, prior, completion), cfg.splat,
                        progress=None if progress is P._noop_progress else progress)
    timings = {**timings, "splat": time.perf_counter() - t0}
    return P.PipelineResult(panos, charts, prior, completion, fit, timings, []), cpu, time.process_time() - c0


def _progress(stage: str, fraction: float, message: str) -> None:
    print(f"  {time.strftime('%H:%M:%S')} {stage} {fraction:.2f} {message}", flush=True)


def run_one(capture: Any, args: argparse.Namespace, overrides: Sequence[str]) -> dict[str, Any]:
    """One pipeline run with ``overrides`` and its metrics, timings and counts."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.pipeline.run import run_pipeline

    cfg = make_config(args.preset, prior=args.prior, overrides=list(overrides))
    progress = _progress if args.verbose else None
    key = f"{args.scene}_{args.num_panos}_{args.height}_{args.seed}"
    c0, t0 = time.process_time(), time.perf_counter()
    if args.reuse_stages:  # wall / CPU of the stages as recorded when they were computed, plus this fit
        result, stages_cpu, fit_cpu = _stages_then_fit(capture, cfg, key, progress)
        wall, cpu = sum(result.timings.values()), stages_cpu + fit_cpu
    else:
        result = run_pipeline(capture.panoramas, cfg, progress=progress)
        wall, cpu, fit_cpu = time.perf_counter() - t0, time.process_time() - c0, float("nan")
    diag = result.fit.diagnostics
    steps = max(int(diag["steps_run"]), 1)
    row: dict[str, Any] = evaluate(capture, result, cfg, key, args.heldout_size or cfg.charts.size)
    splat_wall = result.timings.get("splat", 0.0)
    row.update(pipeline_wall_s=wall, pipeline_cpu_s=cpu, splat_wall_s=splat_wall, splat_cpu_s=fit_cpu,
               cpu_ms_per_step=1000.0 * fit_cpu / steps,
               it_per_s=steps / max(diag["timings"]["train_s"], 1e-9), steps=steps,
               views_rendered=int(diag.get("views_rendered", steps)), stop_reason=str(diag["stop_reason"]),
               epoch_losses=[round(float(x), 6) for x in diag.get("epoch_losses", [])],
               n_gaussians=int(result.fit.model.num_gaussians), n_views=int(diag["n_views"]),
               stage_wall_s={k: round(v, 1) for k, v in result.timings.items()}, densify=diag["densify"],
               peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    return row


def parse_columns(specs: Sequence[str]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``"NAME:k=v k2=v2"`` -> (NAME, ("k=v", "k2=v2")); raises InputError naming a malformed spec."""
    from panoimager_ros.core.errors import InputError

    out = []
    for spec in specs:
        name, sep, rest = spec.partition(":")
        overrides = tuple(rest.split())
        if not sep or not name.strip() or not all("=" in o for o in overrides):
            raise InputError("--column", f"NAME:KEY=VALUE[ KEY=VALUE...], got {spec!r}")
        out.append((name.strip(), overrides))
    return tuple(out)


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.3f}"


def _print_row(name: str, row: dict[str, Any]) -> None:
    print(f"[{name}] captured PSNR {row['captured_psnr']:.2f} dB SSIM {row['captured_ssim']:.4f} | held-out PSNR "
          f"{row['heldout_psnr']:.2f} dB SSIM {row['heldout_ssim']:.4f} | off-surface "
          f"{_fmt(row.get('off_surface_5cm'))} | {row['it_per_s']:.2f} it/s "
          f"({row['steps']} steps, {row['views_rendered']} views, {row['stop_reason']}) | "
          f"fit {row['splat_wall_s']:.1f} s wall | pipeline {row['pipeline_wall_s']:.0f} s wall, "
          f"{row['pipeline_cpu_s']:.0f} s CPU "
          f"| fit CPU {row['cpu_ms_per_step']:.0f} ms/step | stages {row['stage_wall_s']} | "
          f"{row['n_gaussians']} Gaussians, {row['n_views']} views | "
          f"peak RSS {row['peak_rss_mib']:.0f} MiB | densify {row['densify']}", flush=True)


def _table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    lines = ["| column | captured PSNR | captured SSIM | held-out PSNR | held-out SSIM | Gaussians |",
             "|---|---|---|---|---|---|"]
    for name, r in rows:
        lines.append(f"| {name} | {r['captured_psnr']:.2f} | {r['captured_ssim']:.4f} | {r['heldout_psnr']:.2f} | "
                     f"{r['heldout_ssim']:.4f} | {r['n_gaussians']} |")
    return "\n".join(lines)


METRICS = ("captured_psnr", "captured_ssim", "heldout_psnr", "heldout_ssim", "off_surface_5cm")


def _seed_table(summary: dict[str, dict[str, Any]], baseline: str) -> str:
    labels = {"captured_psnr": "captured PSNR", "captured_ssim": "captured SSIM", "heldout_psnr": "held-out PSNR",
              "heldout_ssim": "held-out SSIM", "off_surface_5cm": "Gaussians > 5 cm off surface"}
    return markdown_table(summary, baseline, METRICS, ("captured_psnr", "heldout_psnr"), labels)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the splat tuning benchmark (columns, seeds) and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="orbit", choices=["orbit", "line", "rotation"])
    ap.add_argument("--prior", default="oracle")
    ap.add_argument("--preset", default=Preset.DEFAULT.value, choices=[p.value for p in Preset])
    ap.add_argument("--set", dest="sets", action="append", default=[], help="dotted config override k=v")
    ap.add_argument("--ablation", action="store_true", help="run the ablation columns")
    ap.add_argument("--column", dest="columns", action="append", default=[], metavar="NAME:KEY=V[ KEY=V...]",
                    help="a custom column (repeatable; replaces the default/ablation columns): its name, a colon, "
                         "then space-separated overrides; the first column is the paired baseline")
    ap.add_argument("--num-panos", type=int, default=4)
    ap.add_argument("--height", type=int, default=512, help="input panorama height (width = 2 x height)")
    ap.add_argument("--seed", type=int, default=0, help="scene seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="pipeline seeds (config `seed`: init sampling, view order, condition dropout); "
                         "with several, mean ± std per column and the paired difference to the first column")
    ap.add_argument("--heldout-size", type=int, default=0, help="held-out view size (0 = the preset's chart size)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reuse-stages", action="store_true",
                    help="tuning: cache charts / prior / completion on disk and call fit_gaussians directly")
    ap.add_argument("--verbose", action="store_true", help="print stage progress")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    capture = _capture(args.scene, args.num_panos, args.height, args.seed)
    columns = parse_columns(args.columns) if args.columns else ABLATION_COLUMNS if args.ablation else (("all", ()),)
    rows: list[tuple[str, int, dict[str, Any]]] = []
    for seed in args.seeds:
        for name, extra in columns:
            row = run_one(capture, args, [*args.sets, f"seed={seed}", *extra])
            _print_row(f"{name}, seed {seed}", row)
            rows.append((name, seed, row))
    if args.ablation:
        print(_table([(f"{n} (seed {s})", r) for n, s, r in rows]))
    summary = paired_summary(rows, columns[0][0], METRICS) if len(args.seeds) > 1 else None
    if summary is not None:
        print(_seed_table(summary, columns[0][0]))
    if args.json is not None:
        args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, "summary": summary,
                                         "rows": [{"column": n, "seed": sd, **r} for n, sd, r in rows]},
                                        indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

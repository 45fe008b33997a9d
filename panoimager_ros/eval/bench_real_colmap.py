"""Real photographs: the classical prior against pycolmap on the same images, in one run.

    OPENBLAS_NUM_THREADS=1 python -m panoimager_ros.eval.bench_real_colmap --data ../shared/data

For ZInD (poses annotated) and Chester (no poses), at 1024x512: registered panoramas, the largest
and median relative-rotation error over the registered pairs and the largest translation-direction
error (ZInD), and the wall time, for ``ours`` (``ClassicalPrior`` at its defaults on the ``fast``
preset's 96 px charts), pycolmap with our 18 charts as a rig (``charts``) and pycolmap's own 12
virtual cameras (``panorama``). Without ground truth (Chester) the relative rotations of the pairs
that both ours and pycolmap register are compared (``vs colmap``): a wrongly placed panorama shows
up there. A missing data folder or a missing pycolmap is reported and skipped.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import InputError, PanoImagerError
from panoimager_ros.core.types import Panorama
from panoimager_ros.eval.bench_real import (
    CHESTER_DIR,
    ZIND_DIR,
    load_erp,
    md_table,
    parse_zind_csv,
    run_prior,
    translation_direction_error_deg,
    zind_world_from_cam,
)
from panoimager_ros.eval.metrics import rotation_error_deg
from panoimager_ros.prior.classical_config import ClassicalConfig

HEADER = ["set", "method", "registered", "rot err max (deg)", "rot err median (deg)", "t dir err max (deg)",
          "vs colmap rot (deg)", "loops closed (max err deg)", "time (s)"]


def load_set(root: Path, which: str, height: int) -> list[Panorama]:
    """The panoramas of one set (ZInD with ground-truth poses; Chester without)."""
    if which == "zind":
        rows = parse_zind_csv((root / "poses_metric.csv").read_text())
        return [Panorama(load_erp(root / r.image, height), index=k,
                         world_from_cam_gt=zind_world_from_cam(r.x_m, r.y_m, r.yaw_deg, r.cam_height_m))
                for k, r in enumerate(rows)]
    return [Panorama(load_erp(f, height), index=k) for k, f in enumerate(sorted(root.glob("*.jpg")))]


def pair_errors(est: list[np.ndarray | None], panos: list[Panorama]) -> tuple[list[float], list[float]]:
    """(relative rotation errors, translation-direction errors) over the registered pairs (deg)."""
    rot, tdir = [], []
    for i, j in itertools.combinations(range(len(panos)), 2):
        if est[i] is None or est[j] is None or panos[i].world_from_cam_gt is None:
            continue
        gi, gj = panos[i].world_from_cam_gt, panos[j].world_from_cam_gt
        rot.append(float(rotation_error_deg([est[i], est[j]], [gi, gj])[0]))
        t = translation_direction_error_deg(est[i], est[j], gi, gj)
        if t is not None and np.linalg.norm(est[i][:3, 3] - est[j][:3, 3]) > 0:
            tdir.append(t)
    return rot, tdir


def agreement(a: list[np.ndarray | None], b: list[np.ndarray | None]) -> float | None:
    """Largest angle (deg) between the relative rotations of two estimates over pairs both register."""
    errs = [float(rotation_error_deg([a[i], a[j]], [b[i], b[j]])[0])
            for i, j in itertools.combinations(range(len(a)), 2)
            if a[i] is not None and a[j] is not None and b[i] is not None and b[j] is not None]
    return max(errs) if errs else None


def loops_text(loops: list[dict]) -> str:
    """"closed/checked (largest error)" of the registration's triplet loops (registration.loop_filter)."""
    if not loops:
        return "none formed"
    ok = sum(bool(lp["ok"]) for lp in loops)
    return f"{ok}/{len(loops)} ({max(float(lp['error_deg']) for lp in loops):.2f})"


def ours(panos: list[Panorama], chart_size: int, config: ClassicalConfig | None = None,
         ) -> tuple[list[np.ndarray | None], float, str]:
    """Our classical prior's poses (None where unregistered), its wall time and its loops (loops_text)."""
    t0 = time.perf_counter()
    run = run_prior(panos, chart_size, config or ClassicalConfig())
    poses = [m if np.all(np.isfinite(m)) else None for m in run.result.pano_world_from_cam]
    if sum(p is not None for p in poses) < 2:
        poses = [None] * len(panos)  # a lone world frame is no registration
    loops = run.result.diagnostics.extra.get("registration", {}).get("loops", [])
    return poses, time.perf_counter() - t0, loops_text(loops)


def colmap(panos: list[Panorama], mode_name: str) -> tuple[list[np.ndarray | None] | None, float, str]:
    """Pycolmap's poses in ``mode_name`` (None if it could not run), its wall time and a note."""
    try:
        from panoimager_ros.eval.colmap_baseline import ColmapMode, run_colmap_baseline
    except ImportError as exc:  # pycolmap missing
        return None, 0.0, f"skipped ({exc})"
    r = run_colmap_baseline(panos, ColmapMode[mode_name.upper()])
    return r.world_from_cam, r.time_s, r.error or ""


def row(name: str, method: str, est: list[np.ndarray | None], panos: list[Panorama], t: float,
        ref: list[np.ndarray | None] | None, loops: str = "-") -> list[object]:
    """One table row: registration count, pairwise rotation / translation-direction errors, loops, time."""
    rot, tdir = pair_errors(est, panos)
    reg = sum(e is not None for e in est)
    return [name, method, f"{reg}/{len(panos)}", max(rot) if rot else None, float(np.median(rot)) if rot else None,
            max(tdir) if tdir else None, None if ref is None else agreement(est, ref), loops, t]


def timing(data: Path, height: int, chart_size: int) -> None:
    """CPU (``time.process_time``) and wall time of the prior on the first 4 panoramas of each set, with SIFT
    alone and with the learned fallback (``matcher`` sift, then auto: the fallback's cost where it runs).
    """
    import os

    from panoimager_ros.prior.classical_config import Matcher

    for which, folder in (("zind", ZIND_DIR), ("chester", CHESTER_DIR)):
        if not (data / folder).is_dir():
            print(f"- {which}: skipped")
            continue
        panos = load_set(data / folder, which, height)[:4]
        for matcher in (Matcher.SIFT, Matcher.AUTO):
            c0, w0 = time.process_time(), time.perf_counter()
            run = run_prior(panos, chart_size, ClassicalConfig(matcher=matcher))
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            reg = run.result.diagnostics.extra["registration"]["registered"]
            print(f"- {which} {panos[0].image.shape[1]}x{panos[0].image.shape[0]}, matcher {matcher.value}: "
                  f"4 panoramas, registered {reg}, prior CPU {cpu:.1f} s, wall {wall:.1f} s, "
                  f"load {os.getloadavg()[0]:.1f}")


def seed_spread(runs: list[list[np.ndarray | None]]) -> float | None:
    """Largest angle (deg) between two runs' relative rotations of a pair both register (needs no ground truth)."""
    errs = [x for a, b in itertools.combinations(runs, 2) if (x := agreement(a, b)) is not None]
    return max(errs) if errs else None


def seeds(data: Path, height: int, chart_size: int, seed_list: list[int]) -> None:
    """Ours over RANSAC seeds: per seed registered / errors, and the spread of the pair rotations between seeds.

    A panorama placed by chance agreement moves from seed to seed; one that the photographs
    support does not. The spread needs no ground truth, so it judges Chester too.
    """
    rows = []
    for which, folder in (("zind", ZIND_DIR), ("chester", CHESTER_DIR)):
        if not (data / folder).is_dir():
            print(f"- {which}: skipped ({data / folder} absent)")
            continue
        panos = load_set(data / folder, which, height)
        runs = []
        for s in seed_list:
            est, t, _ = ours(panos, chart_size, ClassicalConfig(seed=s))
            runs.append(est)
            rows.append(row(which, f"ours seed {s}", est, panos, t, None)[:6] + [t])
        spread = seed_spread(runs)
        rows.append([which, "spread over seeds", "", None, None, None, None if spread is None else round(spread, 2)])
    print(md_table(["set", "method", "registered", "rot err max (deg)", "rot err median (deg)", "t dir err max (deg)",
                    "time (s) / spread (deg)"], rows))


def score_tum(root: Path, poses_tum: Path, inputs: Path | None = None) -> None:
    """Print the relative rotation / translation-direction errors of ``panoimager refine`` output poses.

    The CLI reads a folder in file-name order, so the ground-truth rows are sorted the same way;
    ``inputs``: the folder that refine read, when it held only some of the photos (matched by file name).
    """
    from panoimager_ros.io.tum import read_tum

    panos = load_set(root, "zind", 64)
    rows = parse_zind_csv((root / "poses_metric.csv").read_text())
    if inputs is not None and not inputs.is_dir():
        raise InputError(str(inputs), "expected the folder of photos that refine read")
    names = None if inputs is None else {f.name for f in inputs.iterdir()}
    order = sorted((k for k in range(len(rows)) if names is None or Path(rows[k].image).name in names),
                   key=lambda k: Path(rows[k].image).name)
    if not order:
        raise InputError(str(inputs), "expected some of the ZInD photos of poses_metric.csv")
    _, poses = read_tum(poses_tum)
    rot, tdir = pair_errors(list(poses), [panos[k] for k in order])
    print(f"{poses_tum}: relative rotation error max {max(rot):.2f} median {float(np.median(rot)):.2f} deg; "
          f"translation direction max {max(tdir):.2f} median {float(np.median(tdir)):.2f} deg")


def main(argv: list[str] | None = None) -> None:
    """Compare the classical prior and pycolmap on the real photos and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[3] / "shared" / "data")
    ap.add_argument("--height", type=int, default=512, help="panorama height (width = 2 height)")
    ap.add_argument("--chart-size", type=int, default=96, help="splat chart size given to our prior (fast: 96)")
    ap.add_argument("--no-colmap", action="store_true", help="run ours only")
    ap.add_argument("--timing", action="store_true", help="CPU and wall time of ours on 4 panoramas per set, only")
    ap.add_argument("--score-tum", type=Path, metavar="POSES_TUM",
                    help="only score a refine output's poses.tum (ZInD, inputs in file-name order) against the GT")
    ap.add_argument("--inputs", type=Path, metavar="FOLDER",
                    help="with --score-tum: the folder refine read, when it held only some ZInD photos")
    ap.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                    help="only ours, once per RANSAC seed, with the spread of the pair rotations between seeds")
    args = ap.parse_args(argv)
    if args.seeds:
        return seeds(args.data, args.height, args.chart_size, args.seeds)
    if args.timing:
        return timing(args.data, args.height, args.chart_size)
    if args.score_tum is not None:
        try:
            return score_tum(args.data / ZIND_DIR, args.score_tum, args.inputs)
        except PanoImagerError as exc:
            raise SystemExit(f"bench_real_colmap: error: {exc}") from None
    rows, notes = [], []
    for which, folder in (("zind", ZIND_DIR), ("chester", CHESTER_DIR)):
        root = args.data / folder
        if not root.is_dir():
            notes.append(f"{which}: skipped ({root} absent)")
            continue
        panos = load_set(root, which, args.height)
        est, t, loops = ours(panos, args.chart_size)
        colmaps = [] if args.no_colmap else [(m, *colmap(panos, m)) for m in ("charts", "panorama")]
        ref = next((c[1] for c in colmaps if c[1] is not None and sum(x is not None for x in c[1]) >= 2), None)
        rows.append(row(which, "ours", est, panos, t, ref, loops))
        for mode, c_est, c_t, err in colmaps:
            if c_est is None:
                notes.append(f"{which} pycolmap {mode}: {err}")
                continue
            rows.append(row(which, f"pycolmap {mode}", c_est, panos, c_t, None))
            if err:
                notes.append(f"{which} pycolmap {mode}: {err}")
    print(md_table(HEADER, rows))
    for n in notes:
        print(f"- {n}")


if __name__ == "__main__":
    main()

"""How the pipeline's time grows: against N_p, the panorama size and the Gaussian budget.

    python -m panoimager_ros.eval.bench_scaling [--preset fast] [--num-panos 3 4 5 6]
        [--heights 256 512 1024] [--gaussians 12500 25000 50000] [-o scaling.json] [--plot scaling.png]

Three sweeps around the base point (4 panoramas of 1024×512, the preset's Gaussian budget), each
run in its own subprocess (:mod:`.bench_speed` ``--one``, a procedural orbit). For every stage it
prints the seconds per sweep point and the growth exponent: the least-squares slope of
log(time) against log(size), 1 = linear. The plot has one panel per sweep, one line per stage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from panoimager_ros.eval.bench_speed import _subprocess
from panoimager_ros.eval.plots import Axes, Color, blank_canvas

STAGES = ("prior", "completion", "splat", "total")
COLORS: dict[str, Color] = {"prior": (220, 60, 30), "completion": (40, 160, 40), "splat": (40, 90, 220),
                            "total": (20, 20, 20)}


def stage_seconds(row: dict[str, Any]) -> dict[str, float]:
    """The stages of one bench_speed row, plus its total."""
    return {**{k: float(row["stages_s"].get(k, 0.0)) for k in STAGES[:-1]}, "total": float(row["total_s"])}


def growth_exponent(sizes: list[float], seconds: list[float]) -> float:
    """Least-squares slope of log(seconds) against log(sizes) (1 = linear); nan with < 2 usable points."""
    pts = [(math.log(s), math.log(t)) for s, t in zip(sizes, seconds) if s > 0 and t > 0]
    if len(pts) < 2:
        return float("nan")
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def sweep(name: str, values: list[int], preset: str, base: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep; returns its points and each stage's growth exponent."""
    points = []
    for v in values:
        n, height, overrides = base["num_panos"], base["height"], list(base["overrides"])
        if name == "num_panos":
            n = v
        elif name == "width":
            height = v // 2
        else:
            overrides += [f"splat.max_gaussians={v}", f"splat.init_budget={max(v // 2, 1)}"]
        row = _subprocess(preset, n, height, "classical", overrides)
        points.append({"value": v, "seconds": stage_seconds(row), "gaussians": row["gaussians"]})
        print(f"{name}={v}: " + ", ".join(f"{k} {s:.1f} s" for k, s in points[-1]["seconds"].items()), flush=True)
    sizes = [float(p["gaussians"] if name == "gaussians" else p["value"]) for p in points]
    return {"name": name, "points": points,
            "exponent": {k: growth_exponent(sizes, [p["seconds"][k] for p in points]) for k in STAGES}}


def plot(sweeps: list[dict[str, Any]], path: Path) -> None:
    """One panel per sweep (x = the swept size, y = seconds), one line per stage."""
    panels = []
    for sw in sweeps:
        xs = [float(p["gaussians"] if sw["name"] == "gaussians" else p["value"]) for p in sw["points"]]
        top = max(p["seconds"]["total"] for p in sw["points"])
        canvas = blank_canvas(260, 340)
        ax = Axes(canvas, (min(xs) * 0.9, max(xs) * 1.05), (0.0, top * 1.1), margin=(40, 10, 20, 40))
        ax.draw_frame(xlabel={"num_panos": "N_p", "width": "panorama width (px)"}.get(sw["name"], "Gaussians"),
                      ylabel="seconds")
        for k in STAGES:
            ys = [p["seconds"][k] for p in sw["points"]]
            ax.line(xs, ys, COLORS[k], 2, label=f"{k} (x^{sw['exponent'][k]:.2f})")
            ax.points(xs, ys, COLORS[k])
        ax.draw_legend()
        panels.append(canvas)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(panels, axis=1), cv2.COLOR_RGB2BGR))


def markdown(sweeps: list[dict[str, Any]]) -> str:
    """Per sweep: seconds per stage at each point, and the exponents."""
    out = []
    for sw in sweeps:
        out += [f"| {sw['name']} | " + " | ".join(STAGES) + " |", "|---:|" + "---:|" * len(STAGES)]
        out += [f"| {p['value']} | " + " | ".join(f"{p['seconds'][k]:.1f}" for k in STAGES) + " |"
                for p in sw["points"]]
        out += ["| exponent | " + " | ".join(f"{sw['exponent'][k]:.2f}" for k in STAGES) + " |", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """Run the three sweeps, print the tables, write the JSON and the plot."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--num-panos", type=int, nargs="*", default=[3, 4, 5, 6])
    ap.add_argument("--heights", type=int, nargs="*", default=[256, 512, 1024])
    ap.add_argument("--gaussians", type=int, nargs="*", default=[12500, 25000, 50000])
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("-o", "--output")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    base = {"num_panos": 4, "height": 512, "overrides": args.overrides}
    sweeps = [sweep(name, vals, args.preset, base) for name, vals in
              (("num_panos", args.num_panos), ("width", [2 * h for h in args.heights]),
               ("gaussians", args.gaussians)) if vals]
    print(markdown(sweeps))
    if args.output:
        Path(args.output).write_text(json.dumps(sweeps, indent=1))
    if args.plot:
        plot(sweeps, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Where the time goes: wall and CPU time per pipeline stage and per part of a fit step.

    python -m panoimager_ros.eval.profile_fit [--preset fast] [--scene line] [--num-panos 4]
        [--height 512] [--set KEY=VALUE ...] [-o profile.json]

Runs the whole pipeline once, in this process, on a procedural capture (capture rendering not
counted), with timers wrapped around the functions that make up a step (no change to the
product code). Per step it splits:

* render forward: ``frustum`` (the CPU frustum subset), ``projection`` (EWA), ``binning``,
  ``composite`` (the compositing forward);
* loss forward, per term (``L_c`` ... ``L_a``; ``L_g`` includes its reprojection; the C++ ``L_c``
  and ``L_g`` compute their gradients in the forward, so their backward is part of them here);
* backward: ``backward: losses`` (from ``.backward()`` until the gradients of the rendered images
  exist), ``backward: composite`` (the compositing kernel's backward), and
  ``backward: projection`` (the rest: EWA projection, the subset gather, the activations);
* ``optimizer`` (Adam; the C++ step's own finite check included), ``densify`` (its bookkeeping and
  the schedule), ``checks`` (the NaN guards and the snapshot), and ``other`` (what none of the above
  covers).

CPU time is the process's (all threads); with 2 threads a part that uses both shows CPU ≈ 2 ×
wall. torch's thread count and ``OMP_NUM_THREADS`` are printed as they are in this run.
"""

from __future__ import annotations

import argparse
import collections
import inspect
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import torch

from panoimager_ros.core.config import make_config
from panoimager_ros.pipeline.run import run_pipeline
from panoimager_ros.splat import losses, losses_cpp, model, optim, rasterize_cpp, rasterize_ref, train
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind


class Timers:
    """Wall and CPU seconds per named part, with the number of calls.

    Parts are booked only inside a fit step (a ``scope`` function: the step and the densification
    after it), and only the outermost timed call: a timed function called by another one is part
    of its caller (no double counting; renders outside the fit, e.g. the self-check's, are not steps).
    """

    def __init__(self) -> None:
        self.wall: dict[str, float] = collections.defaultdict(float)
        self.cpu: dict[str, float] = collections.defaultdict(float)
        self.calls: collections.Counter[str] = collections.Counter()
        self.in_step = False  # inside a scope function
        self.depth = 0  # timed calls open inside the scope

    def add(self, key: str, wall: float, cpu: float) -> None:
        """Book one timed call."""
        self.wall[key] += wall
        self.cpu[key] += cpu
        self.calls[key] += 1

    def booking(self) -> bool:
        """Whether a timed call starting now is booked (inside a step, outermost)."""
        return self.in_step and self.depth == 0

    def wrap(self, owner: Any, name: str, key: str, scope: bool = False, whole: bool = False) -> Callable[[], None]:
        """Time calls of ``owner.name`` under ``key`` (see the class doc); returns the undo. A missing name raises.

        ``scope``: the call opens a step; ``whole``: ... and it is one part (nothing inside it is booked apart).
        """
        original = getattr(owner, name)  # AttributeError when the product code was renamed: fix the profile
        raw = inspect.getattr_static(owner, name)  # a staticmethod stays one when restored

        def timed(*args: Any, **kwargs: Any) -> Any:
            book = scope or self.booking()
            was_in_step = self.in_step
            if scope:
                self.in_step, self.depth = True, int(whole)
            elif book:
                self.depth += 1
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return original(*args, **kwargs)
            finally:
                if book:
                    self.add(key, time.perf_counter() - w0, time.process_time() - c0)
                if scope:
                    self.in_step = was_in_step
                elif book:
                    self.depth -= 1

        setattr(owner, name, staticmethod(timed) if isinstance(raw, staticmethod) else timed)
        return lambda: setattr(owner, name, raw)


_FORWARD = ((model, "frustum_candidates", "frustum"), (train, "frustum_candidates", "frustum"),
            (train, "frustum_candidates_cpp", "frustum"),
            (rasterize_ref, "project_gaussians", "projection"), (rasterize_cpp, "project_gaussians_cpp", "projection"),
            (rasterize_cpp, "bin_blocks", "binning"),
            (rasterize_ref, "bin_tiles", "binning"), (rasterize_ref, "composite", "composite"),
            (rasterize_cpp._CompositeCpp, "forward", "composite"),
            (rasterize_cpp._CompositeCpp, "backward", "backward: composite"),
            (losses, "color_term", "L_c"), (losses_cpp, "color_term", "L_c"), (losses, "depth_term", "L_d"),
            (losses, "anti_floater_loss", "L_a"), (losses_cpp, "depth_term", "L_d"),
            (losses_cpp, "anti_floater_loss", "L_a"),
            (train, "first_non_finite", "checks"), (model.GaussianModel, "snapshot", "checks"),
            (model.GaussianModel, "all_finite", "checks"), (optim.Adam, "step", "optimizer"),
            (optim.Adam, "step_if_finite", "optimizer"),
)
_SCOPES = ((train, "_after_good_step", "densify", True), (train, "_one_step", "step", False))


@contextmanager
def instrumented(timers: Timers) -> Iterator[None]:
    """Wrap the step's parts (see the module docstring) for the duration of the block."""
    undo = [timers.wrap(owner, name, key) for owner, name, key in _FORWARD]
    undo += [timers.wrap(owner, name, key, scope=True, whole=whole) for owner, name, key, whole in _SCOPES]
    undo.append(_wrap_lg(timers))
    undo.append(_wrap_backward(timers))
    try:
        yield
    finally:
        for u in reversed(undo):
            u()


def _wrap_lg(timers: Timers) -> Callable[[], None]:
    """L_g = its reprojections (the warp cache's and the backward check) plus the loss itself."""
    undo = [timers.wrap(train.WarpCache, "get", "L_g"), timers.wrap(losses, "check_backward", "L_g"),
            timers.wrap(losses, "warp_consistency_loss", "L_g"),
            timers.wrap(losses_cpp, "warp_consistency_loss", "L_g")]

    def undo_all() -> None:
        for u in reversed(undo):
            u()

    return undo_all


def _wrap_backward(timers: Timers) -> Callable[[], None]:
    """Time ``Tensor.backward`` and split off the loss part with a hook on the rendered images."""
    original_backward = torch.Tensor.backward
    original_render = train._render
    state: dict[str, float | None] = {"t0": None, "losses_done": None}

    def render(*args: Any, **kwargs: Any) -> Any:
        out = original_render(*args, **kwargs)
        if out.rgb.requires_grad:
            out.rgb.register_hook(_mark)
        return out

    def _mark(grad: torch.Tensor) -> torch.Tensor:
        if state["t0"] is not None and state["losses_done"] is None:
            state["losses_done"] = time.perf_counter()
        return grad

    def backward(self: torch.Tensor, *args: Any, **kwargs: Any) -> None:
        if not timers.booking():
            original_backward(self, *args, **kwargs)
            return
        w0, c0 = time.perf_counter(), time.process_time()
        state["t0"], state["losses_done"] = w0, None
        before = timers.wall["backward: composite"]
        original_backward(self, *args, **kwargs)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        done = state["losses_done"] or w0
        loss_part = done - w0
        timers.add("backward: losses", loss_part, cpu * loss_part / max(wall, 1e-12))
        rest = wall - loss_part - (timers.wall["backward: composite"] - before)
        timers.add("backward: projection", rest, cpu * rest / max(wall, 1e-12))
        state["t0"] = None

    torch.Tensor.backward = backward  # type: ignore[method-assign]
    train._render = render

    def undo() -> None:
        torch.Tensor.backward = original_backward  # type: ignore[method-assign]
        train._render = original_render

    return undo


STEP_PARTS = ("frustum", "projection", "binning", "composite", "L_c", "L_d", "L_g", "L_a", "backward: losses",
              "backward: composite", "backward: projection", "optimizer", "densify", "checks")


def step_table(timers: Timers, steps: int) -> list[dict[str, Any]]:
    """Rows (part, ms per step wall and CPU, share of the step) with ``other`` = step - the parts."""
    step_wall = timers.wall["step"] + timers.wall["densify"]  # densify runs after _one_step
    rows = [{"part": p, "wall_ms": 1e3 * timers.wall[p] / steps, "cpu_ms": 1e3 * timers.cpu[p] / steps,
             "share": timers.wall[p] / max(step_wall, 1e-12)} for p in STEP_PARTS]
    other = step_wall - sum(timers.wall[p] for p in STEP_PARTS)
    rows.append({"part": "other", "wall_ms": 1e3 * other / steps, "cpu_ms": float("nan"),
                 "share": other / max(step_wall, 1e-12)})
    return rows


def profile(preset: str, scene: str, num_panos: int, height: int, overrides: list[str]) -> dict[str, Any]:
    """Run the pipeline once under the timers; returns the stage and step tables."""
    capture = make_capture(TrajectoryKind(scene), num_panos=num_panos, height=height, seed=0)
    cfg = make_config(preset, overrides=[f"num_panoramas={num_panos}", *overrides])
    timers = Timers()
    w0, c0 = time.perf_counter(), time.process_time()
    with instrumented(timers):
        result = run_pipeline(capture.panoramas, cfg)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    diag = result.fit.diagnostics
    steps = int(diag["steps_run"])
    return {"preset": preset, "scene": scene, "num_panos": num_panos, "height": height, "overrides": overrides,
            "torch_threads": torch.get_num_threads(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "load_1min": os.getloadavg()[0], "total_wall_s": wall, "total_cpu_s": cpu,
            "stages_s": dict(result.timings), "fit_init_s": diag["timings"]["init_s"],
            "fit_train_s": diag["timings"]["train_s"], "steps": steps, "gaussians": int(diag["n_gaussians"]),
            "views": int(diag["n_views"]), "step_parts": step_table(timers, max(steps, 1))}


def markdown(r: dict[str, Any]) -> str:
    """The two tables of one profile."""
    st = r["stages_s"]
    lines = [f"{r['preset']}, {r['scene']}, {r['num_panos']} x {2 * r['height']}x{r['height']}, "
             f"torch threads {r['torch_threads']}, OMP_NUM_THREADS={r['omp_num_threads']}, load {r['load_1min']:.1f}: "
             f"{r['total_wall_s']:.1f} s wall, {r['total_cpu_s']:.1f} s CPU; fit {r['steps']} steps, "
             f"{r['gaussians']} Gaussians, {r['views']} views", "",
             "| stage | wall (s) |", "|---|---:|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in st.items()]
    lines += [f"| splat: init | {r['fit_init_s']:.2f} |", f"| splat: steps | {r['fit_train_s']:.2f} |", "",
              "| step part | wall (ms/step) | CPU (ms/step) | share |", "|---|---:|---:|---:|"]
    lines += [f"| {p['part']} | {p['wall_ms']:.2f} | {p['cpu_ms']:.2f} | {100 * p['share']:.1f} % |"
              for p in r["step_parts"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Profile one pipeline run and print the tables."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--scene", default=TrajectoryKind.LINE.value, choices=[k.value for k in TrajectoryKind])
    ap.add_argument("--num-panos", type=int, default=4)
    ap.add_argument("--height", type=int, default=512, help="panorama height (1024x512 by default)")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("-o", "--output", help="also write the result as JSON")
    args = ap.parse_args(argv)
    r = profile(args.preset, args.scene, args.num_panos, args.height, args.overrides)
    print(markdown(r))
    if args.output:
        with open(args.output, "w") as f:
            json.dump(r, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

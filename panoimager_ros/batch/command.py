"""``panoimager batch INPUT... -o ROOT``: many inputs, each refined into ``ROOT/<name>/``, on Ray.

The batch takes every option of ``refine`` (the same actions, so a new ``refine`` option is a
batch option too) and passes them to each task, which is exactly a ``refine`` (batch/worker.py).
``ROOT`` is new, empty or a previous batch root (``ROOT/.batch/.panoimager-batch``); it holds one
output folder per input, ``.batch/logs/<name>.log`` per task and the summary files.

Exit codes: 0 when every task succeeded, 1 when some failed, 2 for bad arguments (before any task
runs), 130 when Ctrl-C cancelled the batch.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from panoimager_ros.batch.progress import BatchProgress
from panoimager_ros.batch.run_ray import BatchInterrupted, EngineOptions, cancelled, import_ray, run_ray, run_serial
from panoimager_ros.batch.summary import SUMMARY_NAMES, make_row, write_summary
from panoimager_ros.batch.tasks import BATCH_MARKER, WORK_DIR, TaskSpec, discover_inputs, plan_tasks
from panoimager_ros.batch.worker import TaskResult, TaskStatus
from panoimager_ros.core.errors import InputError
from panoimager_ros.io.output_contract import MARKER, PARTIAL_SUFFIX

EXIT_OK, EXIT_SOME_FAILED, EXIT_INTERRUPTED = 0, 1, 130
NOT_PASSED = ("help", "input", "output", "force")  # refine's arguments that the batch sets per task
GPU_KINDS = {"prior": ("da3", "vggt"), "completion": ("diffusion",)}  # the learned backends, by stage


def add_batch_parser(sub: argparse._SubParsersAction, refine: argparse.ArgumentParser) -> None:
    """The ``batch`` verb: its own options plus every option of ``refine`` (shared actions)."""
    p = sub.add_parser("batch", help="refine many bags / image folders into ROOT/<name>/, on Ray")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="bags, image folders, or folders searched for them (see --glob)")
    p.add_argument("-o", "--output", required=True, help="batch root: new, empty, or a previous batch root")
    p.add_argument("--glob", help="pattern a folder INPUT is searched with (default '**/*'), e.g. '*.mcap'")
    p.add_argument("--resume", action="store_true",
                   help="skip inputs whose output finished (status ok); rerun failed or partial ones")
    p.add_argument("--force", action="store_true", help="as refine's --force, for every task")
    p.add_argument("--workers", type=int, help="local Ray: tasks at once (default: cores // --cpus-per-task)")
    p.add_argument("--cpus-per-task", type=int, default=1, help="Ray num_cpus and torch/OpenMP threads per task")
    p.add_argument("--gpus-per-task", type=float,
                   help="Ray num_gpus per task (default: 1 when a backend runs on cuda, else 0)")
    p.add_argument("--address", help="an existing Ray cluster: auto or ray://HOST:10001 (default: a local Ray)")
    p.add_argument("--max-retries", type=int, default=2, help="re-runs of a task whose worker died (not bad input)")
    dests = []
    for action in refine._actions:  # the same action objects, as argparse's parents= shares them
        if action.dest not in NOT_PASSED:
            p._add_action(action)
            dests.append(action.dest)
    p.set_defaults(refine_dests=dests)


def gpus_needed(cfg: Any) -> float:
    """1 when a configured learned backend or the fit runs on CUDA, else 0."""
    devices = [cfg.splat.device]
    if cfg.prior.kind.value in GPU_KINDS["prior"]:
        devices.append(getattr(cfg.prior, cfg.prior.kind.value).device)
    if cfg.completion.backend.value in GPU_KINDS["completion"]:
        devices.append(cfg.completion.diffusion.device)
    return 1.0 if any(str(d).startswith("cuda") for d in devices) else 0.0


def prepare_root(out: str) -> Path:
    """Check and create the batch root (see module doc); InputError names it."""
    root = Path(os.path.abspath(out))
    name = f"batch root {out}"
    if root.is_symlink() or (root.exists() and not root.is_dir()):
        raise InputError(name, "is a file or a symbolic link; expected a new folder path")
    marker = root / WORK_DIR / BATCH_MARKER
    if root.exists() and any(root.iterdir()) and not marker.is_file():
        raise InputError(name, "holds files and is not a panoimager batch root; expected a new or empty folder, "
                               "or a previous batch root")
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text("panoimager_ros batch root\n", encoding="utf-8")
    return root


def _check_apart(inputs: list[Path], root: Path) -> None:
    for src in inputs:
        if src == root or root in src.parents or src in root.parents:
            raise InputError(f"batch root {root}", f"is, contains or lies inside the input {src}; "
                                                   "expected a folder apart from the inputs")


def _engine_options(args: argparse.Namespace, cfg: Any) -> EngineOptions:
    if args.cpus_per_task < 1:
        raise InputError("--cpus-per-task", f"expected at least 1, got {args.cpus_per_task}")
    workers = args.workers if args.workers is not None else max(1, (os.cpu_count() or 1) // args.cpus_per_task)
    if workers < 1:
        raise InputError("--workers", f"expected at least 1, got {workers}")
    if args.max_retries < 0:
        raise InputError("--max-retries", f"expected 0 or more, got {args.max_retries}")
    gpus = gpus_needed(cfg) if args.gpus_per_task is None else args.gpus_per_task
    return EngineOptions(workers, args.cpus_per_task, gpus, args.address, args.max_retries)


def _run(specs: list[TaskSpec], refine_options: dict[str, Any], opts: EngineOptions) -> list[TaskResult]:
    """Run the tasks on Ray, or in-process when ray is not installed (saying so)."""
    ray = import_ray()
    if ray is None and opts.address:
        raise InputError(f"--address {opts.address}", "needs ray, which is not installed "
                                                      "(pip install -r requirements-batch.txt)")
    bar = BatchProgress(len(specs), opts.workers if ray is not None else 1)
    if ray is None:
        print(f"panoimager: batch: ray is not installed; running the {len(specs)} tasks one after another "
              f"in this process", file=sys.stderr)
        return run_serial(specs, refine_options, opts, bar)
    where = opts.address or f"a local Ray of {opts.workers} workers x {opts.cpus_per_task} CPUs"
    print(f"panoimager: batch: {len(specs)} tasks on {where}", file=sys.stderr)
    return run_ray(ray, specs, refine_options, opts, bar)


def _remove_partials(specs: list[TaskSpec]) -> None:
    """After Ctrl-C: remove the work folders (OUT.partial, ours by their marker) that killed tasks left."""
    for spec in specs:
        partial = Path(spec.output + PARTIAL_SUFFIX)
        if partial.is_dir() and not partial.is_symlink() and (partial / MARKER).is_file():
            shutil.rmtree(partial, ignore_errors=True)


def cmd_batch(args: argparse.Namespace) -> int:
    """``panoimager batch``; returns the exit code (see module doc)."""
    from panoimager_ros.core.config import make_config

    cfg = make_config(args.preset, args.config, list(args.overrides), args.prior, args.completion)
    opts = _engine_options(args, cfg)
    root = Path(os.path.abspath(args.output))
    inputs = discover_inputs(args.inputs, root, args.glob)
    _check_apart(inputs, root)
    root = prepare_root(args.output)
    specs, skipped = plan_tasks(inputs, root, args.resume, args.force)
    if skipped:
        print(f"panoimager: batch: {len(skipped)} of {len(inputs)} inputs finished earlier (--resume)", file=sys.stderr)
    refine_options = {dest: getattr(args, dest) for dest in args.refine_dests}
    interrupted = False
    try:
        results = _run(specs, refine_options, opts) if specs else []
    except BatchInterrupted as stop:
        interrupted = True
        results = stop.results + [cancelled(s) for s in stop.unfinished]
        _remove_partials(stop.unfinished)
    by_name = {r.name: make_row(r, root) for r in results}
    by_name.update({s.name: make_row(TaskResult(s.name, s.input, TaskStatus.OK), root, ran=False) for s in skipped})
    rows = [by_name[s.name] for s in sorted(specs + skipped, key=lambda t: inputs.index(Path(t.input)))]
    totals = write_summary(root, rows, {"root": str(root), "engine": "serial" if import_ray() is None else "ray",
                                        "interrupted": interrupted})
    print(f"batch: {totals['ok']} of {len(rows)} ok, {totals['failed']} failed"
          f"{', ' + str(totals['cancelled']) + ' cancelled' if totals['cancelled'] else ''}; "
          f"summary in {root / SUMMARY_NAMES[2]}")
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if totals["failed"] == 0 else EXIT_SOME_FAILED

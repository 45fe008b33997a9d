"""Issue 15's package layout: the old flat module -> layer package map, the moves and the import rewrite.

    python tools/relayout.py                 # git mv every file still at its old place, then rewrite
    python tools/relayout.py --rewrite-only  # only rewrite old names in the tree (after merging a branch
                                             # written against the old flat layout); safe to re-run
    python tools/relayout.py --rewrite-only --check   # list what would change, change nothing (exit 1 if any)

The rewrite turns every old dotted module name (``panoimager_ros.node_core``, ``-m panoimager_ros.replay``,
``monkeypatch.setattr("panoimager_ros.pipeline.run_pipeline", ...)``), every ``from panoimager_ros[.pkg] import
module`` and every old file path (``panoimager_ros/bench/lpips.py``, ``test/test_tum.py``, ``bench/sample``)
into the new one. New names never match an old one, so a second run changes nothing. An old module that
is not in the map (say, a new top-level module a merged branch added) is reported, not guessed: add it
to MOVES and run the script again (without --rewrite-only, so that it is moved too).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = "panoimager_ros"

# old module path (below panoimager_ros/, no .py) -> new one
MOVES: dict[str, str] = {
    # core/: the data, errors, configuration and the pipeline that runs the stages
    "types": "core/types", "errors": "core/errors", "config": "core/config", "config_tree": "core/config_tree",
    "pipeline": "core/pipeline", "keyframes": "core/keyframes", "progress": "core/progress",
    "selfcheck": "core/selfcheck", "presets": "core/presets", "map_product": "core/map_product",
    # io/: files in and out
    "inputs": "io/inputs", "outputs": "io/outputs", "output_contract": "io/output_contract", "tum": "io/tum",
    "io_utils": "io/atomic", "results_bag": "io/results_bag",
    "bag_io": "io/bag_io",
    # ros/: the node, its ROS-free parts, the job process and the replayer
    "node": "ros/node", "node_config": "ros/config", "node_core": "ros/logic", "node_counters": "ros/counters",
    "node_intake": "ros/intake", "node_job": "ros/job", "node_params": "ros/params", "node_topics": "ros/topics",
    "job_process": "ros/job_process", "replay": "ros/replay_reader", "replay_checks": "ros/replay_checks",
    # synthetic/: ground-truth scenes and the sample they make
    "bench/scenes": "synthetic/scenes", "bench/trajectories": "synthetic/trajectories",
    "bench/textures": "synthetic/textures", "bench/mesh_scene": "synthetic/mesh_scene",
    "bench/render": "synthetic/render", "bench/make_sample": "synthetic/make_sample",
    "bench/writer": "synthetic/writer",
    # eval/: metrics, the harness, baselines and every benchmark entry point
    "bench/harness": "eval/harness", "bench/metrics": "eval/metrics", "bench/lpips": "eval/lpips",
    "bench/colmap_baseline": "eval/colmap_baseline", "bench/bench_colmap": "eval/bench_colmap",
    "bench/plots": "eval/plots", "bench/seed_stats": "eval/seed_stats", "bench/seed_table": "eval/seed_table",
    "bench/bench_jitter": "eval/bench_jitter", "bench/bench_speed": "eval/bench_speed",
    "bench/eval_geometry": "eval/eval_geometry", "bench/eval_views": "eval/eval_views",
    "bench/evaluate": "eval/evaluate", "bench/node_stream": "eval/node_stream", "bench/npz_cache": "eval/npz_cache",
    "geometry/bench_geometry": "eval/bench_geometry", "prior/bench_prior": "eval/bench_prior",
    "prior/bench_real": "eval/bench_real", "prior/bench_real_colmap": "eval/bench_real_colmap",
    "completion/bench_completion": "eval/bench_completion", "splat/bench_raster": "eval/bench_raster",
    "splat/bench_splat": "eval/bench_splat",
}
# package data folders (below panoimager_ros/) that move with their modules
DATA_MOVES: dict[str, str] = {"bench/sample": "synthetic/sample", "bench/lpips_weights": "eval/lpips_weights"}
# old replay.py was split in three: the names that left replay_reader (everything else stays there)
SPLIT_SYMBOLS: dict[str, dict[str, str]] = {
    "replay": {"RosPublishers": "ros/replay_publish", "replay_to_ros": "ros/replay_publish",
               "CLOCK_TOPIC": "ros/replay_publish", "CLOCK_TYPE": "ros/replay_publish",
               "main": "ros/replay_cli", "parse_args": "ros/replay_cli"},
}
SPLIT_DOTTED_DEFAULT = {"replay": "ros/replay_cli"}  # ``-m panoimager_ros.replay``, ``replay:main``: the CLI
# old test path (below test/) -> new one; the test tree mirrors the source tree
TEST_MOVES: dict[str, str] = {
    **{f"test_{m}.py": f"core/test_{m}.py" for m in ("config", "config_tree", "keyframes", "pipeline",
                                                     "pipeline_checks", "pipeline_mask", "selfcheck",
                                                     "presets", "map_product", "config_docs")},
    "test_inputs.py": "io/test_inputs.py", "test_io_utils.py": "io/test_atomic.py",
    "test_output_contract.py": "io/test_output_contract.py", "test_results_bag.py": "io/test_results_bag.py",
    "test_tum.py": "io/test_tum.py", "test_bag_io.py": "io/test_bag_io.py",
    "test_job_process.py": "ros/test_job_process.py", "jobproc_helpers.py": "ros/jobproc_helpers.py",
    "test_node.py": "ros/test_node.py", "test_node_config.py": "ros/test_config.py",
    "test_node_core.py": "ros/test_logic.py", "test_node_e2e.py": "ros/test_node_e2e.py",
    "test_node_intake.py": "ros/test_intake.py", "test_node_topics.py": "ros/test_topics.py",
    "test_replay.py": "ros/test_replay.py", "test_replay_checks.py": "ros/test_replay_checks.py",
    **{f"bench/test_{m}.py": f"synthetic/test_{m}.py" for m in ("make_sample", "mesh_scene", "scenes", "writer")},
    **{f"bench/test_{m}.py": f"eval/test_{m}.py" for m in ("bench_jitter", "colmap_baseline", "harness", "lpips",
                                                           "metrics", "npz_cache", "plots", "seed_stats")},
    "prior/test_bench_real.py": "eval/test_bench_real.py",
    "prior/test_bench_real_colmap.py": "eval/test_bench_real_colmap.py",
    "splat/test_bench_splat.py": "eval/test_bench_splat.py",
}
NEW_PACKAGES = {
    "core": "The ROS-free core: the data passed between stages, typed errors, configuration, the pipeline.",
    "io": "Files in and out: bags and image folders, the output folder, TUM, atomic writing, the results bag.",
    "ros": "The ROS 2 side: the node, its rclpy-free logic, the job process and the bag replayer.",
    "synthetic": "Ground-truth scenes for tests, the demo and benchmarks: procedural rooms, mesh renderer, writer.",
    "eval": "Evaluation: metrics, the benchmark harness, LPIPS, the COLMAP baseline, plots, every bench_* entry.",
}
REWRITE_ROOTS = ("panoimager_ros", "msg_adapters", "test", "tools", "docs", "config", "launch")
REWRITE_FILES = ("Makefile", "setup.py", "setup.cfg", "pyproject.toml", "README.md", "BENCHMARKS.md",
                 "package.xml", "requirements-dev.txt")
SUFFIXES = {".py", ".md", ".yaml", ".yml", ".cfg", ".toml", ".txt", ".xml", ".json", ""}
# files that hold old names on purpose: this map and its test
SKIP = {Path(__file__).resolve(), (REPO / "test" / "tools" / "test_relayout.py").resolve()}


def _dotted(rel: str) -> str:
    return f"{PKG}." + rel.replace("/", ".")


MODULES = {_dotted(old): _dotted(new) for old, new in MOVES.items()}  # old dotted -> new dotted
SPLIT = {_dotted(old): {sym: _dotted(new) for sym, new in syms.items()} for old, syms in SPLIT_SYMBOLS.items()}
DOTTED_DEFAULT = {_dotted(old): _dotted(new) for old, new in SPLIT_DOTTED_DEFAULT.items()}
OLD_PACKAGES = {f"{PKG}.bench"}  # packages that disappear: a bare mention is reported


# ------------------------------------------------------------------ moves


def _git(*args: str) -> None:
    subprocess.run(["git", *args], cwd=REPO, check=True)


def move_files() -> None:
    """Git mv every module, data folder and test still at its old place; create the new packages."""
    for name, doc in NEW_PACKAGES.items():
        init = REPO / PKG / name / "__init__.py"
        if not init.exists():
            init.parent.mkdir(parents=True, exist_ok=True)
            init.write_text(f'"""{doc}"""\n')
            _git("add", str(init.relative_to(REPO)))
    pairs = [(f"{PKG}/{o}.py", f"{PKG}/{n}.py") for o, n in MOVES.items()]
    pairs += [(f"{PKG}/{o}", f"{PKG}/{n}") for o, n in DATA_MOVES.items()]
    pairs += [(f"test/{o}", f"test/{n}") for o, n in TEST_MOVES.items()]
    for old, new in pairs:
        src, dst = REPO / old, REPO / new
        if src.exists() and not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            _git("mv", old, new)
    old_init = REPO / PKG / "bench" / "__init__.py"
    if old_init.exists() and not any(p.suffix == ".py" and p.name != "__init__.py"
                                     for p in old_init.parent.iterdir()):
        _git("rm", "-q", str(old_init.relative_to(REPO)))


# ------------------------------------------------------------------ rewrite

_FROM_IMPORT = re.compile(
    r"^(?P<indent>[ \t]*)from[ \t]+(?P<mod>panoimager_ros(?:\.\w+)*)[ \t]+import[ \t]+"
    r"(?P<names>\([^)]*\)|[^\n#]*?)(?P<tail>[ \t]*(?:#[^\n]*)?)$", re.M)
_DOTTED = re.compile(r"(?<![\w.])panoimager_ros((?:\.\w+)+)")
_PATH = re.compile(r"(?<![\w.])panoimager_ros/([\w/]*\w)(\.py\b)?")
_BARE_BENCH = re.compile(r"(?<![\w./])bench/(\w+)(\.py\b)?")
_TEST_PATH = re.compile(r"(?<![\w./])test/([\w/]+\.py)\b")
_BARE_RENAMED = re.compile(r"(?<![\w./])(" + "|".join(
    o for o, n in MOVES.items() if "/" not in o and n.split("/")[-1] != o) + r")\.py\b")


def _new_dotted(old: str) -> str | None:
    """New dotted name for an old dotted name (module, or module.attribute); None if not an old name."""
    parts = old.split(".")
    for cut in range(len(parts), 1, -1):
        head, rest = ".".join(parts[:cut]), parts[cut:]
        if head in SPLIT and rest and rest[0] in SPLIT[head]:
            return ".".join([SPLIT[head][rest[0]], *rest])
        if head in DOTTED_DEFAULT and not rest:
            return DOTTED_DEFAULT[head]
        if head in MODULES:
            return ".".join([MODULES[head], *rest])
    return None


def _split_names(names: str) -> list[tuple[str, str | None]]:
    body = names.strip()
    if body.startswith("("):
        body = body[1:-1]
    body = re.sub(r"#[^\n]*", "", body)
    out = []
    for item in body.replace("\n", " ").split(","):
        words = item.split()
        if words:
            out.append((words[0], words[2] if len(words) == 3 and words[1] == "as" else None))
    return out


def _rewrite_from(m: re.Match[str]) -> str:
    mod, names = m.group("mod"), m.group("names")
    targets: dict[str, list[tuple[str, str]]] = {}  # new module -> [(old item, new item)]
    for name, alias in _split_names(names):
        item = name if alias is None else f"{name} as {alias}"
        sub = _new_dotted(f"{mod}.{name}")
        if f"{mod}.{name}" in MODULES and sub is not None:  # ``from pkg import module``
            parent, base = sub.rsplit(".", 1)
            targets.setdefault(parent, []).append((item,
                                                   base if (alias or name) == base else f"{base} as {alias or name}"))
        elif mod in SPLIT:
            targets.setdefault(SPLIT[mod].get(name, MODULES[mod]), []).append((item, item))
        else:
            targets.setdefault(_new_dotted(mod) or mod, []).append((item, item))
    if len(targets) == 1 and all(old == new for old, new in next(iter(targets.values()))):
        (target,) = targets  # one target module, the same names: keep the statement's own layout
        return m.group(0) if target == mod else f"{m.group('indent')}from {target} import {names}{m.group('tail')}"
    lines = [f"{m.group('indent')}from {t} import {', '.join(new for _, new in items)}" for t, items in targets.items()]
    lines[0] += m.group("tail")
    return "\n".join(lines)


def _rewrite_dotted(m: re.Match[str]) -> str:
    new = _new_dotted(m.group(0))
    return new if new is not None else m.group(0)


def _rewrite_path(m: re.Match[str]) -> str:
    rel, end = m.group(1), m.group(2) or ""
    if end == ".py" and rel in MOVES:
        return f"{PKG}/{MOVES[rel]}.py"
    for old, new in DATA_MOVES.items():
        if rel == old or rel.startswith(old + "/"):
            return f"{PKG}/{new}{rel[len(old):]}{end}"
    return m.group(0)


def _rewrite_bare_bench(m: re.Match[str]) -> str:
    name, end = m.group(1), m.group(2) or ""
    if end == ".py" and f"bench/{name}" in MOVES:
        return MOVES[f"bench/{name}"] + ".py"
    if f"bench/{name}" in DATA_MOVES:
        return DATA_MOVES[f"bench/{name}"] + end
    return m.group(0)


def _rewrite_test_path(m: re.Match[str]) -> str:
    rel = m.group(1)
    return f"test/{TEST_MOVES[rel]}" if rel in TEST_MOVES else m.group(0)


def _rewrite_bare_renamed(m: re.Match[str]) -> str:
    return MOVES[m.group(1)] + ".py"


def rewrite_text(text: str, is_python: bool) -> str:
    """Every old name in ``text`` replaced by its new one (idempotent)."""
    if is_python:
        text = _FROM_IMPORT.sub(_rewrite_from, text)
    text = _DOTTED.sub(_rewrite_dotted, text)
    text = _PATH.sub(_rewrite_path, text)
    text = _BARE_BENCH.sub(_rewrite_bare_bench, text)
    text = _TEST_PATH.sub(_rewrite_test_path, text)
    return _BARE_RENAMED.sub(_rewrite_bare_renamed, text)


def _files() -> list[Path]:
    out = [REPO / f for f in REWRITE_FILES if (REPO / f).is_file()]
    for root in REWRITE_ROOTS:
        for path in sorted((REPO / root).rglob("*")):
            if (path.is_file() and not path.is_symlink() and path.suffix in SUFFIXES and path.resolve() not in SKIP
                    and "_cpp_build" not in path.parts and "__pycache__" not in path.parts
                    and "lpips_weights" not in path.parts and "sample" not in path.parts):
                out.append(path)
    return out


def leftovers(text: str) -> list[str]:
    """Old names the map does not know (a module added on the old layout, the vanished bench package)."""
    found = []
    for m in _DOTTED.finditer(text):
        first = f"{PKG}.{m.group(1).split('.')[1]}"
        if first in OLD_PACKAGES and _new_dotted(m.group(0)) is None:
            found.append(m.group(0))
    for m in re.finditer(r"(?<![\w.])from[ \t]+panoimager_ros[ \t]+import[ \t]+(\w+)", text):
        if not (REPO / PKG / m.group(1)).is_dir() and m.group(1) != "__version__":
            found.append(f"from {PKG} import {m.group(1)}")
    for m in _DOTTED.finditer(text):
        top = m.group(1).split(".")[1]
        if not ((REPO / PKG / top).is_dir() or (REPO / PKG / f"{top}.py").exists() or top.startswith("__")):
            found.append(m.group(0))
    return found


def rewrite_tree(check: bool) -> int:
    """Rewrite every file of the tree; returns how many files changed (or would change)."""
    changed = 0
    for path in _files():
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        new = rewrite_text(text, path.suffix == ".py")
        for name in leftovers(new):
            print(f"relayout: {path.relative_to(REPO)}: unknown old name {name!r} (add it to MOVES)", file=sys.stderr)
        if new != text:
            changed += 1
            print(f"relayout: {'would rewrite' if check else 'rewrote'} {path.relative_to(REPO)}")
            if not check:
                path.write_text(new)
    return changed


def main(argv: list[str] | None = None) -> int:
    """Move the files (unless --rewrite-only) and rewrite old names; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rewrite-only", action="store_true", help="do not move files, only rewrite old names")
    ap.add_argument("--check", action="store_true", help="with --rewrite-only: report, change nothing")
    args = ap.parse_args(argv)
    if not args.rewrite_only:
        move_files()
    changed = rewrite_tree(args.check)
    print(f"relayout: {changed} file(s) {'to rewrite' if args.check else 'rewritten'}")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Mutation score per module, each module against its own test files (mutmut; on demand, not in CI).

    .venv/bin/pip install -r requirements-mutation.txt
    PYTHONPATH=$PWD nice -n 15 .venv/bin/python tools/mutation.py panoimager_ros/prior/pairs.py --max-minutes 20

With no module named, every module of ``[tool.panoimager.mutation]`` in pyproject.toml runs, one
after the other; that table maps each module to its test files, ``[tool.mutmut]`` holds mutmut's
shared settings. Each module runs in a copy of the tree (git's files plus the built C++ kernels) in
a temporary folder, so the checkout is never mutated. Printed per module: the score (killed and
timed-out mutants over the mutants checked), the mutants checked of all generated, and the
surviving mutants by name (``--keep`` keeps the copy, where ``mutmut show NAME`` prints one's diff).
A run stopped by ``--max-minutes`` scores the mutants it checked and says how many it did not.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CPP_BUILD = Path("panoimager_ros/splat/_cpp_build")
KILLED = ("killed", "timeout")  # a mutant that makes its tests fail or hang is caught
UNCHECKED = ("not checked", "skipped")


@dataclass
class Score:
    """The outcome of one module's run."""

    module: str
    statuses: dict[str, str] = field(default_factory=dict)  # mutant name -> mutmut status
    stopped: bool = False  # the time cap ended the run

    @property
    def checked(self) -> list[str]:
        """The mutants whose tests ran."""
        return [n for n, s in self.statuses.items() if s not in UNCHECKED]

    @property
    def survivors(self) -> list[str]:
        """The checked mutants no test caught (survived, or no test reached them)."""
        return sorted(n for n in self.checked if self.statuses[n] not in KILLED)

    @property
    def percent(self) -> float:
        """Caught over checked, in percent."""
        checked = self.checked
        return 100.0 * (len(checked) - len(self.survivors)) / len(checked) if checked else 0.0

    def line(self) -> str:
        """One line: score, mutants checked of all, stop note."""
        note = " (stopped by --max-minutes)" if self.stopped else ""
        return (f"{self.module}: {self.percent:.1f} % killed, {len(self.checked) - len(self.survivors)} of "
                f"{len(self.checked)} checked mutants ({len(self.statuses)} generated){note}")


def modules_table(pyproject: Path = REPO / "pyproject.toml") -> dict[str, list[str]]:
    """``[tool.panoimager.mutation]``: module path -> its test files."""
    table = tomllib.loads(pyproject.read_text())["tool"]["panoimager"]["mutation"]
    return {str(k): [str(t) for t in v] for k, v in table.items()}


def module_config(pyproject_text: str, module: str, tests: list[str]) -> str:
    """pyproject.toml's text with ``[tool.mutmut]`` limited to ``module`` and its ``tests``."""
    header = "[tool.mutmut]\n"
    if header not in pyproject_text:
        raise SystemExit("pyproject.toml: expected a [tool.mutmut] table")
    extra = (f"only_mutate = {json.dumps([module])}\n"
             f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n")
    return pyproject_text.replace(header, header + extra, 1)


def copy_tree(dest: Path) -> None:
    """Git's files of the checkout (committed or not, not ignored) and the built C++ kernels into ``dest``."""
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, names):
        src = REPO / name
        if src.is_file() and not name.startswith(str(CPP_BUILD)):
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    if (REPO / CPP_BUILD).is_dir():
        shutil.copytree(REPO / CPP_BUILD, dest / CPP_BUILD, dirs_exist_ok=True)


def parse_results(text: str) -> dict[str, str]:
    """``mutmut results --all true``'s lines ``    name: status`` as a dict."""
    out = {}
    for line in text.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in name:
            out[name] = status
    return out


def run_module(module: str, tests: list[str], minutes: float, jobs: int, keep: bool) -> Score:
    """Run mutmut on one module in a fresh copy; the score of what it checked."""
    work = Path(tempfile.mkdtemp(prefix="mutation_"))
    try:
        copy_tree(work)
        cfg = work / "pyproject.toml"
        cfg.write_text(module_config(cfg.read_text(), module, tests))
        env = dict(os.environ, PYTHONPATH="", OMP_NUM_THREADS="1")
        mutmut = [sys.executable, "-m", "mutmut"]
        stopped = False
        with subprocess.Popen([*mutmut, "run", "--max-children", str(jobs)], cwd=work, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True) as proc:
            try:
                proc.wait(timeout=minutes * 60)
            except subprocess.TimeoutExpired:
                stopped = True
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait()
        res = subprocess.run([*mutmut, "results", "--all", "true"], cwd=work, env=env, capture_output=True, text=True)
        score = Score(module, parse_results(res.stdout), stopped)
        if not score.statuses:
            raise SystemExit(f"{module}: mutmut produced no result:\n{res.stdout[-2000:]}{res.stderr[-2000:]}")
        return score
    finally:
        if keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Score each named module (or every module of the table); print one line and its survivors each."""
    table = modules_table()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help=f"modules of [tool.panoimager.mutation] (default: all {len(table)})")
    parser.add_argument("--max-minutes", type=float, default=30.0, help="time cap of each module's run")
    parser.add_argument("--jobs", type=int, default=1, help="mutants tested at once")
    parser.add_argument("--keep", action="store_true", help="keep each module's copy (for mutmut show NAME)")
    parser.add_argument("--json", type=Path, help="also write the scores and survivors to this new file")
    args = parser.parse_args(argv)
    unknown = [m for m in args.modules if m not in table]
    if unknown:
        parser.error(f"not in [tool.panoimager.mutation]: {', '.join(unknown)}; known: {', '.join(table)}")
    if args.json is not None and args.json.exists():
        parser.error(f"--json {args.json}: exists already (never overwritten)")
    scores = []
    for module in args.modules or list(table):
        score = run_module(module, table[module], args.max_minutes, args.jobs, args.keep)
        print(score.line(), flush=True)
        for name in score.survivors:
            print(f"    survived: {name} ({score.statuses[name]})")
        scores.append(score)
    if args.json is not None:
        args.json.write_text(json.dumps({s.module: {"percent": round(s.percent, 1), "checked": len(s.checked),
                                                    "generated": len(s.statuses), "stopped": s.stopped,
                                                    "survivors": s.survivors} for s in scores}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

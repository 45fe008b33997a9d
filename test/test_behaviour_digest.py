"""Behaviour digest: the same outputs, bit for bit, as the stored run made before a refactor.

Two small deterministic runs, through the ``panoimager`` command in a fresh process with one
thread (OMP_NUM_THREADS=1, torch.set_num_threads(1)):

* ``refine`` of the bundled demo bag (sample/demo_bag) with tiny settings and ``--write-bag``;
* ``bench`` of the ``orbit`` procedural scene with the oracle prior, tiny settings.

Every deterministic output is hashed (sha256): poses.tum, both PLYs, the renders and completed
panoramas, results.mcap, report.json and metrics.json's rows less their timings, versions and paths. The
stored digest (test/data/behaviour_digest.json) was written before issue 15's package move; a
refactor that claims "nothing changes in behaviour" must leave it untouched.

Floating point results depend on the platform (torch build, CPU kernels, which rasterizer
backend ``auto`` picks), so the digest holds a platform key; on another platform the test
skips and says how to write a digest for it (the constants of the code have tests of their own, so
the skip hides no constant):

    PYTHONPATH=$PWD .venv/bin/python test/test_behaviour_digest.py --write --new-platform

A deliberate change of behaviour rewrites the digest, in its own commit, naming the outputs
expected to change (an entry's full name ``"refine demo_bag/poses.tum"`` or its file name
``poses.tum``); the write prints a per-entry diff and refuses, writing nothing, when an output it
was not told about changed too:

    PYTHONPATH=$PWD .venv/bin/python test/test_behaviour_digest.py --write poses.tum "report.json (less timings, versions, input path)"

A digest for another platform replaces every entry: ``--write --new-platform``. ``--diff`` prints
the per-entry diff and writes nothing. The script runs on the old flat layout too, so a digest of a
newer main (before merging it into the layered tree) is written with the checkout of main on the path:

    PYTHONPATH=/path/to/main/checkout .venv/bin/python test/test_behaviour_digest.py --write NAME...
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

DIGEST_FILE = Path(__file__).resolve().parent / "data" / "behaviour_digest.json"
# every preset key is set explicitly, so a change of preset or dataclass defaults alone is no behaviour change
TINY = ["max_pano_height=64", "charts.size=32", "completion.num_targets=2", "completion.size=32",
        "completion.pano_height=16", "splat.iterations=12", "splat.init_budget=600", "splat.max_gaussians=2000",
        "splat.densify.start_iter=4", "output.render_height=16", "seed=0"]
REFINE = ["prior.classical.feature_max_height=128", "prior.classical.feature_budget=1500",
          "prior.classical.depth_height=32", "prior.classical.num_depth_planes=16"]  # the classical prior, small
TIMING_KEYS = ("t_", "peak_rss_mib")  # bench row keys that measure time or memory, not behaviour
VOLATILE = ("timings_s", "timings", "time_s", "versions", "input")  # report.json keys (any depth): not behaviour


def _sets(pairs: list[str]) -> list[str]:
    return [x for kv in pairs for x in ("--set", kv)]


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_sha(obj: Any) -> str:
    return _sha(json.dumps(obj, sort_keys=True, allow_nan=True).encode())


def _scrub(obj: Any) -> Any:
    """``obj`` less the VOLATILE keys, at any depth."""
    if isinstance(obj, dict):
        return {k: _scrub(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    return obj


def _sample_bag() -> Path:
    import panoimager_ros

    root = Path(panoimager_ros.__file__).resolve().parent
    for sample in (root / "synthetic" / "sample", root / "bench" / "sample"):  # layered, or the old flat layout
        if sample.is_dir():
            return sample / "demo_bag"
    raise FileNotFoundError(f"no bundled sample below {root}")


def _refine_digest(work: Path) -> dict[str, str]:
    from panoimager_ros.cli import main

    out = work / "refine"
    rc = main(["refine", str(_sample_bag()), "-o", str(out), "--preset", "fast", "--num-panoramas", "3",
               "--prior", "classical", "--completion", "warp_inpaint", "--write-bag", *_sets(TINY + REFINE)])
    assert rc == 0, f"refine exited {rc}"
    digest = {}
    for path in sorted(p for p in out.rglob("*") if p.is_file() and p.name != "report.json"):
        digest[str(path.relative_to(out))] = _sha(path.read_bytes())
    report = _scrub(json.loads((out / "report.json").read_text()))
    digest["report.json (less timings, versions, input path)"] = _json_sha(report)
    return digest


def _bench_digest(work: Path) -> dict[str, str]:
    from panoimager_ros.cli import main

    out = work / "bench"
    rc = main(["bench", "-o", str(out), "--scenes", "orbit", "--prior", "oracle", "--preset", "fast",
               "--height", "64", *_sets(TINY)])
    assert rc == 0, f"bench exited {rc}"
    metrics = json.loads((out / "metrics.json").read_text())
    rows = [{k: v for k, v in row.items() if not k.startswith(TIMING_KEYS)} for row in metrics["rows"]]
    # metrics["notes"] are messages for people that name source files ("see eval/lpips.py"): not hashed
    return {"metrics.json rows (less timings)": _json_sha(rows)}


def platform_key() -> dict[str, str]:
    """What the floating point results depend on besides the code."""
    import numpy as np
    import torch

    from panoimager_ros.splat.rasterize import RasterBackend, resolve_backend

    return {"python": sys.version.split()[0], "numpy": np.__version__, "torch": torch.__version__,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "raster_backend": resolve_backend(RasterBackend.AUTO, torch.device("cpu")).value}


def compute() -> dict[str, Any]:
    """Run both jobs (this process, one thread) and return {platform, digests}."""
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="pano_digest_") as tmp:
        work = Path(tmp)
        digests = {"refine demo_bag": _refine_digest(work), "bench orbit oracle": _bench_digest(work)}
    return {"platform": platform_key(), "digests": digests}


def _compute_in_subprocess() -> dict[str, Any]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
    proc = subprocess.run([sys.executable, __file__, "--print"], env=env, capture_output=True, text=True,
                          timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def entry_diff(stored: dict[str, Any], here: dict[str, Any]) -> dict[str, tuple[str | None, str | None]]:
    """``{"job/name": (stored sha or None, new sha or None)}`` of every entry that differs, added or removed."""
    out: dict[str, tuple[str | None, str | None]] = {}
    for job in sorted(set(stored["digests"]) | set(here["digests"])):
        old, new = stored["digests"].get(job, {}), here["digests"].get(job, {})
        for name in sorted(set(old) | set(new)):
            if old.get(name) != new.get(name):
                out[f"{job}/{name}"] = (old.get(name), new.get(name))
    return out


def diff_lines(stored: dict[str, Any], here: dict[str, Any]) -> list[str]:
    """The per-entry diff, one line per platform key and entry that differs (short hashes)."""
    lines = [f"platform {k}: {stored['platform'].get(k)} -> {here['platform'].get(k)}"
             for k in sorted(set(stored["platform"]) | set(here["platform"]))
             if stored["platform"].get(k) != here["platform"].get(k)]
    for key, (old, new) in entry_diff(stored, here).items():
        lines.append(f"{key}: {(old or 'absent')[:12]} -> {(new or 'absent')[:12]}")
    return lines


def _matches(key: str, names: list[str]) -> bool:
    return any(key == n or key.split("/", 1)[1] == n for n in names)


def check_write(stored: dict[str, Any], here: dict[str, Any], expected: list[str],
                new_platform: bool = False) -> list[str]:
    """Why ``--write expected...`` must not rewrite the digest ([] when it may).

    Every entry that changed must be named in ``expected`` (full "job/name" or the file name), and
    the platform may change only with ``new_platform`` (which then accepts any entry). A name that
    matches no entry is refused too (a typo would otherwise accept nothing and look fine).
    """
    if new_platform:
        return []
    why = []
    if here["platform"] != stored["platform"]:
        why.append(f"the platform changed ({here['platform']}): pass --new-platform to write a digest for it")
    keys = {f"{job}/{name}" for d in (stored, here) for job, files in d["digests"].items() for name in files}
    why += [f"{n!r} names no entry of the digest" for n in expected if not any(_matches(k, [n]) for k in keys)]
    why += [f"{key} changed but was not named" for key in entry_diff(stored, here) if not _matches(key, expected)]
    return why


def test_outputs_match_the_stored_digest() -> None:
    stored = json.loads(DIGEST_FILE.read_text())
    here = _compute_in_subprocess()
    if here["platform"] != stored["platform"]:
        pytest.skip(f"digest stored for {stored['platform']}, this is {here['platform']}; write one for this "
                    f"platform with: python test/test_behaviour_digest.py --write --new-platform")
    lines = diff_lines(stored, here)
    assert not lines, "behaviour changed:\n" + "\n".join(lines)


# ---------------------------------------------------------------- the --write guard (no pipeline run)
def _digest(platform: str = "p1", **files: str) -> dict[str, Any]:
    return {"platform": {"torch": platform}, "digests": {"refine demo_bag": dict(files), "bench orbit oracle": {"rows": "r0"}}}


def test_write_refuses_an_unnamed_change_and_says_which() -> None:
    stored = _digest(**{"poses.tum": "a" * 64, "report.json": "b" * 64})
    here = _digest(**{"poses.tum": "c" * 64, "report.json": "d" * 64})
    assert check_write(stored, here, ["report.json"]) == ["refine demo_bag/poses.tum changed but was not named"]
    assert check_write(stored, here, ["report.json", "refine demo_bag/poses.tum"]) == []
    assert diff_lines(stored, here) == ["refine demo_bag/poses.tum: aaaaaaaaaaaa -> cccccccccccc",
                                        "refine demo_bag/report.json: bbbbbbbbbbbb -> dddddddddddd"]
    assert check_write(stored, stored, []) == [] and diff_lines(stored, stored) == []


def test_write_refuses_a_platform_change_a_typo_and_new_or_lost_entries() -> None:
    stored = _digest(**{"poses.tum": "a" * 64})
    moved = _digest("p2", **{"poses.tum": "a" * 64})
    assert check_write(stored, moved, [])[0].startswith("the platform changed")
    assert check_write(stored, moved, [], new_platform=True) == []
    assert diff_lines(stored, moved) == ["platform torch: p1 -> p2"]
    assert check_write(stored, stored, ["poses.tun"]) == ["'poses.tun' names no entry of the digest"]
    grown = _digest(**{"poses.tum": "a" * 64, "cloud.ply": "e" * 64})
    assert check_write(stored, grown, []) == ["refine demo_bag/cloud.ply changed but was not named"]
    assert check_write(grown, stored, []) == ["refine demo_bag/cloud.ply changed but was not named"]
    assert diff_lines(grown, stored) == ["refine demo_bag/cloud.ply: eeeeeeeeeeee -> absent"]
    assert check_write(stored, grown, ["cloud.ply"]) == []


def _main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", nargs="*", metavar="NAME", default=None,
                        help=f"rewrite {DIGEST_FILE}, where only the NAMEd outputs may have changed")
    parser.add_argument("--new-platform", action="store_true", help="with --write: a digest for this platform")
    parser.add_argument("--diff", action="store_true", help="print the per-entry diff to the stored digest")
    parser.add_argument("--print", action="store_true", help="print the digest as one JSON line")
    args = parser.parse_args()
    if args.write is not None or args.diff:
        result = _compute_in_subprocess()
        stored = json.loads(DIGEST_FILE.read_text()) if DIGEST_FILE.exists() else {"platform": {}, "digests": {}}
        print("\n".join(diff_lines(stored, result)) or "no entry changed")
        if args.diff:
            return 0
        why = [] if not DIGEST_FILE.exists() else check_write(stored, result, args.write, args.new_platform)
        if why:
            print("refusing to write the digest:\n  " + "\n  ".join(why), file=sys.stderr)
            return 1
        DIGEST_FILE.parent.mkdir(parents=True, exist_ok=True)
        DIGEST_FILE.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        print(f"wrote {DIGEST_FILE}")
        return 0
    result = compute()
    sys.stdout.flush()
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())

"""Tests of panoimager_ros/batch/command.py: ``panoimager batch`` on a local Ray of 2 workers.

One Ray for the module (its start is slow on 2 shared cores) and one batch of six inputs: three
small bags (two of them with the same name), a corrupt bag, a bag without images. The good outputs
must be byte for byte those of ``panoimager refine`` (the oracle) for the same input and seed, the
summary must say what the outputs hold, and ``--resume`` must rerun only the failed and partial ones.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
from pathlib import Path

import pytest

from panoimager_ros.cli import EXIT_INPUT, main
from panoimager_ros.io.output_contract import REPORT, is_previous_output
from panoimager_ros.io.tum import read_tum

TINY = ["--preset", "fast"] + [x for kv in ("charts.size=32", "completion.num_targets=2", "completion.size=32",
                                            "completion.pano_height=16", "splat.iterations=20",
                                            "splat.init_budget=300", "output.render_height=16",
                                            "prior.classical.depth_height=32", "prior.classical.num_depth_planes=16",
                                            "prior.classical.pair_candidates=1")
                               for x in ("--set", kv)]
TIMING_KEYS = ("timings_s", "time_s", "timings")  # report.json entries that are wall times, not results


def write_tiny_bag(path: Path, seed: int) -> Path:
    """A 3-panorama orbit at 128x64: a bag refine registers in seconds."""
    from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture
    from panoimager_ros.synthetic.writer import write_bag

    return write_bag(make_capture(TrajectoryKind.ORBIT, num_panos=3, height=64, seed=seed), path)


def write_imageless_bag(path: Path) -> Path:
    """A bag with a status topic and no image topic at all."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/slam/status", "std_msgs/msg/String", typestore=ts)
        writer.write(conn, 10**9, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="LOST"), "std_msgs/msg/String"))
    return path


def digest(folder: Path) -> dict[str, str]:
    """sha256 of every file of an output; report.json without its wall times (they differ run to run)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            if p.name == REPORT:
                data = json.dumps(_drop_times(json.loads(data)), sort_keys=True).encode()
            out[str(p.relative_to(folder))] = hashlib.sha256(data).hexdigest()
    return out


def _drop_times(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _drop_times(v) for k, v in obj.items() if k not in TIMING_KEYS and not k.endswith("_ms")}
    return [_drop_times(v) for v in obj] if isinstance(obj, list) else obj


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("fleet").resolve()
    return {"site_a_shift": write_tiny_bag(root / "site_a" / "shift", 0),
            "site_b_shift": write_tiny_bag(root / "site_b" / "shift", 1),
            "solo": write_tiny_bag(root / "solo", 2),
            "corrupt": _corrupt(root / "corrupt.mcap"),
            "no_images": write_imageless_bag(root / "no_images")}


def _corrupt(path: Path) -> Path:
    path.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 40)  # an mcap magic and then nothing readable
    return path


@pytest.fixture(scope="module")
def batch_run(local_ray, fleet, tmp_path_factory) -> tuple[int, Path]:
    out = tmp_path_factory.mktemp("batch") / "root"
    return main(["batch", *[str(p) for p in fleet.values()], "-o", str(out), "--workers", "2", *TINY]), out


def _summary(root: Path) -> dict[str, dict]:
    return {t["name"]: t for t in json.loads((root / "summary.json").read_text())["tasks"]}


def test_good_outputs_are_refines_and_bad_inputs_fail_alone(batch_run, fleet, tmp_path) -> None:
    rc, root = batch_run
    assert rc == 1  # some failed
    for name in ("site_a_shift", "site_b_shift", "solo"):
        ref = tmp_path / name
        assert main(["refine", str(fleet[name]), "-o", str(ref), *TINY]) == 0
        assert is_previous_output(root / name)
        assert digest(root / name) == digest(ref), name
    assert not (root / "corrupt").exists() and not (root / "no_images").exists()
    assert not list(root.glob("*.partial"))


def test_summary_says_what_the_outputs_hold(batch_run, fleet) -> None:
    _rc, root = batch_run
    rows = _summary(root)
    assert list(rows) == list(fleet)  # one row per input, in the order given
    for name in ("site_a_shift", "site_b_shift", "solo"):
        row, report = rows[name], json.loads((root / name / REPORT).read_text())
        assert row["status"] == "ok" and row["ran"] and row["reason"] == ""
        assert row["registered_panoramas"] == len(read_tum(root / name / "poses.tum")[0]) == 3
        assert row["motion_regime"] == report["regime"]["label"]
        psnrs = [v["psnr_db"] for v in report["selfcheck"]["views"]]
        assert row["worst_psnr_db"] == pytest.approx(min(psnrs))
        assert row["scale"] == "up_to_scale" and row["scale_source"] == "none" and row["seconds"] > 0
    assert rows["corrupt"]["status"] == "failed" and "corrupt.mcap" in rows["corrupt"]["reason"]
    assert rows["no_images"]["status"] == "failed" and "no image topic" in rows["no_images"]["reason"]
    assert all("\n" not in r["reason"] for r in rows.values())
    with open(root / "summary.csv", newline="") as fh:
        assert [r["status"] for r in csv.DictReader(fh)] == [r["status"] for r in rows.values()]


def test_resume_reruns_only_failed_and_partial_outputs(batch_run, fleet, capsys) -> None:
    _rc, root = batch_run
    before = {n: digest(root / n) for n in ("site_a_shift", "site_b_shift", "solo")}
    kept = {n: (root / n / "gaussians.ply").stat().st_mtime_ns for n in ("site_a_shift", "site_b_shift")}
    (root / "solo" / REPORT).unlink()  # a half-written output (as a killed worker could leave)
    capsys.readouterr()
    rc = main(["batch", *[str(p) for p in fleet.values()], "-o", str(root), "--workers", "2", "--resume", *TINY])
    assert rc == 1
    rows = _summary(root)
    assert {n for n, r in rows.items() if r["ran"]} == {"solo", "corrupt", "no_images"}
    assert {n: (root / n / "gaussians.ply").stat().st_mtime_ns for n in kept} == kept  # untouched
    assert {n: digest(root / n) for n in before} == before  # the partial one is whole again, the same
    assert rows["solo"]["status"] == "ok" and rows["site_a_shift"]["status"] == "ok"
    assert "2 of 5 inputs finished earlier" in capsys.readouterr().err


def test_bad_arguments_exit_2_before_any_task(tmp_path, fleet, capsys) -> None:
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    cases = [([str(fleet["solo"]), "-o", str(user)], "not a panoimager batch root"),
             ([str(tmp_path / "nope"), "-o", str(tmp_path / "r")], "does not exist"),
             ([str(fleet["solo"]), "-o", str(tmp_path / "r"), "--workers", "0"], "--workers"),
             ([str(fleet["solo"]), "-o", str(tmp_path / "r"), "--set", "splat.nope=1"], "splat.nope"),
             ([str(fleet["solo"]), "-o", str(fleet["solo"] / "r")], "inside the input")]
    for args, words in cases:
        assert main(["batch", *args, *TINY]) == EXIT_INPUT
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("panoimager: error:") and words in err[0], err
    assert sorted(p.name for p in user.iterdir()) == ["notes.txt"] and not (tmp_path / "r").exists()

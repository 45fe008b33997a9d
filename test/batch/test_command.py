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
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from panoimager_ros.batch.command import gpus_needed
from panoimager_ros.cli import EXIT_INPUT, main
from panoimager_ros.core.config import make_config
from panoimager_ros.io.output_contract import REPORT, is_previous_output
from panoimager_ros.io.tum import read_tum

TINY = ["--preset", "fast"] + [x for kv in ("charts.size=32", "completion.num_targets=2", "completion.size=32",
                                            "completion.pano_height=16", "splat.iterations=20",
                                            "splat.init_budget=300", "output.render_height=16",
                                            "prior.classical.depth_height=32", "prior.classical.num_depth_planes=16",
                                            "prior.classical.pair_candidates=1")
                               for x in ("--set", kv)]
TIMING_KEYS = ("timings_s", "time_s", "timings")  # report.json entries that are wall times, not results
GOOD = ("site_a_shift", "site_b_shift", "solo")  # the inputs that refine maps
KILLED = "solo"  # the task whose Ray worker the batch test kills once, mid-run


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
    ray.init(num_cpus=2, num_gpus=0, object_store_memory=80 * 1024**2, include_dashboard=False,
             logging_level=logging.WARNING, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def oracle(fleet, tmp_path_factory) -> Callable[[str], dict[str, str]]:
    """The digest of ``panoimager refine`` of a good input (1 thread, as a batch task), computed once."""
    import torch

    cache: dict[str, dict[str, str]] = {}

    def refine(name: str) -> dict[str, str]:
        if name not in cache:
            out, old = tmp_path_factory.mktemp("oracle") / name, torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                assert main(["refine", str(fleet[name]), "-o", str(out), *TINY]) == 0
            finally:
                torch.set_num_threads(old)
            cache[name] = digest(out)
        return cache[name]

    return refine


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


def _pids_holding(path: Path) -> list[int]:
    """Processes (not this one) that have ``path`` open."""
    target, pids = os.path.realpath(path), []
    for fds in Path("/proc").glob("[0-9]*/fd"):
        try:
            pid = int(fds.parent.name)
            if pid != os.getpid() and any(os.readlink(fd) == target for fd in fds.iterdir()):
                pids.append(pid)
        except (OSError, ValueError):
            continue
    return pids


def _kill_mid_task(root: Path, name: str, stop: threading.Event, killed: list[int]) -> None:
    """SIGKILL, once, the Ray worker running task ``name`` (the process holding its log open)."""
    log = root / ".batch" / "logs" / f"{name}.log"
    while not stop.is_set():
        if log.is_file():
            pids = _pids_holding(log)
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
        stop.wait(0.01)


@pytest.fixture(scope="module")
def batch_run(local_ray, fleet, tmp_path_factory) -> tuple[int, Path, list[int]]:
    """The batch of all six inputs on 2 workers; the worker of one good task is killed mid-run once."""
    out = tmp_path_factory.mktemp("batch") / "root"
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_mid_task, args=(out, KILLED, stop, killed), daemon=True)
    killer.start()
    try:
        rc = main(["batch", *[str(p) for p in fleet.values()], "-o", str(out), "--workers", "2", *TINY])
    finally:
        stop.set()
        killer.join()
    return rc, out, killed


def _summary(root: Path) -> dict[str, dict]:
    return {t["name"]: t for t in json.loads((root / "summary.json").read_text())["tasks"]}


def test_good_outputs_are_refines_and_bad_inputs_fail_alone(batch_run, oracle) -> None:
    rc, root, _killed = batch_run
    assert rc == 1  # some failed
    for name in GOOD:
        assert is_previous_output(root / name)
        assert digest(root / name) == oracle(name), name
    assert not (root / "corrupt").exists() and not (root / "no_images").exists()
    assert not list(root.glob("*.partial"))


def test_a_killed_worker_is_retried_by_ray(batch_run) -> None:
    _rc, root, killed = batch_run
    assert len(killed) == 1, "the task's worker was never seen running"
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)  # that worker is gone...
    row = _summary(root)[KILLED]
    assert row["status"] == "ok" and row["ran"] and row["reason"] == ""  # ...and its task ran again, whole


def test_summary_says_what_the_outputs_hold(batch_run, fleet) -> None:
    _rc, root, _killed = batch_run
    rows = _summary(root)
    assert list(rows) == list(fleet)  # one row per input, in the order given
    for name in GOOD:
        row, report = rows[name], json.loads((root / name / REPORT).read_text())
        assert row["status"] == "ok" and row["ran"] and row["reason"] == ""
        assert row["registered_panoramas"] == len(read_tum(root / name / "poses.tum")[0]) == 3
        assert row["motion_regime"] == report["regime"]["label"]
        psnrs = [v["psnr_db"] for v in report["selfcheck"]["views"]]
        assert row["worst_psnr_db"] == pytest.approx(min(psnrs))
        assert row["scale"] == "up_to_scale" and row["scale_source"] == "none" and row["seconds"] > 0
        assert row["threads"] == 1 and row["peak_rss_mb"] > 0  # --cpus-per-task 1: one torch/OpenMP thread
    assert rows["corrupt"]["status"] == "failed" and "corrupt.mcap" in rows["corrupt"]["reason"]
    assert rows["no_images"]["status"] == "failed" and "no image topic" in rows["no_images"]["reason"]
    assert all("\n" not in r["reason"] for r in rows.values())
    with open(root / "summary.csv", newline="") as fh:
        assert [r["status"] for r in csv.DictReader(fh)] == [r["status"] for r in rows.values()]


def test_resume_reruns_only_failed_and_partial_outputs(batch_run, fleet, capsys) -> None:
    _rc, root, _killed = batch_run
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
    assert main(["batch", *[str(fleet[n]) for n in GOOD], "-o", str(root), "--resume", *TINY]) == 0  # all ok
    assert "3 of 3 inputs finished earlier" in capsys.readouterr().err
    assert not any(r["ran"] for r in _summary(root).values())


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


def test_without_ray_the_tasks_run_one_after_another(fleet, oracle, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr("panoimager_ros.batch.command.import_ray", lambda: None)
    root = tmp_path / "root"
    assert main(["batch", str(fleet["solo"]), "-o", str(root), *TINY]) == 0  # every task succeeded
    assert "ray is not installed; running the 1 tasks one after another" in capsys.readouterr().err
    assert digest(root / "solo") == oracle("solo")
    summary = json.loads((root / "summary.json").read_text())
    assert summary["engine"] == "serial" and summary["tasks"][0]["pid"] == os.getpid()


def test_a_backend_on_cuda_asks_for_a_gpu() -> None:
    assert gpus_needed(make_config("fast")) == 0.0
    assert gpus_needed(make_config("fast", overrides=["splat.device=cuda"])) == 1.0
    assert gpus_needed(make_config("fast", prior="da3", overrides=["prior.da3.device=cuda:0"])) == 1.0
    assert gpus_needed(make_config("fast", overrides=["prior.da3.device=cuda:0"])) == 0.0  # not the prior in use


@pytest.mark.parametrize(("flag", "value"), [("--cpus-per-task", "3"), ("--gpus-per-task", "1")])
def test_a_task_the_ray_cannot_place_is_a_bad_argument(local_ray, fleet, tmp_path, capsys, flag, value) -> None:
    assert main(["batch", str(fleet["solo"]), "-o", str(tmp_path / "r"), flag, value, *TINY]) == EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"panoimager: error: {flag}") and "the local Ray has" in err[-1], err
    assert not (tmp_path / "r" / "solo").exists()


def test_ctrl_c_cancels_the_rest_and_keeps_finished_outputs(local_ray, fleet, tmp_path) -> None:
    """``panoimager batch --address auto`` in a process of its own, on the module's Ray, one task at a time."""
    root, logs = tmp_path / "root", tmp_path / "root" / ".batch" / "logs"
    env = {**os.environ, "RAY_ADDRESS": local_ray.get_runtime_context().gcs_address}
    cmd = [sys.executable, "-m", "panoimager_ros.cli", "batch", *[str(fleet[n]) for n in GOOD], "-o", str(root),
           "--address", "auto", "--cpus-per-task", "2", *TINY, "--set", "splat.iterations=150"]  # tasks of seconds
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline, started = time.monotonic() + 240, []
    while time.monotonic() < deadline and proc.poll() is None:
        done = [n for n in GOOD if (root / n / REPORT).is_file()]
        started = sorted(p.stem for p in logs.glob("*.log")) if logs.is_dir() else []
        if done and len(started) >= 2:
            break  # one output finished, the next task running
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len(started) == 2  # 2 CPUs per task on a Ray of 2: the third never started
    rows = _summary(root)
    finished = [n for n, r in rows.items() if r["status"] == "ok"]  # the first, the second if it won the race
    assert 1 <= len(finished) <= 2 and all(rows[n]["threads"] == 2 for n in finished)
    for name in finished:
        assert is_previous_output(root / name) and (root / name / "gaussians.ply").is_file()
    cancelled = set(GOOD) - set(finished)
    for name in cancelled:
        assert rows[name]["status"] == "cancelled" and rows[name]["reason"] == "cancelled (Ctrl-C)"
        assert not (root / name).exists()
    assert not list(root.glob("*.partial")) and not list(logs.glob("*.pid"))  # the stopped workers are gone
    assert f"{len(finished)} ok, 0 failed, {len(cancelled)} cancelled" in (root / "summary.md").read_text()

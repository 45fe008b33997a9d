"""``panoimager refine -o OUT`` never loses a user's files (the output contract, output_contract.py).

Refusals come before any work, so those cases are fast; two tests run real (tiny) refinements:
one replacing a previous output, and interrupted runs (SIGINT, SIGTERM) that must leave the old
output byte for byte and no ``OUT.partial``.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from panoimager_ros.cli import EXIT_INPUT, main
from panoimager_ros.cli_checks import install_termination_handler
from panoimager_ros.io.output_contract import MARKER, foreign_entries, is_previous_output

TINY = ["--preset", "fast"] + [x for kv in ("max_pano_height=64", "charts.size=32", "completion.num_targets=2",
                                            "completion.size=32", "completion.pano_height=16", "splat.iterations=5",
                                            "splat.init_budget=500", "output.render_height=16",
                                            "prior.mask.nadir_deg=0")  # no rig; 64-px inputs need every feature
                               for x in ("--set", kv)]


def _write_images(folder: Path) -> Path:
    """Four smooth random 128x64 ERP images, shifted copies of one another."""
    folder.mkdir()
    small = np.random.default_rng(1).random((6, 12, 3)).astype(np.float32)
    img = (cv2.resize(small, (128, 64), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)
    for i in range(4):
        cv2.imwrite(str(folder / f"img{i}.png"), np.roll(img, 8 * i, axis=1))
    return folder


@pytest.fixture
def image_folder(tmp_path) -> Path:
    return _write_images(tmp_path / "in")


@pytest.fixture(scope="module")
def made_output(tmp_path_factory) -> Path:
    """One real refine output (made once), copied by the tests that replace a previous output."""
    root = tmp_path_factory.mktemp("made")
    _write_images(root / "in")
    assert main(["refine", str(root / "in"), "-o", str(root / "out"), *TINY]) == 0
    assert foreign_entries(root / "out") == [] and is_previous_output(root / "out")  # the contract names all it writes
    return root / "out"


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _refine(capsys, *args: str) -> tuple[int, list[str]]:
    rc = main(["refine", *args])
    return rc, capsys.readouterr().err.strip().splitlines()


def _refused(rc: int, err: list[str], *words: str) -> None:
    assert rc == EXIT_INPUT and len(err) == 1 and err[0].startswith("panoimager: error: output folder"), err
    assert all(w in err[0] for w in words), err


def test_folder_with_user_notes_is_refused_even_with_force(tmp_path, image_folder, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    for force in ([], ["--force"]):
        rc, err = _refine(capsys, str(image_folder), "-o", str(out), *force, *TINY)
        _refused(rc, err, "notes.txt", *(["--force never"] if force else []))
    assert _snapshot(out) == {"notes.txt": b"my notes"} and sorted(os.listdir(tmp_path)) == ["in", "out"]


def test_output_equal_to_inside_or_around_the_input_is_refused(tmp_path, image_folder, capsys,
                                                               monkeypatch) -> None:
    before = _snapshot(image_folder)
    for out in (image_folder, image_folder / "out", tmp_path):
        rc, err = _refine(capsys, str(image_folder), "-o", str(out), "--force", *TINY)
        _refused(rc, err, "input")
    monkeypatch.chdir(tmp_path / "in")
    rc, err = _refine(capsys, ".", "-o", ".", *TINY)  # `-o .` used to run everything, then crash
    _refused(rc, err, "input")
    assert _snapshot(image_folder) == before and sorted(os.listdir(tmp_path)) == ["in"]


def test_existing_file_and_foreign_partial_are_refused(tmp_path, image_folder, capsys) -> None:
    target = tmp_path / "f.txt"
    target.write_text("data")
    rc, err = _refine(capsys, str(image_folder), "-o", str(target), "--force", *TINY)
    _refused(rc, err, "existing file")
    (tmp_path / "out.partial").mkdir()
    (tmp_path / "out.partial" / "draft.md").write_text("mine")
    rc, err = _refine(capsys, str(image_folder), "-o", str(tmp_path / "out"), *TINY)
    assert rc == EXIT_INPUT and len(err) == 1 and "out.partial" in err[0]
    assert target.read_text() == "data" and (tmp_path / "out.partial" / "draft.md").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["f.txt", "in", "out.partial"]


def test_previous_output_is_replaced_and_an_older_one_needs_force(tmp_path, image_folder, made_output,
                                                                  capsys) -> None:
    out = tmp_path / "out"
    shutil.copytree(made_output, out)
    capsys.readouterr()
    first = _snapshot(out)
    assert MARKER in first and "report.json" in first
    (out / MARKER).unlink()  # as an older version wrote it: contract names only, no marker
    rc, err = _refine(capsys, str(image_folder), "-o", str(out), *TINY)
    _refused(rc, err, "--force")
    assert main(["refine", str(image_folder), "-o", str(out), "--force", *TINY]) == 0
    second = _snapshot(out)
    assert sorted(second) == sorted(first) and MARKER in second
    assert sorted(os.listdir(tmp_path)) == ["in", "out"]  # no .partial or .old left beside it


def _spawn(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "panoimager_ros.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 128 + signal.SIGTERM)])
def test_interrupted_run_keeps_the_old_output(tmp_path, image_folder, made_output, sig, code) -> None:
    out = tmp_path / "out"
    shutil.copytree(made_output, out)
    old = _snapshot(out)
    slow = TINY + ["--set", "splat.iterations=100000"]
    proc = _spawn(["refine", str(image_folder), "-o", str(out), *slow], tmp_path)
    watchdog = threading.Timer(120, proc.kill)  # a hang fails the test instead of blocking the suite
    watchdog.start()
    lines = []
    while True:  # wait until a fit starts (the pose pass or the fit), i.e. deep inside the work
        line = proc.stderr.readline()
        lines.append(line)
        if "splat:" in line or "pose_pass:" in line or not line:
            break
    time.sleep(0.5)
    proc.send_signal(sig)
    _out, rest = proc.communicate(timeout=120)
    watchdog.cancel()
    err = "".join(lines) + rest
    assert proc.returncode == code, f"rc {proc.returncode}:\n{err[-4000:]}"
    assert "Traceback" not in err and err.strip().splitlines()[-1] in ("panoimager: interrupted",
                                                                      "panoimager: terminated")
    assert _snapshot(out) == old and sorted(os.listdir(tmp_path)) == ["in", "out"]


SIGNAL_IN_WRITE = """
import os, signal, sys
from pathlib import Path
from panoimager_ros.cli_checks import install_termination_handler
from panoimager_ros.io.atomic import atomic_dir
install_termination_handler()
with atomic_dir(Path(sys.argv[1])) as tmp:
    (tmp / "report.json").write_text("new")
    os.kill(os.getpid(), int(sys.argv[2]))
    raise SystemExit("signal not delivered")
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_while_writing_removes_partial_and_keeps_old(tmp_path, sig) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER).write_text("{}")
    (out / "report.json").write_text("old")
    proc = subprocess.run([sys.executable, "-c", SIGNAL_IN_WRITE, str(out), str(int(sig))], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert proc.returncode != 0 and "signal not delivered" not in proc.stderr
    assert (out / "report.json").read_text() == "old" and sorted(os.listdir(tmp_path)) == ["out"]


def test_sigint_handler_raises_a_keyboardinterrupt_subclass_and_restores() -> None:
    """A plain KeyboardInterrupt that escapes nested code (an import) makes CPython end the process by
    SIGINT (rc -2) even after the CLI caught it; the handler raises a subclass, so rc stays 130."""
    from panoimager_ros.cli_checks import Interrupted, Terminated

    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    restore = install_termination_handler()
    try:
        for sig, kind in ((signal.SIGINT, Interrupted), (signal.SIGTERM, Terminated)):
            with pytest.raises(kind, match=f"^signal {int(sig)}$") as caught:
                os.kill(os.getpid(), sig)
                time.sleep(5)  # the handler runs before this ends
            assert type(caught.value) is not KeyboardInterrupt
        assert issubclass(Interrupted, KeyboardInterrupt)  # every `except KeyboardInterrupt` cleanup still runs
    finally:
        restore()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before

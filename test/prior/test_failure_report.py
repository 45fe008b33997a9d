"""A run whose panoramas cannot be registered: one error line naming the pairs, and report.json with the reasons."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from panoimager_ros.cli import EXIT_INPUT, main
from panoimager_ros.io.output_contract import write_marker
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture


@pytest.fixture(scope="module")
def unrelated_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("unrelated")
    a = make_capture(TrajectoryKind.ORBIT, num_panos=1, height=64, seed=1).panoramas[0].image
    b = make_capture(TrajectoryKind.ORBIT, num_panos=1, height=64, seed=8).panoramas[0].image[::-1]
    for k, img in enumerate((a, b)):
        cv2.imwrite(str(folder / f"pano_{k}.png"), cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR))
    return folder


def _refine(folder, out, capsys):
    rc = main(["refine", str(folder), "-o", str(out), "--preset", "fast", "--num-panoramas", "2",
               "--set", "splat.iterations=5"])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_failure_writes_report_and_names_pairs(unrelated_folder, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    rc, err = _refine(unrelated_folder, out, capsys)
    assert rc == EXIT_INPUT
    assert "only 1 of 2 could be registered" in err[-1] and "(0, 1)" in err[-1] and "First thing to try" in err[-1]
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["error"] in err[-1]
    reg = report["prior"]["registration"]
    assert [p["features"] > 0 for p in reg["panoramas"]] == [True, True]
    pair = reg["pairs"][0]
    assert (pair["i"], pair["j"]) == (0, 1) and pair["rejected"] and "matches" in pair
    assert not (out / "poses.tum").exists()
    assert (out / ".panoimager-output").is_file()  # ours: a rerun may replace it
    rc, _ = _refine(unrelated_folder, out, capsys)
    assert rc == EXIT_INPUT and json.loads((out / "report.json").read_text())["status"] == "failed"


def test_failure_never_touches_existing_outputs(unrelated_folder, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()  # a previous, complete output: the contract lets a run replace it, a failure must not
    write_marker(out)
    (out / "report.json").write_text('{"status": "done"}\n')
    (out / "poses.tum").write_text("keep me\n")
    rc, _ = _refine(unrelated_folder, out, capsys)
    assert rc == EXIT_INPUT
    assert (out / "poses.tum").read_text() == "keep me\n"
    assert json.loads((out / "report.json").read_text()) == {"status": "done"}
    assert json.loads((tmp_path / "out.failed_report.json").read_text())["status"] == "failed"

"""Tests of panoimager_ros/cli.py: argument handling and the bad-input contract.

Each bad input must give a non-zero exit code and a one-line error naming the input.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from panoimager_ros.cli import EXIT_INPUT, main, parse_pose
from panoimager_ros.core.errors import InputError


def _run_refine(capsys, *args: str) -> tuple[int, str]:
    rc = main(["refine", *args])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err[-1] if err else ""


@pytest.mark.parametrize("case", ["missing", "empty_bag", "no_image_topic", "named_topic", "encoding", "non_erp",
                                  "one_frame", "truncated", "odom_topic"])
def test_bad_input_exit_code_and_one_line(case, tmp_path, make_bag, pano, capsys) -> None:
    extra: list[str] = []
    named = None
    if case == "missing":
        src = tmp_path / "missing.mcap"
        named = "missing.mcap"
    elif case == "empty_bag":
        src = tmp_path / "empty.mcap"
        src.write_bytes(b"")
        named = "empty.mcap"
    elif case == "no_image_topic":
        src = make_bag(strings=["LOST"])
        named = "no image topic"
    elif case == "named_topic":
        src = make_bag([pano(1), pano(2)])
        extra = ["--image-topic", "/nope"]
        named = "/nope"
    elif case == "encoding":
        src = make_bag([pano(1), pano(2)], encoding="yuv422")
        named = "yuv422"
    elif case == "non_erp":
        src = make_bag([np.zeros((20, 30, 3), np.uint8)] * 2)
        extra = ["--image-topic", "/camera/pano/image_raw"]
        named = "2:1"
    elif case == "one_frame":
        src = make_bag([pano(1)])
        named = "at least 2"
    elif case == "odom_topic":
        src = make_bag([pano(1), pano(2)])
        extra = ["--odom-topic", "/no_odom"]
        named = "--odom-topic /no_odom"
    else:
        src = make_bag([pano(1), pano(2)])
        mcap = next(src.glob("*.mcap"))
        mcap.write_bytes(mcap.read_bytes()[:150])
        named = str(src.name)
    rc, line = _run_refine(capsys, str(src), "-o", str(tmp_path / "out"), *extra)
    assert rc == EXIT_INPUT
    assert line.startswith("panoimager: error:") and named in line
    assert not (tmp_path / "out").exists()


def test_unknown_set_key_lists_valid_keys(tmp_path, make_bag, pano, capsys) -> None:
    rc, line = _run_refine(capsys, str(make_bag([pano(1), pano(2)])), "-o", str(tmp_path / "o"),
                           "--set", "splat.nope=3")
    assert rc == EXIT_INPUT and "splat.nope" in line and "splat.iterations" in line


def test_unwritable_output_dir(tmp_path, make_bag, pano, capsys) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    rc, line = _run_refine(capsys, str(make_bag([pano(1), pano(2)])), "-o", str(blocker / "sub" / "out"))
    assert rc == EXIT_INPUT and "blocker" in line


def test_parse_pose_known_value_and_error() -> None:
    pose = parse_pose("1 2 3 0 0 0.7071067811865476 0.7071067811865476")  # 90 deg about z, quat xyzw
    np.testing.assert_allclose(pose[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    with pytest.raises(InputError, match="^--pose:"):
        parse_pose("1 2 3")


def test_render_needs_a_result_folder(tmp_path, capsys) -> None:
    rc = main(["render", str(tmp_path), "--pose", "0 0 0 0 0 0 1", "-o", str(tmp_path / "x.png")])
    assert rc == EXIT_INPUT and "gaussians.ply" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x.png")


def test_refine_then_render_end_to_end(tmp_path, capsys) -> None:
    from panoimager_ros.io.tum import read_tum
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind
    from panoimager_ros.synthetic.writer import write_bag

    bag = write_bag(make_capture(TrajectoryKind.ORBIT, num_panos=3, height=64), tmp_path / "bag")
    out = tmp_path / "out"
    tiny = ["max_pano_height=64", "charts.size=32", "completion.num_targets=2", "completion.size=32",
            "completion.pano_height=16", "splat.iterations=5", "splat.init_budget=500", "output.render_height=16"]
    args = ["refine", str(bag), "-o", str(out), "--preset", "fast", "--num-panoramas", "3"]
    assert main(args + [x for kv in tiny for x in ("--set", kv)]) == 0
    printed = capsys.readouterr().out
    assert f"outputs in {out}" in printed and "summary: 3 of 3 panoramas registered" in printed
    stamps, poses = read_tum(out / "poses.tum")
    assert len(poses) == 3 and list(stamps) == sorted(stamps)
    png, depth = tmp_path / "r.png", tmp_path / "d.npy"
    assert main(["render", str(out), "--pose", "0 0 0 0 0 0 1", "--size", "32x16", "-o", str(png),
                 "--depth", str(depth)]) == 0
    import cv2

    assert cv2.imread(str(png)).shape == (16, 32, 3) and np.load(depth).shape == (16, 32)
    assert main(["render", str(out), "--poses", str(out / "poses.tum"), "--size", "32x16", "-o",
                 str(tmp_path / "many")]) == 0
    assert len(list((tmp_path / "many").glob("render_*.png"))) == 3
    assert main(["render", str(out), "--pose", "0 0 0 0 0 0 1", "--size", "30x16", "-o", str(png)]) == EXIT_INPUT
    _blend_photos_at_a_capture(out, tmp_path, capsys)


def _blend_photos_at_a_capture(out, tmp_path, capsys) -> None:
    """At a captured pose the photo blend (default: RESULT holds inputs/) gives back that photo, which the 5-step
    Gaussians do not; without inputs/ auto draws the Gaussians and --blend photos is refused in one line."""
    import shutil

    import cv2

    from panoimager_ros.eval.metrics import psnr

    assert len(list((out / "inputs").glob("input_*.png"))) == 3
    capsys.readouterr()
    views = {}
    for blend in ("auto", "gaussian"):  # at the captured poses (poses.tum)
        assert main(["render", str(out), "--poses", str(out / "poses.tum"), "--size", "128x64", "-o",
                     str(tmp_path / blend), "--blend", blend]) == 0
        views[blend] = cv2.imread(str(tmp_path / blend / "render_000.png"))
    assert "photos blended" in capsys.readouterr().out
    photo = cv2.resize(cv2.imread(str(out / "inputs" / "input_000.png")), (128, 64), interpolation=cv2.INTER_AREA)
    band = slice(10, 54)
    assert psnr(photo[band], views["auto"][band], data_range=255) > psnr(photo[band], views["gaussian"][band],
                                                                         data_range=255) + 3.0
    shutil.rmtree(out / "inputs")
    pose = "0 0 0 0 0 0 1"
    assert main(["render", str(out), "--pose", pose, "--size", "32x16", "-o", str(tmp_path / "g.png")]) == 0
    assert "no inputs/" in capsys.readouterr().out
    assert main(["render", str(out), "--pose", pose, "--size", "32x16", "-o", str(tmp_path / "p.png"),
                 "--blend", "photos"]) == EXIT_INPUT
    assert "inputs" in capsys.readouterr().err and not (tmp_path / "p.png").exists()


def test_refine_with_odometry_writes_a_metric_z_up_map(tmp_path, capsys) -> None:
    import json
    from dataclasses import replace

    from panoimager_ros.io.tum import read_tum
    from panoimager_ros.synthetic.odometry import odometry_from_gt
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind
    from panoimager_ros.synthetic.writer import ODOM_TOPIC, write_bag

    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=64)
    gt = [p.world_from_cam_gt for p in cap.panoramas]
    bag = write_bag(replace(cap, odometry=odometry_from_gt(gt, [p.stamp for p in cap.panoramas])), tmp_path / "bag")
    out = tmp_path / "out"
    tiny = ["max_pano_height=64", "charts.size=32", "completion.num_targets=2", "completion.size=32",
            "completion.pano_height=16", "splat.iterations=5", "splat.init_budget=500", "output.render_height=16"]
    args = ["refine", str(bag), "-o", str(out), "--preset", "fast", "--num-panoramas", "3", "--odom-topic", ODOM_TOPIC]
    assert main(args + [x for kv in tiny for x in ("--set", kv)]) == 0
    capsys.readouterr()
    frames = json.loads((out / "report.json").read_text())["frames"]
    assert frames["scale_source"] == "odometry" and frames["up_source"] == "odometry"
    assert frames["odometry"]["source"] == ODOM_TOPIC and np.array(frames["map_from_odom"]).shape == (4, 4)
    assert "# camera_frame: body_rep103" in (out / "poses.tum").read_text()
    _, optical = read_tum(out / "poses.tum")
    centres = np.array([p[:3, 3] for p in optical])
    gt_centres = np.array([g[:3, 3] for g in gt])
    extent = lambda c: max(np.linalg.norm(a - b) for a in c for b in c)  # noqa: E731
    assert extent(centres) == pytest.approx(extent(gt_centres), rel=0.25)  # metres, as the odometry says
    assert np.all(np.abs(centres[:, 2] - centres[0, 2]) < 0.1 * extent(gt_centres))  # a level orbit stays level


@pytest.mark.parametrize("how, key", [
    (["--set", "splat.iterations=0"], "splat.iterations"),
    (["--set", "splat.densify.interval=0"], "splat.densify.interval"),
    (["--set", "prior.classical.ratio_test=2"], "prior.classical.ratio_test"),
    ("config:splat:\n  lr:\n    colors: -1\n", "splat.lr.colors"),
    ("config:charts.size: 4\n", "charts.size"),
])
def test_bad_config_value_is_one_line_before_any_work(how, key, tmp_path, monkeypatch, capsys) -> None:
    """Every path (--set, --config) validates the whole tree before the input is read; the key is full."""
    from panoimager_ros.io import inputs

    def _no_read(*_a: object, **_k: object) -> None:
        raise AssertionError("the input was read before the config was checked")

    monkeypatch.setattr(inputs, "read_frames", _no_read)
    if isinstance(how, str):
        f = tmp_path / "c.yaml"
        f.write_text(how.removeprefix("config:"))
        how = ["--config", str(f)]
    rc, line = _run_refine(capsys, str(tmp_path / "in.mcap"), "-o", str(tmp_path / "o"), *how)
    assert rc == EXIT_INPUT and line.startswith(f"panoimager: error: config '{key}': ")
    assert not (tmp_path / "o").exists()


def test_choices_derive_from_the_enums() -> None:
    import argparse

    from panoimager_ros.cli import build_parser
    from panoimager_ros.completion.config import CompletionKind
    from panoimager_ros.core.presets import Preset
    from panoimager_ros.prior.kinds import PriorKind

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for command in ("refine", "bench"):
        actions = {a.dest: a for a in sub.choices[command]._actions}
        assert actions["preset"].choices == [p.value for p in Preset]
        assert actions["prior"].choices == [k.value for k in PriorKind]
    refine = {a.dest: a for a in sub.choices["refine"]._actions}
    assert refine["completion"].choices == [k.value for k in CompletionKind]
    assert refine["preset"].default == Preset.DEFAULT.value

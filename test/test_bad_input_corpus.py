"""The bad-input corpus: every case ends with exactly one line on stderr, exit 2, no traceback.

Each case runs ``panoimager ...`` in its own process (test/corpus_runner.py forks one per case
from a fresh interpreter), in a folder of its own, and must
  * exit with 2,
  * print exactly one line on stderr, naming the input (``words``), and no traceback,
  * leave the files it was given exactly as they were (``keep``), and
  * never run a module a bag names (``this/msg/Zen`` printed the Zen of Python).
Cases that need a real refinement (replacing a previous output, interrupting a run) are in
test_cli_output.py.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

TEST_DIR = Path(__file__).resolve().parent
REPO = TEST_DIR.parent
POSE = "0 0 0 0 0 0 1"


@dataclass
class Case:
    name: str  # pytest id
    argv: list[str]  # arguments of `panoimager`
    words: tuple[str, ...]  # each must appear in the one stderr line
    cwd: Path  # folder the case runs in
    keep: list[Path] = field(default_factory=list)  # files / folders that must be unchanged


def _snapshot(paths: list[Path]) -> dict[str, bytes]:
    snap: dict[str, bytes] = {}
    for root in paths:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        snap.update({str(p): p.read_bytes() for p in files})
        snap.update({f"{p}/": b"" for p in ([root] if root.is_dir() else []) + list(root.rglob("*")) if p.is_dir()})
    return snap


def _folder(path: Path, files: dict[str, bytes]) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (path / name).write_bytes(data)
    return path


def _png_folder(path: Path, pano, n: int = 4) -> Path:
    import cv2

    path.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(path / f"img{i}.png"), pano(i + 1))
    return path


def _load_conftest():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_corpus_conftest", TEST_DIR / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _bag_maker(root: Path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    image_msg = _load_conftest()._image_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    count = [0]

    def make(images=None, encoding="rgb8", strings=None) -> Path:
        count[0] += 1
        path = root / f"bag{count[0]}"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            if images:
                conn = writer.add_connection("/camera/pano/image_raw", "sensor_msgs/msg/Image", typestore=ts)
                for i, img in enumerate(images):
                    msg = image_msg(ts, img, 1.0 + 0.5 * i, encoding)
                    writer.write(conn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            if strings:
                sconn = writer.add_connection("/slam/status", "std_msgs/msg/String", typestore=ts)
                for i, text in enumerate(strings):
                    writer.write(sconn, int((1.0 + 0.5 * i) * 1e9),
                                 ts.serialize_cdr(ts.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))
        return path

    return make


def _raw_bag(path: Path, topic: str, msgtype: str) -> Path:
    """A one-message bag whose topic name / type is whatever the case needs (rosbags checks neither)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    if msgtype not in ts.types:
        ts.register(get_types_from_msg("string data", msgtype))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        writer.write(conn, 1, ts.serialize_cdr(ts.types[msgtype](data="x"), msgtype))
    return path


def _can_write(folder: Path) -> bool:
    try:
        (folder / ".panoimager_probe").write_bytes(b"")
    except OSError:
        return False
    (folder / ".panoimager_probe").unlink()
    return True


def _cases(tmp: Path, make_bag, pano) -> list[Case]:
    from panoimager_ros.splat.export import write_cloud_ply, write_gaussians_ply

    good_bag = make_bag([pano(1), pano(2)])
    imgs = _png_folder(tmp / "imgs", pano)
    cases: list[Case] = []

    def add(name: str, argv: list[str], *words: str, cwd: Path = tmp, keep: tuple[Path, ...] = ()) -> None:
        cases.append(Case(name, argv, words, cwd, list(keep)))

    # ---- refine: inputs
    add("refine_missing_input", ["refine", str(tmp / "nope.mcap"), "-o", str(tmp / "o")], "nope.mcap", "does not exist")
    (tmp / "empty.mcap").write_bytes(b"")
    add("refine_empty_bag", ["refine", str(tmp / "empty.mcap"), "-o", str(tmp / "o")], "empty.mcap")
    add("refine_no_image_topic", ["refine", str(make_bag(strings=["x"])), "-o", str(tmp / "o")], "no image topic")
    add("refine_unknown_topic", ["refine", str(good_bag), "-o", str(tmp / "o"), "--image-topic", "/nope"], "/nope")
    add("refine_encoding", ["refine", str(make_bag([pano(1), pano(2)], encoding="yuv422")), "-o", str(tmp / "o")],
        "yuv422")
    add("refine_not_2to1", ["refine", str(make_bag([np.zeros((20, 30, 3), np.uint8)] * 2)), "-o", str(tmp / "o"),
                            "--image-topic", "/camera/pano/image_raw"], "2:1")
    add("refine_tiny_frames", ["refine", str(make_bag([pano(1, 2), pano(2, 2)])), "-o", str(tmp / "o")],
        "at least 64x32", "4x2", "feature matching")
    add("refine_one_frame", ["refine", str(make_bag([pano(1)])), "-o", str(tmp / "o")], "at least 2")
    trunc = make_bag([pano(1), pano(2)])
    mcap = next(trunc.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:150])
    add("refine_truncated_bag", ["refine", str(trunc), "-o", str(tmp / "o")], trunc.name)
    _folder(tmp / "badpng", {"a.png": b"not a png", "b.png": b"nor this"})
    add("refine_undecodable_image", ["refine", str(tmp / "badpng"), "-o", str(tmp / "o")], "a.png", "decode")
    # ---- refine: config and arguments
    add("refine_unknown_key", ["refine", str(good_bag), "-o", str(tmp / "o"), "--set", "splat.nope=3"], "splat.nope")
    add("refine_bad_value", ["refine", str(good_bag), "-o", str(tmp / "o"), "--set", "splat.iterations=-3"],
        "splat.iterations")
    add("refine_missing_config", ["refine", str(good_bag), "-o", str(tmp / "o"), "--config", str(tmp / "c.yaml")],
        "c.yaml")
    add("refine_bad_preset", ["refine", str(good_bag), "-o", str(tmp / "o"), "--preset", "ultra"], "--preset", "ultra")
    add("refine_no_output", ["refine", str(good_bag)], "-o/--output")
    # ---- refine: the output contract (data loss)
    notes = _folder(tmp / "notes", {"notes.txt": b"my notes"})
    add("refine_out_user_folder", ["refine", str(imgs), "-o", str(notes)], "notes.txt", keep=(notes, imgs))
    add("refine_out_user_folder_force", ["refine", str(imgs), "-o", str(notes), "--force"], "--force never",
        keep=(notes, imgs))
    add("refine_out_is_input", ["refine", str(imgs), "-o", str(imgs)], "is or contains the input", keep=(imgs,))
    add("refine_out_inside_input", ["refine", str(imgs), "-o", str(imgs / "out")], "inside the input", keep=(imgs,))
    add("refine_out_dot", ["refine", "imgs", "-o", "."], "input", keep=(imgs,))
    (tmp / "f.txt").write_bytes(b"data")
    add("refine_out_existing_file", ["refine", str(imgs), "-o", str(tmp / "f.txt")], "existing file",
        keep=(tmp / "f.txt",))
    (tmp / "blocker").write_bytes(b"a file")
    add("refine_out_parent_is_file", ["refine", str(imgs), "-o", str(tmp / "blocker" / "sub")], "blocker",
        keep=(tmp / "blocker",))
    # ---- render
    res = _folder(tmp / "res", {})  # no gaussians.ply: for the cases refused before the model is read
    good = _folder(tmp / "good", {})  # a readable model: for the output cases
    n = 4
    write_gaussians_ply(good / "gaussians.ply", np.zeros((n, 3), np.float32), np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                        np.full((n, 3), -2, np.float32), np.zeros(n, np.float32), np.full((n, 3), 0.5, np.float32))
    add("render_pose_nan", ["render", str(res), "--pose", "0 0 0 0 0 0 nan", "-o", str(tmp / "r.png")], "--pose", "finite")
    add("render_pose_inf", ["render", str(res), "--pose", "0 0 inf 0 0 0 1", "-o", str(tmp / "r.png")], "finite")
    add("render_pose_zero_quat", ["render", str(res), "--pose", "1 2 3 0 0 0 0", "-o", str(tmp / "r.png")], "quaternion")
    add("render_pose_count", ["render", str(res), "--pose", "1 2 3", "-o", str(tmp / "r.png")], "7 numbers")
    add("render_size_not_2to1", ["render", str(res), "--pose", POSE, "--size", "30x16", "-o", str(tmp / "r.png")], "2:1")
    add("render_size_tiny", ["render", str(res), "--pose", POSE, "--size", "4x2", "-o", str(tmp / "r.png")], "16x8")
    add("render_out_is_folder", ["render", str(good), "--pose", POSE, "-o", str(res)], "is a folder", keep=(res,))
    add("render_out_existing_file", ["render", str(good), "--pose", POSE, "-o", str(tmp / "f.txt")], "exists", "--force",
        keep=(tmp / "f.txt",))
    ro = _folder(tmp / "ro", {})
    ro.chmod(0o555)
    if not _can_write(ro) or (Path("/sys").is_dir() and not _can_write(ro := Path("/sys"))):  # root ignores 0555
        add("render_out_read_only", ["render", str(good), "--pose", POSE, "-o", str(ro / "panoimager_x.png")],
            "writable")
    add("render_missing_ply", ["render", str(res), "--pose", POSE, "-o", str(tmp / "r.png")], "gaussians.ply")
    add("render_result_missing", ["render", str(tmp / "nores"), "--pose", POSE, "-o", str(tmp / "r.png")], "nores")
    corrupt = _folder(tmp / "corrupt", {"gaussians.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"})
    add("render_corrupt_ply", ["render", str(corrupt), "--pose", POSE, "-o", str(tmp / "r.png")], "gaussians.ply",
        "PLY", keep=(corrupt,))
    wrong = _folder(tmp / "wrong", {})
    write_cloud_ply(wrong / "gaussians.ply", np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8))
    add("render_ply_not_gaussians", ["render", str(wrong), "--pose", POSE, "-o", str(tmp / "r.png")], "missing properties")
    nanply = _folder(tmp / "nanply", {})
    (nanply / "gaussians.ply").write_bytes((good / "gaussians.ply").read_bytes())
    raw = bytearray((nanply / "gaussians.ply").read_bytes())
    start = raw.index(b"end_header\n") + len(b"end_header\n")
    raw[start:start + 4] = np.array([np.nan], "<f4").tobytes()  # x of the first Gaussian
    (nanply / "gaussians.ply").write_bytes(bytes(raw))
    add("render_ply_non_finite", ["render", str(nanply), "--pose", POSE, "-o", str(tmp / "r.png")], "non-finite")
    add("render_poses_missing_tum", ["render", str(res), "--poses", str(tmp / "p.tum"), "-o", str(tmp / "many")], "p.tum")
    (tmp / "nan.tum").write_text("0 nan 0 0 0 0 0 1\n")
    add("render_poses_nan", ["render", str(res), "--poses", str(tmp / "nan.tum"), "-o", str(tmp / "many")], "finite")
    (tmp / "ok.tum").write_text("0 0 0 0 0 0 0 1\n")
    add("render_poses_out_user_folder", ["render", str(good), "--poses", str(tmp / "ok.tum"), "-o", str(notes)],
        "notes.txt", keep=(notes,))
    # ---- bench
    add("bench_tiny_height", ["bench", "-o", str(tmp / "b"), "--height", "4"], "--height", "at least 32")
    add("bench_out_user_folder", ["bench", "-o", str(notes)], "notes", "metrics.json", keep=(notes,))
    add("bench_unknown_scene", ["bench", "-o", str(tmp / "b"), "--scenes", "castle"], "castle")
    # ---- replay
    add("replay_invalid_topic_name", ["replay", str(_raw_bag(tmp / "badtopic", "/bad topic!", "std_msgs/msg/String")),
                                      "--rate", "0"], "/bad topic!", "topic name")
    add("replay_unknown_type", ["replay", str(_raw_bag(tmp / "zen", "/z", "this/msg/Zen")), "--rate", "0"],
        "this/msg/Zen", "not a known")
    add("replay_missing_bag", ["replay", str(tmp / "nobag")], "nobag")
    add("replay_negative_rate", ["replay", str(good_bag), "--rate", "-1"], "rate")
    add("replay_unknown_topic", ["replay", str(good_bag), "--topics", "/nope"], "/nope")
    add("replay_bad_argument", ["replay", str(good_bag), "--rate"], "--rate")
    return cases


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """(cases, results, snapshots before, snapshots after): all cases run once, in one runner."""
    tmp = tmp_path_factory.mktemp("corpus")
    cases = _cases(tmp, _bag_maker(tmp / "bags"), _load_conftest().smooth_pano)
    before = [_snapshot(c.keep) for c in cases]
    spec, out = tmp / "cases.json", tmp / "results.json"
    spec.write_text(json.dumps([{"argv": c.argv, "cwd": str(c.cwd)} for c in cases]))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, str(TEST_DIR / "corpus_runner.py"), str(spec), str(out)], env=env, check=True,
                   timeout=600)
    results = json.loads(out.read_text())
    after = [_snapshot(c.keep) for c in cases]
    return {c.name: (c, r, b, a) for c, r, b, a in zip(cases, results, before, after)}


CASE_NAMES = [
    "refine_missing_input", "refine_empty_bag", "refine_no_image_topic", "refine_unknown_topic", "refine_encoding",
    "refine_not_2to1", "refine_tiny_frames", "refine_one_frame", "refine_truncated_bag", "refine_undecodable_image",
    "refine_unknown_key", "refine_bad_value", "refine_missing_config", "refine_bad_preset", "refine_no_output",
    "refine_out_user_folder", "refine_out_user_folder_force", "refine_out_is_input", "refine_out_inside_input",
    "refine_out_dot", "refine_out_existing_file", "refine_out_parent_is_file",
    "render_pose_nan", "render_pose_inf", "render_pose_zero_quat", "render_pose_count", "render_size_not_2to1",
    "render_size_tiny", "render_out_is_folder", "render_out_existing_file", "render_out_read_only",
    "render_missing_ply", "render_result_missing", "render_corrupt_ply", "render_ply_not_gaussians",
    "render_ply_non_finite",
    "render_poses_missing_tum", "render_poses_nan", "render_poses_out_user_folder",
    "bench_tiny_height", "bench_out_user_folder", "bench_unknown_scene",
    "replay_invalid_topic_name", "replay_unknown_type", "replay_missing_bag", "replay_negative_rate",
    "replay_unknown_topic", "replay_bad_argument",
]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_bad_input_one_line_exit_2(corpus, name) -> None:
    if name not in corpus:
        pytest.skip("no read-only folder can be made here")
    case, res, before, after = corpus[name]
    lines = res["stderr"].strip().splitlines()
    assert res["rc"] == 2, f"{case.argv}: rc {res['rc']}\n{res['stderr']}"
    assert len(lines) == 1 and "Traceback" not in res["stderr"], f"{case.argv}:\n{res['stderr']}"
    assert re.match(r"(panoimager( [a-z]+)?: error: |panoimager_replay: )", lines[0]), lines[0]
    assert all(w in lines[0] for w in case.words), f"expected {case.words} in: {lines[0]}"
    assert after == before, f"{case.argv} changed the files it was given"
    assert "Beautiful is better than ugly" not in res["stdout"] + res["stderr"]


def test_corpus_lists_every_case(corpus) -> None:
    assert set(corpus) - {"render_out_read_only"} <= set(CASE_NAMES) and len(corpus) >= len(CASE_NAMES) - 1


def test_refusals_write_nothing(corpus, tmp_path_factory) -> None:
    """No refused case created an output: no ``o``, ``r.png``, ``many`` or ``b`` beside the inputs."""
    case = corpus["refine_missing_input"][0]
    assert not any((case.cwd / n).exists() for n in ("o", "o.partial", "r.png", "many"))

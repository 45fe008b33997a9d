"""Tests of the TUM trajectory reader/writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose
from panoimager_ros.io.tum import format_tum_line, read_tum, write_tum


def _poses(n: int = 5) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3)) for _ in range(n)]


def test_round_trip(tmp_path: Path) -> None:
    poses = _poses()
    stamps = [1_700_000_000.0 + 0.5 * i for i in range(5)]
    path = write_tum(tmp_path / "poses.tum", stamps, poses)
    got_stamps, got = read_tum(path)
    np.testing.assert_allclose(got_stamps, stamps, atol=1e-9)
    for a, b in zip(got, poses):
        np.testing.assert_allclose(a, b, atol=1e-8)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["poses.tum"]  # no temp file left behind


def test_line_format_is_xyzw() -> None:
    # 90 deg about z: quat_wxyz = (cos 45, 0, 0, sin 45) -> the line ends with "qz qw"
    pose = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])), [1.0, 2.0, 3.0])
    vals = [float(x) for x in format_tum_line(4.0, pose).split()]
    np.testing.assert_allclose(vals, [4.0, 1, 2, 3, 0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)


def test_comments_blank_lines_and_unnormalised_quaternion(tmp_path: Path) -> None:
    p = tmp_path / "t.tum"
    p.write_text("# header\n\n1.0 0 0 0 0 0 0 2\n  # indented comment\n2.0 1 0 0 0 0 0 1\n")
    stamps, poses = read_tum(p)
    np.testing.assert_allclose(stamps, [1.0, 2.0])
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(poses[1][:3, 3], [1, 0, 0])


@pytest.mark.parametrize("line", ["1 2 3", "1 0 0 0 0 0 0 x", "1 0 0 0 0 0 0 0", "1 0 0 nan 0 0 0 1",
                                  "1 0 0 0 0 0 0 1 9"])
def test_malformed_lines_raise(tmp_path: Path, line: str) -> None:
    p = tmp_path / "bad.tum"
    p.write_text("# ok\n0 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(InputError, match=":3"):
        read_tum(p)


def test_an_unknown_camera_frame_header_is_named(tmp_path: Path) -> None:
    p = tmp_path / "frame.tum"
    p.write_text("# camera_frame: sideways\n0 0 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match="expected camera_frame optical or body_rep103, got 'sideways'"):
        read_tum(p)


def test_bad_inputs_raise(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"^TUM file .*missing\.tum: expected a readable text file"):
        read_tum(tmp_path / "missing.tum")
    with pytest.raises(InputError, match="^stamps:"):
        write_tum(tmp_path / "x.tum", [0.0], _poses(2))
    with pytest.raises(InputError, match="^world_from_cam:"):
        write_tum(tmp_path / "x.tum", [0.0], [np.eye(3)])

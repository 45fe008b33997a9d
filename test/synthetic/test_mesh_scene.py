"""Tests of the Bitterli living-room renderer (skipped when ../shared or trimesh is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import erp_directions, pixel_to_dir
from panoimager_ros.geometry.se3 import invert_pose, make_pose
from panoimager_ros.synthetic import mesh_scene as ms
from panoimager_ros.synthetic.trajectories import TrajectoryKind, level_pose

_SCENE_FILES = (Path(ms.DEFAULT_ROOT) / "scene.xml").is_file()
pytestmark = [  # two reasons: no ../shared is on the CI allowlist (test/conftest.py), a missing package is not
    pytest.mark.skipif(not _SCENE_FILES, reason=f"no ../shared: the living-room scene is absent ({ms.DEFAULT_ROOT})"),
    pytest.mark.skipif(_SCENE_FILES and not ms.mesh_scene_available(),
                       reason="the living-room scene is here but trimesh/embreex (requirements-dev.txt) do not import"),
]


@pytest.fixture(scope="module")
def scene() -> ms.MeshScene:
    return ms.load_mesh_scene()


def test_unavailable_folder(tmp_path: Path) -> None:
    assert not ms.mesh_scene_available(tmp_path)
    with pytest.raises(InputError, match=r"^mesh scene .*: expected scene\.xml"):
        ms.load_mesh_scene(tmp_path)


def test_scene_is_z_up_and_textured(scene: ms.MeshScene) -> None:
    lo, hi = scene.mesh.bounds
    assert abs(lo[2]) < 0.01 and 2.8 < hi[2] < 2.95  # floor at z = 0, ceiling ~2.88 m
    assert sum(m.texture is not None for m in scene.materials) == 3  # floor, table wood, painting
    assert len(scene.face_material) == len(scene.mesh.faces)


def test_floor_known_distance(scene: ms.MeshScene) -> None:
    origin = np.array(ms.MESH_CENTER)
    trace = ms.mesh_tracer(scene)
    dirs = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    t, rgb = trace(origin, dirs, np.full(2, 0.01), True)
    assert t[0] == pytest.approx(origin[2], abs=1e-6)  # the floor plane z = 0
    assert 2.8 - origin[2] < t[1] < 2.9 - origin[2]
    assert rgb is not None and rgb.shape == (2, 3)
    assert ms.clearance(scene, origin) > 0.3


def test_erp_bottom_row_hits_floor(scene: ms.MeshScene) -> None:
    pose = level_pose(np.array(ms.MESH_CENTER), 0.5)
    rgb, depth = ms.render_erp(scene, pose, 32, 64)
    assert rgb.shape == (32, 64, 3) and depth.dtype == np.float32
    d_world = erp_directions(32, 64)[-1] @ pose[:3, :3].T
    np.testing.assert_allclose(depth[-1] * -d_world[:, 2], ms.MESH_CENTER[2], rtol=1e-5)
    assert (depth > 0).mean() > 0.9 and rgb.std() > 10


def test_pinhole_agrees_with_erp(scene: ms.MeshScene) -> None:
    pose = level_pose(np.array(ms.MESH_CENTER), 2.0)
    h, w = 32, 64
    _, depth_e = ms.render_erp(scene, pose, h, w, supersample=1)
    for v, u in [(20, 37), (28, 10)]:
        assert depth_e[v, u] > 0
        z = pixel_to_dir(np.array(u), np.array(v), w, h)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        world_from_pin = make_pose(pose[:3, :3] @ np.stack([x, np.cross(z, x), z], axis=1), pose[:3, 3])
        k = np.array([[20.0, 0, 1.0], [0, 20.0, 1.0], [0, 0, 1]])
        _, z_p = ms.render_pinhole(scene, invert_pose(world_from_pin), k, 3, 3, supersample=1)
        assert z_p[1, 1] == pytest.approx(depth_e[v, u], rel=1e-5)


def test_make_mesh_capture(scene: ms.MeshScene) -> None:
    cap = ms.make_mesh_capture(TrajectoryKind.ROTATION, num_panos=2, height=16, seed=0)
    assert cap.name == "living_room_rotation" and len(cap.panoramas) == 2 and len(cap.held_out) == 4
    centres = np.array([p.world_from_cam_gt[:3, 3] for p in cap.panoramas])
    for pano in cap.panoramas:
        assert pano.image.shape == (16, 32, 3) and pano.depth_gt.shape == (16, 32)
        assert (pano.depth_gt > 0).mean() > 0.9
    for h in cap.held_out:
        assert 0.2 <= np.min(np.linalg.norm(centres - h[:3, 3], axis=1)) <= 0.4
        assert ms.clearance(scene, h[:3, 3]) > 0.3
    from panoimager_ros.synthetic.scenes import render_scene_erp

    _, depth = render_scene_erp(cap.scene, cap.panoramas[1].world_from_cam_gt, 16, 32)
    np.testing.assert_array_equal(depth, cap.panoramas[1].depth_gt)

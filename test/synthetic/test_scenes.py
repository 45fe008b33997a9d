"""Tests of the procedural room: ray casting, ERP/pinhole renders, trajectories, captures."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import erp_directions, pixel_to_dir
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import BODY_FROM_OPTICAL, invert_pose, make_pose
from panoimager_ros.synthetic.scenes import (
    CAMERA_HEIGHT,
    STAMP_STEP,
    Box,
    TrajectoryKind,
    cast_rays,
    default_room,
    held_out_poses,
    level_pose,
    make_capture,
    make_trajectory,
    render_erp,
    render_pinhole,
    render_scene_erp,
    render_scene_pinhole,
)
from panoimager_ros.synthetic.textures import hash_u32, layer_weight, surface_texture
from panoimager_ros.synthetic.trajectories import DEFAULT_CENTER

ROOM = default_room()
ORIGIN = np.array([0.1, -0.1, 1.4])


def test_cast_known_distances() -> None:
    dirs = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0], [0, -1.0, 0], [0, 1.0, 0]])
    hits = cast_rays(ROOM, ORIGIN, dirs)
    # +x: cabinet front face at x = 2.35; up: ceiling 2.8; down: floor 0; -y: wall y = -2.5; +y: wall y = 2.5
    expected = [2.35 - 0.1, 2.8 - 1.4, 1.4, 2.5 - 0.1, 2.5 + 0.1]
    np.testing.assert_allclose(hits.t, expected, atol=1e-12)
    np.testing.assert_array_equal(hits.axis, [0, 2, 2, 1, 1])
    assert hits.surface[0] == 6 * 1 + 0  # furniture box 1, x axis, lo face
    np.testing.assert_allclose(hits.point, ORIGIN + hits.t[:, None] * dirs)


def test_cast_oblique_hits_lie_on_box_faces() -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = cast_rays(ROOM, ORIGIN, d)
    assert np.all(np.isfinite(hits.t)) and np.all(hits.t > 0)
    # every hit point is on the surface: clearance ~ 0 (inside the shell, outside the furniture)
    clear = np.array([ROOM.clearance(p) for p in hits.point[:300]])
    np.testing.assert_allclose(clear, 0.0, atol=1e-9)


def test_camera_outside_free_space_raises() -> None:
    with pytest.raises(InputError, match="^camera centre:"):
        cast_rays(ROOM, np.array([2.6, 0.0, 1.0]), np.array([[1.0, 0.0, 0.0]]))  # inside the cabinet
    with pytest.raises(InputError, match="^camera centre:"):
        render_erp(ROOM, make_pose(np.eye(3), [10.0, 0.0, 1.0]), 8, 16)


def test_erp_shape_determinism_and_ceiling_depth() -> None:
    pose = level_pose(ORIGIN, 0.3)
    rgb, depth = render_erp(ROOM, pose, 32, 64, supersample=1)
    assert rgb.shape == (32, 64, 3) and rgb.dtype == np.uint8
    assert depth.shape == (32, 64) and depth.dtype == np.float32
    rgb2, depth2 = render_erp(ROOM, pose, 32, 64, supersample=1)
    np.testing.assert_array_equal(rgb, rgb2)
    assert rgb.std() > 10  # textured, not flat
    # row 0 looks up: all rays hit the ceiling at ray depth (2.8 - z) / d_z
    d_world = erp_directions(32, 64)[0] @ pose[:3, :3].T
    np.testing.assert_allclose(depth[0], (2.8 - ORIGIN[2]) / d_world[:, 2], rtol=1e-6)
    rgb_seed, _ = render_erp(default_room(seed=5), pose, 32, 64, supersample=1)
    assert np.abs(rgb_seed.astype(int) - rgb.astype(int)).mean() > 5


def test_erp_depth_matches_cast_rays() -> None:
    pose = level_pose(ORIGIN, 1.1)
    _, depth = render_erp(ROOM, pose, 24, 48)
    dirs = erp_directions(24, 48).reshape(-1, 3) @ pose[:3, :3].T
    np.testing.assert_allclose(depth.reshape(-1), cast_rays(ROOM, ORIGIN, dirs).t, rtol=1e-6)


def test_pinhole_z_depth_is_ray_depth_times_cos() -> None:
    pose = level_pose(ORIGIN, -0.7)
    k = np.array([[30.0, 0, 19.5], [0, 30.0, 14.5], [0, 0, 1]])
    _, z = render_pinhole(ROOM, invert_pose(pose), k, 30, 40)
    rays = pixel_rays(k, 30, 40).reshape(-1, 3)
    unit = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    t = cast_rays(ROOM, ORIGIN, unit @ pose[:3, :3].T).t
    np.testing.assert_allclose(z.reshape(-1), t * unit[:, 2], rtol=1e-6)
    assert np.all(z.reshape(-1) < t)  # off-axis pixels: z-depth below ray depth


def test_erp_and_pinhole_agree_on_shared_direction() -> None:
    pose = level_pose(ORIGIN, 0.4)
    h, w = 32, 64
    rgb_e, depth_e = render_erp(ROOM, pose, h, w, supersample=1)
    v, u = 20, 37
    d_cam = pixel_to_dir(np.array(u), np.array(v), w, h)  # (3,)
    z = d_cam / np.linalg.norm(d_cam)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    erp_from_pin = np.stack([x, np.cross(z, x), z], axis=1)  # columns: pinhole axes in the ERP camera frame
    world_from_pin = make_pose(pose[:3, :3] @ erp_from_pin, ORIGIN)
    f = h / np.pi  # same angular pixel size as the ERP rows, so the texture filtering matches
    k = np.array([[f, 0, 2.0], [0, f, 2.0], [0, 0, 1]])
    rgb_p, z_p = render_pinhole(ROOM, invert_pose(world_from_pin), k, 5, 5, supersample=1)
    np.testing.assert_allclose(z_p[2, 2], depth_e[v, u], rtol=1e-6)
    np.testing.assert_allclose(rgb_p[2, 2].astype(int), rgb_e[v, u].astype(int), atol=1)


def test_texture_layer_fading_and_hash() -> None:
    np.testing.assert_allclose(layer_weight(1.0, np.array([0.1, 0.25, 1 / 3, 0.5, 1.0])), [1, 1, 0.5, 0, 0], atol=1e-6)
    h1 = hash_u32(np.arange(-5, 5), 3)
    np.testing.assert_array_equal(h1, hash_u32(np.arange(-5, 5), 3))
    assert len(np.unique(h1)) == 10
    sid = np.zeros(500, dtype=np.int64)
    uv = np.random.default_rng(0).uniform(0, 3, (500, 2))
    fine = surface_texture(sid, uv, np.full(500, 1e-3))
    coarse = surface_texture(sid, uv, np.full(500, 10.0))  # every layer faded: the flat base colour
    assert fine.std(axis=0).mean() > 0.05
    np.testing.assert_allclose(coarse, np.repeat(coarse[:1], 500, axis=0))
    assert np.abs(fine.mean(axis=0) - coarse[0]).max() < 0.08  # fading keeps the mean colour


def _yaws(poses: list[np.ndarray]) -> np.ndarray:
    fwd = np.array([p[:3, 2] for p in poses])  # optical z axis in the world
    return np.arctan2(fwd[:, 1], fwd[:, 0])


@pytest.mark.parametrize("kind", list(TrajectoryKind))
def test_trajectories_are_level_and_free(kind: TrajectoryKind) -> None:
    poses = make_trajectory(kind, num=5, seed=2)
    assert len(poses) == 5
    for p in poses:
        np.testing.assert_allclose(p[:3, 1], [0, 0, -1], atol=1e-12)  # optical y (down) is world -z
        np.testing.assert_allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3), atol=1e-12)
        assert abs(p[2, 3] - CAMERA_HEIGHT) < 0.1
        assert ROOM.clearance(p[:3, 3]) > 0.5
    assert make_trajectory(kind, seed=2)[1].tolist() == make_trajectory(kind, seed=2)[1].tolist()


def test_rotation_trajectory_properties() -> None:
    poses = make_trajectory(TrajectoryKind.ROTATION, num=6, seed=1)
    c = np.array([p[:3, 3] for p in poses])
    assert np.linalg.norm(c - c.mean(0), axis=1).max() < 0.05
    gaps = np.diff(np.sort(np.mod(_yaws(poses), 2 * np.pi)))
    assert gaps.max() < np.radians(90) and gaps.min() > np.radians(30)  # spread over 360 deg


def test_line_and_orbit_trajectory_properties() -> None:
    c = np.array([p[:3, 3] for p in make_trajectory(TrajectoryKind.LINE, num=5, seed=4)])
    sv = np.linalg.svd(c - c.mean(0), compute_uv=False)
    extent = np.linalg.norm(c[-1] - c[0])
    assert 0.1 < extent < 0.6 and sv[1] / sv[0] < 0.1  # a few tens of cm, near collinear
    c = np.array([p[:3, 3] for p in make_trajectory(TrajectoryKind.ORBIT, num=4, seed=4)])
    sv = np.linalg.svd(c - c.mean(0), compute_uv=False)
    baseline = max(np.linalg.norm(a - b) for a in c for b in c)
    assert baseline > 0.7 and sv[1] / sv[0] > 0.3  # wide and two-dimensional


def test_held_out_poses_distance_and_free_space() -> None:
    poses = make_trajectory(TrajectoryKind.ORBIT, seed=0)
    room = default_room()
    held = held_out_poses(poses, num=6, seed=3, is_free=lambda p: room.clearance(p) > 0.3)
    centres = np.array([p[:3, 3] for p in poses])
    assert len(held) == 6
    for h in held:
        nearest = np.min(np.linalg.norm(centres - h[:3, 3], axis=1))
        assert 0.2 <= nearest <= 0.4
        assert ROOM.clearance(h[:3, 3]) > 0.3
    with pytest.raises(InputError, match="^poses:"):
        held_out_poses(poses, num=2, is_free=lambda p: False, max_tries=50)


def test_make_capture() -> None:
    cap = make_capture(TrajectoryKind.LINE, num_panos=3, height=16, seed=1)
    assert cap.name == "room_line" and len(cap.panoramas) == 3 and len(cap.held_out) == 4
    for i, pano in enumerate(cap.panoramas):
        assert pano.image.shape == (16, 32, 3) and pano.depth_gt.shape == (16, 32)
        assert pano.index == i and pano.world_from_cam_gt is not None
        _, depth = render_erp(cap.scene, pano.world_from_cam_gt, 16, 32)
        np.testing.assert_array_equal(depth, pano.depth_gt)
    np.testing.assert_allclose(np.diff([p.stamp for p in cap.panoramas]), STAMP_STEP)


def test_box_clearance() -> None:
    b = Box((0, 0, 0), (1, 1, 1))
    assert b.clearance(np.array([2.0, 0.5, 0.5])) == pytest.approx(1.0)
    assert b.clearance(np.array([0.5, 0.5, 0.9])) == pytest.approx(-0.1)
    assert BODY_FROM_OPTICAL.shape == (3, 3)
    pts = np.array([[2.0, 0.5, 0.5], [0.5, 0.5, 0.9], [2.0, 2.0, 0.5]])
    np.testing.assert_allclose(b.clearances(pts), [1.0, -0.1, np.sqrt(2.0)])


def test_room_clearances_match_the_scalar_form() -> None:
    pts = np.random.default_rng(0).uniform(-3.5, 3.5, size=(500, 3))
    got = ROOM.clearances(pts)
    assert got.shape == (500,)
    np.testing.assert_allclose(got, [ROOM.clearance(p) for p in pts], atol=1e-12)


def test_render_scene_dispatch() -> None:
    pose = level_pose(ORIGIN, 0.2)
    np.testing.assert_array_equal(render_scene_erp(ROOM, pose, 8, 16)[1], render_erp(ROOM, pose, 8, 16)[1])
    k = np.array([[5.0, 0, 2.0], [0, 5.0, 2.0], [0, 0, 1]])
    np.testing.assert_array_equal(render_scene_pinhole(ROOM, invert_pose(pose), k, 5, 5)[1],
                                  render_pinhole(ROOM, invert_pose(pose), k, 5, 5)[1])
    with pytest.raises(InputError, match="^scene:"):
        render_scene_erp("not a scene", pose, 8, 16)


@pytest.mark.parametrize("jitter", [0.0, 0.02, 0.10])
def test_rotation_jitter_sets_the_wobble(jitter: float) -> None:
    poses = make_trajectory(TrajectoryKind.ROTATION, num=8, seed=3, jitter=jitter)
    c = np.array([p[:3, 3] for p in poses])
    r = np.linalg.norm(c - np.array(DEFAULT_CENTER), axis=1)
    assert r.max() <= jitter + 1e-12 and r.min() >= 0.4 * jitter - 1e-12
    with pytest.raises(InputError, match="jitter"):
        make_trajectory(TrajectoryKind.ROTATION, jitter=-0.01)


def test_open_scene_renders_sky_at_infinity() -> None:
    from panoimager_ros.synthetic.scenes import make_capture, sky_color

    cap = make_capture(TrajectoryKind.LINE, num_panos=2, height=32, seed=0, outdoor=True, radius=2.0)
    assert cap.name == "outdoor_line" and cap.scene.sky
    depth, rgb = cap.panoramas[0].depth_gt, cap.panoramas[0].image.astype(np.float64) / 255.0
    sky = depth == 0
    assert sky[:8].mean() > 0.9 and not sky[-8:].any()  # the zenith is sky, the ground is not
    assert rgb[sky][:, 2].mean() > rgb[sky][:, 0].mean()  # bluish
    up = sky_color(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    assert up.shape == (2, 3) and up[0, 2] > up[0, 0]
    closed = make_capture(TrajectoryKind.LINE, num_panos=1, height=16, seed=0)
    assert (closed.panoramas[0].depth_gt > 0).all()  # the room has a ceiling

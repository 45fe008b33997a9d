"""Tests of panoimager_ros/splat/photo_blend.py: novel views blended from the photos by the map's depth.

A rendered room stands in for the map: its exact ray depth places the target's pixels, so the
photos warped into a novel pose must reproduce the room's own render of that pose, where a
flat grey "map render" is far off. Wrong geometry (a depth that disagrees with the photos) must
leave the map's render untouched.
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.eval.metrics import psnr
from panoimager_ros.splat.blend_config import PhotoBlendConfig
from panoimager_ros.splat.photo_blend import PhotoBlendRenderer, SourcePhoto, blend_photos
from panoimager_ros.synthetic.scenes import make_capture, render_scene_erp
from panoimager_ros.synthetic.trajectories import TrajectoryKind

H = 48


@pytest.fixture(scope="module")
def capture():
    return make_capture(TrajectoryKind.ORBIT, 4, H, seed=0, radius=0.4)


def _truth(cap, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rgb, depth = render_scene_erp(cap.scene, pose, H, 2 * H, 2)
    return rgb.astype(np.float64) / 255.0, np.asarray(depth, np.float64)


def _novel_pose(cap) -> np.ndarray:
    pose = np.array(cap.panoramas[0].world_from_cam_gt, np.float64)
    pose[:3, 3] = np.mean([p.world_from_cam_gt[:3, 3] for p in cap.panoramas], axis=0) + [0.05, 0.0, 0.08]
    return pose


def _sources(cap, wall_m: float | None = None) -> list[SourcePhoto]:
    """The captures with their exact depth, or with a wall ``wall_m`` in front of each (every point occluded)."""
    out = []
    for p in cap.panoramas:
        rgb, depth = _truth(cap, p.world_from_cam_gt)
        seen = depth if wall_m is None else np.full_like(depth, wall_m)
        out.append(SourcePhoto(rgb, seen, np.asarray(p.world_from_cam_gt, np.float64)))
    return out


def test_photos_warped_by_exact_depth_reproduce_the_novel_view(capture) -> None:
    pose = _novel_pose(capture)
    gt, depth = _truth(capture, pose)
    grey = np.full_like(gt, 0.5)
    out = blend_photos(grey, depth, pose, _sources(capture))
    band = slice(H // 6, H - H // 6)
    assert psnr(gt[band], out.image[band], data_range=1.0) > psnr(gt[band], grey[band], data_range=1.0) + 10.0
    assert psnr(gt[band], out.image[band], data_range=1.0) > 24.0
    assert out.photo_weight[band].mean() > 0.9


def test_a_depth_that_disagrees_with_the_photos_leaves_the_map_render(capture) -> None:
    pose = _novel_pose(capture)
    gt, depth = _truth(capture, pose)
    grey = np.full_like(gt, 0.5)
    out = blend_photos(grey, depth, pose, _sources(capture, wall_m=0.05))  # every point hidden
    assert np.abs(out.image - grey).max() < 1e-6 and out.photo_weight.max() < 1e-6
    none = blend_photos(grey, np.zeros_like(depth), pose, _sources(capture))  # the map has no depth here
    assert np.abs(none.image - grey).max() < 1e-6


def test_the_photo_whose_ray_is_closest_dominates(capture) -> None:
    pose = np.array(capture.panoramas[1].world_from_cam_gt, np.float64)
    _gt, depth = _truth(capture, pose)
    src = _sources(capture)
    red, blue = (SourcePhoto(np.zeros_like(s.image) + c, s.depth, s.world_from_cam)
                 for s, c in ((src[1], [1.0, 0.0, 0.0]), (src[3], [0.0, 0.0, 1.0])))
    out = blend_photos(np.zeros_like(red.image), depth, pose, [red, blue])
    seen = out.photo_weight > 0.5
    assert seen.mean() > 0.5 and np.median(out.image[seen][:, 0]) > 0.9  # the capture at the target wins


def test_renderer_draws_the_capture_depth_once_per_height(capture) -> None:
    calls: list[int] = []

    def draw(pose: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
        calls.append(height)
        rgb, depth = render_scene_erp(capture.scene, pose, height, 2 * height, 1)
        return rgb / 255.0, depth

    photos = [(p.image, p.world_from_cam_gt) for p in capture.panoramas]
    blender = PhotoBlendRenderer(draw, photos)
    first = blender.render(_novel_pose(capture), H // 2)
    blender.render(_novel_pose(capture), H // 2)
    assert first.image.shape == (H // 2, H, 3) and calls.count(H // 2) == len(photos) + 2


def test_bad_parameters_and_inputs_are_named() -> None:
    with pytest.raises(ConfigError, match="output.photo_blend.angle_sigma_deg"):
        PhotoBlendConfig(angle_sigma_deg=0.0)
    with pytest.raises(ConfigError, match="output.photo_blend.window"):
        PhotoBlendConfig(window=0)
    with pytest.raises(ConfigError, match="output.photo_blend.pick_softness"):
        PhotoBlendConfig(pick_softness=-1.0)
    with pytest.raises(ConfigError, match="output.photo_blend.lone_photo_spread"):
        PhotoBlendConfig(lone_photo_spread=-1.0)
    with pytest.raises(ConfigError, match="output.photo_blend.exposure"):
        PhotoBlendConfig(exposure=1)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="photos"):
        PhotoBlendRenderer(lambda p, h: (np.zeros((h, 2 * h, 3)), np.zeros((h, 2 * h))), [])
    with pytest.raises(InputError, match="render_depth"):
        blend_photos(np.zeros((4, 8, 3)), np.zeros((4, 4)), np.eye(4), [])
    with pytest.raises(InputError, match="blend ignore mask"):
        PhotoBlendRenderer(lambda p, h: (np.zeros((h, 2 * h, 3)), np.zeros((h, 2 * h))),
                           [(np.zeros((4, 8, 3)), np.eye(4))], ignore=np.zeros((4, 4), bool))


def test_candidate_shares_pick_the_least_spread_or_mix_the_near_equal() -> None:
    from panoimager_ros.splat.photo_blend import candidate_shares

    spreads = np.array([[[0.01, 0.02, 0.0100, 0.05]], [[0.02, 0.01, 0.0101, 0.05]]])  # (2, 1, 4)
    hard = candidate_shares(spreads, 0.0)
    np.testing.assert_array_equal(hard[:, 0], [[1, 0, 1, 1], [0, 1, 0, 0]])  # ties go to the first
    soft = candidate_shares(spreads, 2.0)
    np.testing.assert_allclose(soft.sum(0), 1.0)
    assert 0.5 < soft[0, 0, 2] < 0.55 and soft[0, 0, 3] == 0.5  # near-equal and equal spreads mix
    assert soft[0, 0, 0] > 0.6 and soft[1, 0, 1] > 0.6  # the better one still leads where they differ twofold
    assert candidate_shares(spreads, 0.1)[0, 0, 0] > 0.999  # a small softness is the hard pick


def test_spread_is_the_photos_variance_or_a_lone_photos_distance_from_the_render() -> None:
    from panoimager_ros.splat.photo_blend import _sum

    red, blue = np.zeros((1, 3, 3)) + [1.0, 0.0, 0.0], np.zeros((1, 3, 3)) + [0.0, 0.0, 1.0]
    sums = _sum([(np.array([[1.0, 1.0, 0.0]]), red), (np.array([[3.0, 0.0, 0.0]]), blue)], (1, 3))
    np.testing.assert_array_equal(sums.count, [[2, 1, 0]])
    render = np.zeros((1, 3, 3)) + [0.5, 0.0, 0.0]
    spread = sums.spread(render, 2.0)[0]
    assert spread[0] == pytest.approx(2 * 0.25 * 0.75)  # weights 1 and 3 on colours 2 apart: 2 x 1/4 x 3/4
    assert spread[1] == pytest.approx(2.0 * 0.25) and spread[2] == np.inf  # red alone, 0.5 from the render; none
    assert sums.spread(render, 0.0)[0, 1] == 0.0


def test_a_photo_alone_at_a_geometry_is_judged_by_the_maps_render(capture) -> None:
    from panoimager_ros.splat.photo_blend import blend_candidates

    pose = _novel_pose(capture)
    gt, depth = _truth(capture, pose)
    src = _sources(capture)
    lone_src = [SourcePhoto(np.zeros_like(src[0].image) + [1.0, 0.0, 0.0], src[0].depth, src[0].world_from_cam),
                *(SourcePhoto(s.image, np.zeros_like(s.depth), s.world_from_cam) for s in src[1:])]  # they see nothing
    band = slice(H // 6, H - H // 6)

    def blend(lone: float, render: np.ndarray) -> np.ndarray:
        params = PhotoBlendConfig(exposure=False, lone_photo_spread=lone)
        return blend_candidates(render, [(depth, lone_src), (depth, src)], pose, params).image[band]

    def red(image: np.ndarray) -> float:  # the share of the pixels that took the red photo
        return float(np.all(np.abs(image - [1.0, 0.0, 0.0]) < 1e-6, axis=-1).mean())

    judged, naive = blend(2.0, np.full_like(gt, 0.5)), blend(0.0, np.full_like(gt, 0.5))
    assert red(naive) > 0.3  # one red photo agrees with itself: it wins wherever it sees, when not judged
    assert red(judged) < 0.02
    assert psnr(gt[band], judged, data_range=1.0) > psnr(gt[band], naive, data_range=1.0) + 5.0
    red_map = np.zeros_like(gt) + [1.0, 0.0, 0.0]  # where the map's own render agrees with the lone photo, it wins
    assert red(blend(2.0, red_map)) > 0.3


def test_a_planar_room_rescues_a_map_whose_depth_is_wrong(capture) -> None:
    from panoimager_ros.prior.layout_depth import room_from_points
    from panoimager_ros.splat.photo_blend import target_points

    poses = [np.asarray(p.world_from_cam_gt, np.float64) for p in capture.panoramas]
    pts = np.concatenate([target_points(_truth(capture, p)[1], p).reshape(-1, 3) for p in poses])
    room = room_from_points(pts[::7], poses)

    def wrong(pose: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:  # a map 3x too far everywhere
        rgb, depth = render_scene_erp(capture.scene, pose, height, 2 * height, 1)
        return np.full(rgb.shape, 0.5), 3.0 * depth

    photos = [(p.image, p.world_from_cam_gt) for p in capture.panoramas]
    pose = _novel_pose(capture)
    gt = _truth(capture, pose)[0]
    band = slice(H // 6, H - H // 6)
    plain = PhotoBlendRenderer(wrong, photos).render(pose, H).image
    rescued = PhotoBlendRenderer(wrong, photos, room=room).render(pose, H).image
    assert room.has_geometry
    assert psnr(gt[band], rescued[band], data_range=1.0) > psnr(gt[band], plain[band], data_range=1.0) + 2.0


def test_the_room_is_fitted_to_what_the_captures_see_not_to_points_hidden_behind_the_walls(capture) -> None:
    """Points behind the room's surfaces (seen from no capture: a map's Gaussians there render nothing) would pull
    the walls outward; :func:`seen_points` keeps the surfaces, and the room of the kept points has the walls of the
    surfaces alone."""
    from panoimager_ros.prior.layout_depth import room_from_points
    from panoimager_ros.splat.photo_blend import seen_points, target_points

    poses = [np.asarray(p.world_from_cam_gt, np.float64) for p in capture.panoramas]
    depths = [_truth(capture, p)[1] for p in poses]
    surface = np.concatenate([target_points(d, p).reshape(-1, 3) for d, p in zip(depths, poses)])[::5]
    centre = np.mean([p[:3, 3] for p in poses], axis=0)
    hidden = centre + 1.6 * (surface - centre)  # behind the surface seen along each ray from the centre
    keep = seen_points(np.vstack([surface, hidden]), poses, depths, 0.05)
    assert keep[:len(surface)].mean() > 0.95 and keep[len(surface):].mean() < 0.05

    def walls(room) -> float:
        return float(np.mean([f.distance for f in room.walls.accepted()]))

    alone, mixed = room_from_points(surface, poses), room_from_points(np.vstack([surface, hidden]), poses)
    kept = room_from_points(np.vstack([surface, hidden])[keep], poses)
    assert walls(mixed) > 1.15 * walls(alone)
    assert walls(kept) == pytest.approx(walls(alone), rel=0.03)
    assert not seen_points(surface, poses, [np.zeros_like(d) for d in depths], 0.05).any()  # unknown depth sees nothing

"""Tests of RGB-D forward warping (panoimager_ros/geometry/warp.py) on an analytic scene."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry import warp
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.geometry.pinhole import intrinsics_from_fov, pixel_rays
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, invert_pose, make_pose, transform_points

# ------------------------------------------------------------ analytic scene
# World frame = optical-like (y down). A room (seen from inside) and a box in front of the camera.
ROOM = (np.array([-4.0, -3.0, -4.0]), np.array([4.0, 3.0, 6.0]))
BOX = (np.array([-0.7, -0.6, 1.8]), np.array([0.5, 0.4, 2.6]))


def _slabs(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - o) / d
        b = (hi - o) / d
    return np.minimum(a, b).max(axis=-1), np.maximum(a, b).min(axis=-1)


def raycast(origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter t of the first hit for rays ``origin + t * dirs`` (dirs (M, 3), not normalised)."""
    _, t_room = _slabs(origin, dirs, *ROOM)
    t_in, t_out = _slabs(origin, dirs, *BOX)
    hit_box = (t_in <= t_out) & (t_in > 0)
    return np.where(hit_box, np.minimum(t_in, t_room), t_room)


def colour(p: np.ndarray) -> np.ndarray:
    """(M, 3) -> (M, 3) RGB in [0.1, 0.9], smooth in the world point."""
    return np.stack([0.5 + 0.4 * np.sin(0.5 * p[:, 0] + 0.3 * p[:, 1] + 0.2),
                     0.5 + 0.4 * np.cos(0.45 * p[:, 1] - 0.25 * p[:, 2]),
                     0.5 + 0.4 * np.sin(0.35 * p[:, 2] + 0.4 * p[:, 0] - 1.0)], axis=-1)


def render_pinhole(cam_from_world: np.ndarray, K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth (rgb (h, w, 3), z-depth (h, w)) by ray intersection."""
    world_from_cam = invert_pose(cam_from_world)
    rays = pixel_rays(K, h, w).reshape(-1, 3) @ world_from_cam[:3, :3].T  # z = 1 in the camera
    o = world_from_cam[:3, 3]
    t = raycast(o, rays)  # = z-depth because the camera-frame ray has z = 1
    return colour(o + t[:, None] * rays).reshape(h, w, 3), t.reshape(h, w)


def render_erp(cam_from_world: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth ERP (rgb (h, 2h, 3), ray depth (h, 2h))."""
    world_from_cam = invert_pose(cam_from_world)
    dirs = erp_directions(h, 2 * h).reshape(-1, 3) @ world_from_cam[:3, :3].T
    o = world_from_cam[:3, 3]
    t = raycast(o, dirs)
    return colour(o + t[:, None] * dirs).reshape(h, 2 * h, 3), t.reshape(h, 2 * h)


def visible_from(cam_from_world_src: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) bool: the world points are not occluded as seen from the source centre."""
    o = invert_pose(cam_from_world_src)[:3, 3]
    d = points - o
    return np.abs(raycast(o, d) - 1.0) < 1e-6


# cam_from_world of camera A (the source); not the identity, so a pose inverted by mistake shows.
CAM_A = invert_pose(make_pose(axis_angle_to_matrix([0.0, np.radians(4.0), 0.03]), [-0.15, 0.05, 0.1]))
CAM_B = invert_pose(make_pose(axis_angle_to_matrix([0.02, np.radians(-8.0), 0.0]), [0.35, -0.1, -0.3]))
H_DST = W_DST = 48
K_DST = intrinsics_from_fov(80.0, W_DST, H_DST)


def _gt_overlap(cam_from_world_src: np.ndarray, in_src_view) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GT render of B and the B pixels whose surface point is visible from the source."""
    rgb_b, z_b = render_pinhole(CAM_B, K_DST, H_DST, W_DST)
    pts = transform_points(invert_pose(CAM_B), pixel_rays(K_DST, H_DST, W_DST) * z_b[..., None]).reshape(-1, 3)
    overlap = visible_from(cam_from_world_src, pts) & in_src_view(pts)
    return rgb_b, z_b, overlap.reshape(H_DST, W_DST)


def _dilate(m: np.ndarray) -> np.ndarray:
    """One-pixel 8-neighbour dilation of a bool mask."""
    p = np.pad(m, 1)
    out = np.zeros_like(m)
    for dv in range(3):
        for du in range(3):
            out |= p[dv: dv + m.shape[0], du: du + m.shape[1]]
    return out


def _check_against_gt(res: warp.WarpResult, rgb_b: np.ndarray, z_b: np.ndarray, overlap: np.ndarray) -> None:
    m = res.mask
    assert res.image.dtype == np.float32 and res.depth.dtype == np.float32 and m.dtype == bool
    assert np.all(res.image[~m] == 0) and np.all(res.depth[~m] == 0) and np.all(res.depth[m] > 0)
    # Kept pixels lie in the true overlap, up to a one-pixel rim (frustum and occlusion borders).
    assert (m & ~_dilate(overlap)).sum() <= 0.005 * m.sum()
    assert m.sum() >= 0.9 * overlap.sum()  # and cover most of it
    # Nearest-pixel splatting: a point lands <= 0.5 px from the pixel centre, so the colour
    # and depth differ from the centre's by a fraction of the (smooth) texture's gradient.
    col_err = np.abs(res.image[m] - rgb_b[m]).max(axis=-1)
    rel_z = np.abs(res.depth[m] - z_b[m]) / z_b[m]
    assert np.median(col_err) < 0.02 and np.mean(col_err < 0.05) > 0.98
    assert np.median(rel_z) < 0.01 and np.mean(rel_z < 0.05) > 0.98


# ------------------------------------------------------------------- tests

def test_depth_edge_mask_known_values() -> None:
    d = np.ones((6, 8))
    d[:, 4:] = 5.0  # a jump of 4 > 0.05 * 5
    e = warp.depth_edge_mask(d)
    assert e.shape == (6, 8) and e.dtype == bool
    expected = np.zeros((6, 8), dtype=bool)
    expected[:, 3:5] = True  # both sides of the step
    np.testing.assert_array_equal(e, expected)
    ramp = np.tile(np.linspace(1.0, 2.0, 8), (6, 1))  # steps of 1/7 > 0.05 * 2 ...
    assert warp.depth_edge_mask(ramp, rel_thresh=0.05).all()
    assert not warp.depth_edge_mask(ramp, rel_thresh=0.1).any()  # ... but < 0.1 * 2
    with pytest.raises(ConfigError, match="config 'edge_rel_thresh'"):
        warp.depth_edge_mask(d, rel_thresh=-1.0)
    with pytest.raises(InputError, match="^depth:"):
        warp.depth_edge_mask(np.ones(4))


def test_depth_edge_mask_ignores_invalid_and_wraps() -> None:
    d = np.full((4, 6), 2.0)
    d[1, 2] = 0.0
    d[2, 3] = np.nan
    assert not warp.depth_edge_mask(d).any()  # holes are not edges
    assert not warp.depth_edge_mask(np.zeros((4, 6))).any()
    seam = np.full((4, 6), 2.0)
    seam[:, 0] = 6.0
    assert not warp.depth_edge_mask(seam)[:, 5].any()
    assert warp.depth_edge_mask(seam, wrap_columns=True)[:, 5].all()


def test_forward_warp_points_zbuffer() -> None:
    k = intrinsics_from_fov(90.0, 8, 8)
    pts = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 1.0], [0.0, 0.0, 2.0],  # same pixel, nearest wins
                    [0.0, 0.0, -1.0],  # behind
                    [50.0, 0.0, 1.0],  # outside
                    [np.nan, 0.0, 1.0]])  # not finite
    cols = np.arange(6, dtype=np.float64)[:, None] * np.ones((1, 2))
    res = warp.forward_warp_points(pts, cols, np.eye(4), k, (8, 8))
    assert res.image.shape == (8, 8, 2) and res.depth.shape == (8, 8) and res.mask.shape == (8, 8)
    assert res.mask.sum() == 1
    v, u = np.argwhere(res.mask)[0]
    assert (u, v) == (4, 4)  # (3.5, 3.5) rounds half up
    assert res.depth[v, u] == pytest.approx(1.0)
    np.testing.assert_allclose(res.image[v, u], [1.0, 1.0])
    # Moving the camera back by 0.5 m changes the depths, not the winner.
    moved = warp.forward_warp_points(pts, cols, make_pose(np.eye(3), [0, 0, 0.5]), k, (8, 8))
    assert moved.mask.sum() == 1 and moved.depth[4, 4] == pytest.approx(1.5)
    with pytest.raises(InputError, match="^points_world/colors:"):
        warp.forward_warp_points(pts, cols[:3], np.eye(4), k, (8, 8))


def test_identity_warp_keeps_valid_non_edge_pixels() -> None:
    rng = np.random.default_rng(0)
    k = intrinsics_from_fov(70.0, 20, 16)
    depth = np.full((16, 20), 3.0) + 0.01 * rng.uniform(size=(16, 20))
    depth[4:9, 5:11] = 1.0  # a near box: its rim and the background around it are edges
    depth[0, 0] = 0.0
    depth[12, 3] = np.nan
    img = rng.uniform(size=(16, 20, 3))
    res = warp.warp_pinhole_to_pinhole(img, depth, k, np.eye(4), k, np.eye(4), (16, 20))
    valid = np.isfinite(depth) & (depth > 0)
    expected = valid & ~warp.depth_edge_mask(depth)
    assert (valid & ~expected).sum() > 0  # some edges were dropped
    np.testing.assert_array_equal(res.mask, expected)
    np.testing.assert_allclose(res.image[expected], img[expected], atol=1e-6)
    np.testing.assert_allclose(res.depth[expected], depth[expected], rtol=1e-6)
    assert np.isfinite(res.image).all() and np.isfinite(res.depth).all()
    assert not res.mask[0, 0] and not res.mask[12, 3]
    no_edges = warp.warp_pinhole_to_pinhole(img[..., 0], depth, k, np.eye(4), k, np.eye(4), (16, 20),
                                            edge_rel_thresh=np.inf)
    assert no_edges.image.shape == (16, 20, 1)  # a grey image gets one channel
    np.testing.assert_array_equal(no_edges.mask, valid)


def test_all_invalid_depth_gives_empty_result() -> None:
    k = intrinsics_from_fov(70.0, 8, 8)
    depth = np.full((8, 8), np.nan)
    depth[:4] = 0.0
    res = warp.warp_pinhole_to_pinhole(np.ones((8, 8, 3)), depth, k, np.eye(4), k, np.eye(4), (8, 8))
    assert not res.mask.any() and np.all(res.image == 0) and np.all(res.depth == 0)


def test_pinhole_to_pinhole_matches_ground_truth() -> None:
    h_src = w_src = 96  # 2x the target resolution so splats leave few holes
    k_src = intrinsics_from_fov(80.0, w_src, h_src)
    rgb_a, z_a = render_pinhole(CAM_A, k_src, h_src, w_src)

    def in_a(pts: np.ndarray) -> np.ndarray:
        p = transform_points(CAM_A, pts)
        u = k_src[0, 0] * p[:, 0] / p[:, 2] + k_src[0, 2]
        v = k_src[1, 1] * p[:, 1] / p[:, 2] + k_src[1, 2]
        return (p[:, 2] > 0) & (u > -0.5) & (u < w_src - 0.5) & (v > -0.5) & (v < h_src - 0.5)

    rgb_b, z_b, overlap = _gt_overlap(CAM_A, in_a)
    assert 0.5 < overlap.mean() < 0.98  # the scene has a real overlap and real disocclusions
    res = warp.warp_pinhole_to_pinhole(rgb_a, z_a, k_src, CAM_A, K_DST, CAM_B, (H_DST, W_DST))
    _check_against_gt(res, rgb_b, z_b, overlap)
    # Without the edge test, more source pixels survive; the default drops the box rim.
    loose = warp.warp_pinhole_to_pinhole(rgb_a, z_a, k_src, CAM_A, K_DST, CAM_B, (H_DST, W_DST), edge_rel_thresh=np.inf)
    assert loose.mask.sum() >= res.mask.sum()
    assert warp.depth_edge_mask(z_a).sum() > 0


def test_erp_to_pinhole_matches_ground_truth() -> None:
    rgb_p, ray_p = render_erp(CAM_A, 192)
    ray_p[:3] = 0.0  # unknown / NaN ERP depth must be masked, never warped
    ray_p[-3:] = np.nan
    rgb_b, z_b, overlap = _gt_overlap(CAM_A, lambda pts: np.ones(len(pts), dtype=bool))
    res = warp.warp_erp_to_pinhole(rgb_p, ray_p, CAM_A, K_DST, CAM_B, (H_DST, W_DST))
    assert np.isfinite(res.image).all() and np.isfinite(res.depth).all()
    _check_against_gt(res, rgb_b, z_b, overlap)


def test_erp_warp_rejects_bad_shapes() -> None:
    with pytest.raises(InputError, match="^erp_ray_depth:"):
        warp.warp_erp_to_pinhole(np.zeros((8, 8, 3)), np.ones((8, 8)), np.eye(4), K_DST, np.eye(4), (4, 4))
    with pytest.raises(InputError, match="^cam_from_world_src:"):
        warp.warp_erp_to_pinhole(np.zeros((8, 16, 3)), np.ones((8, 16)), np.eye(3), K_DST, np.eye(4), (4, 4))


def test_erp_warp_drops_depth_edges_across_the_seam() -> None:
    h, w = 32, 64
    ray = np.full((h, w), 4.0)
    ray[10:20, 0:6] = 1.0  # a near patch touching the seam: its left edge is column 0 | column w-1
    ids = np.arange(h * w, dtype=np.float64).reshape(h, w, 1)  # colour = source pixel id
    look_back = make_pose(axis_angle_to_matrix([0.0, np.pi, 0.0]), np.zeros(3))  # cam_from_world, looks at -z
    k = intrinsics_from_fov(60.0, 64, 64)
    edges = warp.depth_edge_mask(ray, wrap_columns=True)
    assert edges[10:20, w - 1].all() and edges[10:20, 0].all()
    res = warp.warp_erp_to_pinhole(ids, ray, np.eye(4), k, look_back, (64, 64))
    got = res.image[res.mask][:, 0].astype(np.int64)
    assert len(got) > 0 and not edges.reshape(-1)[got].any()  # no edge pixel was warped
    loose = warp.warp_erp_to_pinhole(ids, ray, np.eye(4), k, look_back, (64, 64), edge_rel_thresh=np.inf)
    assert edges.reshape(-1)[loose.image[loose.mask][:, 0].astype(np.int64)].any()


def _edges_by_loops(d: np.ndarray, rel: float, wrap: bool) -> np.ndarray:
    """Oracle, pixel by pixel: both pixels of a valid 4-neighbour pair further apart than rel * d_max."""
    h, w = d.shape
    valid = np.isfinite(d) & (d > 0)
    thr = rel * d[valid].max()
    edge = np.zeros((h, w), bool)
    for r in range(h):
        for c in range(w):
            for r2, c2 in ((r + 1, c), (r, c + 1)):
                if c2 == w and wrap:
                    c2 = 0
                if r2 < h and c2 < w and valid[r, c] and valid[r2, c2] and abs(d[r, c] - d[r2, c2]) > thr:
                    edge[r, c] = edge[r2, c2] = True
    return edge


@pytest.mark.parametrize("wrap", [False, True])
def test_depth_edges_equal_the_pixel_by_pixel_rule(wrap: bool) -> None:
    # integer depths 1..20 (d_max 20): with rel 0.05 a jump of exactly 1 is not an edge, 2 is
    rng = np.random.default_rng(0)
    d = rng.integers(1, 4, (6, 9)).astype(np.float64) * rng.choice([1.0, 1.0, 5.0], (6, 9))
    d[0, 0], d[2, 3], d[4, 8], d[5, 0] = 20.0, 0.0, np.nan, 0.0
    d[3, 0], d[3, 8] = 9.0, 2.0  # a jump across the seam (only an edge with wrap)
    np.testing.assert_array_equal(warp.depth_edge_mask(d, 0.05, wrap_columns=wrap), _edges_by_loops(d, 0.05, wrap))
    zero = warp.depth_edge_mask(d, 0.0, wrap_columns=wrap)  # every unequal valid pair
    np.testing.assert_array_equal(zero, _edges_by_loops(d, 0.0, wrap))


def test_forward_warp_projects_with_the_skew_of_k() -> None:
    # u = fx x/z + s y/z + cx, v = fy y/z + cy, rounded to the nearest pixel centre
    k = np.array([[50.0, 8.0, 20.0], [0.0, 40.0, 15.0], [0.0, 0.0, 1.0]])
    pts = np.array([[0.1, 0.2, 2.0], [-0.3, 0.1, 1.5], [0.2, -0.25, 3.0]])
    res = warp.forward_warp_points(pts, np.eye(3), np.eye(4), k, (32, 40))
    for n, (x, y, z) in enumerate(pts):
        u = int(np.floor(50 * x / z + 8 * y / z + 20 + 0.5))
        v = int(np.floor(40 * y / z + 15 + 0.5))
        assert res.mask[v, u] and res.image[v, u, n] == 1.0 and res.depth[v, u] == pytest.approx(z)
    assert res.mask.sum() == 3


def test_warp_refusals_name_the_input_and_what_was_expected() -> None:
    k, eye = intrinsics_from_fov(90.0, 4, 4), np.eye(4)
    cases = [
        (lambda: warp.depth_edge_mask(np.zeros(3)), InputError, r"^depth: expected an \(h, w\) array, got shape \(3,\)$"),
        (lambda: warp.depth_edge_mask(np.ones((2, 2)), -1.0), ConfigError,
         r"^config 'edge_rel_thresh': must be >= 0, got -1.0$"),
        (lambda: warp.forward_warp_points(np.zeros((4, 2)), np.zeros((4, 3)), eye, k, (4, 4)), InputError,
         r"^points_world/colors: expected \(N, 3\) and \(N, C\), got \(4, 2\) and \(4, 3\)$"),
        (lambda: warp.forward_warp_points(np.zeros((4, 3)), np.zeros(4), eye, k, (4, 4)), InputError,
         r"^points_world/colors: expected \(N, 3\) and \(N, C\), got \(4, 3\) and \(4,\)$"),
        (lambda: warp.forward_warp_points(np.zeros((4, 3)), np.zeros((4, 3)), eye[:3], k, (4, 4)), InputError,
         r"^cam_from_world_dst: expected a \(4, 4\) cam_from_world pose, got shape \(3, 4\)$"),
        (lambda: warp.warp_pinhole_to_pinhole(np.zeros((4, 4)), np.ones((2, 2, 2)), k, eye, k, eye, (4, 4)),
         InputError, r"^depth_z: expected an \(h, w\) array, got shape \(2, 2, 2\)$"),
        (lambda: warp.warp_pinhole_to_pinhole(np.zeros((3, 4, 3)), np.ones((4, 4)), k, eye, k, eye, (4, 4)),
         InputError, r"^image: expected \(h, w\[, C\]\) with h, w = \(4, 4\), got shape \(3, 4, 3\)$"),
        (lambda: warp.warp_pinhole_to_pinhole(np.zeros((4, 4, 1, 1)), np.ones((4, 4)), k, eye, k, eye, (4, 4)),
         InputError, r"^image: expected \(h, w\[, C\]\) with h, w = \(4, 4\), got shape \(4, 4, 1, 1\)$"),
        (lambda: warp.warp_pinhole_to_pinhole(np.zeros((4, 4)), np.ones((4, 4)), k, eye[:3], k, eye, (4, 4)),
         InputError, r"^cam_from_world_src: expected a \(4, 4\) cam_from_world pose, got shape \(3, 4\)$"),
        (lambda: warp.warp_erp_to_pinhole(np.zeros((4, 8)), np.ones((4, 8, 1)), eye, k, eye, (4, 4)),
         InputError, r"^erp_ray_depth: expected an \(H, W\) array, got shape \(4, 8, 1\)$"),
        (lambda: warp.warp_erp_to_pinhole(np.zeros((4, 4)), np.ones((4, 8)), eye, k, eye, (4, 4)),
         InputError, r"^erp_image: expected \(h, w\[, C\]\) with h, w = \(4, 8\), got shape \(4, 4\)$"),
    ]
    for call, error, message in cases:
        with pytest.raises(error, match=message):
            call()

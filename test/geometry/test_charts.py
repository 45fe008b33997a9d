"""Tests of the tangent-space charts (panoimager_ros/geometry/charts.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry import charts as ch
from panoimager_ros.geometry.erp import dir_to_lonlat, erp_directions, sample_erp
from panoimager_ros.geometry.pinhole import intrinsics_from_fov, pixel_rays


def _fibonacci_dirs(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _smooth_erp(h: int, w: int) -> np.ndarray:
    """RGB in [0, 255], a low-frequency function of the direction (continuous on the sphere)."""
    d = erp_directions(h, w)
    r = 127.5 + 100.0 * d[..., 0] * d[..., 2]
    g = 127.5 + 100.0 * np.sin(1.5 * d[..., 1] + 0.3)
    b = 127.5 + 80.0 * d[..., 2] - 30.0 * d[..., 0]
    return np.stack([r, g, b], axis=-1)


# ------------------------------------------------------------------ config

@pytest.mark.parametrize(
    "kwargs",
    [dict(num_charts=0, sampling=ch.ChartSampling.FIBONACCI), dict(num_charts=6), dict(fov_deg=0.0),
     dict(fov_deg=180.0), dict(size=7), dict(blend_sigma=0.0), dict(sampling="rings")],
)
def test_config_validation(kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=rf"config 'charts\.{next(iter(kwargs))}'"):
        ch.ChartConfig(**kwargs)


def test_default_config() -> None:
    cfg = ch.ChartConfig()
    assert cfg.num_charts == 18 and cfg.sampling is ch.ChartSampling.RINGS and cfg.size == 160  # the default preset
    assert cfg.blend_sigma == 0.25


# ----------------------------------------------------------------- layout

@pytest.mark.parametrize(
    "cfg", [ch.ChartConfig(), ch.ChartConfig(num_charts=7, sampling=ch.ChartSampling.FIBONACCI)]
)
def test_rotations_are_proper(cfg: ch.ChartConfig) -> None:
    rots = ch.chart_rotations(cfg)
    assert rots.shape == (cfg.num_charts, 3, 3)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rots, rots), np.broadcast_to(np.eye(3), rots.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rots), 1.0, atol=1e-12)


def test_rings_layout_known_values() -> None:
    rots = ch.chart_rotations(ch.ChartConfig())
    fwd = rots[:, :, 2]  # chart optical axis in the pano frame
    lon, lat = dir_to_lonlat(fwd)
    lat_deg = np.degrees(lat)
    np.testing.assert_allclose(lat_deg[:8], 0.0, atol=1e-9)
    np.testing.assert_allclose(lat_deg[8:12], 45.0, atol=1e-9)
    np.testing.assert_allclose(lat_deg[12:16], -45.0, atol=1e-9)
    np.testing.assert_allclose(lat_deg[16:], [90.0, -90.0], atol=1e-9)
    lon_deg = np.mod(np.degrees(lon), 360.0)
    np.testing.assert_allclose(lon_deg[:8], np.arange(8) * 45.0, atol=1e-9)
    np.testing.assert_allclose(lon_deg[8:12], 22.5 + np.arange(4) * 90.0, atol=1e-9)
    # Chart 0 is the panorama's own optical frame; equator charts are upright (y down = pano +y).
    np.testing.assert_allclose(rots[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rots[:8, :, 1], np.tile([0.0, 1.0, 0.0], (8, 1)), atol=1e-12)
    np.testing.assert_allclose(fwd[16], [0.0, -1.0, 0.0], atol=1e-12)  # north pole looks up (-y)


def test_chart_intrinsics() -> None:
    cfg = ch.ChartConfig(size=64, fov_deg=90.0)
    np.testing.assert_allclose(ch.chart_intrinsics(cfg), intrinsics_from_fov(90.0, 64, 64))


# ---------------------------------------------------------------- coverage

def test_rings_cover_whole_sphere_with_overlap() -> None:
    cfg = ch.ChartConfig()
    count = ch.coverage_count(cfg, _fibonacci_dirs(100_000))
    assert count.shape == (100_000,)
    assert count.min() >= 1  # 100% coverage
    assert (count >= 2).mean() > 0.5  # charts overlap over much of the sphere
    # Every pair of neighbouring equator charts shares the direction half way between them.
    lon_mid = np.radians(22.5 + 45.0 * np.arange(8))
    mid = np.stack([np.sin(lon_mid), np.zeros(8), np.cos(lon_mid)], axis=-1)
    assert np.all(ch.coverage_count(cfg, mid) >= 2)


def test_documented_minimum_fov() -> None:
    # The module documents ~71.8 deg as the least FoV for full coverage of RINGS.
    dirs = _fibonacci_dirs(50_000)
    assert ch.coverage_count(ch.ChartConfig(fov_deg=73.0), dirs).min() >= 1
    assert ch.coverage_count(ch.ChartConfig(fov_deg=70.0), dirs).min() == 0


def test_coverage_count_known_values_and_bad_input() -> None:
    cfg = ch.ChartConfig(num_charts=1, sampling=ch.ChartSampling.FIBONACCI, fov_deg=90.0, size=16)
    np.testing.assert_allclose(ch.chart_rotations(cfg)[0], np.eye(3), atol=1e-12)  # a single chart looks +z
    d = np.array([[0, 0, 1.0], [0, 0, -1.0], [0.99, 0, 1.0], [1.01, 0, 1.0]])
    np.testing.assert_array_equal(ch.coverage_count(cfg, d), [1, 0, 1, 0])
    with pytest.raises(InputError, match="^dirs:"):
        ch.coverage_count(cfg, np.zeros((3, 2)))


# ------------------------------------------------------------- resampling

def test_resample_forward_view_matches_erp_pixels() -> None:
    # A pinhole whose pixels fall on ERP pixel centres along the middle rows reproduces them.
    erp = _smooth_erp(64, 128)
    k = intrinsics_from_fov(60.0, 33, 33)
    out = ch.resample_erp_to_pinhole(erp, k, np.eye(3), 33, 33)
    assert out.shape == (33, 33, 3) and out.dtype == np.float64
    # The principal point looks along +z: the ERP value at the image centre.
    np.testing.assert_allclose(out[16, 16], sample_erp(erp, np.array(63.5), np.array(31.5)), atol=1e-9)
    gray = ch.resample_erp_to_pinhole(erp[..., 0], k, np.eye(4), 33, 33, interp=ch.Interp.NEAREST)
    assert gray.shape == (33, 33)


def test_resample_rotation_convention() -> None:
    # A chart rotated to look right (+x) sees what the panorama shows at lon = +90 deg.
    h, w = 64, 128
    erp = np.zeros((h, w))
    erp[:, int(0.75 * w) - 2: int(0.75 * w) + 2] = 1.0  # a stripe at lon = 90 deg
    rot_right = ch.chart_rotations(ch.ChartConfig())[2]  # equator chart at lon 90
    np.testing.assert_allclose(rot_right[:, 2], [1.0, 0.0, 0.0], atol=1e-12)
    k = intrinsics_from_fov(30.0, 16, 16)
    out = ch.resample_erp_to_pinhole(erp, k, rot_right, 16, 16, interp=ch.Interp.NEAREST)
    assert out[:, 7:9].min() == 1.0 and out[:, :3].max() == 0.0


def test_resample_rejects_non_erp() -> None:
    with pytest.raises(InputError, match="^erp:"):
        ch.resample_erp_to_pinhole(np.zeros((10, 10)), np.eye(3), np.eye(3), 4, 4)
    with pytest.raises(InputError, match="^pano_from_cam:"):
        ch.resample_erp_to_pinhole(np.zeros((8, 16)), np.eye(3), np.eye(2), 4, 4)


def test_ray_depth_to_z_depth_known_values() -> None:
    # A sphere of radius 2 around the camera: ray depth 2 everywhere -> z = 2 cos(angle off axis).
    h, w = 64, 128
    ray = np.full((h, w), 2.0)
    ray[:, :4] = 0.0  # unknown behind the camera stays unknown
    k = intrinsics_from_fov(90.0, 32, 32)
    z = ch.erp_ray_depth_to_pinhole_z(ray, k, np.eye(3), 32, 32)
    rays = pixel_rays(k, 32, 32)
    np.testing.assert_allclose(z, 2.0 / np.linalg.norm(rays, axis=-1), atol=1e-12)
    back = ch.erp_ray_depth_to_pinhole_z(ray, k, ch.chart_rotations(ch.ChartConfig())[4], 32, 32)
    assert (back == 0).any() and np.all((back == 0) | (back > 1.0))
    nan_ray = ray.copy()
    nan_ray[:] = np.nan
    assert np.all(ch.erp_ray_depth_to_pinhole_z(nan_ray, k, np.eye(3), 32, 32) == 0)


# ------------------------------------------------------------ decompose / blend

def test_decompose_shapes_and_metadata() -> None:
    cfg = ch.ChartConfig(size=32)
    pano = np.clip(_smooth_erp(64, 128), 0, 255).astype(np.uint8)
    out = ch.decompose(pano, 3, cfg)
    assert len(out) == 18
    rots = ch.chart_rotations(cfg)
    for i, c in enumerate(out):
        assert c.pano_index == 3 and c.chart_index == i
        assert c.image.shape == (32, 32, 3) and c.image.dtype == np.uint8
        assert c.valid is not None and c.valid.all()
        np.testing.assert_allclose(c.pano_from_chart, rots[i])
        np.testing.assert_allclose(c.K, ch.chart_intrinsics(cfg))
    # Each chart equals the generic resampler rounded to uint8.
    ref = ch.resample_erp_to_pinhole(pano, out[9].K, out[9].pano_from_chart, 32, 32)
    assert np.abs(out[9].image.astype(float) - ref).max() <= 0.5 + 1e-9
    with pytest.raises(InputError, match="^panorama 0:"):
        ch.decompose(pano[..., 0], 0, cfg)
    with pytest.raises(InputError, match="^panorama 0:"):
        ch.decompose(pano.astype(np.float32), 0, cfg)


def test_blend_weights_known_values() -> None:
    k = intrinsics_from_fov(90.0, 9, 9)
    wgt = ch.blend_weights(k, 9, 9, sigma=0.25)
    assert wgt.shape == (9, 9)
    assert wgt[4, 4] == pytest.approx(1.0)
    assert wgt.max() == wgt[4, 4]
    # Pixel (8, 4): u normalised = (8 - 4) / 4.5.
    assert wgt[4, 8] == pytest.approx(np.exp(-((4 / 4.5) ** 2) / (2 * 0.25**2)))
    np.testing.assert_allclose(wgt, wgt.T)
    with pytest.raises(ConfigError, match="config 'blend_sigma'"):
        ch.blend_weights(k, 9, 9, sigma=0.0)


def test_erp_charts_erp_round_trip() -> None:
    h, w = 128, 256
    pano_f = _smooth_erp(h, w)
    pano = np.clip(np.rint(pano_f), 0, 255).astype(np.uint8)
    cfg = ch.ChartConfig(size=96)
    charts = ch.decompose(pano, 0, cfg)
    erp, wsum = ch.blend_to_erp([c.image for c in charts], [c.K for c in charts],
                                [c.pano_from_chart for c in charts], h, w, sigma=cfg.blend_sigma)
    assert erp.shape == (h, w, 3) and wsum.shape == (h, w)
    assert wsum.min() > 0  # every ERP pixel is covered by some chart
    lat = np.degrees(np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi)
    band = np.abs(lat) < 60.0
    mae = np.abs(erp[band] - pano.astype(float)[band]).mean()
    assert mae < 1.0  # < 1/255 of the range
    assert np.abs(erp - pano.astype(float)).mean() < 2.0  # poles too, looser


def test_blend_masks_exclude_invalid_pixels() -> None:
    k = intrinsics_from_fov(90.0, 16, 16)
    img_a = np.full((16, 16), 10.0)
    img_b = np.full((16, 16), 30.0)
    mask_b = np.zeros((16, 16), dtype=bool)  # chart b invalid everywhere
    erp, wsum = ch.blend_to_erp([img_a, img_b], [k, k], [np.eye(3), np.eye(3)], 16, 32,
                                masks=[np.ones((16, 16)), mask_b])
    seen = wsum > 0
    assert seen.any() and not seen.all()
    eps = 1e-8  # the default of blend_to_erp
    np.testing.assert_allclose(erp[seen], 10.0 * wsum[seen] / (wsum[seen] + eps), rtol=1e-9)
    assert np.all(erp[~seen] == 0)
    # Without masks, two equal-weight charts average.
    erp2, wsum2 = ch.blend_to_erp([img_a, img_b], [k, k], [np.eye(3), np.eye(3)], 16, 32)
    strong = wsum2 > 1e-3
    np.testing.assert_allclose(erp2[strong], 20.0, rtol=1e-4)
    # A half-valid mask: valid values do not bleed from the invalid half.
    mask_half = np.zeros((16, 16))
    mask_half[:, :8] = 1.0
    img_c = np.where(mask_half > 0, 5.0, 1e6)
    erp3, wsum3 = ch.blend_to_erp([img_c], [k], [np.eye(3)], 16, 32, masks=[mask_half])
    np.testing.assert_allclose(erp3[wsum3 > 1e-3], 5.0, rtol=1e-4)


def test_blend_bad_inputs() -> None:
    k = np.eye(3)
    with pytest.raises(InputError, match="^blend_to_erp:"):
        ch.blend_to_erp([], [], [], 8, 16)
    with pytest.raises(InputError, match="^blend_to_erp:"):
        ch.blend_to_erp([np.zeros((4, 4))], [k, k], [np.eye(3)], 8, 16)
    with pytest.raises(InputError, match="^mask 0:"):
        ch.blend_to_erp([np.zeros((4, 4))], [k], [np.eye(3)], 8, 16, masks=[np.ones((3, 3))])


def test_decompose_full_size_shapes() -> None:
    # Smoke at the quality preset's size (18 x 256^2 from 1024 x 512); its speed is in BENCHMARKS.md.
    pano = np.zeros((512, 1024, 3), dtype=np.uint8)
    out = ch.decompose(pano, 0, ch.ChartConfig(size=256))
    assert len(out) == 18 and out[0].image.shape == (256, 256, 3)


def _bilinear_by_hand(img: np.ndarray, u: float, v: float) -> np.ndarray:
    """Textbook bilinear with the border replicated, one sample at a time."""
    h, w = img.shape[:2]
    u, v = min(max(u, 0.0), w - 1.0), min(max(v, 0.0), h - 1.0)
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    a, b = u - x0, v - y0
    return ((1 - a) * (1 - b) * img[y0, x0] + a * (1 - b) * img[y0, x1]
            + (1 - a) * b * img[y1, x0] + a * b * img[y1, x1])


@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3), (1, 5), (4, 1), (1, 1, 2)])
def test_bilinear_equals_the_textbook_rule_inside_at_and_past_the_border(shape: tuple[int, ...]) -> None:
    img = np.random.default_rng(0).normal(size=shape)
    h, w = shape[:2]
    u = np.array([0.0, 0.3, w - 1.0, w - 1.5, -2.0, w + 3.0, 1.7, 0.5 * (w - 1)])
    v = np.array([0.0, h - 1.0, 0.25, -1.0, h + 2.0, 0.6, h - 1.2, 0.5 * (h - 1)])
    got = ch._bilinear(img, u, v)
    want = np.array([_bilinear_by_hand(img, a, b) for a, b in zip(u, v)])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_project_dirs_with_skew_and_the_half_pixel_border() -> None:
    # fx 2, cx 1.5: x/z = -1 lands on u = -0.5 exactly (inside), a hair further out is not
    k = np.array([[2.0, 0.5, 1.5], [0.0, 2.0, 1.5], [0.0, 0.0, 1.0]])
    dirs = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, -1.0, 1.0], [0.0, 1.0, 1.0], [-1.001, 0.0, 1.0],
                     [0.0, 1.001, 1.0], [0.2, 0.4, 1.0], [0.0, 0.0, -1.0]])
    u, v, inside = ch._project_dirs(dirs, k, np.eye(3), 4, 4)
    x, y = dirs[:, 0] / dirs[:, 2], dirs[:, 1] / dirs[:, 2]
    np.testing.assert_allclose(u[:7], (2.0 * x + 0.5 * y + 1.5)[:7], atol=1e-12)
    np.testing.assert_allclose(v[:7], (2.0 * y + 1.5)[:7], atol=1e-12)
    assert inside.tolist() == [True, True, True, True, False, False, True, False]  # borders at -0.5, w - 0.5


def test_blend_weight_is_the_gaussian_of_the_normalised_offset() -> None:
    # one chart, a constant image: the ERP weight at a direction is exp(-r^2 / 2 sigma^2), r measured
    # in half-image units from the principal point
    k = intrinsics_from_fov(90.0, 8, 8)
    dirs = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [0.2, -0.4, 1.0]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lon, lat = dir_to_lonlat(dirs)
    h, w = 64, 128
    cols = np.round((lon + np.pi) / (2 * np.pi) * w - 0.5).astype(int)
    rows = np.round((np.pi / 2 - lat) / np.pi * h - 0.5).astype(int)
    erp, wsum = ch.blend_to_erp([np.full((8, 8), 3.0)], [k], [np.eye(3)], h, w, sigma=0.4)
    d = erp_directions(h, w)[rows, cols]  # the pixel-centre directions near the chosen ones
    un = (k[0, 0] * d[:, 0] / d[:, 2]) / 4.0  # (u - cx) / (w / 2)
    vn = (k[1, 1] * d[:, 1] / d[:, 2]) / 4.0
    np.testing.assert_allclose(wsum[rows, cols], np.exp(-(un**2 + vn**2) / (2 * 0.4**2)), rtol=1e-9)
    np.testing.assert_allclose(erp[rows, cols], 3.0, rtol=1e-6)
    with pytest.raises(ConfigError, match=r"^config 'blend_sigma': must be > 0, got 0.0$"):
        ch.blend_to_erp([np.ones((8, 8))], [k], [np.eye(3)], h, w, sigma=0.0)


def test_masked_colour_blend_equals_each_channel_blended_alone() -> None:
    rng = np.random.default_rng(1)
    k = intrinsics_from_fov(100.0, 10, 10)
    rots = [np.eye(3), ch.chart_rotations(ch.ChartConfig())[1]]
    imgs = [rng.uniform(0, 1, (10, 10, 3)) for _ in rots]
    masks = [rng.uniform(0, 1, (10, 10)) > 0.3 for _ in rots]
    for img, m in zip(imgs, masks):
        img[~m] = 1e6  # masked out: must never bleed in
    colour, w3 = ch.blend_to_erp(imgs, [k, k], rots, 16, 32, masks=masks)
    for c in range(3):
        alone, w1 = ch.blend_to_erp([img[..., c] for img in imgs], [k, k], rots, 16, 32, masks=masks)
        np.testing.assert_allclose(colour[..., c], alone, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(w3, w1)
    assert colour.max() <= 1.0 + 1e-9


def test_blend_refusals_name_the_input() -> None:
    k, r = intrinsics_from_fov(90.0, 4, 4), np.eye(3)
    cases: list[tuple[tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray] | None], str]] = [
        (([np.ones((4, 4))], [k, k], [r], None), r"^blend_to_erp: expected equal non-empty lists, got 1 images, 2 Ks, "
                                                 r"1 poses, None masks$"),
        (([np.ones((4, 4))], [k], [r, r], None), r"^blend_to_erp: .*got 1 images, 1 Ks, 2 poses, None masks$"),
        (([np.ones((4, 4))], [k], [r], [np.ones((4, 4))] * 2), r"^blend_to_erp: .*1 poses, 2 masks$"),
        (([np.ones((4, 4, 3)), np.ones((4, 4))], [k, k], [r, r], None),
         r"^image 1: expected the same channel layout as image 0 \(4, 4, 3\)$"),
        (([np.ones((4, 4, 3)), np.ones((4, 4, 2))], [k, k], [r, r], None),
         r"^image 1: expected the same channel layout as image 0 \(4, 4, 3\)$"),
        (([np.ones((4, 4, 3))], [k], [r], [np.ones((4, 3))]), r"^mask 0: expected shape \(4, 4\)$"),
    ]
    for (images, ks, rots, masks), message in cases:
        with pytest.raises(InputError, match=message):
            ch.blend_to_erp(images, ks, rots, 8, 16, masks=masks)


def test_ray_depth_to_z_depth_reads_the_right_row_and_drops_invalid_depths() -> None:
    # ERP depth 1 + row + col / 100: each pinhole pixel reads the ERP pixel nearest its ray
    h, w = 32, 64
    depth = 1.0 + np.arange(h, dtype=np.float64)[:, None] + np.arange(w, dtype=np.float64)[None, :] / 100
    k = intrinsics_from_fov(60.0, 9, 7)
    z = ch.erp_ray_depth_to_pinhole_z(depth, k, np.eye(3), 7, 9)
    rays = pixel_rays(k, 7, 9)  # z = 1 rays of the optical frame
    lat = np.arcsin(-rays[..., 1] / np.linalg.norm(rays, axis=-1))
    lon = np.arctan2(rays[..., 0], rays[..., 2])
    row = np.clip(np.floor((np.pi / 2 - lat) / np.pi * h), 0, h - 1)  # nearest centre: floor(v + 0.5)
    col = np.mod(np.floor((lon + np.pi) / (2 * np.pi) * w), w)
    np.testing.assert_allclose(z, (1.0 + row + col / 100) / np.linalg.norm(rays, axis=-1), rtol=1e-12)
    bad = depth.copy()
    bad[:, :] = 0.5
    bad[: h // 2] = np.nan
    bad[h // 2 + 2:] = -1.0
    zb = ch.erp_ray_depth_to_pinhole_z(bad, k, np.eye(3), 7, 9)
    assert np.isfinite(zb).all() and (zb >= 0).all()
    kept = zb > 0  # the rows of 0.5 (a depth under 1 is a depth)
    assert kept.any() and np.allclose(zb[kept], 0.5 / np.linalg.norm(rays, axis=-1)[kept])
    with pytest.raises(InputError, match=r"^erp_ray_depth: expected an \(H, W\) array, got shape \(4, 8, 1\)$"):
        ch.erp_ray_depth_to_pinhole_z(np.ones((4, 8, 1)), k, np.eye(3), 7, 9)
    with pytest.raises(InputError, match=r"^erp_ray_depth: expected a 2:1 equirectangular image, got 8x8$"):
        ch.erp_ray_depth_to_pinhole_z(np.ones((8, 8)), k, np.eye(3), 7, 9)

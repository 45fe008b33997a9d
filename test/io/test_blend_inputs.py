"""Tests of panoimager_ros/io/blend_inputs.py: the refine output's photos, read back for the photo blend.

The map is a shell of Gaussians around the cameras; the "photos" are its own renders with a mark
painted on, so a blend at a captured pose must give back that photo (mark included), which the
Gaussians alone cannot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.io import blend_inputs as bi
from panoimager_ros.io.tum import write_tum
from panoimager_ros.splat.model import GaussianModel
from panoimager_ros.splat.photo_blend import gaussian_draw

H = 32


def _shell(n: int = 3000, radius: float = 2.0) -> GaussianModel:
    """Opaque coloured Gaussians on a sphere around the origin (colour varies with direction)."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    colors = torch.as_tensor(0.5 + 0.4 * d, dtype=torch.float32)
    return GaussianModel.from_activated(torch.as_tensor(radius * d, dtype=torch.float32),
                                        torch.full((n, 3), 0.12), torch.full((n,), 0.95), colors)


def _poses() -> list[np.ndarray]:
    out = []
    for x in (0.0, 0.3):
        m = np.eye(4)
        m[0, 3] = x
        out.append(m)
    return out


def _output(tmp_path: Path, model: GaussianModel, report: dict | None = None,
            tripod_rows: int = 0) -> tuple[Path, list[np.ndarray]]:
    """A refine-like folder: poses.tum, inputs/ (the map's renders with a white square, and a black tripod over
    their bottom ``tripod_rows``), report.json."""
    folder = tmp_path / "out"
    folder.mkdir()
    poses = _poses()
    write_tum(folder / "poses.tum", [0.0, 1.0], poses)
    photos = []
    for pose in poses:
        rgb, _ = gaussian_draw(model)(pose, H)
        img = (np.clip(np.asarray(rgb), 0, 1) * 255).astype(np.uint8)
        img[12:20, 28:36] = 255  # a mark only the photos carry, straight ahead
        img[H - tripod_rows:] = 0
        photos.append(img)
    bi.write_inputs(folder, photos)
    if report is not None:
        (folder / "report.json").write_text(json.dumps(report))
    return folder, photos


def test_inputs_round_trip_in_pose_order(tmp_path: Path) -> None:
    imgs = [np.full((8, 16, 3), v, np.uint8) for v in (10, 200)]
    imgs[1][0, 0] = (255, 0, 0)  # RGB order survives the PNG (cv2 writes BGR)
    bi.write_inputs(tmp_path, imgs)
    assert bi.input_path(tmp_path, 1) == tmp_path / "inputs" / "input_001.png"
    back = bi.read_inputs(tmp_path, 2)
    assert back is not None and all(np.array_equal(a, b) for a, b in zip(imgs, back))
    assert bi.read_inputs(tmp_path / "none", 2) is None  # no inputs/: nothing to blend


def test_a_missing_or_wrong_photo_is_named(tmp_path: Path) -> None:
    bi.write_inputs(tmp_path, [np.zeros((8, 16, 3), np.uint8)])
    with pytest.raises(InputError, match="input_001.png"):
        bi.read_inputs(tmp_path, 2)  # poses.tum has 2 poses, inputs/ 1 photo
    cv2.imwrite(str(bi.input_path(tmp_path, 1)), np.zeros((8, 8, 3), np.uint8))  # not 2:1
    with pytest.raises(InputError, match="2:1"):
        bi.read_inputs(tmp_path, 2)


def test_blend_config_reads_the_report_and_defaults_the_rest(tmp_path: Path) -> None:
    from panoimager_ros.splat.blend_config import PhotoBlendConfig

    assert bi.blend_config(tmp_path) == PhotoBlendConfig()  # no report.json: the defaults
    (tmp_path / "report.json").write_text(json.dumps(
        {"config": {"output": {"photo_blend": {"angle_sigma_deg": 7.5, "room": False, "unknown_key": 1}}}}))
    cfg = bi.blend_config(tmp_path)
    assert (cfg.angle_sigma_deg, cfg.room) == (7.5, False)
    assert cfg.depth_tolerance == PhotoBlendConfig().depth_tolerance
    (tmp_path / "report.json").write_text("{not json")
    with pytest.raises(InputError, match="report.json"):
        bi.blend_config(tmp_path)
    (tmp_path / "report.json").write_text(json.dumps({"config": {"output": {"photo_blend": {"angle_sigma_deg": -1}}}}))
    with pytest.raises(InputError, match="expected valid output.photo_blend settings"):
        bi.blend_config(tmp_path)


def test_capture_mask_is_the_reports_prior_mask(tmp_path: Path) -> None:
    assert bi.capture_mask(tmp_path, H) is None  # no report.json: the default, nothing masked
    (tmp_path / "report.json").write_text(json.dumps({"config": {"prior": {"mask": {"nadir_deg": 0.0}}}}))
    assert bi.capture_mask(tmp_path, H) is None  # masked nothing
    (tmp_path / "report.json").write_text(json.dumps({"config": {"prior": {"mask": {"nadir_deg": 45.0}}}}))
    mask = bi.capture_mask(tmp_path, H)
    assert mask is not None and mask.shape == (H, 2 * H)
    assert mask[-1].all() and not mask[: 3 * H // 4 - 1].any()  # the bottom 45 deg only
    (tmp_path / "report.json").write_text(json.dumps({"config": {"prior": {"mask": {"nadir_deg": 95.0}}}}))
    with pytest.raises(InputError, match="expected valid prior.mask settings"):
        bi.capture_mask(tmp_path, H)


def test_the_directions_the_fit_ignored_lend_no_colour(tmp_path: Path) -> None:
    # a black tripod over the photos' bottom 6 rows (34 deg): masked by prior.mask, the blend draws the map
    # there, not the tripod; the rest of the photo comes back as before
    model = _shell()
    report = {"config": {"output": {"photo_blend": {"room": False}}, "prior": {"mask": {"nadir_deg": 40.0}}}}
    folder, photos = _output(tmp_path, model, report, tripod_rows=6)
    rgb, _ = bi.photo_renderer(folder, model, bi.Blend.PHOTOS)[0](_poses()[1], H)
    plain = np.asarray(gaussian_draw(model)(_poses()[1], H)[0])
    assert np.abs(rgb[H - 6:] - plain[H - 6:]).mean() < 0.02 and rgb[H - 6:].mean() > 0.3  # the map, no tripod
    assert float(rgb[12:20, 28:36].mean()) > 0.93  # the photo's mark still comes back
    (folder / "report.json").write_text(json.dumps(
        {"config": {"output": {"photo_blend": {"room": False}}, "prior": {"mask": {"nadir_deg": 0.0}}}}))
    unmasked, _ = bi.photo_renderer(folder, model, bi.Blend.PHOTOS)[0](_poses()[1], H)
    assert unmasked[H - 6:].mean() < 0.05  # without the mask the tripod is drawn


def test_photo_renderer_gives_back_the_photo_at_its_capture(tmp_path: Path) -> None:
    model = _shell()
    folder, photos = _output(tmp_path, model, {"config": {"output": {"photo_blend": {"room": False}}}})
    render, note = bi.photo_renderer(folder, model, bi.Blend.PHOTOS)
    assert note.startswith("2 photos")
    rgb, depth = render(_poses()[1], H)
    assert rgb.shape == (H, 2 * H, 3) and depth.shape == (H, 2 * H)
    mark = rgb[12:20, 28:36]
    assert float(mark.mean()) > 0.93 and float(mark.min()) > 0.8  # the photo's mark, which the Gaussians lack
    plain, _ = gaussian_draw(model)(_poses()[1], H)
    assert float(np.asarray(plain)[12:20, 28:36].max()) < 0.9
    err = np.abs(rgb - photos[1].astype(np.float32) / 255.0)[6:26]
    assert float(err.mean()) < 0.03
    assert math.isfinite(float(np.median(depth))) and 1.5 < float(np.median(depth)) < 2.5  # the shell's distance


def test_auto_and_gaussian_draw_the_gaussians_and_photos_needs_inputs(tmp_path: Path) -> None:
    model = _shell(500)
    folder = tmp_path / "bare"  # no inputs/ and no poses.tum (an output of Gaussians alone): nothing else is read
    folder.mkdir()
    plain, _ = gaussian_draw(model)(_poses()[0], H)
    for blend in (bi.Blend.AUTO, bi.Blend.GAUSSIAN):
        render, note = bi.photo_renderer(folder, model, blend)
        assert "Gaussians" in note
        assert np.allclose(np.asarray(render(_poses()[0], H)[0]), np.asarray(plain))
    assert "no inputs/" in bi.photo_renderer(folder, model, bi.Blend.AUTO)[1]
    with pytest.raises(InputError, match="--blend gaussian"):
        bi.photo_renderer(folder, model, bi.Blend.PHOTOS)

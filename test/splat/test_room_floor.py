"""Tests of panoimager_ros/splat/room_floor.py: the blend's floor put where the photos agree on it.

Analytic panoramas of a textured floor 1.4 m below three level cameras 1-2 m apart (the optical
frame: y down, so "up" is -y), with a dark rig disc at each camera's nadir that moves with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.layout_depth import LayoutRoom
from panoimager_ros.prior.layout_planes import LayoutPlane, LayoutPlanes, PlaneSide
from panoimager_ros.prior.layout_walls import WallFacets, sector_axes
from panoimager_ros.splat.blend_config import PhotoBlendConfig
from panoimager_ros.splat.photo_blend import floor_from_photos
from panoimager_ros.splat.room_floor import floor_cost, swept_floor

H = 64
FLOOR_M = 1.4
UP = np.array([0.0, -1.0, 0.0])
CENTRES = [np.array([0.0, 0.0, 0.0]), np.array([1.2, 0.0, 0.4]), np.array([0.3, 0.0, 1.5])]


def _texture(x: np.ndarray, z: np.ndarray, flat: bool) -> np.ndarray:
    """(..., 3) colours of the floor at (x, z): sums of sinusoids of 0.3-1.2 m wavelengths."""
    if flat:
        return np.full((*x.shape, 3), 0.5)
    rng = np.random.default_rng(7)
    out = np.zeros((*x.shape, 3))
    for c in range(3):
        for _ in range(4):
            k = 2 * np.pi / rng.uniform(0.3, 1.2)
            a = rng.uniform(0, 2 * np.pi)
            out[..., c] += np.sin(k * (np.cos(a) * x + np.sin(a) * z) + rng.uniform(0, 2 * np.pi))
    return 0.5 + 0.1 * out


def _photos(flat: bool = False, rig_deg: float = 15.0) -> list[tuple[np.ndarray, np.ndarray]]:
    dirs = erp_directions(H, 2 * H).astype(np.float64)  # optical = world (level cameras, R = I)
    out = []
    for c in CENTRES:
        down = dirs[..., 1]
        t = np.where(down > 1e-6, FLOOR_M / np.maximum(down, 1e-6), 0.0)
        x, z = c[0] + t * dirs[..., 0], c[2] + t * dirs[..., 2]
        img = np.where((down > 1e-6)[..., None], _texture(x, z, flat), 0.8)
        img[np.degrees(np.arccos(np.clip(down, -1, 1))) < rig_deg] = 0.05  # the rig under the camera
        pose = np.eye(4)
        pose[:3, 3] = c
        out.append((img.astype(np.float32), pose))
    return out


def _sweep(photos, start: float, nadir_deg: float = 20.0):
    centre = np.mean(CENTRES, axis=0)
    return swept_floor([p[0] for p in photos], [p[1] for p in photos], UP, centre, start, 0.3, nadir_deg, H)


def test_the_floor_the_photos_agree_on_is_the_true_one() -> None:
    photos = _photos()
    for start in (1.2 * FLOOR_M, 0.85 * FLOOR_M):
        sweep = _sweep(photos, start)
        assert sweep.why is None and sweep.distance == pytest.approx(FLOOR_M, rel=0.02)
    centre = np.mean(CENTRES, axis=0)
    imgs, poses = [p[0] for p in photos], [p[1] for p in photos]
    true = floor_cost(imgs, poses, UP, float(UP @ centre) - FLOOR_M, 20.0)
    assert true < 0.5 * floor_cost(imgs, poses, UP, float(UP @ centre) - 1.2 * FLOOR_M, 20.0)


def test_the_rig_at_the_nadir_is_left_out_and_a_textureless_floor_keeps_the_maps() -> None:
    assert _sweep(_photos(rig_deg=19.0), 1.2 * FLOOR_M).distance == pytest.approx(FLOOR_M, rel=0.02)
    big_rig = _photos(rig_deg=30.0)  # reaches into the floor band: kept in, it spoils the sweep
    assert _sweep(big_rig, 1.2 * FLOOR_M, nadir_deg=35.0).distance == pytest.approx(FLOOR_M, rel=0.02)
    spoilt = _sweep(big_rig, 1.2 * FLOOR_M, nadir_deg=0.0).distance
    assert spoilt is None or abs(spoilt / FLOOR_M - 1.0) > 0.02
    flat = _sweep(_photos(flat=True, rig_deg=0.0), 1.2 * FLOOR_M)
    assert flat.distance is None and "alike on every candidate" in (flat.why or "")


def test_the_blend_room_takes_the_swept_floor_and_bad_inputs_are_named() -> None:
    photos = _photos()
    centre = np.mean(CENTRES, axis=0)
    planes = LayoutPlanes(UP, centre, [LayoutPlane(PlaneSide.FLOOR, 1.25 * FLOOR_M, 0.0, 0.0),
                                       LayoutPlane(PlaneSide.CEILING, None, 0.0, 0.0, "none")])
    room = LayoutRoom(planes, WallFacets(UP, centre, *sector_axes(UP), 8))
    sweep = floor_from_photos(room, photos, PhotoBlendConfig(floor_sweep_height=H))
    assert sweep is not None and planes.planes[0].distance == pytest.approx(FLOOR_M, rel=0.02)
    with pytest.raises(InputError, match="floor sweep"):
        swept_floor([photos[0][0]], [photos[0][1]], UP, centre, 1.0, 0.3, 20.0, H)
    with pytest.raises(ConfigError, match="output.photo_blend.floor_sweep"):
        PhotoBlendConfig(floor_sweep=1.0)
    with pytest.raises(ConfigError, match="output.photo_blend.floor_nadir_deg"):
        PhotoBlendConfig(floor_nadir_deg=80.0)
    with pytest.raises(ConfigError, match="output.photo_blend.floor_sweep_height"):
        PhotoBlendConfig(floor_sweep_height=8)


def test_a_masked_robot_body_off_the_nadir_is_left_out() -> None:
    """A body over half the azimuths, 35-68 deg below the horizon, dark in every photo (it moves with the camera):
    unmasked it spoils the sweep; given as ``ignore`` (``prior.mask``), the true floor comes back."""
    lat = 90.0 - (np.arange(H) + 0.5) * 180.0 / H
    body = np.zeros((H, 2 * H), bool)
    body[(lat < -35.0) & (lat > -68.0), :H] = True
    photos = [(np.where(body[..., None], 0.05, img).astype(np.float32), pose) for img, pose in _photos()]
    centre = np.mean(CENTRES, axis=0)
    imgs, poses = [p[0] for p in photos], [p[1] for p in photos]
    spoilt = swept_floor(imgs, poses, UP, centre, 1.2 * FLOOR_M, 0.3, 20.0, H).distance
    assert spoilt is None or abs(spoilt / FLOOR_M - 1.0) > 0.02
    masked = swept_floor(imgs, poses, UP, centre, 1.2 * FLOOR_M, 0.3, 20.0, H, ignore=np.repeat(np.repeat(body, 2, axis=0), 2, axis=1))
    assert masked.distance == pytest.approx(FLOOR_M, rel=0.02)  # an ignore mask of another size is resized

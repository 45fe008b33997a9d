"""Tests of panoimager_ros/prior/rig_check.py: a rig at the nadir found by its sameness across panoramas.

Oracle written here: every panorama has its own random floor texture; a "tripod" is the same dark
shape pasted at the same pixels of the bottom rows of each.
"""

from __future__ import annotations

import numpy as np

from panoimager_ros.prior.mask import MaskConfig
from panoimager_ros.prior.rig_check import AGREEMENT, nadir_agreement, rig_mask

H = 128


def _panoramas(n: int, tripod: bool, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = rng.integers(60, 200, (H, 2 * H, 3), dtype=np.uint8)  # a floor that differs in every shot
        if tripod:
            img[H - 8:] = 10  # the base, 11 deg around the nadir
            img[H - 14:H - 8, ::32] = 20  # three-ish legs, the same columns every time
        out.append(img)
    return out


def test_a_rig_at_the_same_pixels_agrees_and_a_moving_floor_does_not() -> None:
    rig = nadir_agreement(_panoramas(4, tripod=True))
    floor = nadir_agreement(_panoramas(4, tripod=False))
    assert rig is not None and floor is not None
    assert rig > AGREEMENT > floor and abs(floor) < 0.2
    assert nadir_agreement(_panoramas(1, tripod=True)) is None  # nothing to compare
    flat = [np.full((H, 2 * H, 3), 90, np.uint8)] * 3
    assert nadir_agreement(flat) == 0.0  # no texture: no evidence of a rig


def test_a_rig_found_is_masked_and_named_unless_a_mask_is_set() -> None:
    mask, text = rig_mask(_panoramas(3, tripod=True), MaskConfig(auto_nadir_deg=20.0))
    assert mask.nadir_deg == 20.0 and mask.enabled
    assert text is not None and "all 3" in text and "masked within 20 deg" in text
    assert "prior.mask.auto_nadir_deg=0" in text and "prior.mask.nadir_deg=30" in text
    wider = MaskConfig(auto_nadir_deg=35.0)
    assert rig_mask(_panoramas(3, tripod=True), wider)[0].nadir_deg == 35.0
    assert rig_mask(_panoramas(3, tripod=True), wider)[0].auto_nadir_deg == 35.0  # the rest kept
    set_by_user = MaskConfig(nadir_deg=12.0, auto_nadir_deg=20.0)
    assert rig_mask(_panoramas(3, tripod=True), set_by_user) == (set_by_user, None)  # already masked
    plain = MaskConfig(auto_nadir_deg=20.0)
    kept, none = rig_mask(_panoramas(3, tripod=False), plain)
    assert kept is plain and none is None  # a floor that moves: nothing found


def test_with_the_auto_mask_off_the_rig_is_only_named_with_its_fix() -> None:
    off = MaskConfig()  # the default: only warn
    mask, text = rig_mask(_panoramas(3, tripod=True), off)
    assert mask is off and not mask.enabled
    assert text is not None and "all 3" in text and "--set prior.mask.nadir_deg=20" in text
    assert "masked within" not in text

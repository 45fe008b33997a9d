"""The classical prior on every real photo set of ``../shared/data``, at the fast preset (issue 28).

Real photographs reach code paths that the synthetic scenes do not (issue 28's crash came from a
RANSAC branch only a real pair hit). Each set runs through the prior exactly as ``panoimager
refine --preset fast`` does (the fast config, ``prepare_panoramas``, the splat charts, the
backend of ``make_prior``), and must end without an exception, with a finite rigid pose for every
registered panorama and all-NaN for the others (never a placeholder), and at least what the
prior reaches today (floors, see each test). The data lie outside the repository (their licences
forbid copying them in): ``PANOIMAGER_DATA`` names the folder (default ``../shared/data`` beside
the checkout); every test skips cleanly when its set is absent.

Cost: these are the suite's only minute-long tests (each set 1-3 min at fast on 2 shared cores, under
load), and they run only where the real sets are (never in CI's clean clone).

The sets: ``zind_living`` (5 photos of one room with annotated poses: the GT of the rotation
errors), ``chester`` (4 photos of a beer garden, no poses) and ``polyhaven_cc0`` (5 photos of 5
different rooms: nothing may be registered together).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.types import Panorama, PriorResult

DATA = Path(os.environ.get("PANOIMAGER_DATA", Path(__file__).resolve().parents[2].parent / "shared" / "data"))
LOAD_HEIGHT = 512  # photos are area-downscaled to this height on load: the fast preset's features see no more
#   (classical.feature_max_height 512) and the images go on to prepare_panoramas (max_pano_height 256)


def _set_folder(name: str) -> Path:
    root = DATA / name
    if not root.is_dir():
        pytest.skip(f"no ../shared data: {root} absent (set PANOIMAGER_DATA to the folder of the real photo sets)")
    return root


def _run_fast(panoramas: list[Panorama]) -> tuple[list[Panorama], PriorResult]:
    """The prior stage of the pipeline at the fast preset (pipeline/run.py: prepare, decompose, make_prior)."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.geometry.charts import decompose
    from panoimager_ros.pipeline.run import prepare_panoramas
    from panoimager_ros.prior.factory import make_prior

    cfg = make_config("fast")
    panos = prepare_panoramas(panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    return panos, make_prior(cfg.prior).estimate(panos, charts)


def _registered(res: PriorResult, n: int) -> list[int]:
    """The registered panoramas, after checking every pose: finite and rigid, or all NaN and listed unregistered."""
    unregistered = set(res.diagnostics.extra.get("unregistered", []))
    assert len(res.pano_world_from_cam) == n
    out = []
    for k, m in enumerate(res.pano_world_from_cam):
        m = np.asarray(m, np.float64)
        assert m.shape == (4, 4)
        if k in unregistered:  # rotation and translation NaN (the homogeneous row stays 0 0 0 1)
            assert np.all(np.isnan(m[:3])), f"panorama {k} is unregistered but has a pose"
            continue
        assert np.all(np.isfinite(m)), f"panorama {k} is registered with a non-finite pose"
        r = m[:3, :3]
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
        assert np.allclose(m[3], [0.0, 0.0, 0.0, 1.0])
        out.append(k)
    assert out, "no panorama carries the world frame"
    centres = [res.pano_world_from_cam[k][:3, 3] for k in out]
    if len(out) >= 2:  # a stand-in pose would repeat: the anchor's identity, or a copy of a neighbour's
        assert min(np.linalg.norm(a - b) for i, a in enumerate(centres) for b in centres[i + 1:]) > 0.0
    return out


def _photos(root: Path, pattern: str, height: int | None = LOAD_HEIGHT) -> list[Panorama]:
    """The photos matching ``pattern``, area-downscaled to ``height`` (None: as stored)."""
    from panoimager_ros.eval.bench_real import load_erp

    files = sorted(root.glob(pattern))
    if len(files) < 2:
        pytest.skip(f"fewer than 2 {pattern} photos in {root}")
    return [Panorama(load_erp(f, height if height is not None else 1 << 20), index=k) for k, f in enumerate(files)]


def _zind(leave_out: str | None = None, height: int | None = LOAD_HEIGHT) -> list[Panorama]:
    """zind_living's photos with their annotated poses, ``leave_out`` (a pano name) left out; at ``height`` (None:
    as stored, 2048x1024)."""
    from panoimager_ros.eval.bench_real import load_erp, parse_zind_csv, zind_world_from_cam

    root = _set_folder("zind_living")
    rows = [r for r in parse_zind_csv((root / "poses_metric.csv").read_text()) if r.name != leave_out]
    return [Panorama(load_erp(root / r.image, height if height is not None else 1 << 20), index=k,
                     world_from_cam_gt=zind_world_from_cam(r.x_m, r.y_m, r.yaw_deg, r.cam_height_m))
            for k, r in enumerate(rows)]


def test_zind_living_registers_every_photo_within_a_degree() -> None:
    """5 of 5 registered, every relative rotation within 1 deg of ZInD's annotated yaw (today: max 0.6 deg)."""
    from panoimager_ros.eval.metrics import rotation_error_deg

    panos, res = _run_fast(_zind())

    assert res.diagnostics.degenerate is None
    reg = _registered(res, len(panos))
    assert len(reg) == len(panos) == 5
    err = rotation_error_deg(res.pano_world_from_cam, [p.world_from_cam_gt for p in panos])  # (10,) pairs
    assert float(err.max()) <= 1.0, np.round(err, 2)


def test_zind_without_its_middle_photo_places_no_photo_wrongly() -> None:
    """The novel-view benchmark's fit for pano_5: SIFT links the kitchen's pano_6 to no other photo; the learned
    fallback's pano_4-6 pair is its only link, at 2.2-2.6 deg of parallax, and one RANSAC run in two lands 3-5 deg
    of yaw off with a few inliers fewer (learned.runs keeps the most inliers). All 4 are registered, every
    relative rotation within 1 deg of the annotation."""
    from panoimager_ros.eval.metrics import rotation_error_deg
    from panoimager_ros.prior import learned as lf

    panos, res = _run_fast(_zind(leave_out="pano_5"))
    reg = _registered(res, len(panos))
    assert {0, 1, 2} <= set(reg), res.diagnostics.extra.get("registration")
    if lf.unavailable(lf.XFEAT) is None:
        assert reg == [0, 1, 2, 3], res.diagnostics.warnings
    err = rotation_error_deg([res.pano_world_from_cam[k] for k in reg], [panos[k].world_from_cam_gt for k in reg])
    assert float(err.max()) <= 1.0, np.round(err, 2)


def test_zind_without_its_middle_photo_as_stored_places_the_kitchen_on_its_side() -> None:
    """As ``refine`` reads them (2048x1024), the learned fallback links the kitchen's pano_6 to pano_4 (10 deg of
    parallax, 9.5x chance): that pair's keypoints are not SIFT's, so its baseline scale comes from features along
    nearly the same rays of pano_4 (scale_links). Without it pano_6 sat on the wrong side of pano_4 (translation
    directions 64-177 deg off). Every relative rotation within 1.5 deg, every direction between two centres within
    5 deg, and no centre left known along a line only (today: at most 1.2 deg and 1.7 deg)."""
    from panoimager_ros.eval.bench_real import translation_direction_error_deg
    from panoimager_ros.eval.metrics import rotation_error_deg
    from panoimager_ros.prior import learned as lf

    photos = _zind(leave_out="pano_5", height=None)  # skips first without ../shared
    if lf.unavailable(lf.XFEAT) is not None:
        pytest.skip(f"the learned fallback is not installed: {lf.unavailable(lf.XFEAT)}")
    panos, res = _run_fast(photos)
    reg = _registered(res, len(panos))
    assert reg == [0, 1, 2, 3], res.diagnostics.warnings
    assert not [w for w in res.diagnostics.warnings if "one pair's direction" in w]
    est, gt = res.pano_world_from_cam, [p.world_from_cam_gt for p in panos]
    assert float(rotation_error_deg(est, gt).max()) <= 1.5  # pano_6's only link is the learned pair
    t_err = [translation_direction_error_deg(est[i], est[j], gt[i], gt[j]) for i in reg for j in reg if i < j]
    assert max(t_err) <= 5.0, np.round(t_err, 1)


def test_chester_runs_through_without_a_wrong_pose() -> None:
    """4 photos of one beer garden, wide baselines, at their full 3500x1750 (what ``refine`` gives the prior:
    the learned faces are sampled from it): no exception, no placeholder; at least the anchor (SIFT alone
    accepts no pair at fast, issue 28), and with the learned fallback installed at least 3 (today: 0, 1 and 2 by
    XFeat+LighterGlue, 0-1 and 0-2 at 4.5x and 7.7x their chance level), every used learned pair at >= 4x its
    chance level, the pergola pair 2-3 (the same wrong yaw from every matcher) never used; the pose graph joins
    registered panoramas only."""
    from panoimager_ros.prior import learned as lf

    root = _set_folder("chester")
    panos, res = _run_fast(_photos(root, "*.jpg", height=None))
    reg = _registered(res, len(panos))
    assert len(reg) >= 1
    if lf.unavailable(lf.XFEAT) is None:
        assert len(reg) >= 3, res.diagnostics.warnings
        used = [r for r in res.diagnostics.extra["registration"]["pairs"] if not r["rejected"]]
        assert used and all(r["features"] in ("sift", lf.XFEAT) for r in used)
        assert all(r["chance_inliers"] is None or r["inliers"] >= 4 * r["chance_inliers"] for r in used)
        assert not any((r["i"], r["j"]) == (2, 3) for r in used), used
    pairs = res.diagnostics.extra.get("pairs", [])
    assert all(i in reg and j in reg for i, j in pairs)  # edges join registered panoramas only
    if len(reg) < 2:
        assert res.diagnostics.degenerate and not pairs


def test_photos_of_different_rooms_are_never_registered_together() -> None:
    """5 photos of 5 different rooms (Poly Haven HDRs, read 8-bit): no pair may be accepted, by SIFT or by the
    learned fallback (which runs here, since SIFT leaves every photo unregistered)."""
    root = _set_folder("polyhaven_cc0")
    panos, res = _run_fast(_photos(root, "*.hdr"))
    reg = _registered(res, len(panos))
    assert len(reg) == 1 and res.diagnostics.degenerate, res.diagnostics.extra.get("pairs")
    assert not res.diagnostics.extra.get("pairs")

"""The motion regime and the self-check as the pipeline, report.json and the CLI summary show them."""

from __future__ import annotations

import json

import pytest

from panoimager_ros.cli import main
from panoimager_ros.core.config import make_config
from panoimager_ros.io.outputs import build_report, write_outputs
from panoimager_ros.pipeline.run import run_pipeline
from panoimager_ros.prior.regime import MotionRegime
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["max_pano_height=32", "charts.size=24", "completion.num_targets=2", "completion.size=24",
        "completion.pano_height=16", "splat.iterations=30", "splat.init_budget=1500", "splat.max_gaussians=3000",
        "output.render_height=16"]


@pytest.fixture(scope="module")
def rotation_run():
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=3, height=32, seed=0, jitter=0.0)
    cfg = make_config("fast", overrides=TINY, prior="oracle")
    return cfg, run_pipeline(cap.panoramas, cfg)


def test_result_carries_regime_and_self_check(rotation_run, tmp_path) -> None:
    cfg, res = rotation_run
    assert res.regime.label is MotionRegime.PURE_ROTATION  # an exact rotation
    per = res.selfcheck.per_panorama()
    assert [p["pano"] for p in per] == [0, 1, 2]
    assert set(per[0]["by_height"]) == {"16", "48"}  # output render size and the fit's (24 px charts of 90 deg)
    assert all(p["coverage"] > 0.98 for p in per)  # the fallback init leaves no empty direction
    report = json.loads(write_outputs(res, cfg, tmp_path / "out").report_json.read_text())
    assert report["regime"]["label"] == "pure_rotation" and report["regime"]["implication"]
    assert len(report["selfcheck"]["panoramas"]) == 3 and report["selfcheck"]["time_s"] > 0
    assert report["config"]["selfcheck"]["min_psnr_db"] == 25.0


def test_a_failing_self_check_warns_naming_the_panoramas(rotation_run) -> None:
    from panoimager_ros.pipeline.selfcheck import pipeline_self_check

    cfg, res = rotation_run
    strict = make_config("fast", overrides=TINY + ["selfcheck.min_psnr_db=99"], prior="oracle")
    check = pipeline_self_check(res.panoramas, res.prior, res.fit.model, strict)
    assert check.failing == [0, 1, 2] and [f"panorama {i} " in w for i, w in enumerate(check.warnings)] == [True] * 3
    off = make_config("fast", overrides=TINY + ["selfcheck.enabled=false"], prior="oracle")
    assert pipeline_self_check(res.panoramas, res.prior, res.fit.model, off) is None


def test_the_self_check_does_not_judge_what_the_mask_keeps_out_of_the_fit(rotation_run) -> None:
    # a robot body painted white over the bottom 40 deg of every input: judged, it fails the inputs; masked
    # (prior.mask.nadir_deg 50, which the fit also ignores), the check is that of the clean inputs
    import dataclasses

    from panoimager_ros.pipeline.selfcheck import pipeline_self_check

    cfg, res = rotation_run
    h = res.panoramas[0].image.shape[0]
    spoiled = [dataclasses.replace(p, image=p.image.copy()) for p in res.panoramas]
    for p in spoiled:
        p.image[h - int(round(h * 40 / 180)):] = 255
    masked = make_config("fast", overrides=TINY + ["prior.mask.nadir_deg=50"], prior="oracle")

    def psnr(panos, c):
        return [v["psnr_db"] for v in pipeline_self_check(panos, res.prior, res.fit.model, c).per_panorama()]

    assert max(psnr(spoiled, cfg)) < min(psnr(res.panoramas, cfg)) - 3.0
    assert psnr(spoiled, masked) == pytest.approx(psnr(res.panoramas, masked), abs=1e-6)


def test_a_tripod_at_the_nadir_is_named_and_masked_on_request() -> None:
    # the same dark base pasted under every panorama of a rotation scan (whose floor turns with the camera)
    import dataclasses

    cap = make_capture(TrajectoryKind.ROTATION, num_panos=3, height=32, seed=0, jitter=0.0)
    cfg = make_config("fast", overrides=TINY, prior="oracle")
    plain = run_pipeline(cap.panoramas, cfg)
    assert not [w for w in plain.warnings if "straight down" in w]
    panos = [dataclasses.replace(p, image=p.image.copy()) for p in cap.panoramas]
    for p in panos:
        p.image[-3:] = 5
        p.image[-4, ::8] = 5
    assert plain.config is not None and plain.config.prior.mask == cfg.prior.mask  # nothing found: unchanged
    named = run_pipeline(panos, cfg)  # by default the rig is named, with the setting that masks it
    assert [w for w in named.warnings if "straight down" in w and "prior.mask.nadir_deg=20" in w]
    assert named.config is not None and named.config.prior.mask.nadir_deg == 0.0
    auto = make_config("fast", overrides=TINY + ["prior.mask.auto_nadir_deg=20"], prior="oracle")
    rig = run_pipeline(panos, auto)
    assert [w for w in rig.warnings if "straight down" in w and "masked within 20 deg" in w]
    assert rig.config is not None and rig.config.prior.mask.nadir_deg == 20.0  # every later stage masks it
    assert auto.prior.mask.nadir_deg == 0.0  # the caller's config untouched
    assert build_report(rig, auto, 0)["config"]["prior"]["mask"]["nadir_deg"] == 20.0  # what render reads back


def test_cli_summary_names_regime_and_self_check(tmp_path, capsys) -> None:
    from panoimager_ros.synthetic.writer import write_bag

    bag = write_bag(make_capture(TrajectoryKind.ORBIT, num_panos=3, height=64), tmp_path / "bag")
    out = tmp_path / "out"
    tiny = ["max_pano_height=64", "charts.size=32", "completion.num_targets=2", "completion.size=32",
            "completion.pano_height=16", "splat.iterations=5", "splat.init_budget=500", "output.render_height=16"]
    args = ["refine", str(bag), "-o", str(out), "--preset", "fast", "--num-panoramas", "3"]
    assert main(args + [x for kv in tiny for x in ("--set", kv)]) == 0
    printed = capsys.readouterr().out
    assert "summary: motion regime " in printed and "summary: self-check " in printed
    report = json.loads((out / "report.json").read_text())
    assert report["regime"]["label"] in {m.value for m in MotionRegime}
    failing = report["selfcheck"]["failing"]
    assert all(any(f"self-check: panorama {i} " in w for w in report["warnings"]) for i in failing)

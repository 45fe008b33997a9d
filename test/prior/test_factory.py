"""Tests of panoimager_ros/prior/factory.py and the lazy panoimager_ros.prior namespace."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

from panoimager_ros.core.config_tree import flatten, set_value
from panoimager_ros.core.errors import BackendUnavailableError, ConfigError
from panoimager_ros.prior.da3 import Da3Config, Da3Prior, Da3RefView
from panoimager_ros.prior.factory import PriorConfig, PriorKind, make_prior
from panoimager_ros.prior.oracle import OraclePrior
from panoimager_ros.prior.vggt import VggtConfig


def test_defaults_and_kinds():
    cfg = PriorConfig()
    assert cfg.kind is PriorKind.CLASSICAL
    assert {k.value for k in PriorKind} == {"classical", "da3", "vggt", "oracle"}
    with pytest.raises(ConfigError, match="prior.kind"):
        PriorConfig(kind="da3")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="PriorConfig"):
        make_prior("oracle")  # type: ignore[arg-type]


def test_oracle_backend():
    backend = make_prior(PriorConfig(kind=PriorKind.ORACLE))
    assert isinstance(backend, OraclePrior) and backend.name == "oracle"


def test_da3_backend_checks_the_checkpoint_early(tmp_path):
    with pytest.raises(BackendUnavailableError, match="no checkpoint configured"):
        make_prior(PriorConfig(kind=PriorKind.DA3))
    (tmp_path / "config.json").write_text(json.dumps({"model_name": "da3-small"}))
    with pytest.raises(BackendUnavailableError, match="model.safetensors"):
        make_prior(PriorConfig(kind=PriorKind.DA3, da3=Da3Config(checkpoint_dir=str(tmp_path))))
    (tmp_path / "model.safetensors").write_bytes(b"")  # existence is checked here; weights load on estimate
    if importlib.util.find_spec("depth_anything_3") is None:
        pytest.skip("depth_anything_3 not installed")
    backend = make_prior(PriorConfig(kind=PriorKind.DA3, da3=Da3Config(checkpoint_dir=str(tmp_path))))
    assert isinstance(backend, Da3Prior) and backend.name == "da3"


def test_vggt_backend_unavailable_reason(tmp_path):
    with pytest.raises(BackendUnavailableError, match="vggt"):
        make_prior(PriorConfig(kind=PriorKind.VGGT, vggt=VggtConfig(checkpoint=str(tmp_path / "missing.pt"))))


def test_classical_backend():
    from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior

    cfg = PriorConfig()
    assert isinstance(cfg.classical, ClassicalConfig)
    backend = make_prior(cfg)
    assert isinstance(backend, ClassicalPrior)


def test_classical_missing_is_a_clear_error(monkeypatch):
    # The module exists; a None entry in sys.modules makes its import fail as a missing module would.
    monkeypatch.setitem(sys.modules, "panoimager_ros.prior.classical", None)
    with pytest.raises(BackendUnavailableError, match="module panoimager_ros.prior.classical is missing"):
        make_prior(PriorConfig())


def test_classical_missing_dependency_is_not_hidden(monkeypatch):
    # A module the classical backend imports being absent is a broken install, not "not written yet".
    import builtins

    real_import = builtins.__import__

    def _broken_import(name, *args, **kwargs):
        if name == "panoimager_ros.prior.classical":
            raise ModuleNotFoundError("No module named 'cv2'", name="cv2")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", _broken_import)
    with pytest.raises(ModuleNotFoundError, match="cv2"):
        make_prior(PriorConfig())


def test_config_tree_keys_coerce():
    cfg = PriorConfig()
    set_value(cfg, "kind", "da3")
    set_value(cfg, "da3.checkpoint_dir", "/models/da3")
    set_value(cfg, "da3.ref_view", "first")
    set_value(cfg, "vggt.input_size", "252")
    assert cfg.kind is PriorKind.DA3 and cfg.da3.checkpoint_dir == "/models/da3"
    assert cfg.da3.ref_view is Da3RefView.FIRST and cfg.vggt.input_size == 252
    flat = flatten(cfg)
    assert flat["kind"] == "da3" and flat["da3.model_name"] == "da3-small" and "oracle.require_depth" in flat


def test_package_exports_are_lazy():
    code = (
        "import sys, panoimager_ros.prior as p\n"
        "from panoimager_ros.prior import PriorConfig, make_prior, snap_to_rig, OraclePrior, Da3Config\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "assert 'cv2' not in sys.modules or 'panoimager_ros.prior.classical' in sys.modules, 'cv2 imported'\n"
        "assert 'depth_anything_3' not in sys.modules\n"
        "assert set(['PriorKind', 'Da3Prior', 'VggtPrior']) <= set(dir(p))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    from panoimager_ros import prior

    assert prior.make_prior is make_prior
    with pytest.raises(AttributeError, match="has no attribute 'not_a_name'"):
        prior.not_a_name  # noqa: B018


def test_mask_config_reaches_the_classical_prior() -> None:
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.errors import ConfigError as _ConfigError
    from panoimager_ros.prior.factory import make_prior as _make_prior

    cfg = make_config("fast", overrides=["prior.mask.nadir_deg=30"])
    assert cfg.prior.mask.nadir_deg == 30
    assert _make_prior(cfg.prior).mask.nadir_deg == 30
    with pytest.raises(_ConfigError, match="nadir_deg"):
        make_config("fast", overrides=["prior.mask.nadir_deg=120"])

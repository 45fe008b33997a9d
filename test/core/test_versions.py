"""core/versions.py: the supported dependency ranges, and the one-line refusal at the entry points."""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest

from panoimager_ros.core.errors import PanoImagerError
from panoimager_ros.core.versions import (
    SUPPORTED,
    UnsupportedVersionError,
    check_versions,
    installed_versions,
    parse_version,
    unsupported,
)

# Ubuntu noble's apt packages (ROS 2 Jazzy's platform) and the venv's pins (requirements.txt)
NOBLE = {"python": "3.12.3", "numpy": "1.26.4", "cv2": "4.6.0", "scipy": "1.11.4", "torch": "2.1.2"}
VENV = {"python": "3.11.7", "numpy": "2.4.6", "cv2": "5.1.0", "scipy": "1.17.1", "torch": "2.13.0+cpu"}


@pytest.mark.parametrize(("text", "expected"), [("1.26.4", (1, 26, 4)), ("2.13.0+cpu", (2, 13, 0)),
                                                ("4.6.0", (4, 6, 0)), ("2.1.2a0", (2, 1, 2)), ("3", (3,)),
                                                (" 1.11.4.dev0 ", (1, 11, 4))])
def test_parse_version(text, expected) -> None:
    assert parse_version(text) == expected


def test_parse_version_refuses_text_without_a_release() -> None:
    with pytest.raises(UnsupportedVersionError, match="'unknown'"):
        parse_version("unknown")


@pytest.mark.parametrize("found", [NOBLE, VENV])
def test_noble_apt_and_the_venv_pins_are_supported(found) -> None:
    assert unsupported(found) == []
    check_versions(found)


@pytest.mark.parametrize(("module", "text", "name"), [
    ("numpy", "1.21.5", "NumPy"), ("numpy", "1.25.2", "NumPy"), ("numpy", "3.0.0", "NumPy"),
    ("cv2", "4.5.4", "OpenCV"), ("cv2", "6.0.0", "OpenCV"), ("scipy", "1.10.1", "SciPy"),
    ("torch", "2.0.1", "PyTorch"), ("torch", "1.13.1+cu117", "PyTorch"), ("python", "3.10.12", "Python")])
def test_out_of_range_is_refused_with_one_line_naming_it(module, text, name) -> None:
    found = dict(NOBLE, **{module: text})
    assert unsupported(found) == [f"{name} {text} (supported: {next(s for s in SUPPORTED if s.module == module).describe()})"]
    with pytest.raises(UnsupportedVersionError, match=re.escape(f"{name} {text}")) as err:
        check_versions(found)
    message = str(err.value)
    assert "\n" not in message and f"{name} {text}" in message
    assert isinstance(err.value, PanoImagerError)  # the entry points' one-line handling applies


def test_every_bad_version_is_named_at_once() -> None:
    with pytest.raises(UnsupportedVersionError, match="NumPy 1.21.5") as err:
        check_versions(dict(NOBLE, numpy="1.21.5", scipy="1.8.0"))
    message = str(err.value)
    assert "NumPy 1.21.5" in message and "SciPy 1.8.0" in message and "OpenCV" not in message


def test_the_boundaries() -> None:
    numpy_range = next(s for s in SUPPORTED if s.module == "numpy")
    assert numpy_range.admits((1, 26, 0)) and numpy_range.admits((2, 99, 9))
    assert not numpy_range.admits((1, 25, 99)) and not numpy_range.admits((3, 0, 0))


def test_what_is_installed_here_is_supported() -> None:
    found = installed_versions()
    assert set(found) == {s.module for s in SUPPORTED}
    assert found["numpy"] == np.__version__
    assert found["python"].startswith(f"{sys.version_info.major}.{sys.version_info.minor}.")
    check_versions()


def test_the_cli_refuses_an_old_numpy_with_one_line(monkeypatch, capsys, tmp_path) -> None:
    from panoimager_ros import cli

    monkeypatch.setattr(np, "__version__", "1.21.5")
    assert cli.main(["bench", "-o", str(tmp_path / "bench")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("panoimager: error: unsupported NumPy 1.21.5"), err
    assert not (tmp_path / "bench").exists()  # refused before any work


def test_the_node_refuses_an_old_opencv_with_one_line(monkeypatch, capsys) -> None:
    pytest.importorskip("rclpy")
    import cv2

    from panoimager_ros.ros import node

    monkeypatch.setattr(cv2, "__version__", "4.5.4")
    assert node.main(["panoimager_node"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("panoimager_node: error: unsupported OpenCV 4.5.4"), err

"""The Python, NumPy, OpenCV, SciPy and PyTorch versions the package supports, checked at start.

An apt ROS 2 Jazzy install on Ubuntu noble brings Python 3.12, NumPy 1.26, OpenCV 4.6, SciPy 1.11 and
PyTorch 2.1 (``python3-torch``); the pip venv brings the pinned versions of requirements.txt. Both
ranges are supported. An older (or a next-major) version is refused at start with one line naming the
package, its version and the supported range, instead of an obscure failure deep in a job.
"""

from __future__ import annotations

import importlib
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass

from panoimager_ros.core.errors import PanoImagerError

Version = tuple[int, ...]


class UnsupportedVersionError(PanoImagerError):
    """An installed dependency is outside the supported range."""


@dataclass(frozen=True)
class Supported:
    """A supported range of one dependency: ``minimum <= version < below``."""

    name: str  # as the user knows it ("NumPy")
    module: str  # import name ("numpy"); "python" for the interpreter
    minimum: Version
    below: Version  # the first unsupported (next major) version

    def describe(self) -> str:
        """``>= 1.26, < 3``."""
        return f">= {dotted(self.minimum)}, < {dotted(self.below)}"

    def admits(self, version: Version) -> bool:
        """Whether ``version`` is in the range (compared on the range's own precision)."""
        return self.minimum <= version[: len(self.minimum)] and version[: len(self.below)] < self.below


# The floors are Ubuntu noble's apt versions (Jazzy's platform). The suite's geometry, io, msg_adapters, core,
# prior and completion tests pass on NumPy 1.26.4, SciPy 1.11.4 and OpenCV 4.6.0; PyTorch 2.1's floor is from
# the API the code calls (nothing newer than 2.1), not from a run.
SUPPORTED = (
    Supported("Python", "python", (3, 11), (4,)),
    Supported("NumPy", "numpy", (1, 26), (3,)),
    Supported("OpenCV", "cv2", (4, 6), (6,)),
    Supported("SciPy", "scipy", (1, 11), (2,)),
    Supported("PyTorch", "torch", (2, 1), (3,)),
)


def dotted(version: Version) -> str:
    """``(1, 26)`` -> ``"1.26"``."""
    return ".".join(str(p) for p in version)


def parse_version(text: str) -> Version:
    """The leading numeric release of a version string: ``"2.1.2+cpu"`` -> ``(2, 1, 2)``, ``"1.26.4"``.

    Raises:
        UnsupportedVersionError: ``text`` does not start with a number.
    """
    found = re.match(r"\d+(?:\.\d+)*", text.strip())
    if found is None:
        raise UnsupportedVersionError(f"cannot read the version {text!r}: expected a release like 1.26.4")
    return tuple(int(p) for p in found.group(0).split("."))


def installed_versions() -> dict[str, str]:
    """{module: version string} of the interpreter and each dependency (imported here)."""
    found = {"python": ".".join(str(p) for p in sys.version_info[:3])}
    for spec in SUPPORTED:
        if spec.module != "python":
            found[spec.module] = str(importlib.import_module(spec.module).__version__)
    return found


def unsupported(versions: Mapping[str, str]) -> list[str]:
    """One phrase per dependency outside its range (``"NumPy 1.21.5 (supported: >= 1.26, < 3)"``)."""
    bad = []
    for spec in SUPPORTED:
        text = versions.get(spec.module)
        if text is not None and not spec.admits(parse_version(text)):
            bad.append(f"{spec.name} {text} (supported: {spec.describe()})")
    return bad


def check_versions(versions: Mapping[str, str] | None = None) -> None:
    """Refuse unsupported versions with one line.

    Args:
        versions: {module: version}; default: what is installed.

    Raises:
        UnsupportedVersionError: a dependency is outside its supported range (all of them named).
    """
    bad = unsupported(installed_versions() if versions is None else versions)
    if bad:
        raise UnsupportedVersionError("unsupported " + "; ".join(bad) + ": install a supported version "
                                      "(apt on Ubuntu noble, or requirements.txt in a venv)")

"""report.json when the prior could not register enough panoramas (the run stops, the reasons stay).

A failed run leaves ``OUT/report.json`` with ``status: "failed"``, the error line and the prior's
registration diagnostics (per panorama features, per pair matches / inliers / model / residual /
why rejected). A folder that already holds other outputs is never touched: the report then goes
to ``OUT.failed_report.json`` beside it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from panoimager_ros.errors import InputError
from panoimager_ros.io_utils import atomic_write_json


class RegistrationError(InputError):
    """Too few panoramas could be registered; ``report`` holds the prior's diagnostics."""

    def __init__(self, message: str, report: dict[str, Any]) -> None:
        super().__init__("panoramas", message)
        self.report = report


def write_failure_report(out: str | Path, error: RegistrationError, extra: dict[str, Any] | None = None) -> Path:
    """Write the failure report (see module doc); returns its path."""
    out = Path(out)
    body = {"status": "failed", "error": str(error), "prior": {"registration": error.report}, **(extra or {})}
    reusable = not out.exists() or (out.is_dir() and {p.name for p in out.iterdir()} <= {"report.json"})
    path = out / "report.json" if reusable else out.with_name(out.name + ".failed_report.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_json(path, body)

"""report.json when the prior could not register enough panoramas (the run stops, the reasons stay).

A failed run leaves ``OUT/report.json`` with ``status: "failed"``, the error line and the prior's
registration diagnostics (per panorama features, per pair matches / inliers / model / residual /
why rejected). A folder that already holds other outputs is never touched: the report then goes
to ``OUT.failed_report.json`` beside it. A report written into ``OUT`` carries the output
contract's marker, so a rerun may replace it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from panoimager_ros import __version__
from panoimager_ros.core.errors import InputError
from panoimager_ros.io.atomic import atomic_write_json
from panoimager_ros.io.output_contract import MARKER, REPORT, write_marker


class RegistrationError(InputError):
    """Too few panoramas could be registered; ``report`` holds the prior's diagnostics."""

    def __init__(self, message: str, report: dict[str, Any]) -> None:
        super().__init__("panoramas", message)
        self.report = report


def write_failure_report(out: str | Path, error: RegistrationError, extra: dict[str, Any] | None = None) -> Path:
    """Write the failure report (see module doc); returns its path."""
    out = Path(out)
    body = {"status": "failed", "error": str(error), "prior": {"registration": error.report}, **(extra or {})}
    reusable = not out.exists() or (out.is_dir() and not out.is_symlink()
                                     and {p.name for p in out.iterdir()} <= {REPORT, MARKER})
    path = out / REPORT if reusable else out.with_name(out.name + ".failed_report.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    if reusable:  # ours: a rerun may replace it (output_contract)
        write_marker(out, __version__)
    return atomic_write_json(path, body)

"""Add NEW config keys to the preset snapshot test/data/config_presets.json (existing keys are kept).

    python tools/preset_snapshot_add.py

A key that already has a value is never rewritten: the snapshot pins how each preset resolved
before; only a key that did not exist then gets its present value.
"""

from __future__ import annotations

import json
from pathlib import Path

from panoimager_ros.core.config import make_config
from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.presets import Preset

FIXTURE = Path(__file__).resolve().parents[1] / "test" / "data" / "config_presets.json"


def main() -> int:
    """Add the missing keys of every preset and print them."""
    snap = json.loads(FIXTURE.read_text())
    for preset in Preset:
        got = json.loads(json.dumps(flatten(make_config(preset)), default=str))
        new = {k: v for k, v in got.items() if k not in snap[preset.value]}
        snap[preset.value].update(new)
        print(preset.value, "added", sorted(new))
    FIXTURE.write_text(json.dumps(snap, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Write test/data/rosdistro_keys.yaml: how each package.xml dependency key resolves for ROS 2 Jazzy on
Ubuntu noble, read from a ros/rosdistro checkout (test/test_package_xml.py checks package.xml against it).

    git clone --depth 1 https://github.com/ros/rosdistro /tmp/rosdistro
    python tools/rosdep_snapshot.py /tmp/rosdistro --commit "$(git -C /tmp/rosdistro rev-parse HEAD)"
    python tools/rosdep_snapshot.py /tmp/rosdistro --check    # exit 1 if a key no longer resolves

A ROS package key resolves when jazzy/distribution.yaml releases a package of that name; a system key
when rosdep/base.yaml or rosdep/python.yaml gives it apt packages for ubuntu noble (a pip-only rule
is not a resolution here: bloom cannot release it and noble's pip refuses to run under PEP 668).
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO / "test" / "data" / "rosdistro_keys.yaml"
DEPEND_TAGS = ("depend", "build_depend", "build_export_depend", "buildtool_depend", "exec_depend",
               "test_depend", "doc_depend")
DISTRO, OS_NAME, OS_CODENAME = "jazzy", "ubuntu", "noble"


def package_keys(package_xml: Path = REPO / "package.xml") -> list[str]:
    """Every dependency key of ``package_xml`` (sorted, unique)."""
    root = ET.parse(package_xml).getroot()
    return sorted({el.text.strip() for tag in DEPEND_TAGS for el in root.iter(tag) if el.text})


def released_packages(distribution: dict[str, Any]) -> dict[str, str]:
    """{package name: release version} of a rosdistro distribution.yaml."""
    found: dict[str, str] = {}
    for repo_name, repo in (distribution.get("repositories") or {}).items():
        release = repo.get("release") or {}
        if "version" not in release:
            continue
        for name in release.get("packages") or [repo_name]:
            found[name] = str(release["version"])
    return found


def noble_apt(rule: Any) -> list[str] | None:
    """The apt packages a rosdep rule gives ubuntu noble, or None (no rule, pip only, or null for noble)."""
    if not isinstance(rule, dict) or OS_NAME not in rule:
        return None
    entry = rule[OS_NAME]
    if isinstance(entry, dict) and ("pip" in entry or "source" in entry):
        return None
    if isinstance(entry, dict):
        entry = entry.get(OS_CODENAME, entry.get("*"))
    if isinstance(entry, dict):  # {apt: {packages: [...]}} form
        entry = (entry.get("apt") or {}).get("packages")
    return [str(p) for p in entry] if isinstance(entry, list) and entry else None


def resolve(keys: list[str], rosdistro: Path) -> dict[str, Any]:
    """The snapshot: {"ros_packages": {key: version}, "system": {key: [apt packages]}, "unresolved": [...]}."""
    released = released_packages(yaml.safe_load((rosdistro / DISTRO / "distribution.yaml").read_text()))
    rules: dict[str, Any] = {}
    for name in ("base.yaml", "python.yaml"):
        rules.update(yaml.safe_load((rosdistro / "rosdep" / name).read_text()))
    out: dict[str, Any] = {"ros_packages": {}, "system": {}, "unresolved": []}
    for key in keys:
        apt = noble_apt(rules.get(key))
        if key in released:
            out["ros_packages"][key] = released[key]
        elif apt is not None:
            out["system"][key] = apt
        else:
            out["unresolved"].append(key)
    return out


def main(argv: list[str] | None = None) -> int:
    """Rewrite the snapshot (or only check) from a rosdistro checkout."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("rosdistro", type=Path, help="a checkout of https://github.com/ros/rosdistro")
    p.add_argument("--check", action="store_true", help="only report; exit 1 if a key does not resolve")
    p.add_argument("--commit", default="", help="the rosdistro commit read (recorded in the snapshot)")
    a = p.parse_args(argv)
    snap = resolve(package_keys(), a.rosdistro)
    snap["rosdistro_commit"] = a.commit
    if snap["unresolved"]:
        print(f"rosdep_snapshot: keys that do not resolve for {DISTRO}/{OS_CODENAME}: {snap['unresolved']}",
              file=sys.stderr)
    if not a.check:
        header = (f"# How package.xml's keys resolve for ROS 2 {DISTRO} on {OS_NAME} {OS_CODENAME}\n"
                  "# (ros/rosdistro: jazzy/distribution.yaml, rosdep/base.yaml, rosdep/python.yaml).\n"
                  "# Written by tools/rosdep_snapshot.py; checked by test/test_package_xml.py.\n")
        SNAPSHOT.write_text(header + yaml.safe_dump(snap, sort_keys=True))
        print(f"wrote {SNAPSHOT}")
    return 1 if snap["unresolved"] else 0


if __name__ == "__main__":
    sys.exit(main())

"""Build ROS 2 interface packages (tf2_msgs) from their .msg/.srv/.action text into a venv.

The registry's ROS 2 Jazzy wheels (requirements-interfaces.txt) carry rclpy and the rosidl
toolchain but not tf2_msgs. This tool makes a venv able to ``import tf2_msgs.msg``:

1. it rewrites the build container's paths baked into the wheels (the
   ``*__rosidl_generator_pyExport.cmake`` include folders and the ament index's
   ``parent_prefix_path`` resource) to the venv's own Python and numpy include folders;
2. it configures, builds and installs each package under tools/interfaces/ with cmake into the
   venv's prefix (the venv root is the ament prefix, so no setup script is needed afterwards);
3. it skips a package whose Python module already imports with the expected type hash.

It prints one line saying what it did; a failure is one line on stderr and exit status 1.

    python tools/build_ros_interfaces.py --venv .venv [--jobs 2] [--force]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
INTERFACES_DIR = HERE / "interfaces"

# Path prefixes of the wheel build container (manylinux's /opt/python/cp3XX-cp3XX).
_CONTAINER_PREFIX = re.compile(r"/opt/python/cp3\d+-cp3\d+")
_CONTAINER_PY_INCLUDE = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
_CONTAINER_NUMPY_INCLUDE = re.compile(r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_core/include")


class InterfaceBuildError(RuntimeError):
    """A step of the build failed; the message names the step and the input."""


@dataclass(frozen=True)
class InterfacePackage:
    """One interface package under tools/interfaces/ and what proves it installed."""

    name: str  # package name (folder under tools/interfaces/)
    probe_module: str  # Python module to import, e.g. tf2_msgs.msg
    probe_type: str  # a type of that module whose hash is checked
    type_hash: str  # its RIHS01 type hash as released (empty: any hash)

    @property
    def source(self) -> Path:
        """The package's folder (CMakeLists.txt, package.xml, msg/, srv/, action/)."""
        return INTERFACES_DIR / self.name


# The hash is Jazzy's tf2_msgs/msg/TFMessage (rosidl_generator_type_description, RIHS01).
PACKAGES: tuple[InterfacePackage, ...] = (
    InterfacePackage(
        name="tf2_msgs",
        probe_module="tf2_msgs.msg",
        probe_type="TFMessage",
        type_hash="RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    ),
)


@dataclass(frozen=True)
class VenvPaths:
    """The venv as an ament prefix, and the include folders its extensions build against."""

    prefix: Path
    python: Path
    py_include: str
    numpy_include: str


def venv_paths(venv: Path) -> VenvPaths:
    """Ask the venv's own interpreter for its include folders (InterfaceBuildError if not a venv)."""
    python = venv / "bin" / "python3"
    if not python.exists():
        raise InterfaceBuildError(f"--venv {venv}: expected a virtual environment with bin/python3")
    code = "import json, sysconfig, numpy; print(json.dumps([sysconfig.get_paths()['include'], numpy.get_include()]))"
    proc = subprocess.run([str(python), "-c", code], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise InterfaceBuildError(f"--venv {venv}: its python cannot import numpy ({_last_line(proc.stderr)})")
    py_include, numpy_include = json.loads(proc.stdout.strip().splitlines()[-1])
    return VenvPaths(prefix=venv.resolve(), python=python, py_include=py_include, numpy_include=numpy_include)


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def _rewrite(path: Path, pairs: list[tuple[re.Pattern[str], str]]) -> bool:
    """Apply the substitutions to one file; True when it changed."""
    text = path.read_text()
    new = text
    for pattern, repl in pairs:
        new = pattern.sub(repl.replace("\\", "\\\\"), new)
    if new == text:
        return False
    path.write_text(new)
    return True


def fix_container_paths(paths: VenvPaths) -> int:
    """Rewrite the wheel container's paths to the venv's; returns how many files changed."""
    share = paths.prefix / "share"
    changed = 0
    include_pairs = [(_CONTAINER_NUMPY_INCLUDE, paths.numpy_include), (_CONTAINER_PY_INCLUDE, paths.py_include)]
    for export in sorted(share.glob("*/cmake/*__rosidl_generator_pyExport.cmake")):
        changed += _rewrite(export, include_pairs)
    resource = share / "ament_index" / "resource_index" / "parent_prefix_path"
    prefix_pairs = [(_CONTAINER_PREFIX, str(paths.prefix))]
    for entry in sorted(resource.glob("*")) if resource.is_dir() else []:
        changed += _rewrite(entry, prefix_pairs)
    return changed


def installed_hash(paths: VenvPaths, pkg: InterfacePackage) -> str | None:
    """The probe type's hash when the venv imports the package's module; None when it does not."""
    code = f"import {pkg.probe_module} as m; getattr(m, {pkg.probe_type!r})"
    env = dict(os.environ, ROS_LOG_DIR=os.environ.get("ROS_LOG_DIR", tempfile.gettempdir()))
    proc = subprocess.run([str(paths.python), "-c", code], capture_output=True, text=True, check=False, env=env)
    if proc.returncode != 0:
        return None
    subfolder = pkg.probe_module.rsplit(".", 1)[-1]
    description = paths.prefix / "share" / pkg.name / subfolder / f"{pkg.probe_type}.json"
    full_name = f"{pkg.name}/{subfolder}/{pkg.probe_type}"
    try:
        hashes = json.loads(description.read_text())["type_hashes"]
        return next(str(h["hash_string"]) for h in hashes if h["type_name"] == full_name)
    except (OSError, ValueError, KeyError, TypeError, StopIteration):
        return None


def _run(cmd: list[str], step: str, env: dict[str, str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if proc.returncode != 0:
        log = (proc.stdout + proc.stderr).strip().splitlines()
        errors = [line for line in log if "error" in line.lower()] or log
        raise InterfaceBuildError(f"{step} failed (exit {proc.returncode}): {errors[-1] if errors else 'no output'}")


def build_package(paths: VenvPaths, pkg: InterfacePackage, jobs: int) -> None:
    """Configure, build and install one package with cmake into the venv prefix."""
    if not (pkg.source / "CMakeLists.txt").is_file():
        raise InterfaceBuildError(f"{pkg.source}: expected an interface package with a CMakeLists.txt")
    cmake = shutil.which("cmake")
    if cmake is None:
        raise InterfaceBuildError("cmake: expected on PATH (cmake >= 3.22) to build ROS interfaces")
    prefix = str(paths.prefix)
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix,
               PATH=f"{paths.python.parent}{os.pathsep}{os.environ.get('PATH', '')}",
               LD_LIBRARY_PATH=f"{prefix}/lib{os.pathsep}{os.environ.get('LD_LIBRARY_PATH', '')}")
    env.pop("PYTHONPATH", None)  # the venv's own site-packages only
    with tempfile.TemporaryDirectory(prefix=f"rosidl-{pkg.name}-") as build:
        _run([cmake, "-S", str(pkg.source), "-B", build, "-DCMAKE_BUILD_TYPE=Release", "-DBUILD_TESTING=OFF",
              f"-DCMAKE_PREFIX_PATH={prefix}", f"-DCMAKE_INSTALL_PREFIX={prefix}",
              f"-DPython3_EXECUTABLE={paths.python}"], f"cmake configure of {pkg.name}", env)
        _run([cmake, "--build", build, "-j", str(jobs)], f"cmake build of {pkg.name}", env)
        _run([cmake, "--install", build], f"cmake install of {pkg.name}", env)


def source_digest(pkg: InterfacePackage) -> str:
    """sha256 over the package's source files (relative names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(p for p in pkg.source.rglob("*") if p.is_file()):
        digest.update(path.relative_to(pkg.source).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _digest_file(paths: VenvPaths, pkg: InterfacePackage) -> Path:
    return paths.prefix / "share" / pkg.name / "panoimager_source.sha256"


def is_current(paths: VenvPaths, pkg: InterfacePackage) -> bool:
    """True when the package imports, its probe type has the expected hash and it was built from this source."""
    found = installed_hash(paths, pkg)
    if found is None or (pkg.type_hash and found != pkg.type_hash):
        return False
    try:
        return _digest_file(paths, pkg).read_text().strip() == source_digest(pkg)
    except OSError:
        return False


def ensure_packages(paths: VenvPaths, jobs: int, force: bool) -> tuple[list[str], list[str]]:
    """Build each package that is not current (see is_current); (built, skipped) names."""
    built: list[str] = []
    skipped: list[str] = []
    for pkg in PACKAGES:
        if not force and is_current(paths, pkg):
            skipped.append(pkg.name)
            continue
        build_package(paths, pkg, jobs)
        _digest_file(paths, pkg).write_text(source_digest(pkg) + "\n")
        found = installed_hash(paths, pkg)
        if found is None:
            raise InterfaceBuildError(f"{pkg.name}: built and installed, but `import {pkg.probe_module}` fails")
        if pkg.type_hash and found != pkg.type_hash:
            raise InterfaceBuildError(f"{pkg.name}/{pkg.probe_type}: type hash {found}, expected {pkg.type_hash}")
        built.append(pkg.name)
    return built, skipped


def main(argv: list[str] | None = None) -> int:
    """Command line: fix the venv's paths, build what is missing, print one line; exit status 1 on failure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--venv", type=Path, default=Path(sys.prefix), help="the venv to install into")
    parser.add_argument("--jobs", type=int, default=2, help="parallel compile jobs (default 2)")
    parser.add_argument("--force", action="store_true", help="rebuild even when already installed")
    args = parser.parse_args(argv)
    start = time.monotonic()
    try:
        paths = venv_paths(args.venv)
        fixed = fix_container_paths(paths)
        built, skipped = ensure_packages(paths, max(1, args.jobs), args.force)
    except (InterfaceBuildError, OSError) as exc:
        print(f"build_ros_interfaces: {exc}", file=sys.stderr)
        return 1
    print(f"build_ros_interfaces: {paths.prefix}: fixed paths in {fixed} files; built {', '.join(built) or 'nothing'};"
          f" already installed {', '.join(skipped) or 'nothing'} ({time.monotonic() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

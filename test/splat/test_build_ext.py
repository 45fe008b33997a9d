"""splat/build_ext.py: where the C++ extension is looked for (tree, then the user's cache), the first-use build
of an installed package, and the one line saying which rasterizer runs."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from panoimager_ros.splat import build_ext, cpp_ext, rasterize_cpp

TREE_LIBRARY = build_ext.library_path()  # the Makefile's in-tree build, before any monkeypatch


@pytest.fixture
def no_builds(tmp_path, monkeypatch) -> tuple[Path, Path]:
    """An empty tree build folder and an empty cache ($XDG_CACHE_HOME); the loaded-extension cache cleared."""
    tree, cache = tmp_path / "tree", tmp_path / "xdg"
    monkeypatch.setattr(build_ext, "BUILD_DIR", tree)
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    monkeypatch.delenv(build_ext.BUILD_ENV, raising=False)
    rasterize_cpp.load_extension.cache_clear()
    yield tree, cache / "panoimager" / "cpp"
    rasterize_cpp.load_extension.cache_clear()


def test_cache_dir_follows_xdg_and_defaults_to_home(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert build_ext.cache_dir() == tmp_path / "panoimager" / "cpp"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert build_ext.cache_dir() == tmp_path / "home" / ".cache" / "panoimager" / "cpp"


def test_find_library_looks_in_the_tree_then_the_cache(no_builds) -> None:
    tree, cache = no_builds
    name = f"{build_ext.extension_name()}.so"
    assert build_ext.find_library() is None
    cache.mkdir(parents=True)
    (cache / name).write_bytes(b"")
    assert build_ext.find_library() == cache / name
    tree.mkdir()
    (tree / name).write_bytes(b"")
    assert build_ext.find_library() == tree / name
    (tree / f"{build_ext.NAME_PREFIX}_000000000000.so").write_bytes(b"")  # another source hash: never picked
    assert build_ext.find_library() == tree / name


def test_without_a_build_and_with_building_off_the_fallback_is_named(no_builds, monkeypatch) -> None:
    monkeypatch.setenv(build_ext.BUILD_ENV, "0")
    logged: list[str] = []
    found = cpp_ext.ensure_built(logged.append)
    assert not found.cpp and logged == []
    assert found.line().startswith("rasterizer: PyTorch reference fallback") and "PANOIMAGER_BUILD_CPP=1" in found.line()
    assert not rasterize_cpp.available()


def test_a_source_checkout_builds_with_make_and_an_installed_package_on_first_use(no_builds, monkeypatch) -> None:
    assert build_ext.source_checkout()  # this test runs from the tree, Makefile beside the package
    started: list[Path] = []
    monkeypatch.setattr(build_ext, "build", lambda verbose=False, build_dir=None: started.append(build_dir))
    found = cpp_ext.ensure_built(lambda _: None)
    assert not found.cpp and started == [] and "`make venv`" in found.line()
    monkeypatch.setattr(build_ext, "source_checkout", lambda: False)  # as installed by colcon
    cpp_ext.ensure_built(lambda _: None)
    assert started == [no_builds[1]]


def test_a_failed_first_use_build_falls_back_and_says_why(no_builds, monkeypatch) -> None:
    _, cache = no_builds
    monkeypatch.setenv(build_ext.BUILD_ENV, "1")

    def no_compiler(verbose: bool = False, build_dir: Path = cache) -> None:
        raise RuntimeError("Ninja is required to load C++ extensions")

    monkeypatch.setattr(build_ext, "build", no_compiler)
    logged: list[str] = []
    found = cpp_ext.ensure_built(logged.append)
    assert not found.cpp and "the C++ build failed: Ninja is required" in found.line()
    assert len(logged) == 1 and str(cache) in logged[0]  # the one progress line names where it builds


@pytest.mark.skipif(not TREE_LIBRARY.is_file(), reason="no in-tree C++ build (make venv)")
def test_a_first_use_build_lands_in_the_cache_and_is_loaded_from_there(no_builds, monkeypatch) -> None:
    """The compile itself is the Makefile's (about a minute): here 'building' copies that real library."""
    tree, cache = no_builds
    built_into: list[Path] = []

    def copy_build(verbose: bool = False, build_dir: Path = tree) -> None:
        built_into.append(build_dir)
        build_dir.mkdir(parents=True, exist_ok=True)
        shutil.copy2(TREE_LIBRARY, build_dir / TREE_LIBRARY.name)

    monkeypatch.setattr(build_ext, "build", copy_build)
    monkeypatch.setenv(build_ext.BUILD_ENV, "1")
    assert not rasterize_cpp.available()  # nothing in the tree or the cache yet (and that answer is cached)
    found = cpp_ext.ensure_built(lambda _: None)
    assert built_into == [cache] and found.cpp, found.line()
    assert found.line().startswith("rasterizer: C++ kernels") and str(cache) in found.line()
    assert rasterize_cpp.available() and build_ext.find_library() == cache / TREE_LIBRARY.name
    again = cpp_ext.ensure_built(lambda _: None)  # the next start finds it: no second build
    assert again.cpp and built_into == [cache]


@pytest.mark.skipif(not TREE_LIBRARY.is_file(), reason="no in-tree C++ build (make venv)")
def test_the_in_tree_build_is_used_without_building() -> None:
    rasterize_cpp.load_extension.cache_clear()
    logged: list[str] = []
    found = cpp_ext.ensure_built(logged.append, build_missing=False)
    assert found.cpp and found.detail == str(TREE_LIBRARY) and logged == []


def test_a_build_in_progress_is_not_joined_and_a_stale_lock_is_removed(no_builds, monkeypatch) -> None:
    """torch waits while its lock file exists: a killed build's lock must not hang every later start."""
    _, cache = no_builds
    cache.mkdir(parents=True)
    lock = cache / "lock"
    lock.write_text("")
    started: list[Path] = []
    monkeypatch.setattr(build_ext, "build", lambda verbose=False, build_dir=cache: started.append(build_dir))
    monkeypatch.setenv(build_ext.BUILD_ENV, "1")
    found = cpp_ext.ensure_built(lambda _: None)
    assert not found.cpp and "another process is building" in found.line() and started == []
    old = time.time() - build_ext.STALE_LOCK_S - 60
    os.utime(lock, (old, old))
    cpp_ext.ensure_built(lambda _: None)
    assert not lock.exists() and started == [cache]

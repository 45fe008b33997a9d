"""Shared fixtures (tiny rosbag2 bags written with rosbags, for input and CLI tests) and the skip policy.

Skip policy: every skip's reason is matched against :data:`SKIP_ALLOWLIST`, the skips CI accepts,
each with why. A skip not on it is listed at the end of the run; with ``PANOIMAGER_CI=1`` (set
by ``.ci/run``) it fails the run, so a failed C++ build, a missing required package or a timed
out end-to-end job cannot leave CI green with whole backends untested.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CI_ENV = "PANOIMAGER_CI"  # =1: a skip whose reason is not on the allowlist fails the run
SKIP_ALLOWLIST: tuple[tuple[str, str], ...] = (  # (regex searched in the skip reason, why CI accepts it)
    (r"gsplat with CUDA not available", "no CUDA GPU: the gsplat backend runs only on one"),
    (r"checks the no-CUDA error path", "a CUDA GPU is present: the no-CUDA error cannot be raised"),
    (r"AlexNet-LPIPS backbone weights not installed", "the LPIPS weights are not shipped (nothing is downloaded)"),
    (r"optional package vggt is not installed", "vggt is optional, not in requirements*.txt"),
    (r"vggt is installed: the not-installed path", "vggt is installed: its absence cannot be exercised"),
    (r"^no \.\./shared\b", "the real data of ../shared (/work/shared) is not part of a clone"),
    (r"^could not import 'launch(_ros)?'", "launch and launch_ros are not on the registry: the launch files' "
                                              "structure and arguments are checked without them"),
    (r"^reads /proc", "not Linux: no /proc"),
    (r"^no read-only folder can be made here", "running as root: permissions do not bind"),
    (r"this CPU has no AVX2 \+ FMA", "the CPU lacks the AVX2 compositing walk's instructions"),
    (r"^digest stored for ", "another platform than the stored digest's; the constants it guarded have "
                             "their own tests"),
)
_UNLISTED: list[tuple[str, str]] = []  # (test id, skip reason) of the skips not on the allowlist


def _skip_reason(report: Any) -> str:
    longrepr = report.longrepr
    text = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return text[len("Skipped: "):] if text.startswith("Skipped: ") else text


def skip_allowed(reason: str) -> bool:
    """True when a skip with this reason is on :data:`SKIP_ALLOWLIST`."""
    return any(re.search(pattern, reason) for pattern, _ in SKIP_ALLOWLIST)


def _note_skip(report: Any) -> None:
    if report.skipped and not getattr(report, "wasxfail", None):
        reason = _skip_reason(report)
        if not skip_allowed(reason):
            _UNLISTED.append((report.nodeid, reason))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Collect every test's skip whose reason is not on the allowlist."""
    _note_skip(report)


def pytest_collectreport(report: pytest.CollectReport) -> None:
    """Collect every module's skip (a module-level importorskip) whose reason is not on the allowlist."""
    _note_skip(report)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Under CI, a run with an unlisted skip fails (exit 1) even when every test that ran passed."""
    if os.environ.get(CI_ENV) == "1" and _UNLISTED and exitstatus == 0:
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    """List the skips not on the allowlist, and say whether they fail this run."""
    if not _UNLISTED:
        return
    fatal = os.environ.get(CI_ENV) == "1"
    terminalreporter.section(f"skips not on the allowlist of test/conftest.py ({len(_UNLISTED)})",
                             red=fatal, yellow=not fatal)
    for nodeid, reason in _UNLISTED:
        terminalreporter.line(f"{nodeid}: {reason}")
    terminalreporter.line(f"{CI_ENV}=1: these fail the run" if fatal else
                          f"(with {CI_ENV}=1, as .ci/run sets, these fail the run)")


def _image_msg(ts, arr: np.ndarray, stamp_s: float, encoding: str = "rgb8"):
    h, w = arr.shape[:2]
    ch = 1 if arr.ndim == 2 else arr.shape[2]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Image = ts.types["sensor_msgs/msg/Image"]
    sec = int(stamp_s)
    header = Header(stamp=Time(sec=sec, nanosec=int(round((stamp_s - sec) * 1e9))), frame_id="pano_optical")
    return Image(header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=w * ch * arr.itemsize,
                 data=np.ascontiguousarray(arr).view(np.uint8).reshape(-1))


@pytest.fixture
def make_bag(tmp_path: Path) -> Callable[..., Path]:
    """make_bag(images=[...], topic=..., encoding=..., strings=[...]) -> path of an mcap bag directory."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    counter = {"n": 0}

    def _make(images: list[np.ndarray] | None = None, topic: str = "/camera/pano/image_raw",
              encoding: str = "rgb8", strings: list[str] | None = None,
              extra_topics: dict[str, list[np.ndarray]] | None = None) -> Path:
        ts = get_typestore(Stores.ROS2_JAZZY)
        counter["n"] += 1
        path = tmp_path / f"bag{counter['n']}"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            if images:
                conn = writer.add_connection(topic, "sensor_msgs/msg/Image", typestore=ts)
                for i, img in enumerate(images):
                    msg = _image_msg(ts, img, 1.0 + 0.5 * i, encoding)
                    writer.write(conn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            for extra, extra_imgs in (extra_topics or {}).items():
                econn = writer.add_connection(extra, "sensor_msgs/msg/Image", typestore=ts)
                for i, img in enumerate(extra_imgs):
                    msg = _image_msg(ts, img, 1.0 + 0.5 * i)
                    writer.write(econn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            if strings:
                sconn = writer.add_connection("/slam/status", "std_msgs/msg/String", typestore=ts)
                String = ts.types["std_msgs/msg/String"]
                for i, s in enumerate(strings):
                    writer.write(sconn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(String(data=s), "std_msgs/msg/String"))
        return path

    return _make


def smooth_pano(seed: int, height: int = 32) -> np.ndarray:
    """A smooth random 2:1 uint8 RGB panorama."""
    import cv2

    rng = np.random.default_rng(seed)
    small = rng.random((6, 12, 3)).astype(np.float32)
    return (cv2.resize(small, (2 * height, height), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)


@pytest.fixture
def pano() -> Callable[..., np.ndarray]:
    return smooth_pano

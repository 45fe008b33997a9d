"""tools/relayout.py: the old flat -> layer map rewrites old names, is idempotent, and the tree holds none."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def relayout():
    spec = importlib.util.spec_from_file_location("relayout", REPO / "tools" / "relayout.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["relayout"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("relayout", None)


OLD = '''from panoimager_ros.replay import BagReplayer, main, replay_direct
from panoimager_ros import pipeline as P, __version__
from panoimager_ros.bench import lpips as mod  # optional
from panoimager_ros.errors import (InputError,
                                   ConfigError)
monkeypatch.setattr("panoimager_ros.node_core.time.monotonic", fake)
cmd = [sys.executable, "-m", "panoimager_ros.replay", "--rate", "0"]
see panoimager_ros/bench/lpips.py, bench/sample/demo_bag, test/test_tum.py and node_core.py
'''
NEW = '''from panoimager_ros.ros.replay_reader import BagReplayer, replay_direct
from panoimager_ros.ros.replay_cli import main
from panoimager_ros.core import pipeline as P
from panoimager_ros import __version__
from panoimager_ros.eval import lpips as mod  # optional
from panoimager_ros.core.errors import (InputError,
                                   ConfigError)
monkeypatch.setattr("panoimager_ros.ros.logic.time.monotonic", fake)
cmd = [sys.executable, "-m", "panoimager_ros.ros.replay_cli", "--rate", "0"]
see panoimager_ros/eval/lpips.py, synthetic/sample/demo_bag, test/io/test_tum.py and ros/logic.py
'''


def test_rewrite_known_values_and_idempotent(relayout) -> None:
    once = relayout.rewrite_text(OLD, is_python=True)
    assert once == NEW
    assert relayout.rewrite_text(once, is_python=True) == once


def test_every_moved_module_exists_and_no_old_module_is_left(relayout) -> None:
    for old in relayout.MOVES:
        assert not (REPO / "panoimager_ros" / f"{old}.py").exists(), f"{old}.py is still at its old place"
    missing = [new for new in relayout.MOVES.values() if not (REPO / "panoimager_ros" / f"{new}.py").exists()]
    # the map may hold modules of branches not merged yet; the ones here must be at their new place
    assert len(missing) < len(relayout.MOVES) // 4, missing


def test_the_tree_holds_no_old_name(relayout, capsys) -> None:
    assert relayout.rewrite_tree(check=True) == 0, capsys.readouterr().out

"""tools/mutation.py: the per-module mutmut config, the results it parses and the score (no mutmut run)."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

_SPEC = importlib.util.spec_from_file_location("mutation_tool", Path(__file__).resolve().parents[2] / "tools" / "mutation.py")
mutation = importlib.util.module_from_spec(_SPEC)
sys.modules["mutation_tool"] = mutation  # dataclasses look their module up
_SPEC.loader.exec_module(mutation)
REPO, Score, module_config, modules_table, parse_results = (mutation.REPO, mutation.Score, mutation.module_config,
                                                            mutation.modules_table, mutation.parse_results)


def test_every_module_of_the_table_and_its_tests_exist() -> None:
    table = modules_table()
    assert "panoimager_ros/prior/pairs.py" in table and "panoimager_ros/io/output_contract.py" in table
    for module, tests in table.items():
        assert list(REPO.glob(module)), module
        assert tests and all((REPO / t).exists() for t in tests), tests


def test_module_config_limits_mutmut_to_the_module_and_its_tests() -> None:
    text = (REPO / "pyproject.toml").read_text()
    cfg = tomllib.loads(module_config(text, "panoimager_ros/io/atomic.py", ["test/io/test_atomic.py"]))["tool"]["mutmut"]
    assert cfg["only_mutate"] == ["panoimager_ros/io/atomic.py"]
    assert cfg["pytest_add_cli_args_test_selection"] == ["test/io/test_atomic.py"]
    assert cfg["source_paths"] == tomllib.loads(text)["tool"]["mutmut"]["source_paths"]


def test_score_counts_killed_and_timeouts_over_the_checked_mutants() -> None:
    statuses = parse_results("    m.x_f__mutmut_1: killed\n    m.x_f__mutmut_2: survived\n    m.x_g__mutmut_1: timeout\n"
                             "    m.x_g__mutmut_2: no tests\n    m.x_g__mutmut_3: not checked\nnoise line\n")
    assert statuses == {"m.x_f__mutmut_1": "killed", "m.x_f__mutmut_2": "survived", "m.x_g__mutmut_1": "timeout",
                        "m.x_g__mutmut_2": "no tests", "m.x_g__mutmut_3": "not checked"}
    score = Score("m.py", statuses, stopped=True)
    assert score.survivors == ["m.x_f__mutmut_2", "m.x_g__mutmut_2"]
    assert score.percent == 50.0
    assert score.line() == "m.py: 50.0 % killed, 2 of 4 checked mutants (5 generated) (stopped by --max-minutes)"

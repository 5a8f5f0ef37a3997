"""scripts/demo's command line: its arguments become the stack's parameters; bad ones are refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from gn_tools.demo import overrides, parse_args


def test_the_retraining_budget_reaches_the_model_node(tmp_path: Path) -> None:
    plain = overrides(parse_args([]), tmp_path)
    assert "model.epochs_per_update:=15" in plain and "model.gradient_steps_per_update:=0" in plain
    budget = overrides(parse_args(["--gradient-steps", "800", "--recent-fraction", "0.5"]), tmp_path)
    assert {"model.gradient_steps_per_update:=800", "model.recent_fraction:=0.5"} <= set(budget)
    assert f"model.data_dir:={tmp_path / 'model'}" in budget


@pytest.mark.parametrize(
    "arguments",
    [["--recent-fraction", "0.5"], ["--gradient-steps", "-1"], ["--gradient-steps", "5", "--recent-fraction", "1"]],
)
def test_a_bad_budget_is_refused(arguments: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parse_args(arguments)
    assert "--recent-fraction" in capsys.readouterr().err

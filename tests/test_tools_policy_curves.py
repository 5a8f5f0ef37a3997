"""scripts/policy_curves: train_policy runs grouped by algorithm and robot, mean and t interval per evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gn_tools.policy_curves import curve, load_runs, main


def _run(directory: Path, seed: int, returns: list[float], algorithm: str = "trpo", **extra: object) -> Path:
    directory.mkdir()
    evaluations = [{"samples": 1024 * i, "mean_return": value} for i, value in enumerate(returns)]
    result = {"algorithm": algorithm, "robot": "half_cheetah", "seed": seed, "evaluations": evaluations, **extra}
    (directory / "result.json").write_text(json.dumps(result))
    return directory


def test_curves_across_seeds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = [
        _run(tmp_path / "a", 0, [0.0, 10.0, 30.0]),
        _run(tmp_path / "b", 1, [0.0, 20.0, 30.0]),
        _run(tmp_path / "c", 2, [0.0, 30.0]),  # stopped early: the curve ends with the shortest run
        _run(tmp_path / "d", 0, [5.0, 6.0], algorithm="nervenet"),
    ]
    groups = load_runs(runs)
    assert sorted(groups) == ["nervenet half_cheetah", "trpo half_cheetah"]
    rows = curve(groups["trpo half_cheetah"])
    assert [r["samples"] for r in rows] == [0, 1024] and rows[1]["mean"] == 20.0 and rows[1]["n"] == 3
    assert rows[1]["ci95"] == pytest.approx(4.303 * 10.0 / math.sqrt(3))
    assert main([str(p) for p in runs] + ["--plot", str(tmp_path / "curves.png")]) == 0
    printed = capsys.readouterr().out
    assert "| 1024 | 6 (1) | 20 ± 25 (3) |" in printed and (tmp_path / "curves.png").stat().st_size > 0


def test_runs_that_do_not_compare_are_refused(tmp_path: Path) -> None:
    assert main([str(tmp_path)]) == 2  # no result.json
    tuned = _run(tmp_path / "tuned", 0, [1.0], init="checkpoint.pt")
    with pytest.raises(ValueError, match="fine-tuning"):
        load_runs([tuned])

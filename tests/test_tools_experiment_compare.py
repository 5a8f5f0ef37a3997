"""``gn_tools.experiments.compare``: paired, seed-by-seed comparison of two models across experiment outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gn_tools.experiments.compare import Side, compare, main, table_markdown
from gn_tools.experiments.schema import ExperimentError


def _write_experiment(out: Path, kind: str, label: str, per_seed: dict[int, list[float]], **settings: object) -> Path:
    """A multi-seed output of ``kind`` with one model: seed s's cell values ``per_seed[s]``."""
    out.mkdir(parents=True)
    for seed, values in per_seed.items():
        if kind == "learning_curve":
            results = {
                "curves": {
                    label: {"rows": [{"samples": 1000 * (i + 1), "mean_return": v} for i, v in enumerate(values)]}
                }
            }
        elif kind == "zero_shot":
            results = {"transfer": {f"task{i}": {label: {"mean_return": v}} for i, v in enumerate(values)}}
        else:
            results = {
                "curves": {"task": {label: {"fine_tuned": {"rows": [{"samples": 500, "mean_return": values[0]}]}}}}
            }
        (out / f"seed_{seed}").mkdir()
        (out / f"seed_{seed}" / "results.json").write_text(json.dumps({"results": results}))
    summary = {
        "settings": {"kind": kind, "models": [label], "seeds": list(per_seed), "episode_steps": 1000, **settings},
        "per_seed": {str(seed): f"seed_{seed}" for seed in per_seed},
        "provenance": {"commit": "abc"},
    }
    (out / "results.json").write_text(json.dumps(summary))
    return out


def test_paired_difference_interval_and_wins(tmp_path: Path) -> None:
    a = _write_experiment(tmp_path / "a", "learning_curve", "gn-x", {0: [10.0, 30.0], 1: [20.0, 10.0], 2: [30.0, 50.0]})
    b = _write_experiment(tmp_path / "b", "learning_curve", "mlp-y", {0: [5.0, 30.0], 1: [15.0, 20.0], 2: [10.0, 40.0]})
    result = compare(Side.parse(f"{a}:gn-x"), Side.parse(f"{b}/results.json:mlp-y"))
    first, second = result["rows"]
    assert first["cell"] == "return at 1000 samples"
    differences = [5.0, 5.0, 20.0]
    assert first["a_minus_b"]["differences"] == differences
    mean = sum(differences) / 3
    sd = math.sqrt(sum((d - mean) ** 2 for d in differences) / 2)
    assert first["a_minus_b"]["mean"] == pytest.approx(mean)
    assert first["a_minus_b"]["ci95"] == pytest.approx(4.303 * sd / math.sqrt(3), rel=1e-3)
    assert first["a_minus_b"]["a_higher"] == 3
    assert second["a_minus_b"]["differences"] == [0.0, -10.0, 10.0]
    assert second["a_minus_b"]["a_higher"] == 1  # a tie is not a win
    assert first["a"]["mean"] == pytest.approx(20.0) and first["b"]["n"] == 3
    table = table_markdown(result)
    assert "| return at 1000 samples | 20.0 ± " in table and "| 3 of 3 |" in table and "| 1 of 3 |" in table


def test_pairs_only_the_seeds_both_sides_ran(tmp_path: Path) -> None:
    a = _write_experiment(tmp_path / "a", "zero_shot", "gn-x", {0: [1.0], 1: [2.0], 2: [4.0]})
    b = _write_experiment(tmp_path / "b", "zero_shot", "mlp-y", {1: [1.0], 2: [1.0]})
    (row,) = compare(Side.parse(f"{a}:gn-x"), Side.parse(f"{b}:mlp-y"))["rows"]
    assert row["cell"] == "task0, frozen"
    assert row["a_minus_b"]["seeds"] == [1, 2] and row["a_minus_b"]["differences"] == [1.0, 3.0]
    assert row["a"]["n"] == 3 and row["b"]["n"] == 2  # each side's own interval uses all its seeds


def test_refuses_other_experiments_settings_and_labels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _write_experiment(tmp_path / "a", "fine_tuning", "gn-x", {0: [1.0], 1: [2.0]})
    b = _write_experiment(tmp_path / "b", "fine_tuning", "mlp-y", {0: [1.0], 1: [2.0]}, episode_steps=500)
    c = _write_experiment(tmp_path / "c", "zero_shot", "mlp-y", {0: [1.0]})
    with pytest.raises(ExperimentError, match="episode_steps: 1000 vs 500"):
        compare(Side.parse(f"{a}:gn-x"), Side.parse(f"{b}:mlp-y"))
    allowed = compare(Side.parse(f"{a}:gn-x"), Side.parse(f"{b}:mlp-y"), allow_different_settings=True)
    assert allowed["rows"][0]["cell"] == "task, fine-tuned at 500 samples"
    with pytest.raises(ExperimentError, match="different experiments"):
        compare(Side.parse(f"{a}:gn-x"), Side.parse(f"{c}:mlp-y"))
    with pytest.raises(ExperimentError, match="no model or bound 'gn-z'"):
        compare(Side.parse(f"{a}:gn-z"), Side.parse(f"{a}:gn-x"))
    with pytest.raises(ExperimentError, match="DIR:LABEL"):
        Side.parse("no-label")
    assert main([f"{tmp_path / 'missing'}:gn-x", f"{a}:gn-x"]) == 2
    assert "no such results file" in capsys.readouterr().err


def test_main_writes_table_and_json(tmp_path: Path) -> None:
    a = _write_experiment(tmp_path / "a", "zero_shot", "gn-x", {0: [3.0], 1: [5.0]})
    out, data = tmp_path / "t.md", tmp_path / "t.json"
    assert main([f"{a}:gn-x", f"{a}:gn-x", "--out", str(out), "--json", str(data)]) == 0
    assert "+0.0" in out.read_text()
    assert json.loads(data.read_text())["rows"][0]["a_minus_b"]["a_higher"] == 0


def test_a_model_pairs_with_a_bound_task_by_task(tmp_path: Path) -> None:
    """zero_shot bounds (oracle, random) are cells of the same names as the models' frozen returns."""
    out = _write_experiment(tmp_path / "a", "zero_shot", "gn-x", {0: [3.0], 1: [5.0]})
    summary = json.loads((out / "results.json").read_text())
    summary["settings"]["bounds"] = {"methods": ["oracle"], "steps": 0}
    (out / "results.json").write_text(json.dumps(summary))
    for seed, oracle in ((0, 10.0), (1, 9.0)):
        path = out / f"seed_{seed}" / "results.json"
        data = json.loads(path.read_text())
        data["results"]["bounds"] = {"task0": {"oracle": {"mean_return": oracle}}}
        path.write_text(json.dumps(data))
    (row,) = compare(Side.parse(f"{out}:gn-x"), Side.parse(f"{out}:oracle"))["rows"]
    assert row["cell"] == "task0, frozen" and row["a_minus_b"]["differences"] == [-7.0, -4.0]


def test_live_fault_figures_are_cells(tmp_path: Path) -> None:
    out = _write_experiment(tmp_path / "a", "fine_tuning", "gn-x", {0: [1.0], 1: [2.0]})
    for seed, (steps, recovered) in ((0, (800, True)), (1, (None, False))):
        path = out / f"seed_{seed}" / "results.json"
        data = json.loads(path.read_text())
        fault = {"pre_fault_return": 100.0 + seed, "lowest_return_after": 5.0, "steps_to_recover": steps}
        data["results"]["curves"]["task"]["gn-x"]["fine_tuned"]["recovery"] = {**fault, "recovered": recovered}
        path.write_text(json.dumps(data))
    rows = {r["cell"]: r for r in compare(Side.parse(f"{out}:gn-x"), Side.parse(f"{out}:gn-x"))["rows"]}
    assert rows["task, fine-tuned, live fault: pre-fault return"]["a"]["mean"] == pytest.approx(100.5)
    assert rows["task, fine-tuned, live fault: steps to recover"]["a"]["n"] == 1  # seed 1 did not recover


def test_plot_draws_each_sides_curve_and_refuses_what_has_none(tmp_path: Path) -> None:
    a = _write_experiment(tmp_path / "a", "learning_curve", "gn-x", {0: [1.0, 2.0], 1: [3.0, 4.0]})
    summary = json.loads((a / "results.json").read_text())
    rows = [{"samples": 1000, "mean": 2.0, "ci95": 1.0, "n": 2, "values": [1.0, 3.0], "by_seed": {"0": 1.0, "1": 3.0}}]
    summary["aggregate"] = {"curves": {"gn-x": {"rows": rows}}}
    (a / "results.json").write_text(json.dumps(summary))
    plot = tmp_path / "plots" / "versus.png"
    assert main([f"{a}:gn-x", f"{a}:gn-x", "--plot", str(plot)]) == 0
    assert plot.stat().st_size > 0
    z = _write_experiment(tmp_path / "z", "zero_shot", "gn-x", {0: [1.0]})
    assert main([f"{z}:gn-x", f"{z}:gn-x", "--plot", str(tmp_path / "none.png")]) == 2
    assert not (tmp_path / "none.png").exists()

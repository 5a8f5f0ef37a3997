"""scripts/bench_training on a tiny budget: the replayed updates, the resumable report, the table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gn_tools.bench.training import Schedule, format_table, main


def test_schedules_parse_and_refuse_bad_text() -> None:
    assert Schedule.parse("epochs:30") == Schedule(epochs=30)
    assert Schedule.parse("steps:4000:0.25") == Schedule(gradient_steps=4000, recent_fraction=0.25)
    assert Schedule.parse("steps:10").name == "steps:10" and Schedule.parse("steps:10:0.5").name == "steps:10:0.5"
    for bad in ("epochs:0", "steps:10:1.0", "steps", "minutes:3", "steps:x"):
        with pytest.raises(ValueError, match="bad schedule"):
            Schedule.parse(bad)


def test_tiny_replay_writes_every_update_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    arguments = [
        "--presets", "mlp_tuned", "--schedules", "epochs:1,steps:7:0.5", "--seeds", "3", "--transitions", "600",
        "--train-every", "300", "--test-transitions", "300", "--horizon", "5", "--out", str(out),
    ]  # fmt: skip
    assert main(arguments) == 0
    report = json.loads(out.read_text())
    assert sorted(report["runs"]) == ["mlp_tuned|epochs:1|3", "mlp_tuned|steps:7:0.5|3"]
    budget = report["runs"]["mlp_tuned|steps:7:0.5|3"]
    assert [u["buffer"] for u in budget["updates"]] == [300, 600]
    assert [u["gradient_steps"] for u in budget["updates"]] == [7, 7] and budget["gradient_steps"] == 14
    epochs = report["runs"]["mlp_tuned|epochs:1|3"]["updates"]
    assert epochs[1]["gradient_steps"] > epochs[0]["gradient_steps"]  # one pass over a larger buffer
    assert budget["commit"] and budget["seed"] == 3 and budget["final_one_step"] == budget["updates"][-1]["one_step"]
    assert "| mlp_tuned | steps:7:0.5 | 1 |" in capsys.readouterr().out
    # Rerun: nothing to do; another buffer size is refused instead of mixing runs.
    before = out.read_text()
    assert main(arguments) == 0 and out.read_text() == before
    assert "0 run(s) to do" in capsys.readouterr().out
    assert main([*arguments[:-2], "--transitions", "900", "--out", str(out)]) == 2
    assert "| mlp_tuned | epochs:1 |" in format_table(report)

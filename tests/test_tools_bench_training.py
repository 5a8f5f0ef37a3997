"""scripts/bench_training on a tiny budget: the replayed updates, the resumable report, the table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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


def test_schedules_take_a_validation_block() -> None:
    assert Schedule.parse("epochs:20@100") == Schedule(epochs=20, validation_block=100)
    assert Schedule.parse("steps:50:0.5@25").name == "steps:50:0.5@25"
    assert Schedule.parse("epochs:3@all").name == "epochs:3@all"  # nothing held out
    for bad in ("epochs:20@0", "epochs:20@", "epochs:20@x"):
        with pytest.raises(ValueError, match="bad schedule"):
            Schedule.parse(bad)


def test_replay_of_a_recorded_run_fine_tunes_a_checkpoint(tmp_path: Path) -> None:
    """--stream / --init: a recorded buffer (200-step episodes, as a live run's but shorter) replayed from a
    checkpoint; a split by blocks trains on more of it than one by whole episodes, the test set is the rest."""
    from gn_model.buffer import TransitionBuffer
    from gn_model.presets import build_model
    from gn_model.serialisation import save_checkpoint
    from gn_model.training import TrainConfig, Trainer
    from gn_robot.topology import robot_topology
    from gn_tools.collect import collect_transitions

    recorded = collect_transitions("half_cheetah", 800, seed=5, episode_steps=200)
    with TransitionBuffer(tmp_path / "model", recorded.states.shape[1], recorded.actions.shape[1]) as buffer:
        for row in range(len(recorded)):
            buffer.append(
                int(recorded.episodes[row]),
                int(recorded.steps[row]),
                recorded.states[row],
                recorded.actions[row],
                recorded.next_states[row],
            )
    model = build_model("mlp", "mlp_tuned", robot_topology("half_cheetah"), "cpu", seed=0)
    Trainer(model, TrainConfig(epochs=1, batch_size=64)).fit(recorded.subset(slice(0, 200)))
    checkpoint = tmp_path / "healthy.pt"
    save_checkpoint(checkpoint, model)

    out = tmp_path / "replay.json"
    arguments = [
        "--stream", str(tmp_path / "model"), "--init", str(checkpoint),
        "--schedules", "epochs:1,epochs:1@50,epochs:1@all", "--seeds", "0",
        "--transitions", "600", "--train-every", "600", "--horizon", "5", "--out", str(out),
    ]  # fmt: skip
    assert main(arguments) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["stream"] == str((tmp_path / "model").resolve())
    whole, blocks = (report["runs"][f"{checkpoint}|{name}|0"] for name in ("epochs:1", "epochs:1@50"))
    assert whole["preset"] == blocks["preset"] == "mlp_tuned"
    assert [u["buffer"] for u in whole["updates"]] == [600]
    assert whole["updates"][0]["train_transitions"] <= 400  # at least one of the three episodes held out
    assert blocks["updates"][0]["train_transitions"] > whole["updates"][0]["train_transitions"]
    assert report["runs"][f"{checkpoint}|epochs:1@all|0"]["updates"][0]["train_transitions"] == 600
    assert all(np.isfinite(r["final_horizon_step"]) for r in (whole, blocks))
    # bad input: a stream with nothing left to test on, --init without --stream
    assert main([*arguments[:-6], "--transitions", "800", "--train-every", "400", "--out", str(tmp_path / "b")]) == 2
    with pytest.raises(SystemExit):
        main(["--init", str(checkpoint)])


def test_throughput_runs_the_cases_in_rounds_and_pairs_the_gn_with_the_mlp(monkeypatch: pytest.MonkeyPatch) -> None:
    import gn_tools.bench.training as training

    monkeypatch.setattr(training, "THROUGHPUT_CASES", (("gn_decoders", 32), ("mlp", 32), ("mlp_tuned", 32)))
    rows = training.throughput(transitions=600, rounds=2)
    assert [(row["preset"], row["batch"]) for row in rows] == [("gn_decoders", 32), ("mlp", 32), ("mlp_tuned", 32)]
    for row in rows:
        assert len(row["per_round"]) == 2 and all(value > 0 for value in row["per_round"])
        assert abs(row["transitions_per_second"] - float(np.median(row["per_round"]))) <= 1  # each rounded
    gn, mlp = rows[0], rows[1]
    ratios = np.array(gn["per_round"]) / np.array(mlp["per_round"])
    assert gn["vs_mlp_same_batch"] == pytest.approx(float(np.median(ratios)), abs=2e-3)
    assert "vs_mlp_same_batch" not in mlp and "vs_mlp_same_batch" not in rows[2]
    with pytest.raises(ValueError, match="rounds"):
        training.throughput(rounds=0)

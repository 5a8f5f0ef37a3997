"""The planning benchmark at toy size: sections run, a checkpoint joins the quality runs, the plot is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from gn_model.presets import build_model
from gn_model.serialisation import save_checkpoint
from gn_robot.topology import robot_topology
from gn_tools.bench.planning import BenchConfig, format_report, plot_quality, run


def test_quality_runs_include_a_checkpoint_and_plot(tmp_path: Path) -> None:
    model = build_model("mlp", None, robot_topology("half_cheetah"), seed=0)
    checkpoint = tmp_path / "run_a" / "model" / "checkpoint.pt"
    checkpoint.parent.mkdir(parents=True)
    save_checkpoint(checkpoint, model)
    config = BenchConfig(
        planners=("random_shooting", "cem"),
        models=("mlp",),
        candidates=8,
        horizon=3,
        iterations=2,
        repeats=1,
        sweep_candidates=(),
        sweep_horizons=(),
        profile=False,
        quality_steps=3,
        quality_budgets=(8,),
        quality_horizons=(2, 3),
        quality_oracle=False,
        checkpoints=(str(checkpoint),),
        threads=1,
        output="",
    )
    results = run(config)
    rows = results["quality"]["rows"]
    assert {(r["model"], r["planner"], r["horizon"]) for r in rows} == {
        ("mlp@run_a", planner, horizon) for planner in ("random_shooting", "cem") for horizon in (2, 3)
    }
    assert all(r["plan_ms_median"] > 0 for r in rows)
    assert "mlp@run_a" in format_report(results)
    plot = tmp_path / "quality.png"
    plot_quality(results, str(plot))
    assert plot.stat().st_size > 1000


def test_a_missing_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    config = BenchConfig(
        models=("mlp",), candidates=4, horizon=2, repeats=1, sweep_candidates=(), sweep_horizons=(), profile=False,
        quality_steps=2, quality_budgets=(4,), quality_oracle=False, checkpoints=(str(tmp_path / "nope.pt"),),
        output="",
    )
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        run(config)


def test_command_line_tuples_get_their_types() -> None:
    from gn_tools.bench.planning import parse_args

    config = parse_args(["--quality-horizons", "5,10", "--quality-budgets", "100", "--checkpoints", "a.pt,b.pt"])
    assert config.quality_horizons == (5, 10) and config.quality_budgets == (100,)
    assert config.checkpoints == ("a.pt", "b.pt")


def test_any_preset_can_be_timed_and_a_bad_one_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    from gn_tools.bench.planning import parse_args

    config = BenchConfig(
        planners=("random_shooting",), models=("preset:gn_mp3", "mlp"), candidates=4, horizon=2, repeats=1,
        sweep_candidates=(), sweep_horizons=(), profile=False, quality_steps=0, threads=1, output="",
    )
    results = run(config)
    assert "preset:gn_mp3" in format_report(results)
    assert parse_args(["--models", "preset:gn_link,mlp"]).models == ("preset:gn_link", "mlp")
    with pytest.raises(SystemExit):
        parse_args(["--models", "preset:no_such_preset"])
    assert "no_such_preset" in capsys.readouterr().err


def test_a_model_with_the_fused_kernel_off_is_timed_beside_itself(capsys: pytest.CaptureFixture[str]) -> None:
    """``NAME@torch``: the same learned model on the torch path (A/B of gn_model.fused in one run)."""
    from gn_model import fused
    from gn_robot.robots import base_mjcf
    from gn_robot.topology import topology_from_mjcf
    from gn_tools.bench.planning import parse_args
    from gn_tools.bench.planning.context import learned_model

    config = BenchConfig(
        planners=("random_shooting",), models=("gn_fast", "gn_fast@torch"), candidates=4, horizon=2, repeats=1,
        sweep_candidates=(), sweep_horizons=(), profile=False, quality_steps=0, threads=1, output="",
    )
    report = format_report(run(config))
    assert "gn_fast@torch" in report and "| gn_fast |" in report
    model = learned_model("preset:gn_decoders@torch", topology_from_mjcf(base_mjcf("half_cheetah")))
    assert model.core in fused.DISABLED
    assert parse_args(["--models", "gn,gn@torch,preset:gn_link@torch"]).models == (
        "gn", "gn@torch", "preset:gn_link@torch"
    )
    for bad in ("oracle@torch", "nothing@torch"):
        with pytest.raises(SystemExit):
            parse_args(["--models", bad])
    assert "nothing@torch" in capsys.readouterr().err


def test_cells_are_timed_in_rounds_and_paired_with_the_mlp() -> None:
    """Round r times one call of each cell in turn; each model's ratio to the MLP pairs the calls of a round."""
    from gn_tools.bench.planning.timing import paired_ratio, timed_interleaved

    calls: list[str] = []
    timings = timed_interleaved(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, {"a": 3, "b": 2}
    )
    assert calls == ["a", "b", "a", "b", "a", "b", "a"]  # warm-ups, then rounds (b stops after two)
    assert timings["a"]["repeats"] == 3 and len(timings["a"]["seconds"]) == 3 and len(timings["b"]["seconds"]) == 2
    assert paired_ratio([2.0, 9.0, 3.0], [1.0, 3.0, 1.0]) == 3.0  # median of 2, 3, 3
    assert paired_ratio([1.0, 8.0], [2.0, 4.0]) == 1.25

    config = BenchConfig(
        planners=("random_shooting",), models=("gn_fast", "mlp"), candidates=4, horizon=2, repeats=2,
        sweep_candidates=(), sweep_horizons=(), profile=False, quality_steps=0, threads=1, output="",
    )
    results = run(config)
    rows = {row["model"]: row for row in results["headline"]["rows"]}
    assert rows["mlp"]["paired_ratio_to_mlp"] == 1.0 and rows["gn_fast"]["paired_ratio_to_mlp"] > 0
    assert "seconds" not in rows["gn_fast"]
    assert "| vs mlp |" in format_report(results)

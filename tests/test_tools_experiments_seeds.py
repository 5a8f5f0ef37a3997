"""Experiments over several seeds: the statistics, the aggregation, and a two-run smoke experiment through a
local Ray instance (each seed's runs in their own ROS domain), resumed afterwards without running anything."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from ros_helpers import REPO

from gn_tools.experiments.cli import main
from gn_tools.experiments.config import build_experiment
from gn_tools.experiments.schema import ExperimentError
from gn_tools.experiments.seeds import aggregate, mean_interval, run_seeds, t_quantile


def test_mean_interval_is_the_student_t_interval_of_the_mean() -> None:
    stats = mean_interval([1.0, 2.0, 3.0])
    assert stats["mean"] == 2.0 and stats["n"] == 3
    assert stats["ci95"] == pytest.approx(4.303 / math.sqrt(3))  # sd 1, t(2) = 4.303
    assert mean_interval([5.0, None, float("nan")]) == {"mean": 5.0, "ci95": None, "n": 1, "values": [5.0]}
    assert mean_interval([]) == {"mean": None, "ci95": None, "n": 0, "values": []}
    assert t_quantile(1) == 12.706 and t_quantile(30) == pytest.approx(2.042, abs=0.005)
    assert t_quantile(200) == pytest.approx(1.972, abs=0.005)
    with pytest.raises(ValueError):
        t_quantile(0)


def test_aggregate_takes_each_seeds_checkpoint_means() -> None:
    config = build_experiment("learning_curve", smoke=True, settings=["seeds=[3, 4]"])
    labels = [m.label for m in config.models]

    def rows(values: list[float | None]) -> dict:
        return {"rows": [{"samples": 100 * (i + 1), "mean_return": v, "episodes": 1} for i, v in enumerate(values)]}

    per_seed = {
        3: {"curves": {labels[0]: rows([1.0, 10.0]), labels[1]: rows([None, 4.0])}},
        4: {"curves": {labels[0]: rows([3.0, 20.0]), labels[1]: rows([2.0, 6.0])}},
    }
    curves = aggregate(config, per_seed)["curves"]
    first = curves[labels[0]]["rows"]
    assert [r["mean"] for r in first] == [2.0, 15.0] and [r["n"] for r in first] == [2, 2]
    assert first[1]["ci95"] == pytest.approx(12.706 * math.sqrt(50) / math.sqrt(2))
    assert first[0]["by_seed"] == {3: 1.0, 4: 3.0}
    second = curves[labels[1]]["rows"]
    assert (second[0]["mean"], second[0]["n"], second[0]["ci95"]) == (2.0, 1, None)  # a seed without episodes


def test_bad_seeds_are_refused() -> None:
    with pytest.raises(ExperimentError, match="seeds must differ"):
        build_experiment("learning_curve", smoke=True, settings=["seeds=[1, 1]"])
    with pytest.raises(ExperimentError, match="seeds"):
        build_experiment("learning_curve", smoke=True, settings=["seeds=[-1]"])
    assert main(["learning_curve", "--smoke", "--seeds", "0,x", "--dry-run"]) == 2
    assert main(["learning_curve", "--smoke", "--engine", "ray", "--dry-run"]) == 2  # ray dispatches seeds


@pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_model/lib/gn_model/model_node").exists(), reason="the nodes are not built"
)
def test_two_seeds_through_a_local_ray_instance(tmp_path: Path) -> None:
    import ray

    config = build_experiment(
        "learning_curve",
        smoke=True,
        changes={"models": ["gn:gn_fast"], "seeds": [0, 1]},
        settings=["train.steps=300", "checkpoints=3"],
    )
    out = tmp_path / "seeds"
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False)
    try:
        results = run_seeds(config, out, console=io.StringIO(), engine="ray", cpus_per_run=1)
    finally:
        ray.shutdown()
    assert results["status"] == "done" and results["seeds"] == [0, 1] and results["engine"] == "ray"
    domains = set()
    for seed in (0, 1):
        own = json.loads((out / f"seed_{seed}" / "results.json").read_text())
        assert own["status"] == "done" and own["settings"]["seed"] == seed and own["settings"]["seeds"] == []
        (record,) = own["runs"]
        assert record["seed"] == seed and record["total_steps"] == 300 and record["provenance"]["commit"]
        log = (Path(record["run_dir"]) / "gn_sim.log").read_text().splitlines()[0]
        domains.add(log.split("ROS_DOMAIN_ID=")[1].split(":")[0])
    assert len(domains) == 2  # each seed's nodes in their own ROS domain
    rows = results["aggregate"]["curves"]["gn-gn_fast"]["rows"]
    assert [r["samples"] for r in rows] == [100, 200, 300] and all(r["n"] == 2 for r in rows)
    assert (out / "learning_curve.png").stat().st_size > 0 and "± " in (out / "table.md").read_text()

    # Rerun locally: both seeds are done, so nothing runs; the report is the same.
    again = run_seeds(config, out, console=io.StringIO(), engine="local")
    assert again["aggregate"] == results["aggregate"]


def test_every_kind_plots_for_one_seed_and_across_seeds(tmp_path: Path) -> None:
    from gn_tools.experiments.report import write_plots
    from gn_tools.experiments.seeds import write_plots as write_seed_plots

    for kind in ("zero_shot", "fine_tuning"):
        config = build_experiment(kind, smoke=True, settings=["seeds=[0, 1]"])
        labels = [m.label for m in config.models]
        if kind == "zero_shot":
            one = {
                "transfer": {
                    t.name: {lb: {"mean_return": 5.0, "std_return": 1.0} for lb in labels} for t in config.tasks
                }
            }
            stats = {"mean": 5.0, "ci95": 2.0, "n": 2, "values": [4.0, 6.0]}
            across = {"transfer": {t.name: {lb: stats for lb in labels} for t in config.tasks}}
        else:
            curve = {"rows": [{"samples": 10, "mean_return": 1.0, "episodes": 1}], "points": [(10, 1.0)]}
            one = {
                "curves": {t.name: {lb: {"fine_tuned": curve, "scratch": curve} for lb in labels} for t in config.tasks}
            }
            row = {"samples": 10, "mean": 1.0, "ci95": 0.5, "n": 2, "values": [0.5, 1.5], "by_seed": {0: 0.5, 1: 1.5}}
            across = {"curves": {t.name: {lb: {"fine_tuned": {"rows": [row]}} for lb in labels} for t in config.tasks}}
        (tmp_path / kind).mkdir()
        assert write_plots(config, one, tmp_path / kind) == [f"{kind}.png"]
        (tmp_path / f"{kind}_seeds").mkdir()
        assert write_seed_plots(config, across, tmp_path / f"{kind}_seeds") == [f"{kind}.png"]
        assert (tmp_path / kind / f"{kind}.png").stat().st_size > 0
        assert (tmp_path / f"{kind}_seeds" / f"{kind}.png").stat().st_size > 0

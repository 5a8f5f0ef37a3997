"""The paper's experiments as runner configurations (gn_tools.experiments).

Fast tests: the shipped definitions parse and plan the runs the paper's figures need; scaling,
``--set`` and every kind of bad input give a clear error; the statistics. One smoke test runs the
smallest real experiment end to end (learning_curve at smoke scale: two whole-stack runs of the
real nodes) and checks ``results.json`` against the runs' own analysis summaries.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from ros_helpers import REPO

from gn_model.config import TrainConfig
from gn_tools.experiments.cli import main
from gn_tools.experiments.config import build_experiment, load_tasks, parse_experiment
from gn_tools.experiments.plan import (
    FROZEN_TRAIN_EVERY,
    PresetTraining,
    describe_run,
    plan_runs,
    reused_checkpoints,
)
from gn_tools.experiments.records import mpc_weights_timing, policy_start_step
from gn_tools.experiments.report import binned_returns, policy_episodes, return_statistics
from gn_tools.experiments.schema import KINDS, ExperimentError, ModelChoice

EXPERIMENTS = REPO / "config" / "experiments"
PRESETS = {  # as gn_model.presets would give them; keeps the planning tests free of torch
    label: PresetTraining(
        label.split("-")[-1],
        TrainConfig(epochs=5, learning_rate=1e-3, batch_size=128),
        TrainConfig(epochs=3, learning_rate=5e-4, batch_size=64),
    )
    for label in ("gn-paper", "mlp-mlp_paper")
}


def write(tmp_path: Path, data: dict, name: str = "experiment.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def minimal(kind: str = "learning_curve", **changes: object) -> dict:
    data = {
        "experiment": kind,
        "models": ["gn:paper", "mlp:mlp_paper"],
        "episode_steps": 100,
        "train": {"steps": 1000, "random_steps": 100, "train_every": 200},
    }
    if kind == "zero_shot":
        data.update(tasks=["crippled_half_cheetah", "crippled_ant"], evaluate={"steps": 300})
    if kind == "fine_tuning":
        data.update(tasks=["crippled_half_cheetah"], adapt={"steps": 1000, "train_every": 500}, checkpoints=2)
    if kind == "learning_curve":
        data["checkpoints"] = 5
    data.update(changes)
    return data


# --- definitions ---------------------------------------------------------------------------
def test_shipped_definitions_plan_the_papers_runs() -> None:
    """Paper-size values as documented, and the runs each figure needs."""
    curve = build_experiment("learning_curve")
    assert (curve.train.steps, curve.profile, [m.label for m in curve.models]) == (
        100000,
        "paper",
        ["gn-paper", "mlp-mlp_paper"],
    )
    assert curve.checkpoint_steps() == list(range(10000, 100001, 10000))
    assert [r.name for r in plan_runs(curve, presets=PRESETS)] == [
        "learn_half_cheetah_gn-paper",
        "learn_half_cheetah_mlp-mlp_paper",
    ]

    zero_shot = build_experiment("zero_shot")
    runs = plan_runs(zero_shot, presets=PRESETS)
    assert [r.name for r in runs if r.role == "train"] == [
        "train_half_cheetah_gn-paper",
        "train_half_cheetah_mlp-mlp_paper",
        "train_ant_gn-paper",
        "train_ant_mlp-mlp_paper",
    ]
    evaluations = [r for r in runs if r.role == "evaluate"]
    assert len(evaluations) == 2 * 5
    for run in evaluations:  # frozen: the healthy checkpoint, never retrained, no random actions
        assert run.init_from_robot == run.robot and run.steps == 5000
        assert run.params["gn_model"]["train_every"] == FROZEN_TRAIN_EVERY
        assert run.params["gn_mpc"]["random_steps"] == 0
    crippled = next(r for r in evaluations if r.task == "crippled_half_cheetah")
    request = {"joint": "bthigh", "strength": 0.0}
    assert crippled.faults == (
        {"at_step": 0, "service": "cripple_joint", "request": request, "note": "back thigh off"},
    )
    blocks = next(r for r in evaluations if r.task == "half_cheetah_blocks")
    assert (blocks.params["gn_sim"]["terrain"], blocks.faults) == ("blocks", ())

    fine = build_experiment("fine_tuning")
    runs = plan_runs(fine, presets=PRESETS)
    tuned = next(r for r in runs if r.role == "fine_tune" and r.model.label == "mlp-mlp_paper")
    scratch = next(r for r in runs if r.role == "scratch" and r.model.label == "mlp-mlp_paper")
    assert tuned.params["gn_model"]["train_every"] == scratch.params["gn_model"]["train_every"] == 20000
    assert tuned.init_from_robot == "half_cheetah" and scratch.init_from_robot is None
    # from scratch: random until the first retraining, which the simulator waits for (not a race with training)
    assert tuned.params["gn_mpc"]["random_steps"] == 0
    assert (scratch.params["gn_mpc"]["random_steps"], scratch.params["gn_mpc"]["wait_for_weights"]) == (20000, True)
    # fine-tuning uses the preset's finetune values, from scratch its training values
    assert (tuned.params["gn_model"]["epochs_per_update"], tuned.params["gn_model"]["learning_rate"]) == (3, 5e-4)
    assert scratch.params["gn_model"]["epochs_per_update"] == 5
    assert fine.checkpoint_steps() == [20000, 40000, 60000, 80000, 100000]


def test_bounds_plan_one_run_per_cell_without_a_model(tmp_path: Path) -> None:
    """oracle / random: one run per robot (learning_curve) or task, no gn_model, the task's terrain and faults."""
    curve = build_experiment(str(write(tmp_path, minimal(bounds={"methods": "oracle,random"}))))
    bounds = [r for r in plan_runs(curve, presets=PRESETS) if r.is_bound]
    assert [(r.name, r.steps, r.task) for r in bounds] == [
        ("bound_half_cheetah_oracle", 100, None),  # one episode by default
        ("bound_half_cheetah_random", 100, None),
    ]
    oracle, random = bounds
    assert set(oracle.params) == set(random.params) == {"gn_sim", "gn_mpc"}
    assert (oracle.params["gn_mpc"]["model"], oracle.params["gn_mpc"]["random_steps"]) == ("oracle", 0)
    assert oracle.params["gn_mpc"]["candidates"] == curve.planner.candidates
    assert (random.params["gn_mpc"]["model"], random.params["gn_mpc"]["random_steps"]) == ("learned", 100)
    assert oracle.params["gn_sim"] == {"robot": "half_cheetah", "seed": 0, "episode_steps": 100, "mode": "lockstep"}

    zero_shot = build_experiment(str(write(tmp_path, minimal("zero_shot", bounds={"methods": ["oracle"]}))))
    bounds = [r for r in plan_runs(zero_shot, presets=PRESETS) if r.is_bound]
    assert [(r.name, r.robot, r.steps) for r in bounds] == [
        ("bound_crippled_half_cheetah_oracle", "half_cheetah", 300),  # evaluate.steps by default
        ("bound_crippled_ant_oracle", "ant", 300),
    ]
    assert bounds[0].faults[0]["request"] == {"joint": "bthigh", "strength": 0.0}
    fine = build_experiment(
        str(
            write(
                tmp_path,
                minimal("fine_tuning", tasks=["half_cheetah_blocks"], bounds={"methods": ["random"], "steps": 200}),
            )
        )
    )
    (blocks,) = [r for r in plan_runs(fine, presets=PRESETS) if r.is_bound]
    assert (blocks.name, blocks.steps, blocks.params["gn_sim"]["terrain"]) == (
        "bound_half_cheetah_blocks_random",
        200,
        "blocks",
    )
    assert blocks.params["gn_mpc"]["random_steps"] == 200


def test_bounds_alone_need_no_model(tmp_path: Path) -> None:
    """An experiment of bounds only (the oracle is costly: run it once per task, beside any models' outputs)."""
    config = build_experiment(str(write(tmp_path, minimal("zero_shot", models=[], bounds={"methods": ["oracle"]}))))
    assert [r.name for r in plan_runs(config, presets={})] == [
        "bound_crippled_half_cheetah_oracle",
        "bound_crippled_ant_oracle",
    ]
    from gn_tools.experiments.report import table_markdown, write_plots
    from gn_tools.experiments.seeds import aggregate
    from gn_tools.experiments.seeds import table_markdown as seeds_table

    one = {"transfer": {t.name: {} for t in config.tasks}}
    one["bounds"] = {t.name: {"oracle": {"mean_return": 7.0, "std_return": None, "episodes": 1}} for t in config.tasks}
    assert "| crippled_ant | 7.0 (1) |" in table_markdown(config, one, ["# bounds only"])
    assert write_plots(config, one, tmp_path) == ["zero_shot.png"]
    across = aggregate(config, {0: one, 1: one})
    assert "| crippled_ant | 7.0 ± 0.0 (2) |" in seeds_table(config, across, ["# bounds only"])


def test_settings_without_bounds_are_recorded_as_before() -> None:
    """Outputs written before bounds existed must still resume: no bounds, no key in the settings."""
    from gn_tools.experiments.report import config_record

    assert "bounds" not in config_record(build_experiment("learning_curve", smoke=True))
    with_bounds = config_record(build_experiment("learning_curve", smoke=True, settings=["bounds.methods=random"]))
    assert with_bounds["bounds"] == {"methods": ["random"], "steps": 0}


def test_a_fixed_step_budget_with_recent_data_reaches_the_model_node(tmp_path: Path) -> None:
    """adapt.gradient_steps_per_update / recent_fraction go to gn_model; unset, neither plans nor settings change."""
    from gn_tools.experiments.report import config_record

    plain = build_experiment(str(write(tmp_path, minimal("fine_tuning"))))
    assert not {"gradient_steps_per_update", "recent_fraction"} & set(config_record(plain)["adapt"])
    for run in plan_runs(plain, presets=PRESETS):
        assert "gradient_steps_per_update" not in run.params["gn_model"]

    assert "validation_fraction" not in config_record(plain)["adapt"]
    budget = ["adapt.gradient_steps_per_update=300", "adapt.recent_fraction=0.5", "adapt.validation_fraction=0.0"]
    fixed = build_experiment(str(write(tmp_path, minimal("fine_tuning"))), settings=budget)
    assert config_record(fixed)["adapt"]["recent_fraction"] == 0.5
    assert config_record(fixed)["adapt"]["validation_fraction"] == 0.0
    for run in plan_runs(fixed, presets=PRESETS):
        if run.role in ("fine_tune", "scratch"):
            assert (run.params["gn_model"]["gradient_steps_per_update"], run.params["gn_model"]["recent_fraction"]) == (
                300,
                0.5,
            )
            assert "(300 gradient steps, 50% of each batch from the new transitions)" in describe_run(run)
            assert run.params["gn_model"]["validation_fraction"] == 0.0
        else:  # the healthy training keeps its own (train.*) schedule
            assert not {"gradient_steps_per_update", "validation_fraction"} & set(run.params["gn_model"])

    with pytest.raises(ExperimentError, match="needs adapt.gradient_steps_per_update > 0"):
        build_experiment(str(write(tmp_path, minimal("fine_tuning"))), settings=["adapt.recent_fraction=0.5"])
    with pytest.raises(ExperimentError, match="recent_fraction must be < 1"):
        build_experiment(
            str(write(tmp_path, minimal("fine_tuning"))), settings=[*budget[:1], "adapt.recent_fraction=1.0"]
        )


def test_bound_results_tables_and_plots(tmp_path: Path) -> None:
    from gn_tools.experiments.report import table_markdown, write_plots
    from gn_tools.experiments.seeds import aggregate
    from gn_tools.experiments.seeds import table_markdown as seeds_table
    from gn_tools.experiments.seeds import write_plots as seeds_plots

    config = build_experiment("zero_shot", smoke=True, settings=["bounds.methods=oracle,random", "seeds=[0, 1]"])
    labels = [m.label for m in config.models]

    def seed_results(offset: float) -> dict:
        stats = {"mean_return": 5.0 + offset, "std_return": 1.0, "episodes": 2, "excluded_episodes": 0}
        bound = {
            "oracle": {"mean_return": 50.0 + offset, "std_return": None, "episodes": 1},
            "random": {"mean_return": -3.0 + offset, "std_return": None, "episodes": 1},
        }
        return {
            "transfer": {t.name: {lb: dict(stats) for lb in labels} for t in config.tasks},
            "bounds": {t.name: bound for t in config.tasks},
        }

    one = seed_results(0.0)
    table = table_markdown(config, one, ["# test"])
    assert "| cell | oracle | random |" in table and "| crippled_half_cheetah | 50.0 (1) | -3.0 (1) |" in table
    assert write_plots(config, one, tmp_path) == ["zero_shot.png"]
    across = aggregate(config, {0: seed_results(0.0), 1: seed_results(2.0)})
    oracle = across["bounds"]["crippled_half_cheetah"]["oracle"]
    assert (oracle["mean"], oracle["n"], oracle["by_seed"]) == (51.0, 2, {0: 50.0, 1: 52.0})
    assert "| crippled_half_cheetah | 51.0 ± " in seeds_table(config, across, ["# test"])
    (tmp_path / "seeds").mkdir()
    assert seeds_plots(config, across, tmp_path / "seeds") == ["zero_shot.png"]
    for kind in ("learning_curve", "fine_tuning"):  # horizontal bound lines on the curves
        other = build_experiment(kind, smoke=True, settings=["bounds.methods=oracle"])
        cell = other.bound_cells()[0][0]
        row = {"samples": 10, "mean": 1.0, "ci95": 0.5, "n": 2, "values": [0.5, 1.5], "by_seed": {0: 0.5, 1: 1.5}}
        rows = {"rows": [row]}
        models = {m.label: rows for m in other.models}
        curves = (
            models
            if kind == "learning_curve"
            else {t.name: {lb: {"fine_tuned": rows} for lb in models} for t in other.tasks}
        )
        data = {
            "curves": curves,
            "bounds": {cell: {"oracle": {"mean": 3.0, "ci95": 1.0, "n": 2, "values": [2.0, 4.0]}}},
        }
        (tmp_path / kind).mkdir()
        assert seeds_plots(other, data, tmp_path / kind) == [f"{kind}.png"]
        assert "| " + cell + " | 3.0 ± 1.0 (2) |" in seeds_table(other, data, ["# test"])


@pytest.mark.parametrize("kind", KINDS)
def test_smoke_profiles_are_small_and_valid(kind: str) -> None:
    config = build_experiment(kind, smoke=True)
    assert config.profile == "smoke" and config.curve_steps <= 2500 and config.episode_steps <= 100


def test_scaling_and_settings() -> None:
    scaled = build_experiment("zero_shot", scale=0.2)
    budget = (scaled.train.steps, scaled.train.random_steps, scaled.train.train_every, scaled.evaluate_steps)
    assert budget == (20000, 2000, 2000, 1000)
    assert scaled.episode_steps == 1000 and scaled.profile == "scaled"
    by_steps = build_experiment("fine_tuning", steps=20000)  # the reference is adapt.steps
    assert (by_steps.adapt.steps, by_steps.adapt.train_every, by_steps.train.steps) == (20000, 4000, 20000)
    assert by_steps.scale == pytest.approx(0.2)
    custom = build_experiment(
        "learning_curve",
        scale=0.05,
        settings=["episode_steps=250", "train.train_every=500", "planner.planner=cem"],
        changes={"models": "gn,mlp:mlp_tuned"},
    )
    assert (custom.train.steps, custom.train.train_every, custom.episode_steps) == (5000, 500, 250)
    assert custom.planner.planner == "cem" and [m.label for m in custom.models] == ["gn", "mlp-mlp_tuned"]
    with pytest.raises(ExperimentError, match=r"train.steps \(1000\) must be >= episode_steps \(1000\)|no episode"):
        build_experiment("learning_curve", steps=999)
    with pytest.raises(ExperimentError, match="not both"):
        build_experiment("learning_curve", scale=0.5, steps=100)
    with pytest.raises(ExperimentError, match="--smoke has its own budgets"):
        build_experiment("learning_curve", smoke=True, scale=0.5)
    with pytest.raises(ExperimentError, match="unknown key 'trian'"):
        build_experiment("learning_curve", settings=["trian.steps=5"])
    with pytest.raises(ExperimentError, match="not of the form KEY=VALUE"):
        build_experiment("learning_curve", settings=["train.steps"])
    with pytest.raises(ExperimentError, match="valid names: fine_tuning, learning_curve, zero_shot"):
        build_experiment("learning_curves")


@pytest.mark.parametrize(
    ("kind", "changes", "message"),
    [
        ("learning_curve", {"colour": 1}, "unknown key"),
        ("learning_curve", {"tasks": ["crippled_ant"]}, "not used by a learning_curve"),
        ("learning_curve", {"models": ["cnn"]}, "unknown architecture 'cnn'"),
        ("learning_curve", {"models": ["gn", "gn"]}, "lists a model twice"),
        ("learning_curve", {"models": []}, "at least one model"),
        ("zero_shot", {"models": [], "bounds": {"methods": []}}, r"at least one model .*\(or bounds.methods a bound\)"),
        ("learning_curve", {"robot": "dog"}, "robot must be one of half_cheetah, ant"),
        ("learning_curve", {"train": {"steps": 1000, "random_steps": 1000, "train_every": 10}}, "below train.steps"),
        ("learning_curve", {"train": {"steps": 1000, "train_every": 2000}}, "never be"),
        ("learning_curve", {"train": {"steps": 1000}}, "train.train_every is missing"),
        ("learning_curve", {"train": {"steps": "many", "train_every": 1}}, "must be an integer"),
        ("learning_curve", {"train": {"steps": 1000, "train_every": 10, "epochs": 3}}, "unknown key"),
        ("learning_curve", {"checkpoints": 0}, "checkpoints must be in"),
        ("learning_curve", {"planner": {"horizon": 0}}, "planner.horizon must be >= 1"),
        ("zero_shot", {"tasks": ["crippled_dog"]}, "unknown task 'crippled_dog'; valid tasks: healthy_half_cheetah"),
        ("zero_shot", {"evaluate": {"steps": 50}}, "no evaluation episode would complete"),
        ("zero_shot", {"evaluate": None}, "evaluate.steps is missing"),
        ("fine_tuning", {"adapt": {"steps": 1000, "train_every": 5000}}, "adapt.train_every"),
        ("fine_tuning", {"scratch": "yes"}, "scratch must be true or false"),
        ("fine_tuning", {"adapt": {"steps": 1000, "train_every": 500, "random_steps": 5}}, "unknown key"),
        ("learning_curve", {"bounds": {"methods": ["perfect"]}}, r"bounds.methods\[0\] must be one of oracle, random"),
        ("learning_curve", {"bounds": {"methods": ["oracle", "oracle"]}}, "lists a method twice"),
        ("zero_shot", {"bounds": {"methods": ["random"], "steps": 50}}, "no bound episode would complete"),
        (
            "fine_tuning",
            {
                "tasks": ["live_crippled_half_cheetah"],
                "adapt": {"steps": 4000, "train_every": 1000},
                "bounds": {"methods": ["oracle"]},
            },
            r"fault at step 2000 comes at or after the bound runs' length \(bounds.steps 0\) \(100\).*"
            r"--set bounds.steps=4000",
        ),
        (
            "zero_shot",
            {
                "tasks": ["live_crippled_half_cheetah"],
                "evaluate": {"steps": 3000},
                "bounds": {"methods": ["random"], "steps": 1000},
            },
            r"comes at or after bounds.steps \(1000\).*--set bounds.steps=3000",
        ),
        ("zero_shot", {"bounds": {"method": ["random"]}}, "unknown key method in bounds; valid keys: methods, steps"),
    ],
)
def test_bad_definitions_are_refused_clearly(kind: str, changes: dict, message: str, tmp_path: Path) -> None:
    path = write(tmp_path, minimal(kind, **changes))
    with pytest.raises(ExperimentError, match=message) as error:
        build_experiment(str(path))
    assert str(path) in str(error.value)  # the message names the file


@pytest.mark.parametrize(
    ("kind", "changes", "message"),
    [
        (
            "learning_curve",
            {"experiment": "learning"},
            "experiment must be one of learning_curve, zero_shot, fine_tuning, got 'learning'",
        ),
        ("learning_curve", {"robot": "dog"}, "robot must be one of half_cheetah, ant, got 'dog'"),
        (
            "learning_curve",
            {"train": {"steps": "many", "train_every": 1}},
            "train.steps must be an integer, got 'many'",
        ),
        ("learning_curve", {"train": {"steps": True, "train_every": 1}}, "train.steps must be an integer, got True"),
        (
            "learning_curve",
            {"train": {"steps": 1000, "train_every": 100, "learning_rate": -1}},
            "train.learning_rate must be >= 0.0, got -1",
        ),
        (
            "learning_curve",
            {"planner": {"colour": 1}},
            "unknown key colour in planner; valid keys: planner, candidates, horizon, iterations",
        ),
        (
            "learning_curve",
            {"planner": 5},
            "planner must be a mapping with keys planner, candidates, horizon, iterations, got 5",
        ),
        (
            "learning_curve",
            {"models": ["gn", "cnn:paper"]},
            "models[1]: unknown architecture 'cnn' in 'cnn:paper'; valid: gn, mlp",
        ),
        ("learning_curve", {"models": "gn"}, None),  # one comma-separated string, as --models gives it
        ("learning_curve", {"planner": None}, None),  # an empty section: the defaults
        (
            "learning_curve",
            {"seed": -1, "episode_steps": 0},
            "seed must be >= 0, got -1; episode_steps must be >= 1, got 0",
        ),
        ("zero_shot", {"tasks": ["crippled_ant", "crippled_ant"]}, "tasks: lists a task twice"),
        ("fine_tuning", {"scratch": "yes"}, "scratch must be true or false, got 'yes'"),
        ("fine_tuning", {"evaluate": {"steps": 100}}, "key evaluate is not used by a fine_tuning experiment"),
    ],
)
def test_schema_errors_name_the_key_the_value_and_the_choices(
    kind: str, changes: dict, message: str | None, tmp_path: Path
) -> None:
    path = write(tmp_path, minimal(kind, **changes))
    if message is None:
        build_experiment(str(path))
        return
    with pytest.raises(ExperimentError) as error:
        build_experiment(str(path))
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value)


def test_settings_are_validated_like_the_file(tmp_path: Path) -> None:
    """--set and the command line's options go through the same schema (the message names the file)."""
    with pytest.raises(ExperimentError, match=r"learning_curve.yaml: planner.horizon must be an integer, got 'many'"):
        build_experiment("learning_curve", settings=["planner.horizon=many"])
    with pytest.raises(ExperimentError, match=r"zero_shot.yaml: tasks\[0\]: unknown task 'crippled_dog'"):
        build_experiment("zero_shot", changes={"tasks": "crippled_dog"})
    bad_task = write(tmp_path, {"t": {"robot": "ant", "colour": 1}})
    with pytest.raises(ExperimentError, match="task 't': unknown key colour; valid keys: robot, description"):
        load_tasks(bad_task)


def test_tasks_file(tmp_path: Path) -> None:
    tasks = load_tasks()
    assert set(tasks) >= {"healthy_half_cheetah", "crippled_half_cheetah", "half_cheetah_blocks", "crippled_ant"}
    assert {f["request"]["joint"] for f in tasks["crippled_ant"].faults} == {"hip_1", "ankle_1"}
    bad_fault = write(tmp_path, {"t": {"robot": "ant", "faults": [{"at_step": 0, "service": "cripple_joint"}]}})
    with pytest.raises(ExperimentError, match="missing field 'joint'"):
        load_tasks(bad_fault)
    reserved = write(tmp_path, {"t": {"robot": "ant", "sim_params": {"robot": "half_cheetah"}}})
    with pytest.raises(ExperimentError, match="may not set robot"):
        load_tasks(reserved)
    with pytest.raises(ExperimentError, match="robot must be one of"):
        load_tasks(write(tmp_path, {"t": {"robot": "dog"}}))
    own_tasks = load_tasks(write(tmp_path, {"t": {"robot": "ant"}}))
    custom = parse_experiment(minimal("zero_shot", tasks=["t"]), "x.yaml", tasks=own_tasks)
    assert custom.robots == ("ant",)


def test_reuse_skips_the_healthy_runs(tmp_path: Path) -> None:
    checkpoint = tmp_path / "checkpoint.pt"
    checkpoint.write_bytes(b"weights")
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "results.json").write_text(json.dumps({"checkpoints": {"half_cheetah": {"gn-paper": str(checkpoint)}}}))
    available = reused_checkpoints([earlier])
    config = parse_experiment(minimal("zero_shot"), "x.yaml", tasks=load_tasks())
    names = [r.name for r in plan_runs(config, available, PRESETS) if r.role == "train"]
    assert names == ["train_half_cheetah_mlp-mlp_paper", "train_ant_gn-paper", "train_ant_mlp-mlp_paper"]
    checkpoint.unlink()
    with pytest.raises(ExperimentError, match="is missing"):
        reused_checkpoints([earlier])
    with pytest.raises(ExperimentError, match="cannot read"):
        reused_checkpoints([tmp_path / "nowhere"])


def test_presets_checked_against_gn_model() -> None:
    from gn_tools.experiments.plan import preset_training

    assert preset_training(ModelChoice("gn", "paper")).epochs == 5
    assert preset_training(ModelChoice("mlp")).preset == "mlp"  # the architecture's default
    with pytest.raises(ExperimentError, match="valid presets"):
        preset_training(ModelChoice("gn", "papr"))
    with pytest.raises(ExperimentError, match="is a 'mlp' model, not 'gn'"):
        preset_training(ModelChoice("gn", "mlp"))


def test_statistics() -> None:
    episodes = [
        {"end_step": 50, "return": -10.0, "complete": True},
        {"end_step": 100, "return": -20.0, "complete": True},
        {"end_step": 130, "return": 99.0, "complete": False},  # cut short: never counted
        {"end_step": 180, "return": 5.0, "complete": True},
        {"end_step": 400, "return": 7.0, "complete": True},  # after the last checkpoint
    ]
    assert binned_returns(episodes, [100, 200, 300]) == [
        {"samples": 100, "mean_return": -15.0, "episodes": 2},
        {"samples": 200, "mean_return": 5.0, "episodes": 1},
        {"samples": 300, "mean_return": None, "episodes": 0},
    ]
    stats = return_statistics(episodes)
    assert stats["episodes"] == 4 and stats["mean_return"] == pytest.approx(-4.5)
    assert stats["std_return"] == pytest.approx(12.8193, abs=1e-3)
    assert return_statistics([])["mean_return"] is None


def test_when_the_mpc_got_its_weights(tmp_path: Path) -> None:
    """Read from gn_mpc.log as mpc_node writes it: weights before the action gate, or after it."""
    early, late, never = tmp_path / "early.log", tmp_path / "late.log", tmp_path / "never.log"
    weights = "[INFO] [1797188504.950618966] [gn_mpc]: weights v13 (mlp, 2403 transitions)"
    gate = "[INFO] [1797188503.825332085] [gn_mpc]: 2 subscriber(s) of gn_sim/action matched after 0.00 s"
    start = "[INFO] [1797188501.544066646] [gn_mpc]: random_shooting on the learned model: K=32, H=4"
    early.write_text("\n".join(["# header", start, weights, gate]) + "\n")
    late.write_text("\n".join(["# header", start, gate, weights]) + "\n")
    never.write_text("\n".join([start, gate]) + "\n")
    timing = mpc_weights_timing(early)
    assert (timing.weights_before_first_action, timing.first_weights_ns) == (True, 1797188504950618966)
    assert policy_start_step(timing, None) == 0
    assert mpc_weights_timing(late).weights_before_first_action is False
    assert policy_start_step(mpc_weights_timing(late), None) is None  # no bag to count the steps in
    assert mpc_weights_timing(never) == mpc_weights_timing(never).__class__(False, None)
    assert mpc_weights_timing(tmp_path / "missing.log").weights_before_first_action is None
    episodes = [{"start_step": 0, "return": 1.0, "complete": True}, {"start_step": 50, "return": 2.0, "complete": True}]
    assert policy_episodes(episodes, 0) == episodes and policy_episodes(episodes, 10) == episodes[1:]


def test_cli_reports_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["zero_shot", "--tasks", "crippled_dog", "--dry-run"]) == 2
    assert "unknown task 'crippled_dog'" in capsys.readouterr().err
    assert main(["fine_tuning", "--smoke", "--models", "gn:papr", "--dry-run"]) == 2
    assert "valid presets" in capsys.readouterr().err
    assert main(["zero_shot", "--smoke", "--dry-run"]) == 0
    assert "evaluate_crippled_ant_mlp-mlp" in capsys.readouterr().err


def test_module_imports_without_rclpy() -> None:
    script = textwrap.dedent(
        """
        import importlib.abc, sys
        class BlockROS(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("rclpy", "gn_interfaces"):
                    raise ImportError(name + " is blocked")
        sys.meta_path.insert(0, BlockROS())
        import gn_tools.experiments
        assert "rclpy" not in sys.modules
        """
    )
    env_path = str(REPO / "tools")
    result = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {env_path!r})\n{script}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr


# --- the smoke run -------------------------------------------------------------------------
@pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_model/lib/gn_model/model_node").exists(), reason="the nodes are not built"
)
def test_learning_curve_smoke_end_to_end(tmp_path: Path) -> None:
    """Two real online runs (GN and MLP) and the two bounds; results.json is what the runs' analyses say."""
    from gn_tools.experiments import run_experiment

    settings = ["train.steps=600", "checkpoints=3", "bounds.methods=oracle,random"]
    config = build_experiment("learning_curve", smoke=True, settings=settings)
    out = tmp_path / "experiment"
    results = run_experiment(config, out)
    assert results["status"] == "done" and json.loads((out / "results.json").read_text()) == results
    assert [r["name"] for r in results["runs"]] == [
        "learn_half_cheetah_gn-gn_decoders",
        "learn_half_cheetah_mlp-mlp",
        "bound_half_cheetah_oracle",
        "bound_half_cheetah_random",
    ]
    bounds = results["results"]["bounds"]["half_cheetah"]
    for record in results["runs"][2:]:  # one 50-step episode, no model node, nothing trained
        run_dir = Path(record["run_dir"])
        assert record["complete_episodes"] == bounds[record["model"]]["episodes"] == 1
        assert record["weights"] == [] and record["checkpoint"] is None
        assert not (run_dir / "gn_model.log").exists() and (run_dir / "gn_mpc.log").exists()
    # the oracle plans on the true physics: it runs forward, random actions do not get far
    assert bounds["oracle"]["mean_return"] > bounds["random"]["mean_return"] + 5.0, bounds
    for record in results["runs"][:2]:
        run_dir = Path(record["run_dir"])
        assert run_dir.parent == out
        summary = json.loads((run_dir / "analysis" / "summary.json").read_text())
        assert record["total_steps"] == summary["total_steps"] >= 600
        assert record["complete_episodes"] == summary["complete_episodes"] >= 11
        assert record["mean_complete_return"] == summary["mean_complete_return"]
        assert [(e["end_step"], e["return"], e["complete"]) for e in record["episodes"]] == [
            (e["end_step"], e["return"], e["complete"]) for e in summary["episodes"]
        ]
        assert [w["version"] for w in record["weights"]] == [w["version"] for w in summary["model"]["weights"]]
        params = yaml.safe_load((run_dir / "params" / "gn_model.yaml").read_text())["/**"]["ros__parameters"]
        assert (params["train_every"], params["data_dir"]) == (100, str(run_dir / "model"))
        curve = results["results"]["curves"][record["model"]]
        assert curve["rows"] == binned_returns(summary["episodes"], [200, 400, 600])
        assert all(row["episodes"] == 4 for row in curve["rows"])  # 50-step episodes, 200-sample intervals
    for name in ("learning_curve.png", "table.md"):
        assert (out / name).stat().st_size > 0
    table = (out / "table.md").read_text()
    assert "| samples | gn-gn_decoders | mlp-mlp |" in table and "![learning_curve](learning_curve.png)" in table
    assert "| cell | oracle | random |" in table
    assert all(
        r["seed"] == 0 and r["provenance"]["commit"] and r["provenance"]["machine"]["cpus"] for r in results["runs"]
    )

    # Resuming. A finished experiment is not run again.
    assert run_experiment(config, out) == results
    # An interrupted one: the first three runs' records are kept and skipped; the last, whose directory is
    # there without a record, is set aside and run again from its start.
    interrupted = dict(results, status="interrupted", runs=results["runs"][:3])
    interrupted.pop("results")
    (out / "results.json").write_text(json.dumps(interrupted))
    last = Path(results["runs"][3]["run_dir"])
    resumed = run_experiment(config, out)
    assert resumed["status"] == "done" and resumed["runs"][:3] == results["runs"][:3]
    assert resumed["runs"][3]["name"] == last.name and (out / f"{last.name}.incomplete-1" / "bag").is_dir()
    assert (last / "bag").is_dir() and resumed["runs"][3]["total_steps"] >= 50
    assert len(resumed["sessions"]) == 2
    # Another experiment in the same directory is refused, and changes nothing.
    other = build_experiment("learning_curve", smoke=True, settings=[*settings[:1], "checkpoints=2", *settings[2:]])
    before = (out / "results.json").read_text()
    with pytest.raises(ExperimentError, match="holds another experiment .*checkpoints"):
        run_experiment(other, out)
    assert (out / "results.json").read_text() == before


def _record(name: str, role: str, model: str, task: str, episodes: list[tuple[int, float]], recovery: list) -> object:
    from gn_tools.experiments.records import RunRecord

    return RunRecord(
        name=name,
        role=role,
        robot="half_cheetah",
        model=model,
        task=task,
        run_dir="/nowhere",
        steps_target=3000,
        total_steps=3000,
        wall_s=1.0,
        episodes=[
            {
                "episode": i,
                "start_step": end - 1000,
                "end_step": end,
                "steps": 1000,
                "return": value,
                "end": "truncated",
                "complete": True,
            }
            for i, (end, value) in enumerate(episodes)
        ],
        complete_episodes=len(episodes),
        mean_complete_return=None,
        weights=[],
        init_weights=None,
        checkpoint=None,
        faults=[],
        mpc_weights_before_first_action=True,
        policy_start_step=0,
        parameters={},
        phase_wall_s={},
        recovery=recovery,
    )


def test_a_live_fault_reports_its_recovery_per_seed_and_across_seeds(tmp_path: Path) -> None:
    """fine_tuning on a task whose fault comes during the run (the demo's scenario): pre-fault return,
    lowest after, steps to 80 %, in results, tables and the seed aggregate; recovered or not."""
    from gn_tools.experiments.report import experiment_results, table_markdown
    from gn_tools.experiments.seeds import aggregate
    from gn_tools.experiments.seeds import table_markdown as seeds_table

    config = build_experiment(
        "fine_tuning",
        smoke=True,
        settings=["tasks=live_crippled_half_cheetah", "adapt.steps=4000", "scratch=false", "seeds=[0, 1]"],
    )
    assert config.tasks[0].faults[0]["at_step"] == 2000
    label = config.models[0].label
    baseline = {"global_step": 0, "kind": "onset", "pre_fault_return": None, "recovered": None}

    def results(recovered: bool, steps: int | None) -> dict:
        live = {
            "global_step": 2000,
            "kind": "onset",
            "changes": ["bthigh strength 1 -> 0"],
            "pre_fault_return": 400.0,
            "threshold": 320.0,
            "lowest_return_after": 50.0 if recovered else 10.0,
            "lowest_at_step": 3000,
            "recovered": recovered,
            "steps_to_recover": steps,
            "status": "recovered" if recovered else "not recovered",
        }
        records = [
            _record(
                f"fine_tune_live_crippled_half_cheetah_{m.label}",
                "fine_tune",
                m.label,
                "live_crippled_half_cheetah",
                [(1000, 380.0), (2000, 400.0), (3000, 60.0)],
                [baseline, live],
            )
            for m in config.models
        ]
        return experiment_results(config, records, {})

    one = results(True, 1500)
    entry = one["curves"]["live_crippled_half_cheetah"][label]["fine_tuned"]
    assert entry["recovery"]["steps_to_recover"] == 1500  # the first onset with figures, not the one at step 0
    assert (
        "fault at step 2000 (bthigh strength 1 -> 0): windowed return before 400.0, lowest after 50.0, "
        "back to 320.0 (80 %) after 1500 steps." in table_markdown(config, one, ["# live"])
    )
    across = aggregate(config, {0: one, 1: results(False, None)})
    fault = across["curves"]["live_crippled_half_cheetah"][label]["fine_tuned"]["recovery"]
    assert (fault["recovered"], fault["seeds"], fault["steps_to_recover"]["n"]) == (1, 2, 1)
    assert fault["lowest_return_after"]["mean"] == 30.0 and fault["fault_step"] == [2000]
    assert f"| {label} fine-tuned | 2000 | 400.0 ± 0.0 (2) | 30.0 ± " in seeds_table(config, across, ["# live"])
    assert "| 1500.0 (1) | 1 of 2 |" in seeds_table(config, across, ["# live"])
    from gn_tools.experiments.report import _pyplot, fault_lines
    from gn_tools.experiments.seeds import write_plots

    assert write_plots(config, across, tmp_path) == ["fine_tuning.png"]  # the fault drawn at its step
    figure, axes = _pyplot().subplots()
    fault_lines(axes, config.tasks[0])
    assert [line.get_xdata()[0] for line in axes.get_lines()] == [2000]

"""The model-free baselines (TRPO, NerveNet) as methods of ``scripts/experiment`` (gn_tools.experiments).

Fast tests: ``trpo`` / ``nervenet`` parse as models, plan a training run (train_policy, outside the
stack) and evaluation runs through the stack with gn_policy, never a model node; ``--reuse`` takes
``scripts/train_policy`` run directories, one per seed with ``{seed}``; a policy's curve is read from
its evaluations; a frozen live fault reports its recovery. One real test trains a tiny TRPO policy
and evaluates it zero-shot on the crippled half-cheetah through the real nodes.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from gn_tools.experiments.config import build_experiment, load_tasks, parse_experiment
from gn_tools.experiments.plan import POLICY_TRAINING, plan_runs, reused_checkpoints
from gn_tools.experiments.records import RunRecord
from gn_tools.experiments.report import config_record, evaluation_rows, experiment_results, table_markdown
from gn_tools.experiments.schema import ExperimentError, ModelChoice, validate_task
from gn_tools.experiments.seeds import aggregate, seed_reuse
from gn_tools.experiments.seeds import table_markdown as seeds_table


def policy_experiment(kind: str, models: list[str], **changes: object) -> dict:
    data: dict = {
        "experiment": kind,
        "models": models,
        "episode_steps": 100,
        "train": {"steps": 1000, "random_steps": 100, "train_every": 200},
        "policy": {"samples": 3000, "eval_every": 1000, "eval_episodes": 2, "n_steps": 512},
    }
    if kind == "zero_shot":
        data.update(tasks=["crippled_half_cheetah", "half_cheetah_blocks"], evaluate={"steps": 300})
    if kind == "learning_curve":
        data["checkpoints"] = 4
    data.update(changes)
    return data


def test_policies_parse_as_models() -> None:
    assert ModelChoice.parse("trpo") == ModelChoice("trpo") and ModelChoice("trpo").is_policy
    assert ModelChoice.parse("nervenet").label == "nervenet" and not ModelChoice.parse("gn:gn_best").is_policy
    with pytest.raises(ValueError, match="has no preset"):
        ModelChoice.parse("trpo:fast")
    with pytest.raises(ValueError, match="valid: gn, mlp, trpo, nervenet"):
        ModelChoice.parse("ppo")


def test_zero_shot_plans_a_training_run_and_stack_evaluations_for_a_policy() -> None:
    config = parse_experiment(policy_experiment("zero_shot", ["trpo", "nervenet"]), "x.yaml", tasks=load_tasks())
    runs = plan_runs(config)  # no gn_model preset is looked up for a policy
    assert [r.name for r in runs] == [
        "train_half_cheetah_trpo",
        "train_half_cheetah_nervenet",
        "evaluate_crippled_half_cheetah_trpo",
        "evaluate_crippled_half_cheetah_nervenet",
        "evaluate_half_cheetah_blocks_trpo",
        "evaluate_half_cheetah_blocks_nervenet",
    ]
    training = runs[0]
    assert training.is_policy_training and training.produces_checkpoint and training.seed == 0
    assert training.steps == 3000 and training.params == {
        POLICY_TRAINING: {
            "algorithm": "trpo",
            "robot": "half_cheetah",
            "samples": 3000,
            "seed": 0,
            "eval_every": 1000,
            "eval_episodes": 2,
            "episode_steps": 100,
            "n_steps": 512,
            "sim_params": {},
        }
    }
    blocks = runs[4]
    assert not blocks.is_policy_training and blocks.init_from_robot == "half_cheetah"
    assert set(blocks.params) == {"gn_sim", "gn_policy"}  # no model node, no MPC
    assert blocks.params["gn_policy"] == {"deterministic": True, "seed": 0}
    assert blocks.params["gn_sim"]["terrain"] == "blocks" and blocks.params["gn_sim"]["mode"] == "lockstep"
    assert runs[2].faults and runs[2].faults[0]["request"]["joint"] == "bthigh"
    # the settings record the policies' training only when there are policies (older outputs resume)
    assert config_record(config)["policy"]["samples"] == 3000
    assert "policy" not in config_record(build_experiment("zero_shot", smoke=True))


def test_learning_curve_trains_a_policy_for_the_curves_samples() -> None:
    config = parse_experiment(policy_experiment("learning_curve", ["trpo"]), "x.yaml")
    (learn,) = plan_runs(config)
    assert learn.name == "learn_half_cheetah_trpo" and learn.role == "learn"
    assert learn.params[POLICY_TRAINING]["samples"] == 1000  # train.steps, not policy.samples
    assert learn.params[POLICY_TRAINING]["eval_every"] == 250  # one evaluation per checkpoint


def test_fine_tuning_trains_the_policy_on_each_task_from_the_healthy_one_and_from_scratch() -> None:
    data = policy_experiment(
        "fine_tuning",
        ["trpo"],
        tasks=["crippled_half_cheetah", "half_cheetah_blocks"],
        adapt={"steps": 2000, "train_every": 500},
        checkpoints=4,
    )
    runs = plan_runs(parse_experiment(data, "x.yaml", tasks=load_tasks()))
    assert [(r.name, r.init_from_robot) for r in runs] == [
        ("train_half_cheetah_trpo", None),
        ("fine_tune_crippled_half_cheetah_trpo", "half_cheetah"),
        ("scratch_crippled_half_cheetah_trpo", None),
        ("fine_tune_half_cheetah_blocks_trpo", "half_cheetah"),
        ("scratch_half_cheetah_blocks_trpo", None),
    ]
    assert all(r.is_policy_training and set(r.params) == {POLICY_TRAINING} for r in runs)
    assert runs[0].params[POLICY_TRAINING]["samples"] == 3000  # the healthy policy: policy.samples
    tuned = runs[3].params[POLICY_TRAINING]
    assert (tuned["samples"], tuned["eval_every"]) == (2000, 500)  # adapt.steps, one evaluation per checkpoint
    assert tuned["sim_params"] == {"terrain": "blocks", "terrain_seed": 3} and runs[1].faults
    assert [r.produces_checkpoint for r in runs] == [True, False, False, False, False]


def test_a_fault_the_run_would_never_reach_is_refused_before_any_run() -> None:
    data = policy_experiment("zero_shot", ["trpo"], tasks=["live_crippled_half_cheetah"], evaluate={"steps": 1000})
    with pytest.raises(ExperimentError, match=r"live_crippled_half_cheetah: its fault at step 2000 .*evaluate.steps"):
        parse_experiment(data, "x.yaml", tasks=load_tasks())
    assert parse_experiment({**data, "evaluate": {"steps": 4000}}, "x.yaml", tasks=load_tasks()).evaluate_steps == 4000


def _policy_run(directory: Path, seed: int, **changes: object) -> Path:
    directory.mkdir(parents=True)
    result = {"algorithm": "trpo", "robot": "half_cheetah", "seed": seed, "init": None, "faults": [], **changes}
    (directory / "result.json").write_text(json.dumps(result))
    (directory / "checkpoint.pt").write_bytes(b"policy")
    return directory


def test_reuse_takes_train_policy_runs_one_per_seed(tmp_path: Path) -> None:
    for seed in (0, 1):
        _policy_run(tmp_path / f"trpo_s{seed}", seed)
    pattern = tmp_path / "trpo_s{seed}"
    assert seed_reuse([pattern], 1) == [tmp_path / "trpo_s1"]
    found = reused_checkpoints(seed_reuse([pattern], 1))
    assert found == {"half_cheetah": {"trpo": str(tmp_path / "trpo_s1" / "checkpoint.pt")}}
    config = parse_experiment(policy_experiment("zero_shot", ["trpo"]), "x.yaml", tasks=load_tasks())
    assert [r.role for r in plan_runs(config, found)] == ["evaluate", "evaluate"]  # no training run
    _policy_run(tmp_path / "tuned", 0, init="healthy/checkpoint.pt")
    with pytest.raises(ExperimentError, match="fine-tuned policy"):
        reused_checkpoints([tmp_path / "tuned"])
    (tmp_path / "trpo_s0" / "checkpoint.pt").unlink()
    with pytest.raises(ExperimentError, match="checkpoint .* is missing"):
        reused_checkpoints([tmp_path / "trpo_s0"])


def test_reuse_finds_the_checkpoints_of_a_moved_output(tmp_path: Path) -> None:
    moved = tmp_path / "docs" / "learning_curve_5k"
    (moved / "learn_half_cheetah_gn" / "model").mkdir(parents=True)
    (moved / "learn_half_cheetah_gn" / "model" / "checkpoint.pt").write_bytes(b"weights")
    recorded = "/elsewhere/runs/lc5k/learn_half_cheetah_gn/model/checkpoint.pt"  # where it was written
    (moved / "results.json").write_text(json.dumps({"checkpoints": {"half_cheetah": {"gn": recorded}}}))
    found = reused_checkpoints([moved])
    assert found == {"half_cheetah": {"gn": str(moved / "learn_half_cheetah_gn" / "model" / "checkpoint.pt")}}


def test_a_finished_seed_stands_whichever_healthy_models_it_reused(tmp_path: Path) -> None:
    """Seed 0 reused a trained policy, seeds 1 and 2 train theirs: asking for seeds 0-2 keeps seed 0's runs."""
    from gn_tools.experiments.run import _previous_results

    config = parse_experiment(policy_experiment("zero_shot", ["trpo"]), "x.yaml", tasks=load_tasks())
    reused_plan = plan_runs(config, {"half_cheetah": {"trpo": "s0/checkpoint.pt"}})
    trained_plan = plan_runs(config)
    settings = json.loads(json.dumps(config_record(config)))
    done = {"settings": settings, "planned_runs": [r.name for r in reused_plan], "status": "done"}
    (tmp_path / "results.json").write_text(json.dumps(done))
    assert _previous_results(tmp_path, config, trained_plan) == done
    (tmp_path / "results.json").write_text(json.dumps({**done, "status": "interrupted"}))
    with pytest.raises(ExperimentError, match="its planned runs differ"):
        _previous_results(tmp_path, config, trained_plan)
    other = parse_experiment(policy_experiment("zero_shot", ["trpo"], seed=4), "x.yaml", tasks=load_tasks())
    (tmp_path / "results.json").write_text(json.dumps(done))
    with pytest.raises(ExperimentError, match="settings differ: seed"):
        _previous_results(tmp_path, other, plan_runs(other))


def test_a_policys_curve_is_its_first_evaluation_at_or_after_each_checkpoint() -> None:
    evaluations = [
        {"samples": 0, "mean_return": -300.0, "returns": [-300.0, -300.0]},
        {"samples": 1024, "mean_return": -100.0, "returns": [-90.0, -110.0]},
        {"samples": 2048, "mean_return": 50.0, "returns": [40.0, 60.0]},
    ]
    rows = evaluation_rows(evaluations, [1000, 2000, 3000])
    assert [(r["mean_return"], r["evaluated_at"], r["episodes"]) for r in rows] == [
        (-100.0, 1024, 2),
        (50.0, 2048, 2),
        (None, None, 0),
    ]


def _stack_record(name: str, role: str, model: str, task: str, returns: list[float], recovery: list) -> RunRecord:
    return RunRecord(
        name=name,
        role=role,
        robot="half_cheetah",
        model=model,
        task=task,
        run_dir="/nowhere",
        steps_target=300,
        total_steps=300,
        wall_s=1.0,
        episodes=[
            {
                "episode": i,
                "start_step": 100 * i,
                "end_step": 100 * (i + 1),
                "steps": 100,
                "return": value,
                "end": "truncated",
                "complete": True,
            }
            for i, value in enumerate(returns)
        ],
        complete_episodes=len(returns),
        mean_complete_return=sum(returns) / len(returns),
        weights=[],
        init_weights="trpo/checkpoint.pt",
        checkpoint=None,
        faults=[],
        mpc_weights_before_first_action=None,
        policy_start_step=0,
        parameters={},
        phase_wall_s={},
        recovery=recovery,
    )


def test_zero_shot_results_of_a_policy_and_a_frozen_live_fault() -> None:
    live = {"at_step": 200, "service": "cripple_joint", "request": {"joint": "bthigh", "strength": 0.0}}
    known = {"live": validate_task("live", {"robot": "half_cheetah", "faults": [live]}, "tasks.yaml")}
    config = parse_experiment(policy_experiment("zero_shot", ["trpo"], tasks=["live"]), "x.yaml", tasks=known)
    training = dataclasses.replace(
        _stack_record("train_half_cheetah_trpo", "train", "trpo", "", [1.0], []),
        task=None,
        episodes=[],
        complete_episodes=0,
        mean_complete_return=None,
        evaluations=[
            {"samples": 0, "mean_return": -280.0, "returns": [-280.0, -280.0]},
            {"samples": 3072, "mean_return": 400.0, "returns": [390.0, 410.0]},
        ],
    )
    fault = {
        "global_step": 200,
        "kind": "onset",
        "changes": ["bthigh 1.00 -> 0.00"],
        "pre_fault_return": 120.0,
        "threshold": 96.0,
        "lowest_return_after": -20.0,
        "lowest_at_step": 300,
        "recovered": False,
        "steps_to_recover": None,
        "status": "not recovered by the end of the run",
    }
    evaluation = _stack_record("evaluate_live_trpo", "evaluate", "trpo", "live", [120.0, 110.0, -20.0], [fault])
    results = experiment_results(config, [training, evaluation], {})
    assert results["healthy_training"]["half_cheetah"]["trpo"]["mean_return"] == 400.0
    assert results["healthy_training"]["half_cheetah"]["trpo"]["samples"] == 3072
    cell = results["transfer"]["live"]["trpo"]
    assert cell["mean_return"] == pytest.approx(70.0) and cell["recovery"]["lowest_return_after"] == -20.0
    table = table_markdown(config, results, ["# zero_shot"])
    assert "| live | half_cheetah | 70.0" in table
    assert "live trpo: fault at step 200 (bthigh 1.00 -> 0.00): windowed return before 120.0, lowest after -20.0" in (
        table
    )
    across = aggregate(config, {0: results, 1: results})
    assert across["transfer"]["live"]["trpo"]["mean"] == pytest.approx(70.0)
    assert across["transfer"]["live"]["trpo"]["recovery"]["pre_fault_return"]["mean"] == pytest.approx(120.0)
    table = seeds_table(config, across, ["# zero_shot"])
    assert "| trpo frozen | 200 | 120.0 ± 0.0 (2) | -20.0 ± 0.0 (2) | - | 0 of 2 |" in table, table


def test_fine_tuning_a_tiny_trpo_policy_on_blocks_and_a_crippled_robot(tmp_path: Path) -> None:
    """Real: train_policy trains the healthy policy, fine-tunes it on each task (its fault, its terrain) and
    trains one from scratch there; the curves are the runs' evaluations, the fine-tuning starts from the
    healthy checkpoint."""
    from gn_tools.experiments import run_experiment

    settings = ["models=trpo", "tasks=crippled_half_cheetah,half_cheetah_blocks", "adapt.steps=400", "checkpoints=2"]
    config = build_experiment("fine_tuning", smoke=True, settings=settings)
    out = tmp_path / "experiment"
    results = run_experiment(config, out)
    assert results["status"] == "done" and len(results["runs"]) == 5
    healthy = results["checkpoints"]["half_cheetah"]["trpo"]
    assert healthy == str(out / "train_half_cheetah_trpo" / "checkpoint.pt")
    for record in results["runs"][1:]:
        trained = json.loads((Path(record["run_dir"]) / "result.json").read_text())
        assert trained["init"] == (healthy if record["role"] == "fine_tune" else None)
        blocks = record["task"] == "half_cheetah_blocks"
        assert trained["sim_params"] == ({"terrain": "blocks", "terrain_seed": 3} if blocks else {})
        assert trained["faults"] == ([] if blocks else ["cripple_joint bthigh strength 0, now"])
        curve = results["results"]["curves"][record["task"]]["trpo"]
        entry = curve["fine_tuned" if record["role"] == "fine_tune" else "scratch"]
        assert [row["evaluated_at"] for row in entry["rows"]] == [
            next(e["samples"] for e in trained["evaluations"] if e["samples"] >= c) for c in (200, 400)
        ]
    table = (out / "table.md").read_text()
    assert "| samples | trpo fine-tuned | trpo scratch |" in table


def test_zero_shot_of_a_tiny_trpo_policy_through_the_stack(tmp_path: Path) -> None:
    """Real: train_policy trains TRPO for 512 samples, gn_policy drives the real simulator node with it
    on the crippled half-cheetah; results.json is what the training and the run's analysis say."""
    from gn_tools.experiments import run_experiment

    config = build_experiment(
        "zero_shot", smoke=True, settings=["models=trpo", "tasks=crippled_half_cheetah", "evaluate.steps=100"]
    )
    out = tmp_path / "experiment"
    results = run_experiment(config, out)
    assert results["status"] == "done"
    assert [r["name"] for r in results["runs"]] == ["train_half_cheetah_trpo", "evaluate_crippled_half_cheetah_trpo"]
    training, evaluation = results["runs"]
    trained = json.loads((out / "train_half_cheetah_trpo" / "result.json").read_text())
    assert trained["algorithm"] == "trpo" and trained["samples"] >= 512 and trained["seed"] == 0
    assert training["checkpoint"] == str(out / "train_half_cheetah_trpo" / "checkpoint.pt")
    assert [e["mean_return"] for e in training["evaluations"]] == [e["mean_return"] for e in trained["evaluations"]]
    healthy = results["results"]["healthy_training"]["half_cheetah"]["trpo"]
    assert healthy["mean_return"] == pytest.approx(trained["evaluations"][-1]["mean_return"], abs=1e-3)

    run_dir = Path(evaluation["run_dir"])
    assert (run_dir / "gn_policy.log").exists()
    assert not (run_dir / "gn_model.log").exists() and not (run_dir / "gn_mpc.log").exists()
    params = yaml.safe_load((run_dir / "params" / "gn_policy.yaml").read_text())["/**"]["ros__parameters"]
    assert params["checkpoint"] == training["checkpoint"] and params["deterministic"] is True
    summary = json.loads((run_dir / "analysis" / "summary.json").read_text())
    assert evaluation["policy_start_step"] == 0 and evaluation["init_weights"] == training["checkpoint"]
    assert [e["return"] for e in evaluation["episodes"]] == [e["return"] for e in summary["episodes"]]
    assert evaluation["complete_episodes"] == 2  # 100 steps of 50-step episodes
    assert evaluation["faults"][0]["success"] and evaluation["faults"][0]["answered_at_step"] == 0
    cell = results["results"]["transfer"]["crippled_half_cheetah"]["trpo"]
    assert cell["episodes"] == 2 and cell["mean_return"] == pytest.approx(summary["mean_complete_return"])
    assert "| crippled_half_cheetah | half_cheetah |" in (out / "table.md").read_text()


def test_a_frozen_models_prediction_error_on_its_own_zero_shot_run(tmp_path: Path) -> None:
    """Real: a gn_fast model trained 300 steps, frozen on the crippled robot through the stack; the run's
    record holds its one-step and H-step errors on the transitions its model node stored."""
    import math

    from gn_model.buffer import TransitionBuffer
    from gn_tools.experiments import run_experiment
    from gn_tools.experiments.model_error import frozen_model_errors

    assert frozen_model_errors(tmp_path / "nowhere", "none.pt", 4) is None
    settings = ["models=gn:gn_fast", "tasks=crippled_half_cheetah", "train.steps=300", "evaluate.steps=100"]
    config = build_experiment("zero_shot", smoke=True, settings=settings)
    out = tmp_path / "experiment"
    results = run_experiment(config, out)
    training, evaluation = results["runs"]
    error = evaluation["model_error"]
    assert training["model_error"] is None and error["horizon"] == config.planner.horizon == 4
    with TransitionBuffer(Path(evaluation["run_dir"]) / "model") as buffer:
        stored = len(buffer)
    assert error["transitions"] == stored >= 90 and error["windows"] >= 15
    assert all(math.isfinite(error[k]) and error[k] > 0 for k in ("one_step_norm", "horizon_norm", "horizon_rmse"))
    assert error == frozen_model_errors(Path(evaluation["run_dir"]) / "model", evaluation["init_weights"], 4)
    cell = results["results"]["transfer"]["crippled_half_cheetah"]["gn-gn_fast"]
    assert cell["model_error"] == error
    table = (out / "table.md").read_text()
    assert f"| crippled_half_cheetah | {error['one_step_norm']:.3f} / {error['horizon_norm']:.3f} |" in table

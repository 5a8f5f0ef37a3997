"""An experiment as the list of whole-stack runs it needs, with every node parameter of each run.

:func:`plan_runs` turns an :class:`~gn_tools.experiments.config.ExperimentConfig` into
:class:`PlannedRun` s, in order: per robot and model the online run on the healthy robot (none for
models whose healthy checkpoint is reused), then per task and model the frozen run (zero_shot) or
the fine-tuning and from-scratch runs (fine_tuning), then the bound runs (``bounds.methods``: per
robot or task and method one run without a model node). Training settings a budget leaves at 0 come
from the model's preset in :mod:`gn_model.presets` (:func:`preset_training`), never from a copy.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gn_tools.experiments.config import ExperimentConfig
from gn_tools.experiments.schema import ExperimentError, ModelChoice, OnlineBudget

if TYPE_CHECKING:  # gn_model.config is light, but only the type is needed here
    from gn_model.config import TrainConfig

FROZEN_TRAIN_EVERY = 10**9
"""``model.train_every`` of a frozen run: the node's largest allowed value, never reached in a run."""
ROLES = ("learn", "train", "evaluate", "fine_tune", "scratch", "bound")
"""learn: learning_curve's online run; train: healthy run for a later experiment step; evaluate:
frozen run; fine_tune: from the healthy checkpoint on a task; scratch: from nothing on a task;
bound: a reference controller (oracle MPC, random actions), no model. A model-free policy's learn / train
run is its training by :mod:`gn_tools.train_policy` (outside the stack); its evaluate runs go through the
stack with gn_policy."""
POLICY_TRAINING = "train_policy"
"""The ``params`` key of a policy's training run: :class:`gn_tools.train_policy.TrainingRun` fields."""


# --- presets (gn_model.presets: ROS-free, but it imports torch, so only when needed) --------
@dataclass(frozen=True)
class PresetTraining:
    """What a model preset trains with: ``gn_model.presets``' own ``TrainConfig`` objects, not copies."""

    preset: str
    """Resolved preset name (``gn_decoders``, the default, for ``gn`` without a preset)."""
    train: TrainConfig
    """Training from scratch (the node uses its batch size and learning rate when the run sets 0)."""
    finetune: TrainConfig
    """Training that adapts a trained model to new data (fine_tuning's runs from a checkpoint)."""

    @property
    def epochs(self) -> int:
        """Epochs per update from scratch (the node needs ``epochs_per_update`` >= 1, so a budget's 0 means these)."""
        return self.train.epochs


def preset_training(model: ModelChoice) -> PresetTraining:
    """The preset's training settings (``gn_model.presets``); ExperimentError naming the valid presets."""
    try:
        from gn_model.presets import resolve_preset
    except ImportError as error:
        raise ExperimentError(
            f"gn_model is not importable ({error}): run scripts/setup, source scripts/env.sh"
        ) from None
    try:
        chosen = resolve_preset(model.architecture, model.preset or None)
    except ValueError as error:
        raise ExperimentError(f"model {model.label}: {error}") from None
    return PresetTraining(chosen.model.preset, chosen.train, chosen.finetune)


def check_against_packages(config: ExperimentConfig) -> None:
    """Model presets, the planner and the robots against the installed packages (before any run)."""
    for model in config.models:
        if not model.is_policy:
            preset_training(model)
    if config.policies:
        try:
            import sb3_contrib  # noqa: F401

            import gn_policy.checkpoint  # noqa: F401
        except ImportError as error:
            raise ExperimentError(
                f"the policies ({', '.join(m.label for m in config.policies)}) need gn_policy and sb3-contrib "
                f"({error}): run scripts/setup, source scripts/env.sh"
            ) from None
    from gn_mpc.planners import PLANNERS
    from gn_robot.robots import ROBOTS as SIM_ROBOTS

    if config.planner.planner not in PLANNERS:
        raise ExperimentError(
            f"{config.source}: unknown planner {config.planner.planner!r}; valid planners: {', '.join(PLANNERS)}"
        )
    for robot in config.robots:
        if robot not in SIM_ROBOTS:
            raise ExperimentError(f"{config.source}: the simulator has no robot {robot!r}")


# --- runs ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannedRun:
    """One whole-stack run of an experiment."""

    name: str
    """Run directory name: ``<role>_<task or robot>_<model label>``."""
    role: str
    """One of :data:`ROLES`."""
    robot: str
    model: ModelChoice
    steps: int
    """Control steps (``total_steps``)."""
    params: Mapping[str, Mapping[str, Any]]
    """Node parameters set by the experiment (node name -> name -> value), ``data_dir`` and
    ``init_weights`` excepted (added when the run starts)."""
    task: str | None = None
    faults: tuple[Mapping[str, Any], ...] = ()
    """The task's fault schedule."""
    init_from_robot: str | None = None
    """Start from the healthy checkpoint of this robot and model (``model.init_weights``)."""

    @property
    def is_bound(self) -> bool:
        """A reference controller's run: no model node, ``model.label`` is the method (oracle, random)."""
        return self.role == "bound"

    @property
    def is_policy_training(self) -> bool:
        """A model-free policy's training (train_policy, outside the stack; ``params``: :data:`POLICY_TRAINING`)."""
        return self.model.is_policy and self.role in ("learn", "train", "fine_tune", "scratch")

    @property
    def seed(self) -> int | None:
        """The run's seed (of the simulator, the model and the planner, or of the policy's training)."""
        for node in ("gn_sim", POLICY_TRAINING):
            if "seed" in self.params.get(node, {}):
                return self.params[node]["seed"]
        return None

    @property
    def produces_checkpoint(self) -> bool:
        """Its checkpoint is the healthy model of later runs."""
        return self.role in ("learn", "train")


def simulator_params(config: ExperimentConfig, robot: str, sim_params: Mapping[str, Any]) -> dict[str, Any]:
    """``gn_sim`` parameters of every run: the robot, the seed, the episode length, lockstep; the task's."""
    return {
        "robot": robot,
        "seed": config.seed,
        "episode_steps": config.episode_steps,
        "mode": "lockstep",
        **sim_params,
    }


def node_params(
    config: ExperimentConfig, model: ModelChoice, robot: str, sim_params: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """The parameters every run of the experiment sets, per node."""
    return {
        "gn_sim": simulator_params(config, robot, sim_params),
        "gn_model": {
            "architecture": model.architecture,
            "preset": model.preset,
            "seed": config.seed,
            "device": config.device,
        },
        "gn_mpc": {"model": "learned", **planner_params(config)},
    }


def planner_params(config: ExperimentConfig) -> dict[str, Any]:
    """``gn_mpc`` parameters every controller of the experiment shares: the planner, the seed, the device."""
    return {
        "planner": config.planner.planner,
        "candidates": config.planner.candidates,
        "horizon": config.planner.horizon,
        "iterations": config.planner.iterations,
        "seed": config.seed,
        "device": config.device,
    }


def bound_params(config: ExperimentConfig, method: str, robot: str, sim_params: Mapping[str, Any]) -> dict:
    """Node parameters of a bound run (no ``gn_model``): the oracle MPC or random actions throughout."""
    mpc = planner_params(config)
    if method == "oracle":
        mpc.update(model="oracle", random_steps=0)
    else:  # every step a uniform random action (the learned model is never asked)
        mpc.update(model="learned", random_steps=config.bound_steps)
    return {"gn_sim": simulator_params(config, robot, sim_params), "gn_mpc": mpc}


def policy_training_params(
    config: ExperimentConfig, model: ModelChoice, robot: str, sim_params: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """A policy's training run (:class:`gn_tools.train_policy.TrainingRun` fields but ``out``, ``faults`` and
    ``init``): learning_curve trains for ``train.steps`` and evaluates at every checkpoint; on a task
    (``sim_params`` given: fine_tuning) for ``adapt.steps``, evaluated at every checkpoint; the healthy
    policy of the other kinds for ``policy.samples``."""
    if config.kind == "learning_curve":
        samples, eval_every = config.train.steps, max(1, config.train.steps // config.checkpoints)
    elif sim_params is not None and config.adapt is not None:
        samples, eval_every = config.adapt.steps, max(1, config.adapt.steps // config.checkpoints)
    else:
        samples, eval_every = config.policy.samples, config.policy.eval_every
    return {
        "algorithm": model.architecture,
        "robot": robot,
        "samples": samples,
        "seed": config.seed,
        "eval_every": eval_every,
        "eval_episodes": config.policy.eval_episodes,
        "episode_steps": config.episode_steps,
        "n_steps": config.policy.n_steps,
        "sim_params": dict(sim_params or {}),
    }


def policy_params(config: ExperimentConfig, robot: str, sim_params: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Node parameters of a policy's evaluation through the stack (its ``checkpoint`` is set when it starts)."""
    return {
        "gn_sim": simulator_params(config, robot, sim_params),
        "gn_policy": {"deterministic": True, "seed": config.seed},
    }


def training_params(budget: OnlineBudget, preset: PresetTraining, finetune: bool) -> dict[str, Any]:
    """``gn_model`` training parameters: the budget's, else the preset's (train or finetune) values."""
    if finetune:  # the node knows only the preset's training values: the finetune ones are set here
        values: dict[str, Any] = {
            "epochs_per_update": budget.epochs_per_update or preset.finetune.epochs,
            "learning_rate": budget.learning_rate or preset.finetune.learning_rate,
            "batch_size": budget.batch_size or preset.finetune.batch_size,
        }
    else:
        values = {
            "epochs_per_update": budget.epochs_per_update or preset.epochs,
            "learning_rate": budget.learning_rate,  # 0: the node uses the preset's
            "batch_size": budget.batch_size,
        }
    if budget.gradient_steps_per_update:  # only when set: the plans of outputs from before still resume
        values["gradient_steps_per_update"] = budget.gradient_steps_per_update
        values["recent_fraction"] = budget.recent_fraction
    if budget.validation_fraction is not None:
        values["validation_fraction"] = budget.validation_fraction
    return values


def plan_runs(
    config: ExperimentConfig,
    available: Mapping[str, Mapping[str, str]] | None = None,
    presets: Mapping[str, PresetTraining] | None = None,
) -> list[PlannedRun]:
    """Every run, in order. ``available``: robot -> model label -> checkpoint already there (no
    healthy run for those); ``presets``: model label -> its preset's training (default: looked up)."""
    available = available or {}
    presets = presets or {m.label: preset_training(m) for m in config.models if not m.is_policy}
    runs: list[PlannedRun] = []

    def params(
        model: ModelChoice, robot: str, sim_params: Mapping[str, Any], **extra: Mapping[str, Any]
    ) -> dict[str, dict[str, Any]]:
        merged = node_params(config, model, robot, sim_params)
        for node, values in extra.items():
            merged[node].update(values)
        return merged

    train = config.train
    for robot in config.robots:
        for model in config.models:
            if config.kind != "learning_curve" and model.label in available.get(robot, {}):
                continue
            role = "learn" if config.kind == "learning_curve" else "train"
            if model.is_policy:
                training_run = policy_training_params(config, model, robot)
                runs.append(
                    PlannedRun(
                        f"{role}_{robot}_{model.label}",
                        role,
                        robot,
                        model,
                        training_run["samples"],
                        {POLICY_TRAINING: training_run},
                    )
                )
                continue
            training = {"train_every": train.train_every, **training_params(train, presets[model.label], False)}
            runs.append(
                PlannedRun(
                    f"{role}_{robot}_{model.label}",
                    role,
                    robot,
                    model,
                    train.steps,
                    # The paper's protocol: random actions, then the MPC on the model fitted to them (the
                    # lockstep simulator waits for the first weights instead of stepping on at random).
                    params(
                        model,
                        robot,
                        {},
                        gn_model=training,
                        gn_mpc={"random_steps": train.random_steps, "wait_for_weights": True},
                    ),
                )
            )
    for task in config.tasks:
        for model in config.models:
            if config.kind == "zero_shot":
                if model.is_policy:
                    run_params = policy_params(config, task.robot, task.sim_params)
                else:
                    frozen = {"train_every": FROZEN_TRAIN_EVERY, "epochs_per_update": 1}
                    run_params = params(model, task.robot, task.sim_params, gn_model=frozen, gn_mpc={"random_steps": 0})
                runs.append(
                    PlannedRun(
                        f"evaluate_{task.name}_{model.label}",
                        "evaluate",
                        task.robot,
                        model,
                        config.evaluate_steps,
                        run_params,
                        task.name,
                        task.faults,
                        task.robot,
                    )
                )
                continue
            assert config.adapt is not None
            adapt = config.adapt
            variants = [("fine_tune", True)] + ([("scratch", False)] if config.scratch else [])
            for role, finetune in variants:
                if model.is_policy:  # train_policy on the task: from the healthy policy, or from nothing
                    run_params = {POLICY_TRAINING: policy_training_params(config, model, task.robot, task.sim_params)}
                else:
                    training = {
                        "train_every": adapt.train_every,
                        **training_params(adapt, presets[model.label], finetune),
                    }
                    # From scratch: the paper's first iteration (random actions until the first retraining),
                    # then the MPC on the fitted model; the lockstep simulator waits for those weights, so the
                    # number of random steps does not depend on how long the training took.
                    first = {"random_steps": adapt.train_every, "wait_for_weights": True}
                    mpc = {"random_steps": 0} if finetune else first
                    run_params = params(model, task.robot, task.sim_params, gn_model=training, gn_mpc=mpc)
                runs.append(
                    PlannedRun(
                        f"{role}_{task.name}_{model.label}",
                        role,
                        task.robot,
                        model,
                        adapt.steps,
                        run_params,
                        task.name,
                        task.faults,
                        task.robot if finetune else None,
                    )
                )
    tasks = {t.name: t for t in config.tasks}
    for cell, robot, task_name in config.bound_cells():
        task = tasks.get(task_name) if task_name is not None else None
        for method in config.bounds.methods:
            runs.append(
                PlannedRun(
                    f"bound_{cell}_{method}",
                    "bound",
                    robot,
                    ModelChoice(method),
                    config.bound_steps,
                    bound_params(config, method, robot, task.sim_params if task else {}),
                    task_name,
                    task.faults if task else (),
                )
            )
    return runs


SEED_FIELD = "{seed}"
"""In a ``--reuse`` path: replaced by the seed of the experiment being run (one directory per seed)."""


def expand_reuse(path: Path | str, seed: int) -> Path:
    """``--reuse DIR`` with :data:`SEED_FIELD` replaced by ``seed``."""
    return Path(str(path).replace(SEED_FIELD, str(seed)))


def reused_checkpoints(outputs: Iterable[Path | str]) -> dict[str, dict[str, str]]:
    """robot -> model label -> checkpoint, from earlier experiment outputs' ``results.json`` (a checkpoint
    recorded at a path that is gone is looked for at its run's place in the output, moved as a whole) or
    ``scripts/train_policy`` run directories (``result.json``: the policy's algorithm is its label)."""
    found: dict[str, dict[str, str]] = {}
    for output in outputs:
        path = Path(output)
        if path.is_dir() and not (path / "results.json").exists() and (path / "result.json").exists():
            policy = _policy_checkpoint(path)
            found.setdefault(policy[0], {})[policy[1]] = policy[2]
            continue
        results_file = path / "results.json" if path.is_dir() else path
        try:
            results = json.loads(results_file.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ExperimentError(f"--reuse {output}: cannot read {results_file}: {error}") from None
        for robot, models in (results.get("checkpoints") or {}).items():
            for label, checkpoint in models.items():
                # An output moved elsewhere (copied into docs/results, another checkout) keeps its run layout:
                # <run>/model/checkpoint.pt (the model node's data_dir) or <run>/checkpoint.pt (a policy's).
                recorded = Path(checkpoint)
                run_part = recorded.parts[-3:] if recorded.parent.name == "model" else recorded.parts[-2:]
                moved = results_file.parent.joinpath(*run_part)
                if not recorded.is_file() and moved.is_file():
                    checkpoint = str(moved)
                if not Path(checkpoint).is_file():
                    raise ExperimentError(f"--reuse {output}: checkpoint {checkpoint} ({robot}, {label}) is missing")
                found.setdefault(robot, {})[label] = checkpoint
    return found


def _policy_checkpoint(run_dir: Path) -> tuple[str, str, str]:
    """(robot, algorithm, checkpoint) of a finished ``scripts/train_policy`` run; ExperimentError if it is not one."""
    try:
        result = json.loads((run_dir / "result.json").read_text())
        robot, algorithm = str(result["robot"]), str(result["algorithm"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
        raise ExperimentError(f"--reuse {run_dir}: not a scripts/train_policy run ({error})") from None
    if result.get("init") or result.get("faults"):
        raise ExperimentError(f"--reuse {run_dir}: a fine-tuned policy (init or faults), not a healthy one")
    checkpoint = run_dir / "checkpoint.pt"
    if not checkpoint.is_file():
        raise ExperimentError(f"--reuse {run_dir}: its checkpoint {checkpoint} is missing")
    return robot, algorithm, str(checkpoint)


def describe_run(planned: PlannedRun) -> str:
    """One line: what a run is and its key parameters."""
    if planned.is_policy_training:
        run = planned.params[POLICY_TRAINING]
        return (
            f"{planned.name}: {planned.task or planned.robot}, {planned.model.label} policy "
            f"{'fine-tuned' if planned.init_from_robot else 'trained'} by train_policy (outside the stack), "
            f"{run['samples']} samples, evaluated every {run['eval_every']} ({run['eval_episodes']} episodes)"
            + (f", {len(planned.faults)} fault(s)" if planned.faults else "")
            + (f", sim {run['sim_params']}" if run["sim_params"] else "")
        )
    if planned.model.is_policy:
        extra = {k: v for k, v in planned.params["gn_sim"].items() if k in ("terrain", "terrain_seed")}
        faults = f", {len(planned.faults)} fault(s)" if planned.faults else ""
        return (
            f"{planned.name}: {planned.task}, frozen healthy {planned.model.label} policy (gn_policy, mean actions), "
            f"{planned.steps} steps{faults}" + (f", sim {extra}" if extra else "")
        )
    extra = {k: v for k, v in planned.params["gn_sim"].items() if k in ("terrain", "terrain_seed")}
    faults = f", {len(planned.faults)} fault(s) at step(s) {sorted({f['at_step'] for f in planned.faults})}"
    if planned.is_bound:
        what = "oracle MPC (true physics)" if planned.model.label == "oracle" else "uniform random actions"
        return (
            f"{planned.name}: {planned.robot}{' / ' + planned.task if planned.task else ''}, bound: {what}, "
            f"{planned.steps} steps, no model"
            + (faults if planned.faults else "")
            + (f", sim {extra}" if extra else "")
        )
    model = planned.params["gn_model"]
    what = {
        "learn": "online from scratch",
        "train": "online from scratch (healthy model)",
        "evaluate": "frozen healthy model",
        "fine_tune": "fine-tuning the healthy model",
        "scratch": "from scratch",
    }[planned.role]
    if model["train_every"] == FROZEN_TRAIN_EVERY:
        training = "never retrained"
    elif model.get("gradient_steps_per_update"):
        recent = model.get("recent_fraction", 0.0)
        share = f", {recent:.0%} of each batch from the new transitions" if recent else ""
        steps = model["gradient_steps_per_update"]
        training = f"retrained every {model['train_every']} ({steps} gradient steps{share})"
    else:
        training = f"retrained every {model['train_every']} ({model['epochs_per_update']} epochs)"
    return (
        f"{planned.name}: {planned.robot}{' / ' + planned.task if planned.task else ''}, {planned.model.label} "
        f"{what}, {planned.steps} steps, {planned.params['gn_mpc']['random_steps']} random, {training}"
        + (faults if planned.faults else "")
        + (f", sim {extra}" if extra else "")
    )

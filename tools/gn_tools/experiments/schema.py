"""The experiment and task file formats (``config/experiments/*.yaml``) as a declarative schema.

Experiment keys (``experiment:`` picks the kind; a key another kind uses is refused):

- every kind: ``experiment``, ``description``, ``models`` (list of ``ARCH[:PRESET]``, e.g.
  ``gn:paper``; no preset: the architecture's default; or a model-free policy, ``trpo`` or
  ``nervenet``), ``policy`` {samples, eval_every, eval_episodes, n_steps} (how the model-free
  policies are trained: ``scripts/train_policy``'s settings), ``bounds`` {methods, steps} (reference
  controllers run beside the models in every cell: ``oracle`` MPC on the true physics, ``random``
  actions; none by default), ``seed`` (of the simulator, the model and
  the planner), ``episode_steps``, ``planner`` {planner, candidates, horizon, iterations},
  ``train`` {steps, random_steps, train_every, epochs_per_update, learning_rate, batch_size}
  (0: the preset's), ``device`` (torch device of the model and the planner), ``run_config`` (the
  base run config, default ``ros2_ws/src/gn_bringup/config/runs/half_cheetah.yaml``; the robot is set per run),
  ``smoke`` (values merged over the others by ``--smoke``);
- ``learning_curve``: ``robot``, ``checkpoints`` (table rows);
- ``zero_shot``: ``tasks`` (names in ``tasks.yaml``), ``evaluate`` {steps};
- ``fine_tuning``: ``tasks``, ``adapt`` {steps, train_every, epochs_per_update, learning_rate,
  batch_size} (0: the preset's *finetune* values), ``scratch``, ``checkpoints``.

Task keys (``tasks.yaml``, by name): ``robot``, ``description``, ``sim_params`` (``gn_sim``
parameters set at start; not those the experiment sets), ``faults`` (a schedule of
:mod:`gn_tools.schedule`).

Why pydantic v2 and not frozen dataclasses with a home-made validator: each rule (type, range,
allowed keys, choices) is written once, as the annotation of the field it is about, and pydantic
checks all of them in one pass and reports every problem with its key path and bad value; a
home-made validator would need its own type walker, error collection and wording. The classes
are pydantic *dataclasses*, frozen, so the rest of the package sees plain frozen dataclasses
(``dataclasses.asdict`` works). Scalars are strict: YAML ``yes`` or ``"5"`` in a budget is a
mistake, not something to coerce. :func:`describe_errors` words pydantic's reports as this
project's one-line messages (the file, the key path, the bad value, the valid choices).
"""

from __future__ import annotations

import dataclasses
import re
import types
from collections.abc import Mapping
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

from pydantic import (
    AfterValidator,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    model_validator,
)
from pydantic.dataclasses import dataclass as schema_dataclass

from gn_tools.schedule import ScheduleError, parse_schedule


class ExperimentError(ValueError):
    """An experiment that cannot be defined or run; the message names the file, key and choices."""


Kind = Literal["learning_curve", "zero_shot", "fine_tuning"]
KINDS: tuple[str, ...] = get_args(Kind)
Robot = Literal["half_cheetah", "ant"]
ROBOTS: tuple[str, ...] = get_args(Robot)
"""The simulator's robots (``gn_robot.robots.ROBOTS``, checked again before any run)."""
ARCHITECTURES = ("gn", "mlp")
"""Forward models (trained online by gn_model, planned on by gn_mpc)."""
POLICY_ALGORITHMS = ("trpo", "nervenet")
"""Model-free baselines (trained by :mod:`gn_tools.train_policy`, run by gn_policy): ``trpo`` is the
paper's TRPO with an MLP policy, ``nervenet`` the graph-network policy."""
BoundMethod = Literal["oracle", "random"]
BOUND_METHODS: tuple[str, ...] = get_args(BoundMethod)
"""Reference controllers of :class:`BoundsSettings` (not models: nothing is trained for them)."""
RESERVED_SIM_PARAMS = ("robot", "seed", "episode_steps", "mode")
"""Simulator parameters an experiment sets itself (a task may not)."""

STRICT_KEYS = ConfigDict(extra="forbid")  # a misspelt key is an error, never silently ignored
PositiveInt = Annotated[StrictInt, Field(ge=1)]
NonNegativeInt = Annotated[StrictInt, Field(ge=0)]
NonNegativeRate = Annotated[StrictFloat, Field(ge=0.0, allow_inf_nan=False)]
Share = Annotated[StrictFloat, Field(ge=0.0, lt=1.0, allow_inf_nan=False)]


def _none_is_empty(value: Any) -> Any:
    """``planner:`` with nothing under it is YAML null: read it as an empty section."""
    return {} if value is None else value


def _comma_separated(value: Any) -> Any:
    """``--models gn,mlp`` and ``--set tasks=a,b`` give one string: read it as its names."""
    if isinstance(value, str):
        return [name.strip() for name in value.split(",") if name.strip()]
    return value


# --- values --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ModelChoice:
    """One method of the comparison: a forward model (+ MPC) or a model-free policy."""

    architecture: str
    """``gn`` or ``mlp`` (``model.architecture``), or a policy algorithm of :data:`POLICY_ALGORITHMS`."""
    preset: str = ""
    """``model.preset``; '' : the architecture's default (gn_decoders / mlp); always '' for a policy."""

    @property
    def label(self) -> str:
        """Name in tables, plots and run names: ``gn-paper``, or ``gn`` for the default preset; ``trpo``."""
        return f"{self.architecture}-{self.preset}" if self.preset else self.architecture

    @property
    def is_policy(self) -> bool:
        """A model-free policy: trained by train_policy, no model node, no MPC."""
        return self.architecture in POLICY_ALGORITHMS

    @classmethod
    def parse(cls, text: Any) -> ModelChoice:
        """``gn``, ``gn:paper``, ``mlp:mlp_paper``, ``trpo``; ValueError naming the valid choices."""
        if not isinstance(text, str):
            raise ValueError(f"a model is 'ARCH[:PRESET]' such as gn:paper, or trpo / nervenet, got {text!r}")
        architecture, _, preset = text.strip().partition(":")
        if architecture in POLICY_ALGORITHMS:
            if preset:
                raise ValueError(f"{text!r}: a policy ({architecture}) has no preset; write {architecture}")
            return cls(architecture)
        if architecture not in ARCHITECTURES:
            valid = ", ".join(ARCHITECTURES + POLICY_ALGORITHMS)
            raise ValueError(f"unknown architecture {architecture!r} in {text!r}; valid: {valid}")
        if not re.fullmatch(r"[A-Za-z0-9_]*", preset):
            raise ValueError(f"preset {preset!r} in {text!r} must be a plain name such as paper")
        return cls(architecture, preset)


def _distinct_models(models: tuple[ModelChoice, ...]) -> tuple[ModelChoice, ...]:
    labels = [m.label for m in models]
    if len(set(labels)) != len(labels):
        raise ValueError(f"lists a model twice: {labels}")
    return models


def _checked_faults(value: Any) -> Any:
    """The task's fault schedule, checked by the fault runner's own parser."""
    value = [] if value is None else value
    try:
        parse_schedule(value, "faults")
    except ScheduleError as error:
        raise ValueError(str(error).removeprefix("faults: ")) from None
    return value


def _no_reserved_params(sim_params: dict[str, Any]) -> dict[str, Any]:
    reserved = sorted(set(sim_params) & set(RESERVED_SIM_PARAMS))
    if reserved:
        raise ValueError(f"may not set {', '.join(reserved)} (the experiment sets them)")
    return sim_params


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class Task:
    """An evaluation environment (an entry of ``config/experiments/tasks.yaml``)."""

    name: StrictStr
    """Its key in the tasks file."""
    robot: Robot
    description: StrictStr = ""
    sim_params: Annotated[
        dict[StrictStr, Any], BeforeValidator(_none_is_empty), AfterValidator(_no_reserved_params)
    ] = Field(default_factory=dict)
    """``gn_sim`` parameters set at start (e.g. ``terrain: blocks``)."""
    faults: Annotated[tuple[dict[str, Any], ...], BeforeValidator(_checked_faults)] = ()
    """Fault schedule entries (:mod:`gn_tools.schedule` format), validated."""


def _task_by_name(name: Any, info: ValidationInfo) -> Task:
    """A task name of the experiment, looked up in the tasks file given as validation context."""
    known: Mapping[str, Task] = (info.context or {}).get("tasks", {})
    if not isinstance(name, str) or name not in known:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(known)}")
    return known[name]


def _distinct_tasks(tasks: tuple[Task, ...]) -> tuple[Task, ...]:
    names = [t.name for t in tasks]
    if not names:
        raise ValueError("must list at least one task of config/experiments/tasks.yaml")
    if len(set(names)) != len(names):
        raise ValueError(f"lists a task twice: {names}")
    return tasks


Models = Annotated[
    tuple[Annotated[ModelChoice, PlainValidator(ModelChoice.parse)], ...],
    BeforeValidator(_comma_separated),
    AfterValidator(_distinct_models),
]
Tasks = Annotated[
    tuple[Annotated[Task, PlainValidator(_task_by_name)], ...],
    BeforeValidator(_comma_separated),
    AfterValidator(_distinct_tasks),
]


# --- sections ------------------------------------------------------------------------------
def _distinct_methods(methods: tuple[str, ...]) -> tuple[str, ...]:
    if len(set(methods)) != len(methods):
        raise ValueError(f"lists a method twice: {list(methods)}")
    return methods


@schema_dataclass(frozen=True, config=STRICT_KEYS)
class BoundsSettings:
    """Reference controllers that bound the models' returns in every cell (the paper's Figure 4 has both).

    Per robot (learning_curve) or task (zero_shot, fine_tuning) and method, one run through the same
    stack without a model node: ``oracle`` plans with the experiment's planner on the true MuJoCo
    model (gn_mpc ``model: oracle``, which follows the injected faults), ``random`` sends uniform
    random actions (gn_mpc ``random_steps`` = the run's steps)."""

    methods: Annotated[
        tuple[BoundMethod, ...], BeforeValidator(_comma_separated), AfterValidator(_distinct_methods)
    ] = ()
    """Any of ``oracle``, ``random``; () : no bound runs."""
    steps: NonNegativeInt = 0
    """Control steps of each bound run; 0: ``evaluate.steps`` (zero_shot), else one episode."""


@schema_dataclass(frozen=True, config=STRICT_KEYS)
class PolicySettings:
    """How the model-free policies (``trpo``, ``nervenet``) are trained (:mod:`gn_tools.train_policy`).

    learning_curve trains each policy for ``train.steps`` samples like the models, evaluated at every
    checkpoint; zero_shot and fine_tuning train the healthy policy for ``samples`` (model-free
    methods need many more samples than the models: the budget is theirs, and ``--scale`` /
    ``--steps`` leave it as it is), unless ``--reuse`` gives a trained one; fine_tuning then trains
    it further on each task (and one from scratch) for ``adapt.steps``, evaluated at every
    checkpoint on the task. Training runs outside the ROS stack, on the same simulator core
    (:class:`gn_tools.policy_env.SimulatorEnv`, the task's faults and terrain); every evaluation of a
    frozen policy on a task (zero_shot) runs through the stack (gn_sim + gn_policy)."""

    samples: PositiveInt = 100_000
    """zero_shot, fine_tuning: samples of the healthy policy's training."""
    eval_every: PositiveInt = 10_000
    """Samples between two evaluations of the healthy policy (learning_curve, on a task: every checkpoint)."""
    eval_episodes: PositiveInt = 3
    """Deterministic episodes per evaluation (fixed reset seeds)."""
    n_steps: NonNegativeInt = 0
    """Samples per TRPO update; 0: train_policy's default (1024). Evaluations fall on update boundaries."""


@schema_dataclass(frozen=True, config=STRICT_KEYS)
class PlannerSettings:
    """The MPC's planner (``gn_mpc`` parameters of the same names)."""

    planner: StrictStr = "random_shooting"
    """``random_shooting`` (the paper), ``cem`` or ``mppi`` (checked against ``gn_mpc`` before any run)."""
    candidates: PositiveInt = 1000
    """K, sequences per plan (per iteration for cem/mppi)."""
    horizon: PositiveInt = 15
    """H, planning steps."""
    iterations: PositiveInt = 1
    """cem/mppi iterations per plan (random shooting ignores it)."""


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class OnlineBudget:
    """Steps and training of an online run on a task (``adapt``)."""

    steps: PositiveInt
    """Control steps (samples) of the run."""
    train_every: PositiveInt
    """``model.train_every``: new transitions between two (re)trainings."""
    epochs_per_update: NonNegativeInt = 0
    """``model.epochs_per_update``; 0: the preset's (``adapt``: the preset's finetune epochs)."""
    learning_rate: NonNegativeRate = 0.0
    """``model.learning_rate``; 0: the preset's (``adapt``: the preset's finetune learning rate)."""
    batch_size: NonNegativeInt = 0
    """``model.batch_size``; 0: the preset's (``adapt``: the preset's finetune batch size)."""
    gradient_steps_per_update: NonNegativeInt = 0
    """``model.gradient_steps_per_update``: > 0, every (re)training is this many mini-batch steps from
    the current weights, whatever the buffer's size (``epochs_per_update`` is then unused); 0: epochs."""
    recent_fraction: Share = 0.0
    """``model.recent_fraction``: with ``gradient_steps_per_update``, the share of every batch drawn from
    the transitions since the previous (re)training (after a fault: the changed robot's); 0: uniform."""
    validation_fraction: Share | None = None
    """``model.validation_fraction``: share of the buffer held out for the validation loss (0: train on
    every transition); unset: the node's default (0.2)."""


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class TrainBudget(OnlineBudget):
    """Steps and training of the online run on the healthy robot (``train``)."""

    random_steps: NonNegativeInt = 0
    """``mpc.random_steps``: uniform random actions first."""


@schema_dataclass(frozen=True, config=STRICT_KEYS)
class EvaluateBudget:
    """Steps of each frozen run (``evaluate``)."""

    steps: PositiveInt


def budget_problems(key: str, budget: OnlineBudget, episode_steps: int) -> list[str]:
    """What makes a budget useless for its experiment (rules across keys; the types are checked already)."""
    problems = []
    if budget.train_every > budget.steps:
        problems.append(
            f"{key}.train_every ({budget.train_every}) must be <= {key}.steps ({budget.steps}): "
            "the model would never be (re)trained"
        )
    if budget.recent_fraction > 0 and budget.gradient_steps_per_update == 0:
        problems.append(
            f"{key}.recent_fraction ({budget.recent_fraction}) needs {key}.gradient_steps_per_update > 0: "
            "the epoch schedule draws every transition once per epoch"
        )
    if budget.steps < episode_steps:
        problems.append(
            f"{key}.steps ({budget.steps}) must be >= episode_steps ({episode_steps}): no episode would complete "
            "(lower episode_steps, e.g. --set episode_steps=100)"
        )
    return problems


# --- experiment files ----------------------------------------------------------------------
Section = BeforeValidator(_none_is_empty)


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class ExperimentFile:
    """The keys every kind of experiment has; the subclasses add their own."""

    experiment: Kind
    models: Models
    """The forward models compared (one run of each per robot / task)."""
    train: Annotated[TrainBudget, Section]
    """The online run on the healthy robot (learning_curve: the whole experiment)."""
    description: StrictStr = ""
    seed: NonNegativeInt = 0
    seeds: tuple[NonNegativeInt, ...] = ()
    """Run the whole experiment once per seed (``seed_<s>/``) and report mean and 95 % interval; () : ``seed``."""
    episode_steps: PositiveInt = 1000
    planner: Annotated[PlannerSettings, Section] = Field(default_factory=PlannerSettings)
    bounds: Annotated[BoundsSettings, Section] = Field(default_factory=BoundsSettings)
    """Oracle / random reference runs beside the models (none by default)."""
    policy: Annotated[PolicySettings, Section] = Field(default_factory=PolicySettings)
    """Training of the model-free policies among ``models``."""
    device: Annotated[StrictStr, Field(min_length=1)] = "cpu"
    run_config: StrictStr | None = None
    """Relative paths are relative to the experiment file."""
    smoke: dict[StrictStr, Any] | None = None
    """Merged over the other values by ``--smoke`` before validation; ignored here."""

    @property
    def curve_steps(self) -> int:
        """Samples of the runs whose returns the curve tables show."""
        return self.train.steps

    def problems(self) -> list[str]:
        """Rules across keys (the types and ranges are checked already)."""
        problems = budget_problems("train", self.train, self.episode_steps)
        if not self.models and not self.bounds.methods:
            problems.append("models must list at least one model such as gn:paper (or bounds.methods a bound)")
        if len(set(self.seeds)) != len(self.seeds):
            problems.append(f"seeds must differ from each other, got {list(self.seeds)}")
        if 0 < self.bounds.steps < self.episode_steps:
            problems.append(
                f"bounds.steps ({self.bounds.steps}) must be 0 or >= episode_steps ({self.episode_steps}): "
                "no bound episode would complete"
            )
        if self.train.random_steps >= self.train.steps:
            problems.append(
                f"train.random_steps ({self.train.random_steps}) must be below train.steps ({self.train.steps})"
            )
        return problems

    @model_validator(mode="after")
    def _consistent(self) -> ExperimentFile:
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))
        return self


def bound_run_steps(kind: str, bounds_steps: int, evaluate_steps: int, episode_steps: int) -> int:
    """Control steps of each bound run (the one rule, for the schema and the config): ``bounds.steps``, else
    ``evaluate.steps`` (zero_shot) or one episode."""
    if bounds_steps:
        return bounds_steps
    return evaluate_steps if kind == "zero_shot" else episode_steps


def bound_fault_problems(experiment: ZeroShotFile | FineTuningFile, evaluate_steps: int, model_steps: int) -> list[str]:
    """A task's fault that its bound runs (:func:`bound_run_steps`) would never reach; ``model_steps`` (the model
    runs' length) is the suggested value."""
    if not experiment.bounds.methods:
        return []
    steps = bound_run_steps(experiment.experiment, experiment.bounds.steps, evaluate_steps, experiment.episode_steps)
    key = "bounds.steps" if experiment.bounds.steps else "the bound runs' length (bounds.steps 0)"
    remedy = f"set bounds.steps, e.g. --set bounds.steps={max(model_steps, steps + 1)}"
    return late_fault_problems(experiment.tasks, key, steps, remedy)


def late_fault_problems(tasks: tuple[Task, ...], key: str, steps: int, remedy: str | None = None) -> list[str]:
    """Faults that a task's run of ``steps`` control steps would never reach."""
    return [
        f"task {task.name}: its fault at step {fault['at_step']} comes at or after {key} ({steps}): it would never "
        f"act ({remedy or f'raise {key}'})"
        for task in tasks
        for fault in task.faults
        if int(fault.get("at_step", 0)) >= steps
    ]


def checkpoint_problems(checkpoints: int, curve_steps: int) -> list[str]:
    if not 1 <= checkpoints <= curve_steps:
        return [f"checkpoints must be in [1, {curve_steps}] (the curve's samples), got {checkpoints}"]
    return []


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class LearningCurveFile(ExperimentFile):
    """Figure 4: one online run per model on ``robot``."""

    experiment: Literal["learning_curve"]
    robot: Robot = "half_cheetah"
    checkpoints: StrictInt = 10
    """Table rows: evenly spaced sample counts up to ``train.steps``."""

    def problems(self) -> list[str]:
        return [*super().problems(), *checkpoint_problems(self.checkpoints, self.curve_steps)]


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class ZeroShotFile(ExperimentFile):
    """Figure 5: the healthy models evaluated frozen on every task."""

    experiment: Literal["zero_shot"]
    tasks: Tasks
    evaluate: Annotated[EvaluateBudget, Section]

    def problems(self) -> list[str]:
        problems = super().problems()
        if self.evaluate.steps < self.episode_steps:
            problems.append(
                f"evaluate.steps ({self.evaluate.steps}) must be >= episode_steps ({self.episode_steps}): "
                "no evaluation episode would complete"
            )
        problems += late_fault_problems(self.tasks, "evaluate.steps", self.evaluate.steps)
        return problems + bound_fault_problems(self, self.evaluate.steps, self.evaluate.steps)


@schema_dataclass(frozen=True, config=STRICT_KEYS, kw_only=True)
class FineTuningFile(ExperimentFile):
    """Figure 6: the healthy models fine-tuned on every task (and trained from scratch there)."""

    experiment: Literal["fine_tuning"]
    tasks: Tasks
    adapt: Annotated[OnlineBudget, Section]
    scratch: StrictBool = True
    checkpoints: StrictInt = 10

    @property
    def curve_steps(self) -> int:
        return self.adapt.steps

    def problems(self) -> list[str]:
        problems = [*super().problems(), *budget_problems("adapt", self.adapt, self.episode_steps)]
        problems += late_fault_problems(self.tasks, "adapt.steps", self.adapt.steps)
        problems += bound_fault_problems(self, 0, self.adapt.steps)
        return problems + checkpoint_problems(self.checkpoints, self.curve_steps)


SCHEMAS: dict[str, type[ExperimentFile]] = {
    "learning_curve": LearningCurveFile,
    "zero_shot": ZeroShotFile,
    "fine_tuning": FineTuningFile,
}
TOP_KEYS: tuple[str, ...] = tuple(dict.fromkeys(f.name for s in SCHEMAS.values() for f in dataclasses.fields(s)))
"""Every key an experiment file may have (of some kind)."""


def validate_experiment(data: Any, source: str, tasks: Mapping[str, Task]) -> ExperimentFile:
    """The experiment file's data, validated by the schema of its kind; ExperimentError listing every problem."""
    if not isinstance(data, Mapping):
        raise ExperimentError(f"{source}: an experiment is a mapping with keys {', '.join(TOP_KEYS)}")
    kind = data.get("experiment")
    if kind not in SCHEMAS:
        raise ExperimentError(f"{source}: experiment must be one of {', '.join(KINDS)}, got {kind!r}")
    schema = SCHEMAS[kind]
    try:
        return TypeAdapter(schema).validate_python(dict(data), context={"tasks": tasks})
    except ValidationError as error:
        raise ExperimentError(f"{source}: " + "; ".join(describe_errors(error, schema, kind))) from None


def validate_task(name: str, data: Any, source: str) -> Task:
    """One entry of a tasks file; ExperimentError listing every problem."""
    where = f"{source}: task {name!r}"
    if not isinstance(data, Mapping):
        raise ExperimentError(f"{where}: a task is a mapping with keys robot, description, sim_params, faults")
    try:
        return TypeAdapter(Task).validate_python({**data, "name": name})
    except ValidationError as error:
        raise ExperimentError(f"{where}: " + "; ".join(describe_errors(error, Task))) from None


# --- messages ------------------------------------------------------------------------------
TYPE_WORDS = {
    "int_type": "an integer",
    "int_from_float": "an integer",
    "float_type": "a number",
    "finite_number": "a finite number",
    "bool_type": "true or false",
    "string_type": "a string",
    "tuple_type": "a list",
    "list_type": "a list",
    "dict_type": "a mapping",
}
"""How a message names the type pydantic expected (its error type -> words)."""
BOUNDS = {
    "greater_than_equal": (">=", "ge"),
    "greater_than": (">", "gt"),
    "less_than_equal": ("<=", "le"),
    "less_than": ("<", "lt"),
}
"""A range error's type -> its comparison and the key of its limit in pydantic's context."""


def _key_path(loc: tuple[int | str, ...]) -> str:
    """``('models', 0)`` -> ``models[0]``; ``('train', 'steps')`` -> ``train.steps``."""
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def _dataclass_of(annotation: Any) -> type | None:
    """The dataclass inside an annotation (through Annotated and ``X | None``), if there is one."""
    origin = get_origin(annotation)
    if origin is Annotated:
        return _dataclass_of(get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        return next((found for arg in get_args(annotation) if (found := _dataclass_of(arg))), None)
    return annotation if isinstance(annotation, type) and dataclasses.is_dataclass(annotation) else None


def _section(schema: type, loc: tuple[int | str, ...]) -> type | None:
    """The schema dataclass that the key path ``loc`` leads to (None: not a section)."""
    current: type | None = schema
    for part in loc:
        if current is None or not isinstance(part, str):
            return None
        current = _dataclass_of(get_type_hints(current, include_extras=True).get(part))
    return current


def _keys(section: type) -> str:
    """The keys a file may give in ``section`` (a task's name is its key in the file, not one of its keys)."""
    hidden = {"name"} if section is Task else set()
    return ", ".join(f.name for f in dataclasses.fields(section) if f.name not in hidden)


def describe_errors(error: ValidationError, schema: type, kind: str | None = None) -> list[str]:
    """pydantic's reports as messages: the key path, what is wrong with the value, the valid choices."""
    messages = []
    for problem in error.errors(include_url=False):
        loc, kind_of, value = tuple(problem["loc"]), problem["type"], problem.get("input")
        path, context = _key_path(loc), problem.get("ctx") or {}
        if kind_of in ("extra_forbidden", "unexpected_keyword_argument"):
            parent, key = loc[:-1], loc[-1]
            if not parent and kind is not None and key in TOP_KEYS:
                messages.append(f"key {key} is not used by a {kind} experiment")
                continue
            section = _section(schema, parent)
            where = f" in {_key_path(parent)}" if parent else ""
            valid = f"; valid keys: {_keys(section)}" if section is not None else ""
            messages.append(f"unknown key {key}{where}{valid}")
        elif kind_of == "missing":
            messages.append(f"{path} is missing")
        elif kind_of in TYPE_WORDS:
            messages.append(f"{path} must be {TYPE_WORDS[kind_of]}, got {value!r}")
        elif kind_of == "literal_error":
            choices = re.findall(r"'([^']*)'", str(context.get("expected", "")))
            messages.append(f"{path} must be one of {', '.join(choices)}, got {value!r}")
        elif kind_of in BOUNDS:
            word, limit = BOUNDS[kind_of]
            messages.append(f"{path} must be {word} {context.get(limit)}, got {value!r}")
        elif kind_of == "string_too_short":
            messages.append(f"{path} must not be empty")
        elif kind_of in ("dataclass_type", "dataclass_exact_type", "model_type"):
            section = _section(schema, loc)
            keys = f" with keys {_keys(section)}" if section is not None else ""
            messages.append(f"{path} must be a mapping{keys}, got {value!r}")
        elif kind_of == "value_error":
            text = str(context.get("error", problem["msg"]))
            messages.append(f"{path}: {text}" if path else text)
        else:
            messages.append(f"{path + ': ' if path else ''}{problem['msg']}, got {value!r}")
    return messages

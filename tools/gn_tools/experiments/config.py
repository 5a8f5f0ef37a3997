"""An experiment's settings, resolved: from its YAML file, ``--smoke``, ``--scale``/``--steps`` and ``--set``.

:func:`build_experiment` reads ``config/experiments/<name>.yaml`` (or a file), merges the
``smoke:`` block (``--smoke``), scales the step counts (``--scale X``; ``--steps N`` is ``--scale
N / reference``), applies top-level changes (``--models``, ``--tasks`` ...) and ``--set KEY=VALUE``
(dotted keys, YAML values), in that order, and only then validates the result with
:mod:`gn_tools.experiments.schema`, so that every message is about the values a run would get.
The result, :class:`ExperimentConfig`, is what planning, running and reporting read.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from gn_tools.experiments.schema import (
    TOP_KEYS,
    BoundsSettings,
    ExperimentError,
    ExperimentFile,
    FineTuningFile,
    LearningCurveFile,
    ModelChoice,
    OnlineBudget,
    PlannerSettings,
    PolicySettings,
    Task,
    TrainBudget,
    ZeroShotFile,
    bound_run_steps,
    validate_experiment,
    validate_task,
)
from gn_tools.paths import REPO, RUN_CONFIGS

EXPERIMENTS_DIR = REPO / "config" / "experiments"
"""Where experiment definitions (``<name>.yaml``) and ``tasks.yaml`` live."""
TASKS_FILE = EXPERIMENTS_DIR / "tasks.yaml"
DEFAULT_RUN_CONFIG = RUN_CONFIGS / "half_cheetah.yaml"
SETTABLE_KEYS = tuple(key for key in TOP_KEYS if key != "smoke")
"""Keys ``--set`` and the command line's options may change (``smoke`` is only read from the file)."""
SCALED_KEYS = (
    ("train", "steps"),
    ("train", "random_steps"),
    ("train", "train_every"),
    ("evaluate", "steps"),
    ("adapt", "steps"),
    ("adapt", "train_every"),
)
"""The step counts ``--scale`` multiplies (never the episode length)."""


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment, validated, with every default filled in (the same shape for every kind)."""

    kind: str
    """``learning_curve``, ``zero_shot`` or ``fine_tuning``."""
    models: tuple[ModelChoice, ...]
    """The forward models compared (one run of each per robot / task)."""
    train: TrainBudget
    """The online run on the healthy robot (learning_curve: the whole experiment)."""
    episode_steps: int = 1000
    """``sim.episode_steps``."""
    planner: PlannerSettings = PlannerSettings()
    """The MPC's planner."""
    bounds: BoundsSettings = BoundsSettings()
    """Reference controllers (oracle MPC, random actions) run beside the models in every cell."""
    policy: PolicySettings = PolicySettings()
    """Training of the model-free policies among ``models`` (``trpo``, ``nervenet``)."""
    seed: int = 0
    """``seed`` of the simulator, the model and the planner."""
    seeds: tuple[int, ...] = ()
    """Several seeds: the experiment runs once per seed and reports across them (() : ``seed`` alone)."""
    robot: str = "half_cheetah"
    """learning_curve: the robot."""
    tasks: tuple[Task, ...] = ()
    """zero_shot, fine_tuning: the environments evaluated / adapted to."""
    evaluate_steps: int = 0
    """zero_shot: control steps of each frozen run."""
    adapt: OnlineBudget | None = None
    """fine_tuning: the run on the task."""
    scratch: bool = True
    """fine_tuning: also train each model from scratch on each task."""
    checkpoints: int = 10
    """Sample checkpoints of the curve tables."""
    device: str = "cpu"
    """Torch device of the model node and the MPC (``cpu``, ``cuda``)."""
    run_config: Path = DEFAULT_RUN_CONFIG
    """Base run config (nodes, mode, stop timeout); the experiment sets the robot and the rest."""
    description: str = ""
    source: str = "<experiment>"
    """Where the definition came from (for messages)."""
    profile: str = "paper"
    """``paper`` (the YAML's values), ``smoke`` (its smoke block) or ``scaled``."""
    scale: float = 1.0
    """Factor applied to every step count (``--scale`` / ``--steps``)."""

    @property
    def curve_steps(self) -> int:
        """Samples of the runs whose returns the curve tables show."""
        if self.kind == "fine_tuning" and self.adapt is not None:
            return self.adapt.steps
        return self.train.steps

    @property
    def policies(self) -> tuple[ModelChoice, ...]:
        """The model-free policies among :attr:`models`."""
        return tuple(m for m in self.models if m.is_policy)

    @property
    def robots(self) -> tuple[str, ...]:
        """Robots that need a healthy model, in first-use order."""
        if self.kind == "learning_curve":
            return (self.robot,)
        return tuple(dict.fromkeys(t.robot for t in self.tasks))

    @property
    def bound_steps(self) -> int:
        """Control steps of each bound run: ``bounds.steps``, else ``evaluate_steps`` (zero_shot) or one episode."""
        return bound_run_steps(self.kind, self.bounds.steps, self.evaluate_steps, self.episode_steps)

    def bound_cells(self) -> tuple[tuple[str, str, str | None], ...]:
        """(cell, robot, task) the bounds run in: the robot (learning_curve) or every task."""
        if self.kind == "learning_curve":
            return ((self.robot, self.robot, None),)
        return tuple((t.name, t.robot, t.name) for t in self.tasks)

    def checkpoint_steps(self) -> list[int]:
        """c_1 .. c_n: evenly spaced sample counts up to :attr:`curve_steps`."""
        return [round(i * self.curve_steps / self.checkpoints) for i in range(1, self.checkpoints + 1)]


def _kind_settings(validated: ExperimentFile) -> dict[str, Any]:
    """The settings only one kind of experiment has (the others keep :class:`ExperimentConfig`'s defaults)."""
    if isinstance(validated, LearningCurveFile):
        return {"robot": validated.robot, "checkpoints": validated.checkpoints}
    if isinstance(validated, ZeroShotFile):
        return {"tasks": validated.tasks, "evaluate_steps": validated.evaluate.steps}
    assert isinstance(validated, FineTuningFile)
    return {
        "tasks": validated.tasks,
        "adapt": validated.adapt,
        "scratch": validated.scratch,
        "checkpoints": validated.checkpoints,
    }


def read_yaml(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as error:
        raise ExperimentError(f"cannot read {path}: {error.strerror or error}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ExperimentError(f"{path}: invalid YAML: {error}") from None


def load_tasks(path: Path | str = TASKS_FILE) -> dict[str, Task]:
    """Every task of a tasks file, by name."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, Mapping):
        raise ExperimentError(f"{path}: a tasks file maps task names to {{robot, sim_params, faults}}")
    return {str(name): validate_task(str(name), entry, str(path)) for name, entry in data.items()}


def parse_experiment(
    data: Any,
    source: str = "<experiment>",
    base: Path | None = None,
    tasks: Mapping[str, Task] | None = None,
    profile: str = "paper",
    scale: float = 1.0,
) -> ExperimentConfig:
    """An :class:`ExperimentConfig` from parsed YAML (``smoke`` already merged or dropped).

    ``base``: the directory relative ``run_config`` paths start from; ``tasks``: the known tasks
    (default: ``tasks.yaml``, read only for the kinds that use tasks)."""
    base = base or EXPERIMENTS_DIR
    uses_tasks = isinstance(data, Mapping) and data.get("experiment") in ("zero_shot", "fine_tuning")
    known_tasks = tasks if tasks is not None else (load_tasks() if uses_tasks else {})
    validated = validate_experiment(data, source, known_tasks)
    run_config = DEFAULT_RUN_CONFIG
    if validated.run_config is not None:
        path = Path(validated.run_config).expanduser()
        run_config = path if path.is_absolute() else (base / path).resolve()
    return ExperimentConfig(
        kind=validated.experiment,
        models=validated.models,
        train=validated.train,
        episode_steps=validated.episode_steps,
        planner=validated.planner,
        bounds=validated.bounds,
        policy=validated.policy,
        seed=validated.seed,
        seeds=tuple(validated.seeds),
        device=validated.device,
        run_config=run_config,
        description=validated.description,
        source=source,
        profile=profile,
        scale=scale,
        **_kind_settings(validated),
    )


def experiment_path(name: str) -> Path:
    """``config/experiments/<name>.yaml`` for a plain name, else ``name`` as a file path."""
    path = Path(name) if "/" in name or name.endswith((".yaml", ".yml")) else EXPERIMENTS_DIR / f"{name}.yaml"
    if path.is_file():
        return path
    available = sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.yaml") if p.stem != "tasks")
    raise ExperimentError(f"unknown experiment {name!r} (no file {path}); valid names: {', '.join(available)}")


def merge_data(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``changes`` merged in (mappings merged key by key, everything else replaced)."""
    merged = copy.deepcopy(dict(base))
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_data(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def scale_data(data: Mapping[str, Any], factor: float) -> dict[str, Any]:
    """Every step count of :data:`SCALED_KEYS` multiplied by ``factor`` (rounded; steps stay >= 1)."""
    if not (math.isfinite(factor) and factor > 0):
        raise ExperimentError(f"the scale must be a positive number, got {factor}")
    scaled = copy.deepcopy(dict(data))
    for section, key in SCALED_KEYS:
        entry = scaled.get(section)
        if isinstance(entry, Mapping) and isinstance(entry.get(key), int) and not isinstance(entry[key], bool):
            low = 0 if key == "random_steps" else 1
            scaled[section] = {**entry, key: max(low, round(entry[key] * factor))}
    return scaled


def reference_steps(data: Mapping[str, Any]) -> int:
    """The step count ``--steps N`` sets: ``adapt.steps`` (fine_tuning), else ``train.steps``."""
    section = "adapt" if data.get("experiment") == "fine_tuning" else "train"
    value = data[section].get("steps") if isinstance(data.get(section), Mapping) else None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ExperimentError(f"{section}.steps must be a positive integer to scale by --steps, got {value!r}")
    return value


def apply_setting(data: Mapping[str, Any], assignment: str) -> dict[str, Any]:
    """``KEY=VALUE`` (dotted key, YAML value) applied to the experiment's data."""
    key, sep, text = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ExperimentError(f"--set {assignment!r} is not of the form KEY=VALUE (e.g. train.steps=5000)")
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text  # not YAML (e.g. an unbalanced bracket): take the text as it is
    parts = key.split(".")
    if parts[0] not in SETTABLE_KEYS:
        raise ExperimentError(f"--set {key}: unknown key {parts[0]!r}; valid keys: {', '.join(SETTABLE_KEYS)}")
    nested: Any = value
    for part in reversed(parts[1:]):
        nested = {part: nested}
    return merge_data(data, {parts[0]: nested})


def build_experiment(
    name: str,
    smoke: bool = False,
    scale: float | None = None,
    steps: int | None = None,
    settings: Iterable[str] = (),
    changes: Mapping[str, Any] | None = None,
    tasks_file: Path | str = TASKS_FILE,
) -> ExperimentConfig:
    """Read ``name`` (a name of ``config/experiments`` or a file), then merge the smoke block, scale,
    apply ``changes`` (top-level keys, e.g. ``{"models": ["gn"]}``) and ``settings`` (``KEY=VALUE``), in that order."""
    if scale is not None and steps is not None:
        raise ExperimentError("give --scale or --steps, not both")
    if smoke and (scale is not None or steps is not None):
        raise ExperimentError("--smoke has its own budgets: use --set to change them, not --scale/--steps")
    path = experiment_path(name)
    data = read_yaml(path)
    if not isinstance(data, Mapping):
        raise ExperimentError(f"{path}: an experiment is a mapping with keys {', '.join(TOP_KEYS)}")
    smoke_data = data.get("smoke")
    data = {k: v for k, v in data.items() if k != "smoke"}
    profile, factor = "paper", 1.0
    if smoke:
        if not isinstance(smoke_data, Mapping):
            raise ExperimentError(f"{path}: --smoke needs a 'smoke:' mapping of the values to use")
        if "smoke" in smoke_data or "experiment" in smoke_data:
            raise ExperimentError(f"{path}: smoke may not set 'smoke' or 'experiment'")
        data, profile = merge_data(data, smoke_data), "smoke"
    if steps is not None:
        if steps < 1:
            raise ExperimentError(f"--steps must be >= 1, got {steps}")
        scale = steps / reference_steps(data)
    if scale is not None:
        data, profile, factor = scale_data(data, scale), "scaled", scale
    for key, value in (changes or {}).items():
        if key not in SETTABLE_KEYS:
            raise ExperimentError(f"unknown key {key!r}; valid keys: {', '.join(SETTABLE_KEYS)}")
        data = {**data, key: value}
    for assignment in settings:
        data = apply_setting(data, assignment)
    tasks = load_tasks(tasks_file) if data.get("experiment") in ("zero_shot", "fine_tuning") else {}
    return parse_experiment(data, str(path), path.resolve().parent, tasks, profile, factor)

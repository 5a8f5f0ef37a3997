"""What an experiment keeps of one finished run (:class:`RunRecord`), read from the run's own records.

A run directory of :func:`gn_tools.stack.run_stack` holds ``analysis/summary.json`` (episodes,
returns, the weights the recorder saw), ``run.json`` (outcome and the wall-clock span of every
phase: start, control, stop, analysis), ``faults.jsonl`` (each injection and the step it was
answered at) and one log per process. :func:`run_record` puts these together. The one thing no
record but the MPC's log holds is when the MPC got its first weights (:func:`mpc_weights_timing`):
it checks that a run from a checkpoint (``wait_for_weights``) planned on them from its first step.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHECKPOINT_NAME = "checkpoint.pt"
"""What the model node writes in its ``data_dir`` after every training (``gn_model.node``)."""
EPISODE_KEYS = ("episode", "start_step", "end_step", "steps", "return", "end", "complete")
WEIGHTS_KEYS = ("global_step", "version", "dataset_size", "train_loss", "validation_loss")
FAULT_KEYS = ("service", "request", "at_step", "sent_at_step", "answered_at_step", "success", "message")
RECOVERY_KEYS = (
    "global_step",
    "kind",
    "changes",
    "pre_fault_return",
    "threshold",
    "lowest_return_after",
    "lowest_at_step",
    "recovered",
    "steps_to_recover",
    "status",
)
"""What a run's record keeps of each fault event of its analysis (:mod:`gn_tools.analysis`: the
windowed return before it, the lowest after it, the steps to get back to 80 % of it)."""


@dataclass(frozen=True)
class RunRecord:
    """What an experiment keeps of one run (``results.json`` ``runs``); numbers from the analysis summary."""

    name: str
    role: str
    robot: str
    model: str
    """Model label (``gn-paper``)."""
    task: str | None
    run_dir: str
    steps_target: int
    total_steps: int
    """The summary's control steps (a few more than the target: taken while stopping)."""
    wall_s: float
    """Wall-clock seconds of the run, from ``run.json`` (first process start to the end of its analysis)."""
    episodes: list[dict[str, Any]]
    """The summary's episodes: episode, start_step, end_step, steps, return, end, complete."""
    complete_episodes: int
    mean_complete_return: float | None
    weights: list[dict[str, Any]]
    """Every ``gn_model/weights`` the recorder got: global_step, version, dataset_size, losses (a
    short frozen run may end before the recorder has discovered the model node's latched weights)."""
    init_weights: str | None
    checkpoint: str | None
    """``data_dir/checkpoint.pt`` after the run (None if no training finished)."""
    faults: list[dict[str, Any]]
    """Each injection of the task's schedule: service, request, sent_at_step, answered_at_step, success."""
    mpc_weights_before_first_action: bool | None
    """Runs from a checkpoint (evaluate, fine_tune): ``gn_mpc.log`` shows the initial weights before
    the MPC's first action (it waits for them: ``wait_for_weights``; False: it acted randomly first);
    None for the other runs or if the log does not say."""
    policy_start_step: int | None
    """Runs from a checkpoint: the global step from which the MPC planned on the initial weights (0:
    from the first; see :func:`policy_start_step`). Zero-shot statistics use only the episodes that
    start at or after it; None for the other runs or when it cannot be told."""
    parameters: dict[str, dict[str, Any]]
    """Every node parameter the experiment set."""
    phase_wall_s: dict[str, float]
    """Wall-clock seconds of each phase of the run (``run.json``): start, control, stop, analysis."""
    seed: int | None = None
    """The run's seed (of the simulator, the model and the planner)."""
    recovery: list[dict[str, Any]] = field(default_factory=list)
    """The analysis' fault events (:data:`RECOVERY_KEYS`): a fault during the run gets its pre-fault
    return, lowest return after and steps to recover (a fault at step 0 gets none: no baseline)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """Where the run came from: ``commit`` (the repo's HEAD, ``+dirty`` with uncommitted changes),
    ``command`` (the experiment's command line), ``machine`` (host, platform, CPUs), ``finished``."""
    model_error: dict[str, Any] | None = None
    """A frozen model's run (zero_shot ``evaluate``): its one-step and H-step prediction errors on the
    run's own transitions (:mod:`gn_tools.experiments.model_error`); None for every other run."""
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    """A policy's training run (train_policy, no stack, no episodes above): every evaluation of the
    policy as it trained, ``samples``, ``returns`` (deterministic episodes, fixed reset seeds), ``mean_return``."""


@dataclass(frozen=True)
class RunTimes:
    """A run's wall-clock times as ``run_stack`` recorded them in ``run.json``."""

    wall_s: float
    """First process start to the end of the last phase (0 when ``run.json`` has no times)."""
    phases: dict[str, float]
    """Phase (start, control, stop, analysis) -> seconds; a phase the run did not reach is absent."""


def read_run_times(run_dir: Path) -> RunTimes:
    """The times in ``run_dir/run.json``."""
    try:
        record = json.loads((run_dir / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return RunTimes(0.0, {})
    phases = {p["phase"]: float(p["wall_s"]) for p in record.get("phases", [])}
    return RunTimes(float(record.get("wall_s", 0.0)), phases)


def read_fault_log(path: Path) -> list[dict[str, Any]]:
    """The fault runner's ``faults.jsonl`` (one entry per injection), without wall times."""
    if not path.is_file():
        return []
    entries = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [{k: e.get(k) for k in FAULT_KEYS} for e in entries]


# --- when the MPC got its weights (gn_mpc.log) ---------------------------------------------
LOG_TIME = re.compile(r"^\[[A-Z]+\] \[(\d+)\.(\d+)\]")
"""An rclpy log line's time stamp: ``[INFO] [1797188504.950618966] [gn_mpc]: ...`` (system clock)."""
GATE_LINES = ("subscriber(s) of gn_sim/action matched after", "acting anyway")
"""mpc_node's lines when its action gate opens (it may act from then on)."""
WAITING_LINE = "waiting for the first gn_model/weights before acting"
"""mpc_node's line when ``wait_for_weights`` holds its first action back."""


@dataclass(frozen=True)
class WeightsTiming:
    """When, by ``gn_mpc.log``, the MPC got its first weights and started acting."""

    weights_before_first_action: bool | None
    """The first ``weights v`` line comes before the first action (None: no gate line)."""
    first_weights_ns: int | None
    """System time of the first ``weights v`` line (None: the MPC never got weights)."""


def mpc_weights_timing(log: Path) -> WeightsTiming:
    """Read ``gn_mpc.log``: the MPC acts once its action gate opens, after the weights if it waits for them."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return WeightsTiming(None, None)

    def first(*markers: str) -> int | None:
        return next((i for i, line in enumerate(lines) if any(m in line for m in markers)), None)

    weights, gate, waiting = first("]: weights v"), first(*GATE_LINES), first(WAITING_LINE)
    stamp = LOG_TIME.match(lines[weights]) if weights is not None else None
    first_ns = int(stamp.group(1)) * 10**9 + int(stamp.group(2).ljust(9, "0")[:9]) if stamp else None
    if gate is None:
        return WeightsTiming(None, first_ns)
    if weights is None:
        return WeightsTiming(False, first_ns)
    # A waiting line: the first action came only after the weights; else it came when the gate opened.
    return WeightsTiming(waiting is not None or weights < gate, first_ns)


def policy_start_step(timing: WeightsTiming, bag: Path | None) -> int | None:
    """Global step from which a run from a checkpoint acted on its weights (the steps before: random).

    0 when the weights came before the first action; else the control steps the bag holds at the
    log time of the first weights (the recorder's receive times are on the same system clock);
    None when that cannot be told (no gate line, no bag, or the MPC never got weights).
    """
    if timing.weights_before_first_action:
        return 0
    if timing.weights_before_first_action is None or timing.first_weights_ns is None or bag is None:
        return None
    from gn_tools.analysis import build_timeline, read_bag

    return build_timeline(read_bag(bag, progress_period=0).states).step_at(timing.first_weights_ns)


# --- the record ----------------------------------------------------------------------------
def run_record(
    *,
    name: str,
    role: str,
    robot: str,
    model: str,
    task: str | None,
    run_dir: Path,
    steps_target: int,
    summary: Mapping[str, Any],
    bag: Path | None,
    init_weights: str | None,
    parameters: dict[str, dict[str, Any]],
    policy: bool = False,
) -> RunRecord:
    """The record of a finished run from its analysis ``summary`` and the files in ``run_dir``.

    ``policy``: gn_policy drove the simulator with the checkpoint ``init_weights``; the node loads it
    before it subscribes to anything, so it acted on it from the first step (policy start step 0)."""
    checkpoint = run_dir / "model" / CHECKPOINT_NAME
    times = read_run_times(run_dir)
    from_checkpoint = init_weights is not None and not policy
    timing = mpc_weights_timing(run_dir / "gn_mpc.log") if from_checkpoint else None
    return RunRecord(
        name=name,
        role=role,
        robot=robot,
        model=model,
        task=task,
        run_dir=str(run_dir),
        steps_target=steps_target,
        total_steps=summary["total_steps"],
        wall_s=round(times.wall_s, 2),
        episodes=[{k: e[k] for k in EPISODE_KEYS} for e in summary["episodes"]],
        complete_episodes=summary["complete_episodes"],
        mean_complete_return=summary["mean_complete_return"],
        weights=[{k: w[k] for k in WEIGHTS_KEYS} for w in summary["model"]["weights"]],
        init_weights=init_weights,
        checkpoint=str(checkpoint) if checkpoint.is_file() else None,
        faults=read_fault_log(run_dir / "faults.jsonl"),
        mpc_weights_before_first_action=timing.weights_before_first_action if timing else None,
        policy_start_step=policy_start_step(timing, bag) if timing else (0 if policy else None),
        parameters=parameters,
        phase_wall_s={phase: round(seconds, 2) for phase, seconds in times.phases.items()},
        recovery=[{k: event.get(k) for k in RECOVERY_KEYS} for event in summary.get("faults", [])],
    )


def policy_training_record(
    name: str,
    role: str,
    robot: str,
    label: str,
    task: str | None,
    run_dir: Path,
    result: Mapping[str, Any],
    parameters: dict[str, dict[str, Any]],
    init: str | None = None,
) -> RunRecord:
    """The record of a policy's training run from train_policy's ``result`` (its ``result.json``); ``init``:
    the checkpoint it was fine-tuned from."""
    checkpoint = run_dir / "checkpoint.pt"
    return RunRecord(
        name=name,
        role=role,
        robot=robot,
        model=label,
        task=task,
        run_dir=str(run_dir),
        steps_target=int(result["samples_requested"]),
        total_steps=int(result["samples"]),
        wall_s=float(result["wall_s"]),
        episodes=[],
        complete_episodes=0,
        mean_complete_return=None,
        weights=[],
        init_weights=init,
        checkpoint=str(checkpoint) if checkpoint.is_file() else None,
        faults=[],
        mpc_weights_before_first_action=None,
        policy_start_step=None,
        parameters=parameters,
        phase_wall_s={"train": float(result["train_wall_s"]), "evaluate": float(result["eval_wall_s"])},
        evaluations=[
            {"samples": int(e["samples"]), "mean_return": float(e["mean_return"]), "returns": list(e["returns"])}
            for e in result["evaluations"]
        ],
    )

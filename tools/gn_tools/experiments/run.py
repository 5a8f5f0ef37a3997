"""Running an experiment: its planned runs one after the other through :func:`gn_tools.stack.run_stack`.

:func:`run_experiment` checks the definition against the installed packages, plans the runs
(:mod:`gn_tools.experiments.plan`), executes each in its own run directory under the output
directory (:func:`execute_run`; a run from a checkpoint gets ``model.init_weights`` and
``mpc.wait_for_weights``), keeps :class:`~gn_tools.experiments.records.RunRecord` s of them in
``results.json`` (rewritten after each run, with ``status``: ``running``, ``failed``,
``interrupted`` or ``done``), and at the end writes the report (:mod:`gn_tools.experiments.report`).

Online runs from scratch wait for the first weights after their random steps (``mpc.wait_for_weights``:
the lockstep simulator waits), as the paper's first iteration does. What the nodes do not allow
(recorded per run in ``results.json``): data collection does not pause while the model *re*trains
(new weights arrive after their ``train_every`` multiple: ``weights`` ``global_step`` vs
``dataset_size``); that runs from a checkpoint planned from the first step is checked and recorded
as ``mpc_weights_before_first_action`` and ``policy_start_step``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

import yaml

from gn_tools.contract import controller_nodes
from gn_tools.experiments.config import ExperimentConfig
from gn_tools.experiments.plan import (
    POLICY_TRAINING,
    PlannedRun,
    check_against_packages,
    describe_run,
    expand_reuse,
    plan_runs,
    reused_checkpoints,
)
from gn_tools.experiments.records import RunRecord, policy_training_record, run_record
from gn_tools.experiments.report import config_record, experiment_results, format_number, json_ready, write_report
from gn_tools.experiments.schema import ExperimentError
from gn_tools.params import Override
from gn_tools.paths import RUNS, timestamped
from gn_tools.progress import GridState, grid_context
from gn_tools.provenance import commit, machine
from gn_tools.runconfig import RunConfig, load_run_config

OUTPUT_DIR = RUNS / "experiments"
"""Default parent of experiment outputs."""


def _overrides(params: Mapping[str, Mapping[str, Any]]) -> list[Override]:
    return [Override(node, name, value) for node, values in params.items() for name, value in values.items()]


def _base_run_config(config: ExperimentConfig) -> RunConfig:
    base = load_run_config(config.run_config)
    missing = [n for n in ("gn_sim", "gn_model", "gn_mpc") if n not in base.nodes]
    if missing:
        raise ExperimentError(f"{config.run_config}: the run config must start sim, model and mpc (missing {missing})")
    return base.with_changes(schedule=None, total_steps=None, record=True)


def execute_run(
    planned: PlannedRun,
    config: ExperimentConfig,
    out_dir: Path,
    checkpoints: Mapping[str, Mapping[str, str]],
    console: TextIO,
) -> RunRecord:
    """One run through :func:`gn_tools.stack.run_stack`; ExperimentError if it fails or is interrupted."""
    from gn_tools.stack import run_stack

    run_dir = out_dir / planned.name
    run_dir.mkdir(parents=True, exist_ok=True)
    params = {node: dict(values) for node, values in planned.params.items()}
    if planned.is_policy_training:
        init = checkpoints[planned.init_from_robot][planned.model.label] if planned.init_from_robot else None
        return train_policy_run(planned, run_dir, console, init)
    base = _base_run_config(config)
    init_weights = None
    if planned.model.is_policy:  # a frozen policy drives the simulator: no model node, no MPC
        base = base.with_changes(controller="policy", nodes=controller_nodes("policy"), respawn=())
        init_weights = checkpoints[planned.robot][planned.model.label]
        params["gn_policy"]["checkpoint"] = init_weights
    elif planned.is_bound:  # a reference controller: nothing to learn, no model node
        base = base.with_changes(
            nodes=tuple(n for n in base.nodes if n != "gn_model"),
            respawn=tuple(n for n in base.respawn if n != "gn_model"),
        )
    else:
        params["gn_model"]["data_dir"] = str(run_dir / "model")
    if planned.init_from_robot is not None and not planned.model.is_policy:
        init_weights = checkpoints[planned.init_from_robot][planned.model.label]
        params["gn_model"]["init_weights"] = init_weights
        params["gn_mpc"]["wait_for_weights"] = True  # no random actions before the initial weights arrive
    schedule = None
    if planned.faults:
        schedule = run_dir / "schedule.yaml"
        schedule.write_text(yaml.safe_dump([dict(f) for f in planned.faults], sort_keys=False))
    result = run_stack(
        base,
        run_dir,
        schedule=schedule,
        record=True,
        total_steps=planned.steps,
        overrides=_overrides(params),
        console=console,
    )
    if result.outcome is not None and result.outcome.reason == "signal":
        raise KeyboardInterrupt(f"run {planned.name} interrupted ({result.outcome.detail})")
    if result.outcome is None or not result.ok or result.outcome.reason != "finished":
        reason = result.outcome.detail if result.outcome else "no outcome"
        if result.analysis_error:
            reason += f"; analysis: {result.analysis_error}"
        raise ExperimentError(f"run {planned.name} did not finish ({reason}); logs in {run_dir}")
    if result.summary is None:
        raise ExperimentError(f"run {planned.name}: no analysis summary (see {run_dir})")
    model_error = None
    if planned.role == "evaluate" and not planned.model.is_policy and init_weights is not None:
        from gn_tools.experiments.model_error import frozen_model_errors

        model_error = frozen_model_errors(run_dir / "model", init_weights, config.planner.horizon)
    record = run_record(
        name=planned.name,
        role=planned.role,
        robot=planned.robot,
        model=planned.model.label,
        task=planned.task,
        run_dir=run_dir,
        steps_target=planned.steps,
        summary=result.summary,
        bag=result.bag,
        init_weights=init_weights,
        parameters=params,
        policy=planned.model.is_policy,
    )
    return dataclasses.replace(record, model_error=model_error) if model_error is not None else record


def train_policy_run(planned: PlannedRun, run_dir: Path, console: TextIO, init: str | None = None) -> RunRecord:
    """A model-free policy's training run: :func:`gn_tools.train_policy.train` in this process, into ``run_dir``
    (``checkpoint.pt``, ``result.json``, ``evaluations.jsonl``, sb3's logs); on a task with its faults
    (``schedule.yaml``) and terrain, from the checkpoint ``init`` when it fine-tunes."""
    from gn_tools.train_policy import TrainingRun, train

    settings = dict(planned.params[POLICY_TRAINING])
    n_steps = settings.pop("n_steps", 0)
    schedule = None
    if planned.faults:
        schedule = run_dir / "schedule.yaml"
        schedule.write_text(yaml.safe_dump([dict(f) for f in planned.faults], sort_keys=False))
    run = TrainingRun(
        out=run_dir,
        progress=False,
        trpo_overrides={"n_steps": n_steps} if n_steps else {},
        faults=schedule,
        init=Path(init) if init else None,
        **settings,
    )
    what = "fine-tuning" if init else "training"
    print(f"[experiment] {what} the {run.algorithm} policy: {run.samples} samples, outside the stack", file=console)
    try:
        result = train(run, command=f"gn_tools.experiments {planned.name}")
    except (ValueError, OSError) as error:
        raise ExperimentError(f"run {planned.name}: the policy's training failed: {error}") from None
    return policy_training_record(
        planned.name,
        planned.role,
        planned.robot,
        planned.model.label,
        planned.task,
        run_dir,
        result,
        {POLICY_TRAINING: dict(planned.params[POLICY_TRAINING])},
        init,
    )


def _previous_results(out: Path, config: ExperimentConfig, runs: list[PlannedRun]) -> dict[str, Any] | None:
    """The results.json already in ``out`` if it is this experiment's (None if there is none);
    ExperimentError if it is another's. A finished one is this experiment's when its settings are the
    same, whichever healthy models it reused; an unfinished one must also plan the same runs."""
    path = out / "results.json"
    if not path.exists():
        return None
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ExperimentError(f"{path} cannot be read ({error}): choose a new --out") from error
    settings = json.loads(json.dumps(json_ready(config_record(config))))
    if previous.get("settings") == settings and previous.get("status") == "done":
        # Finished: its runs stand even if this call reuses other healthy models (``--reuse`` for some seeds).
        return previous
    if previous.get("settings") != settings or previous.get("planned_runs") != [r.name for r in runs]:
        changed = sorted(
            k
            for k in set(settings) | set(previous.get("settings") or {})
            if settings.get(k) != (previous.get("settings") or {}).get(k)
        )
        what = f"settings differ: {', '.join(changed)}" if changed else "its planned runs differ"
        raise ExperimentError(
            f"{out} holds another experiment ({what}): choose a new --out, or rerun that experiment's own "
            "command to resume it"
        )
    planned = {r.name for r in runs}
    if any(record.get("name") not in planned for record in previous.get("runs", [])):
        raise ExperimentError(f"{path} has runs this experiment does not plan: choose a new --out")
    return previous


def _set_aside_incomplete(run_dir: Path, say: Callable[[str], None]) -> None:
    """Move a run directory without a record (an interrupted run) out of the way of its rerun."""
    if not run_dir.exists():
        return
    number = 1
    while (aside := run_dir.with_name(f"{run_dir.name}.incomplete-{number}")).exists():
        number += 1
    run_dir.rename(aside)
    say(f"{run_dir.name} was interrupted before it finished: moved to {aside.name}, running it again from its start")


def run_cell(planned: PlannedRun) -> str:
    """What a run is, in the progress display: its role, method, task and seed."""
    return f"{planned.role} · {planned.model.label} · {planned.task or planned.robot} · seed {planned.seed}"


def _warnings(planned: PlannedRun, record: RunRecord) -> list[str]:
    """What in a finished run's record is not what the experiment asked for."""
    warnings = []
    for fault in record.faults:
        if not fault["success"] or (fault["at_step"] == 0 and fault["answered_at_step"] != 0):
            warnings.append(
                f"{planned.name}: {fault['service']} {fault['request']} answered at step "
                f"{fault['answered_at_step']} ({'ok' if fault['success'] else 'FAILED'}: {fault['message']})"
            )
    if planned.init_from_robot is not None and record.policy_start_step != 0:
        when = (
            f"only from step {record.policy_start_step}"
            if record.policy_start_step is not None
            else "from a step gn_mpc.log does not tell"
        )
        warnings.append(
            f"{planned.name}: the MPC planned on the initial weights {when} although the run sets "
            f"wait_for_weights (see {record.run_dir}/gn_mpc.log)"
        )
    return warnings


def run_experiment(
    config: ExperimentConfig,
    out_dir: Path | str | None = None,
    reuse: Iterable[Path | str] = (),
    console: TextIO | None = None,
    dry_run: bool = False,
    command: str | None = None,
) -> dict[str, Any]:
    """Plan and run every run of ``config``; write ``results.json``, ``table.md`` and the plots.

    Returns the results (what ``results.json`` holds). ``results.json`` is rewritten after each
    run (``status``: ``running``, ``failed``, ``interrupted`` or ``done``), so a stopped experiment
    keeps what it did. Resuming: an ``out_dir`` whose ``results.json`` holds the same experiment (same
    settings and planned runs) is continued: its finished runs are kept and skipped, a run that was
    under way (a run directory without a record) is moved aside to ``<name>.incomplete-N`` and run
    again from its start, never counted; a finished experiment is returned as it is. ``dry_run``: only
    print the plan. ``command``: the command line, recorded with every run.
    """
    console = console if console is not None else sys.stderr
    reuse = list(reuse)
    if reuse and config.kind == "learning_curve":
        raise ExperimentError("learning_curve trains its models from scratch: --reuse is for zero_shot and fine_tuning")
    reused = reused_checkpoints(expand_reuse(path, config.seed) for path in reuse)
    check_against_packages(config)
    runs = plan_runs(config, reused)
    out = Path(out_dir) if out_dir is not None else timestamped(OUTPUT_DIR, f"{config.kind}_")

    def say(text: str) -> None:
        print(f"[experiment] {text}", file=console, flush=True)

    scale = f", scale {config.scale:g}" if config.profile == "scaled" else ""
    models = ", ".join(m.label for m in config.models)
    say(
        f"{config.kind} ({config.profile}{scale}): {len(runs)} run(s) of {sum(r.steps for r in runs)} steps "
        f"in all; models {models}"
    )
    for robot, by_label in reused.items():
        for label, checkpoint in by_label.items():
            say(f"reusing the healthy {robot} {label} model {checkpoint}")
    for index, planned in enumerate(runs, 1):
        say(f"  {index}. {describe_run(planned)}")
    if dry_run:
        return {"experiment": config.kind, "planned_runs": [r.name for r in runs], "status": "dry run"}
    out = out.resolve()
    previous = _previous_results(out, config, runs)
    if previous is not None and previous.get("status") == "done":
        say(f"{out} holds this experiment, done: nothing to run (results.json, table.md)")
        return previous
    out.mkdir(parents=True, exist_ok=True)
    say(f"output: {out}")
    checkpoints: dict[str, dict[str, str]] = {robot: dict(by_label) for robot, by_label in reused.items()}
    records: list[RunRecord] = []
    provenance = {"commit": commit(), "command": command or "", "machine": machine()}
    results: dict[str, Any] = {
        "experiment": config.kind,
        "description": config.description,
        "source": config.source,
        "profile": config.profile,
        "scale": config.scale,
        "settings": config_record(config),
        "planned_runs": [r.name for r in runs],
        "reused_checkpoints": reused,
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "status": "running",
        "runs": [],
        "checkpoints": checkpoints,
        "provenance": provenance,
        "sessions": [],
    }
    wall_before = 0.0
    if previous is not None:
        records = [RunRecord(**record) for record in previous["runs"]]
        for robot, by_label in previous.get("checkpoints", {}).items():
            checkpoints.setdefault(robot, {}).update(by_label)
        results["started"] = previous.get("started", results["started"])
        results["sessions"] = list(previous.get("sessions", []))
        wall_before = float(previous.get("wall_s", 0.0))
        say(f"resuming: {len(records)} of {len(runs)} run(s) already done in {out}")
    results["sessions"].append({"started": time.strftime("%Y-%m-%d %H:%M:%S"), **provenance})
    finished = {record.name for record in records}
    started = time.monotonic()
    todo = [r for r in runs if r.name not in finished]  # this session's runs: what the time left is about
    total_steps = max(1, sum(r.steps for r in todo))

    def write() -> None:
        results["wall_s"] = round(wall_before + time.monotonic() - started, 2)
        results["runs"] = [asdict(r) for r in records]
        (out / "results.json").write_text(json.dumps(json_ready(results), indent=2) + "\n")

    write()
    try:
        for index, planned in enumerate(runs, 1):
            if planned.name in finished:
                say(f"run {index}/{len(runs)}: {planned.name} already done (kept from {out / 'results.json'})")
                continue
            _set_aside_incomplete(out / planned.name, say)
            if planned.init_from_robot is not None and planned.model.label not in checkpoints.get(
                planned.init_from_robot, {}
            ):
                raise ExperimentError(f"run {planned.name}: no healthy {planned.robot} {planned.model.label} model")
            elapsed = time.monotonic() - started
            # rough: half the time goes with the number of runs (start-up, analysis), half with their steps
            position = todo.index(planned)
            done = 0.5 * position / len(todo) + 0.5 * sum(r.steps for r in todo[:position]) / total_steps
            eta = f", about {elapsed * (1 - done) / done / 60:.1f} min left" if done > 0 else ""
            say(f"run {index}/{len(runs)}: {planned.name} [{run_cell(planned)}] ({elapsed / 60:.1f} min so far{eta})")
            # the run's progress display shows the grid too; the time left counts this run's steps as they go
            share = 0.5 / len(todo) + 0.5 * planned.steps / total_steps
            with grid_context(GridState(index, len(runs), run_cell(planned), started, done, share)):
                record = execute_run(planned, config, out, checkpoints, console)
            record = dataclasses.replace(
                record,
                seed=planned.seed,
                provenance={**provenance, "finished": time.strftime("%Y-%m-%d %H:%M:%S")},
            )
            records.append(record)
            if planned.produces_checkpoint and record.checkpoint is None:
                if planned.role == "learn" and not planned.model.is_policy:
                    say(f"WARNING: {planned.name}: no training finished within {planned.steps} steps (no weights)")
                else:
                    raise ExperimentError(
                        f"run {planned.name} finished no training within {planned.steps} steps, so there is no "
                        f"healthy model for the next runs (raise train.steps, lower train.train_every or the epochs)"
                    )
            if planned.produces_checkpoint and record.checkpoint is not None:
                checkpoints.setdefault(planned.robot, {})[planned.model.label] = record.checkpoint
            phases = ", ".join(f"{phase} {seconds:.0f} s" for phase, seconds in record.phase_wall_s.items())
            version = record.weights[-1]["version"] if record.weights else 0
            if record.evaluations:
                last = record.evaluations[-1]
                say(
                    f"run {planned.name} done in {record.wall_s:.0f} s ({phases}): {record.total_steps} samples, "
                    f"last evaluation {format_number(last['mean_return'])} at {last['samples']}"
                )
                write()
                continue
            say(
                f"run {planned.name} done in {record.wall_s:.0f} s ({phases}): {record.total_steps} steps, "
                f"{record.complete_episodes} complete episodes, mean return "
                f"{format_number(record.mean_complete_return)}"
                + ("" if planned.model.is_policy else f", weights v{version}")
            )
            for warning in _warnings(planned, record):
                say(f"WARNING: {warning}")
            write()
    except KeyboardInterrupt:
        results["status"] = "interrupted"
        write()
        raise
    except ExperimentError as error:
        results["status"], results["error"] = "failed", str(error)
        write()
        raise
    results["results"] = experiment_results(config, records, reused)
    table, plots = write_report(config, results["results"], out, len(records), wall_before + time.monotonic() - started)
    results.update(status="done", plots=plots, table="table.md", ended=time.strftime("%Y-%m-%d %H:%M:%S"))
    write()
    print(table.split("![")[0], file=console)
    say(f"done in {results['wall_s'] / 60:.1f} min: {out / 'results.json'}, {out / 'table.md'}, {', '.join(plots)}")
    return json.loads((out / "results.json").read_text())

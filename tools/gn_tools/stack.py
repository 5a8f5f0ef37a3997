"""A whole run in one call: nodes + recorder + fault runner, stop at N steps, analyse. ROS-free.

:func:`run_stack` is what ``scripts/launch`` does and what a demo script composes::

    from gn_tools.stack import run_stack
    result = run_stack("ros2_ws/src/gn_bringup/config/runs/demo.yaml", run_dir="runs/demo",
                       total_steps=30000, schedule="config/faults/cripple_bthigh.yaml")
    print(result.summary["faults"])

Order: the recorder (stage 1: stopped last) and the fault runner / step watcher start first and
are waited for (ready files); then the simulator, and once both tools receive its states (its
lockstep step 0 waits for an action), the other nodes in ``config.nodes`` order. The controller
is told how many subscribers its ``gn_sim/action`` will have (``action_subscribers``: the
simulator and the recorder) and sends no action before they are matched, since discovering a new
process can take DDS seconds; the MPC also waits for the model node's ``gn_sim/state`` subscription
(``state_reader``). So the tools count every control step from the first, the fault
runner's steps match the bag's, and the bag holds every action. The run
ends when the fault runner has seen ``total_steps`` control steps (it exits 0; the bag has a few
more, taken while stopping), on Ctrl-C/SIGTERM, or when any process dies (reported with its log
tail).
Then everything is stopped (SIGTERM, SIGKILL after ``stop_timeout``), the bag closed, and
``<run_dir>/analysis/`` written (summary.json + plots). The run directory holds one log per
process, ``params/<node>.yaml`` (exactly what each node got), ``faults.jsonl`` (each injection
and its answer), ``bag/`` and ``run.json`` (config, commands, outcome, and the wall-clock span of
every phase: ``start`` (processes started, first state received), ``control`` (until the outcome),
``stop`` and ``analysis``; :class:`PhaseTiming`, also in :attr:`StackResult.phases`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from gn_tools.contract import normalize_namespace
from gn_tools.launcher import (
    Launcher,
    Outcome,
    ProcessSpec,
    merged_node_params,
    node_specs,
    tool_command,
    tools_env,
)
from gn_tools.params import Override, parse_override
from gn_tools.paths import RUNS, timestamped
from gn_tools.runconfig import RunConfig, load_run_config
from gn_tools.schedule import Schedule, load_schedule

STATE_TIMEOUT_S = 180.0
"""How long run_stack waits for the tools to get the simulator's first state (start-up on a busy machine)."""
OTHER_STACK_GRACE_S = 3.0
"""How long the first started tool (the recorder; without one, the fault runner), subscribed to this
namespace's ``gn_sim/state``, gets to discover a simulator that is already there before the next
process starts: another run on the same ROS_DOMAIN_ID and namespace, whose states and actions would
mix with this run's. With a recorder the check comes before the fault runner, which sends its
schedule to the first simulator it hears; without one, that may already have happened. Best effort:
DDS discovery usually takes well under a second on localhost, but 1 s was once too short on a 2-core
machine (the refusal test hung); a simulator that is there ends the wait as soon as it is heard."""
BAG_CATCH_UP_S = 10.0
"""How long a finished run waits for the recorder to have the last step's state before stopping the nodes."""
RECORDER = "recorder"
FAULT_RUNNER = "fault_runner"


@dataclass(frozen=True)
class PhaseTiming:
    """The wall-clock span of one phase of a run (system time, seconds since the epoch)."""

    phase: str
    """``start``, ``control``, ``stop`` or ``analysis`` (in that order; a phase not reached is absent)."""
    started: float
    ended: float

    @property
    def wall_s(self) -> float:
        return self.ended - self.started

    def record(self) -> dict[str, Any]:
        """The phase as ``run.json`` holds it."""
        return {"phase": self.phase, "started": self.started, "ended": self.ended, "wall_s": round(self.wall_s, 3)}


@contextmanager
def _timed(phases: list[PhaseTiming], phase: str) -> Iterator[None]:
    """Append the span of the ``with`` body to ``phases``, also when it raises (a run cut short keeps its times)."""
    started = time.time()
    try:
        yield
    finally:
        phases.append(PhaseTiming(phase, started, time.time()))


@dataclass
class StackResult:
    """What :func:`run_stack` did."""

    run_dir: Path
    outcome: Outcome | None
    """Why the run ended (None for a dry run)."""
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    """Exit status of every process (negative: the signal that ended it)."""
    pids: dict[str, int] = field(default_factory=dict)
    """Process id (= process group id) of every process started."""
    bag: Path | None = None
    """The bag directory (None when not recording)."""
    summary: dict[str, Any] | None = None
    """The analysis summary (None when not recorded, not analysed, or the analysis failed)."""
    analysis_error: str | None = None
    phases: list[PhaseTiming] = field(default_factory=list)
    """Wall-clock span of each phase reached (empty for a dry run); also in ``run.json``."""

    @property
    def wall_s(self) -> float:
        """Wall-clock seconds from the first process start to the end of the last phase (0 for a dry run)."""
        return self.phases[-1].ended - self.phases[0].started if self.phases else 0.0

    @property
    def ok(self) -> bool:
        """No process died, and the analysis (if asked for) worked."""
        return (self.outcome is None or self.outcome.ok) and self.analysis_error is None


def _as_config(run_config: RunConfig | Path | str | None) -> RunConfig:
    if run_config is None:
        return RunConfig()
    if isinstance(run_config, RunConfig):
        return run_config
    return load_run_config(run_config)


def first_planned_step_estimate(merged: dict[str, dict[str, Any]]) -> int | None:
    """The earliest global step the controller can plan at (a lower bound), or None without a learned MPC.

    It answers ``random_steps`` states with random actions first; a learned model needs its first weights,
    which come from ``init_weights`` at start or after ``train_every`` transitions (plus the training time).
    """
    mpc = merged.get("gn_mpc")
    if mpc is None:
        return None
    random_steps = int(mpc.get("random_steps", 0))
    if mpc.get("model") == "oracle":
        return random_steps
    model = merged.get("gn_model")
    if model is None or model.get("init_weights"):
        return random_steps
    return max(random_steps, int(model.get("train_every", 0)))


def _data_dir_given(model_params: dict[str, Any], overrides: list[Override]) -> bool:
    """Did the run config, a params file or the command line set the model's data_dir (to continue from
    earlier data), rather than leave the node's default?"""
    from gn_model.config import ModelNodeConfig

    default = ModelNodeConfig.__dataclass_fields__["data_dir"].default
    on_command_line = any(o.name == "data_dir" and o.node in (None, "gn_model") for o in overrides)
    return on_command_line or model_params.get("data_dir", default) != default


def _wait_for_the_bag(launcher: Launcher, run_dir: Path, last_step: int) -> None:
    """Keep the simulator up until the recorder has the last step's state: under load the recorder can
    lag the lockstep loop by a few dozen messages, and what its writer still holds goes with it."""
    try:
        if launcher.wait_for_files([reached_file(run_dir)], BAG_CATCH_UP_S, "the bag") is None:
            reached_file(run_dir).unlink(missing_ok=True)
    except RuntimeError:
        launcher.say(
            f"WARNING: the recorder did not get the state of step {last_step} within {BAG_CATCH_UP_S:g} s; "
            "the analysis will count the steps it lacks as missing"
        )


def _another_simulator(
    launcher: Launcher, run_dir: Path, tools: list[ProcessSpec], namespace: str
) -> Outcome | None:
    """An outcome refusing the run if a tool got ``gn_sim/state`` before this run's simulator started."""
    deadline = time.monotonic() + OTHER_STACK_GRACE_S
    while not any(state_file(run_dir, t.name).exists() for t in tools):
        if time.monotonic() > deadline:
            return None
        time.sleep(0.05)
    topic = f"{normalize_namespace(namespace).rstrip('/')}/gn_sim/state"
    return Outcome(
        "died",
        "gn_sim",
        None,
        f"another simulator already publishes {topic} on ROS_DOMAIN_ID={launcher.domain_id} (another run on "
        "this machine?): its states and actions would mix with this run's, so this run did not start its "
        "nodes; give it a free domain (ROS_DOMAIN_ID=N, or domain_id in the run config) or a namespace",
    )


def state_file(run_dir: Path, tool: str) -> Path:
    """The file a tool writes when it gets its first ``gn_sim/state`` (the fault runner: and has sent its
    whole schedule)."""
    return run_dir / f".{tool}.state"


def reached_file(run_dir: Path) -> Path:
    """The file the recorder writes once the state of the run's last step is in the bag."""
    return run_dir / f".{RECORDER}.reached"


def tool_specs(
    config: RunConfig, run_dir: Path, schedule: Schedule | None, record: bool, echo: tuple[str, ...] = ()
) -> list[ProcessSpec]:
    """Recorder and fault-runner processes for a run (the order they start in)."""
    specs = []
    namespace = normalize_namespace(config.namespace)
    ns_args = ("--namespace", namespace) if namespace != "/" else ()
    env = tools_env()
    if record:
        ready = run_dir / ".recorder.ready"
        ready.unlink(missing_ok=True)
        args = [
            "--output",
            str(run_dir / "bag"),
            "--ready-file",
            str(ready),
            "--state-file",
            str(state_file(run_dir, RECORDER)),
            *ns_args,
        ]
        if config.record_all:
            args.append("--all")
        if config.total_steps is not None:
            reached_file(run_dir).unlink(missing_ok=True)
            args += ["--reached-step", str(config.total_steps), "--reached-file", str(reached_file(run_dir))]
        specs.append(
            ProcessSpec(
                RECORDER,
                tool_command("recorder", *args),
                env,
                on_exit="fail",
                stop_stage=1,
                echo=RECORDER in echo,
                ready_file=ready,
            )
        )
    if schedule is not None and len(schedule) or config.total_steps is not None:
        ready = run_dir / ".fault_runner.ready"
        ready.unlink(missing_ok=True)
        args = [
            "--ready-file",
            str(ready),
            "--state-file",
            str(state_file(run_dir, FAULT_RUNNER)),
            "--log",
            str(run_dir / "faults.jsonl"),
            *ns_args,
        ]
        if schedule is not None and len(schedule):
            args += ["--schedule", schedule.source]
        if config.total_steps is not None:
            args += ["--until-step", str(config.total_steps)]
        on_exit = "finish" if config.total_steps is not None else "ignore"
        specs.append(
            ProcessSpec(FAULT_RUNNER, tool_command("fault", *args), env, on_exit=on_exit, echo=True, ready_file=ready)
        )
    return specs


def run_stack(
    run_config: RunConfig | Path | str | None = None,
    run_dir: Path | str | None = None,
    schedule: Schedule | Path | str | None = None,
    record: bool | None = True,
    total_steps: int | None = None,
    overrides: list[Override] | list[str] = (),  # type: ignore[assignment]
    analyze: bool = True,
    echo: tuple[str, ...] = (),
    dry_run: bool = False,
    console: TextIO | None = None,
    allow_late_faults: bool = False,
) -> StackResult:
    """Start the nodes, the recorder and the fault runner; wait; stop everything; analyse the bag.

    A schedule with faults at or after ``total_steps`` (they would never act) is refused with a
    ValueError unless ``allow_late_faults``.

    Arguments given here override the run config's (``schedule``, ``record``, ``total_steps``;
    ``record=None`` keeps the config's ``record``);
    ``overrides`` are ``[NODE.]name:=value`` strings or :class:`gn_tools.params.Override`.
    ``echo``: process names whose output to show (the fault runner's progress always is).
    """
    console = console if console is not None else sys.stderr
    config = _as_config(run_config)
    changes: dict[str, Any] = {}
    if total_steps is not None:
        changes["total_steps"] = total_steps
    if record is not None:
        changes["record"] = record
    if isinstance(schedule, (str, Path)):
        changes["schedule"] = Path(schedule).resolve()
    if changes:
        config = config.with_changes(**changes)
    if isinstance(schedule, Schedule):
        loaded: Schedule | None = schedule
    else:
        loaded = load_schedule(config.schedule) if config.schedule is not None else None
    if loaded is not None and len(loaded) and not Path(loaded.source).is_file():
        raise ValueError("run_stack needs a schedule that comes from a file (load_schedule) to pass to the runner")
    parsed = [o if isinstance(o, Override) else parse_override(o) for o in overrides]
    merged = merged_node_params(config, parsed)  # every parameter problem before anything is created
    for controller in ("gn_mpc", "gn_policy"):
        if controller not in merged or "action_subscribers" in config.params.get(controller, {}):
            continue
        if not any(o.name == "action_subscribers" and o.node in (None, controller) for o in parsed):
            # The controller's first action waits for the simulator and the recorder: DDS discovery of a
            # new process takes up to seconds, and a fast lockstep run would step without them otherwise.
            expected = int("gn_sim" in merged) + int(bool(config.record))
            parsed.append(Override(controller, "action_subscribers", expected))
    mpc_set = {o.name for o in parsed if o.node in (None, "gn_mpc")} | set(config.params.get("gn_mpc", {}))
    if "gn_mpc" in merged and "gn_model" in merged and "state_reader" not in mpc_set:
        # ... and for the model node's state subscription: its buffer gets the random steps from the first
        # (a controller waiting for the first weights would otherwise wait for a model that saw nothing).
        parsed.append(Override("gn_mpc", "state_reader", "gn_model"))
    if merged.get("gn_mpc", {}).get("model") == "oracle" and "gn_model" in merged:
        # The oracle plans on the true physics: a model node would only train for nothing (CPU).
        print("[launch] the controller plans on the oracle: not starting gn_model", file=console)
        config = config.with_changes(
            nodes=tuple(n for n in config.nodes if n != "gn_model"),
            respawn=tuple(n for n in config.respawn if n != "gn_model"),
        )
        merged.pop("gn_model")
    first_plan = first_planned_step_estimate(merged)
    if loaded is not None and len(loaded) and first_plan is not None and loaded.injections[0].at_step < first_plan:
        first = loaded.injections[0]
        print(
            f"[launch] WARNING: the first fault ({first.describe()} at step {first.at_step}) comes before the "
            f"controller can plan (random actions until at least step {first_plan}); the report will say so and "
            "give it no recovery figure",
            file=console,
        )
    if config.total_steps is not None and "gn_sim" in merged and not merged["gn_sim"].get("step_limit"):
        # The simulator itself stops at total_steps, so the run (and its bag) ends at exactly that step.
        parsed.append(Override("gn_sim", "step_limit", int(config.total_steps)))
    if loaded is not None and config.total_steps is not None:
        late = [i for i in loaded if i.at_step >= config.total_steps]
        if late and not allow_late_faults:
            listing = "; ".join(f"{i.describe()} at step {i.at_step}" for i in late)
            raise ValueError(
                f"{loaded.source}: {len(late)} fault(s) at or after the run's last step {config.total_steps} would "
                f"never act ({listing}); run longer (--steps) or allow it (allow_late_faults)"
            )
    if run_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix="gn_dry_run_")) if dry_run else timestamped(RUNS, "run_")
    run_dir = Path(run_dir)
    if "gn_model" in merged and not _data_dir_given(merged["gn_model"], parsed):
        # Every run learns from its own data: runs never share a buffer unless asked to (data_dir).
        parsed.append(Override("gn_model", "data_dir", str((run_dir / "model").resolve())))
    if config.record and (run_dir / "bag").exists():
        raise FileExistsError(f"{run_dir / 'bag'} exists: use a new run directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    nodes = node_specs(config, run_dir, parsed)
    tools = tool_specs(config, run_dir, loaded, config.record, echo)
    nodes = [dataclasses.replace(s, echo=s.name in echo) for s in nodes]
    record_info: dict[str, Any] = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
        "overrides": [f"{o.node + '.' if o.node else ''}{o.name}:={o.value}" for o in parsed],
        "commands": {s.name: list(s.command) for s in [*tools, *nodes]},
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if dry_run:
        for spec in [*tools, *nodes]:
            print(f"{spec.name}: {' '.join(spec.command)}", file=console)
        for node in config.nodes:
            print(
                f"--- {run_dir / 'params' / (node + '.yaml')}\n{(run_dir / 'params' / (node + '.yaml')).read_text()}",
                file=console,
            )
        return StackResult(run_dir, None)
    launcher = Launcher(run_dir, config.domain_id, config.stop_timeout, console)
    launcher.say(f"run directory {run_dir} (ROS_DOMAIN_ID={launcher.domain_id}); nodes: {', '.join(config.nodes)}")
    outcome: Outcome | None = None
    phases: list[PhaseTiming] = []
    with launcher.signals_handled():  # Ctrl-C/SIGTERM from here on: a clean stop, never a traceback
        try:
            with _timed(phases, "start"):
                for spec in tools:
                    state_file(run_dir, spec.name).unlink(missing_ok=True)
                sim_first = sorted(nodes, key=lambda spec: spec.name != "gn_sim")  # stable: the rest keep their order
                started_tools: list[ProcessSpec] = []
                checked = False
                for index, spec in enumerate([*tools, *sim_first]):
                    if launcher.interrupted or outcome is not None:
                        break
                    if started_tools and not checked and spec.name in (FAULT_RUNNER, "gn_sim"):
                        # Before the fault runner (it sends its schedule at the first state it sees) when the
                        # recorder came first, else before the simulator: is another simulator here already?
                        checked = True
                        outcome = _another_simulator(launcher, run_dir, started_tools, config.namespace)
                        if outcome is not None:
                            break
                    launcher.start(spec)
                    if spec in tools:
                        started_tools.append(spec)
                    if spec.name == "gn_sim" and tools and index < len(tools) + len(sim_first) - 1:
                        # The controller starts only once every tool gets the simulator's states: in lockstep
                        # mode nothing is stepped before, so the fault runner and the bag count every step.
                        launcher.say("waiting until the recorder / fault runner receive gn_sim/state ...")
                        outcome = launcher.wait_for_files(
                            [state_file(run_dir, t.name) for t in tools], STATE_TIMEOUT_S, "the first gn_sim/state"
                        )
                        for tool in tools:  # start-up signals only: no hidden files left in the run directory
                            state_file(run_dir, tool.name).unlink(missing_ok=True)
                            if tool.ready_file is not None:
                                Path(tool.ready_file).unlink(missing_ok=True)
            if outcome is None and launcher.interrupted:
                outcome = Outcome("signal", None, None, "interrupted while starting")
            elif outcome is None:
                with _timed(phases, "control"):
                    outcome = launcher.run()
                if outcome.reason == "finished" and config.record and config.total_steps is not None:
                    _wait_for_the_bag(launcher, run_dir, config.total_steps)
        except RuntimeError as error:
            outcome = Outcome("died", None, None, str(error))
        finally:
            with _timed(phases, "stop"):
                exit_codes = launcher.stop()
    if outcome.reason == "died":
        launcher.say(f"ERROR: {outcome.detail}")
    else:
        launcher.say(f"run ended: {outcome.detail}")
    pids = {r.spec.name: r.process.pid for r in launcher.processes}
    result = StackResult(run_dir, outcome, exit_codes, pids, run_dir / "bag" if config.record else None, phases=phases)
    if result.bag is not None and analyze and (result.bag / "metadata.yaml").exists():
        from gn_tools.analysis import analyze as analyze_bag
        from gn_tools.analysis import report

        try:
            launcher.say("analysing the bag ...")
            with _timed(phases, "analysis"):
                result.summary = analyze_bag(result.bag, run_dir / "analysis", namespace=config.namespace or "/")
            print(report(result.summary), file=console)
            launcher.say(f"analysis in {run_dir / 'analysis'}")
        except Exception as error:  # noqa: BLE001 (the run's data stays; report why the analysis failed)
            result.analysis_error = f"{type(error).__name__}: {error}"
            launcher.say(f"ERROR: analysis failed: {result.analysis_error}")
    elif result.bag is not None and not (result.bag / "metadata.yaml").exists():
        launcher.say(f"WARNING: no readable bag in {result.bag} (see {run_dir / (RECORDER + '.log')})")
    record_info.update(
        ended=time.strftime("%Y-%m-%d %H:%M:%S"),
        outcome={
            "reason": outcome.reason,
            "process": outcome.process,
            "returncode": outcome.returncode,
            "detail": outcome.detail,
        },
        exit_codes=exit_codes,
        respawns=launcher.respawns,
        analysis_error=result.analysis_error,
        phases=[p.record() for p in phases],
        wall_s=round(result.wall_s, 3),
    )
    (run_dir / "run.json").write_text(json.dumps(record_info, indent=2, default=str) + "\n")
    return result

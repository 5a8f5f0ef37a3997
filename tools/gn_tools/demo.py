"""The adaptation demo (``scripts/demo``): learn online, get crippled, recover; record and analyse.

Half-cheetah by default: uniform random actions first (the paper's first iteration), the model
node retraining its GN every ``--train-every`` transitions on the aggregated buffer, the MPC
planning on the newest weights, and one joint crippled at ``--fault-at``. Everything is
recorded to ``runs/<time>/bag`` (MCAP) and analysed into ``runs/<time>/analysis`` (summary.json
and plots); ``runs/<time>/report.md`` puts the numbers and pictures on one page, with a rendered
clip around each fault (``runs/<time>/clips``: GIF, MP4 and a poster PNG, by ``scripts/render``).

The defaults finish in about 15 minutes on 2 cores; scale up with the flags, e.g.
``scripts/demo --steps 40000 --fault-at 20000 --candidates 1000 --horizon 15``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# Only the standard library up here: `scripts/demo --help` answers before any set-up, without the
# workspace or the venv. The stack, the analysis and YAML are imported where the demo uses them.

DEFAULT_FAULT_JOINT = {"half_cheetah": "bthigh", "ant": "hip_1"}
MAX_CLIPS = 6
"""Clips rendered at most (the first faults); a long schedule would otherwise spend more time rendering than running."""
POSTER_DELAY = 20
"""The poster shows the step this many control steps (1 s) after the fault: its effect, the fault in the overlay."""
CLIP_TIMEOUT_S = 600.0
"""Wall seconds one clip may take before the demo gives up on it (rendering is about 10 frames per second on CPU)."""


@dataclass
class Clip:
    """The rendering around one fault, or why there is none."""

    event: dict
    """The fault event of the analysis summary."""
    first_step: int
    last_step: int
    gif: Path | None = None
    mp4: Path | None = None
    poster: Path | None = None
    error: str | None = None
    """Why the clip is missing (the render failed or timed out); None when it was written."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="scripts/demo",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,  # the defaults here are the demo's one source
        epilog="scripts/demo sets everything up first (scripts/setup). While it runs: a progress bar (plain lines "
        "when stdout is not a terminal), each node's log in the run directory; `scripts/monitor` in another shell "
        "shows every node live.",
    )
    parser.add_argument("--robot", default="half_cheetah", choices=("half_cheetah", "ant"), help="the robot")
    parser.add_argument("--architecture", default="gn", choices=("gn", "mlp"), help="learned model")
    parser.add_argument("--preset", default="", help="model preset ('' = the architecture's best)")
    parser.add_argument("--planner", default="cem", choices=("random_shooting", "cem", "mppi"), help="the planner")
    parser.add_argument("--model", default="learned", choices=("learned", "oracle"), help="what the MPC plans on")
    parser.add_argument("--steps", type=int, default=14000, help="control steps of the whole run")
    parser.add_argument("--random-steps", type=int, default=8000, help="uniform random actions first")
    parser.add_argument("--fault-at", type=int, default=11000, help="global step of the crippling")
    parser.add_argument("--joint", help="joint to cripple (bthigh for half_cheetah, hip_1 for ant)")
    parser.add_argument("--strength", type=float, default=0.0, help="its strength after the fault (0: no torque)")
    parser.add_argument("--schedule", type=Path, help="a fault schedule YAML instead of --fault-at/--joint")
    parser.add_argument("--candidates", type=int, default=200, help="K sequences per CEM iteration")
    parser.add_argument("--horizon", type=int, default=10, help="H planning steps")
    parser.add_argument("--iterations", type=int, default=2, help="CEM/MPPI iterations per plan")
    parser.add_argument("--train-every", type=int, default=1000, help="new transitions between retrainings")
    parser.add_argument("--epochs", type=int, default=15, help="epochs per retraining")
    parser.add_argument(
        "--gradient-steps",
        type=int,
        default=0,
        help="> 0: every retraining is this many batches from the current weights instead of --epochs passes",
    )
    parser.add_argument(
        "--recent-fraction",
        type=float,
        default=0.0,
        help="with --gradient-steps: share of each batch from the transitions since the last retraining "
        "(0.5 adapted fastest to a live fault in a replay: docs/results/training/README.md)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulator, the model and the planner")
    parser.add_argument(
        "--window", type=int, default=250, help="steps of the moving return window (scaled to a 1000-step episode)"
    )
    parser.add_argument("--run-dir", type=Path, help="where everything goes (None: runs/demo_<time>)")
    parser.add_argument("--clip-before", type=int, default=60, help="steps of each fault clip before the fault (3 s)")
    parser.add_argument("--clip-after", type=int, default=140, help="steps of each fault clip after the fault (7 s)")
    parser.add_argument("--no-clips", action="store_true", help="render no clips for the report")
    args = parser.parse_args(argv)
    if not 0 < args.random_steps < args.steps:
        parser.error("--random-steps must be between 0 and --steps")
    if args.schedule is None and not 0 < args.fault_at < args.steps:
        parser.error("--fault-at must be inside the run (0 < fault-at < steps)")
    if args.gradient_steps < 0 or not 0.0 <= args.recent_fraction < 1.0:
        parser.error("--gradient-steps must be >= 0 and --recent-fraction in [0, 1)")
    if args.recent_fraction > 0 and args.gradient_steps == 0:
        parser.error("--recent-fraction needs --gradient-steps > 0 (the epoch schedule draws every transition once)")
    return args


def write_schedule(args: argparse.Namespace, run_dir: Path) -> Path:
    import yaml

    if args.schedule is not None:
        return args.schedule.resolve()
    joint = args.joint or DEFAULT_FAULT_JOINT[args.robot]
    schedule = [
        {
            "at_step": args.fault_at,
            "service": "cripple_joint",
            "request": {"joint": joint, "strength": args.strength},
            "note": f"{joint} to strength {args.strength:g}",
        }
    ]
    path = run_dir / "schedule.yaml"
    path.write_text(yaml.safe_dump(schedule, sort_keys=False))
    return path


def overrides(args: argparse.Namespace, run_dir: Path) -> list[str]:
    return [
        f"sim.robot:={args.robot}",
        f"sim.seed:={args.seed}",
        f"model.architecture:={args.architecture}",
        f"model.preset:={args.preset}",
        f"model.data_dir:={run_dir / 'model'}",
        f"model.train_every:={args.train_every}",
        f"model.epochs_per_update:={args.epochs}",
        f"model.gradient_steps_per_update:={args.gradient_steps}",
        f"model.recent_fraction:={args.recent_fraction}",
        f"model.seed:={args.seed}",
        f"mpc.planner:={args.planner}",
        f"mpc.model:={args.model}",
        f"mpc.candidates:={args.candidates}",
        f"mpc.horizon:={args.horizon}",
        f"mpc.iterations:={args.iterations}",
        f"mpc.random_steps:={args.random_steps}",
        f"mpc.seed:={args.seed}",
    ]


def render_clips(bag: Path, run_dir: Path, summary: dict, before: int, after: int) -> list[Clip]:
    """A clip around each fault onset (``scripts/render`` in its own process: a crash or a missing OpenGL
    library costs the clip, never the demo)."""
    onsets = [event for event in summary.get("faults", []) if event.get("kind") == "onset"][:MAX_CLIPS]
    last = int(summary.get("total_steps") or 0)
    clips = []
    for number, event in enumerate(onsets, start=1):
        step = int(event["global_step"])
        clip = Clip(event, max(0, step - before), min(last, step + after) if last else step + after)
        out = run_dir / "clips" / f"fault_{number}_step_{step}.mp4"
        command = [
            sys.executable,
            "-m",
            "gn_tools.render",
            str(bag),
            "--from",
            str(clip.first_step),
            "--to",
            str(clip.last_step),
            "--out",
            str(out),
            "--poster-step",
            str(min(step + POSTER_DELAY, clip.last_step)),
        ]
        print(f"[demo] rendering fault {number} (steps {clip.first_step}-{clip.last_step})", flush=True)
        tools = str(Path(__file__).resolve().parents[1])  # gn_tools for the child, however the demo was started
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (tools, os.environ.get("PYTHONPATH")) if p))
        try:
            done = subprocess.run(command, capture_output=True, text=True, timeout=CLIP_TIMEOUT_S, env=env)
        except subprocess.TimeoutExpired:
            clip.error = f"rendering took more than {CLIP_TIMEOUT_S:.0f} s"
        except OSError as error:
            clip.error = f"could not start the renderer: {error}"
        else:
            if done.returncode != 0:
                lines = (done.stderr or done.stdout).strip().splitlines()
                clip.error = lines[-1] if lines else f"the renderer exited with status {done.returncode}"
            else:
                try:
                    result = json.loads(done.stdout.strip().splitlines()[-1])
                except (IndexError, ValueError):
                    clip.error = "the renderer printed no result"
                else:
                    clip.mp4 = Path(result["mp4"]) if result.get("mp4") else None
                    clip.gif = Path(result["gif"]) if result.get("gif") else None
                    clip.poster = Path(result["poster"]) if result.get("poster") else None
                    frames, speed = result.get("frames"), result.get("frames_per_second", 0.0)
                    print(f"[demo] {frames} frames at {speed:.1f} frames/s -> {out.parent}", flush=True)
        if clip.error:
            print(f"[demo] no clip for fault {number}: {clip.error}", file=sys.stderr, flush=True)
        clips.append(clip)
    return clips


def write_report(
    run_dir: Path, args: argparse.Namespace, summary: dict, seconds: float, clips: list[Clip] | None = None
) -> Path:
    from gn_robot.robots import CONTROL_DT

    phases = summary.get("phases", {})
    lines = [
        f"# gn-adapt demo: {args.robot}, {args.architecture} model, {args.planner} planner",
        "",
        f"{summary.get('total_steps')} control steps in {seconds / 60:.1f} min (asked: {args.steps}, "
        f"{args.random_steps} random steps first).",
        "",
        f"Phases: random actions until step {_fmt_step(phases.get('planned_from_step'))}, first weights at step "
        f"{_fmt_step(phases.get('first_weights_step'))}, planned from step {_fmt_step(phases.get('planned_from_step'))}"
        " (shaded grey in the plots).",
        "",
        "| fault | at step | return before | lowest after | steps to 80 % |",
        "|---|---|---|---|---|",
    ]
    for event in summary.get("faults", []):
        recovered = event.get("steps_to_recover") if event.get("status") == "recovered" else event.get("status", "-")
        lines.append(
            f"| {'; '.join(event.get('changes', []))} | {event.get('global_step')} | "
            f"{_fmt(event.get('pre_fault_return'))} | {_fmt(event.get('lowest_return_after'))} | {recovered} |"
        )
    plots = [Path(p).name for p in summary.get("plots", [])]
    reward_plot = "reward.png" if "reward.png" in plots else (plots[0] if plots else None)
    for number, clip in enumerate(clips or [], start=1):
        changes = "; ".join(clip.event.get("changes", [])) or "fault"
        lines += ["", f"## Fault {number}: {changes} at step {clip.event.get('global_step')}", ""]
        if clip.error is not None:
            lines.append(f"No clip: {clip.error}.")
            continue
        seconds_shown = (clip.last_step - clip.first_step) * CONTROL_DT
        lines += [
            f"Steps {clip.first_step} to {clip.last_step} ({seconds_shown:.0f} s of sim time), "
            "rendered from the bag; the overlay shows the global step, the reward and the faults in force.",
            "",
            "| reward | clip |",
            "|---|---|",
            f"| {f'![reward](analysis/{reward_plot})' if reward_plot else '-'} | "
            f"{f'![fault {number}](clips/{clip.gif.name})' if clip.gif else '-'} |",
            "",
        ]
        if clip.poster is not None:
            lines.append(f"![fault {number}, 1 s after it](clips/{clip.poster.name})")
        if clip.mp4 is not None:
            lines += ["", f"Full resolution: [clips/{clip.mp4.name}](clips/{clip.mp4.name})"]
    lines += ["", *[f"![{Path(p).stem}](analysis/{Path(p).name})" for p in summary.get("plots", [])], ""]
    lines += ["## Definitions", "", *(f"- **{k}**: {v}" for k, v in summary.get("definitions", {}).items()), ""]
    for warning in summary.get("warnings", []):
        lines += [f"WARNING: {warning}", ""]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def _fmt_step(value: object) -> str:
    return "never" if value is None else str(value)


def _fmt(value: object) -> str:
    return f"{value:.1f}" if isinstance(value, (int, float)) else str(value if value is not None else "-")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from gn_tools.analysis import analyze
    from gn_tools.analysis import report as analysis_report
    from gn_tools.paths import RUN_CONFIGS, RUNS, timestamped
    from gn_tools.stack import run_stack

    run_dir = (args.run_dir or timestamped(RUNS, "demo_")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    schedule = write_schedule(args, run_dir)
    print(f"[demo] run directory: {run_dir}", flush=True)
    print(
        f"[demo] {args.robot}: {args.steps} steps, {args.random_steps} random, {args.architecture} retrained every "
        f"{args.train_every}, {args.planner} K={args.candidates} H={args.horizon}, faults from {schedule.name}",
        flush=True,
    )
    started = time.monotonic()
    result = run_stack(
        RUN_CONFIGS / "demo.yaml",
        run_dir,
        schedule=schedule,
        record=True,
        total_steps=args.steps,
        overrides=overrides(args, run_dir),
        analyze=False,
    )
    seconds = time.monotonic() - started
    if not result.ok or result.bag is None:
        print(f"[demo] FAILED: {result.outcome} (logs in {run_dir})", file=sys.stderr)
        return 1
    print(f"[demo] analysing {result.bag} (return window {args.window} steps)", flush=True)
    summary = analyze(result.bag, run_dir / "analysis", window=args.window)
    print(analysis_report(summary))
    clips = [] if args.no_clips else render_clips(result.bag, run_dir, summary, args.clip_before, args.clip_after)
    report = write_report(run_dir, args, summary, seconds, clips)
    print(report.read_text().split("\n## ")[0].split("![")[0])  # the numbers; the pictures are in the file
    print(f"[demo] done in {seconds / 60:.1f} min. Report: {report}")
    print(f"[demo] plots and summary.json: {run_dir / 'analysis'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The whole online loop through the real stack, measured (a benchmark, needs ROS).

The paper's protocol on the real nodes: uniform random actions for the first ``--random-steps``
control steps (its first iteration), then the MPC planning on the newest weights while the model
node aggregates every transition and retrains every ``--train-every`` of them. The stack is
``scripts/demo``'s (``gn_bringup/config/runs/demo.yaml``: half-cheetah, the GN model, CEM; change
anything with ``--set NODE.NAME:=VALUE``), run in lockstep for ``--samples`` control steps and
recorded. From the bag it reports:

- samples (control steps) per second of each phase, from the states' receive times, and the wall
  time of the run; the planned phase (from the controller's ``planned_from_step``: it waits for the
  first weights after the random phase, ``wait_for_weights``) includes the waits for retraining; its
  rate projected to 100k samples (a projection, said so);
- the controller's plan time (its ``plan_ms_p50``/``plan_ms_p99`` diagnostics over the planned phase);
- CPU seconds of every node (their ``process_cpu_s`` diagnostics): the planner/trainer split;
- retraining: how many, and their total wall time (``training_s_total``);
- the return curve: the sum of rewards over each 1000 control steps (``global_step``).

Writes ``<run-dir>/bench_loop.json`` and prints a table. Small defaults (a few minutes); the
issue's target is ``--samples 100000``.
Run: ``scripts/bench_loop [--samples 3000] [--random-steps 1000] [--set mpc.candidates:=1000]``; plot the runs'
return curves: ``scripts/bench_loop --plot OUT.png RUN/bench_loop.json[:LABEL] ...``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

from gn_tools.jsonio import dumps
from gn_tools.paths import REPO, RUNS, timestamped

DEMO_CONFIG = REPO / "ros2_ws/src/gn_bringup/config/runs/demo.yaml"
CURVE_WINDOW = 1000
"""Control steps per point of the return curve (one half-cheetah episode)."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="scripts/bench_loop",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--config", type=Path, default=DEMO_CONFIG, help="run config of the stack")
    parser.add_argument("--samples", type=int, default=3000, help="control steps of the whole run")
    parser.add_argument("--random-steps", type=int, default=1000, help="uniform random actions first")
    parser.add_argument("--train-every", type=int, default=1000, help="new transitions between retrainings")
    parser.add_argument("--epochs", type=int, default=15, help="epochs per retraining (the demo's)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="NODE.NAME:=VALUE", help="any node parameter (repeatable)"
    )
    parser.add_argument("--run-dir", type=Path, help="where the run goes (default runs/bench_loop_<time>)")
    parser.add_argument(
        "--plot",
        nargs="+",
        metavar="ARG",
        help="only plot: OUT.png then bench_loop.json files, each as PATH or PATH:LABEL (return curves, one figure)",
    )
    args = parser.parse_args(argv)
    if args.plot is not None:
        if len(args.plot) < 2 or not args.plot[0].endswith(".png"):
            parser.error("--plot needs OUT.png and at least one bench_loop.json")
        return args
    if args.samples < 2 or not 0 <= args.random_steps < args.samples:
        parser.error("need --samples >= 2 and 0 <= --random-steps < --samples")
    if args.train_every < 1 or args.epochs < 0:
        parser.error("need --train-every >= 1 and --epochs >= 0")
    return args


def _rate(points: list[tuple[int, int]]) -> float | None:
    """Control steps per second between the first and the last (receive time ns, global step)."""
    if len(points) < 2 or points[-1][0] <= points[0][0]:
        return None
    return (points[-1][1] - points[0][1]) / ((points[-1][0] - points[0][0]) / 1e9)


def _float(value: str | None) -> float:
    try:
        return float(value) if value is not None else math.nan
    except ValueError:
        return math.nan


def loop_metrics(data: Any, random_steps: int) -> dict[str, Any]:
    """The benchmark's figures from a :class:`gn_tools.analysis.records.BagData` of one run."""
    stepped = sorted(((s.t, s.global_step, s.reward) for s in data.states if s.step >= 1), key=lambda record: record[1])
    firsts: dict[int, tuple[int, int, float]] = {}
    for record in stepped:  # a state may be recorded twice (a repeat while waiting): keep its first receipt
        firsts.setdefault(record[1], record)
    states = sorted(firsts.values(), key=lambda record: record[1])
    # the planned phase starts at the first state the controller answered with a plan (its diagnostics);
    # before it every action was random (or the lockstep simulator waited for the first weights)
    planned_from = [_float(r.values.get("planned_from_step")) for r in data.diagnostics if r.hardware_id == "gn_mpc"]
    started = [int(p) for p in planned_from if math.isfinite(p) and p >= 0]
    planned_from_step = min(started) if started else None
    boundary = planned_from_step if planned_from_step is not None else math.inf
    random_phase = [(t, g) for t, g, _ in states if g <= min(random_steps, boundary)]
    planned_phase = [(t, g) for t, g, _ in states if g > boundary]
    planned_rate = _rate(planned_phase)
    curve: dict[int, float] = {}
    for _, global_step, reward in states:
        window = (global_step - 1) // CURVE_WINDOW
        curve[window] = curve.get(window, 0.0) + reward
    start_planned_ns = planned_phase[0][0] if planned_phase else math.inf
    by_node: dict[str, list[tuple[int, dict]]] = {}
    for record in data.diagnostics:
        by_node.setdefault(record.hardware_id, []).append((record.t, dict(record.values)))
    cpu = {node: _float(reports[-1][1].get("process_cpu_s")) for node, reports in by_node.items()}
    planned_reports = [values for t, values in by_node.get("gn_mpc", []) if t >= start_planned_ns]
    planned_reports = [v for v in planned_reports if v.get("mode") == "mpc"]
    p50s = [x for x in (_float(v.get("plan_ms_p50")) for v in planned_reports) if math.isfinite(x)]
    p99s = [x for x in (_float(v.get("plan_ms_p99")) for v in planned_reports) if math.isfinite(x)]
    model_reports = by_node.get("gn_model", [])
    wall_s = (states[-1][0] - states[0][0]) / 1e9 if len(states) > 1 else math.nan
    return {
        "samples": len(states),
        "planned_from_step": planned_from_step,
        "last_global_step": states[-1][1] if states else 0,
        "wall_s": round(wall_s, 2),
        "samples_per_s": {
            "random": _round(_rate(random_phase)),
            "planned": _round(planned_rate),
            "whole": _round(_rate([(t, g) for t, g, _ in states])),
        },
        "projected_100k_wall_min": _round(100_000 / planned_rate / 60.0 if planned_rate else None),
        "plan_ms": {
            "p50_median": _round(statistics.median(p50s) if p50s else None),
            "p99_max": _round(max(p99s) if p99s else None),
            "reports": len(p50s),
        },
        "cpu_s": {node: _round(value) for node, value in sorted(cpu.items())},
        "retrainings": len(data.weights),
        "training_s_total": _round(_float(model_reports[-1][1].get("training_s_total")) if model_reports else None),
        "return_per_1000_steps": [
            {"steps": (window + 1) * CURVE_WINDOW, "return": round(total, 2)} for window, total in sorted(curve.items())
        ],
    }


def _round(value: float | None, digits: int = 2) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, digits)


def table(metrics: dict[str, Any]) -> str:
    rates, plan, cpu = metrics["samples_per_s"], metrics["plan_ms"], metrics["cpu_s"]
    total_cpu = sum(v for v in cpu.values() if v is not None) or math.nan
    lines = [
        f"samples {metrics['samples']} in {metrics['wall_s']} s of wall time; planning from global step "
        f"{metrics['planned_from_step']}",
        f"samples/s: random {rates['random']}, planned {rates['planned']}, whole run {rates['whole']}",
        f"100k samples at the planned rate (projected): {metrics['projected_100k_wall_min']} min",
        f"plan ms: p50 {plan['p50_median']} (median of {plan['reports']} reports), p99 {plan['p99_max']} (max)",
        "CPU s: "
        + ", ".join(f"{node} {value} ({100 * (value or 0) / total_cpu:.0f} %)" for node, value in cpu.items()),
        f"retrainings {metrics['retrainings']}, {metrics['training_s_total']} s of training wall time",
        "return per 1000 steps: "
        + ", ".join(f"{p['steps']}: {p['return']:.0f}" for p in metrics["return_per_1000_steps"]),
    ]
    return "\n".join(lines)


def plot_curves(out: Path, runs: list[str]) -> None:
    """One PNG of the return curves of ``runs`` (``PATH[:LABEL]`` of bench_loop.json files), wall time in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6.4, 3.6), dpi=100)
    random_steps = set()
    for run in runs:
        path, _, label = run.partition(":")
        metrics = json.loads(Path(path).read_text())
        curve = metrics["return_per_1000_steps"]
        if not curve:
            raise ValueError(f"{path} has no return curve")
        label = label or Path(path).parent.name
        steps = [point["steps"] / 1000 for point in curve]
        axes.plot(steps, [point["return"] for point in curve], label=f"{label} ({metrics['wall_s'] / 60:.1f} min)")
        random_steps.add(metrics["random_steps"])
    for steps in random_steps:  # where planning starts
        axes.axvline(steps / 1000, color="grey", linewidth=0.8, linestyle=":")
    axes.set_xlabel("samples (control steps), thousands")
    axes.set_ylabel(f"return per {CURVE_WINDOW} steps")
    axes.set_title("online loop through the real stack (bench_loop)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.plot is not None:
        plot_curves(Path(args.plot[0]), args.plot[1:])
        print(f"[bench_loop] {args.plot[0]}", file=sys.stderr)
        return 0
    from gn_tools.analysis import read_bag
    from gn_tools.stack import run_stack

    run_dir = args.run_dir or timestamped(RUNS, "bench_loop_")
    overrides = [
        f"mpc.random_steps:={args.random_steps}",
        "mpc.wait_for_weights:=true",  # the paper's protocol: plan from the first trained model on, never random after
        f"model.train_every:={args.train_every}",
        f"model.epochs_per_update:={args.epochs}",
        *args.set,
    ]
    result = run_stack(args.config, run_dir, total_steps=args.samples, overrides=overrides, analyze=False)
    if result.bag is None or not result.outcome or not result.outcome.ok:
        print(
            f"[bench_loop] the run failed: {result.outcome.detail if result.outcome else 'no outcome'}", file=sys.stderr
        )
        return 1
    metrics = loop_metrics(read_bag(result.bag), args.random_steps)
    record = {
        "config": str(args.config),
        "overrides": overrides,
        "samples_asked": args.samples,
        "random_steps": args.random_steps,
        "phases": [p.record() for p in result.phases],
        **metrics,
    }
    (Path(run_dir) / "bench_loop.json").write_text(dumps(record, indent=2) + "\n")
    print(table(metrics))
    print(f"[bench_loop] {Path(run_dir) / 'bench_loop.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

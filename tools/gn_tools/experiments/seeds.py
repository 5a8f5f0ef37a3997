"""An experiment over several seeds: one complete single-seed experiment per seed, then the numbers across them.

:func:`run_seeds` runs the experiment once per seed in ``<out>/seed_<s>/`` (each resumable on its own,
see :func:`gn_tools.experiments.run.run_experiment`), one after the other here or as tasks of a Ray
cluster (:mod:`gn_tools.experiments.dispatch`), and writes ``<out>/results.json`` (``status``,
``seeds``, ``per_seed`` directories, ``aggregate``), ``<out>/table.md`` and the plots with seed bands.

Statistics (:func:`mean_interval`): every seed gives one number per cell (its mean over the cell's
complete episodes, as the single-seed report defines it); the cell reports the mean over seeds and a
95 % confidence interval of that mean, Student's t with n - 1 degrees of freedom (t * sd / sqrt(n)),
and n (seeds with a value). One seed has no interval.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from gn_tools.experiments.config import ExperimentConfig
from gn_tools.experiments.plan import expand_reuse
from gn_tools.experiments.report import (
    _pyplot,
    bound_lines,
    bounds_table,
    config_record,
    fault_lines,
    format_number,
    json_ready,
    save_figure,
    task_bars,
)
from gn_tools.experiments.schema import ExperimentError
from gn_tools.provenance import commit, machine

T_975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131)
"""Two-sided 95 % quantiles of Student's t for 1 .. 15 degrees of freedom (beyond: 2.0 down to 1.96)."""


def t_quantile(degrees: int) -> float:
    """The 0.975 quantile of Student's t with ``degrees`` (>= 1) degrees of freedom."""
    if degrees < 1:
        raise ValueError("need at least 1 degree of freedom")
    if degrees <= len(T_975):
        return T_975[degrees - 1]
    return 1.96 + 2.4 / degrees  # within 0.005 of the exact value from 16 on


def mean_interval(values: Iterable[float | None]) -> dict[str, Any]:
    """Mean over seeds, half-width of its 95 % interval (None below 2 values), n and the values."""
    present = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not present:
        return {"mean": None, "ci95": None, "n": 0, "values": []}
    mean = sum(present) / len(present)
    if len(present) < 2:
        return {"mean": mean, "ci95": None, "n": 1, "values": present}
    sd = math.sqrt(sum((v - mean) ** 2 for v in present) / (len(present) - 1))
    return {
        "mean": mean,
        "ci95": t_quantile(len(present) - 1) * sd / math.sqrt(len(present)),
        "n": len(present),
        "values": present,
    }


def seed_config(config: ExperimentConfig, seed: int) -> ExperimentConfig:
    """The single-seed experiment of one seed."""
    return dataclasses.replace(config, seed=seed, seeds=())


def seed_dir(out: Path, seed: int) -> Path:
    return out / f"seed_{seed}"


# --- aggregation ---------------------------------------------------------------------------
def _curve_rows(per_seed: Mapping[int, Mapping[str, Any]], pick: Callable[[Mapping[str, Any]], Any]) -> list[dict]:
    """Per checkpoint: the seeds' binned mean returns -> mean and interval."""
    curves = {seed: pick(results) for seed, results in per_seed.items()}
    curves = {seed: curve for seed, curve in curves.items() if curve is not None}
    if not curves:
        return []
    first = next(iter(curves.values()))
    rows = []
    for index, row in enumerate(first["rows"]):
        values = {seed: curve["rows"][index]["mean_return"] for seed, curve in curves.items()}
        rows.append({"samples": row["samples"], **mean_interval(values.values()), "by_seed": values})
    return rows


def aggregate(config: ExperimentConfig, per_seed: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    """The numbers across seeds from each seed's ``results.json`` ``results`` (see the module docstring);
    with bound methods also ``bounds``: per cell and method, the seeds' mean returns -> mean and interval."""
    aggregated = _aggregate_models(config, per_seed)
    if config.bounds.methods:
        aggregated["bounds"] = {
            cell: {
                method: {
                    **mean_interval(r["bounds"][cell][method]["mean_return"] for r in per_seed.values()),
                    "by_seed": {seed: r["bounds"][cell][method]["mean_return"] for seed, r in per_seed.items()},
                }
                for method in config.bounds.methods
            }
            for cell, _, _ in config.bound_cells()
        }
    return aggregated


def _aggregate_models(config: ExperimentConfig, per_seed: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    labels = [m.label for m in config.models]
    if config.kind == "learning_curve":
        return {
            "curves": {
                label: {"rows": _curve_rows(per_seed, lambda r, label=label: r["curves"].get(label))}
                for label in labels
            }
        }
    if config.kind == "zero_shot":
        transfer: dict[str, Any] = {}
        for task in config.tasks:
            transfer[task.name] = {}
            for label in labels:
                entries = {seed: r["transfer"][task.name][label] for seed, r in per_seed.items()}
                cell = mean_interval(e["mean_return"] for e in entries.values())
                faults = {seed: e["recovery"] for seed, e in entries.items() if e.get("recovery")}
                if faults:  # a live fault on a frozen model or policy
                    cell["recovery"] = recovery_across_seeds(faults)
                errors = [e["model_error"] for e in entries.values() if e.get("model_error")]
                if errors:  # a frozen model's prediction error on its own run's transitions
                    cell["model_error"] = {
                        "horizon": errors[0]["horizon"],
                        "one_step_norm": mean_interval(e["one_step_norm"] for e in errors),
                        "horizon_norm": mean_interval(e["horizon_norm"] for e in errors),
                    }
                transfer[task.name][label] = cell
        return {"transfer": transfer}
    curves: dict[str, Any] = {}
    for task in config.tasks:
        curves[task.name] = {}
        for label in labels:
            entry = {}
            for key in ("fine_tuned", "scratch"):
                rows = _curve_rows(per_seed, lambda r, k=key, label=label, t=task.name: r["curves"][t][label].get(k))
                if rows:
                    entry[key] = {"rows": rows}
                    faults = {
                        seed: r["curves"][task.name][label][key]["recovery"]
                        for seed, r in per_seed.items()
                        if (r["curves"][task.name][label].get(key) or {}).get("recovery")
                    }
                    if faults:
                        entry[key]["recovery"] = recovery_across_seeds(faults)
            curves[task.name][label] = entry
    return {"curves": curves}


def recovery_across_seeds(faults: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    """A live fault's figures over seeds: pre-fault and lowest return (mean, interval), steps to recover
    over the seeds that recovered, and how many did (a seed that did not has no step count to average)."""
    recovered = {seed: f for seed, f in faults.items() if f.get("recovered")}
    return {
        "fault_step": sorted({f["global_step"] for f in faults.values()}),
        "pre_fault_return": mean_interval(f["pre_fault_return"] for f in faults.values()),
        "lowest_return_after": mean_interval(f["lowest_return_after"] for f in faults.values()),
        "steps_to_recover": mean_interval(f["steps_to_recover"] for f in recovered.values()),
        "recovered": len(recovered),
        "seeds": len(faults),
        "by_seed": {
            seed: {k: f.get(k) for k in ("pre_fault_return", "lowest_return_after", "steps_to_recover")}
            for seed, f in faults.items()
        },
    }


# --- report --------------------------------------------------------------------------------
def _cell(stats: Mapping[str, Any], digits: int = 1) -> str:
    if stats["mean"] is None:
        return "-"
    interval = f" ± {format_number(stats['ci95'], digits)}" if stats["ci95"] is not None else ""
    return f"{format_number(stats['mean'], digits)}{interval} ({stats['n']})"


def table_markdown(config: ExperimentConfig, aggregated: Mapping[str, Any], header: Sequence[str]) -> str:
    lines = [
        *header,
        "",
        "Each cell: mean over seeds ± half-width of the 95 % confidence interval (seeds with a value).",
        "",
    ]
    labels = [m.label for m in config.models]
    if not labels:
        pass  # bounds only (their table follows)
    elif config.kind == "learning_curve":
        curves = aggregated["curves"]
        lines += [
            f"Episode return at sample checkpoints, {config.robot}:",
            "",
            "| samples | " + " | ".join(labels) + " |",
            "|---:|" + "---:|" * len(labels),
        ]
        for index, row in enumerate(curves[labels[0]]["rows"]):
            lines.append(
                f"| {row['samples']} | " + " | ".join(_cell(curves[lb]["rows"][index]) for lb in labels) + " |"
            )
    elif config.kind == "zero_shot":
        lines += [
            "Zero-shot return of the frozen healthy model or policy:",
            "",
            "| task | robot | " + " | ".join(labels) + " |",
            "|---|---|" + "---:|" * len(labels),
        ]
        for task in config.tasks:
            cells = [_cell(aggregated["transfer"][task.name][label]) for label in labels]
            lines.append(f"| {task.name} | {task.robot} | " + " | ".join(cells) + " |")
        errors = [
            (task, label)
            for task in config.tasks
            for label in labels
            if "model_error" in aggregated["transfer"][task.name][label]
        ]
        if errors:
            horizon = aggregated["transfer"][errors[0][0].name][errors[0][1]]["model_error"]["horizon"]
            lines += [
                "",
                f"The frozen model's prediction error on its run's own transitions (normalised MSE; 1 step, "
                f"then {horizon} steps open loop):",
                "",
                "| task | " + " | ".join(f"{label} 1-step | {label} {horizon}-step" for label in labels) + " |",
                "|---|" + "---:|---:|" * len(labels),
            ]
            for task in config.tasks:
                cells = []
                for label in labels:
                    error = aggregated["transfer"][task.name][label].get("model_error")
                    cells += (
                        [_cell(error["one_step_norm"], 3), _cell(error["horizon_norm"], 3)] if error else ["-", "-"]
                    )
                lines.append(f"| {task.name} | " + " | ".join(cells) + " |")
        for task in config.tasks:  # a fault during a frozen run: nothing retrains, the recovery is the method's own
            lines += _recovery_table(
                task.name,
                [
                    (f"{label} frozen", aggregated["transfer"][task.name][label]["recovery"])
                    for label in labels
                    if "recovery" in aggregated["transfer"][task.name][label]
                ],
            )
    else:
        for task in config.tasks:
            columns = [(lb, key) for lb, entry in aggregated["curves"][task.name].items() for key in entry]
            lines += [
                f"{task.name} ({task.robot}): episode return at sample checkpoints on the task:",
                "",
                "| samples | " + " | ".join(f"{lb} {key.replace('_', '-')}" for lb, key in columns) + " |",
                "|---:|" + "---:|" * len(columns),
            ]
            if columns:
                first = aggregated["curves"][task.name][columns[0][0]][columns[0][1]]["rows"]
                for index, row in enumerate(first):
                    cells = [_cell(aggregated["curves"][task.name][lb][key]["rows"][index]) for lb, key in columns]
                    lines.append(f"| {row['samples']} | " + " | ".join(cells) + " |")
            lines += _recovery_table(
                task.name,
                [
                    (f"{lb} {key.replace('_', '-')}", aggregated["curves"][task.name][lb][key]["recovery"])
                    for lb, key in columns
                    if "recovery" in aggregated["curves"][task.name][lb][key]
                ],
            )
            lines.append("")
    if "bounds" in aggregated:
        lines += bounds_table(config, aggregated["bounds"], _cell, "mean over seeds ± 95 % half-width (n)")
    return "\n".join(lines).rstrip() + "\n"


def _recovery_table(task: str, runs: Sequence[tuple[str, Mapping[str, Any]]]) -> list[str]:
    """The live-fault table of one task: per run, the figures across seeds (:func:`recovery_across_seeds`)."""
    if not runs:
        return []
    lines = [
        "",
        f"{task}: the live fault (windowed returns over one episode's length; steps to 80 % of "
        "the pre-fault return, over the seeds that got back there):",
        "",
        "| run | fault at step | pre-fault return | lowest after | steps to recover | recovered |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, fault in runs:
        lines.append(
            f"| {name} | {', '.join(map(str, fault['fault_step']))} | "
            f"{_cell(fault['pre_fault_return'])} | {_cell(fault['lowest_return_after'])} | "
            f"{_cell(fault['steps_to_recover'])} | {fault['recovered']} of {fault['seeds']} |"
        )
    return lines


def band(axes: Any, rows: Sequence[Mapping[str, Any]], label: str, style: str = "-") -> None:
    """Mean line, 95 % band, and every seed's own curve (thin)."""
    points = [(r["samples"], r["mean"], r["ci95"] or 0.0) for r in rows if r["mean"] is not None]
    if not points:
        return
    xs, means, widths = zip(*points)
    (line,) = axes.plot(xs, means, style, marker="o", markersize=3, label=f"{label} (mean, 95 % CI)")
    axes.fill_between(
        xs,
        [m - w for m, w in zip(means, widths)],
        [m + w for m, w in zip(means, widths)],
        color=line.get_color(),
        alpha=0.2,
        linewidth=0,
    )
    seeds = sorted({seed for r in rows for seed in r["by_seed"]})
    for seed in seeds:
        own = [(r["samples"], r["by_seed"][seed]) for r in rows if r["by_seed"].get(seed) is not None]
        if own:
            axes.plot(*zip(*own), style, color=line.get_color(), alpha=0.35, linewidth=0.8)


def write_plots(config: ExperimentConfig, aggregated: Mapping[str, Any], out: Path) -> list[str]:
    plt = _pyplot()
    name = f"{config.kind}.png"
    seeds = ", ".join(map(str, config.seeds))
    if config.kind == "learning_curve":
        figure, axes = plt.subplots(figsize=(8, 4.5))
        for label, curve in aggregated["curves"].items():
            band(axes, curve["rows"], label)
        bound_lines(axes, aggregated.get("bounds", {}).get(config.robot, {}), "mean")
        axes.set(
            xlabel="samples (control steps)",
            ylabel="episode return",
            title=f"Learning curve, {config.robot}, seeds {seeds} (thin: each seed)",
        )
    elif config.kind == "zero_shot":
        figure, axes = plt.subplots(figsize=(max(6, 1.8 * len(config.tasks) + 2), 4.5))
        transfer = aggregated["transfer"]
        positions = task_bars(
            axes,
            config,
            lambda task, label: (transfer[task][label]["mean"], transfer[task][label]["ci95"] or 0.0),
            "episode return (mean, 95 % CI; dots: seeds)",
            f"Zero-shot transfer, seeds {seeds}",
            bounds={
                task: {m: (stats["mean"], stats["ci95"] or 0.0) for m, stats in by_method.items()}
                for task, by_method in aggregated.get("bounds", {}).items()
            },
        )
        for label, xs in positions.items():
            for x, task in zip(xs, config.tasks):
                own = transfer[task.name].get(label) or aggregated.get("bounds", {}).get(task.name, {}).get(label)
                values = own["values"] if own else []
                axes.plot([x] * len(values), values, ".", color="k", markersize=4)
    else:
        count = len(config.tasks)
        figure, panels = plt.subplots(1, count, figsize=(7 * count, 4.5), squeeze=False)
        for axes, task in zip(panels[0], config.tasks):
            for label, entry in aggregated["curves"][task.name].items():
                for key, style in (("fine_tuned", "-"), ("scratch", "--")):
                    if key in entry:
                        band(axes, entry[key]["rows"], f"{label} {key}", style)
            fault_lines(axes, task)
            bound_lines(axes, aggregated.get("bounds", {}).get(task.name, {}), "mean")
            axes.set(xlabel="samples on the task", ylabel="episode return", title=f"{task.name}, seeds {seeds}")
    save_figure(figure, out / name)
    return [name]


# --- running -------------------------------------------------------------------------------
def run_seeds(
    config: ExperimentConfig,
    out: Path,
    reuse: Sequence[Path | str] = (),
    console: TextIO | None = None,
    command: str | None = None,
    engine: str = "local",
    address: str | None = None,
    cpus_per_run: float = 2.0,
) -> dict[str, Any]:
    """Every seed's experiment (skipping those done), then the report across seeds; returns results.json.

    ``out`` may hold this experiment with other seeds: the seeds asked for now are run (those done are
    kept) and reported."""
    import sys

    from gn_tools.experiments.dispatch import SeedJob, dispatch

    console = console if console is not None else sys.stderr
    if not config.seeds:
        raise ExperimentError("run_seeds needs config.seeds")
    out = Path(out).resolve()
    top = out / "results.json"
    settings = json.loads(json.dumps(json_ready(config_record(config))))
    if top.exists():
        previous = json.loads(top.read_text())
        # More seeds (or fewer) may be asked of the same experiment later: only the other settings must match.
        if {k: v for k, v in previous.get("settings", {}).items() if k != "seeds"} != {
            k: v for k, v in settings.items() if k != "seeds"
        }:
            raise ExperimentError(f"{out} holds another experiment (its settings differ): choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    results: dict[str, Any] = {
        "experiment": config.kind,
        "description": config.description,
        "settings": settings,
        "seeds": list(config.seeds),
        "per_seed": {str(s): str(seed_dir(out, s).relative_to(out)) for s in config.seeds},
        "status": "running",
        "engine": engine,
        "provenance": {"commit": commit(), "command": command or "", "machine": machine()},
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    top.write_text(json.dumps(json_ready(results), indent=2) + "\n")
    jobs = [
        SeedJob(seed, seed_config(config, seed), seed_dir(out, seed), seed_reuse(reuse, seed), command)
        for seed in config.seeds
    ]
    print(f"[experiment] {config.kind}: seeds {list(config.seeds)} in {out} ({engine})", file=console, flush=True)
    try:
        per_seed = dispatch(jobs, engine, console, address=address, cpus_per_run=cpus_per_run)
    except KeyboardInterrupt:
        results["status"] = "interrupted"
        top.write_text(json.dumps(json_ready(results), indent=2) + "\n")
        raise
    except ExperimentError as error:
        results.update(status="failed", error=str(error))
        top.write_text(json.dumps(json_ready(results), indent=2) + "\n")
        raise
    aggregated = aggregate(config, {seed: r["results"] for seed, r in per_seed.items()})
    header = [
        f"# {config.kind}: {config.description}",
        "",
        f"Profile **{config.profile}**"
        + (f" (scale {config.scale:g})" if config.profile == "scaled" else "")
        + f"; models {', '.join(m.label for m in config.models)}; planner {config.planner.planner} "
        f"K={config.planner.candidates} H={config.planner.horizon}; episodes of {config.episode_steps} steps; "
        f"seeds {', '.join(map(str, config.seeds))} (each seed's own report: seed_<s>/table.md).",
    ]
    table = table_markdown(config, aggregated, header)
    plots = write_plots(config, aggregated, out)
    (out / "table.md").write_text(table + "\n" + "\n".join(f"![{Path(p).stem}]({p})" for p in plots) + "\n")
    results.update(
        status="done",
        aggregate=aggregated,
        table="table.md",
        plots=plots,
        wall_s=round(time.monotonic() - started, 2),
        ended=time.strftime("%Y-%m-%d %H:%M:%S"),
    )
    top.write_text(json.dumps(json_ready(results), indent=2) + "\n")
    print(table, file=console)
    return json.loads(top.read_text())


def seed_reuse(reuse: Sequence[Path | str], seed: int) -> list[Path]:
    """``--reuse DIR`` of a seeded experiment: its ``seed_<s>`` for this seed; a single-seed output as it is;
    ``{seed}`` in DIR replaced by the seed (``--reuse 'runs/policy/trpo_s{seed}'``)."""
    chosen = []
    for path in (expand_reuse(p, seed) for p in reuse):
        own = seed_dir(path, seed)
        chosen.append(own if (own / "results.json").exists() else path)
    return chosen

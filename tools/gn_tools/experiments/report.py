"""The experiment's numbers and how they are shown: ``results.json``'s ``results``, ``table.md``, PNG plots.

Definitions (the analysis summary's episodes of each run, :mod:`gn_tools.experiments.records`):

- **samples** of a run: its global steps (``RobotState.global_step``), the analysis' x axis.
- **episode return**: the analysis' (sum of rewards over one episode); only complete episodes
  (truncated or terminated) count.
- **return at checkpoint** c_i (c_i = round(i * steps / checkpoints)): mean return of the complete
  episodes that end in (c_{i-1}, c_i] (None if none does).
- **zero-shot statistics**: mean and sample standard deviation of the complete episodes that
  start at or after the run's policy start step (0 when the MPC planned on the weights from its
  first step, as ``wait_for_weights`` makes it).
- a **model-free policy** (trpo, nervenet) trains outside the stack (:mod:`gn_tools.train_policy`):
  its return at checkpoint c_i is the mean over the deterministic evaluation episodes of the first
  evaluation at or after c_i samples (evaluations fall on its update boundaries: ``evaluated_at``);
  its healthy return (zero_shot) is its last evaluation's. Its zero-shot runs go through the stack
  like the models' and are read the same way.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from gn_tools.experiments.config import ExperimentConfig
from gn_tools.experiments.records import RunRecord


# --- statistics ----------------------------------------------------------------------------
def complete_returns(episodes: Iterable[Mapping[str, Any]]) -> list[tuple[int, float]]:
    """(end step, return) of the complete episodes."""
    return [(int(e["end_step"]), float(e["return"])) for e in episodes if e.get("complete")]


def binned_returns(episodes: Iterable[Mapping[str, Any]], checkpoints: Sequence[int]) -> list[dict[str, Any]]:
    """Per checkpoint c_i: mean return of the complete episodes ending in (c_{i-1}, c_i] (module docstring)."""
    points = complete_returns(episodes)
    rows = []
    previous = 0
    for checkpoint in checkpoints:
        values = [r for end, r in points if previous < end <= checkpoint]
        rows.append(
            {
                "samples": checkpoint,
                "mean_return": sum(values) / len(values) if values else None,
                "episodes": len(values),
            }
        )
        previous = checkpoint
    return rows


def return_statistics(episodes: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean, sample standard deviation and count of the complete episodes' returns."""
    values = [r for _, r in complete_returns(episodes)]
    mean = sum(values) / len(values) if values else None
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else None
    return {"mean_return": mean, "std_return": std, "episodes": len(values), "returns": values}


def policy_episodes(episodes: Iterable[Mapping[str, Any]], start_step: int | None) -> list[Mapping[str, Any]]:
    """The episodes that started at or after ``start_step`` (all when it is 0 or None)."""
    return [e for e in episodes if not start_step or e["start_step"] >= start_step]


def _evaluation(record: RunRecord) -> dict[str, Any]:
    """Zero-shot statistics of a frozen run: the episodes planned on the weights from their start (and the
    recovery figures when the task's fault strikes during the run)."""
    stats = return_statistics(policy_episodes(record.episodes, record.policy_start_step))
    excluded = record.complete_episodes - stats["episodes"]
    entry = {"run": record.name, **stats, "policy_start_step": record.policy_start_step, "excluded_episodes": excluded}
    recovered = live_fault(record)
    if recovered is not None:
        entry["recovery"] = recovered
    if record.model_error is not None:
        entry["model_error"] = dict(record.model_error)
    return entry


def evaluation_rows(evaluations: Sequence[Mapping[str, Any]], checkpoints: Sequence[int]) -> list[dict[str, Any]]:
    """A policy's curve: per checkpoint c_i the first evaluation at or after c_i samples (module docstring)."""
    rows = []
    for checkpoint in checkpoints:
        found = next((e for e in evaluations if e["samples"] >= checkpoint), None)
        rows.append(
            {
                "samples": checkpoint,
                "mean_return": found["mean_return"] if found else None,
                "episodes": len(found["returns"]) if found else 0,
                "evaluated_at": found["samples"] if found else None,
            }
        )
    return rows


def _curve(record: RunRecord, checkpoints: Sequence[int]) -> dict[str, Any]:
    """A learning run's curve entry: rows per checkpoint, every point, the steps new weights came at."""
    if record.evaluations:  # a policy's training: its evaluations
        return {
            "run": record.name,
            "rows": evaluation_rows(record.evaluations, checkpoints),
            "points": [(e["samples"], e["mean_return"]) for e in record.evaluations],
            "weights_steps": [],
        }
    return {
        "run": record.name,
        "rows": binned_returns(record.episodes, checkpoints),
        "points": complete_returns(record.episodes),
        "weights_steps": [w["global_step"] for w in record.weights],
    }


def _healthy(record: RunRecord) -> dict[str, Any]:
    """The return of a healthy training run: its complete episodes, or a policy's last evaluation."""
    if record.evaluations:
        last = record.evaluations[-1]
        return {
            "run": record.name,
            **return_statistics({"complete": True, "end_step": last["samples"], "return": r} for r in last["returns"]),
            "samples": last["samples"],
        }
    return {"run": record.name, **return_statistics(record.episodes)}


def live_fault(record: RunRecord) -> dict[str, Any] | None:
    """The recovery figures of the run's first fault onset that has them (a fault during the run, with a
    full window of planned steps before it): pre-fault return, lowest after, steps to recover."""
    for event in record.recovery:
        if event.get("kind") == "onset" and event.get("pre_fault_return") is not None:
            return dict(event)
    return None


def bound_results(config: ExperimentConfig, records: Sequence[RunRecord]) -> dict[str, Any]:
    """Per cell (robot or task) and bound method: the return statistics of its run's complete episodes."""
    by_name = {r.name: r for r in records}
    return {
        cell: {
            method: {"run": f"bound_{cell}_{method}", **return_statistics(by_name[f"bound_{cell}_{method}"].episodes)}
            for method in config.bounds.methods
        }
        for cell, _, _ in config.bound_cells()
    }


def experiment_results(
    config: ExperimentConfig, records: Sequence[RunRecord], reused: Mapping[str, Mapping[str, str]]
) -> dict[str, Any]:
    """The experiment's numbers from its runs (``results.json`` ``results``; ``bounds`` with bound methods)."""
    results = _model_results(config, records, reused)
    if config.bounds.methods:
        results["bounds"] = bound_results(config, records)
    return results


def _model_results(
    config: ExperimentConfig, records: Sequence[RunRecord], reused: Mapping[str, Mapping[str, str]]
) -> dict[str, Any]:
    by_name = {r.name: r for r in records}
    checkpoints = config.checkpoint_steps() if config.kind != "zero_shot" else []
    if config.kind == "learning_curve":
        return {
            "checkpoints": checkpoints,
            "curves": {m.label: _curve(by_name[f"learn_{config.robot}_{m.label}"], checkpoints) for m in config.models},
        }
    healthy = {
        robot: {
            m.label: (
                _healthy(by_name[f"train_{robot}_{m.label}"])
                if f"train_{robot}_{m.label}" in by_name
                else {"reused": reused.get(robot, {}).get(m.label)}
            )
            for m in config.models
        }
        for robot in config.robots
    }
    if config.kind == "zero_shot":
        transfer = {
            t.name: {m.label: _evaluation(by_name[f"evaluate_{t.name}_{m.label}"]) for m in config.models}
            for t in config.tasks
        }
        return {"transfer": transfer, "healthy_training": healthy}
    curves: dict[str, Any] = {}
    for task in config.tasks:
        curves[task.name] = {}
        for model in config.models:
            entry = {}
            for role, key in (("fine_tune", "fine_tuned"), ("scratch", "scratch")):
                name = f"{role}_{task.name}_{model.label}"
                if name in by_name:
                    record = by_name[name]
                    entry[key] = {**_curve(record, checkpoints), "policy_start_step": record.policy_start_step}
                    recovered = live_fault(by_name[name])
                    if recovered is not None:  # a live fault (a task whose fault comes during the run)
                        entry[key]["recovery"] = recovered
            curves[task.name][model.label] = entry
    return {"checkpoints": checkpoints, "curves": curves, "healthy_training": healthy}


# --- results.json -------------------------------------------------------------------------
def json_ready(value: Any) -> Any:
    """``value`` as JSON can hold it: paths as strings, NaN and infinities as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def config_record(config: ExperimentConfig) -> dict[str, Any]:
    """The experiment's resolved settings for ``results.json``."""
    record = asdict(config)
    if not config.bounds.methods:  # as before bounds existed: outputs from then still resume
        del record["bounds"]
    if not config.policies:  # likewise for the policies' training settings
        del record["policy"]
    for budget in ("train", "adapt"):  # the step budget at its default: as before it existed, likewise
        section = record.get(budget)
        if section and not section.get("gradient_steps_per_update") and not section.get("recent_fraction"):
            section.pop("gradient_steps_per_update", None)
            section.pop("recent_fraction", None)
        if section and section.get("validation_fraction", 0) is None:
            del section["validation_fraction"]
    record["models"] = [m.label for m in config.models]
    record["tasks"] = [asdict(t) for t in config.tasks]
    return json_ready(record)


# --- tables and plots ----------------------------------------------------------------------
def format_number(value: float | None, digits: int = 1) -> str:
    """A table cell's number; ``-`` for none."""
    return "-" if value is None else f"{value:.{digits}f}"


def _cell(row: Mapping[str, Any]) -> str:
    return f"{format_number(row['mean_return'])} ({row['episodes']})" if row["episodes"] else "-"


def recovery_line(name: str, fault: Mapping[str, Any]) -> str:
    """One sentence on a live fault's recovery figures (:func:`live_fault`)."""
    back = (
        f"back to {format_number(fault['threshold'])} (80 %) after {fault['steps_to_recover']} steps"
        if fault["recovered"]
        else fault["status"]
    )
    return (
        f"{name}: fault at step {fault['global_step']} ({', '.join(fault.get('changes') or [])}): windowed return "
        f"before {format_number(fault['pre_fault_return'])}, lowest after "
        f"{format_number(fault['lowest_return_after'])}, {back}."
    )


def table_markdown(config: ExperimentConfig, results: Mapping[str, Any], header: Sequence[str]) -> str:
    """``table.md``: the experiment's table(s) with a few lines of context."""
    lines = [*header, ""]
    if not config.models:
        pass  # bounds only (their table follows)
    elif config.kind == "learning_curve":
        curves = results["curves"]
        labels = list(curves)
        lines += [
            f"Episode return at sample checkpoints (mean of the complete episodes ending in the interval; "
            f"(n): episodes), {config.robot}:",
            "",
            "| samples | " + " | ".join(labels) + " |",
            "|---:|" + "---:|" * len(labels),
        ]
        for index, samples in enumerate(results["checkpoints"]):
            cells = [_cell(curves[label]["rows"][index]) for label in labels]
            lines.append(f"| {samples} | " + " | ".join(cells) + " |")
        if config.policies:
            lines += [
                "",
                f"{', '.join(m.label for m in config.policies)}: trained outside the stack (train_policy); the "
                "mean of the deterministic evaluation episodes (n) at the first update boundary at or after the "
                "checkpoint (results.json: evaluated_at).",
            ]
    elif config.kind == "zero_shot":
        labels = [m.label for m in config.models]
        lines += [
            "Zero-shot return (frozen healthy model or policy; mean ± sd of the complete episodes (n)):",
            "",
            "| task | robot | " + " | ".join(labels) + " |",
            "|---|---|" + "---:|" * len(labels),
        ]
        notes = []
        for task in config.tasks:
            cells = []
            for label in labels:
                stats = results["transfer"][task.name][label]
                spread = f" ± {format_number(stats['std_return'])}" if stats["std_return"] is not None else ""
                mark = ""
                if stats["excluded_episodes"]:
                    notes.append(
                        f"[{len(notes) + 1}] {task.name} {label}: the MPC had the weights only from step "
                        f"{stats['policy_start_step']}; {stats['excluded_episodes']} earlier episode(s) left out."
                    )
                    mark = f" [{len(notes)}]"
                cells.append(f"{format_number(stats['mean_return'])}{spread} ({stats['episodes']}){mark}")
            lines.append(f"| {task.name} | {task.robot} | " + " | ".join(cells) + " |")
        lines += ["", *notes] if notes else []
        errors = [
            (task, label)
            for task in config.tasks
            for label in labels
            if "model_error" in results["transfer"][task.name][label]
        ]
        if errors:
            horizon = results["transfer"][errors[0][0].name][errors[0][1]]["model_error"]["horizon"]
            lines += [
                "",
                f"The frozen model's prediction error on its run's own transitions (normalised MSE, 1 step / "
                f"{horizon} steps open loop; 1.0 = as bad as predicting the average change):",
                "",
                "| task | " + " | ".join(labels) + " |",
                "|---|" + "---:|" * len(labels),
            ]
            for task in config.tasks:
                cells = []
                for label in labels:
                    error = results["transfer"][task.name][label].get("model_error")
                    cells.append(f"{error['one_step_norm']:.3f} / {error['horizon_norm']:.3f}" if error else "-")
                lines.append(f"| {task.name} | " + " | ".join(cells) + " |")
        recoveries = [
            recovery_line(f"{task.name} {label}", results["transfer"][task.name][label]["recovery"])
            for task in config.tasks
            for label in labels
            if "recovery" in results["transfer"][task.name][label]
        ]
        lines += ["", "Live faults (frozen: nothing retrains):", *recoveries] if recoveries else []
    else:
        for task in config.tasks:
            columns = [
                (label, key)
                for label, entry in results["curves"][task.name].items()
                for key in ("fine_tuned", "scratch")
                if key in entry
            ]
            lines += [
                f"{task.name} ({task.robot}): episode return at sample checkpoints (fine-tuned from the healthy "
                f"model vs from scratch; retrained every {config.adapt.train_every if config.adapt else '-'} samples):",
                "",
                "| samples | " + " | ".join(f"{label} {key.replace('_', '-')}" for label, key in columns) + " |",
                "|---:|" + "---:|" * len(columns),
            ]
            for index, samples in enumerate(results["checkpoints"]):
                cells = [_cell(results["curves"][task.name][label][key]["rows"][index]) for label, key in columns]
                lines.append(f"| {samples} | " + " | ".join(cells) + " |")
            for label, key in columns:
                fault = results["curves"][task.name][label][key].get("recovery")
                if fault is not None:
                    lines.append("\n" + recovery_line(f"{label} {key.replace('_', '-')}", fault))
            for label, key in columns:
                start = results["curves"][task.name][label][key].get("policy_start_step")
                if key == "fine_tuned" and start:
                    lines.append(
                        f"\n{label} fine-tuned: the MPC planned on the healthy weights only from step {start} "
                        "(random actions before, although the run sets wait_for_weights: see its gn_mpc.log)."
                    )
            lines.append("")
    if "bounds" in results:
        lines += bounds_table(config, results["bounds"], _run_statistics, "mean ± sd of the complete episodes (n)")
    return "\n".join(lines).rstrip() + "\n"


def _run_statistics(stats: Mapping[str, Any]) -> str:
    """One run's cell: mean ± sd of its complete episodes (n)."""
    spread = f" ± {format_number(stats['std_return'])}" if stats["std_return"] is not None else ""
    return f"{format_number(stats['mean_return'])}{spread} ({stats['episodes']})"


def bounds_table(config: ExperimentConfig, bounds: Mapping[str, Mapping[str, Any]], cell: Any, what: str) -> list[str]:
    """The bounds' table lines: a row per cell (robot or task), a column per method; ``cell(stats) -> str``."""
    methods = list(config.bounds.methods)
    lines = [
        "",
        f"Bounds (no model; {config.bound_steps} steps per run; {what}): oracle = the MPC on the true "
        "physics, random = uniform random actions:",
        "",
        "| cell | " + " | ".join(methods) + " |",
        "|---|" + "---:|" * len(methods),
    ]
    return lines + [
        f"| {name} | " + " | ".join(cell(by_method[m]) for m in methods) + " |" for name, by_method in bounds.items()
    ]


def fault_lines(axes: Any, task: Any) -> None:
    """A vertical line at each step where the task's fault schedule strikes during the run (step > 0)."""
    for index, step in enumerate(sorted({int(f["at_step"]) for f in task.faults if int(f["at_step"]) > 0})):
        axes.axvline(step, color="tab:red", linestyle="-.", linewidth=1.2, label="fault" if index == 0 else None)


BOUND_STYLES = {"oracle": ("tab:green", "--"), "random": ("0.4", ":")}
"""Colour and line style of each bound method's horizontal line."""


def bound_lines(axes: Any, by_method: Mapping[str, Any], value_key: str = "mean_return") -> None:
    """One horizontal line per bound method at its return (``by_method[method][value_key]``), with its
    95 % interval as a band when the stats have one (across seeds)."""
    for method, stats in by_method.items():
        value = stats.get(value_key)
        if value is None:
            continue
        color, style = BOUND_STYLES.get(method, ("k", "-."))
        axes.axhline(value, color=color, linestyle=style, linewidth=1.2, label=f"{method} (bound)")
        if stats.get("ci95"):
            axes.axhspan(value - stats["ci95"], value + stats["ci95"], color=color, alpha=0.1, linewidth=0)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(axes: Any, curve: Mapping[str, Any], label: str, style: str = "-") -> None:
    """One curve: every complete episode (dots), the checkpoint means (line), new weights (ticks at the bottom)."""
    line = None
    means = [(r["samples"], r["mean_return"]) for r in curve["rows"] if r["mean_return"] is not None]
    if means:
        (line,) = axes.plot(*zip(*means), style, marker="o", markersize=4, label=label)
    color = line.get_color() if line is not None else None
    if curve["points"]:
        (dots,) = axes.plot(*zip(*curve["points"]), ".", color=color, alpha=0.35, markersize=3)
        color = dots.get_color()
        if line is None:
            dots.set_label(label)
    steps = curve.get("weights_steps") or []
    if steps:
        axes.plot(steps, [0.02] * len(steps), "|", color=color, markersize=8, transform=axes.get_xaxis_transform())


def task_bars(
    axes: Any,
    config: ExperimentConfig,
    cell: Any,
    ylabel: str,
    title: str,
    bounds: Mapping[str, Mapping[str, tuple[float | None, float]]] | None = None,
) -> dict[str, list[float]]:
    """Grouped bars, one group per task and one bar per model: ``cell(task, label) -> (mean or None, error)``,
    then one hatched bar per bound method (``bounds[task][method] -> (mean or None, error)``); returns each
    label's bar positions (the models' and the bounds')."""
    bounds = bounds or {}
    methods = list(dict.fromkeys(m for by_method in bounds.values() for m in by_method))
    labels = [m.label for m in config.models] + methods
    width = 0.8 / len(labels)
    positions = {}
    for index, label in enumerate(labels):
        is_bound = label in methods and label not in {m.label for m in config.models}
        if is_bound:
            cells = [bounds.get(t.name, {}).get(label, (None, 0.0)) for t in config.tasks]
        else:
            cells = [cell(t.name, label) for t in config.tasks]
        xs = [k + (index - (len(labels) - 1) / 2) * width for k in range(len(config.tasks))]
        means = [mean if mean is not None else math.nan for mean, _ in cells]
        style = {"hatch": "//", "color": BOUND_STYLES.get(label, ("0.6", ""))[0], "alpha": 0.6} if is_bound else {}
        shown = f"{label} (bound)" if is_bound else label
        axes.bar(xs, means, width, yerr=[error for _, error in cells], capsize=3, label=shown, **style)
        positions[label] = xs
    axes.set_xticks(range(len(config.tasks)), [t.name.replace("_", "\n") for t in config.tasks], fontsize=8)
    axes.axhline(0.0, color="0.3", linewidth=0.8)
    axes.set(ylabel=ylabel, title=title)
    return positions


def save_figure(figure: Any, path: Path) -> None:
    """Grid and legend on every panel, then the PNG (110 dpi), and the figure closed."""
    for axes in figure.axes:
        axes.grid(alpha=0.3)
        if axes.get_legend_handles_labels()[0]:
            axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    _pyplot().close(figure)


def write_plots(config: ExperimentConfig, results: Mapping[str, Any], out_dir: Path) -> list[str]:
    """The experiment's PNG plot(s) in ``out_dir``; returns their file names."""
    plt = _pyplot()
    name = f"{config.kind}.png"
    if config.kind == "learning_curve":
        figure, axes = plt.subplots(figsize=(8, 4.5))
        for label, curve in results["curves"].items():
            plot_curves(axes, curve, label)
        if config.train.random_steps:
            axes.axvline(
                config.train.random_steps, color="0.5", linestyle=":", linewidth=1, label="end of random steps"
            )
        bound_lines(axes, results.get("bounds", {}).get(config.robot, {}))
        axes.set(
            xlabel="samples (control steps)",
            ylabel="episode return",
            title=f"Learning curve, {config.robot} ({config.profile}; dots: episodes, ticks: new weights)",
        )
    elif config.kind == "zero_shot":
        figure, axes = plt.subplots(figsize=(max(6, 1.8 * len(config.tasks) + 2), 4.5))
        transfer = results["transfer"]
        task_bars(
            axes,
            config,
            lambda task, label: (transfer[task][label]["mean_return"], transfer[task][label]["std_return"] or 0.0),
            "episode return (mean ± sd)",
            f"Zero-shot transfer of the healthy {'models' if not config.policies else 'models and policies'} "
            f"({config.profile})",
            bounds={
                task: {m: (s["mean_return"], s["std_return"] or 0.0) for m, s in by_method.items()}
                for task, by_method in results.get("bounds", {}).items()
            },
        )
    else:
        count = len(config.tasks)
        figure, panels = plt.subplots(1, count, figsize=(7 * count, 4.5), squeeze=False)
        for axes, task in zip(panels[0], config.tasks):
            for label, entry in results["curves"][task.name].items():
                for key, style in (("fine_tuned", "-"), ("scratch", "--")):
                    if key in entry:
                        plot_curves(axes, entry[key], f"{label} {key}", style)
            if config.adapt is not None:
                for k in range(config.adapt.train_every, config.adapt.steps + 1, config.adapt.train_every):
                    axes.axvline(k, color="0.6", linestyle=":", linewidth=0.8)
            fault_lines(axes, task)
            bound_lines(axes, results.get("bounds", {}).get(task.name, {}))
            axes.set(xlabel="samples on the task", ylabel="episode return", title=f"{task.name} ({config.profile})")
        figure.suptitle(
            "Fine-tuning the healthy model vs from scratch (dotted: retraining due; ticks: new weights)", fontsize=10
        )
    save_figure(figure, out_dir / name)
    return [name]


def write_report(
    config: ExperimentConfig, results: Mapping[str, Any], out_dir: Path, runs: int, wall_s: float
) -> tuple[str, list[str]]:
    """``table.md`` (with links to the plots) and the plots in ``out_dir``; returns the table and the plot names."""
    header = [
        f"# {config.kind}: {config.description}",
        "",
        f"Profile **{config.profile}**"
        + (f" (scale {config.scale:g})" if config.profile == "scaled" else "")
        + f"; models {', '.join(m.label for m in config.models)}; planner {config.planner.planner} "
        f"K={config.planner.candidates} H={config.planner.horizon}; episodes of {config.episode_steps} steps; "
        f"seed {config.seed}; {runs} runs in {wall_s / 60:.1f} min.",
    ]
    if config.profile == "smoke":
        header += ["", "Smoke scale: checks the procedure end to end; the numbers say nothing about the method."]
    table = table_markdown(config, results, header)
    plots = write_plots(config, results, out_dir)
    table += "\n" + "\n".join(f"![{Path(p).stem}]({p})" for p in plots) + "\n"
    (out_dir / "table.md").write_text(table)
    return table, plots

"""Paired comparison of two methods across experiment outputs, seed by seed.

``scripts/experiment_compare DIR_A:LABEL_A DIR_B:LABEL_B [--out FILE.md] [--json FILE.json] [--plot F.png
[--also DIR:LABEL ...]]``

Each side names a multi-seed experiment output (the ``--out`` of ``scripts/experiment --seeds``,
or its ``results.json``) and one of its model labels (``gn-gn_decoders``, ``mlp-mlp``) or bound
methods (``oracle``, ``random``; in zero_shot a model pairs with them task by task). Both sides
may be the same output (two models of one experiment) or two outputs of the same experiment with
the same settings but other models (a new candidate against a baseline that already ran). For every
cell both sides have (learning_curve: the return at each checkpoint; zero_shot: the return on each
task; fine_tuning: each task's fine-tuned / scratch return at each checkpoint) it reports each side's
mean and 95 % t interval over its seeds, and the paired difference A - B over the seeds both ran:
mean, 95 % t interval, and in how many seeds A was higher. Pairing by seed is what makes small
differences visible: the two runs of a seed share the simulator and planner seeds, and (for the
transfer experiments) a data history of the same seed.

Refused (exit 2, with the reason): outputs of different experiments, or whose settings differ in
anything but the models (``--allow-different-settings`` lists the differences and goes on).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gn_tools.experiments.schema import ExperimentError
from gn_tools.experiments.seeds import mean_interval, t_quantile

IGNORED_SETTINGS = ("models", "bounds", "seed", "seeds", "description", "source")
"""Settings that may differ between the two sides (what runs, and where the definition came from)."""


@dataclass(frozen=True)
class Side:
    """One method: an experiment output and a model label in it."""

    results_path: Path
    """The multi-seed ``results.json``."""
    label: str
    """The model's label in it (``ARCH-PRESET``)."""

    @classmethod
    def parse(cls, text: str) -> Side:
        """``DIR:LABEL`` or ``DIR/results.json:LABEL``."""
        location, separator, label = text.rpartition(":")
        if not separator or not location or not label:
            raise ExperimentError(f"expected DIR:LABEL (e.g. runs/experiments/lc5k:gn-gn_best), got {text!r}")
        path = Path(location)
        return cls(path if path.suffix == ".json" else path / "results.json", label)


def load_results(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ExperimentError(f"{path}: no such results file")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ExperimentError(f"{path}: not JSON ({error})") from None
    if not isinstance(results, dict) or "per_seed" not in results or "settings" not in results:
        raise ExperimentError(f"{path}: not the results.json of a multi-seed experiment (no per_seed / settings)")
    return results


def seed_cells(seed_results: Mapping[str, Any], kind: str, label: str) -> dict[str, float | None]:
    """One seed's numbers of one model (or bound method), by cell name (an ordered dict: the table's rows).

    A bound's cells: ``{task}, frozen`` in zero_shot (so a model pairs with it task by task), else
    ``{robot or task}, bound`` (bounds have no checkpoints)."""
    results = seed_results.get("results") or {}
    cells: dict[str, float | None] = {}
    bounds = results.get("bounds") or {}
    if any(label in by_method for by_method in bounds.values()):
        for cell, by_method in bounds.items():
            if label in by_method:
                name = f"{cell}, frozen" if kind == "zero_shot" else f"{cell}, bound"
                cells[name] = by_method[label].get("mean_return")
        return cells
    if kind == "learning_curve":
        curve = (results.get("curves") or {}).get(label)
        for row in (curve or {}).get("rows", []):
            cells[f"return at {row['samples']} samples"] = row.get("mean_return")
    elif kind == "zero_shot":
        for task, by_model in (results.get("transfer") or {}).items():
            if label in by_model:
                cells[f"{task}, frozen"] = by_model[label].get("mean_return")
    elif kind == "fine_tuning":
        for task, by_model in (results.get("curves") or {}).items():
            for regime in ("fine_tuned", "scratch"):
                curve = (by_model.get(label) or {}).get(regime)
                for row in (curve or {}).get("rows", []):
                    cells[f"{task}, {regime.replace('_', '-')} at {row['samples']} samples"] = row.get("mean_return")
                fault = (curve or {}).get("recovery")
                if fault:  # a live fault: its figures are cells too (steps: only where it recovered)
                    where = f"{task}, {regime.replace('_', '-')}, live fault"
                    cells[f"{where}: pre-fault return"] = fault.get("pre_fault_return")
                    cells[f"{where}: lowest return after"] = fault.get("lowest_return_after")
                    cells[f"{where}: steps to recover"] = (
                        fault.get("steps_to_recover") if fault.get("recovered") else None
                    )
    else:
        raise ExperimentError(f"unknown experiment kind {kind!r}")
    return cells


def side_values(side: Side) -> tuple[dict[str, Any], dict[str, dict[int, float]]]:
    """(results.json, {cell: {seed: value}}) of one side; seeds without the value are left out."""
    results = load_results(side.results_path)
    models = [*results["settings"].get("models", []), *(results["settings"].get("bounds") or {}).get("methods", [])]
    if side.label not in models:
        raise ExperimentError(
            f"{side.results_path}: no model or bound {side.label!r} (its models and bounds: {', '.join(models)})"
        )
    values: dict[str, dict[int, float]] = {}
    for seed, directory in results["per_seed"].items():
        seed_path = side.results_path.parent / directory / "results.json"
        if not seed_path.is_file():
            continue  # a seed not run yet
        cells = seed_cells(json.loads(seed_path.read_text()), results["settings"]["kind"], side.label)
        for cell, value in cells.items():
            by_seed = values.setdefault(cell, {})
            if value is not None and math.isfinite(value):
                by_seed[int(seed)] = float(value)
    return results, values


def settings_differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """The settings (but :data:`IGNORED_SETTINGS`) in which two experiments differ."""
    keys = sorted((set(a) | set(b)) - set(IGNORED_SETTINGS))
    return [f"{key}: {a.get(key)!r} vs {b.get(key)!r}" for key in keys if a.get(key) != b.get(key)]


def paired(a: Mapping[int, float], b: Mapping[int, float]) -> dict[str, Any]:
    """A - B over the seeds both have: mean, 95 % t half-width (None below 2 seeds), seeds, wins."""
    seeds = sorted(set(a) & set(b))
    differences = [a[seed] - b[seed] for seed in seeds]
    result: dict[str, Any] = {"seeds": seeds, "differences": differences, "a_higher": sum(d > 0 for d in differences)}
    if not differences:
        return {**result, "mean": None, "ci95": None}
    mean = sum(differences) / len(differences)
    ci95 = None
    if len(differences) > 1:
        sd = math.sqrt(sum((d - mean) ** 2 for d in differences) / (len(differences) - 1))
        ci95 = t_quantile(len(differences) - 1) * sd / math.sqrt(len(differences))
    return {**result, "mean": mean, "ci95": ci95}


def compare(a: Side, b: Side, allow_different_settings: bool = False) -> dict[str, Any]:
    """The comparison of ``a`` against ``b`` (module docstring); raises :class:`ExperimentError`."""
    results_a, values_a = side_values(a)
    results_b, values_b = side_values(b)
    kind_a, kind_b = results_a["settings"]["kind"], results_b["settings"]["kind"]
    if kind_a != kind_b:
        raise ExperimentError(f"different experiments: {kind_a} vs {kind_b}")
    differences = settings_differences(results_a["settings"], results_b["settings"])
    if differences and not allow_different_settings:
        raise ExperimentError(
            "the experiments' settings differ (--allow-different-settings to compare anyway): " + "; ".join(differences)
        )
    rows = []
    for cell in [c for c in values_a if c in values_b]:
        rows.append(
            {
                "cell": cell,
                "a": mean_interval(values_a[cell].values()),
                "b": mean_interval(values_b[cell].values()),
                "a_minus_b": paired(values_a[cell], values_b[cell]),
            }
        )
    return {
        "kind": kind_a,
        "a": {
            "results": str(a.results_path),
            "label": a.label,
            "commit": results_a.get("provenance", {}).get("commit"),
        },
        "b": {
            "results": str(b.results_path),
            "label": b.label,
            "commit": results_b.get("provenance", {}).get("commit"),
        },
        "settings_differences": differences,
        "rows": rows,
    }


def _number(value: float | None, sign: bool = False) -> str:
    if value is None:
        return "-"
    return f"{value:+.1f}" if sign else f"{value:.1f}"


def _side_cell(stats: Mapping[str, Any]) -> str:
    if stats["mean"] is None:
        return "-"
    interval = f" ± {stats['ci95']:.1f}" if stats["ci95"] is not None else ""
    return f"{stats['mean']:.1f}{interval} (n={stats['n']})"


def table_markdown(comparison: Mapping[str, Any]) -> str:
    a, b = comparison["a"]["label"], comparison["b"]["label"]
    lines = [
        f"| {comparison['kind']} | {a} | {b} | {a} - {b}, paired (95 % t interval) | seeds {a} higher |",
        "|---|---:|---:|---:|---:|",
    ]
    for row in comparison["rows"]:
        diff = row["a_minus_b"]
        if diff["mean"] is None:
            paired_text = "-"
        elif diff["ci95"] is None:
            paired_text = _number(diff["mean"], sign=True)
        else:
            low, high = diff["mean"] - diff["ci95"], diff["mean"] + diff["ci95"]
            paired_text = f"{diff['mean']:+.1f} ({low:+.1f} to {high:+.1f})"
        lines.append(
            f"| {row['cell']} | {_side_cell(row['a'])} | {_side_cell(row['b'])} | {paired_text} | "
            f"{diff['a_higher']} of {len(diff['seeds'])} |"
        )
    return "\n".join(lines) + "\n"


def curve_rows(side: Side) -> dict[str, list[dict[str, Any]]]:
    """The across-seed curve rows of one side (``aggregate``): {panel title: rows}; learning_curve has one
    panel, fine_tuning one per task and regime; zero_shot none."""
    results = load_results(side.results_path)
    curves = (results.get("aggregate") or {}).get("curves") or {}
    if results["settings"]["kind"] == "learning_curve":
        return {"learning curve": curves[side.label]["rows"]} if side.label in curves else {}
    panels = {}
    for task, by_model in curves.items():
        for regime, curve in (by_model.get(side.label) or {}).items():
            panels[f"{task}, {regime.replace('_', '-')}"] = curve["rows"]
    return panels


def write_plot(sides: Sequence[Side], path: Path) -> None:
    """Each side's mean curve with its 95 % band and each seed (thin), one panel per curve of the experiment."""
    from gn_tools.experiments.report import _pyplot, save_figure
    from gn_tools.experiments.seeds import band

    panels: dict[str, list[tuple[str, list[dict[str, Any]]]]] = {}
    labels = [side.label for side in sides]
    for side in sides:
        # one label from two outputs (a rerun, another machine): the legend names the output too
        shown = side.label if labels.count(side.label) == 1 else f"{side.label} ({side.results_path.parent.name})"
        for title, rows in curve_rows(side).items():
            panels.setdefault(title, []).append((shown, rows))
    if not panels:
        raise ExperimentError("nothing to plot: --plot draws the curves of learning_curve and fine_tuning outputs")
    plt = _pyplot()
    figure, axes_row = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), squeeze=False)
    for axes, (title, curves) in zip(axes_row[0], panels.items()):
        for label, rows in curves:
            band(axes, [{**r, "by_seed": {int(k): v for k, v in r["by_seed"].items()}} for r in rows], label)
        axes.set(xlabel="samples", ylabel="episode return", title=f"{title} (thin: each seed)")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(figure, path)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="scripts/experiment_compare",
        description="Paired (by seed) comparison of two models across multi-seed experiment outputs.",
        epilog="example: scripts/experiment_compare runs/experiments/lc5k_decoders:gn-gn_decoders "
        "runs/experiments/lc5k_seeds:mlp-mlp --out runs/compare.md",
    )
    parser.add_argument("a", help="DIR:LABEL (DIR: an experiment's --out, or its results.json)")
    parser.add_argument("b", help="DIR:LABEL, the method A is compared against")
    parser.add_argument("--out", type=Path, help="also write the markdown table here")
    parser.add_argument("--json", type=Path, help="also write the comparison as JSON here")
    parser.add_argument("--allow-different-settings", action="store_true", help="list differing settings, go on")
    parser.add_argument("--plot", type=Path, help="also draw both sides' curves (mean, 95 %% band, seeds) in this PNG")
    parser.add_argument(
        "--also", action="append", default=[], metavar="DIR:LABEL", help="another curve for --plot (repeatable)"
    )
    args = parser.parse_args(argv)
    try:
        comparison = compare(Side.parse(args.a), Side.parse(args.b), args.allow_different_settings)
        if args.plot:
            write_plot([Side.parse(args.a), Side.parse(args.b), *map(Side.parse, args.also)], args.plot)
    except ExperimentError as error:
        print(f"[compare] ERROR: {error}", file=sys.stderr)
        return 2
    table = table_markdown(comparison)
    for difference in comparison["settings_differences"]:
        print(f"[compare] WARNING: settings differ: {difference}", file=sys.stderr)
    if not comparison["rows"]:
        print("[compare] WARNING: no cell is in both outputs", file=sys.stderr)
    print(table, end="")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(comparison, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

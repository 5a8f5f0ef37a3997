"""Learning curves of ``scripts/train_policy`` runs across seeds (``scripts/policy_curves``).

Reads each run directory's ``result.json`` (its ``evaluations``: samples and mean return of the
deterministic evaluation episodes), groups the runs by algorithm and robot, and reports at every
evaluation point the mean over seeds and the 95 % confidence interval of that mean (Student's t, as
``scripts/experiment --seeds`` does, :func:`gn_tools.experiments.seeds.mean_interval`). Evaluations
are matched by their index (every run of a group must use the same ``--eval-every``; the sample count
shown is the first run's, sb3 rounds it up to its rollout size). Prints a markdown table; ``--plot``
writes a PNG with the mean, the interval as a band and each seed thin.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from gn_tools.experiments.seeds import mean_interval


def load_runs(directories: list[Path]) -> dict[str, list[dict[str, Any]]]:
    """``algorithm robot`` -> the result.json of each run (ValueError naming a directory without one)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for directory in directories:
        path = directory / "result.json"
        if not path.is_file():
            raise ValueError(f"{directory}: no result.json (not a finished scripts/train_policy run)")
        result = json.loads(path.read_text())
        if result.get("init") or result.get("faults"):
            raise ValueError(f"{directory}: a fine-tuning run (init or faults); compare runs from scratch")
        groups.setdefault(f"{result['algorithm']} {result['robot']}", []).append(result)
    return groups


def curve(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per evaluation index: samples and the statistics across seeds."""
    length = min(len(r["evaluations"]) for r in results)
    rows = []
    for index in range(length):
        values = {r["seed"]: r["evaluations"][index]["mean_return"] for r in results}
        rows.append(
            {
                "samples": results[0]["evaluations"][index]["samples"],
                **mean_interval(values.values()),
                "by_seed": values,
            }
        )
    return rows


def table(groups: dict[str, list[dict[str, Any]]]) -> str:
    names = sorted(groups)
    curves = {name: curve(groups[name]) for name in names}
    seeds = {name: sorted(r["seed"] for r in groups[name]) for name in names}
    lines = [
        "Mean evaluation return over seeds ± half-width of its 95 % confidence interval (seeds): "
        + "; ".join(f"{name}: seeds {seeds[name]}" for name in names),
        "",
        "| samples | " + " | ".join(names) + " |",
        "|---:|" + "---:|" * len(names),
    ]
    for index in range(max(len(c) for c in curves.values())):
        samples = next(c[index]["samples"] for c in curves.values() if len(c) > index)
        cells = []
        for name in names:
            row = curves[name][index] if len(curves[name]) > index else None
            if row is None or row["mean"] is None:
                cells.append("-")
            else:
                interval = f" ± {row['ci95']:.0f}" if row["ci95"] is not None else ""
                cells.append(f"{row['mean']:.0f}{interval} ({row['n']})")
        lines.append(f"| {samples} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(groups: dict[str, list[dict[str, Any]]], out: Path) -> None:
    from gn_tools.experiments.report import _pyplot, save_figure
    from gn_tools.experiments.seeds import band

    figure, axes = _pyplot().subplots(figsize=(8, 4.5))
    for name in sorted(groups):
        band(axes, curve(groups[name]), name)
    axes.set(
        xlabel="samples (environment steps)",
        ylabel="evaluation return (1000 steps)",
        title="Model-free baselines from scratch (thin: each seed)",
    )
    save_figure(figure, out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/policy_curves", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="scripts/train_policy output directories")
    parser.add_argument("--plot", type=Path, help="write the curves with seed bands to this PNG")
    args = parser.parse_args(argv)
    try:
        groups = load_runs(args.runs)
    except (ValueError, KeyError, json.JSONDecodeError) as error:
        print(f"[policy_curves] ERROR: {error}", file=sys.stderr)
        return 2
    print(table(groups))
    if args.plot:
        plot(groups, args.plot)
        print(f"[policy_curves] plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

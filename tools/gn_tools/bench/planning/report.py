"""The planning benchmark's printed report (markdown tables) and its plot of return versus planning time."""

from __future__ import annotations

import os
from typing import Any


def format_report(results: dict[str, Any]) -> str:
    """Every section of ``results`` that ran, as readable lines and markdown tables."""
    lines = []
    config = results["config"]
    env = results.get("environment", {})
    lines.append(
        f"# planning benchmark: {config['robot']}, K={config['candidates']}, H={config['horizon']}, "
        f"iterations={config['iterations']}, torch threads={config['threads']}, float32, "
        f"{env.get('cpu', '?')}, load average {env.get('load_before', '?')} -> {env.get('load_after', '?')}"
    )
    calibration = env.get("calibration_gemm_ms")
    if calibration:
        lines.append(
            "calibration GEMM ms after each section (a rise means other processes shared the cores): "
            + ", ".join(f"{name} {value:.2f}" for name, value in calibration.items())
        )
    headline = results.get("headline")
    if headline:
        lines.append("")
        lines.append("| model | planner | evaluations | median ms | min ms | max ms | CPU ms | vs gn128 | vs mlp |")
        lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for row in headline["rows"]:
            ratio, to_mlp = row.get("ratio_to_gn128"), row.get("paired_ratio_to_mlp")
            lines.append(
                f"| {row['model']} | {row['planner']} | {row['evaluations']} | {row['median_ms']:.1f} | "
                f"{row['min_ms']:.1f} | {row['max_ms']:.1f} | {row['cpu_ms']:.1f} | "
                f"{'' if ratio is None else f'{ratio:.2f}'} | {'' if to_mlp is None else f'{to_mlp:.3f}'} |"
            )
        gflop = ", ".join(f"{name} {value:.1f}" for name, value in headline["gflop_per_plan"].items())
        lines.append(f"\nGFLOP per K x H model steps: {gflop}")
        for name, entry in headline["objective_vs_naive"].items():
            lines.append(
                f"objective vs naive loop ({name}): {entry['objective_ms']:.1f} ms vs "
                f"{entry['naive_objective_ms']:.1f} ms (ratio {entry['ratio']:.2f})"
            )
    sweep = results.get("sweep")
    if sweep:
        lines.append("\n| model | K | H | median ms | min ms | CPU ms | us per model step |")
        lines.append("|---|---:|---:|---:|---:|---:|---:|")
        for row in sweep:
            lines.append(
                f"| {row['model']} | {row['candidates']} | {row['horizon']} | {row['median_ms']:.1f} | "
                f"{row['min_ms']:.1f} | {row['cpu_ms']:.1f} | {row['us_per_model_step']:.2f} |"
            )
    profile = results.get("profile")
    if profile:
        if "gn_split" in profile:
            split = profile["gn_split"]
            lines.append(
                f"\nGN plan split: model steps {split['model_steps_ms']:.1f} ms, reward {split['reward_ms']:.1f} ms, "
                f"planner sampling {split['planner_sampling_ms']:.1f} ms"
            )
            lines.append(
                "GN top operators (self time): "
                + ", ".join(f"{e['op']} {100 * e['share']:.0f}%" for e in profile["gn_operators"][:8])
            )
        lines.append(
            "oracle top functions (tottime): "
            + ", ".join(f"{e['function']} {100 * e['share']:.0f}%" for e in profile["oracle_functions"][:4])
        )
    quality = results.get("quality")
    if quality:
        lines.append(f"\nclosed loop, {quality['steps']} steps; random actions return {quality['random_return']:.2f}")
        lines.append("| model | planner | H | budget | K x iterations | return | median plan ms | CPU ms |")
        lines.append("|---|---|---:|---:|---:|---:|---:|---:|")
        for row in quality["rows"]:
            lines.append(
                f"| {row['model']} | {row['planner']} | {row.get('horizon', '')} | {row['budget']} | "
                f"{row['candidates']} x {row['iterations']} | "
                f"{row['return']:.2f} | {row['plan_ms_median']:.1f} | {row['plan_cpu_ms_median']:.1f} |"
            )
    for note in results.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


def plot_quality(results: dict[str, Any], path: str) -> None:
    """Return versus median planning time, one series per model and planner; the 50 ms budget marked."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot

    quality = results["quality"]
    figure, axes = pyplot.subplots(figsize=(7, 4.5))
    series: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in quality["rows"]:
        series.setdefault((row["model"], row["planner"]), []).append(row)
    for (model, planner), rows in series.items():
        rows = sorted(rows, key=lambda r: r["plan_ms_median"])
        axes.plot([r["plan_ms_median"] for r in rows], [r["return"] for r in rows], "o-", label=f"{model} {planner}")
        for row in rows:
            axes.annotate(
                f"H{row.get('horizon', '')} {row['candidates']}x{row['iterations']}",
                (row["plan_ms_median"], row["return"]),
                fontsize=6,
                xytext=(3, 3),
                textcoords="offset points",
            )
    axes.axhline(quality["random_return"], color="grey", linestyle=":", label="random actions")
    axes.axvline(50.0, color="red", linestyle="--", linewidth=0.8, label="50 ms (20 Hz)")
    axes.set_xscale("log")
    axes.set_xlabel("median planning time per action [ms]")
    axes.set_ylabel(f"return over {quality['steps']} steps")
    axes.set_title("control quality versus planning time")
    axes.legend(fontsize=7)
    figure.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    figure.savefig(path, dpi=120)
    pyplot.close(figure)

"""Running the planning benchmark: the machine's description, waiting for quiet cores, the sections in order with
a calibration GEMM after each, and the command line (``scripts/bench_planning``).

torch and the sections are imported when they run: ``--help`` needs only the flags.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from gn_tools.bench.planning.config import MODELS, PRESET_PREFIX, TORCH_SUFFIX, BenchConfig
from gn_tools.bench.planning.report import format_report, plot_quality
from gn_tools.cli import add_config_flags, config_from_flags
from gn_tools.jsonio import write_json
from gn_tools.progress import ProgressTracker

if TYPE_CHECKING:
    from gn_tools.bench.planning.context import PlanningBench


def environment() -> dict[str, Any]:
    """CPU model, cores, torch version and the 1-minute load average now."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            cpu = next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "load_before": round(os.getloadavg()[0], 2),
    }


def wait_for_quiet(seconds: float, threshold: float = 0.7) -> float:
    """Poll the 1-minute load average until it is below ``threshold`` or ``seconds`` passed; returns the load."""
    deadline = time.monotonic() + seconds
    while os.getloadavg()[0] >= threshold and time.monotonic() < deadline:
        time.sleep(5.0)
    return os.getloadavg()[0]


def run(config: BenchConfig) -> dict[str, Any]:
    """Every section ``config`` asks for; returns the JSON-ready results."""
    from gn_model.model import keep_freed_memory

    keep_freed_memory()  # as mpc_node does: the timings are those of the planning process
    from gn_tools.bench.planning.context import PlanningBench
    from gn_tools.bench.planning.quality import quality
    from gn_tools.bench.planning.timing import calibration_ms, headline, profile, sweep

    if config.wait_quiet > 0:
        wait_for_quiet(config.wait_quiet)
    bench = PlanningBench(config)
    machine = environment()
    bench.results["environment"] = machine
    sections: list[tuple[str, Callable[[PlanningBench], None]]] = [("headline", headline)]
    if config.sweep_candidates or config.sweep_horizons:
        sections.append(("sweep", sweep))
    if config.profile:
        sections.append(("profile", profile))
    if config.quality_steps > 0:
        sections.append(("quality", quality))
    calibration = {"start": calibration_ms()}
    tracker = ProgressTracker(len(sections), unit="sections", phase=sections[0][0])
    try:
        for index, (name, section) in enumerate(sections):
            started = time.perf_counter()
            section(bench)
            calibration[name] = calibration_ms()
            machine[f"{name}_seconds"] = round(time.perf_counter() - started, 1)
            following = sections[index + 1][0] if index + 1 < len(sections) else "done"
            tracker.advance(1, phase=following, detail=f"{name} took {machine[f'{name}_seconds']:g} s")
    finally:
        tracker.close()
        bench.close()
    machine["calibration_gemm_ms"] = calibration
    machine["load_after"] = round(os.getloadavg()[0], 2)
    return bench.results


def parse_args(argv: list[str] | None = None) -> BenchConfig:
    """The command line as a :class:`BenchConfig` (unknown planners or models are refused)."""
    from gn_tools.bench.planning import __doc__ as overview

    defaults = BenchConfig()
    parser = argparse.ArgumentParser(prog="bench_planning", description=(overview or "").split("\n\n")[0])
    add_config_flags(parser, defaults)
    config = config_from_flags(parser.parse_args(argv), defaults)
    from gn_mpc.planners import PLANNERS

    for name in config.planners:
        if name not in PLANNERS:
            parser.error(f"unknown planner {name!r}; valid: {', '.join(PLANNERS)}")
    from gn_model.presets import PRESETS

    for full_name in config.models + config.sweep_models:
        name = full_name.removesuffix(TORCH_SUFFIX)
        if name == "oracle" and full_name != name:
            parser.error(f"{full_name!r}: {TORCH_SUFFIX} applies to learned models only")
        if name.startswith(PRESET_PREFIX):
            if name.removeprefix(PRESET_PREFIX) not in PRESETS:
                parser.error(f"unknown preset in {name!r}; valid presets: {', '.join(PRESETS)}")
        elif name not in MODELS:
            parser.error(
                f"unknown model {full_name!r}; valid: {', '.join(MODELS)} or {PRESET_PREFIX}PRESET (+ {TORCH_SUFFIX})"
            )
    return config


def main(argv: list[str] | None = None) -> int:
    config = parse_args(argv)
    results = run(config)
    print(format_report(results))
    if config.output:
        write_json(config.output, results)
        print(f"results: {config.output}")
    if config.plot and results.get("quality", {}).get("rows"):
        plot_quality(results, config.plot)
        print(f"plot: {config.plot}")
    return 0

"""Sections 1-3 of the planning benchmark: the headline (time per action of every planner x model), the sweep
over K and H, and the profile (what dominates a plan), with the timing helpers they share."""

from __future__ import annotations

import cProfile
import os
import pstats
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch

from gn_mpc.objective import DynamicsModel, Objective, ObjectiveConfig, build_objective
from gn_robot.reward import TaskReward
from gn_tools.bench.planning.context import PlanningBench


# --- timing helpers -----------------------------------------------------------------------------
def timed(function: Callable[[], Any], repeats: int) -> dict[str, float]:
    """Wall time (median, min, max) and the process CPU time per call (median): CPU time is what the call costs
    whatever else runs on the machine; wall time >= CPU time / threads, equal when the cores are ours alone."""
    function()  # warm-up (allocator, thread pools, lazy init)
    seconds, cpu_seconds = [], []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        function()
        seconds.append(time.perf_counter() - start)
        cpu_seconds.append(time.process_time() - cpu_start)
    return {
        "median_ms": 1e3 * statistics.median(seconds),
        "min_ms": 1e3 * min(seconds),
        "max_ms": 1e3 * max(seconds),
        "cpu_ms": 1e3 * statistics.median(cpu_seconds),
        "repeats": repeats,
    }


def timed_interleaved(functions: dict[Any, Callable[[], Any]], repeats: dict[Any, int]) -> dict[Any, dict[str, Any]]:
    """:func:`timed` of several functions in rounds (round r calls each function that wants more than r repeats,
    in turn), so that a slow spell of the machine falls on all of them alike; each result also keeps its
    per-round ``seconds`` for ratios paired by round."""
    for function in functions.values():
        function()  # warm-up
    seconds: dict[Any, list[float]] = {key: [] for key in functions}
    cpu_seconds: dict[Any, list[float]] = {key: [] for key in functions}
    for round_index in range(max(repeats.values(), default=0)):
        for key, function in functions.items():
            if round_index >= repeats[key]:
                continue
            start, cpu_start = time.perf_counter(), time.process_time()
            function()
            seconds[key].append(time.perf_counter() - start)
            cpu_seconds[key].append(time.process_time() - cpu_start)
    return {
        key: {
            "median_ms": 1e3 * statistics.median(seconds[key]),
            "min_ms": 1e3 * min(seconds[key]),
            "max_ms": 1e3 * max(seconds[key]),
            "cpu_ms": 1e3 * statistics.median(cpu_seconds[key]),
            "repeats": repeats[key],
            "seconds": seconds[key],
        }
        for key in functions
    }


def paired_ratio(numerator: list[float], denominator: list[float]) -> float:
    """Median over the rounds both ran of numerator / denominator (times of the same round)."""
    return statistics.median(a / b for a, b in zip(numerator, denominator, strict=False))


def calibration_ms() -> float:
    """Median ms of a fixed float32 GEMM workload (0.54 GFLOP): compare it across sections and runs to see whether
    other processes were competing for the cores while a section ran."""
    left, right = torch.ones(1024, 512), torch.ones(512, 512)
    return timed(lambda: torch.mm(left, right), 7)["median_ms"]


def model_gflop_per_plan(model: DynamicsModel, state: torch.Tensor, candidates: int, horizon: int) -> float:
    """FLOPs (counted by torch's FlopCounterMode) of ``horizon`` model steps on ``candidates`` states, in GFLOP.

    Counted on the torch path: the counter cannot see inside the GN's fused kernel (gn_model.fused), which does
    the same products on zero-padded widths."""
    from torch.utils.flop_counter import FlopCounterMode

    action_dim = int(getattr(model, "action_dim", 0)) or 1
    previous = os.environ.get("GN_FUSED")
    os.environ["GN_FUSED"] = "0"
    try:
        with FlopCounterMode(display=False) as counter, torch.inference_mode():
            model.predict_next(state.expand(candidates, -1), torch.zeros(candidates, action_dim, device=state.device))
    finally:
        if previous is None:
            os.environ.pop("GN_FUSED")
        else:
            os.environ["GN_FUSED"] = previous
    return counter.get_total_flops() * horizon / 1e9


def naive_objective(model: DynamicsModel, reward: TaskReward, state: torch.Tensor) -> Objective:
    """The straightforward loop the optimised objective is compared with: ``torch.no_grad`` (not inference mode),
    the state repeated (copied) per candidate, the actions sliced per step from ``[B, H, A]``, no chunking."""

    def objective(actions: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            current = state.repeat(actions.shape[0], 1)
            total = torch.zeros(actions.shape[0], device=state.device)
            alive = torch.ones(actions.shape[0], dtype=torch.bool, device=state.device)
            for t in range(actions.shape[1]):
                following = model.predict_next(current, actions[:, t])
                step = reward(current, actions[:, t], following)
                total = total + torch.where(alive, step.reward, torch.zeros_like(step.reward))
                alive = alive & ~step.terminated
                current = following
            return torch.nan_to_num(total, nan=-1e6)

    return objective


# --- 1. headline ----------------------------------------------------------------------------------
def headline(bench: PlanningBench) -> None:
    """``plan()`` time per planner x model at K, H; the ratio to the naive GN; GFLOP; objective vs naive loop."""
    config = bench.config
    cells, functions, repeats, evaluations = [], {}, {}, {}
    for model_name in bench.available(config.models):
        factory = bench.objective_factory(model_name)
        for planner_name in config.planners:
            if model_name == "gn128" and planner_name != "random_shooting":
                continue  # the naive baseline: one objective call per plan is enough for the model ratio
            planner = bench.planner(planner_name, config.candidates, config.horizon, config.iterations)
            cell = (model_name, planner_name)
            cells.append(cell)
            functions[cell] = lambda p=planner, f=factory: p.plan(f(bench.state_np))
            repeats[cell] = bench.repeats_for(model_name)
            evaluations[cell] = planner.plan(factory(bench.state_np)).evaluations
    # every cell timed in rounds: the ratios between models hold even when the machine's speed drifts
    timings = timed_interleaved(functions, repeats)
    rows = []
    for model_name, planner_name in cells:
        timing = dict(timings[model_name, planner_name])
        seconds = timing.pop("seconds")
        row = {"model": model_name, "planner": planner_name, "evaluations": evaluations[model_name, planner_name]}
        row.update(timing)
        if ("mlp", planner_name) in timings:
            row["paired_ratio_to_mlp"] = paired_ratio(seconds, timings["mlp", planner_name]["seconds"])
        rows.append(row)
        print(f"  headline {model_name:7s} {planner_name:16s} {timing['median_ms']:9.1f} ms", flush=True)
    # Ratio to the naive GN's cost per evaluated sequence (its random-shooting plan evaluates K of them).
    naive_rows = [r for r in rows if r["model"] == "gn128"]
    if naive_rows:
        per_sequence = naive_rows[0]["median_ms"] / naive_rows[0]["evaluations"]
        for row in rows:
            row["ratio_to_gn128"] = row["median_ms"] / (per_sequence * row["evaluations"])
    gflop = {
        name: model_gflop_per_plan(model, bench.state, config.candidates, config.horizon)
        for name, model in bench.models.items()
    }
    naive = {}
    for name in ("gn", "mlp"):
        if name in bench.models:
            model = bench.models[name]
            actions = torch.rand(config.candidates, config.horizon, len(bench.low), device=bench.device) * 2 - 1
            optimised = build_objective(model, bench.reward, bench.state, ObjectiveConfig(config.chunk_size))
            plain = naive_objective(model, bench.reward, bench.state)
            fast = timed(lambda o=optimised, a=actions: o(a), config.repeats)
            slow = timed(lambda o=plain, a=actions: o(a), config.repeats)
            naive[name] = {
                "objective_ms": fast["median_ms"],
                "naive_objective_ms": slow["median_ms"],
                "ratio": fast["median_ms"] / slow["median_ms"],
            }
    bench.results["headline"] = {"rows": rows, "gflop_per_plan": gflop, "objective_vs_naive": naive}


# --- 2. sweep -------------------------------------------------------------------------------------
def sweep(bench: PlanningBench) -> None:
    """Random shooting time over K (at H) and over H (at K), per sweep model."""
    config = bench.config
    rows = []
    points = [(k, config.horizon) for k in config.sweep_candidates]
    points += [(config.candidates, h) for h in config.sweep_horizons if h != config.horizon]
    for model_name in bench.available(config.sweep_models):
        factory = bench.objective_factory(model_name)
        for candidates, horizon in points:
            planner = bench.planner("random_shooting", candidates, horizon, 1)
            timing = timed(lambda p=planner, f=factory: p.plan(f(bench.state_np)), bench.repeats_for(model_name))
            rows.append(
                {
                    "model": model_name,
                    "candidates": candidates,
                    "horizon": horizon,
                    **timing,
                    "us_per_model_step": 1e3 * timing["median_ms"] / (candidates * horizon),
                }
            )
            print(
                f"  sweep    {model_name:7s} K={candidates:5d} H={horizon:3d} {timing['median_ms']:9.1f} ms",
                flush=True,
            )
    bench.results["sweep"] = rows


# --- 3. profile -----------------------------------------------------------------------------------
def profile(bench: PlanningBench) -> None:
    """torch.profiler of one GN objective call (top operators), its split, cProfile of one oracle call."""
    config = bench.config
    result: dict[str, Any] = {}
    actions = torch.rand(config.candidates, config.horizon, len(bench.low), device=bench.device) * 2 - 1
    if "gn" in bench.models:
        objective = build_objective(bench.models["gn"], bench.reward, bench.state, ObjectiveConfig(config.chunk_size))
        objective(actions)
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as profiler:
            objective(actions)
        events = sorted(profiler.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
        total = sum(e.self_cpu_time_total for e in events) or 1.0
        result["gn_operators"] = [
            {
                "op": e.key,
                "self_ms": e.self_cpu_time_total / 1e3,
                "share": e.self_cpu_time_total / total,
                "calls": e.count,
            }
            for e in events[:12]
        ]
        result["gn_split"] = plan_split(bench, bench.models["gn"], actions)
    oracle_profile = cProfile.Profile()
    objective = bench.oracle.objective(bench.state_np)
    oracle_profile.enable()
    objective(actions)
    oracle_profile.disable()
    stats = pstats.Stats(oracle_profile)
    entries = sorted(stats.stats.items(), key=lambda item: item[1][2], reverse=True)[:8]  # type: ignore[attr-defined]
    total = sum(value[2] for value in stats.stats.values()) or 1.0  # type: ignore[attr-defined]
    result["oracle_functions"] = [
        {
            "function": f"{os.path.basename(key[0])}:{key[2]}",
            "tottime_ms": 1e3 * value[2],
            "share": value[2] / total,
        }
        for key, value in entries
    ]
    bench.results["profile"] = result


def plan_split(bench: PlanningBench, model: DynamicsModel, actions: torch.Tensor) -> dict[str, float]:
    """Median ms of the H model steps alone, of the H reward evaluations alone, of planner sampling alone."""
    config = bench.config
    states = bench.state.expand(config.candidates, -1).contiguous()
    steps = actions.transpose(0, 1).contiguous()

    def model_only() -> None:
        with torch.inference_mode():
            current = states
            for t in range(config.horizon):
                current = model.predict_next(current, steps[t])

    def reward_only() -> None:
        with torch.inference_mode():
            for t in range(config.horizon):
                bench.reward(states, steps[t], states)

    planner = bench.planner("random_shooting", config.candidates, config.horizon, 1, seed=0)
    zero = torch.zeros(config.candidates, device=bench.device)
    return {
        "model_steps_ms": timed(model_only, config.repeats)["median_ms"],
        "reward_ms": timed(reward_only, config.repeats)["median_ms"],
        "planner_sampling_ms": timed(lambda: planner.plan(lambda a: zero), config.repeats)["median_ms"],
    }

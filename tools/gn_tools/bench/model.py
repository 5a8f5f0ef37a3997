"""Model benchmark (``scripts/bench_model``): data from the simulator core, no ROS.

Collects transitions with :func:`gn_tools.collect.collect_transitions` (the simulator core under random
actions and/or a crude scripted gait), trains every preset on the same healthy data, and measures:

* (``NAME*E``: an ensemble of E independently seeded members of preset NAME, predicting their mean;
  member 0 is the single model of the same seed)
* parameters, training throughput (training windows per second of gradient steps, i.e.
  transitions/s for one-step presets), inference time of ``predict_next`` on 1000 graphs;
* one-step and H-step open-loop errors on held-out healthy episodes, zero-shot on a crippled
  joint (strength 0: half_cheetah ``bthigh``, ant ``hip_1``) and on the ``blocks`` terrain, and
  after fine-tuning a copy of each model (its preset's ``finetune`` settings, normaliser kept)
  on 2,000 transitions of the faulted robot (other episodes than the test set's).

Every data set has its own seed; episodes are 200 steps (or end earlier: ant termination, or
leaving the block field). The H-step error starts from every 5th step of the held-out episodes
and rolls the model open loop on the recorded actions. Timings are wall clock and depend on
what else runs on the machine; ``--threads`` is 1 by default.

Errors are reported two ways: ``norm`` = MSE over the state dimensions that vary, each divided by
the variance of the true change over the same horizon on the held-out healthy data (1.0 = as bad
as predicting the average change; the zero-change baseline is printed for reference), and
``rmse`` = root mean square error over all state dimensions in state units (SI: m, rad, m/s,
rad/s mixed, dominated by the velocities).

torch, the models and the collector are imported where they are used: ``--help`` needs only the flags.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gn_tools.jsonio import write_json
from gn_tools.progress import ProgressTracker

if TYPE_CHECKING:
    from gn_model.model import ForwardModel
    from gn_model.training import TrainProgress, TransitionData

DEFAULT_CRIPPLED_JOINT = {"half_cheetah": "bthigh", "ant": "hip_1"}


# --- metrics ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorScales:
    """Per-dimension variances of the true change over 1 and H steps (held-out healthy data)."""

    one_step: np.ndarray
    """[S] variance of s_{t+1} - s_t (0 for constant dimensions)."""
    horizon: np.ndarray
    """[S] variance of s_{t+H} - s_t."""
    horizon_steps: int
    """H"""


def error_scales(data: TransitionData, horizon: int) -> ErrorScales:
    windows = data.windows(horizon)
    change = data.next_states[windows[:, -1]] - data.states[windows[:, 0]]
    return ErrorScales(data.deltas.var(axis=0), change.var(axis=0), horizon)


def _errors(predicted: np.ndarray, true: np.ndarray, variance: np.ndarray) -> dict[str, float]:
    varying = variance > 1e-12
    squared = np.square(predicted - true)
    return {
        "norm": float(np.mean(squared[:, varying] / variance[varying])),
        "rmse": float(np.sqrt(np.mean(squared))),
    }


def evaluate(
    model: ForwardModel | None, data: TransitionData, scales: ErrorScales, stride: int = 5
) -> dict[str, dict[str, float]]:
    """One-step and H-step open-loop errors of ``model`` on ``data`` (None: zero-change baseline).

    H-step: from every ``stride``-th start of a run of H consecutive transitions, the model is
    rolled out on the recorded actions and its s_{t+H} compared with the recorded one.
    """
    horizon = scales.horizon_steps
    windows = data.windows(horizon)[::stride]
    if model is None:
        one_step = data.states
        final = data.states[windows[:, 0]]
    else:
        import torch

        with torch.inference_mode():
            device = model.device
            states = torch.as_tensor(data.states, dtype=torch.float32, device=device)
            actions = torch.as_tensor(data.actions, dtype=torch.float32, device=device)
            one_step = np.concatenate(
                [
                    model.predict_next(states[i : i + 4096], actions[i : i + 4096]).cpu().numpy()
                    for i in range(0, len(states), 4096)
                ]
            )
            start = states[torch.as_tensor(windows[:, 0], device=device)]
            rollout_actions = actions[torch.as_tensor(windows, device=device)]
            final = model.rollout(start, rollout_actions)[:, -1].cpu().numpy()
    return {
        "one_step": _errors(one_step, data.next_states, scales.one_step),
        f"{horizon}_step": _errors(final, data.next_states[windows[:, -1]], scales.horizon),
    }


def inference_ms(model: ForwardModel, batch: int = 1000, repeats: int = 20) -> dict[str, float]:
    """Wall time of ``predict_next`` on ``batch`` graphs under inference mode (ms: median, min)."""
    import torch

    generator = torch.Generator().manual_seed(0)
    state = torch.randn(batch, model.state_dim, generator=generator).to(model.device)
    action = (torch.rand(batch, model.action_dim, generator=generator) * 2 - 1).to(model.device)
    times = []
    with torch.inference_mode():
        for _ in range(3):
            model.predict_next(state, action)
        for _ in range(repeats):
            started = time.perf_counter()
            model.predict_next(state, action)
            if model.device.type == "cuda":
                torch.cuda.synchronize(model.device)
            times.append(time.perf_counter() - started)
    return {"median": 1e3 * float(np.median(times)), "min": 1e3 * float(np.min(times))}


# --- the benchmark ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BenchmarkConfig:
    """Command-line settings of the benchmark."""

    robot: str = "half_cheetah"
    """``half_cheetah`` or ``ant``."""
    presets: tuple[str, ...] = ("paper", "gn_decoders", "mlp", "mlp_tuned")
    """Presets to train and compare."""
    train_transitions: int = 10000
    """Healthy training transitions (20% of the episodes are the trainer's validation split)."""
    test_transitions: int = 2000
    """Transitions of every held-out test set (healthy, crippled, blocks)."""
    finetune_transitions: int = 2000
    """Faulted transitions used for fine-tuning."""
    episode_steps: int = 200
    """Episode length of the collected data."""
    policy: str = "mixed"
    """``random``, ``gait`` or ``mixed``."""
    epochs: int | None = None
    """Override every preset's training epochs (None: the preset's)."""
    finetune_epochs: int | None = None
    """Override every preset's fine-tuning epochs."""
    horizon: int = 15
    """Open-loop horizon of the multi-step error."""
    faults: tuple[str, ...] = ("cripple", "blocks")
    """Faults to evaluate zero-shot and after fine-tuning."""
    seed: int = 0
    """Seed of the data, the weights and the training."""
    threads: int = 1
    """torch.set_num_threads. 1 by default: with other processes on the same cores (the other
    nodes, other jobs) two OpenMP threads were measured up to 25x slower than one."""
    device: str = "cpu"
    """Torch device."""
    bfloat16: bool = True
    """Also time and score each model with its core in bfloat16 (``set_planning_dtype``)."""


def run_benchmark(config: BenchmarkConfig, log: Callable[[str], None] = print) -> dict:
    """Run everything; returns the JSON-ready results."""
    import torch

    from gn_model.ensemble import EnsembleModel, member_seed
    from gn_model.presets import build_model, preset
    from gn_model.training import Trainer
    from gn_robot.topology import robot_topology
    from gn_tools.collect import collect_transitions

    torch.set_num_threads(config.threads)
    robot, seed = config.robot, config.seed
    started = time.perf_counter()
    joint = DEFAULT_CRIPPLED_JOINT[robot]
    steps = config.episode_steps

    def gather(name: str, count: int, offset: int, **fault: object) -> TransitionData:
        t0 = time.perf_counter()
        data = collect_transitions(
            robot, count, seed + offset, steps, config.policy, first_episode=offset * 10000, **fault
        )
        log(
            f"[bench] collected {name}: {len(data)} transitions, {len(np.unique(data.episodes))} episodes "
            f"({time.perf_counter() - t0:.1f} s)"
        )
        return data

    tracker = ProgressTracker(len(config.presets), unit="presets", phase="collecting data")
    train = gather("healthy train", config.train_transitions, 0)
    tests = {"healthy": gather("healthy test", config.test_transitions, 1)}
    fault_kwargs = {"cripple": {"crippled_joint": joint}, "blocks": {"terrain_seed": seed + 12345}}
    finetune_sets = {}
    for number, fault in enumerate(config.faults):
        tests[fault] = gather(f"{fault} test", config.test_transitions, 2 + 2 * number, **fault_kwargs[fault])
        finetune_sets[fault] = gather(
            f"{fault} fine-tune", config.finetune_transitions, 3 + 2 * number, **fault_kwargs[fault]
        )
    scales = error_scales(tests["healthy"], config.horizon)
    results: dict[str, dict] = {"zero_change": {name: evaluate(None, data, scales) for name, data in tests.items()}}

    for name in config.presets:
        preset_name, size = parse_preset_spec(name)
        chosen = preset(preset_name)
        train_config = (
            chosen.train if config.epochs is None else dataclasses.replace(chosen.train, epochs=config.epochs)
        )
        members = []
        outcomes = []
        for member in range(size):
            member_train = dataclasses.replace(train_config, seed=member_seed(seed, member))
            one = build_model(
                chosen.model.architecture,
                preset_name,
                robot_topology(robot),
                config.device,
                seed=member_seed(seed, member),
            )
            what = f"{name} member {member + 1}/{size}" if size > 1 else name
            log(f"[bench] training {what}: {one.num_parameters():,} parameters, {member_train.epochs} epochs")
            tracker.advance(0, phase=f"training {what}", detail="")
            outcomes.append(Trainer(one, member_train).fit(train, progress=_progress_logger(log, name, tracker)))
            members.append(one)
        model = members[0] if size == 1 else EnsembleModel(members)
        outcome = _summed(outcomes)
        tracker.advance(0, phase=f"evaluating {name}", detail="")
        entry: dict = {
            "description": chosen.description,
            "parameters": model.num_parameters(),
            "train": {
                "seconds": outcome.seconds,
                "epochs": outcome.epochs,
                "transitions_per_second": outcome.transitions_per_second,
                "train_loss": outcome.train_loss,
                "validation_loss": outcome.validation_loss,
                "validation_mse": outcome.validation_mse,
            },
            "inference_ms_1000": inference_ms(model),
            "zero_shot": {test: evaluate(model, data, scales) for test, data in tests.items()},
            "fine_tuned": {},
        }
        if config.bfloat16:
            model.set_planning_dtype(torch.bfloat16)
            entry["bfloat16"] = {
                "inference_ms_1000": inference_ms(model),
                "healthy": evaluate(model, tests["healthy"], scales),
            }
            model.set_planning_dtype(None)
        for fault, data in finetune_sets.items():
            tuned = copy.deepcopy(model)
            tune_config = (
                chosen.finetune
                if config.finetune_epochs is None
                else dataclasses.replace(chosen.finetune, epochs=config.finetune_epochs)
            )
            tuned_members = [tuned] if size == 1 else list(tuned.members)
            tune_seconds = 0.0
            for member, one in enumerate(tuned_members):
                member_tune = dataclasses.replace(tune_config, seed=member_seed(seed, member))
                tune_seconds += Trainer(one, member_tune).fit(data, fit_normaliser=False).seconds
            entry["fine_tuned"][fault] = evaluate(tuned, tests[fault], scales)
            entry["fine_tuned"][fault]["seconds"] = tune_seconds
        results[name] = entry
        tracker.advance(1)
        log(
            f"[bench] {name}: healthy 1-step {entry['zero_shot']['healthy']['one_step']['norm']:.4f}, "
            f"{config.horizon}-step {entry['zero_shot']['healthy'][f'{config.horizon}_step']['norm']:.4f} "
            f"({time.perf_counter() - started:.0f} s so far)"
        )
    tracker.close()
    return {
        "settings": _settings(config),
        "machine": {
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "device": config.device,
        },
        "crippled_joint": joint,
        "data": {"train": len(train), **{f"test_{k}": len(v) for k, v in tests.items()}},
        "seconds": time.perf_counter() - started,
        "results": results,
    }


def parse_preset_spec(spec: str) -> tuple[str, int]:
    """``NAME`` -> (NAME, 1); ``NAME*E`` -> (NAME, E): an ensemble of E members of preset NAME
    (:class:`gn_model.ensemble.EnsembleModel`). ValueError for a bad count or an unknown preset."""
    from gn_model.presets import preset

    name, star, count = spec.partition("*")
    size = 1
    if star:
        if not count.isdigit() or int(count) < 1:
            raise ValueError(f"{spec!r}: an ensemble is PRESET*E with E >= 1")
        size = int(count)
    preset(name)  # ValueError naming the valid presets
    return name, size


def _summed(outcomes: list) -> TrainSummary:
    """One preset's training summary: the members' seconds added, their throughput and losses averaged."""
    count = len(outcomes)
    return TrainSummary(
        seconds=sum(o.seconds for o in outcomes),
        epochs=outcomes[0].epochs,
        transitions_per_second=sum(o.transitions_per_second for o in outcomes) / count,
        train_loss=sum(o.train_loss for o in outcomes) / count,
        validation_loss=sum(o.validation_loss for o in outcomes) / count,
        validation_mse=sum(o.validation_mse for o in outcomes) / count,
    )


@dataclass(frozen=True)
class TrainSummary:
    """What the report keeps of a preset's training (of all members for an ensemble)."""

    seconds: float
    epochs: int
    transitions_per_second: float
    train_loss: float
    validation_loss: float
    validation_mse: float


def _progress_logger(
    log: Callable[[str], None], name: str, tracker: ProgressTracker | None = None
) -> Callable[[TrainProgress], None]:
    def report(progress: TrainProgress) -> None:
        if tracker is not None:
            tracker.advance(
                0, detail=f"epoch {progress.epoch}/{progress.epochs}, validation {progress.validation_loss:.4g}"
            )
        if progress.epoch == progress.epochs or progress.epoch % max(1, progress.epochs // 5) == 0:
            log(
                f"[bench]   {name} epoch {progress.epoch}/{progress.epochs}: train {progress.train_loss:.4g}, "
                f"validation {progress.validation_loss:.4g} ({progress.seconds:.0f} s)"
            )

    return report


def _settings(config: BenchmarkConfig) -> dict:
    return {field.name: getattr(config, field.name) for field in dataclasses.fields(config)}


def format_table(report: dict) -> str:
    """The results as two fixed-width text tables (normalised errors, then RMSE)."""
    horizon = report["settings"]["horizon"]
    faults = report["settings"]["faults"]
    results = report["results"]
    columns = [("healthy", "zero_shot", "healthy")]
    for fault in faults:
        columns += [(f"{fault} 0-shot", "zero_shot", fault), (f"{fault} tuned", "fine_tuned", fault)]
    lines = []
    for unit in ("norm", "rmse"):
        header = f"{'preset':<12}{'params':>10}{'train s':>9}{'trans/s':>9}{'ms/1000':>9}"
        for title, _, _ in columns:
            header += f" | {title:^17}"
        lines.append(
            f"errors: {unit} ({'MSE / variance of the true change' if unit == 'norm' else 'state units'}); "
            f"each cell: 1-step / {horizon}-step"
        )
        lines.append(header)
        lines.append("-" * len(header))
        for name, entry in results.items():
            if name == "zero_change":
                row = f"{'zero-change':<12}{'':>10}{'':>9}{'':>9}{'':>9}"
            else:
                row = (
                    f"{name:<12}{entry['parameters']:>10,}{entry['train']['seconds']:>9.0f}"
                    f"{entry['train']['transitions_per_second']:>9.0f}{entry['inference_ms_1000']['median']:>9.1f}"
                )
            for _, kind, test in columns:
                cell = entry.get(test) if name == "zero_change" else entry[kind].get(test)
                if name == "zero_change" and kind == "fine_tuned":
                    cell = None
                row += " | " + (
                    f"{cell['one_step'][unit]:>8.4f}/{cell[f'{horizon}_step'][unit]:<8.4f}" if cell else f"{'':17}"
                )
            lines.append(row)
        lines.append("")
    precise = [(name, entry) for name, entry in results.items() if "bfloat16" in entry]
    if precise:
        lines.append(f"bfloat16 core (set_planning_dtype): ms/1000 and healthy 1-step / {horizon}-step norm")
        for name, entry in precise:
            cell, float32_ms = entry["bfloat16"], entry["inference_ms_1000"]["median"]
            lines.append(
                f"{name:<12}{cell['inference_ms_1000']['median']:>9.1f} ms (float32 {float32_ms:.1f})"
                f"   {cell['healthy']['one_step']['norm']:.4f} / {cell['healthy'][f'{horizon}_step']['norm']:.4f}"
            )
        lines.append("")
    return "\n".join(lines)


def _cells(entry: dict, columns: list[tuple[str, str, str]], zero_change: bool) -> list[dict | None]:
    cells = []
    for _, kind, test in columns:
        cell = entry.get(test) if zero_change else entry[kind].get(test)
        cells.append(None if zero_change and kind == "fine_tuned" else cell)
    return cells


def _sample_sd(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def seeds_table(reports: dict[str, dict]) -> str:
    """Markdown: every preset's normalised 1-step / H-step errors, mean ± sample sd over the seeds'
    reports (same settings apart from the seed); the lowest mean of each column in bold (zero-change
    excluded)."""
    first = next(iter(reports.values()))
    horizon, faults = first["settings"]["horizon"], first["settings"]["faults"]
    columns = [("healthy", "zero_shot", "healthy")]
    for fault in faults:
        columns += [(f"{fault} 0-shot", "zero_shot", fault), (f"{fault} tuned", "fine_tuned", fault)]
    names = list(first["results"])
    stats: dict[str, list[tuple[float, float, float, float] | None]] = {}
    for name in names:
        per_seed = [_cells(r["results"][name], columns, name == "zero_change") for r in reports.values()]
        row = []
        for index in range(len(columns)):
            cells = [cells[index] for cells in per_seed]
            if any(c is None for c in cells):
                row.append(None)
                continue
            one = np.array([c["one_step"]["norm"] for c in cells])
            many = np.array([c[f"{horizon}_step"]["norm"] for c in cells])
            row.append((float(one.mean()), _sample_sd(one), float(many.mean()), _sample_sd(many)))
        stats[name] = row
    best_one = [
        min((stats[n][i][0] for n in names if n != "zero_change" and stats[n][i]), default=None)
        for i in range(len(columns))
    ]
    best_many = [
        min((stats[n][i][2] for n in names if n != "zero_change" and stats[n][i]), default=None)
        for i in range(len(columns))
    ]
    lines = [
        f"Normalised error, mean ± sd over seeds {', '.join(reports)} (each cell: 1-step / {horizon}-step; "
        "bold: the lowest mean of the column)",
        "",
        "| preset | " + " | ".join(title for title, _, _ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for name in names:
        cells = []
        for index, value in enumerate(stats[name]):
            if value is None:
                cells.append("")
                continue
            one = f"{value[0]:.3f} ± {value[1]:.3f}"
            many = f"{value[2]:.3f} ± {value[3]:.3f}"
            if name != "zero_change" and value[0] == best_one[index]:
                one = f"**{one}**"
            if name != "zero_change" and value[2] == best_many[index]:
                many = f"**{many}**"
            cells.append(f"{one} / {many}")
        lines.append(f"| {name.replace('_', '-') if name == 'zero_change' else name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def merge_seed_reports(paths: list[str]) -> dict[str, dict]:
    """The seeds every ``--seeds`` report of ``paths`` holds, ``{seed: report}``, each with the presets of
    all files (the first file's entry where two have the same preset). The files must differ in their
    presets only: the same robot, data sizes, policy, horizon, faults ... (ValueError otherwise)."""
    import json

    loaded = []
    for path in paths:
        with open(path) as report_file:
            loaded.append((path, json.load(report_file)["seeds"]))
    common = [seed for seed in loaded[0][1] if all(seed in seeds for _, seeds in loaded)]
    if not common:
        raise ValueError(f"no seed is in every one of {', '.join(paths)}")

    def data_settings(report: dict) -> dict:
        return {k: v for k, v in report["settings"].items() if k not in ("seed", "presets")}

    merged: dict[str, dict] = {}
    for seed in common:
        first = copy.deepcopy(loaded[0][1][seed])
        for path, seeds in loaded[1:]:
            if data_settings(seeds[seed]) != data_settings(first):
                raise ValueError(f"{path} seed {seed}: other settings than {paths[0]} (only the presets may differ)")
            for name, entry in seeds[seed]["results"].items():
                first["results"].setdefault(name, entry)
        merged[seed] = first
    return merged


def paired_table(reports: dict[str, dict], reference: str) -> str:
    """Markdown: every preset against ``reference`` on the same seeds' data (a paired comparison): the
    ratio of its normalised error to the reference's, as a change in % of the geometric mean over seeds
    (``exp(mean log(preset / reference)) - 1``) with the 95 % t interval of that mean, and in how many
    seeds the preset had the lower error. Ratios, not differences, because the errors of one cell range
    over orders of magnitude between seeds (a diverging open-loop rollout); their logarithms are what
    is roughly normal."""
    from gn_tools.experiments.seeds import mean_interval

    first = next(iter(reports.values()))
    if reference not in first["results"]:
        raise ValueError(f"reference preset {reference!r} is not in the reports ({', '.join(first['results'])})")
    horizon, faults = first["settings"]["horizon"], first["settings"]["faults"]
    columns = [("healthy", "zero_shot", "healthy")]
    for fault in faults:
        columns += [(f"{fault} 0-shot", "zero_shot", fault), (f"{fault} tuned", "fine_tuned", fault)]
    names = [n for n in first["results"] if n not in ("zero_change", reference)]
    lines = [
        f"Error relative to {reference} on the same data: change of the geometric mean ratio over seeds "
        f"{', '.join(reports)} [95 % t interval], and seeds with a lower error than {reference} "
        f"(each cell: 1-step; {horizon}-step)",
        "",
        "| preset | " + " | ".join(title for title, _, _ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for name in names:
        cells = []
        for _, kind, test in columns:
            parts = []
            for metric in ("one_step", f"{horizon}_step"):
                log_ratios = []
                for report in reports.values():
                    ours = report["results"][name][kind][test][metric]["norm"]
                    theirs = report["results"][reference][kind][test][metric]["norm"]
                    log_ratios.append(math.log(ours / theirs))
                stats = mean_interval(log_ratios)
                wins = sum(value < 0 for value in log_ratios)

                def percent(log_ratio: float) -> str:
                    return f"{100.0 * math.expm1(log_ratio):+.0f}"

                interval = (
                    f" [{percent(stats['mean'] - stats['ci95'])}, {percent(stats['mean'] + stats['ci95'])}]"
                    if stats["ci95"] is not None
                    else ""
                )
                parts.append(f"{percent(stats['mean'])} %{interval} {wins}/{len(log_ratios)}")
            cells.append("; ".join(parts))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_model", description=__doc__.split("\n\n")[0])
    defaults = BenchmarkConfig()
    parser.add_argument("--robot", default=defaults.robot, choices=("half_cheetah", "ant"))
    parser.add_argument(
        "--presets",
        default=",".join(defaults.presets),
        help="comma list of gn_model presets (gn_model/presets.py); NAME*E: an ensemble of E members of NAME, "
        "each trained and fine-tuned on its own, predicting their mean (gn_model/ensemble.py)",
    )
    parser.add_argument("--train-transitions", type=int, default=defaults.train_transitions)
    parser.add_argument("--test-transitions", type=int, default=defaults.test_transitions)
    parser.add_argument("--finetune-transitions", type=int, default=defaults.finetune_transitions)
    parser.add_argument("--episode-steps", type=int, default=defaults.episode_steps)
    parser.add_argument("--policy", default=defaults.policy, help="random, gait or mixed (gn_tools.collect)")
    parser.add_argument("--epochs", type=int, default=None, help="override every preset's training epochs")
    parser.add_argument("--finetune-epochs", type=int, default=None, help="override every preset's fine-tuning epochs")
    parser.add_argument("--horizon", type=int, default=defaults.horizon)
    parser.add_argument("--faults", default=",".join(defaults.faults), help="comma list of cripple, blocks (or '')")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--seeds",
        help="comma list: the benchmark once per seed (data, weights, training), the report keyed by seed and "
        "rewritten after each (rerunning with the same --out skips the seeds done), and a table of mean ± sd",
    )
    parser.add_argument("--threads", type=int, default=defaults.threads)
    parser.add_argument("--device", default=defaults.device)
    parser.add_argument("--no-bfloat16", action="store_true", help="skip the bfloat16 planning-precision check")
    parser.add_argument(
        "--out", default=None, help="JSON report path (default: runs/bench_model-<robot>-<time>.json in the repo)"
    )
    parser.add_argument(
        "--table",
        help="comma list of --seeds reports (same data settings, other presets): print their merged mean ± sd "
        "table and the paired comparison with --versus; runs nothing",
    )
    parser.add_argument("--versus", default="mlp_tuned", help="the reference preset of --table's paired comparison")
    args = parser.parse_args(argv)
    if args.table:
        try:
            merged = merge_seed_reports([path for path in args.table.split(",") if path])
            print(seeds_table(merged))
            print(paired_table(merged, args.versus))
        except (OSError, ValueError, KeyError) as error:
            print(f"[bench] ERROR: --table: {error}", file=sys.stderr)
            return 2
        return 0
    from gn_tools.collect import POLICIES

    if args.policy not in POLICIES:
        parser.error(f"unknown policy {args.policy!r}; valid: {', '.join(POLICIES)}")
    presets = tuple(p for p in args.presets.split(",") if p)
    for name in presets:
        try:
            parse_preset_spec(name)
        except ValueError as error:
            parser.error(str(error))
    faults = tuple(f for f in args.faults.split(",") if f)
    unknown = set(faults) - {"cripple", "blocks"}
    if unknown:
        parser.error(f"unknown faults {sorted(unknown)}; valid: cripple, blocks")
    config = BenchmarkConfig(
        robot=args.robot,
        presets=presets,
        train_transitions=args.train_transitions,
        test_transitions=args.test_transitions,
        finetune_transitions=args.finetune_transitions,
        episode_steps=args.episode_steps,
        policy=args.policy,
        epochs=args.epochs,
        finetune_epochs=args.finetune_epochs,
        horizon=args.horizon,
        faults=faults,
        seed=args.seed,
        threads=args.threads,
        device=args.device,
        bfloat16=not args.no_bfloat16,
    )
    command = " ".join(["scripts/bench_model", *(argv if argv is not None else sys.argv[1:])])
    runs = os.path.join(os.environ.get("GN_REPO", "."), "runs")
    out = args.out or os.path.join(runs, f"bench_model-{args.robot}-{time.strftime('%Y%m%d-%H%M%S')}.json")
    if args.seeds:
        try:
            seeds = [int(seed) for seed in args.seeds.split(",") if seed.strip()]
        except ValueError:
            parser.error(f"--seeds takes comma-separated integers, got {args.seeds!r}")
        return _run_seeds(config, seeds, out, command)
    report = run_benchmark(config)
    report["command"] = command
    write_json(out, report)
    print()
    print(format_table(report))
    print(f"[bench] {report['command']}: {report['seconds']:.0f} s; report written to {out}")
    return 0


def _run_seeds(config: BenchmarkConfig, seeds: list[int], out: str, command: str) -> int:
    """One benchmark per seed into one report (``{"seeds": {seed: report}}``), resumed from ``out``."""
    import json

    from gn_tools.provenance import commit

    with open(out) if os.path.exists(out) else open(os.devnull) as previous_file:
        text = previous_file.read()
    report = json.loads(text) if text else {"seeds": {}}
    base = {k: v for k, v in _settings(config).items() if k != "seed"}
    for seed in seeds:
        if str(seed) in report["seeds"]:
            previous = {k: v for k, v in report["seeds"][str(seed)]["settings"].items() if k != "seed"}
            if json.loads(json.dumps(previous)) != json.loads(json.dumps(base)):
                print(f"[bench] ERROR: {out} holds seed {seed} with other settings; use another --out", file=sys.stderr)
                return 2
            print(f"[bench] seed {seed}: already in {out}")
            continue
        print(f"[bench] seed {seed} ({len(report['seeds'])} of {len(seeds)} done)")
        one = run_benchmark(dataclasses.replace(config, seed=seed))
        one.update(command=command, commit=commit())
        report["seeds"][str(seed)] = one
        write_json(out, report)
    chosen = {str(seed): report["seeds"][str(seed)] for seed in seeds}
    print()
    print(seeds_table(chosen))
    print(f"[bench] {command}: report written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

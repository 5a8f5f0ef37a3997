"""Retraining-schedule benchmark (``scripts/bench_training``): what a schedule costs and what it buys.

The model node retrains on its whole aggregated buffer every ``train_every`` transitions. This replays
that offline, with no ROS: one seeded data stream from the simulator core (the ``mixed`` policy of
:mod:`gn_tools.collect`, 200-step episodes), a model retrained on the first n transitions at
n = train_every, 2 train_every, ... (warm start, normaliser re-fitted, as the node does), once per
schedule:

* ``epochs:E``: E passes over the buffer (the node's ``epochs_per_update``; today's default E = 30);
* ``steps:K[:R]``: K mini-batch steps whatever the buffer's size (``gradient_steps_per_update``), a
  share R of every batch from the transitions new since the last update (``recent_fraction``).

A schedule may end in ``@B``: the trainer's validation split holds out blocks of B consecutive steps
instead of whole episodes (``validation_block``); ``@all``: nothing is held out, every update trains on
the whole buffer (``validation_fraction`` 0; the test set is the only held-out data).

**Replaying a recorded run** (``--stream DIR --init CHECKPOINT``): the stream is the transitions of a
run's model ``data_dir`` (e.g. ``<run>/model`` of a live-fault experiment), in the order the robot made
them; the model starts from ``CHECKPOINT`` (its preset is the checkpoint's, its normaliser kept) and
trains with its preset's fine-tuning values, as an experiment's fine-tuning run does; the test set is
the run's transitions after the first ``--transitions`` (after a live fault: the changed robot's next
steps, which no update saw).

After every update the model's one-step and H-step open-loop errors on a held-out healthy test set
(another seed) are measured (normalised: MSE over the varying dimensions / variance of the true
change; see ``scripts/bench_model``), with the update's wall time and the training throughput. Every
(preset, schedule, seed) run is written to the JSON report as it finishes; rerunning with the same
``--out`` skips the runs already there. Timings are wall clock, one torch thread by default.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gn_tools.jsonio import write_json
from gn_tools.provenance import commit, machine

if TYPE_CHECKING:
    from gn_model.training import TransitionData

NO_HOLDOUT = -1
"""``Schedule.validation_block`` of ``@all``: no validation split."""


@dataclass(frozen=True)
class Schedule:
    """One retraining schedule: ``epochs`` passes, or ``gradient_steps`` steps (``recent_fraction``)."""

    epochs: int = 0
    gradient_steps: int = 0
    recent_fraction: float = 0.0
    validation_block: int = 0
    """> 0: the validation split holds out blocks of this many steps (``@B``); 0: whole episodes;
    :data:`NO_HOLDOUT` (``@all``): nothing is held out."""

    @property
    def name(self) -> str:
        block = {NO_HOLDOUT: "@all", 0: ""}.get(self.validation_block, f"@{self.validation_block}")
        if self.gradient_steps:
            recent = f":{self.recent_fraction:g}" if self.recent_fraction else ""
            return f"steps:{self.gradient_steps}{recent}{block}"
        return f"epochs:{self.epochs}{block}"

    @classmethod
    def parse(cls, text: str) -> Schedule:
        """``epochs:E[@B]`` or ``steps:K[:R][@B]``; ValueError with the expected form."""
        schedule, separator, block_text = text.strip().partition("@")
        parts = schedule.split(":")
        try:
            block = (NO_HOLDOUT if block_text == "all" else int(block_text)) if separator else 0
            if block >= 1 or block == NO_HOLDOUT or not separator:
                if parts[0] == "epochs" and len(parts) == 2 and int(parts[1]) >= 1:
                    return cls(epochs=int(parts[1]), validation_block=block)
                if parts[0] == "steps" and len(parts) in (2, 3) and int(parts[1]) >= 1:
                    recent = float(parts[2]) if len(parts) == 3 else 0.0
                    if 0.0 <= recent < 1.0:
                        return cls(gradient_steps=int(parts[1]), recent_fraction=recent, validation_block=block)
        except ValueError:
            pass
        raise ValueError(
            f"bad schedule {text!r}: expected epochs:E (E >= 1) or steps:K[:R] (K >= 1, 0 <= R < 1), "
            "optionally followed by @B (validation blocks of B >= 1 steps) or @all (no validation split)"
        )


@dataclass(frozen=True)
class TrainingBenchConfig:
    """Command-line settings of the benchmark."""

    robot: str = "half_cheetah"
    """``half_cheetah`` or ``ant``."""
    presets: tuple[str, ...] = ("gn_decoders", "mlp")
    """Model presets (their batch size and learning rate; the schedule sets epochs or steps)."""
    schedules: tuple[Schedule, ...] = (Schedule(epochs=30), Schedule(gradient_steps=2000))
    """Retraining schedules to compare (the first is the reference)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds of the data stream, the weights and the batches."""
    transitions: int = 20000
    """Size of the aggregated buffer at the last update."""
    train_every: int = 2000
    """Transitions between two updates."""
    test_transitions: int = 2000
    """Held-out healthy test transitions (another seed than the stream's)."""
    horizon: int = 15
    """Open-loop horizon of the multi-step error."""
    threads: int = 1
    """torch.set_num_threads."""
    stream: str = ""
    """A model ``data_dir`` whose transitions are the stream (and, after ``transitions``, the test set);
    '' : collected from the simulator core."""
    init: tuple[str, ...] = ()
    """With ``stream``: checkpoints to fine-tune from (each its own preset; replaces ``presets``)."""

    def settings(self) -> dict:
        """What a report's runs must share (a replay's keys only when replaying: older reports resume)."""
        settings = {
            "robot": self.robot,
            "transitions": self.transitions,
            "train_every": self.train_every,
            "test_transitions": self.test_transitions,
            "horizon": self.horizon,
            "threads": self.threads,
        }
        if self.stream:
            settings.update(stream=str(Path(self.stream).resolve()), init=[str(Path(p).resolve()) for p in self.init])
            del settings["test_transitions"]  # the test set is the rest of the stream
        return settings


def recorded_stream(data_dir: str | Path, transitions: int) -> tuple[TransitionData, TransitionData]:
    """``(stream, test)``: the first ``transitions`` of a model ``data_dir`` in the order they were made
    (episode, step), and the rest; ValueError if there is no rest."""
    from gn_model.buffer import TransitionBuffer

    if not Path(data_dir).is_dir():
        raise ValueError(f"--stream {data_dir}: no such directory (a model data_dir, e.g. <run>/model)")
    with TransitionBuffer(data_dir) as buffer:
        data = buffer.snapshot()
    data = data.subset(np.lexsort((data.steps, data.episodes)))
    if len(data) <= transitions:
        raise ValueError(f"--stream {data_dir} has {len(data)} transitions: --transitions must be fewer")
    return data.subset(np.arange(transitions)), data.subset(np.arange(transitions, len(data)))


def run_one(
    config: TrainingBenchConfig, preset_name: str, schedule: Schedule, seed: int, log: Callable[[str], None] = print
) -> dict:
    """One (preset, schedule, seed) replay of the aggregation loop; the JSON-ready record."""
    import torch

    from gn_model.presets import build_model, preset
    from gn_model.serialisation import load_checkpoint
    from gn_model.training import Trainer
    from gn_robot.topology import robot_topology
    from gn_tools.bench.model import error_scales, evaluate
    from gn_tools.collect import collect_transitions

    torch.set_num_threads(config.threads)
    if config.stream:
        stream, test = recorded_stream(config.stream, config.transitions)
    else:
        stream = collect_transitions(config.robot, config.transitions, seed, 200, "mixed")
        test = collect_transitions(config.robot, config.test_transitions, seed + 1, 200, "mixed", first_episode=10000)
    scales = error_scales(test, config.horizon)
    if preset_name in config.init:  # a checkpoint: fine-tuned with its preset's values, its normaliser kept
        model = load_checkpoint(preset_name, "cpu")
        chosen = preset(model.config.preset)
        base, fit_normaliser = chosen.finetune, None
    else:
        chosen = preset(preset_name)
        model = build_model(chosen.model.architecture, preset_name, robot_topology(config.robot), "cpu", seed=seed)
        base, fit_normaliser = chosen.train, True
    train_config = dataclasses.replace(
        base,
        epochs=schedule.epochs,
        gradient_steps=schedule.gradient_steps,
        recent_fraction=schedule.recent_fraction,
        validation_block=max(schedule.validation_block, 0),
        validation_fraction=0.0 if schedule.validation_block == NO_HOLDOUT else base.validation_fraction,
        seed=seed,
    )
    label = model.config.preset if preset_name in config.init else preset_name
    updates = []
    for size in range(config.train_every, config.transitions + 1, config.train_every):
        data = stream.subset(np.arange(size))
        trainer = Trainer(model, train_config)  # one seed for every update, as in the node (a stable split)
        result = trainer.fit(data, fit_normaliser=fit_normaliser, recent=min(config.train_every, size))
        errors = evaluate(model, test, scales)
        updates.append(
            {
                "buffer": size,
                "seconds": result.seconds,
                "gradient_steps": result.gradient_steps,
                "transitions_per_second": result.transitions_per_second,
                "validation_mse": result.validation_mse,
                "train_transitions": result.train_transitions,
                "one_step": errors["one_step"]["norm"],
                "horizon_step": errors[f"{config.horizon}_step"]["norm"],
            }
        )
        log(
            f"[bench_training] {label} {schedule.name} seed {seed}: buffer {size}, "
            f"{result.gradient_steps} steps in {result.seconds:.1f} s, test 1-step {updates[-1]['one_step']:.4f}, "
            f"{config.horizon}-step {updates[-1]['horizon_step']:.4f}"
        )
    return {
        "preset": label,
        "schedule": schedule.name,
        "seed": seed,
        "training_s": sum(u["seconds"] for u in updates),
        "gradient_steps": sum(u["gradient_steps"] for u in updates),
        "final_one_step": updates[-1]["one_step"],
        "final_horizon_step": updates[-1]["horizon_step"],
        "updates": updates,
    }


THROUGHPUT_CASES = (
    ("gn_decoders", 64), ("gn_best", 64), ("gn_fast", 64), ("mlp", 512), ("mlp_tuned", 128),
    ("mlp", 64), ("gn_decoders", 512), ("gn_best", 512), ("gn_decoders", 128), ("gn_best", 128), ("mlp", 128),
)  # fmt: skip
"""(preset, batch size) pairs of ``--throughput``: each preset at its own batch and at the others' (gn_decoders:
the default GN)."""


def throughput(robot: str = "half_cheetah", transitions: int = 8000, threads: int = 1, rounds: int = 3) -> list[dict]:
    """Training transitions per second of gradient steps (2 epochs on ``transitions``) per preset and batch.

    The cases run in ``rounds`` (each round every case once, in turn): a row has the median over rounds and, for
    a GN, ``vs_mlp_same_batch``, the median over rounds of its throughput over the ``mlp`` preset's at the same
    batch size in the same round (this machine's speed drifts by tens of percent within minutes)."""
    import torch

    from gn_model.presets import build_model, preset
    from gn_model.training import Trainer
    from gn_robot.topology import robot_topology
    from gn_tools.bench.planning.timing import paired_ratio
    from gn_tools.collect import collect_transitions

    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    torch.set_num_threads(threads)
    data = collect_transitions(robot, transitions, 0, 200, "mixed")
    measured: dict[tuple[str, int], list[float]] = {case: [] for case in THROUGHPUT_CASES}
    for round_number in range(1, rounds + 1):
        for name, batch in THROUGHPUT_CASES:
            chosen = preset(name)
            model = build_model(chosen.model.architecture, name, robot_topology(robot), "cpu", seed=0)
            result = Trainer(model, dataclasses.replace(chosen.train, epochs=2, batch_size=batch)).fit(data)
            measured[(name, batch)].append(result.transitions_per_second)
            print(
                f"[bench_training] round {round_number}/{rounds} {name} batch {batch}: "
                f"{result.transitions_per_second:.0f} transitions/s",
                flush=True,
            )
    rows = []
    for name, batch in THROUGHPUT_CASES:
        values = measured[(name, batch)]
        row = {
            "preset": name,
            "batch": batch,
            "default_batch": preset(name).train.batch_size,
            "transitions_per_second": round(float(np.median(values))),
            "per_round": [round(value) for value in values],
        }
        mlp = measured.get(("mlp", batch))
        if name.startswith("gn") and mlp:
            row["vs_mlp_same_batch"] = round(paired_ratio(values, mlp), 3)
        rows.append(row)
    return rows


def _key(preset_name: str, schedule: str, seed: int) -> str:
    return f"{preset_name}|{schedule}|{seed}"


def run_benchmark(config: TrainingBenchConfig, out: Path, command: str, log: Callable[[str], None] = print) -> dict:
    """Every (preset, schedule, seed) not yet in ``out``; the report is rewritten after each."""
    import torch

    report = json.loads(out.read_text()) if out.exists() else {}
    settings = config.settings()
    if report and report.get("settings") != settings:
        raise ValueError(f"{out} holds runs of other settings ({report.get('settings')}); use another --out")
    report.setdefault("settings", settings)
    report.setdefault("runs", {})
    report["machine"] = {"torch": torch.__version__, **machine()}
    todo = [
        (name, schedule, seed)
        for seed in config.seeds
        for name in (config.init or config.presets)
        for schedule in config.schedules
        if _key(name, schedule.name, seed) not in report["runs"]
    ]
    log(f"[bench_training] {len(todo)} run(s) to do, {len(report['runs'])} already in {out}")
    for number, (name, schedule, seed) in enumerate(todo, 1):
        started = time.perf_counter()
        log(f"[bench_training] run {number}/{len(todo)}: {name} {schedule.name} seed {seed}")
        record = run_one(config, name, schedule, seed, log)
        record.update(command=command, commit=commit(), wall_s=time.perf_counter() - started)
        report["runs"][_key(name, schedule.name, seed)] = record
        write_json(out, report)
    return report


def _mean_spread(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.4f}"
    return f"{np.mean(values):.4f} ± {np.std(values, ddof=1):.4f}"


def format_table(report: dict) -> str:
    """Per preset and schedule: final errors (mean ± seed std), training seconds, steps, throughput."""
    horizon = report["settings"]["horizon"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for record in report["runs"].values():
        groups.setdefault((record["preset"], record["schedule"]), []).append(record)
    lines = [
        f"| preset | schedule | seeds | test 1-step | test {horizon}-step | training s (all updates) | "
        "last update s | gradient steps | transitions/s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (name, schedule), records in sorted(groups.items()):
        throughput = [u["transitions_per_second"] for r in records for u in r["updates"]]
        lines.append(
            f"| {name} | {schedule} | {len(records)} | {_mean_spread([r['final_one_step'] for r in records])} | "
            f"{_mean_spread([r['final_horizon_step'] for r in records])} | "
            f"{np.mean([r['training_s'] for r in records]):.0f} | "
            f"{np.mean([r['updates'][-1]['seconds'] for r in records]):.1f} | "
            f"{np.mean([r['gradient_steps'] for r in records]):.0f} | {np.median(throughput):.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="scripts/bench_training",
        description=__doc__.split("\n\n")[0],
        epilog="example: scripts/bench_training --schedules epochs:30,steps:2000,steps:2000:0.25 --seeds 0,1,2",
    )
    defaults = TrainingBenchConfig()
    parser.add_argument("--robot", default=defaults.robot, choices=("half_cheetah", "ant"))
    parser.add_argument("--presets", default=",".join(defaults.presets), help="comma list of gn_model presets")
    parser.add_argument(
        "--schedules",
        default=",".join(s.name for s in defaults.schedules),
        help="comma list of epochs:E and steps:K[:R] (K steps per update, share R of each batch from new data)",
    )
    parser.add_argument("--seeds", default=",".join(map(str, defaults.seeds)), help="comma list of seeds")
    parser.add_argument("--transitions", type=int, default=defaults.transitions, help="buffer size at the last update")
    parser.add_argument("--train-every", type=int, default=defaults.train_every, help="transitions between updates")
    parser.add_argument("--test-transitions", type=int, default=defaults.test_transitions)
    parser.add_argument("--horizon", type=int, default=defaults.horizon)
    parser.add_argument("--threads", type=int, default=defaults.threads)
    parser.add_argument(
        "--stream",
        type=Path,
        metavar="DIR",
        help="replay a recorded run: the transitions of this model data_dir (e.g. <run>/model) are the stream, "
        "those after --transitions the test set",
    )
    parser.add_argument(
        "--init",
        action="append",
        default=[],
        metavar="CHECKPOINT",
        help="with --stream: fine-tune this checkpoint (its preset's fine-tuning values; one per preset) instead "
        "of training --presets from scratch; repeatable",
    )
    parser.add_argument("--out", type=Path, help="JSON report (default runs/bench_training-<robot>.json); resumed")
    parser.add_argument(
        "--table", type=Path, nargs="+", metavar="REPORT", help="only print the table of these reports (merged)"
    )
    parser.add_argument(
        "--throughput", type=Path, metavar="JSON", help="only measure training throughput per preset and batch size"
    )
    parser.add_argument("--rounds", type=int, default=3, help="with --throughput: every case this many times, in turn")
    args = parser.parse_args(argv)
    if args.throughput:
        write_json(args.throughput, throughput(args.robot, threads=args.threads, rounds=args.rounds))
        return 0
    if args.table:
        reports = [json.loads(path.read_text()) for path in args.table]
        if any(r["settings"] != reports[0]["settings"] for r in reports):
            parser.error("the reports were made with different settings")
        merged = {"settings": reports[0]["settings"], "runs": {k: v for r in reports for k, v in r["runs"].items()}}
        print(format_table(merged))
        return 0
    from gn_model.presets import preset

    try:
        schedules = tuple(Schedule.parse(text) for text in args.schedules.split(",") if text)
        presets = tuple(p for p in args.presets.split(",") if p)
        for name in presets:
            preset(name)
        seeds = tuple(int(s) for s in args.seeds.split(",") if s)
    except ValueError as error:
        parser.error(str(error))
    if not (schedules and presets and seeds):
        parser.error("--presets, --schedules and --seeds need at least one value each")
    if not 2 <= args.train_every <= args.transitions:
        parser.error("--train-every must be in [2, --transitions]")
    if args.init and not args.stream:
        parser.error("--init needs --stream (a recorded run to fine-tune on)")
    missing = [path for path in args.init if not Path(path).is_file()]
    if missing:
        parser.error(f"--init: no such checkpoint {', '.join(map(str, missing))}")
    config = TrainingBenchConfig(
        robot=args.robot,
        presets=presets,
        schedules=schedules,
        seeds=seeds,
        transitions=args.transitions,
        train_every=args.train_every,
        test_transitions=args.test_transitions,
        horizon=args.horizon,
        threads=args.threads,
        stream=str(args.stream or ""),
        init=tuple(str(path) for path in args.init),
    )
    out = args.out or Path(os.environ.get("GN_REPO", ".")) / "runs" / f"bench_training-{args.robot}.json"
    command = " ".join(["scripts/bench_training", *(argv if argv is not None else sys.argv[1:])])
    try:
        report = run_benchmark(config, out, command)
    except ValueError as error:
        print(f"[bench_training] ERROR: {error}", file=sys.stderr)
        return 2
    print(format_table(report))
    print(f"[bench_training] report: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``scripts/experiment NAME [--smoke | --scale X | --steps N] [--set KEY=VALUE ...] [--out DIR]``.

Parses the command line, builds the experiment (:func:`~gn_tools.experiments.config.build_experiment`)
and runs it (:func:`~gn_tools.experiments.run.run_experiment`). Exit status 0: done (or the dry
run's plan printed); 2: a definition or run error (the message says which file, key and value);
130: interrupted (``results.json`` keeps the finished runs).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gn_tools.experiments.config import build_experiment
from gn_tools.experiments.dispatch import ENGINES
from gn_tools.experiments.run import OUTPUT_DIR, run_experiment
from gn_tools.experiments.schema import KINDS, ExperimentError
from gn_tools.experiments.seeds import run_seeds, seed_config, seed_reuse
from gn_tools.paths import timestamped


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="scripts/experiment",
        description="Run one of the paper's experiments (learning_curve: Fig. 4, zero_shot: Fig. 5, fine_tuning: "
        "Fig. 6) as whole-stack runs; results.json, table.md and plots in runs/experiments/<name>_<time>/.",
        epilog="examples: scripts/experiment learning_curve --smoke; scripts/experiment zero_shot --steps 20000 "
        "--set evaluate.steps=3000 --set episode_steps=500; scripts/experiment fine_tuning --reuse "
        "runs/experiments/zero_shot_<time> --device cuda",
    )
    parser.add_argument("name", help=f"{', '.join(KINDS)}, or an experiment YAML file")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--smoke", action="store_true", help="the YAML's smoke budgets (about a minute per experiment)")
    budget.add_argument("--scale", type=float, help="multiply every step count of the paper-size budgets by X")
    budget.add_argument("--steps", type=int, help="scale so that the main run has N samples (train.steps; adapt.steps)")
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a key after scaling (dotted, YAML value), e.g. train.train_every=500; repeatable",
    )
    parser.add_argument("--models", help="comma-separated ARCH[:PRESET], e.g. gn:paper,mlp:mlp_paper,gn")
    parser.add_argument("--tasks", help="comma-separated tasks of config/experiments/tasks.yaml")
    parser.add_argument(
        "--bounds",
        help="comma-separated reference controllers run in every cell beside the models: oracle (the MPC on the "
        "true physics), random (uniform random actions); = --set bounds.methods=...",
    )
    parser.add_argument("--seed", type=int, help="seed of the simulator, the model and the planner")
    parser.add_argument(
        "--seeds",
        help="comma-separated seeds: the whole experiment once per seed (OUT/seed_<s>/), reported as mean and 95 %% "
        "confidence interval across them",
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="local",
        help="with --seeds: run the seeds one after the other here (local) or as tasks of a Ray cluster (ray)",
    )
    parser.add_argument(
        "--ray-address",
        help="the Ray cluster to use (e.g. auto, or HEAD:6379); default: start a local instance on this machine",
    )
    parser.add_argument(
        "--cpus-per-run", type=float, default=2.0, help="CPUs Ray reserves for each seed's runs (default 2)"
    )
    parser.add_argument("--device", help="torch device of the model node and the MPC (cpu, cuda)")
    parser.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="DIR",
        help="take the healthy models of an earlier experiment output (its results.json checkpoints); repeatable",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="output directory (default runs/experiments/<name>_<time>); one that holds this experiment's "
        "results.json is resumed: finished runs are skipped, an interrupted one is run again",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the runs and their parameters, start nothing")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    changes = {
        key: getattr(args, key) for key in ("models", "tasks", "seed", "device") if getattr(args, key) is not None
    }
    try:
        if args.seeds is not None:
            try:
                changes["seeds"] = [int(seed) for seed in args.seeds.split(",") if seed.strip()]
            except ValueError:
                raise ExperimentError(f"--seeds takes comma-separated integers, got {args.seeds!r}") from None
        settings = list(args.settings)
        if args.bounds is not None:  # before the --set values, so that --set bounds.steps=... still applies
            settings.insert(0, f"bounds.methods={args.bounds}")
        config = build_experiment(args.name, args.smoke, args.scale, args.steps, settings, changes)
        command = " ".join(["scripts/experiment", *(sys.argv[1:] if argv is None else argv)])
        if config.seeds and args.dry_run:
            print(f"[experiment] seeds {list(config.seeds)}, each as planned here for seed {config.seeds[0]}:")
            first = config.seeds[0]  # with that seed's --reuse (its seed_<s> directory, {seed} filled in)
            run_experiment(seed_config(config, first), None, seed_reuse(args.reuse, first), dry_run=True)
        elif config.seeds:
            out = args.out or timestamped(OUTPUT_DIR, f"{config.kind}_seeds_")
            run_seeds(
                config,
                out,
                args.reuse,
                command=command,
                engine=args.engine,
                address=args.ray_address,
                cpus_per_run=args.cpus_per_run,
            )
        else:
            if args.engine != "local":
                raise ExperimentError("--engine ray dispatches seeds: give --seeds (or seeds: in the YAML)")
            run_experiment(config, args.out, args.reuse, dry_run=args.dry_run, command=command)
    except ExperimentError as error:
        print(f"[experiment] ERROR: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "[experiment] interrupted; results.json keeps the finished runs: the same command with --out "
            "<its output directory> resumes it",
            file=sys.stderr,
        )
        return 130
    return 0

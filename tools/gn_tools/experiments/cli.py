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
from gn_tools.experiments.run import run_experiment
from gn_tools.experiments.schema import KINDS, ExperimentError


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
    parser.add_argument("--seed", type=int, help="seed of the simulator, the model and the planner")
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
        config = build_experiment(args.name, args.smoke, args.scale, args.steps, args.settings, changes)
        command = " ".join(["scripts/experiment", *(sys.argv[1:] if argv is None else argv)])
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

"""``scripts/experiment_export OUT DEST``: the small files of an experiment output, for the repo.

An output of ``scripts/experiment`` holds, besides its numbers, every run's bag, logs and transition
buffer (tens of MB per run). What ``docs/results`` keeps is what a reader needs to trace a number:
``results.json``, ``table.md`` and the plots, at the top and in every ``seed_<s>/``; with
``checkpoints`` also each run's final weights (``<run>/model/checkpoint.pt``, or a policy's
``<run>/checkpoint.pt``) at the same place as in the output, so that ``--reuse DEST`` finds them
(:func:`gn_tools.experiments.plan.reused_checkpoints` looks for a moved output's checkpoints there)
and a later session can continue from the healthy models without training them again.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

SMALL_FILES = ("results.json", "table.md")
"""Copied from the output's top and from every seed directory, with the plots (``*.png``)."""
CHECKPOINT_PLACES = ("model/checkpoint.pt", "checkpoint.pt")
"""Where a run directory holds its final weights: the model node's data_dir, a policy's training run."""


def experiment_dirs(out: Path) -> list[Path]:
    """The output itself and its seed directories (those its ``results.json`` lists); of an unfinished
    output only the seeds that started (a stopped experiment's later seeds have no directory yet)."""
    results = json.loads((out / "results.json").read_text())
    seeds = [out / relative for relative in (results.get("per_seed") or {}).values()]
    if results.get("status") != "done":
        seeds = [directory for directory in seeds if directory.is_dir()]
    return [out, *seeds]


def export(out: Path, dest: Path, checkpoints: bool = False, force: bool = False) -> list[Path]:
    """Copy the small files of ``out`` into ``dest``; returns the files written (relative to ``dest``).

    ValueError (nothing copied) if ``out`` is not a finished-or-running experiment output, a finished one
    lacks a seed directory, or ``dest`` already holds files and ``force`` is False."""
    out, dest = Path(out), Path(dest)
    if not (out / "results.json").is_file():
        raise ValueError(f"{out}: no results.json (not a scripts/experiment output)")
    try:
        directories = experiment_dirs(out)
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{out}/results.json cannot be read: {error}") from None
    if dest.exists() and any(dest.iterdir()) and not force:
        raise ValueError(f"{dest} is not empty (--force overwrites the files it exports)")
    plan: list[Path] = []
    for directory in directories:
        if not directory.is_dir():
            raise ValueError(f"{directory}: listed in {out}/results.json but missing")
        plan += [directory / name for name in SMALL_FILES if (directory / name).is_file()]
        plan += sorted(directory.glob("*.png"))
        if checkpoints:
            for run_dir in sorted(p for p in directory.iterdir() if p.is_dir() and not p.name.startswith("seed_")):
                plan += [run_dir / place for place in CHECKPOINT_PLACES if (run_dir / place).is_file()]
    written = []
    for source in plan:
        relative = source.relative_to(out)
        target = dest / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)
        written.append(relative)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="scripts/experiment_export",
        description="Copy an experiment output's results.json, table.md and plots (per seed too) into DEST.",
    )
    parser.add_argument("out", type=Path, help="the output directory of scripts/experiment")
    parser.add_argument("dest", type=Path, help="where to copy them (e.g. docs/results/experiments/NAME)")
    parser.add_argument(
        "--checkpoints", action="store_true", help="also every run's final weights, where --reuse finds them"
    )
    parser.add_argument("--force", action="store_true", help="write into a DEST that already holds files")
    args = parser.parse_args(argv)
    try:
        written = export(args.out, args.dest, args.checkpoints, args.force)
    except ValueError as error:
        print(f"[experiment_export] ERROR: {error}", file=sys.stderr)
        return 2
    size = sum((args.dest / path).stat().st_size for path in written)
    print(f"[experiment_export] {len(written)} files, {size / 1e6:.2f} MB into {args.dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

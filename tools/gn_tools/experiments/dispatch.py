"""Where a seeded experiment's runs execute: one after the other here, or as tasks of a Ray cluster.

Why Ray: it is the distributed engine the RL field already runs (RLlib, Tune), a local instance starts
with one call and no configuration, and a cluster is joined by address (``ray start --head`` on one
machine, ``ray start --address HEAD:6379`` on the others). Each task is one seed's whole experiment
(its runs share that seed's healthy models, so they stay together) and asks for ``cpus_per_run`` CPUs
(a run is a simulator, a trainer and a planner: 2 by default), so Ray never puts more runs on a
machine than its cores allow. Every task runs its nodes in its own ROS domain
(``ROS_DOMAIN_ID`` = the caller's + 1 + the task's index, modulo 233) with discovery on localhost, so
runs sharing a machine never see each other.

A cluster's machines need the same checkout at the same path, set up (``scripts/setup``), and a
shared output directory for the bags and checkpoints to be readable from the head; ``results.json`` of
every seed comes back through Ray either way and is written here if the worker's is not visible.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from gn_tools.experiments.config import ExperimentConfig
from gn_tools.experiments.schema import ExperimentError

ENGINES = ("local", "ray")


@dataclass(frozen=True)
class SeedJob:
    """One seed's single-seed experiment."""

    seed: int
    config: ExperimentConfig
    out: Path
    reuse: Sequence[Path] = field(default_factory=tuple)
    command: str | None = None


def _run_job(job: SeedJob, domain_id: int | None, console: TextIO | None = None) -> dict[str, Any]:
    from gn_tools.experiments.run import run_experiment

    if domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # a run's nodes are all on one machine
    return run_experiment(job.config, job.out, job.reuse, console=console, command=job.command)


def dispatch(
    jobs: Sequence[SeedJob],
    engine: str,
    console: TextIO,
    address: str | None = None,
    cpus_per_run: float = 2.0,
) -> dict[int, dict[str, Any]]:
    """Run every job; seed -> its ``results.json`` content. ExperimentError names the seed that failed."""
    if engine not in ENGINES:
        raise ExperimentError(f"unknown engine {engine!r}; valid: {', '.join(ENGINES)}")
    if engine == "local":
        results = {}
        for job in jobs:
            print(f"[experiment] seed {job.seed}: {job.out}", file=console, flush=True)
            results[job.seed] = _run_job(job, None, console)
        return results
    return _dispatch_ray(jobs, console, address, cpus_per_run)


def _dispatch_ray(
    jobs: Sequence[SeedJob], console: TextIO, address: str | None, cpus_per_run: float
) -> dict[int, dict[str, Any]]:
    try:
        import ray
    except ImportError as error:
        raise ExperimentError(f"--engine ray needs the ray package ({error}); scripts/setup installs it") from None
    if not cpus_per_run > 0:
        raise ExperimentError(f"cpus per run must be > 0, got {cpus_per_run}")
    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address in (None, "", "local"):
                ray.init(include_dashboard=False, configure_logging=False)
            else:
                ray.init(address=address, include_dashboard=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise ExperimentError(f"cannot reach the Ray cluster at {address!r}: {error}") from None
    resources = ray.cluster_resources()
    print(
        f"[experiment] Ray: {len(jobs)} task(s) of {cpus_per_run:g} CPU(s) on {resources.get('CPU', 0):g} CPU(s), "
        f"{len(ray.nodes())} node(s)",
        file=console,
        flush=True,
    )
    if resources.get("CPU", 0) < cpus_per_run:
        raise ExperimentError(f"the Ray cluster has {resources.get('CPU', 0):g} CPUs, a run needs {cpus_per_run:g}")
    base = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    # Workers import gn_tools from this checkout whatever their environment (a test puts it on sys.path only).
    tools = str(Path(__file__).resolve().parents[2])
    python_path = os.pathsep.join(p for p in (tools, os.environ.get("PYTHONPATH", "")) if p)
    remote = ray.remote(num_cpus=cpus_per_run, max_retries=0)(_run_job).options(
        runtime_env={"env_vars": {"PYTHONPATH": python_path}}
    )
    try:
        references = {job.seed: remote.remote(job, (base + 1 + index) % 233, None) for index, job in enumerate(jobs)}
        results = {}
        for job in jobs:
            try:
                results[job.seed] = ray.get(references[job.seed])
            except ray.exceptions.RayTaskError as error:
                cause = error.cause if getattr(error, "cause", None) is not None else error
                raise ExperimentError(f"seed {job.seed} failed on the cluster: {cause}") from None
            local = Path(job.out) / "results.json"
            if not local.exists():  # the worker's disk is not this machine's: keep its numbers here
                local.parent.mkdir(parents=True, exist_ok=True)
                local.write_text(json.dumps(results[job.seed], indent=2) + "\n")
            print(f"[experiment] seed {job.seed}: {results[job.seed].get('status')}", file=console, flush=True)
        return results
    finally:
        if started_here:
            ray.shutdown()

"""What the planning benchmark measures: :class:`BenchConfig` (every field is a ``scripts/bench_planning`` flag)."""

from __future__ import annotations

from dataclasses import dataclass

PLANNERS = ("random_shooting", "cem", "mppi")
"""gn_mpc.planners.PLANNERS, written out: importing gn_mpc pulls torch, and ``--help`` should answer at once
(``parse_args`` checks every name against gn_mpc's)."""
LEARNED_MODELS = ("gn", "gn_fast", "gn128", "mlp")
MODELS = (*LEARNED_MODELS, "oracle")
PRESET_PREFIX = "preset:"
"""``preset:NAME`` is also a learned model: gn_model's preset NAME (e.g. a candidate of issue 14)."""
TORCH_SUFFIX = "@torch"
"""A learned model's name + ``@torch``: the same model with the GN's fused CPU kernel off (gn_model.fused), for
A/B timing in one run (``gn,gn@torch``)."""


@dataclass(frozen=True)
class BenchConfig:
    """What the benchmark measures (every field is a command-line flag)."""

    robot: str = "half_cheetah"
    """``half_cheetah`` or ``ant``."""
    planners: tuple[str, ...] = PLANNERS
    """Planners of the headline and the quality runs."""
    models: tuple[str, ...] = MODELS
    """Models of the headline: ``gn`` (the default GN preset, gn_decoders), ``gn_fast``, ``gn128`` (naive
    baseline), ``mlp``, ``oracle``, ``preset:NAME``; a learned one + ``@torch``: with the GN's fused kernel off."""
    candidates: int = 1000
    """K of the headline (per iteration for CEM and MPPI)."""
    horizon: int = 15
    """H of the headline, the sweep over K and the quality runs."""
    iterations: int = 3
    """CEM / MPPI iterations per plan in the headline."""
    repeats: int = 5
    """Timed plans per headline cell, after one warm-up plan (the oracle uses max(2, repeats // 2))."""
    chunk_size: int = 1000
    """Candidates per model call in the objective (:class:`gn_mpc.objective.ObjectiveConfig`)."""
    sweep_candidates: tuple[int, ...] = (100, 300, 1000, 3000)
    """K values of the sweep (random shooting, at ``horizon``)."""
    sweep_horizons: tuple[int, ...] = (5, 15, 30)
    """H values of the sweep (random shooting, at ``candidates``)."""
    sweep_models: tuple[str, ...] = ("gn", "mlp")
    """Models of the sweep."""
    profile: bool = True
    """Run the profile section."""
    quality_steps: int = 30
    """Control steps of each closed-loop episode (0: skip the quality section)."""
    quality_budgets: tuple[int, ...] = (150, 600)
    """Sequences evaluated per plan in the quality runs (CEM / MPPI split them over their iterations)."""
    quality_horizons: tuple[int, ...] = ()
    """H values of the quality runs (empty: ``horizon`` only)."""
    quality_oracle: bool = True
    """Include the oracle in the quality runs."""
    checkpoints: tuple[str, ...] = ()
    """gn_model checkpoint files (``<data_dir>/checkpoint.pt`` of a run) whose models join the quality runs:
    the return-versus-planning-time curve of a model trained online."""
    plot: str = "runs/bench_planning_quality.png"
    """PNG of the quality runs: return versus median planning time per model ('' : none)."""
    learned_steps: int = 0
    """Random transitions to train a GN and an MLP on for learned-model quality runs (0: skip)."""
    learned_epochs: int = 10
    """Training epochs of those models."""
    threads: int = 2
    """torch intra-op threads and oracle rollout threads."""
    device: str = "cpu"
    """Torch device of the learned models and the planners (the oracle always runs on the CPU)."""
    seed: int = 0
    """Seed of the state, the planners and the episodes."""
    output: str = "runs/bench_planning.json"
    """JSON result file ('' : none)."""
    wait_quiet: float = 0.0
    """Wait up to this many seconds for the 1-minute load average to fall below 0.7 before starting (other
    processes sharing the cores inflate every timing; the report shows the load and a calibration GEMM)."""


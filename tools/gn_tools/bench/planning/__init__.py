"""Planning benchmark: time per action of every planner on the GN, the MLP and the oracle; what dominates it;
and the control quality of each planner at several budgets (return versus planning time).

Run ``scripts/bench_planning`` (``python -m gn_tools.bench.planning``; ``--help`` lists the flags). Defaults take a
few minutes on 2 CPU cores; results go to a JSON file and a printed table. Sections:

1. headline: ``plan()`` wall time (objective construction included) at K candidates, H steps, for every
   planner x model; CEM/MPPI evaluate K sequences per iteration. The learned models are gn_model's presets with
   untrained weights (the cost of a forward pass does not depend on the weights): ``gn`` = the GN preset gn_model
   measured best, its default (``gn_decoders``; ``gn_best`` before 2026-12-22: pass ``preset:gn_best``),
   ``gn_fast`` = its smaller GN preset for planning (``gn_fast``: 0.36x the FLOPs), ``gn128`` = the naive
   baseline GN of the project's first measurement (hidden (128, 128), latents 128: about 55 GFLOP per plan;
   timed with random shooting only), ``mlp`` = the (512, 512) MLP. ``vs gn128`` = time /
   (gn128's time per evaluated sequence x evaluations), measured in the same run; ``vs mlp`` = the median over
   rounds of time / the MLP's time in the same round (the cells are timed in rounds, one plan of each in turn,
   so a slow spell of a shared machine falls on every model alike); the optimised objective is also compared
   with a naive rollout loop.
2. sweep: random shooting time over K (at H) and over H (at K), per model.
3. profile: torch.profiler of one GN plan (top operators), cProfile of one oracle plan, and the split of a plan
   into model steps / reward / planner sampling.
4. quality: a closed-loop episode on the simulator per planner and budget (evaluations per plan) with the oracle
   (and, with ``--learned-steps N``, with a GN and an MLP trained briefly on N random transitions).

Modules: :mod:`~gn_tools.bench.planning.config` (the flags), :mod:`~gn_tools.bench.planning.context` (robot, state,
models, planners), :mod:`~gn_tools.bench.planning.timing` (sections 1-3), :mod:`~gn_tools.bench.planning.quality`
(section 4), :mod:`~gn_tools.bench.planning.report` (table and plot), :mod:`~gn_tools.bench.planning.runner`
(sections in order, command line).
"""

from gn_tools.bench.planning.config import LEARNED_MODELS, MODELS, BenchConfig
from gn_tools.bench.planning.report import format_report, plot_quality
from gn_tools.bench.planning.runner import main, parse_args, run

__all__ = ["LEARNED_MODELS", "MODELS", "BenchConfig", "format_report", "main", "parse_args", "plot_quality", "run"]

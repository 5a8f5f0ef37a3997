"""A frozen model's prediction error on the transitions of its own zero-shot run (Figure 5's k-step error).

The model node of a frozen run (``evaluate``) never trains, but it stores every transition it sees in
its ``data_dir`` (:class:`gn_model.buffer.TransitionBuffer`). :func:`frozen_model_errors` loads them and
the checkpoint the run started from, and measures the model's one-step error and its open-loop error
over the planner's horizon H (from every 5th step, rolled out on the recorded actions), as
``scripts/bench_model`` does (:func:`gn_tools.bench.model.evaluate`): ``norm`` = MSE over the varying
state dimensions, each divided by the variance of the true change over the same horizon *in this
run's transitions* (1.0: as bad as predicting the average change), ``rmse`` in state units.

The transitions are the model's own closed loop on the new dynamics (its MPC chose the actions), so
two models of one task are measured on different data: each number says how well a model predicts
what its planner runs into, not a ranking on a common test set.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

ERROR_STRIDE = 5
"""H-step windows start at every 5th step of the run (as in bench_model)."""


def frozen_model_errors(data_dir: Path, checkpoint: str, horizon: int) -> dict[str, Any] | None:
    """One-step and ``horizon``-step errors of ``checkpoint`` on the transitions in ``data_dir`` (None: no
    window of ``horizon`` consecutive transitions there)."""
    import torch

    from gn_model.buffer import TransitionBuffer
    from gn_model.serialisation import load_checkpoint
    from gn_tools.bench.model import error_scales, evaluate

    if not Path(data_dir).is_dir():
        return None
    with TransitionBuffer(data_dir) as buffer:
        data = buffer.snapshot()
    windows = len(data.windows(horizon)) if len(data) else 0
    if windows == 0:
        return None
    torch.set_num_threads(1)  # beside the next run's nodes
    model = load_checkpoint(checkpoint, "cpu")
    errors = evaluate(model, data, error_scales(data, horizon), stride=ERROR_STRIDE)
    return {
        "transitions": len(data),
        "horizon": horizon,
        "windows": (windows + ERROR_STRIDE - 1) // ERROR_STRIDE,
        "one_step_norm": errors["one_step"]["norm"],
        "one_step_rmse": errors["one_step"]["rmse"],
        "horizon_norm": errors[f"{horizon}_step"]["norm"],
        "horizon_rmse": errors[f"{horizon}_step"]["rmse"],
    }

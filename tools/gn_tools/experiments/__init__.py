"""The paper's experiments (section 4, Figures 4-6) as configurations of one runner. ROS-free.

``scripts/experiment NAME [--smoke | --scale X | --steps N] [--set KEY=VALUE ...] [--out DIR]``
runs an experiment of ``config/experiments/NAME.yaml`` as a sequence of whole-stack runs of
:func:`gn_tools.stack.run_stack` (the real sim, model and MPC nodes, the recorder, the fault
runner, the bag's analysis), each in its own run directory, then puts their analysis summaries
together: ``results.json``, ``table.md`` and PNG plots in ``runs/experiments/<name>_<time>/``.

Experiments (``experiment:`` in the YAML)
-----------------------------------------
- ``learning_curve`` (Figure 4): per model one *online run* on ``robot``: ``train.random_steps``
  uniform random actions, then (once the first model is trained on them: ``mpc.wait_for_weights``)
  the MPC on the newest weights while the model node retrains on the aggregated buffer every
  ``train.train_every`` new transitions (``mpc.random_steps``, ``model.train_every``). Result: the
  return of every complete episode against the samples (global steps) at its end; table at
  ``checkpoints`` evenly spaced sample counts.
- ``zero_shot`` (Figure 5): per robot of the tasks and per model one online run on the healthy
  robot (as above; or the checkpoint of an earlier output, ``--reuse``), then per task and model
  a *frozen run*: ``model.init_weights`` = that run's ``data_dir/checkpoint.pt``,
  ``model.train_every`` = :data:`~gn_tools.experiments.plan.FROZEN_TRAIN_EVERY` (never reached),
  ``mpc.random_steps`` 0, ``mpc.wait_for_weights``, for ``evaluate.steps`` steps. Result: mean and
  standard deviation of the complete episodes' returns per task and model (table, bar plot).
- ``fine_tuning`` (Figure 6): the healthy runs as for ``zero_shot``, then per task and model a
  *fine-tuning run* (init_weights = the healthy checkpoint, retrained on the task's data every
  ``adapt.train_every`` samples) and, with ``scratch: true``, a *from-scratch run* on the task
  (no init_weights, the same ``adapt.train_every``; the MPC acts randomly until its first
  weights). Result: return vs samples of both (table, one panel per task).

Tasks (``tasks:``) are names from ``config/experiments/tasks.yaml``: a robot, simulator
parameters set at start (e.g. ``terrain: blocks``) and a fault schedule (``at_step: 0``: in force
from the first control step; every injection's answer step is in ``results.json``).

Budgets: the YAML holds the paper-size values (100k samples). ``--scale X`` multiplies every step
count (``train.steps``, ``train.random_steps``, ``train.train_every``, ``evaluate.steps``,
``adapt.steps``, ``adapt.train_every``) by X; ``--steps N`` is ``--scale N / reference`` with
the reference ``train.steps`` (``adapt.steps`` for fine_tuning). The episode length is never
scaled. ``--set KEY=VALUE`` sets any key afterwards (dotted: ``--set train.train_every=500``).

Modules, in the order an experiment goes through them
-----------------------------------------------------
- :mod:`~gn_tools.experiments.schema`: the experiment and task file formats (every key) and
  their validation;
- :mod:`~gn_tools.experiments.config`: :class:`ExperimentConfig` from a file, ``--smoke``,
  ``--scale``/``--steps`` and ``--set``;
- :mod:`~gn_tools.experiments.plan`: the runs an experiment needs and their node parameters
  (training settings from ``gn_model.presets``);
- :mod:`~gn_tools.experiments.run`: executing the runs and keeping ``results.json`` current;
- :mod:`~gn_tools.experiments.records`: what is kept of one run, from its run directory;
- :mod:`~gn_tools.experiments.report`: the statistics, ``table.md`` and the plots (definitions);
- :mod:`~gn_tools.experiments.cli`: the command line (``python -m gn_tools.experiments``).
"""

from gn_tools.experiments.cli import main
from gn_tools.experiments.config import ExperimentConfig, build_experiment
from gn_tools.experiments.run import run_experiment
from gn_tools.experiments.schema import KINDS, ExperimentError

__all__ = ["KINDS", "ExperimentConfig", "ExperimentError", "build_experiment", "main", "run_experiment"]

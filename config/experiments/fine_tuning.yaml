# Paper Figure 6 (section 4.3): fine-tuning. Start from the healthy model (init_weights; trained
# online on the healthy robot like learning_curve, or --reuse DIR) on the task's robot, and let the
# model node fine-tune it on the new data every 20k samples; compare with training from scratch on
# the same task, retrained every 20k samples too (until its first weights the MPC acts randomly).
# Output: episode return vs samples per task (table, one plot per task).
# `scripts/experiment fine_tuning [--smoke | --scale X | --steps N] [--reuse DIR] [--tasks ...]`.
experiment: fine_tuning
description: "Figure 6: fine-tuning the healthy models every 20k samples vs training from scratch"
models: [gn:paper, mlp:mlp_paper]
tasks: [crippled_half_cheetah]     # the paper also shows crippled_ant and half_cheetah_blocks (--tasks)
seed: 0
episode_steps: 1000
planner: {planner: random_shooting, candidates: 1000, horizon: 15, iterations: 1}
train:                             # healthy pre-training run per robot and model
  steps: 100000
  random_steps: 10000
  train_every: 10000
  epochs_per_update: 0
adapt:
  steps: 100000                    # samples on the task (the paper's x axis; 5 fine-tunings)
  train_every: 20000               # paper: "we fine-tune each model after collecting 20k samples every time"
  epochs_per_update: 0             # 0: fine-tuning the preset's finetune epochs, learning rate and batch size
  learning_rate: 0.0
  batch_size: 0
  gradient_steps_per_update: 0     # > 0: every fine-tuning is this many batches from the current weights
  recent_fraction: 0.0             # with it: share of each batch from the data since the last fine-tuning
scratch: true                      # also train each model from scratch on the task (same train_every; random actions until its first retraining)
checkpoints: 5                     # table rows: every 20k samples
policy:                            # the model-free policies among models (trpo, nervenet): the healthy training
  samples: 100000                  # (then adapt.steps on each task, evaluated at every checkpoint)
  eval_every: 10000
  eval_episodes: 3
smoke:                             # --smoke: the same procedure, small (the repo's presets: faster)
  models: [gn:gn_decoders, mlp:mlp]
  episode_steps: 50
  planner: {candidates: 32, horizon: 4}
  train: {steps: 2500, random_steps: 100, train_every: 100, epochs_per_update: 1}  # the first training: ~10 s
  adapt: {steps: 600, train_every: 200, epochs_per_update: 1}
  checkpoints: 3
  policy: {samples: 512, eval_every: 256, eval_episodes: 1, n_steps: 256}

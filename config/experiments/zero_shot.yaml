# Paper Figure 5 (section 4.2): zero-shot transfer. Each model is trained online on the healthy
# robot (the learning-curve run; --reuse takes the checkpoints of an earlier learning_curve /
# zero_shot / fine_tuning output instead), then evaluated frozen (init_weights = that checkpoint,
# no retraining) on every task of config/experiments/tasks.yaml listed here. Output: mean return
# of the complete evaluation episodes per task and model (table, bar plot); the healthy tasks are
# the reference. `scripts/experiment zero_shot [--smoke | --scale X | --steps N] [--reuse DIR]`.
experiment: zero_shot
description: "Figure 5: zero-shot transfer of the healthy models to a crippled robot and to blocks"
models: [gn:paper, mlp:mlp_paper]
tasks: [healthy_half_cheetah, crippled_half_cheetah, half_cheetah_blocks, healthy_ant, crippled_ant]
seed: 0
episode_steps: 1000
planner: {planner: random_shooting, candidates: 1000, horizon: 15, iterations: 1}
train:                             # healthy training run per robot and model (= learning_curve's)
  steps: 100000
  random_steps: 10000
  train_every: 10000
  epochs_per_update: 0
evaluate:
  steps: 5000                      # per task and model: 5 episodes (the paper does not say how many)
policy:                            # the model-free policies among models (trpo, nervenet): train_policy's training
  samples: 100000                  # the paper trains every algorithm for 100k samples; --scale leaves this alone
  eval_every: 10000
  eval_episodes: 3
smoke:                             # --smoke: the same procedure, small (the repo's presets: faster)
  models: [gn:gn_decoders, mlp:mlp]
  episode_steps: 50
  planner: {candidates: 32, horizon: 4}
  train: {steps: 2500, random_steps: 100, train_every: 100, epochs_per_update: 1}  # the first training: ~10 s
  evaluate: {steps: 100}
  policy: {samples: 512, eval_every: 256, eval_episodes: 1, n_steps: 256}

# Paper Figure 4 (section 4.1): learning curve of the GN and the MLP forward model on the default
# half-cheetah, to 100k samples. One online run per model (Figure 1): uniform random actions
# first, then the MPC on the newest weights while the model node retrains on the aggregated
# buffer every `train_every` new transitions. Output: episode return vs samples (table at
# `checkpoints` evenly spaced sample counts, one plot with both curves).
# `scripts/experiment learning_curve [--smoke | --scale X | --steps N]`; format and every key:
# tools/gn_tools/experiments/schema.py.
experiment: learning_curve
description: "Figure 4: episode return vs samples, GN vs MLP, online learning with data aggregation"
robot: half_cheetah
models: [gn:paper, mlp:mlp_paper]  # ARCH[:PRESET]; the paper's GN and its MLP baseline on the same absolute state
seed: 0
episode_steps: 1000                # Gymnasium's episode length
planner:                           # section 3.3: random shooting. K and H are not in the paper (the mpc defaults)
  planner: random_shooting
  candidates: 1000
  horizon: 15
  iterations: 1
train:
  steps: 100000                    # paper: every algorithm trained for 100k samples
  random_steps: 10000              # the first iteration: random actions (its size is not in the paper)
  train_every: 10000               # one aggregation iteration (not in the paper): 10 retrainings to 100k
  epochs_per_update: 0             # 0: the preset's (paper 5, mlp_paper 60)
  learning_rate: 0.0               # 0: the preset's
  batch_size: 0                    # 0: the preset's
checkpoints: 10                    # table rows: every 10k samples
policy:                            # model-free policies among models (trpo, nervenet): trained for train.steps
  eval_episodes: 3                 # deterministic episodes per checkpoint's evaluation
  n_steps: 0                       # samples per TRPO update; 0: train_policy's 1024
smoke:                             # --smoke: the same procedure in 1-2 minutes on 2 cores, with the repo's
  models: [gn:gn_decoders, mlp:mlp]    # presets (the paper GN trains 20x slower; the first training pays a torch warm-up)
  episode_steps: 50
  planner: {candidates: 32, horizon: 4}
  train: {steps: 2000, random_steps: 100, train_every: 100, epochs_per_update: 1}  # first training: ~10 s
  checkpoints: 4
  policy: {eval_episodes: 1, n_steps: 250}

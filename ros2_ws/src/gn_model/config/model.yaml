# Parameters of gn_model/model_node (see `gn_model.config.ModelNodeConfig` for every field's
# meaning). The model and training preset is `preset`, by default the architecture's (gn: gn_decoders,
# mlp: mlp; gn_model/presets.py); these values override its epochs, batch size, learning rate and seed.
gn_model:
  ros__parameters:
    architecture: gn          # gn | mlp
    device: cpu               # torch device: cpu, cuda, cuda:0 ...
    data_dir: $ROS_HOME/gn_model   # transition buffer + checkpoint; survives restarts ($ROS_HOME: ~/.ros)
    train_every: 2000         # new transitions between retrainings
    epochs_per_update: 30     # epochs of every (re)training (when gradient_steps_per_update is 0)
    gradient_steps_per_update: 0   # > 0: a fixed budget of mini-batch steps per retraining (warm start)
    recent_fraction: 0.0      # with the budget: share of each batch from the newest transitions
    validation_fraction: 0.2  # share held out for the validation loss (0: train on everything)
    validation_block: 100     # steps per held-out block of the validation split (0: whole episodes)
    first_training_when_idle: 2.0   # s without new data and no weights yet: train on what there is
    batch_size: 0             # 0: the preset's (gn_decoders, gn_best: 64)
    learning_rate: 0.0        # 0: the preset's (gn_decoders, gn_best: 2e-3, cosine)
    init_weights: ""          # checkpoint to fine-tune from ("": data_dir's checkpoint, else from scratch)
    seed: 0
    preset: ""                # "" = the architecture's default; paper | paper_long | gn_best | gn_fast | mlp | mlp_tuned | mlp_paper, or a candidate (presets.py)
    torch_threads: 1          # the simulator and the planner need the other cores
    training_niceness: 0      # > 0: the training thread yields a contended core to the simulator and the planner
    flush_period: 0.5         # seconds between buffer writes (at most this much is lost on SIGKILL)
    refit_normaliser: true    # re-fit input/output scaling on the whole buffer at every retraining

# Parameters of gn_mpc/mpc_node (see `gn_mpc.config.MPCConfig` for every field's meaning).
gn_mpc:
  ros__parameters:
    planner: cem               # random_shooting (the paper) | cem | mppi
    model: learned             # learned (gn_model/weights) | oracle (MuJoCo from gn_sim/robot_description + faults)
    horizon: 10                # H, control steps of 0.05 s per candidate sequence
    candidates: 50             # K, per plan (random_shooting) or per iteration (cem, mppi); 42 ms with the GN
    iterations: 2              # cem / mppi iterations per plan (random_shooting ignores it)
    random_steps: 0            # uniform random actions for the first N steps of the run
    device: cpu                # torch device of the planner and the learned model
    seed: 0
    torch_threads: 1           # planning threads; 1 leaves a core to the simulator and the training thread
    action_subscribers: 0      # wait for this many gn_sim/action subscribers before acting (scripts/launch sets it)
    subscriber_timeout: 30.0   # ... for at most this many seconds
    state_reader: ""           # wait for this node's gn_sim/state subscription (scripts/launch: gn_model)
    wait_for_weights: false    # learned: no action before the first weights (evaluating a given model)
    publish_path: true         # gn_mpc/predicted_path: the chosen plan rolled out by the model
    path_rate: 10.0            # ... at most this many per second of wall time (0: after every planned action)

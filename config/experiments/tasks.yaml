# Evaluation environments of the paper's section 4 (Figure 3; used by Figures 5 and 6), by name, for
# config/experiments/{zero_shot,fine_tuning}.yaml (format: tools/gn_tools/experiments/schema.py).
#   robot:       half_cheetah | ant
#   sim_params:  gn_sim parameters set at start (gn_sim/config.py), e.g. the terrain
#   faults:      a fault schedule (tools/gn_tools/schedule.py); at_step 0 fires at the first state,
#                before the controller's first action, so the fault is in force from the first step
#                (results.json records the step each injection was answered at)
healthy_half_cheetah:
  robot: half_cheetah
  description: the default half-cheetah (the training environment; reference)
crippled_half_cheetah:
  robot: half_cheetah
  description: back thigh without torque from the first step
  faults:
    - {at_step: 0, service: cripple_joint, request: {joint: bthigh, strength: 0.0}, note: "back thigh off"}
half_cheetah_blocks:
  robot: half_cheetah
  description: the floor replaced by a row of yielding blocks (seeded damping), as set_terrain blocks builds it
  sim_params: {terrain: blocks, terrain_seed: 3}
healthy_ant:
  robot: ant
  description: the default ant (the training environment; reference)
crippled_ant:
  robot: ant
  description: one leg (hip_1 and ankle_1) without torque from the first step
  faults:
    - {at_step: 0, service: cripple_joint, request: {joint: hip_1, strength: 0.0}, note: "leg 1 off"}
    - {at_step: 0, service: cripple_joint, request: {joint: ankle_1, strength: 0.0}, note: "leg 1 off"}
live_crippled_half_cheetah:
  robot: half_cheetah
  description: the demo's scenario, a live fault; healthy for 2000 steps, then the back thigh without torque
  faults:
    - {at_step: 2000, service: cripple_joint, request: {joint: bthigh, strength: 0.0}, note: "back thigh off, live"}

# Half-cheetah: every kind of fault in turn (steps are control steps since the runner started).
- {at_step: 10000, service: cripple_joint, request: {joint: bthigh, strength: 0.0}, note: "back thigh off"}
- {at_step: 20000, service: clear_faults}
- at_step: 25000
  service: apply_perturbation
  request: {body: torso, force: [0.0, 0.0, 200.0], torque: [0.0, 0.0, 0.0], duration: 0.2}
  note: "a kick upwards"
- {at_step: 30000, service: set_terrain, request: {terrain: blocks, seed: 3}}
- {at_step: 40000, service: set_terrain, request: {terrain: flat}}
- {at_step: 40000, service: cripple_joint, request: {joint: fthigh, strength: 0.3}}

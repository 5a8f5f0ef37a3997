# Half-cheetah: the back thigh loses all torque after 20000 control steps (20 episodes).
- {at_step: 20000, service: cripple_joint, request: {joint: bthigh, strength: 0.0}, note: "back thigh off"}

# Zero-shot test of a policy trained on the healthy ant: one healthy 1000-step episode, then leg 1
# (hip and ankle) loses its torque.
- {at_step: 1000, service: cripple_joint, request: {joint: hip_1, strength: 0.0}, note: "leg 1 off"}
- {at_step: 1000, service: cripple_joint, request: {joint: ankle_1, strength: 0.0}}

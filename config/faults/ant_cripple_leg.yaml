# Ant: one leg (hip and ankle 1) loses its torque after 20000 control steps.
- {at_step: 20000, service: cripple_joint, request: {joint: hip_1, strength: 0.0}}
- {at_step: 20000, service: cripple_joint, request: {joint: ankle_1, strength: 0.0}}

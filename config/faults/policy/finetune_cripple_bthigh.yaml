# Fine-tuning on the crippled half-cheetah (scripts/train_policy --init CHECKPOINT --faults THIS): the
# back thigh has no torque from the first step on.
- {at_step: 0, service: cripple_joint, request: {joint: bthigh, strength: 0.0}}

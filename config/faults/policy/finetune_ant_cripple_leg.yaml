# Fine-tuning on the ant with leg 1 crippled (scripts/train_policy --init CHECKPOINT --faults THIS).
- {at_step: 0, service: cripple_joint, request: {joint: hip_1, strength: 0.0}}
- {at_step: 0, service: cripple_joint, request: {joint: ankle_1, strength: 0.0}}

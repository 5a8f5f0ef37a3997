# Fine-tuning on blocks (scripts/train_policy --init CHECKPOINT --faults THIS): blocks from the first step on.
- {at_step: 0, service: set_terrain, request: {terrain: blocks, seed: 3}}

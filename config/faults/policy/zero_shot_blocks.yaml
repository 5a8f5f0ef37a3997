# Zero-shot test of a policy trained on flat ground: one flat 1000-step episode, then blocks.
- {at_step: 1000, service: set_terrain, request: {terrain: blocks, seed: 3}, note: "blocks"}

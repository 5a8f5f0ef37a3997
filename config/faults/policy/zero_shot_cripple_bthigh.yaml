# Zero-shot test of a policy trained on the healthy half-cheetah (issue 11, the paper's Figure 6): one
# healthy 1000-step episode, then the back thigh loses its torque for the next two episodes.
- {at_step: 1000, service: cripple_joint, request: {joint: bthigh, strength: 0.0}, note: "back thigh off"}

"""gn_mpc: sampling-based model-predictive control on a learned model or a MuJoCo oracle (ROS-free core + node).

Core modules (no rclpy): :mod:`gn_mpc.planners` (random shooting, CEM, MPPI behind one interface),
:mod:`gn_mpc.rewards` (Gymnasium-v5 task rewards on predicted states, batched in torch),
:mod:`gn_mpc.objective` (the ``DynamicsModel`` protocol and the rollout objective),
:mod:`gn_mpc.oracle` (batched rollouts of the true MuJoCo model, kept in step with the faults),
:mod:`gn_mpc.config` (the node's parameters), :mod:`gn_mpc.benchmark` (planning speed and quality).
The ROS node lives in :mod:`gn_mpc.node`.
"""

CORE_MODULES = (
    "gn_mpc.planners",
    "gn_mpc.rewards",
    "gn_mpc.objective",
    "gn_mpc.oracle",
    "gn_mpc.config",
    "gn_mpc.benchmark",
)

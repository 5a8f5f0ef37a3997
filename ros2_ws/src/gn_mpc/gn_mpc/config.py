"""Configuration of the MPC node (the contract's ``gn_mpc`` parameters; filled from ROS parameters by the node)."""

from __future__ import annotations

from dataclasses import dataclass

MODELS = ("learned", "oracle")
PLANNER_NAMES = ("random_shooting", "cem", "mppi")
"""The planners of :mod:`gn_mpc.planners` (``PLANNERS`` there is this tuple)."""


@dataclass(frozen=True)
class MPCConfig:
    """What ``mpc_node`` needs; defaults equal ``config/mpc.yaml``."""

    planner: str = "cem"
    """``random_shooting`` (the paper), ``cem`` or ``mppi`` (:mod:`gn_mpc.planners`)."""
    model: str = "learned"
    """``learned``: the latest ``gn_model/weights``; ``oracle``: the true MuJoCo model from
    ``gn_sim/robot_description`` and ``gn_sim/faults`` (:mod:`gn_mpc.oracle`)."""
    horizon: int = 10
    """H, control steps (0.05 s each) per candidate sequence."""
    candidates: int = 50
    """K, sequences per plan (random shooting) or per iteration (CEM, MPPI). The defaults (CEM, H=10,
    50 x 2) are the best point within 20 Hz on 2 CPU cores with the GN of the demo: 42 ms median per
    action and 91 % of the return of 500 x 2 at 189 ms; random shooting with 1000 sequences reached 44 %
    of it at 203 ms (``scripts/bench_planning`` quality runs, docs/notes/issue-4.md)."""
    iterations: int = 2
    """Iterations per plan of CEM and MPPI (random shooting ignores it)."""
    random_steps: int = 0
    """Uniform random actions for the first this many control steps of the run (data collection), in addition
    to the random actions sent before the first weights arrive in ``learned`` mode."""
    device: str = "cpu"
    """Torch device of the planner and the learned model (``cpu``, ``cuda``, ``cuda:1``)."""
    seed: int = 0
    """Seed of the planner's generator and of the random actions."""
    torch_threads: int = 1
    """Torch CPU threads for planning. 1 by default: on a machine shared with the simulator and the
    training thread, a 2-thread pool stalls at its barriers whenever one core is taken (p99 plan times
    of seconds were measured that way)."""
    action_subscribers: int = 0
    """Before the first action, wait until this many subscriptions match ``gn_sim/action`` (the
    simulator, plus a recorder: then a bag holds every action from the first). 0: act at once.
    ``scripts/launch`` sets it for the nodes and tools it starts."""
    subscriber_timeout: float = 30.0
    """Seconds to wait for ``action_subscribers`` (and ``state_reader``); then act anyway, with a warning."""
    state_reader: str = ""
    """Before the first action, wait until the node of this name reports in its diagnostics that it receives
    ``gn_sim/state`` (``states_received``: the model node, whose buffer must get the random steps from the
    first; ``scripts/launch`` sets ``gn_model`` when it starts one). '' : no wait."""
    wait_for_weights: bool = False
    """``learned`` mode: send no action before the first ``gn_model/weights`` (instead of random ones),
    however long that takes; the lockstep simulator waits. For evaluating a given model from step 0
    (``gn_model`` ``init_weights``); ``random_steps`` still come first."""

    publish_path: bool = True
    """Publish ``gn_mpc/predicted_path`` after planned actions: the chosen sequence rolled out once more by the
    model it was planned on (after the action is sent; the demo's GN: about 0.1 ms per horizon step)."""
    path_rate: float = 10.0
    """At most this many ``gn_mpc/predicted_path`` messages per second of wall time (the first planned action
    always has one); 0: one after every planned action. In a lockstep run the next state arrives about 1 ms
    after the action, so a path after every plan (1-3 ms with the model's rollout and the message) delayed
    every answer: 10 Hz is smooth in RViz / Foxglove and costs a fifth of that at 50 plans/s."""

    def __post_init__(self) -> None:

        if self.planner not in PLANNER_NAMES:
            raise ValueError(f"unknown planner {self.planner!r}; valid planners: {', '.join(PLANNER_NAMES)}")
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; valid models: {', '.join(MODELS)}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {self.candidates}")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if self.random_steps < 0:
            raise ValueError(f"random_steps must be >= 0, got {self.random_steps}")
        if self.torch_threads < 1:
            raise ValueError(f"torch_threads must be >= 1, got {self.torch_threads}")
        if self.action_subscribers < 0:
            raise ValueError(f"action_subscribers must be >= 0, got {self.action_subscribers}")
        if not self.subscriber_timeout >= 0:
            raise ValueError(f"subscriber_timeout must be >= 0, got {self.subscriber_timeout}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not self.path_rate >= 0:
            raise ValueError(f"path_rate must be >= 0, got {self.path_rate}")


NODE_CONFIG = MPCConfig
"""The config dataclass ``mpc_node`` declares its parameters from (the tools check runs against it)."""
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "horizon": (1, 1000),
    "candidates": (1, 10**6),
    "iterations": (1, 1000),
    "random_steps": (0, 10**9),
    "seed": (0, 2**31 - 1),
    "torch_threads": (1, 256),
    "action_subscribers": (0, 1000),
    "subscriber_timeout": (0.0, 3600.0),
    "path_rate": (0.0, 1000.0),
}
"""Numeric ranges of the node's parameters."""
PARAMETER_CHOICES: dict[str, tuple[str, ...]] = {"planner": PLANNER_NAMES, "model": MODELS}
"""The valid values of the node's string parameters."""

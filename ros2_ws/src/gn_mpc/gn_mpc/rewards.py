"""Task rewards on predicted states, batched in torch: the Gymnasium-v5 reward terms a state model can predict.

The reward of a control step is a function of ``(state [B, S], action [B, A], next_state [B, S])``
(layout of :mod:`gn_sim.layout`, world frame, SI units):

- ``HalfCheetah-v5``: ``forward_reward_weight * (x1 - x0) / dt - ctrl_cost_weight * |a|^2`` with ``x`` the
  world x of node 0 (the torso; it equals ``qpos[rootx]``, so the reward on the published states equals the
  simulator's to rounding).
- ``Ant-v5``: ``(x1 - x0) / dt + healthy_reward * healthy(next_state) - ctrl_cost_weight * |a|^2``, with
  healthy = every state value finite and the root height ``z`` within ``healthy_z_range`` (inclusive).
  **The contact cost** (``contact_cost_weight * sum(clip(cfrc_ext)^2)``) **is left out**: the external
  contact forces are not part of the state, so no state model can predict them. It is at most
  ``5e-4 * 6 * 14 = 0.042`` per step. The simulator (as Gymnasium) reads the torso ``x`` from ``data.xpos``
  after ``mj_step``, i.e. from the kinematics of the last RK4 stage of the last substep, while the
  published state is refreshed; the difference between the two rewards per step is
  ``((stale - fresh)(t+1) - (stale - fresh)(t)) / dt``, measured on 4000 random steps: median 1.6e-3,
  max 0.11 (contact impacts); it telescopes over a horizon (see ``tests/test_mpc_rewards.py``).

Termination (Ant: ``terminate_when_unhealthy``): a step whose next state is unhealthy is terminal. Its own
reward counts (forward and control terms, no healthy bonus), exactly as the environment pays it; the rewards of
every later step of that rollout do not count (they would be paid in a new episode). See
:func:`gn_mpc.objective.build_objective`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gn_sim.robots import ROBOTS, robot_spec

DEFAULT_DT = 0.05
"""Control period of both robots (frame_skip 5 x timestep 0.01 s)."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the predictable reward terms of one robot (Gymnasium-v5 values by default)."""

    robot: str = "half_cheetah"
    """``half_cheetah`` or ``ant``."""
    dt: float = DEFAULT_DT
    """Control period (s) that turns the torso displacement into a velocity."""
    forward_reward_weight: float = 1.0
    """Weight of the forward (+x) velocity of node 0 (m/s)."""
    ctrl_cost_weight: float = 0.1
    """Weight of ``sum(action^2)`` subtracted from the reward."""
    healthy_reward: float = 0.0
    """Paid per step while the next state is healthy."""
    healthy_z_range: tuple[float, float] | None = None
    """Inclusive range of the root height (m) that counts as healthy; None: always healthy."""
    terminate_when_unhealthy: bool = False
    """An unhealthy next state ends the rollout (later rewards do not count)."""

    def __post_init__(self) -> None:
        if self.robot not in ROBOTS:
            raise ValueError(f"unknown robot {self.robot!r}; valid robots: {', '.join(ROBOTS)}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")

    @staticmethod
    def for_robot(robot: str, dt: float = DEFAULT_DT) -> RewardConfig:
        """The v5 weights of ``robot`` (from :func:`gn_sim.robots.robot_spec`)."""
        spec = robot_spec(robot)
        return RewardConfig(
            robot=robot,
            dt=dt,
            forward_reward_weight=spec.forward_reward_weight,
            ctrl_cost_weight=spec.ctrl_cost_weight,
            healthy_reward=spec.healthy_reward,
            healthy_z_range=spec.healthy_z_range,
            terminate_when_unhealthy=spec.terminate_when_unhealthy,
        )


@dataclass(frozen=True)
class StepReward:
    """Reward and termination of a batch of control steps."""

    reward: torch.Tensor
    """[B] reward of each step (dtype of the states)."""
    terminated: torch.Tensor
    """[B] bool: the next state ends the episode."""


class TaskReward:
    """``reward(state [B, S], action [B, A], next_state [B, S]) -> StepReward``; any float dtype and device."""

    def __init__(self, config: RewardConfig) -> None:
        self.config = config

    @property
    def robot(self) -> str:
        return self.config.robot

    def __call__(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> StepReward:
        config = self.config
        # Node 0 is the root; s[0] is its world x, s[2] its world z (gn_sim.layout).
        velocity = (next_state[..., 0] - state[..., 0]) / config.dt
        reward = config.forward_reward_weight * velocity - config.ctrl_cost_weight * action.square().sum(-1)
        if config.healthy_z_range is None:
            terminated = torch.zeros(reward.shape, dtype=torch.bool, device=reward.device)
            return StepReward(reward=reward, terminated=terminated)
        low, high = config.healthy_z_range
        height = next_state[..., 2]
        healthy = torch.isfinite(next_state).all(-1) & (height >= low) & (height <= high)
        reward = reward + config.healthy_reward * healthy.to(reward.dtype)
        terminated = ~healthy if config.terminate_when_unhealthy else torch.zeros_like(healthy)
        return StepReward(reward=reward, terminated=terminated)


def make_task_reward(robot: str, dt: float = DEFAULT_DT) -> TaskReward:
    """The Gymnasium-v5 task reward of ``robot`` (without Ant's contact cost) for control period ``dt`` (s)."""
    return TaskReward(RewardConfig.for_robot(robot, dt))

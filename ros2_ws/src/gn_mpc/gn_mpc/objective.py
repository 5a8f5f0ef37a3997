"""The planning objective: the predicted return of candidate action sequences under a dynamics model.

A planner only ever sees an :data:`Objective`, ``objective(actions [B, H, A]) -> returns [B]``; this module
builds one from any :class:`DynamicsModel` (the learned GN / MLP of gn_model, or a dummy in the tests), a task
reward (:mod:`gn_mpc.rewards`) and the current state ``[S]``. :func:`predict_trajectory` rolls out the one
sequence a planner chose (what ``gn_mpc/predicted_path`` shows), outside the planner.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from gn_robot.reward import StepReward

Objective = Callable[[torch.Tensor], torch.Tensor]
"""``objective(actions [B, H, A]) -> returns [B]`` (float32, higher is better); must not keep ``actions``."""

RewardFunction = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], StepReward]
"""``reward(state [B, S], action [B, A], next_state [B, S]) -> StepReward``, e.g. :class:`gn_mpc.rewards.TaskReward`."""


@runtime_checkable
class DynamicsModel(Protocol):
    """A forward model in physical units (the protocol of gn_model's ``ForwardModel``)."""

    def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``state [B, S]`` (gn_robot.layout, world frame, SI), ``action [B, A]`` -> ``next_state [B, S]``."""
        ...


@dataclass(frozen=True)
class ObjectiveConfig:
    """How the model rollouts of an objective are batched."""

    chunk_size: int = 1000
    """Candidates rolled out together; bounds the model's activation memory to ``chunk_size`` x one step."""
    invalid_return: float = -1.0e6
    """Return given to a sequence whose predicted return is NaN or infinite (a diverging model)."""
    dtype: torch.dtype = torch.float32
    """Dtype of the rollout (state, actions, returns)."""

    def __post_init__(self) -> None:
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")


def build_objective(
    model: DynamicsModel,
    reward: RewardFunction,
    state: torch.Tensor | np.ndarray,
    config: ObjectiveConfig = ObjectiveConfig(),
    device: torch.device | str | None = None,
) -> Objective:
    """The predicted return ``sum_t r(s_t, a_t, s_{t+1})`` of each candidate, rolled out from ``state [S]``.

    ``s_{t+1} = model.predict_next(s_t, a_t)``, no discount (the paper's J). A step whose reward says
    ``terminated`` still counts; later steps of that candidate do not. Runs under ``torch.inference_mode``
    in ``config.dtype``; candidates are processed ``config.chunk_size`` at a time. ``device``: where the
    rollout runs (default: the device of ``state`` if it is a tensor, else cpu); the actions are moved there
    and the returns come back on the actions' device.
    """
    if device is None:
        device = state.device if isinstance(state, torch.Tensor) else torch.device("cpu")
    start = torch.as_tensor(np.asarray(state) if not isinstance(state, torch.Tensor) else state)
    start = start.to(device=device, dtype=config.dtype).reshape(-1)

    def objective(actions: torch.Tensor) -> torch.Tensor:
        if actions.dim() != 3:
            raise ValueError(f"actions must be [B, H, A], got shape {tuple(actions.shape)}")
        with torch.inference_mode():
            batch, horizon, _ = actions.shape
            # [H, B, A] contiguous: each step's actions are one contiguous block.
            steps = actions.to(device=start.device, dtype=config.dtype).transpose(0, 1).contiguous()
            returns = torch.empty(batch, dtype=config.dtype, device=start.device)
            for first in range(0, batch, config.chunk_size):
                last = min(first + config.chunk_size, batch)
                returns[first:last] = _chunk_return(model, reward, start, steps[:, first:last], config.dtype)
            returns = torch.where(torch.isfinite(returns), returns, torch.full_like(returns, config.invalid_return))
            return returns.to(actions.device)

    return objective


REWARD_BLOCK_ROWS = 1 << 16
"""The reward is evaluated on up to this many (step, candidate) rows at once: a few calls per plan instead of
one per horizon step (each a dozen small torch operations), memory bounded for long horizons."""


def _chunk_return(
    model: DynamicsModel, reward: RewardFunction, start: torch.Tensor, steps: torch.Tensor, dtype: torch.dtype
) -> torch.Tensor:
    """Returns ``[n]`` of ``steps [H, n, A]`` from ``start [S]``: the rollout first, then its rewards in blocks of
    steps (the reward is elementwise over its rows, so ``[k * n]`` rows give the same values as k calls)."""
    horizon, count, action_dim = steps.shape
    block = max(1, REWARD_BLOCK_ROWS // max(count, 1))
    total = torch.zeros(count, dtype=dtype, device=start.device)
    alive = torch.ones(count, dtype=torch.bool, device=start.device)
    current = start.expand(count, -1).contiguous()  # a model may work in place on its input
    for first in range(0, horizon, block):
        last = min(first + block, horizon)
        states = [current]
        for t in range(first, last):
            states.append(model.predict_next(states[-1], steps[t]))
        current = states[-1]
        before = torch.stack(states[:-1]).reshape((last - first) * count, -1)
        after = torch.stack(states[1:]).reshape((last - first) * count, -1)
        step = reward(before, steps[first:last].reshape(-1, action_dim), after)
        rewards = step.reward.reshape(last - first, count)
        terminated = step.terminated.reshape(last - first, count)
        # a step counts while no earlier step of its candidate terminated (the terminal step itself counts)
        ended_before = torch.cat([~alive.unsqueeze(0), terminated[:-1]]).cumsum(0) > 0
        counted = torch.where(ended_before, torch.zeros_like(rewards), rewards)
        alive = ~(ended_before[-1] | terminated[-1])
        for k in range(last - first):  # summed in step order, as a per-step loop adds them
            total = total + counted[k]
    return total


def predict_trajectory(
    model: DynamicsModel,
    state: torch.Tensor | np.ndarray,
    actions: torch.Tensor | np.ndarray,
    config: ObjectiveConfig = ObjectiveConfig(),
    device: torch.device | str | None = None,
) -> np.ndarray:
    """The states ``[H + 1, S]`` (float64) the model predicts along one sequence ``actions [H, A]``.

    Row 0 is ``state`` itself, unchanged; row t + 1 is ``model.predict_next`` of row t and ``actions[t]``, the
    same rollout (dtype, device) as :func:`build_objective` uses to score that sequence.
    """
    if device is None:
        device = state.device if isinstance(state, torch.Tensor) else torch.device("cpu")
    first = state.detach().cpu().double().numpy() if isinstance(state, torch.Tensor) else np.asarray(state, float)
    first = first.reshape(-1)
    steps = torch.as_tensor(np.asarray(actions) if not isinstance(actions, torch.Tensor) else actions)
    steps = steps.to(device=device, dtype=config.dtype).reshape(-1, 1, steps.shape[-1])  # [H, 1, A]
    current = torch.as_tensor(first, dtype=config.dtype, device=device).reshape(1, -1)
    states = [first]
    with torch.inference_mode():
        for action in steps:
            current = model.predict_next(current, action)
            states.append(current.reshape(-1).double().cpu().numpy())
    return np.stack(states)

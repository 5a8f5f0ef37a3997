"""The rollout objective (gn_mpc.objective) with dummy dynamics models of known behaviour."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gn_mpc.objective import DynamicsModel, ObjectiveConfig, build_objective
from gn_mpc.planners import make_planner, planner_config
from gn_robot.reward import StepReward


class PointMass:
    """``s = [x, v]``: ``v' = v + a dt``, ``x' = x + v' dt`` (a double integrator); counts its calls."""

    def __init__(self, dt: float = 0.1) -> None:
        self.dt = dt
        self.calls: list[int] = []

    def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        self.calls.append(state.shape[0])
        velocity = state[:, 1] + action[:, 0] * self.dt
        return torch.stack([state[:, 0] + velocity * self.dt, velocity], dim=1)


def distance_reward(state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> StepReward:
    """Progress along x; terminal once x passes 1."""
    return StepReward(reward=next_state[:, 0] - state[:, 0], terminated=next_state[:, 0] > 1.0)


def tracking_reward(target: torch.Tensor):
    """-|a - target|^2: with any model, the optimum of the return is a_t = target."""

    def reward(state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> StepReward:
        value = -(action - target).square().sum(-1)
        return StepReward(reward=value, terminated=torch.zeros_like(value, dtype=torch.bool))

    return reward


def test_point_mass_returns_match_the_closed_form_and_chunking_changes_nothing() -> None:
    model = PointMass()
    assert isinstance(model, DynamicsModel)
    actions = torch.rand(37, 4, 1, generator=torch.Generator().manual_seed(0)) * 2 - 1
    whole = build_objective(model, distance_reward, np.array([0.0, 0.0]))(actions)
    # Closed form: x_H - x_0 with v_t = v_{t-1} + a dt, x_t = x_{t-1} + v_t dt (no termination below x = 1).
    velocity = torch.cumsum(actions[:, :, 0] * 0.1, dim=1)
    assert torch.allclose(whole, (velocity * 0.1).sum(1), atol=1e-6)
    assert whole.dtype == torch.float32 and whole.shape == (37,)
    model.calls.clear()
    chunked = build_objective(model, distance_reward, torch.zeros(2), ObjectiveConfig(chunk_size=10))(actions)
    assert torch.equal(whole, chunked)
    assert model.calls == [10] * 12 + [7] * 4  # chunks of 10, 10, 10, 7 candidates, H = 4 steps each


def test_a_terminal_step_counts_and_the_later_ones_do_not() -> None:
    model = PointMass(dt=1.0)
    objective = build_objective(model, distance_reward, torch.tensor([0.5, 0.0]))
    # a = 1: x 0.5 -> 1.5 (terminal, reward 1.0 counts) -> 3.5 (not counted) ...
    returns = objective(torch.ones(1, 3, 1))
    assert returns.item() == pytest.approx(1.0)
    # a = 0.2: x 0.5 -> 0.7 -> 1.1 (terminal, counts) -> 1.7 (not counted)
    returns = objective(torch.full((1, 3, 1), 0.2))
    assert returns.item() == pytest.approx(0.6)


def test_non_finite_predictions_get_the_invalid_return() -> None:
    class Exploding:
        def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            return state + torch.where(action > 0.5, torch.tensor(float("nan")), action)

    objective = build_objective(Exploding(), distance_reward, torch.zeros(2), ObjectiveConfig(invalid_return=-7.0))
    returns = objective(torch.tensor([[[0.1], [0.1]], [[0.1], [0.9]]]))
    assert returns[0].item() == pytest.approx(0.2)
    assert returns[1].item() == -7.0


@pytest.mark.parametrize("name", ["random_shooting", "cem", "mppi"])
def test_planners_find_the_optimum_through_a_model_rollout(name: str) -> None:
    """A dummy model with a known optimum: returns = -sum_t |a_t - a*|^2, a* inside the bounds."""
    target = torch.tensor([0.4, -0.7])
    objective = build_objective(PointMass(), tracking_reward(target), torch.zeros(2))
    horizon = 1 if name == "random_shooting" else 4
    config = planner_config(name, horizon=horizon, candidates=3000 if name == "random_shooting" else 300, iterations=15)
    if name == "mppi":
        config = planner_config(name, horizon, 300, 20, temperature=1.0, noise_std=0.1)
    result = make_planner(name, config, -np.ones(2), np.ones(2), seed=0).plan(objective)
    assert torch.allclose(result.action, target, atol=0.1 if name == "random_shooting" else 0.05)


def test_inference_mode_and_no_grad_leak() -> None:
    class Linear(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.layer = torch.nn.Linear(3, 2)

        def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            assert torch.is_inference_mode_enabled()
            return state + self.layer(torch.cat([state, action], -1))

    objective = build_objective(Linear(), distance_reward, torch.zeros(2))
    returns = objective(torch.zeros(5, 3, 1))
    assert not returns.requires_grad and returns.shape == (5,)


@pytest.mark.parametrize("block_rows", [1, 7, 40, 1 << 16])
def test_blocked_rewards_equal_a_per_step_loop_bit_for_bit(monkeypatch: pytest.MonkeyPatch, block_rows: int) -> None:
    """Rewards over blocks of steps (one step per block up to the whole horizon) and chunks of candidates give
    exactly the per-step loop's returns, terminations included (x passes 1 in some candidates, at various steps).
    The per-step loop is the planning benchmark's reference, ``naive_objective``."""
    import gn_mpc.objective as objective_module
    from gn_tools.bench.planning.timing import naive_objective

    monkeypatch.setattr(objective_module, "REWARD_BLOCK_ROWS", block_rows)
    model = PointMass(dt=0.5)
    actions = torch.rand(23, 9, 1, generator=torch.Generator().manual_seed(3)) * 2 - 0.6
    start = torch.tensor([0.2, 0.1])
    expected = naive_objective(model, distance_reward, start)(actions)
    def never_terminal(state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> StepReward:
        step = distance_reward(state, action, next_state)
        return StepReward(reward=step.reward, terminated=torch.zeros_like(step.terminated))

    cut = expected != naive_objective(model, never_terminal, start)(actions)
    assert 0 < int(cut.sum()) < len(cut)  # some candidates terminate within the horizon, some do not
    for chunk in (23, 5):
        returns = build_objective(model, distance_reward, start, ObjectiveConfig(chunk_size=chunk))(actions)
        assert torch.equal(returns, expected)

"""Planners (gn_mpc.planners): known optima of analytic objectives, bounds, warm starts, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gn_mpc.planners import PLANNERS, CEMConfig, MPPIConfig, RandomShootingConfig, make_planner, planner_config


def quadratic(target: torch.Tensor):
    """returns = -sum_t |a_t - target_t|^2; ``target [A]`` or ``[H, A]``: the optimum is ``target``."""

    def objective(actions: torch.Tensor) -> torch.Tensor:
        return -(actions - target).square().sum(dim=(1, 2))

    return objective


def linear(weights: torch.Tensor):
    """returns = sum_t w . a_t: the optimum is the bound in the direction of sign(w)."""

    def objective(actions: torch.Tensor) -> torch.Tensor:
        return (actions * weights).sum(dim=(1, 2))

    return objective


class Recorder:
    """Wraps an objective and keeps every candidate batch it was given."""

    def __init__(self, objective) -> None:
        self.objective = objective
        self.batches: list[torch.Tensor] = []

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        self.batches.append(actions.clone())
        return self.objective(actions)


# Budgets: random shooting gets a one-step problem (the error of the best of K uniform samples grows with
# H * A); CEM and MPPI a 5-step one. Tolerances: measured worst of 10 seeds x 1.5 or more (rs 0.09, cem 0.024,
# mppi 0.023).
CONFIGS = {
    "random_shooting": RandomShootingConfig(horizon=1, candidates=4000),
    "cem": CEMConfig(horizon=5, candidates=200, iterations=12),
    "mppi": MPPIConfig(horizon=5, candidates=300, iterations=20, temperature=1.0, noise_std=0.1),
}
TOLERANCE = {"random_shooting": 0.15, "cem": 0.04, "mppi": 0.05}


def config_for(name: str, action_dim: int):
    if name == "random_shooting" and action_dim > 2:
        return RandomShootingConfig(horizon=1, candidates=20000)
    return CONFIGS[name]


@pytest.mark.parametrize("name", PLANNERS)
def test_finds_an_interior_optimum(name: str) -> None:
    low, high = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 0.5, 3.0])
    target = torch.tensor([0.3, -1.2, 2.1])
    planner = make_planner(name, config_for(name, 3), low, high, seed=1)
    result = planner.plan(quadratic(target))
    assert torch.allclose(result.action, target, atol=TOLERANCE[name]), (result.action, target)
    # The predicted return is the objective's value of the plan (MPPI: of its weighted samples); 0 is the best.
    assert -0.5 < result.predicted_return <= 1e-6
    assert result.actions.shape == (planner.horizon, 3)


@pytest.mark.parametrize("name", PLANNERS)
def test_finds_an_optimum_on_the_bounds(name: str) -> None:
    low, high = np.array([-1.0, -0.5]), np.array([0.5, 2.0])
    weights = torch.tensor([-1.0, 2.0])  # optimum: a = (low[0], high[1])
    config = config_for(name, 2)
    if name == "mppi":  # far from the start: larger steps (measured worst of 10 seeds: 0.009)
        config = MPPIConfig(horizon=5, candidates=200, iterations=12, temperature=0.1, noise_std=0.3)
    planner = make_planner(name, config, low, high, seed=2)
    result = planner.plan(linear(weights))
    corner = torch.tensor([low[0], high[1]], dtype=torch.float32)
    assert torch.allclose(result.action, corner, atol=TOLERANCE[name]), (result.action, corner)


@pytest.mark.parametrize("name", PLANNERS)
def test_every_candidate_and_action_stays_within_bounds(name: str) -> None:
    low, high = np.array([-0.2, -3.0, 1.0]), np.array([0.1, -1.0, 4.0])
    # The optimum lies far outside the box: without clipping the samples would follow it out.
    recorder = Recorder(quadratic(torch.tensor([5.0, 5.0, -5.0])))
    planner = make_planner(name, planner_config(name, horizon=4, candidates=64, iterations=4), low, high, seed=3)
    lo, hi = torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)
    for _ in range(3):
        result = planner.plan(recorder)
        assert bool(torch.all(result.action >= lo) and torch.all(result.action <= hi))
        assert bool(torch.all(result.actions >= lo) and torch.all(result.actions <= hi))
    assert recorder.batches
    for batch in recorder.batches:
        assert batch.shape[1:] == (4, 3)
        assert bool(torch.all(batch >= lo) and torch.all(batch <= hi))


@pytest.mark.parametrize("name", ["cem", "mppi"])
def test_warm_start_is_the_previous_plan_shifted_by_one_step(name: str) -> None:
    horizon = 6
    targets = torch.linspace(-0.8, 0.8, horizon).unsqueeze(1).repeat(1, 2)  # a different optimum per step
    config = CONFIGS[name]
    config = type(config)(**{**config.__dict__, "horizon": horizon})
    planner = make_planner(name, config, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), seed=4)
    assert planner.warm_start is None
    first = planner.plan(quadratic(targets))
    warm = planner.warm_start
    assert warm is not None and warm.shape == (horizon, 2)
    # Shifted: step t of the warm start is the plan for step t + 1; the new last step is the range middle.
    assert torch.allclose(warm[:-1], targets[1:], atol=0.1)
    assert torch.equal(warm[-1], torch.zeros(2))
    if name == "mppi":
        assert torch.equal(warm[:-1], first.actions[1:])
    # The next plan starts from it: its first evaluated candidate is the warm start itself.
    recorder = Recorder(quadratic(targets))
    planner.plan(recorder)
    assert torch.equal(recorder.batches[0][0], warm)
    planner.reset()
    assert planner.warm_start is None
    recorder = Recorder(quadratic(targets))
    planner.plan(recorder)
    assert torch.equal(recorder.batches[0][0], torch.zeros(horizon, 2))


@pytest.mark.parametrize("name", PLANNERS)
def test_seeded_generator_is_reproducible_and_leaves_the_global_rng_alone(name: str) -> None:
    low, high = -np.ones(3), np.ones(3)
    objective = quadratic(torch.tensor([0.5, -0.5, 0.1]))
    config = planner_config(name, horizon=3, candidates=32, iterations=2)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = make_planner(name, config, low, high, seed=7).plan(objective).actions
    assert torch.equal(torch.rand(1), before)  # the planner did not draw from the global RNG
    b = make_planner(name, config, low, high, seed=7).plan(objective).actions
    c = make_planner(name, config, low, high, seed=8).plan(objective).actions
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_a_nan_or_infinite_return_never_wins() -> None:
    def objective(actions: torch.Tensor) -> torch.Tensor:
        returns = -actions.square().sum(dim=(1, 2))
        returns[::3] = float("nan")
        returns[1::3] = float("inf")  # a diverging model's "infinitely good" sequence
        return returns

    for name in PLANNERS:
        result = make_planner(name, planner_config(name, 3, 50, 2), -np.ones(2), np.ones(2), seed=0).plan(objective)
        assert np.isfinite(result.predicted_return)
        assert bool(torch.isfinite(result.actions).all())


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="valid planners"):
        make_planner("ilqr", None, -np.ones(2), np.ones(2))
    with pytest.raises(TypeError):
        make_planner("cem", MPPIConfig(), -np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="action_low < action_high"):
        make_planner("cem", None, np.ones(2), np.ones(2))
    with pytest.raises(ValueError):
        make_planner("random_shooting", RandomShootingConfig(horizon=0), -np.ones(2), np.ones(2))

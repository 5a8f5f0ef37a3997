"""Ensembles (gn_model.ensemble): the mean of the members, usable by the planner and the benchmark."""

from __future__ import annotations

import json

import pytest
import torch

from gn_model.ensemble import EnsembleModel, member_seed
from gn_model.model import renormalise_quaternions
from gn_model.presets import build_model
from gn_mpc.objective import ObjectiveConfig, build_objective
from gn_robot.reward import TaskReward
from gn_robot.topology import robot_topology
from gn_tools.bench.model import main, parse_preset_spec


def _members(preset: str, count: int) -> list:
    topology = robot_topology("half_cheetah")
    architecture = "mlp" if preset.startswith("mlp") else "gn"
    return [build_model(architecture, preset, topology, seed=member_seed(3, k)) for k in range(count)]


@pytest.mark.parametrize("preset", ["gn_fast", "mlp"])
def test_prediction_is_the_mean_of_the_members(preset: str) -> None:
    members = _members(preset, 3)
    ensemble = EnsembleModel(members)
    generator = torch.Generator().manual_seed(0)
    state = torch.randn(5, ensemble.state_dim, generator=generator)
    action = torch.rand(5, ensemble.action_dim, generator=generator) * 2 - 1
    with torch.no_grad():
        each = torch.stack([m.predict_next(state, action) for m in members])
        expected = renormalise_quaternions(each.mean(dim=0), ensemble.structure.num_nodes)
        assert torch.allclose(ensemble.predict_next(state, action), expected, atol=1e-6)
        assert not torch.allclose(each[0], each[1])  # members differ
        rolled = ensemble.rollout(state, action.unsqueeze(1).expand(-1, 4, -1))
    assert rolled.shape == (5, 4, ensemble.state_dim)
    assert torch.allclose(rolled[:, 0], expected, atol=1e-6)
    assert ensemble.num_parameters() == 3 * members[0].num_parameters()


def test_one_member_is_the_single_model_and_mixed_members_are_refused() -> None:
    assert member_seed(7, 0) == 7 and member_seed(7, 1) != member_seed(7, 2)
    with pytest.raises(ValueError, match="at least one"):
        EnsembleModel([])
    with pytest.raises(ValueError, match="share the configuration"):
        EnsembleModel([*_members("gn_fast", 1), *_members("mlp", 1)])


def test_the_planner_objective_takes_an_ensemble() -> None:
    ensemble = EnsembleModel(_members("mlp", 2))
    state = torch.zeros(ensemble.state_dim)
    objective = build_objective(ensemble, TaskReward("half_cheetah", 0.05), state, ObjectiveConfig(chunk_size=4))
    returns = objective(torch.zeros(6, 3, ensemble.action_dim))
    assert returns.shape == (6,) and torch.isfinite(returns).all()


def test_benchmark_trains_every_member_and_reports_the_ensemble(tmp_path) -> None:
    assert parse_preset_spec("mlp*3") == ("mlp", 3) and parse_preset_spec("gn_best") == ("gn_best", 1)
    for bad in ("mlp*0", "mlp*x", "nope*2"):
        with pytest.raises(ValueError):
            parse_preset_spec(bad)
    out = tmp_path / "report.json"
    arguments = [
        "--train-transitions", "300", "--test-transitions", "200", "--finetune-transitions", "200",
        "--episode-steps", "100", "--epochs", "1", "--finetune-epochs", "1", "--presets", "mlp,mlp*2",
        "--horizon", "5", "--faults", "cripple", "--no-bfloat16", "--out", str(out),
    ]  # fmt: skip
    assert main(arguments) == 0
    results = json.loads(out.read_text())["results"]
    assert results["mlp*2"]["parameters"] == 2 * results["mlp"]["parameters"]
    single, pair = (results[name]["zero_shot"]["healthy"]["one_step"]["norm"] for name in ("mlp", "mlp*2"))
    assert single != pair  # the second member changed the prediction
    with pytest.raises(SystemExit):
        main([*arguments[:-2], "--presets", "mlp*0"])

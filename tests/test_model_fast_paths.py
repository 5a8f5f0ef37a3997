"""The planning fast paths of the GN give the reference's numbers (float32, 1e-5) and keep the checkpoint layout."""

from __future__ import annotations

import pytest
import torch

from gn_model.model import keep_freed_memory
from gn_model.presets import build_model
from gn_model.reference import reference_graph_network
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf

PRESETS = ["gn_best", "gn_fast", "paper", "gn_link", "gn_mp3", "gn_decoders"]


def _inputs(topology, batch: int, seed: int, dtype=torch.float32):
    generator = torch.Generator().manual_seed(seed)
    features = torch.randn(batch, topology.state_dim, generator=generator, dtype=dtype)
    action = torch.rand(batch, topology.action_dim, generator=generator, dtype=dtype) * 2 - 1
    return features, action


@pytest.fixture(params=["fused", "torch"])
def inference_path(request, monkeypatch) -> str:
    """Both inference paths: the fused kernel where it applies (gn_model.fused), and the torch path."""
    monkeypatch.setenv("GN_FUSED", "1" if request.param == "fused" else "0")
    return request.param


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
@pytest.mark.parametrize("preset_name", PRESETS)
def test_float32_core_equals_reference_in_inference_and_with_grad(
    robot: str, preset_name: str, inference_path: str
) -> None:
    topology = topology_from_mjcf(base_mjcf(robot))
    model = build_model("gn", preset_name, topology, seed=5)
    features, action = _inputs(topology, 4, 1)
    with torch.no_grad():
        looped = reference_graph_network(model.core, features, action)
    with torch.inference_mode():
        fast = model.core(features, action)
    trained = model.core(features, action)  # the autograd path
    assert torch.allclose(fast, looped, atol=1e-5, rtol=0)
    assert torch.allclose(trained.detach(), looped, atol=1e-5, rtol=0)
    assert looped.abs().max() > 1e-3


@pytest.mark.parametrize("preset_name", PRESETS)
def test_gradients_equal_reference(preset_name: str) -> None:
    topology = topology_from_mjcf(base_mjcf("half_cheetah"))
    model = build_model("gn", preset_name, topology, seed=2).double()
    features, action = _inputs(topology, 2, 3, torch.float64)

    def gradients(output: torch.Tensor) -> list[torch.Tensor]:
        return list(torch.autograd.grad(output.square().sum(), list(model.core.parameters()), allow_unused=True))

    fast = gradients(model.core(features, action))
    looped = gradients(reference_graph_network(model.core, features, action))
    for a, b in zip(fast, looped, strict=True):
        if a is None or b is None:
            assert a is None and b is None
            continue
        assert torch.allclose(a, b, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("preset_name", PRESETS)
def test_predict_next_rollout_matches_reference_core(preset_name: str, inference_path: str) -> None:
    """The whole planning step (features, normaliser, core, update) under inference_mode vs the reference core."""
    topology = topology_from_mjcf(base_mjcf("half_cheetah"))
    model = build_model("gn", preset_name, topology, seed=1)
    state, action = _inputs(topology, 8, 4)
    with torch.inference_mode():
        fast = model.predict_delta(state, action)
    with torch.no_grad():
        normaliser = model.normaliser
        features = normaliser.normalise_features(model.features(state))
        looped = normaliser.denormalise_delta(
            reference_graph_network(model.core, features, normaliser.normalise_action(action))
        )
        looped = model.delta_to_world(looped, model.link_rotations(state))  # identity unless link_frame
    assert torch.allclose(fast, looped, atol=1e-5, rtol=0)


def test_state_dict_layout_is_unchanged() -> None:
    """Derived index matrices are not saved: a checkpoint's keys are those of earlier versions and load strictly."""
    topology = topology_from_mjcf(base_mjcf("half_cheetah"))
    model = build_model("gn", "gn_best", topology, seed=0)
    keys = set(model.state_dict())
    assert not any(key.endswith("gather_joint") for key in keys)
    expected_buffers = {"senders", "receivers", "edge_joints", "gather", "scatter", "node_static", "edge_static"}
    assert {f"core.{name}" for name in expected_buffers} <= keys
    other = build_model("gn", "gn_best", topology, seed=1)
    other.load_state_dict(model.state_dict(), strict=True)
    features, action = _inputs(topology, 3, 0)
    with torch.inference_mode():
        assert torch.equal(other.core(features, action), model.core(features, action))


def test_keep_freed_memory_is_idempotent() -> None:
    first = keep_freed_memory()
    assert keep_freed_memory() == first

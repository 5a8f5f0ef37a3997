"""Link-frame features (``FeatureConfig.link_frame``): the rotations, their inverse, and the loss frame."""

from __future__ import annotations

import math

import torch

from gn_model.model import TransitionBatch, quaternion_matrices
from gn_model.presets import build_model
from gn_robot.layout import ANGULAR_VELOCITY, LINEAR_VELOCITY, NODE_FEATURES, POSITION, QUATERNION
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf


def _state(topology, batch: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    state = torch.randn(batch, topology.state_dim, generator=generator)
    nodes = state[:, : NODE_FEATURES * topology.num_nodes].view(batch, topology.num_nodes, NODE_FEATURES)
    nodes[..., QUATERNION] /= nodes[..., QUATERNION].norm(dim=-1, keepdim=True)
    return state


def test_quaternion_matrices_are_rotations_of_the_right_sense() -> None:
    half = math.sqrt(0.5)
    about_z = quaternion_matrices(torch.tensor([half, 0.0, 0.0, half]))  # +90 degrees about z
    assert torch.allclose(about_z @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)
    random = quaternion_matrices(torch.randn(50, 4, generator=torch.Generator().manual_seed(0)) * 3)
    assert torch.allclose(random @ random.transpose(-1, -2), torch.eye(3).expand(50, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(random), torch.ones(50), atol=1e-5)


def test_link_frame_features_rotate_only_the_velocities() -> None:
    topology = topology_from_mjcf(base_mjcf("ant"))
    model = build_model("gn", "gn_link", topology, seed=0)
    state = _state(topology, 4, 1)
    features = model.features(state)
    nodes = state[:, : NODE_FEATURES * topology.num_nodes].view(4, topology.num_nodes, NODE_FEATURES)
    local = features[:, : NODE_FEATURES * topology.num_nodes].view(4, topology.num_nodes, NODE_FEATURES)
    rotations = quaternion_matrices(nodes[..., QUATERNION])
    for column in (LINEAR_VELOCITY, ANGULAR_VELOCITY):
        # R local = world, and the speed is the same in either frame
        back = (rotations @ local[..., column].unsqueeze(-1)).squeeze(-1)
        assert torch.allclose(back, nodes[..., column], atol=1e-5)
    assert torch.equal(local[..., QUATERNION], nodes[..., QUATERNION])
    assert torch.allclose(local[..., 2], nodes[..., 2])  # height unchanged; x, y root-relative as in gn_best
    assert torch.allclose(local[:, :, 0:2], nodes[:, :, 0:2] - nodes[:, :1, 0:2])
    split = NODE_FEATURES * topology.num_nodes
    assert torch.equal(features[:, split:], state[:, split:])  # joints untouched


def test_delta_frames_are_inverse_and_touch_positions_and_velocities_only() -> None:
    topology = topology_from_mjcf(base_mjcf("ant"))
    model = build_model("gn", "gn_link", topology, seed=0)
    state, delta = _state(topology, 5, 2), _state(topology, 5, 3)
    rotations = model.link_rotations(state)
    local = model.delta_to_model_frame(delta, rotations)
    assert torch.allclose(model.delta_to_world(local, rotations), delta, atol=1e-5)
    split = NODE_FEATURES * topology.num_nodes
    nodes, local_nodes = (d[:, :split].view(5, -1, NODE_FEATURES) for d in (delta, local))
    assert torch.equal(local_nodes[..., QUATERNION], nodes[..., QUATERNION])
    for column in (POSITION, LINEAR_VELOCITY, ANGULAR_VELOCITY):
        assert not torch.allclose(local_nodes[..., column], nodes[..., column])
        assert torch.allclose(local_nodes[..., column].norm(dim=-1), nodes[..., column].norm(dim=-1), atol=1e-5)
    # world-frame models leave deltas alone
    plain = build_model("gn", "gn_best", topology, seed=0)
    assert plain.link_rotations(state) is None
    assert torch.equal(plain.delta_to_model_frame(delta, None), delta)


def test_one_step_loss_is_the_link_frame_error_and_predictions_come_back_in_the_world_frame() -> None:
    topology = topology_from_mjcf(base_mjcf("half_cheetah"))
    model = build_model("mlp", "mlp_link", topology, seed=0)
    states, deltas = _state(topology, 64, 4), _state(topology, 64, 5) * 0.1
    actions = torch.rand(64, topology.action_dim, generator=torch.Generator().manual_seed(6)) * 2 - 1
    model.fit_normaliser(states, actions, deltas)
    # the normaliser saw the deltas in the link frames
    local = model.delta_to_model_frame(deltas, model.link_rotations(states))
    assert torch.allclose(model.normaliser.delta_mean, local.mean(dim=0), atol=1e-5)
    batch = TransitionBatch(states.unsqueeze(1), actions.unsqueeze(1), deltas.unsqueeze(1))
    with torch.no_grad():
        loss = model.loss(batch, "normalised_mse")
        predicted = model.predict_delta(states, actions)
        expected = model.normalised_error(predicted, deltas, states).mean()
        # predict_delta is the network's link-frame output rotated to the world
        rotations = model.link_rotations(states)
        raw = model._core_delta(model.features(states, rotations), actions)
    assert torch.allclose(loss, expected, rtol=1e-5)
    assert torch.allclose(model.delta_to_model_frame(predicted, rotations), raw, atol=1e-5)

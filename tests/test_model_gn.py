"""The batched GN block / graph network against Algorithm 1 written as plain loops."""

from __future__ import annotations

import pytest
import torch

from gn_model.config import GNConfig
from gn_model.graph import Graphs
from gn_model.networks import GNBlock
from gn_model.presets import build_model
from gn_model.reference import reference_gn_block, reference_graph_network
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf

torch.set_num_threads(1)

# 5 nodes: node 0 receives no edge, node 1 receives three, node 4 has no edge at all,
# node 2 -> 2 is a self-loop, 3 -> 1 appears twice (parallel edges).
SENDERS = torch.tensor([0, 2, 3, 3, 1, 2])
RECEIVERS = torch.tensor([1, 1, 1, 2, 3, 2])


def random_graph(batch: int, node_size: int, edge_size: int, global_size: int, seed: int) -> Graphs:
    generator = torch.Generator().manual_seed(seed)
    return Graphs(
        torch.randn(batch, 5, node_size, generator=generator, dtype=torch.float64),
        torch.randn(batch, len(SENDERS), edge_size, generator=generator, dtype=torch.float64),
        torch.randn(batch, global_size, generator=generator, dtype=torch.float64),
        SENDERS,
        RECEIVERS,
    )


@pytest.mark.parametrize("batch", [1, 4])
@pytest.mark.parametrize(
    "config",
    [
        GNConfig(hidden=(16,), edge_latent=8, node_latent=6, global_latent=5),
        GNConfig(hidden=(16, 12), edge_latent=7, node_latent=9, global_latent=3, layer_norm=True),
        GNConfig(hidden=(), edge_latent=4, node_latent=4, global_latent=4),
    ],
)
def test_batched_block_equals_algorithm_1_loops(batch: int, config: GNConfig) -> None:
    torch.manual_seed(0)
    block = GNBlock(node_size=3, edge_size=2, global_size=4, config=config).double()
    graph = random_graph(batch, 3, 2, 4, seed=batch)
    with torch.no_grad():
        batched = block(graph)
    looped = reference_gn_block(block, graph)
    for name in ("nodes", "edges", "globals_"):
        assert torch.allclose(getattr(batched, name), getattr(looped, name), atol=1e-6, rtol=0), name
    # Node 0 receives nothing: its output is f_n(g, n_0, 0); node 4 too.
    for node in (0, 4):
        expected = block.node_mlp(torch.cat((graph.globals_[0], graph.nodes[0, node], torch.zeros(config.edge_latent))))
        assert torch.allclose(batched.nodes[0, node], expected, atol=1e-6, rtol=0)
    # The gradient path (training) gives the same values as the no-grad path (planning).
    with_grad = block(graph)
    assert torch.allclose(with_grad.nodes, batched.nodes, atol=1e-12, rtol=0)


def test_block_gradients_equal_the_loop_gradients() -> None:
    torch.manual_seed(1)
    block = GNBlock(node_size=3, edge_size=2, global_size=4, config=GNConfig(hidden=(8,), edge_latent=5)).double()
    graph = random_graph(3, 3, 2, 4, seed=7)

    def gradients(outputs: Graphs) -> list[torch.Tensor]:
        block.zero_grad()
        (outputs.nodes.sum() + outputs.edges.square().sum() + outputs.globals_.sum()).backward()
        return [p.grad.clone() for p in block.parameters()]

    for batched, looped in zip(gradients(block(graph)), gradients(reference_gn_block(block, graph)), strict=True):
        assert torch.allclose(batched, looped, atol=1e-9, rtol=0)


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
@pytest.mark.parametrize("preset_name", ["gn_best", "gn_fast", "paper", "gn_mp3", "gn_decoders"])
@pytest.mark.parametrize("batch", [1, 3])
def test_graph_network_equals_the_loop_reference(robot: str, preset_name: str, batch: int) -> None:
    topology = topology_from_mjcf(base_mjcf(robot))
    model = build_model("gn", preset_name, topology, seed=3).double()
    generator = torch.Generator().manual_seed(batch)
    features = torch.randn(batch, topology.state_dim, generator=generator, dtype=torch.float64)
    action = torch.rand(batch, topology.action_dim, generator=generator, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        batched = model.core(features, action)
        looped = reference_graph_network(model.core, features, action)
    assert batched.shape == (batch, topology.state_dim)
    assert torch.allclose(batched, looped, atol=1e-6, rtol=0)
    assert batched.abs().max() > 1e-3  # not trivially zero

"""Algorithm 1 written literally: Python loops over graphs, edges and nodes (tests only).

Same weights as :class:`gn_model.networks.GNBlock` / :class:`gn_model.networks.GraphNetwork`,
evaluated on the literal concatenations of the paper, one sample at a time. Slow by design; it
exists so that a test can check the batched, factored implementation against it.
"""

from __future__ import annotations

import torch

from gn_model.graph import Graphs
from gn_model.networks import GNBlock, GraphNetwork, PerNodeLinear


def reference_gn_block(block: GNBlock, graph: Graphs) -> Graphs:
    """Algorithm 1 on every graph of ``graph`` (a dense batch), one edge and one node at a time."""
    senders = [int(s) for s in graph.senders]
    receivers = [int(r) for r in graph.receivers]
    batch, num_nodes = graph.nodes.shape[0], graph.nodes.shape[1]
    all_nodes, all_edges, all_globals = [], [], []
    for b in range(batch):
        g, nodes, edges = graph.globals_[b], graph.nodes[b], graph.edges[b]
        # for each edge: gather sender and receiver nodes, e*_j = f_e(g, n_sj, n_rj, e_j)
        new_edges = [
            block.edge_mlp(torch.cat((g, nodes[senders[j]], nodes[receivers[j]], edges[j])))
            for j in range(len(senders))
        ]
        # for each node: ê_i = sum of e*_j with r_j = i; n*_i = f_n(g, n_i, ê_i)
        new_nodes = []
        for i in range(num_nodes):
            aggregated = edges.new_zeros(block.edge_mlp.out_features)
            for j in range(len(senders)):
                if receivers[j] == i:
                    aggregated = aggregated + new_edges[j]
            new_nodes.append(block.node_mlp(torch.cat((g, nodes[i], aggregated))))
        # aggregate all edges and all nodes; g* = f_g(g, n̂, ê)
        edge_sum = torch.stack(new_edges).sum(dim=0)
        node_sum = torch.stack(new_nodes).sum(dim=0)
        if block.global_mlp is not None:
            all_globals.append(block.global_mlp(torch.cat((g, node_sum, edge_sum))))
        all_nodes.append(torch.stack(new_nodes))
        all_edges.append(torch.stack(new_edges))
    nodes, edges = torch.stack(all_nodes), torch.stack(all_edges)
    globals_ = torch.stack(all_globals) if all_globals else None
    return Graphs(nodes, edges, globals_, graph.senders, graph.receivers)


def reference_graph_network(network: GraphNetwork, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Figure 2c with :func:`reference_gn_block`: delta ``[B, S]`` (model units), per-sample loops."""
    graph = network.input_graph(features, action)
    out = reference_gn_block(network.block1, graph)
    for _ in range(network.core_steps):  # GNB2 on concat(GNB1(G), G), then again on concat(its output, G)
        out = reference_gn_block(network.block2, _skip(out, graph))
    num_joints = network.structure.num_joints
    head = network.node_head

    def node_delta(latent: torch.Tensor, node: int) -> torch.Tensor:
        if isinstance(head, PerNodeLinear):
            return head.weight[node] @ latent + head.bias[node]
        return head(latent)

    rows = []
    for b in range(features.shape[0]):
        node_part = [node_delta(out.nodes[b, i], i) for i in range(out.nodes.shape[1])]
        joint_part = [network.joint_head(out.edges[b, j] + out.edges[b, num_joints + j]) for j in range(num_joints)]
        rows.append(torch.cat(node_part + joint_part))
    return torch.stack(rows)


def _skip(latent: Graphs, graph: Graphs) -> Graphs:
    """The graph skip connection concat(latent, G), feature-wise on nodes, edges and globals."""
    return Graphs(
        torch.cat((latent.nodes, graph.nodes), dim=-1),
        torch.cat((latent.edges, graph.edges), dim=-1),
        torch.cat((latent.globals_, graph.globals_), dim=-1),
        graph.senders,
        graph.receivers,
    )

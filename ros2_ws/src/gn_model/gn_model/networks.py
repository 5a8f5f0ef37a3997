"""Network cores: the GN block of Algorithm 1 (batched), the two-block graph network and the MLP.

The cores work in the model's input/target units (normalised or raw, see
:class:`gn_model.normaliser.Normaliser`); :class:`gn_model.model.ForwardModel` does the rest.

Speed (the MPC evaluates 15,000 graphs per action): every MLP's first layer is a
:class:`torch.nn.Linear` on the concatenation of its inputs, but it is evaluated piecewise, one
weight slice per input group, which is the same sum. That lets the edge function's sender and
receiver terms be computed once per node and gathered per edge (N rows instead of E), the graph
skip connection (concatenation of GNB1's output with the input graph) cost no copy, and static
features (edge direction, one-hot ids: the same for every graph of the batch) be projected once
per call instead of once per graph. :mod:`gn_model.reference` evaluates the same weights on the
literal concatenations with Python loops; the tests check both agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from gn_model.config import FeatureConfig, GNConfig, MLPConfig
from gn_model.graph import EDGE_FEATURES, GraphIndex, Graphs, GraphStructure, deltas_to_state_delta, split_state
from gn_sim.layout import JOINT_FEATURES, NODE_FEATURES


class GroupMLP(nn.Module):
    """An MLP whose first layer can be evaluated piecewise on groups of input columns.

    ``forward(x)`` is the plain MLP on ``x [..., in_size]``; ``tail(first_pre)`` applies
    everything after the first layer's affine map (activation, remaining layers, LayerNorm).
    """

    def __init__(self, in_size: int, hidden: Sequence[int], out_size: int, layer_norm: bool) -> None:
        super().__init__()
        sizes = [*hidden, out_size]
        self.first = nn.Linear(in_size, sizes[0])
        self.rest = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.norm = nn.LayerNorm(out_size) if layer_norm else None

    def tail(self, first_pre: torch.Tensor) -> torch.Tensor:
        """Everything after the first affine map; ``first_pre`` may be modified in place."""
        x = first_pre
        for layer in self.rest:
            x = F.linear(torch.relu_(x) if not torch.is_grad_enabled() else torch.relu(x), layer.weight, layer.bias)
        return self.norm(x) if self.norm is not None else x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.tail(self.first(x))

    def weight_columns(self, start: int, stop: int) -> torch.Tensor:
        """First-layer weight slice ``[H, stop - start]`` for input columns ``start:stop``."""
        return self.first.weight[:, start:stop]


def _add(total: torch.Tensor | None, term: torch.Tensor) -> torch.Tensor:
    """``total + term`` with broadcasting (in place when shapes allow and no grad is tracked)."""
    if total is None:
        return term
    if not torch.is_grad_enabled() and total.shape == torch.broadcast_shapes(total.shape, term.shape):
        return total.add_(term)
    return total + term


class GNBlock(nn.Module):
    """One GN block (Algorithm 1, Battaglia et al. 2018 full block without attention).

    Inputs are lists of feature groups whose concatenation (in list order) is the graph's
    feature vector: node groups ``[B, N, F]`` or static ``[N, F]``, edge groups ``[B, E, F]`` or
    static ``[E, F]``, global groups ``[B, F]``. Steps::

        e*_j = f_e(g, n_{s_j}, n_{r_j}, e_j)          for every edge
        ê_i  = sum_{j: r_j = i} e*_j                   for every node (0 if none)
        n*_i = f_n(g, n_i, ê_i)                        for every node
        g*   = f_g(g, sum_i n*_i, sum_j e*_j)

    Output: ``nodes [B, N, node_latent]``, ``edges [B, E, edge_latent]``, ``globals [B,
    global_latent]`` (None when ``need_globals`` is False: the last block's g* feeds nothing).
    """

    def __init__(
        self, node_sizes: Sequence[int], edge_sizes: Sequence[int], global_sizes: Sequence[int], config: GNConfig
    ) -> None:
        super().__init__()
        self.node_sizes, self.edge_sizes, self.global_sizes = tuple(node_sizes), tuple(edge_sizes), tuple(global_sizes)
        node_in, edge_in, global_in = sum(node_sizes), sum(edge_sizes), sum(global_sizes)
        self.edge_mlp = GroupMLP(global_in + 2 * node_in + edge_in, config.hidden, config.edge_latent, config.layer_norm)
        self.node_mlp = GroupMLP(global_in + node_in + config.edge_latent, config.hidden, config.node_latent, config.layer_norm)
        self.global_mlp = GroupMLP(
            global_in + config.node_latent + config.edge_latent, config.hidden, config.global_latent, config.layer_norm
        )

    def forward(
        self,
        nodes: Sequence[torch.Tensor],
        edges: Sequence[torch.Tensor],
        globals_: Sequence[torch.Tensor],
        senders: torch.Tensor,
        receivers: torch.Tensor,
        need_globals: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        batch = globals_[0].shape[0]
        num_nodes = next(n.shape[-2] for n in nodes)
        global_in, node_in = sum(self.global_sizes), sum(self.node_sizes)

        # f_e first layer: W_g g + W_s n_s + W_r n_r + W_e e + b, with W_s/W_r applied per node.
        hidden = self.edge_mlp.first.out_features
        global_term = _project_groups(globals_, self.edge_mlp, 0)  # [B, H]
        node_pair: torch.Tensor | None = None  # [B or 1, N, 2H]: sender half, receiver half
        offset = global_in
        for group in nodes:
            size = group.shape[-1]
            weight = torch.cat(
                (
                    self.edge_mlp.weight_columns(offset, offset + size),
                    self.edge_mlp.weight_columns(offset + node_in, offset + node_in + size),
                )
            )
            node_pair = _add(node_pair, F.linear(group, weight))
            offset += size
        assert node_pair is not None
        if node_pair.dim() == 2:
            node_pair = node_pair.unsqueeze(0)
        pre = node_pair[..., :hidden].index_select(-2, senders)
        pre = _add(pre, node_pair[..., hidden:].index_select(-2, receivers))
        offset = global_in + 2 * node_in
        static_edges: torch.Tensor | None = None
        for group in edges:
            size = group.shape[-1]
            term = F.linear(group, self.edge_mlp.weight_columns(offset, offset + size))
            if group.dim() == 2:
                static_edges = _add(static_edges, term)
            else:
                pre = _add(pre, term)
            offset += size
        static_edges = self.edge_mlp.first.bias if static_edges is None else static_edges + self.edge_mlp.first.bias
        pre = _add(pre, static_edges)
        pre = _add(pre, global_term.unsqueeze(1))
        if pre.shape[0] != batch:
            pre = pre.expand(batch, -1, -1).contiguous()
        edges_out = self.edge_mlp.tail(pre)  # [B, E, Le]

        # Sum of incoming edges per receiver (zeros for a node that receives none).
        incoming = edges_out.new_zeros(batch, num_nodes, edges_out.shape[-1]).index_add_(1, receivers, edges_out)

        # f_n first layer: W_g g + W_n n + W_a ê + b.
        pre_nodes = _project_groups(globals_, self.node_mlp, 0).unsqueeze(1) + self.node_mlp.first.bias
        offset = global_in
        for group in nodes:
            size = group.shape[-1]
            pre_nodes = _add(pre_nodes, F.linear(group, self.node_mlp.weight_columns(offset, offset + size)))
            offset += size
        pre_nodes = _add(pre_nodes, F.linear(incoming, self.node_mlp.weight_columns(offset, offset + incoming.shape[-1])))
        if pre_nodes.shape[0] != batch or pre_nodes.shape[1] != num_nodes:
            pre_nodes = pre_nodes.expand(batch, num_nodes, -1).contiguous()
        nodes_out = self.node_mlp.tail(pre_nodes)  # [B, N, Ln]

        if not need_globals:
            return nodes_out, edges_out, None
        # f_g(g, sum of nodes, sum of edges).
        pre_global = _project_groups(globals_, self.global_mlp, 0) + self.global_mlp.first.bias
        offset = global_in
        for summed in (nodes_out.sum(dim=1), edges_out.sum(dim=1)):
            pre_global = pre_global + F.linear(summed, self.global_mlp.weight_columns(offset, offset + summed.shape[-1]))
            offset += summed.shape[-1]
        return nodes_out, edges_out, self.global_mlp.tail(pre_global)


def _project_groups(groups: Sequence[torch.Tensor], mlp: GroupMLP, offset: int) -> torch.Tensor:
    """Sum of the first-layer terms of consecutive input groups starting at column ``offset``."""
    total: torch.Tensor | None = None
    for group in groups:
        size = group.shape[-1]
        total = _add(total, F.linear(group, mlp.weight_columns(offset, offset + size)))
        offset += size
    assert total is not None
    return total


class GraphNetwork(nn.Module):
    """Section 3.1 / Figure 2c: GNB1, concat(G', G), GNB2, linear heads per node and per edge.

    ``forward(features [B, S], action [B, A]) -> delta [B, S]`` in the model's (normalised or
    raw) units. Node head: ``[node_latent] -> [13]`` per node. Joint head: the delta ``[2]`` of
    joint j (its angle and velocity) is one linear layer ``[edge_latent] -> [2]`` applied to the
    sum of the output features of its two directed edges (j and J + j), so both directions
    contribute symmetrically.
    """

    def __init__(
        self, structure: GraphStructure, features: FeatureConfig, config: GNConfig, device: torch.device | str
    ) -> None:
        super().__init__()
        self.structure = structure
        self.global_size = features.global_size
        index = GraphIndex(structure, device)
        self.register_buffer("senders", index.senders)
        self.register_buffer("receivers", index.receivers)
        self.register_buffer("edge_joints", index.edge_joints)
        # Static features (same for every graph): direction [E, 1], optional one-hot ids.
        self.register_buffer("edge_direction", index.edge_directions.view(-1, 1).clone())
        num_nodes, num_joints = structure.num_nodes, structure.num_joints
        self.register_buffer(
            "node_onehot", torch.eye(num_nodes, device=index.device) if features.node_ids else torch.zeros(num_nodes, 0)
        )
        joint_onehot = torch.eye(num_joints, device=index.device).index_select(0, index.edge_joints)
        self.register_buffer("edge_onehot", joint_onehot if features.joint_ids else torch.zeros(2 * num_joints, 0))
        node_sizes = [NODE_FEATURES] + ([num_nodes] if features.node_ids else [])
        edge_sizes = [EDGE_FEATURES - 1, 1] + ([num_joints] if features.joint_ids else [])
        global_sizes = [features.global_size]
        self.block1 = GNBlock(node_sizes, edge_sizes, global_sizes, config)
        self.block2 = GNBlock(
            [config.node_latent, *node_sizes], [config.edge_latent, *edge_sizes], [config.global_latent, *global_sizes], config
        )
        self.node_head = nn.Linear(config.node_latent, NODE_FEATURES)
        self.joint_head = nn.Linear(config.edge_latent, JOINT_FEATURES)
        self.to(device)

    def input_groups(
        self, features: torch.Tensor, action: torch.Tensor
    ) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
        """Feature groups of the input graph G: nodes, edges, globals (static groups unbatched)."""
        nodes, joints = split_state(features, self.structure.num_nodes)
        per_edge = torch.cat((action.unsqueeze(-1), joints), dim=-1).index_select(1, self.edge_joints)  # [B, E, 3]
        node_groups = [nodes] + ([self.node_onehot] if self.node_onehot.shape[1] else [])
        edge_groups = [per_edge, self.edge_direction] + ([self.edge_onehot] if self.edge_onehot.shape[1] else [])
        global_groups = [features.new_zeros(features.shape[0], self.global_size)]
        return node_groups, edge_groups, global_groups

    def input_graph(self, features: torch.Tensor, action: torch.Tensor) -> Graphs:
        """The input graph G with every group concatenated (static ones broadcast): for tests."""
        node_groups, edge_groups, global_groups = self.input_groups(features, action)
        batch = features.shape[0]
        nodes = torch.cat([g.expand(batch, -1, -1) if g.dim() == 2 else g for g in node_groups], dim=-1)
        edges = torch.cat([g.expand(batch, -1, -1) if g.dim() == 2 else g for g in edge_groups], dim=-1)
        return Graphs(nodes, edges, torch.cat(global_groups, dim=-1), self.senders, self.receivers)

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        node_groups, edge_groups, global_groups = self.input_groups(features, action)
        nodes1, edges1, globals1 = self.block1(node_groups, edge_groups, global_groups, self.senders, self.receivers)
        assert globals1 is not None
        nodes2, edges2, _ = self.block2(
            [nodes1, *node_groups],
            [edges1, *edge_groups],
            [globals1, *global_groups],
            self.senders,
            self.receivers,
            need_globals=False,
        )
        num_joints = self.structure.num_joints
        node_deltas = self.node_head(nodes2)  # [B, N, 13]
        joint_deltas = self.joint_head(edges2[:, :num_joints] + edges2[:, num_joints:])  # [B, J, 2]
        return deltas_to_state_delta(node_deltas, joint_deltas)


class MLPDynamics(nn.Module):
    """Nagabandi et al. 2017: ``delta [B, S] = MLP(concat(features [B, S], action [B, A]))``."""

    def __init__(self, state_dim: int, action_dim: int, config: MLPConfig, device: torch.device | str) -> None:
        super().__init__()
        sizes = [state_dim + action_dim, *config.hidden]
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), nn.ReLU(inplace=True)]
        layers.append(nn.Linear(sizes[-1], state_dim))
        self.net = nn.Sequential(*layers)
        self.to(device)

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat((features, action), dim=-1))

"""Network cores: the GN block of Algorithm 1 (batched), the two-block graph network and the MLP.

The cores work in the model's input/target units (normalised or raw, see
:class:`gn_model.normaliser.Normaliser`); :class:`gn_model.model.ForwardModel` does the rest.

Speed (the MPC evaluates 15,000 graphs per action): every MLP's first layer is a
:class:`torch.nn.Linear` on the concatenation of its inputs (the order of Algorithm 1), but the
GN block evaluates it piecewise, one weight slice per input, which is the same sum: f_e's sender
and receiver terms are computed once per node (N rows) and added to the edges by one small GEMM
with the graph's incidence matrix, the other terms are accumulated into the same buffer by
in-place GEMMs, so no per-edge concatenation is built.
:meth:`GraphNetwork.forward` goes further (:meth:`GNBlock.forward_pieces`): the one-hot ids and
edge directions are folded into one constant row per node / edge (with the biases), the skip
connection concat(GNB1(G), G) is never built (separate GEMMs per piece), f_e's action/joint terms
are computed per joint and gathered with the node terms by one GEMM, the constant add and the
first ReLU are one fused pass, and the last linear layer of every f_e / f_n (no LayerNorm) is never
applied: it is composed into the linear maps that consume it (:class:`LinearForm`). Same function,
float rounding apart (the tests check 1e-5 in float32 against the reference).
:mod:`gn_model.reference` evaluates the same weights on the literal concatenations with Python
loops over graphs, edges and nodes; the tests check that both agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional

from gn_model import fused
from gn_model.config import FeatureConfig, GNConfig, MLPConfig
from gn_model.graph import EDGE_FEATURES, GraphIndex, Graphs, deltas_to_state_delta, split_state
from gn_robot.layout import JOINT_FEATURES, NODE_FEATURES
from gn_robot.topology import RobotTopology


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

    def tail(self, first_pre: torch.Tensor, activated: bool = False) -> torch.Tensor:
        """Everything after the first affine map; ``first_pre`` may be modified in place.

        ``activated``: ``first_pre`` already went through the first ReLU (see :meth:`add_tail`)."""
        x = first_pre
        for number, layer in enumerate(self.rest):
            if not (activated and number == 0):
                x = torch.relu_(x) if not torch.is_grad_enabled() else torch.relu(x)
            x = functional.linear(x, layer.weight, layer.bias)
        return self.norm(x) if self.norm is not None else x

    def add_tail(self, partial_pre: torch.Tensor, addend: torch.Tensor) -> torch.Tensor:
        """``tail(partial_pre + addend)`` (``addend`` broadcast); without grad the addition and the first
        ReLU are one fused in-place pass over ``partial_pre``."""
        if torch.is_grad_enabled():
            return self.tail(partial_pre + addend)
        if not len(self.rest):
            return self.tail(partial_pre.add_(addend))
        return self.tail(_add_relu_(partial_pre, addend), activated=True)

    def add_tail_form(self, partial_pre: torch.Tensor, addend: torch.Tensor) -> LinearForm:
        """:meth:`add_tail` with the last linear layer left unapplied (when there is no LayerNorm)."""
        if self.norm is not None or not len(self.rest):
            return LinearForm(self.add_tail(partial_pre, addend), None, None)
        if torch.is_grad_enabled():
            x = torch.relu(partial_pre + addend)
        else:
            x = _add_relu_(partial_pre, addend)
        for layer in self.rest[:-1]:
            x = functional.linear(x, layer.weight, layer.bias)
            x = torch.relu_(x) if not torch.is_grad_enabled() else torch.relu(x)
        last = self.rest[-1]
        return LinearForm(x, last.weight, last.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.tail(self.first(x))

    @property
    def out_features(self) -> int:
        return self.rest[-1].out_features if len(self.rest) else self.first.out_features

    def weight_columns(self, start: int, stop: int) -> torch.Tensor:
        """First-layer weight slice ``[H, stop - start]`` for input columns ``start:stop``."""
        return self.first.weight[:, start:stop]


def incidence(senders: torch.Tensor, receivers: torch.Tensor, num_nodes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The fixed graph as matrices: ``gather [E, 2N + 1]`` = [one-hot sender | one-hot receiver |
    1] and ``scatter [N, E]`` = one-hot receiver, transposed (float, on the indices' device)."""
    num_edges = senders.shape[0]
    gather = torch.zeros(num_edges, 2 * num_nodes + 1, device=senders.device)
    rows = torch.arange(num_edges, device=senders.device)
    gather[rows, senders] = 1.0
    gather[rows, num_nodes + receivers] = 1.0
    gather[:, 2 * num_nodes] = 1.0
    scatter = torch.zeros(num_nodes, num_edges, device=senders.device)
    scatter[receivers, rows] = 1.0
    return gather, scatter


def _add_relu_(values: torch.Tensor, addend: torch.Tensor) -> torch.Tensor:
    """``relu(values + addend)`` in place: one fused pass (aten::_add_relu_) in float32 / float64."""
    if values.dtype in (torch.float32, torch.float64):
        return torch.ops.aten._add_relu_(values, addend)
    return values.add_(addend).relu_()


class LinearForm(NamedTuple):
    """``hidden @ weight.T + bias`` not evaluated yet (``weight`` None: ``hidden`` itself): the output of
    an MLP whose last linear layer is left to be composed into the linear maps that consume it."""

    hidden: torch.Tensor
    """[..., K]"""
    weight: torch.Tensor | None
    """[L, K]"""
    bias: torch.Tensor | None
    """[L]"""

    @property
    def size(self) -> int:
        """L, the width of the output it stands for."""
        return self.hidden.shape[-1] if self.weight is None else self.weight.shape[0]

    def through(self, consumer: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``consumer [H, L]`` applied to this output = ``hidden @ composed.T + constant``: (composed
        ``[H, K]``, constant ``[H]`` or None)."""
        if self.weight is None:
            return consumer, None
        return consumer @ self.weight, (consumer @ self.bias if self.bias is not None else None)

    def evaluate(self) -> torch.Tensor:
        return self.hidden if self.weight is None else functional.linear(self.hidden, self.weight, self.bias)


def _stacked_products(
    blocks: list[tuple[int, list[tuple[torch.Tensor, torch.Tensor]]]], batch: int, hidden: int, like: torch.Tensor
) -> torch.Tensor:
    """Row blocks ``sum_k input_k @ weight_k.T`` stacked: ``[sum rows, B, H]`` (written in place without grad)."""
    if torch.is_grad_enabled():
        parts = []
        for rows, products in blocks:
            part = None
            for value, weight in products:
                part = value @ weight.t() if part is None else part.addmm(value, weight.t())
            parts.append(part.view(rows, batch, hidden))
        return torch.cat(parts)
    out = like.new_empty(sum(rows for rows, _ in blocks), batch, hidden)
    first = 0
    for rows, products in blocks:
        target = out[first : first + rows].view(rows * batch, hidden)
        torch.mm(products[0][0], products[0][1].t(), out=target)
        for value, weight in products[1:]:
            target.addmm_(value, weight.t())
        first += rows
    return out


class GNBlock(nn.Module):
    """One GN block (Algorithm 1; Battaglia et al. 2018's full block) on a dense batch of graphs.

    For input graph ``(g [B, Fg], n [B, N, Fn], e [B, E, Fe], senders [E], receivers [E])``::

        e*_j = f_e(g, n_{s_j}, n_{r_j}, e_j)          for every edge
        ê_i  = sum_{j: r_j = i} e*_j                   for every node (0 if it receives none)
        n*_i = f_n(g, n_i, ê_i)                        for every node
        g*   = f_g(g, sum_i n*_i, sum_j e*_j)

    Output graph: nodes ``[B, N, node_latent]``, edges ``[B, E, edge_latent]``, globals ``[B,
    global_latent]`` (None when ``need_globals`` is False or the block has no f_g). Each f is a
    :class:`GroupMLP` whose first layer takes the concatenation in the order written above.

    :meth:`forward_node_major` is the fast path (graph-major layout ``[N, B, F]``, ``[E, B, F]``):
    f_e's first layer is evaluated piecewise, W_s n and W_r n once per node and W_g g + b once
    per graph, and one small GEMM with the ``gather`` incidence matrix adds the right sender and
    receiver rows to every edge; the sum over incoming edges is one GEMM with ``scatter``.
    """

    def __init__(
        self, node_size: int, edge_size: int, global_size: int, config: GNConfig, with_global: bool = True
    ) -> None:
        super().__init__()
        self.node_size, self.edge_size, self.global_size = node_size, edge_size, global_size
        self.edge_mlp = GroupMLP(
            global_size + 2 * node_size + edge_size, config.hidden, config.edge_latent, config.layer_norm
        )
        self.node_mlp = GroupMLP(
            global_size + node_size + config.edge_latent, config.hidden, config.node_latent, config.layer_norm
        )
        self.global_mlp = (
            GroupMLP(
                global_size + config.node_latent + config.edge_latent,
                config.hidden if config.global_hidden is None else config.global_hidden,
                config.global_latent,
                config.layer_norm,
            )
            if with_global
            else None
        )

    def forward(self, graph: Graphs, need_globals: bool = True) -> Graphs:
        """Batch-major API (``Graphs`` of ``[B, N, F]`` / ``[B, E, F]``)."""
        gather, scatter = incidence(graph.senders, graph.receivers, graph.nodes.shape[1])
        nodes, edges, globals_ = self.forward_node_major(
            graph.nodes.transpose(0, 1).contiguous(),
            graph.edges.transpose(0, 1).contiguous(),
            graph.globals_,
            gather.to(graph.nodes.dtype),
            scatter.to(graph.nodes.dtype),
            need_globals,
        )
        return Graphs(nodes.transpose(0, 1), edges.transpose(0, 1), globals_, graph.senders, graph.receivers)

    def forward_node_major(
        self,
        nodes: torch.Tensor,
        edges: torch.Tensor,
        globals_: torch.Tensor,
        gather: torch.Tensor,
        scatter: torch.Tensor,
        need_globals: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``nodes [N, B, Fn]``, ``edges [E, B, Fe]`` (contiguous), ``globals_ [B, Fg]``, incidence
        matrices from :func:`incidence` -> ``nodes [N, B, Ln]``, ``edges [E, B, Le]``, globals."""
        num_nodes, batch, _ = nodes.shape
        num_edges = edges.shape[0]
        fg, fn = self.global_size, self.node_size
        nodes_2d = nodes.view(num_nodes * batch, -1)

        # f_e first layer: rows [W_s n_i (N) | W_r n_i (N) | W_g g + b (1)], then per edge
        # W_e e_j + the sender row + the receiver row + the global row (one GEMM with `gather`).
        mlp = self.edge_mlp
        hidden = mlp.first.out_features
        sender_weight, receiver_weight = mlp.weight_columns(fg, fg + fn), mlp.weight_columns(fg + fn, fg + 2 * fn)
        global_weight = mlp.weight_columns(0, fg)
        if torch.is_grad_enabled():
            terms = torch.cat(
                (
                    functional.linear(nodes_2d, sender_weight),
                    functional.linear(nodes_2d, receiver_weight),
                    functional.linear(globals_, global_weight, mlp.first.bias),
                )
            )
        else:  # the same rows, written in place
            terms = nodes.new_empty((2 * num_nodes + 1) * batch, hidden)
            rows = num_nodes * batch
            torch.mm(nodes_2d, sender_weight.t(), out=terms[:rows])
            torch.mm(nodes_2d, receiver_weight.t(), out=terms[rows : 2 * rows])
            torch.addmm(mlp.first.bias, globals_, global_weight.t(), out=terms[2 * rows :])
        edge_weight = mlp.weight_columns(fg + 2 * fn, mlp.first.in_features)
        pre = torch.mm(edges.view(num_edges * batch, -1), edge_weight.t())  # [E B, H]
        pre.view(num_edges, batch * hidden).addmm_(gather, terms.view(2 * num_nodes + 1, batch * hidden))
        edges_out = mlp.tail(pre).view(num_edges, batch, -1)  # [E, B, Le]

        # Sum of incoming edges per receiver (0 for a node that receives none).
        latent_e = edges_out.shape[-1]
        incoming = torch.mm(scatter, edges_out.view(num_edges, batch * latent_e)).view(num_nodes * batch, latent_e)

        # f_n first layer: W_n n + W_a ê (two GEMMs into one buffer) + (W_g g + b) per graph.
        mlp = self.node_mlp
        pre = torch.mm(nodes_2d, mlp.weight_columns(fg, fg + fn).t())  # [N B, H]
        pre.addmm_(incoming, mlp.weight_columns(fg + fn, fg + fn + latent_e).t())
        pre = pre.view(num_nodes, batch, -1)
        pre += functional.linear(globals_, mlp.weight_columns(0, fg), mlp.first.bias)  # broadcast over N
        nodes_out = mlp.tail(pre)  # [N, B, Ln]

        new_globals = None
        if need_globals and self.global_mlp is not None:  # f_g(g, sum of nodes, sum of edges): B rows
            summed = torch.cat((globals_, nodes_out.sum(dim=0), edges_out.sum(dim=0)), dim=-1)
            new_globals = self.global_mlp(summed)
        return nodes_out, edges_out, new_globals

    def forward_pieces(
        self,
        network: GraphNetwork,
        nodes_latent: LinearForm | None,
        nodes_dynamic: torch.Tensor,
        edges_latent: LinearForm | None,
        per_joint: torch.Tensor,
        globals_latent: torch.Tensor | None,
        need_globals: bool = True,
    ) -> tuple[LinearForm, LinearForm, torch.Tensor | None]:
        """The block on an input graph given in pieces (graph-major, contiguous).

        Node input = concat(``nodes_latent`` (or none), ``nodes_dynamic [N, B, 13]``,
        ``network.node_static [N, Ns]``); edge input = concat(``edges_latent`` (or none),
        ``per_joint[edge_joints] [E, B, 3]``, ``network.edge_static [E, Es]``); global input =
        concat(``globals_latent [B, Lg]`` (or none), zeros). Same outputs as
        :meth:`forward_node_major` on the concatenations, but nodes and edges come back as
        :class:`LinearForm`: the last layer of f_e / f_n is not applied, its weights are composed
        into the linear maps that consume it (the next block's first layers, the sums, the heads).
        """
        num_nodes, batch, dynamic = nodes_dynamic.shape
        num_joints = per_joint.shape[0]
        num_edges = network.gather_joint.shape[0]
        latent_n = 0 if nodes_latent is None else nodes_latent.size
        latent_e = 0 if edges_latent is None else edges_latent.size
        latent_g = 0 if globals_latent is None else globals_latent.shape[-1]
        fg, fn = self.global_size, self.node_size
        grad = torch.is_grad_enabled()
        node_static, edge_static = network.node_static, network.edge_static
        senders, receivers = network.senders, network.receivers
        nodes_2d = nodes_dynamic.view(num_nodes * batch, dynamic)
        latent_2d = None if nodes_latent is None else nodes_latent.hidden.reshape(num_nodes * batch, -1)

        # --- f_e first layer ---
        mlp = self.edge_mlp
        weight = mlp.first.weight
        hidden = weight.shape[0]
        s0, r0, e0 = fg, fg + fn, fg + 2 * fn
        # constant per edge: bias + static sender / receiver / edge columns (+ latent biases)  [E, H]
        const = mlp.first.bias + edge_static @ weight[:, e0 + latent_e + 3 :].t()
        if node_static.shape[1]:
            const = (
                const
                + node_static.index_select(0, senders) @ weight[:, s0 + latent_n + dynamic : r0].t()
                + node_static.index_select(0, receivers) @ weight[:, r0 + latent_n + dynamic : e0].t()
            )
        # rows [sender terms (N) | receiver terms (N) | joint terms (J) | global term (1)] x [B H]
        blocks = []  # (row count, [(input [rows B, F], weight [H, F])])
        for start in (s0, r0):
            products = [(nodes_2d, weight[:, start + latent_n : start + latent_n + dynamic])]
            if nodes_latent is not None and latent_2d is not None:
                composed, constant = nodes_latent.through(weight[:, start : start + latent_n])
                products.append((latent_2d, composed))
                if constant is not None:
                    const = const + constant
            blocks.append((num_nodes, products))
        joint_weight = weight[:, e0 + latent_e : e0 + latent_e + 3]
        blocks.append((num_joints, [(per_joint.view(num_joints * batch, 3), joint_weight)]))
        if globals_latent is not None:
            blocks.append((1, [(globals_latent, weight[:, :latent_g])]))
        terms = _stacked_products(blocks, batch, hidden, nodes_dynamic)
        gather = network.gather_joint if globals_latent is not None else network.gather_joint[:, :-1]
        terms = terms.view(gather.shape[1], batch * hidden)
        if edges_latent is not None:
            composed, constant = edges_latent.through(weight[:, e0 : e0 + latent_e])
            if constant is not None:
                const = const + constant
            pre = torch.mm(edges_latent.hidden.reshape(num_edges * batch, -1), composed.t())
            pre = pre.view(num_edges, batch * hidden)
            pre = pre.addmm_(gather, terms) if not grad else pre.addmm(gather, terms)
        else:
            pre = torch.mm(gather, terms)
        edges_out = mlp.add_tail_form(pre.view(num_edges, batch, hidden), const.unsqueeze(1))  # [E, B, *]

        # --- f_n first layer: W_n n + W_a ê + constant per node + global term ---
        mlp = self.node_mlp
        weight = mlp.first.weight
        const = mlp.first.bias.expand(num_nodes, -1)
        if node_static.shape[1]:
            const = const + node_static @ weight[:, fg + latent_n + dynamic : fg + fn].t()
        width = edges_out.hidden.shape[-1]
        incoming = torch.mm(network.scatter, edges_out.hidden.reshape(num_edges, batch * width))
        composed, constant = edges_out.through(weight[:, fg + fn : fg + fn + edges_out.size])
        if constant is not None:  # each incoming edge brings the bias of f_e's last layer
            const = const + network.scatter.sum(dim=1, keepdim=True) * constant
        pre = torch.mm(incoming.view(num_nodes * batch, width), composed.t())
        dynamic_weight = weight[:, fg + latent_n : fg + latent_n + dynamic].t()
        pre = pre.addmm_(nodes_2d, dynamic_weight) if not grad else pre.addmm(nodes_2d, dynamic_weight)
        if nodes_latent is not None and latent_2d is not None:
            composed, constant = nodes_latent.through(weight[:, fg : fg + latent_n])
            if constant is not None:
                const = const + constant
            pre = pre.addmm_(latent_2d, composed.t()) if not grad else pre.addmm(latent_2d, composed.t())
        pre = pre.view(num_nodes, batch, -1)
        if globals_latent is not None:
            bias = const.unsqueeze(1) + (globals_latent @ weight[:, :latent_g].t()).unsqueeze(0)
        else:
            bias = const.unsqueeze(1)
        nodes_out = mlp.add_tail_form(pre, bias)  # [N, B, *]

        new_globals = None
        if need_globals and self.global_mlp is not None:  # f_g(g, sum of nodes, sum of edges): B rows
            mlp = self.global_mlp
            weight = mlp.first.weight
            node_weight, node_constant = nodes_out.through(weight[:, fg : fg + nodes_out.size])
            edge_weight, edge_constant = edges_out.through(weight[:, fg + nodes_out.size :])
            bias = mlp.first.bias
            if node_constant is not None:
                bias = bias + num_nodes * node_constant
            if edge_constant is not None:
                bias = bias + num_edges * edge_constant
            pre = torch.addmm(bias, nodes_out.hidden.sum(dim=0), node_weight.t())
            pre = pre.addmm(edges_out.hidden.sum(dim=0), edge_weight.t())
            if globals_latent is not None:
                pre = pre.addmm(globals_latent, weight[:, :latent_g].t())
            new_globals = mlp.tail(pre)
        return nodes_out, edges_out, new_globals


class GraphNetwork(nn.Module):
    """Section 3.1 / Figure 2c: GNB1, G' = concat(GNB1(G), G), GNB2, linear heads.

    ``forward(features [B, S], action [B, A]) -> delta [B, S]`` in the model's (normalised or
    raw) units. Input graph G: nodes = the state's node blocks ``[B, N, 13]`` (+ one-hot node id
    ``[N]`` if configured), edges = (action, joint angle, joint velocity, direction) ``[B, E,
    4]`` (+ one-hot joint id ``[J]``), globals = zeros ``[B, global_size]``. Heads: node head
    ``[node_latent] -> [13]`` per node; the delta ``[2]`` of joint j (angle, velocity) is one
    linear layer ``[edge_latent] -> [2]`` applied to the sum of the output features of its two
    directed edges (j and J + j), so both directions contribute symmetrically. Internally the
    graphs are laid out graph-major (``[N, B, F]``), see :meth:`GNBlock.forward_node_major`.

    Options beyond the paper (:class:`gn_model.config.GNConfig`): ``core_steps`` > 1 applies GNB2
    again, with the same weights, on concat(its output, G); ``node_decoders="per_node"`` gives every
    node its own linear head (:class:`PerNodeLinear`).
    """

    def __init__(
        self, structure: RobotTopology, features: FeatureConfig, config: GNConfig, device: torch.device | str
    ) -> None:
        super().__init__()
        self.structure = structure
        self.global_size = features.global_size
        index = GraphIndex(structure, device)
        num_nodes, num_joints = structure.num_nodes, structure.num_joints
        self.register_buffer("senders", index.senders)
        self.register_buffer("receivers", index.receivers)
        self.register_buffer("edge_joints", index.edge_joints)
        gather, scatter = incidence(index.senders, index.receivers, num_nodes)
        self.register_buffer("gather", gather)
        self.register_buffer("scatter", scatter)
        # [E, 2N + J + 1]: one-hot sender | one-hot receiver | one-hot joint | 1 (not saved: derived).
        gather_joint = torch.cat(
            (
                gather[:, : 2 * num_nodes],
                torch.eye(num_joints).index_select(0, index.edge_joints.cpu()).to(gather),
                gather[:, 2 * num_nodes :],
            ),
            dim=1,
        )
        self.register_buffer("gather_joint", gather_joint, persistent=False)
        # Static features, the same for every graph: [N, Fs] and [E, Fs].
        node_static = torch.eye(num_nodes) if features.node_ids else torch.zeros(num_nodes, 0)
        edge_static = index.edge_directions.cpu().view(-1, 1)
        if features.joint_ids:
            edge_static = torch.cat(
                (edge_static, torch.eye(num_joints).index_select(0, index.edge_joints.cpu())), dim=1
            )
        self.register_buffer("node_static", node_static.to(index.device))
        self.register_buffer("edge_static", edge_static.to(index.device))
        node_size = NODE_FEATURES + node_static.shape[1]
        edge_size = EDGE_FEATURES - 1 + edge_static.shape[1]
        self.block1 = GNBlock(node_size, edge_size, features.global_size, config)
        self.core_steps = config.core_steps
        self.block2 = GNBlock(
            config.node_latent + node_size,
            config.edge_latent + edge_size,
            config.global_latent + features.global_size,
            config,
            with_global=config.final_global or config.core_steps > 1,
        )
        self.node_head: nn.Module = (
            PerNodeLinear(num_nodes, config.node_latent, NODE_FEATURES)
            if config.node_decoders == "per_node"
            else nn.Linear(config.node_latent, NODE_FEATURES)
        )
        self.joint_head = nn.Linear(config.edge_latent, JOINT_FEATURES)
        self.to(device)

    def _inputs(self, features: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Input graph G graph-major: nodes ``[N, B, Fn]``, edges ``[E, B, Fe]``, globals ``[B, Fg]``."""
        batch = features.shape[0]
        nodes, joints = split_state(features, self.structure.num_nodes)
        nodes = nodes.transpose(0, 1)
        if self.node_static.shape[1]:
            nodes = torch.cat((nodes, self.node_static.unsqueeze(1).expand(-1, batch, -1)), dim=-1)
        per_joint = torch.cat((action.unsqueeze(-1), joints), dim=-1).transpose(0, 1)  # [J, B, 3]
        per_edge = per_joint.index_select(0, self.edge_joints)  # [E, B, 3]
        edges = torch.cat((per_edge, self.edge_static.unsqueeze(1).expand(-1, batch, -1)), dim=-1)
        return nodes.contiguous(), edges, features.new_zeros(batch, self.global_size)

    def input_graph(self, features: torch.Tensor, action: torch.Tensor) -> Graphs:
        """The input graph G of ``features [B, S]`` and ``action [B, A]`` (model units), batch-major."""
        nodes, edges, globals_ = self._inputs(features, action)
        return Graphs(nodes.transpose(0, 1), edges.transpose(0, 1), globals_, self.senders, self.receivers)

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The two blocks on the inputs' pieces, never on concatenations (same sums as Algorithm 1).

        Every first layer is split by input columns: the one-hot ids and the edge direction are
        the same for every graph, so their terms (with the bias) are one constant row per node or
        edge, computed from the weights once per call (tiny); the skip connection G' = concat(GNB1(G),
        G) is never built: GNB2's first layers take GNB1's outputs and G's dynamic features as
        separate GEMMs; f_e's action / joint terms are computed once per joint (J rows, not E) and
        gathered with the sender and receiver terms by one GEMM with :attr:`gather_joint`.

        Without gradient, on float32 CPU inputs, the batch goes to the fused kernel instead
        (:mod:`gn_model.fused`) when it covers this network and could be built here.
        """
        program = None if torch.is_grad_enabled() else self._fused_program(features, action)
        if program is not None:
            return program(features, action)
        num_nodes = self.structure.num_nodes
        nodes, joints = split_state(features, num_nodes)
        nodes = nodes.transpose(0, 1).contiguous()  # [N, B, 13]
        per_joint = torch.cat((action.unsqueeze(-1), joints), dim=-1).transpose(0, 1).contiguous()  # [J, B, 3]
        nodes2, edges2, globals2 = self.block1.forward_pieces(self, None, nodes, None, per_joint, None)
        for step in range(self.core_steps):  # GNB2 with shared weights; its f_g only feeds a next step
            assert globals2 is not None
            last = step == self.core_steps - 1
            nodes2, edges2, globals2 = self.block2.forward_pieces(
                self, nodes2, nodes, edges2, per_joint, globals2, not last
            )
        num_joints = self.structure.num_joints
        if isinstance(self.node_head, PerNodeLinear):
            head = self.node_head
            if nodes2.weight is None:
                weight, bias = head.weight, head.bias
            else:  # [N, 13, Ln] @ [Ln, K] and the last layer's bias through each node's head
                weight = head.weight @ nodes2.weight
                bias = head.bias if nodes2.bias is None else head.bias + head.weight @ nodes2.bias
            node_deltas = torch.baddbmm(bias.unsqueeze(1), nodes2.hidden, weight.transpose(1, 2)).transpose(0, 1)
        else:
            weight, constant = nodes2.through(self.node_head.weight)
            bias = self.node_head.bias if constant is None else self.node_head.bias + constant
            node_deltas = functional.linear(nodes2.hidden, weight, bias).transpose(0, 1)  # [B, N, 13]
        weight, constant = edges2.through(self.joint_head.weight)
        bias = self.joint_head.bias if constant is None else self.joint_head.bias + 2 * constant
        pairs = edges2.hidden[:num_joints] + edges2.hidden[num_joints:]
        joint_deltas = functional.linear(pairs, weight, bias).transpose(0, 1)  # [B, J, 2]
        return deltas_to_state_delta(node_deltas, joint_deltas)

    def _fused_program(self, features: torch.Tensor, action: torch.Tensor) -> fused.FusedProgram | None:
        """The fused kernel's program for the current weights, or None where it does not apply. Rebuilt when
        any parameter changed (keyed on each parameter's storage and in-place version); the list of parameters
        is read again whenever :func:`gn_model.fused.structure_generation` moved (a parameter or submodule
        assigned anywhere)."""
        if (
            features.dtype != torch.float32
            or action.dtype != torch.float32
            or features.device.type != "cpu"
            or action.device.type != "cpu"
            or not fused.enabled(self)
        ):
            return None
        cached = fused.PROGRAMS.get(self)
        generation = fused.structure_generation()
        # the walk over the module tree only when something somewhere was assigned since the last call
        parameters = cached[2] if cached is not None and cached[3] == generation else tuple(self.parameters())
        key = tuple((p.data_ptr(), p._version, p.dtype) for p in parameters)
        if cached is not None and cached[0] == key:
            if cached[3] != generation:
                fused.PROGRAMS[self] = (key, cached[1], parameters, generation)
            return cached[1]
        program = None
        if fused.supported(self) is None and parameters[0].dtype == torch.float32 and fused.library():
            program = fused.build_program(self)
        fused.PROGRAMS[self] = (key, program, parameters, generation)
        return program

    def heads(self, nodes: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
        """GNB2's ``nodes [N, B, Ln]``, ``edges [E, B, Le]`` (graph-major) -> delta ``[B, S]``."""
        num_joints = self.structure.num_joints
        node_deltas = self.node_head(nodes).transpose(0, 1)  # [B, N, 13]
        joint_deltas = self.joint_head(edges[:num_joints] + edges[num_joints:]).transpose(0, 1)  # [B, J, 2]
        return deltas_to_state_delta(node_deltas, joint_deltas)


class PerNodeLinear(nn.Module):
    """A linear map per node: ``x [N, B, in] -> [N, B, out]``, node i by ``weight[i] [out, in]``."""

    def __init__(self, num_nodes: int, in_size: int, out_size: int) -> None:
        super().__init__()
        # nn.Linear's initialisation, per node
        bound = 1.0 / in_size**0.5
        self.weight = nn.Parameter(torch.empty(num_nodes, out_size, in_size).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num_nodes, out_size).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))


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

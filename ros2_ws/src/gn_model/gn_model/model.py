"""The forward model the planner and the trainer use: features, normaliser, core, physical units.

``ForwardModel.predict_next(state [B, S], action [B, A]) -> next_state [B, S]`` works in SI
units (the :mod:`gn_robot.layout` state vector). Inside::

    features  = state, with node x/y made relative to the root's x/y (if configured)   [B, S]
                and node velocities in the link's own frame (if configured)
    delta_hat = denormalise(core(normalise(features), normalise(action)))                  [B, S]
                (rotated from the links' frames back to the world frame, if configured)
    next      = state + delta_hat, node quaternions rescaled to unit norm (if configured)

The core is a :class:`gn_model.networks.GraphNetwork` (``gn``) or
:class:`gn_model.networks.MLPDynamics` (``mlp``). Call it under ``torch.no_grad()`` (or
``torch.inference_mode()``) for planning: then it works in place where it can.
"""

from __future__ import annotations

import copy
import ctypes
import os
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from torch import nn

from gn_model import fused
from gn_model.config import ModelConfig
from gn_model.networks import GraphNetwork, MLPDynamics
from gn_model.normaliser import Normaliser
from gn_robot.layout import ANGULAR_VELOCITY, LINEAR_VELOCITY, NODE_FEATURES, POSITION, QUATERNION
from gn_robot.topology import RobotTopology


class TransitionBatch(NamedTuple):
    """K consecutive transitions of one episode per row (K = 1: plain transitions)."""

    states: torch.Tensor
    """[B, K, S] s_t ... s_{t+K-1}"""
    actions: torch.Tensor
    """[B, K, A] a_t ... a_{t+K-1}"""
    deltas: torch.Tensor
    """[B, K, S] s_{t+k+1} - s_{t+k} (computed in float64 before the cast)"""


class ForwardModel(nn.Module):
    """A learned ``s_{t+1} = s_t + f(s_t, a_t)`` with its normaliser and configuration."""

    def __init__(self, config: ModelConfig, structure: RobotTopology, device: torch.device | str = "cpu") -> None:
        super().__init__()
        self.config = config
        self.structure = structure
        self.info: dict[str, Any] = {}
        """Free-form metadata saved with the model (dataset size, losses, version ...)."""
        device = torch.device(device)
        state_dim, action_dim = structure.state_dim, structure.action_dim
        self.normaliser = Normaliser(
            state_dim, action_dim, enabled=config.features.normalise, device=device, clip=config.features.clip
        )
        if config.architecture == "gn":
            self.core: nn.Module = GraphNetwork(structure, config.features, config.gn, device)
        else:
            self.core = MLPDynamics(state_dim, action_dim, config.mlp, device)
        # [13] mask of the node features that become root-relative (x, y).
        relative = torch.zeros(NODE_FEATURES, device=device)
        if config.features.relative_positions:
            relative[0:2] = 1.0
        self.register_buffer("relative_mask", relative)
        self.to(device)

    # --- properties ---------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.relative_mask.device

    @property
    def architecture(self) -> str:
        return self.config.architecture

    @property
    def state_dim(self) -> int:
        return self.structure.state_dim

    @property
    def action_dim(self) -> int:
        return self.structure.action_dim

    def num_parameters(self) -> int:
        """Trainable parameters (the normaliser's statistics are buffers, not counted)."""
        return sum(p.numel() for p in self.parameters())

    # --- prediction ---------------------------------------------------------------------
    def link_rotations(self, state: torch.Tensor) -> torch.Tensor | None:
        """``[B, N, 3, 3]`` link-to-world rotation of every node of ``state [B, S]`` (None without
        ``features.link_frame``)."""
        if not self.config.features.link_frame:
            return None
        num_nodes = self.structure.num_nodes
        nodes = state[:, : NODE_FEATURES * num_nodes].reshape(-1, num_nodes, NODE_FEATURES)
        return quaternion_matrices(nodes[..., QUATERNION])

    def features(self, state: torch.Tensor, rotations: torch.Tensor | None = None) -> torch.Tensor:
        """Input features ``[B, S]`` of ``state [B, S]`` (SI units, before normalisation).

        ``rotations``: :meth:`link_rotations` of ``state`` if the caller has them already."""
        link_frame = self.config.features.link_frame
        if not self.config.features.relative_positions and not link_frame:
            return state
        num_nodes = self.structure.num_nodes
        split = NODE_FEATURES * num_nodes
        nodes = state[:, :split].reshape(-1, num_nodes, NODE_FEATURES)
        if self.config.features.relative_positions:
            nodes = nodes - nodes[:, :1] * self.relative_mask  # root x, y subtracted from every node's x, y
        if link_frame:
            if rotations is None:
                rotations = self.link_rotations(state)
            nodes = rotate_node_vectors(nodes, rotations, (LINEAR_VELOCITY, ANGULAR_VELOCITY), to_link=True)
        return torch.cat((nodes.reshape(state.shape[0], split), state[:, split:]), dim=-1)

    def delta_to_model_frame(self, delta: torch.Tensor, rotations: torch.Tensor | None) -> torch.Tensor:
        """World-frame ``delta [B, S]`` -> the frame the network predicts in (node position and
        velocity changes in the link frames of ``rotations [B, N, 3, 3]``; identity if None)."""
        return self._rotate_delta(delta, rotations, to_link=True)

    def delta_to_world(self, delta: torch.Tensor, rotations: torch.Tensor | None) -> torch.Tensor:
        """Inverse of :meth:`delta_to_model_frame`."""
        return self._rotate_delta(delta, rotations, to_link=False)

    def _rotate_delta(self, delta: torch.Tensor, rotations: torch.Tensor | None, to_link: bool) -> torch.Tensor:
        if rotations is None:
            return delta
        num_nodes = self.structure.num_nodes
        split = NODE_FEATURES * num_nodes
        nodes = delta[:, :split].reshape(-1, num_nodes, NODE_FEATURES)
        nodes = rotate_node_vectors(nodes, rotations, (POSITION, LINEAR_VELOCITY, ANGULAR_VELOCITY), to_link)
        return torch.cat((nodes.reshape(delta.shape[0], split), delta[:, split:]), dim=-1)

    def set_planning_dtype(self, dtype: torch.dtype | None) -> None:
        """Evaluate the core in ``dtype`` (e.g. ``torch.bfloat16``) whenever no gradient is tracked.

        Takes a copy of the current weights (call again after changing them); None goes back to
        float32. Normalisation and the state update stay float32. Pays off where the hardware
        has fast bfloat16 matrix units (CPUs with AMX, recent GPUs); check the accuracy with
        ``scripts/bench_model`` first.
        """
        planning = None if dtype is None or dtype == torch.float32 else copy.deepcopy(self.core).to(dtype)
        object.__setattr__(self, "_planning_core", planning)  # not a submodule: not saved, not trained

    def set_fused_inference(self, enabled: bool) -> None:
        """Let the GN core run inference in the fused CPU kernel (:mod:`gn_model.fused`; the default) or
        always on the torch path (``False``: for A/B timing; the numbers agree to 1e-5)."""
        if enabled:
            fused.DISABLED.discard(self.core)
        else:
            fused.DISABLED.add(self.core)

    def _core_delta(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        normaliser = self.normaliser
        features, action = normaliser.normalise_features(features), normaliser.normalise_action(action)
        planning = self.__dict__.get("_planning_core")
        if planning is not None and not torch.is_grad_enabled():
            dtype = next(planning.parameters()).dtype
            out = planning(features.to(dtype), action.to(dtype)).float()
        else:
            out = self.core(features, action)
        return normaliser.denormalise_delta(out)

    def predict_delta(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``s_{t+1} - s_t`` ``[B, S]`` (SI, world frame) for ``state [B, S]`` and ``action [B, A]``."""
        state, action = self._as_input(state), self._as_input(action)
        rotations = self.link_rotations(state)
        return self.delta_to_world(self._core_delta(self.features(state, rotations), action), rotations)

    def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``s_{t+1}`` ``[B, S]`` (SI) for ``state [B, S]`` and ``action [B, A]``."""
        state = self._as_input(state)
        if not torch.is_grad_enabled():
            fused_next = self._fused_next(state, action)
            if fused_next is not None:
                return fused_next
        delta = self.predict_delta(state, action)
        next_state = delta.add_(state) if not torch.is_grad_enabled() else state + delta
        if self.config.renormalise_quaternions:
            next_state = renormalise_quaternions(next_state, self.structure.num_nodes)
        return next_state

    def _fused_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor | None:
        """The whole step in the fused kernel (features, normalisation, network, state update, quaternions:
        :func:`gn_model.fused.FusedProgram.step`), or None where it does not apply (an MLP, link-frame
        features, a reduced-precision planning core, the kernel off or unavailable)."""
        if (
            not isinstance(self.core, GraphNetwork)
            or self.config.features.link_frame
            or self.__dict__.get("_planning_core") is not None
        ):
            return None
        action = self._as_input(action)
        program = self.core._fused_program(state, action)
        return None if program is None else program.step(state, action, fused.model_io(self))

    def rollout(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop states ``[B, H, S]`` (s_{t+1} ... s_{t+H}) from ``state [B, S]``, ``actions [B, H, A]``."""
        return open_loop(self.predict_next, self._as_input(state), actions)

    def _as_input(self, values: torch.Tensor) -> torch.Tensor:
        if isinstance(values, torch.Tensor) and values.device == self.device and values.dtype == torch.float32:
            return values
        return torch.as_tensor(values, dtype=torch.float32, device=self.device)

    # --- training -----------------------------------------------------------------------
    def fit_normaliser(self, states: torch.Tensor, actions: torch.Tensor, deltas: torch.Tensor) -> None:
        """Fit the normaliser on transitions ``states [T, S]``, ``actions [T, A]``, ``deltas [T, S]``."""
        states = self._as_input(states)
        with torch.no_grad():
            rotations = self.link_rotations(states)
            features = self.features(states, rotations)
            if rotations is not None:  # otherwise the deltas go in as given (float64 statistics)
                deltas = self.delta_to_model_frame(self._as_input(deltas), rotations)
        self.normaliser.fit(features, actions, deltas)

    def loss(
        self,
        batch: TransitionBatch,
        kind: str = "normalised_mse",
        input_noise: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Mean over the K steps of the open-loop loss of ``batch`` (K = 1: one-step loss).

        Step k feeds the model its own prediction of s_{t+k} (the data's s_t at k = 0, plus
        Gaussian noise of ``input_noise`` data stds on the features when > 0) and scores the
        error of its prediction of s_{t+k+1}. ``kind``: ``paper_l2`` = 1/2 sum of squares in SI
        units (section 3.2), ``normalised_mse`` = mean over the varying dimensions of the squared
        error in target stds. Quaternions are not renormalised inside this loss. With
        ``features.link_frame`` the error is scored in the link frames of the data's state s_{t+k}
        (at k = 0: the network's own output frame).
        """
        steps = batch.states.shape[1]
        error: torch.Tensor | None = None  # s_hat_{t+k} - s_{t+k}
        total = batch.states.new_zeros(())
        weight = self.normaliser.delta_error_scale()
        informative = weight.count_nonzero().clamp_min(1)
        for step in range(steps):
            true_state = batch.states[:, step]
            state = true_state if error is None else true_state + error
            rotations = self.link_rotations(state)
            features = self.features(state, rotations)
            if input_noise > 0 and step == 0:
                noise = torch.randn(features.shape, generator=generator, device=features.device)
                features = features + noise * (input_noise * self.normaliser.feature_noise_scale())
            predicted = self.delta_to_world(self._core_delta(features, batch.actions[:, step]), rotations)
            step_error = predicted - batch.deltas[:, step]
            error = step_error if error is None else error + step_error
            scored = error if rotations is None else self.delta_to_model_frame(error, self.link_rotations(true_state))
            if kind == "paper_l2":
                total = total + 0.5 * scored.square().sum(dim=-1).mean()
            elif kind == "normalised_mse":
                total = total + (scored * weight).square().sum(dim=-1).mean() / informative
            else:
                raise ValueError(f"unknown loss {kind!r}")
        return total / steps

    def normalised_error(
        self, predicted_delta: torch.Tensor, true_delta: torch.Tensor, state: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Mean squared error ``[B]`` in units of the normaliser's delta std (varying dims only).

        ``state [B, S]``: the states the deltas start from; with ``features.link_frame`` the error is
        scored in their link frames, where the normaliser's statistics were taken."""
        weight = self.normaliser.delta_error_scale()
        error = predicted_delta - true_delta
        if state is not None:
            error = self.delta_to_model_frame(error, self.link_rotations(self._as_input(state)))
        return (error * weight).square().sum(dim=-1) / weight.count_nonzero().clamp_min(1)


def open_loop(
    predict_next: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], state: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """States ``[B, H, S]`` of feeding ``predict_next`` its own predictions from ``state [B, S]`` under
    ``actions [B, H, A]``."""
    states = []
    current = state
    for step in range(actions.shape[1]):
        current = predict_next(current, actions[:, step])
        states.append(current)
    return torch.stack(states, dim=1)


def quaternion_matrices(quaternions: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` quaternions (w, x, y, z; any norm > 0) -> ``[..., 3, 3]`` rotation matrices."""
    unit = quaternions / quaternions.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    w, x, y, z = unit.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def rotate_node_vectors(
    nodes: torch.Tensor, rotations: torch.Tensor, columns: tuple[slice, ...], to_link: bool
) -> torch.Tensor:
    """``nodes [B, N, 13]`` with the 3-vectors at ``columns`` rotated by ``rotations [B, N, 3, 3]``
    (link -> world), or by their transposes (world -> link) if ``to_link``; a new tensor."""
    pieces = []
    previous = 0
    for column in columns:
        pieces.append(nodes[..., previous : column.start])
        vector = nodes[..., column].unsqueeze(-1)  # [B, N, 3, 1]
        matrix = rotations.transpose(-1, -2) if to_link else rotations
        pieces.append((matrix @ vector).squeeze(-1))
        previous = column.stop
    pieces.append(nodes[..., previous:])
    return torch.cat(pieces, dim=-1)


def renormalise_quaternions(state: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Scale every node quaternion of ``state [B, S]`` to unit norm (in place without grad)."""
    split = NODE_FEATURES * num_nodes
    state = state.contiguous()
    nodes = state[:, :split].view(state.shape[0], num_nodes, NODE_FEATURES)
    quaternions = nodes[..., QUATERNION]
    norm = quaternions.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    if not torch.is_grad_enabled():
        quaternions.div_(norm)
        return state
    nodes = torch.cat((nodes[..., : QUATERNION.start], quaternions / norm, nodes[..., QUATERNION.stop :]), dim=-1)
    return torch.cat((nodes.reshape(state.shape[0], split), state[:, split:]), dim=-1)


_MALLOC_TUNED: bool | None = None


def keep_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse instead of handing it back to the OS (once per process).

    A planning step allocates and frees the same few MB of activations H times per plan; with
    glibc's defaults the big blocks are mmap'ed and unmapped (or the heap top trimmed) every time,
    so every step pays page faults on fresh memory: on the 2-core benchmark machine that was about
    half of a GN plan's time (K=1000, H=15: gn_best 550 -> 240 ms on one thread; the MLP 167 ->
    105 ms). A process-wide setting, so the processes that plan call it (``mpc_node``, the planning
    benchmark), not the library; ``GN_KEEP_FREED_MEMORY=0`` turns it off. Costs up to the process's
    peak heap staying resident. Returns whether it is on.
    """
    global _MALLOC_TUNED
    if _MALLOC_TUNED is None:
        _MALLOC_TUNED = False
        if sys.platform.startswith("linux") and os.environ.get("GN_KEEP_FREED_MEMORY", "1") != "0":
            try:
                libc = ctypes.CDLL("libc.so.6")
                m_trim_threshold, m_mmap_threshold = -1, -3
                limit = 1 << 30
                _MALLOC_TUNED = bool(libc.mallopt(m_mmap_threshold, limit)) and bool(
                    libc.mallopt(m_trim_threshold, limit)
                )
            except (OSError, AttributeError):  # not glibc
                _MALLOC_TUNED = False
    return _MALLOC_TUNED

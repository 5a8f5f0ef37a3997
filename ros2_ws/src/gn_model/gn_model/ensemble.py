"""Ensembles of forward models (PETS-style bootstrap of independently seeded members, mean prediction).

``EnsembleModel(members).predict_next(state [B, S], action [B, A]) -> next_state [B, S]`` is the mean
of the members' next states (SI, world frame), so it plugs into everything that takes one model: the
planner's objective (``gn_mpc.objective.DynamicsModel``), ``scripts/bench_model``. Every member is a
:class:`gn_model.model.ForwardModel` of the same configuration, trained on its own (other initial
weights, other batch order: :func:`member_seed`), so the ensemble treatment is the same for a GN and an MLP.

Propagation is by the mean (PETS's "expectation" variant, Chua et al. 2018): each step feeds the
mean next state back to every member. The members' spread is available (:meth:`predict_members`) for
planners that want it; the mean costs E forward passes per step, E times one model's planning time.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from gn_model.model import ForwardModel, open_loop, renormalise_quaternions


class EnsembleModel(nn.Module):
    """E forward models of one configuration; predictions are the members' mean."""

    def __init__(self, members: Sequence[ForwardModel]) -> None:
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one member")
        first = members[0]
        for member in members[1:]:
            if member.config != first.config or member.structure != first.structure:
                raise ValueError("ensemble members must share the configuration and the robot")
        self.members = nn.ModuleList(members)
        self.config = first.config
        self.structure = first.structure

    @property
    def device(self) -> torch.device:
        return self.members[0].device

    @property
    def state_dim(self) -> int:
        return self.structure.state_dim

    @property
    def action_dim(self) -> int:
        return self.structure.action_dim

    def num_parameters(self) -> int:
        return sum(member.num_parameters() for member in self.members)

    def predict_members(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[E, B, S]`` every member's next state for ``state [B, S]``, ``action [B, A]``."""
        return torch.stack([member.predict_next(state, action) for member in self.members])

    def predict_next(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[B, S]`` the members' mean next state (quaternions back to unit norm if configured)."""
        mean = self.predict_members(state, action).mean(dim=0)
        if self.config.renormalise_quaternions:
            mean = renormalise_quaternions(mean, self.structure.num_nodes)
        return mean

    def rollout(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop mean states ``[B, H, S]`` from ``state [B, S]`` and ``actions [B, H, A]``."""
        return open_loop(self.predict_next, state, actions)


def member_seed(seed: int, member: int) -> int:
    """The weight / training seed of ensemble member ``member`` (0 keeps ``seed``: a 1-member ensemble is
    the single model)."""
    return seed + 104_729 * member

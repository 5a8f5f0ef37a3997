"""Per-dimension standardisation of model inputs and targets, fitted on data, saved with the model.

Statistics are always fitted (they also scale the input noise and the normalised metrics); the
model applies them only when ``enabled`` (the ``paper`` preset feeds raw SI values). A dimension
whose std is below :data:`MIN_STD` (e.g. the half-cheetah's y, qx, qz: it is planar) is
constant: it gets std 1 so that it maps to a constant and is left out of the loss.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

MIN_STD = 1e-6
"""Below this std (SI units) a dimension counts as constant."""


class Normaliser(nn.Module):
    """Mean/std of input features ``[S]``, actions ``[A]`` and state deltas ``[S]`` (buffers)."""

    def __init__(
        self, state_dim: int, action_dim: int, enabled: bool, device: torch.device | str = "cpu", clip: float = 0.0
    ) -> None:
        super().__init__()
        self.enabled = enabled
        self.clip = clip
        for name, size in (("feature", state_dim), ("action", action_dim), ("delta", state_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(size, device=device))
            # std used for scaling (1 for constant dimensions); informative: 1 where it varies.
            self.register_buffer(f"{name}_std", torch.ones(size, device=device))
            self.register_buffer(f"{name}_informative", torch.ones(size, device=device))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool, device=device))

    @torch.no_grad()
    def fit(
        self, features: np.ndarray | torch.Tensor, actions: np.ndarray | torch.Tensor, deltas: np.ndarray | torch.Tensor
    ) -> None:
        """Fit on ``features [T, S]`` (the model's input features), ``actions [T, A]``, ``deltas [T, S]``."""
        for name, values in (("feature", features), ("action", actions), ("delta", deltas)):
            data = torch.as_tensor(np.asarray(values) if not isinstance(values, torch.Tensor) else values)
            data = data.to(torch.float64)
            if data.shape[0] < 2:
                raise ValueError("need at least 2 samples to fit a normaliser")
            mean, std = data.mean(dim=0), data.std(dim=0)
            informative = std > MIN_STD
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(torch.where(informative, std, torch.ones_like(std)))
            getattr(self, f"{name}_informative").copy_(informative)
        self.fitted.fill_(True)

    @property
    def delta_output_scale(self) -> torch.Tensor:
        """``[S]`` delta std for varying dimensions, 0 for constant ones."""
        return self.delta_std * self.delta_informative

    def normalise_features(self, features: torch.Tensor) -> torch.Tensor:
        """``[B, S]`` SI -> model units (identity when disabled), clamped to +-clip if clip > 0."""
        if not self.enabled:
            return features
        return self._clamp((features - self.feature_mean) / self.feature_std)

    def normalise_action(self, action: torch.Tensor) -> torch.Tensor:
        """``[B, A]`` -> model units (identity when disabled), clamped to +-clip if clip > 0."""
        if not self.enabled:
            return action
        return self._clamp((action - self.action_mean) / self.action_std)

    def _clamp(self, normalised: torch.Tensor) -> torch.Tensor:
        if self.clip <= 0:
            return normalised
        if torch.is_grad_enabled():
            return normalised.clamp(-self.clip, self.clip)
        return normalised.clamp_(-self.clip, self.clip)

    def denormalise_delta(self, delta: torch.Tensor) -> torch.Tensor:
        """Model output ``[B, S]`` -> state delta in SI units (identity when disabled).

        A dimension that never changed in the fitting data (zero weight in the normalised loss,
        so its raw output is untrained) is given its fitted mean change instead of the output.
        """
        return torch.addcmul(self.delta_mean, delta, self.delta_output_scale) if self.enabled else delta

    def delta_error_scale(self) -> torch.Tensor:
        """``[S]`` 1/std of informative delta dimensions, 0 for constant ones (loss weights)."""
        return self.delta_informative / self.delta_std

    def feature_noise_scale(self) -> torch.Tensor:
        """``[S]`` feature std of informative dimensions, 0 for constant ones (input noise)."""
        return self.feature_std * self.feature_informative

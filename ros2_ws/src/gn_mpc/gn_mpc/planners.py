"""Sampling-based MPC planners behind one interface: random shooting, CEM and MPPI.

A planner knows nothing about models: it sees an objective ``objective(actions [B, H, A]) -> returns [B]``
(torch, higher is better, :mod:`gn_mpc.objective`) and the action bounds. ``plan(objective)`` returns a
:class:`PlanResult` whose ``action [A]`` is the first action of the chosen sequence (receding horizon).
Every sequence handed to the objective and every returned action lies within ``[action_low, action_high]``.
Randomness comes only from the planner's own seeded ``torch.Generator``. CEM and MPPI warm-start from their
previous plan shifted by one step; :meth:`Planner.reset` forgets it (call it on a new episode).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
import torch

from gn_mpc.config import PLANNER_NAMES
from gn_mpc.objective import Objective

PLANNERS = PLANNER_NAMES


@dataclass(frozen=True)
class RandomShootingConfig:
    """The paper's planner (Sec. 3.3): K uniform sequences, the best one's first action."""

    horizon: int = 15
    """H, control steps per candidate sequence."""
    candidates: int = 1000
    """K, sequences drawn uniformly in the control range per plan."""


@dataclass(frozen=True)
class CEMConfig:
    """Cross-entropy method as in PETS (Chua et al. 2018), warm-started from the shifted previous mean."""

    horizon: int = 15
    """H, control steps per candidate sequence."""
    candidates: int = 1000
    """Sequences sampled per iteration (the evaluations per plan are ``candidates * iterations``)."""
    iterations: int = 3
    """Refinements of the sampling distribution per plan."""
    elite_fraction: float = 0.1
    """Fraction of each iteration's candidates (the best) that refit the distribution (at least 1)."""
    momentum: float = 0.1
    """PETS' alpha: new mean/std = momentum * old + (1 - momentum) * elite statistics."""
    initial_std: float = 0.5
    """Std of the first iteration of every plan, in half-widths of the action range ((high - low) / 2)."""
    min_std: float = 0.0
    """Floor of the std during the iterations, in half-widths of the action range."""
    include_mean: bool = True
    """Evaluate the current mean itself as one of the candidates (keeps the warm-start plan in the race)."""


@dataclass(frozen=True)
class MPPIConfig:
    """Model-predictive path integral control (return-weighted averaging), warm-started, with smoothed noise."""

    horizon: int = 15
    """H, control steps per candidate sequence."""
    candidates: int = 1000
    """Perturbed sequences per iteration (the evaluations per plan are ``candidates * iterations``)."""
    iterations: int = 1
    """Weighted-average updates of the mean sequence per plan."""
    temperature: float = 0.1
    """Softmax temperature of the weights ``exp((R - max R) / (temperature * spread))``, with ``spread`` the std
    of the upper half of the candidates' returns (robust to diverging or terminated candidates): relative, so
    it needs no retuning across robots and reward scales."""
    noise_std: float = 0.3
    """Marginal std of the action noise, in half-widths of the action range."""
    smoothing: float = 0.5
    """AR(1) coefficient of the noise along the horizon, ``e_t = c e_{t-1} + sqrt(1 - c^2) w_t``, in [0, 1)."""
    include_mean: bool = True
    """Evaluate the current mean itself as one of the candidates."""


PlannerConfig = RandomShootingConfig | CEMConfig | MPPIConfig


@dataclass(frozen=True)
class PlanResult:
    """What one call of :meth:`Planner.plan` found."""

    action: torch.Tensor
    """[A] first action of the chosen sequence: apply this one."""
    actions: torch.Tensor
    """[H, A] the chosen sequence."""
    predicted_return: float
    """Objective value of the chosen sequence (MPPI: the weight-averaged return of its samples)."""
    evaluations: int
    """Sequences evaluated by the objective during this plan."""
    extras: dict[str, float] = field(default_factory=dict)
    """Planner-specific diagnostics (e.g. the mean return of the candidates)."""


class Planner(ABC):
    """Common part: bounds, the seeded generator, sampling helpers and the warm start."""

    name: str = ""

    def __init__(
        self,
        config: PlannerConfig,
        action_low: np.ndarray | torch.Tensor,
        action_high: np.ndarray | torch.Tensor,
        seed: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        if config.horizon < 1 or config.candidates < 1:
            raise ValueError(f"horizon and candidates must be >= 1, got {config.horizon}, {config.candidates}")
        self.config = config
        self.device = torch.device(device)
        self.low = torch.as_tensor(np.asarray(action_low, dtype=np.float32)).to(self.device).reshape(-1)
        self.high = torch.as_tensor(np.asarray(action_high, dtype=np.float32)).to(self.device).reshape(-1)
        if self.low.shape != self.high.shape or not bool(torch.all(self.low < self.high)):
            raise ValueError("action bounds must have equal length and action_low < action_high everywhere")
        if not bool(torch.isfinite(self.low).all() and torch.isfinite(self.high).all()):
            raise ValueError("action bounds must be finite")
        self.mid = 0.5 * (self.low + self.high)
        self.half_width = 0.5 * (self.high - self.low)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self._warm_start: torch.Tensor | None = None

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def action_dim(self) -> int:
        return int(self.low.numel())

    @property
    def warm_start(self) -> torch.Tensor | None:
        """[H, A] the sequence the next plan starts from (the previous plan shifted by one step), or None."""
        return None if self._warm_start is None else self._warm_start.clone()

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._warm_start = None

    @abstractmethod
    def plan(self, objective: Objective) -> PlanResult:
        """Optimise the action sequence for ``objective``; the result's ``action [A]`` is the one to apply."""

    # --- helpers ---------------------------------------------------------------------------
    def _clip(self, actions: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(actions, self.high), self.low)

    def _uniform(self, count: int) -> torch.Tensor:
        """[count, H, A] uniform in the bounds."""
        shape = (count, self.horizon, self.action_dim)
        unit = torch.rand(shape, generator=self.generator, device=self.device)
        return self.low + (self.high - self.low) * unit

    def _normal(self, count: int) -> torch.Tensor:
        return torch.randn((count, self.horizon, self.action_dim), generator=self.generator, device=self.device)

    def _initial_mean(self) -> torch.Tensor:
        if self._warm_start is None:
            return self.mid.expand(self.horizon, -1).clone()
        return self._warm_start.clone()

    def _store_shifted(self, plan: torch.Tensor) -> None:
        """Warm start of the next plan: drop the first step, fill the last with the middle of the range."""
        self._warm_start = torch.cat([plan[1:], self.mid.unsqueeze(0)], dim=0)

    def _evaluate(self, objective: Objective, candidates: torch.Tensor) -> torch.Tensor:
        """returns [B] float32 on the planner's device; NaN and +-inf become -inf (they must never win)."""
        returns = objective(candidates).to(device=self.device, dtype=torch.float32).reshape(-1)
        if returns.shape[0] != candidates.shape[0]:
            raise ValueError(f"objective returned {returns.shape[0]} values for {candidates.shape[0]} candidates")
        return torch.where(torch.isfinite(returns), returns, torch.full_like(returns, -math.inf))


class RandomShooting(Planner):
    """K uniform random sequences; apply the first action of the best (Nagabandi et al. 2018, Rao 2010)."""

    name = "random_shooting"

    def plan(self, objective: Objective) -> PlanResult:
        candidates = self._uniform(self.config.candidates)
        returns = self._evaluate(objective, candidates)
        best = int(torch.argmax(returns))
        plan = candidates[best]
        return PlanResult(
            action=plan[0].clone(),
            actions=plan.clone(),
            predicted_return=float(returns[best]),
            evaluations=candidates.shape[0],
            extras={"mean_return": _finite_mean(returns)},
        )


class CEM(Planner):
    """Cross-entropy method: Gaussian per (step, action dim), refit to the elites, clipped to the bounds.

    Returns the best sequence evaluated over all iterations; warm-starts the mean from the shifted final
    mean of the previous plan, the std restarts at ``initial_std`` every plan (as PETS).
    """

    name = "cem"
    config: CEMConfig

    def plan(self, objective: Objective) -> PlanResult:
        config = self.config
        if config.iterations < 1:
            raise ValueError("iterations must be >= 1")
        elites = max(1, min(config.candidates, int(round(config.elite_fraction * config.candidates))))
        mean = self._initial_mean()
        std = torch.full_like(mean, config.initial_std) * self.half_width
        min_std = config.min_std * self.half_width
        best_return, best_plan = -math.inf, mean.clone()
        evaluations = 0
        for _ in range(config.iterations):
            candidates = self._clip(mean + std * self._normal(config.candidates))
            if config.include_mean:
                candidates[0] = mean
            returns = self._evaluate(objective, candidates)
            evaluations += candidates.shape[0]
            top = torch.topk(returns, elites).indices
            if float(returns[top[0]]) > best_return:
                best_return, best_plan = float(returns[top[0]]), candidates[top[0]].clone()
            elite = candidates[top]
            # clipped: a mean of in-bound elites can round (float32) just outside the bounds
            mean = self._clip(config.momentum * mean + (1.0 - config.momentum) * elite.mean(0))
            std = config.momentum * std + (1.0 - config.momentum) * elite.std(0, unbiased=False)
            std = torch.maximum(std, min_std)
        self._store_shifted(mean)
        return PlanResult(
            action=best_plan[0].clone(),
            actions=best_plan,
            predicted_return=best_return,
            evaluations=evaluations,
            extras={"final_std": float(std.mean())},
        )


class MPPI(Planner):
    """MPPI: perturb the mean sequence with smoothed Gaussian noise, average the (clipped) samples with weights
    ``softmax(R / (temperature * spread))``; warm-starts from the shifted previous mean. Returns the updated mean.
    """

    name = "mppi"
    config: MPPIConfig

    def plan(self, objective: Objective) -> PlanResult:
        config = self.config
        if config.iterations < 1:
            raise ValueError("iterations must be >= 1")
        if not 0.0 <= config.smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), got {config.smoothing}")
        if not config.temperature > 0:
            raise ValueError(f"temperature must be > 0, got {config.temperature}")
        mean = self._initial_mean()
        evaluations = 0
        expected = -math.inf
        best_return = -math.inf
        for _ in range(config.iterations):
            noise = self._smoothed_noise(config.candidates) * (config.noise_std * self.half_width)
            candidates = self._clip(mean + noise)
            if config.include_mean:
                candidates[0] = mean
            returns = self._evaluate(objective, candidates)
            evaluations += candidates.shape[0]
            finite = torch.isfinite(returns)
            if not bool(finite.any()):
                break
            best_return = max(best_return, float(returns.max()))
            spread = _upper_half_std(returns[finite])
            scale = config.temperature * torch.clamp(spread, min=1e-6)
            weights = torch.softmax((returns - returns.max()) / scale, dim=0)  # -inf -> weight 0
            # A convex combination of in-bound samples can round (float32) just outside the bounds: clip.
            mean = self._clip(torch.einsum("b,bha->ha", weights, candidates))
            expected = float((weights[finite] * returns[finite]).sum())
        mean = self._clip(mean)
        self._store_shifted(mean)
        return PlanResult(
            action=mean[0].clone(),
            actions=mean.clone(),
            predicted_return=expected,
            evaluations=evaluations,
            extras={"best_sample_return": best_return},
        )

    def _smoothed_noise(self, count: int) -> torch.Tensor:
        """[count, H, A] unit-variance AR(1) noise along the horizon."""
        white = self._normal(count)
        coefficient = self.config.smoothing
        if coefficient == 0.0:
            return white
        innovation = math.sqrt(1.0 - coefficient**2)
        noise = torch.empty_like(white)
        noise[:, 0] = white[:, 0]
        for t in range(1, white.shape[1]):
            noise[:, t] = coefficient * noise[:, t - 1] + innovation * white[:, t]
        return noise


def _finite_mean(values: torch.Tensor) -> float:
    finite = values[torch.isfinite(values)]
    return float(finite.mean()) if finite.numel() else -math.inf


def _upper_half_std(returns: torch.Tensor) -> torch.Tensor:
    """Std of the returns at or above their median (0 for fewer than two)."""
    if returns.numel() < 2:
        return returns.new_tensor(0.0)
    upper = returns[returns >= returns.median()]
    return upper.std(unbiased=False) if upper.numel() > 1 else returns.new_tensor(0.0)


_PLANNER_CLASSES: dict[str, tuple[type[Planner], type]] = {
    "random_shooting": (RandomShooting, RandomShootingConfig),
    "cem": (CEM, CEMConfig),
    "mppi": (MPPI, MPPIConfig),
}


def planner_config(name: str, horizon: int = 15, candidates: int = 1000, iterations: int | None = None, **overrides):
    """The config dataclass of planner ``name`` with the contract's ``horizon``/``candidates``/``iterations``
    (``iterations`` is ignored by random shooting; None keeps the planner's default) and any other field."""
    if name not in _PLANNER_CLASSES:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    config_class = _PLANNER_CLASSES[name][1]
    fields: dict = {"horizon": horizon, "candidates": candidates, **overrides}
    if iterations is not None and name != "random_shooting":
        fields["iterations"] = iterations
    return config_class(**fields)


def make_planner(
    name: str,
    config: PlannerConfig | None,
    action_low: np.ndarray | torch.Tensor,
    action_high: np.ndarray | torch.Tensor,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> Planner:
    """Planner ``name`` (one of :data:`PLANNERS`) with ``config`` (None: its defaults) for the given bounds."""
    if name not in _PLANNER_CLASSES:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    planner_class, config_class = _PLANNER_CLASSES[name]
    config = config_class() if config is None else config
    if not isinstance(config, config_class):
        raise TypeError(f"planner {name!r} needs a {config_class.__name__}, got {type(config).__name__}")
    return planner_class(config, action_low, action_high, seed=seed, device=device)

"""What every section of the planning benchmark shares: :class:`PlanningBench` (the robot, a realistic state,
the reward, the oracle, the learned models, the planners' factory and the results) and :func:`learned_model`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from gn_mpc.objective import Objective, ObjectiveConfig, build_objective
from gn_mpc.oracle import OracleConfig, OracleModel
from gn_mpc.planners import Planner, make_planner, planner_config
from gn_robot.reward import TaskReward
from gn_robot.topology import RobotTopology
from gn_sim.config import SimConfig
from gn_sim.simulator import Simulator
from gn_tools.bench.planning.config import LEARNED_MODELS, PRESET_PREFIX, TORCH_SUFFIX, BenchConfig


def learned_model(
    name: str, topology: RobotTopology, seed: int = 0, device: torch.device | str = "cpu"
) -> torch.nn.Module:
    """``gn`` (gn_model's best GN preset), ``gn_fast`` (its smaller planning preset), ``gn128`` (the naive baseline
    GN), ``mlp`` or ``preset:NAME`` (any gn_model preset, e.g. a candidate), untrained, eval mode; any of them +
    ``@torch``: the GN's fused kernel off."""
    if name.endswith(TORCH_SUFFIX):
        model = learned_model(name.removesuffix(TORCH_SUFFIX), topology, seed, device)
        model.set_fused_inference(False)
        return model
    from gn_model.config import GNConfig
    from gn_model.model import ForwardModel
    from gn_model.presets import build_model, resolve_preset

    if name.startswith(PRESET_PREFIX):
        from gn_model.presets import preset

        chosen = name.removeprefix(PRESET_PREFIX)
        model = build_model(preset(chosen).model.architecture, chosen, topology, device=device, seed=seed)
    elif name == "gn":
        model = build_model("gn", None, topology, device=device, seed=seed)
    elif name == "gn_fast":
        model = build_model("gn", "gn_fast", topology, device=device, seed=seed)
    elif name == "mlp":
        model = build_model("mlp", None, topology, device=device, seed=seed)
    elif name == "gn128":
        base = resolve_preset("gn").model
        config = dataclasses.replace(
            base, preset="gn128", gn=GNConfig(hidden=(128, 128), edge_latent=128, node_latent=128, global_latent=128)
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = ForwardModel(config, topology, device)
    else:
        raise ValueError(f"unknown learned model {name!r}; valid: {', '.join(LEARNED_MODELS)}")
    return model.eval()


class PlanningBench:
    """Holds the robot, a realistic state, the models and the results of one benchmark run."""

    def __init__(self, config: BenchConfig) -> None:
        self.config = config
        torch.set_num_threads(config.threads)
        self.sim = Simulator(SimConfig(robot=config.robot, seed=config.seed))
        rng = np.random.default_rng(config.seed)
        for _ in range(20):  # a moving robot, not the rest pose
            self.sim.step(rng.uniform(-1, 1, self.sim.topology.action_dim))
        self.state_np = self.sim.last.state
        self.device = torch.device(config.device)
        self.state = torch.tensor(self.state_np, dtype=torch.float32, device=self.device)
        self.reward = TaskReward(config.robot, self.sim.dt)
        self.low, self.high = self.sim.action_low, self.sim.action_high
        self.oracle = OracleModel(self.sim.mjcf, OracleConfig(threads=config.threads))
        self.models: dict[str, torch.nn.Module] = {}
        self.notes: list[str] = []
        try:
            wanted = {*config.models, *config.sweep_models, *(("gn",) if config.profile else ())}
            extra = sorted(n for n in wanted if n not in LEARNED_MODELS and n != "oracle")
            for name in [*LEARNED_MODELS, *extra]:
                if name in wanted:  # only what a section uses
                    self.models[name] = learned_model(name, self.sim.topology, seed=config.seed, device=self.device)
        except ImportError as error:  # gn_model not importable: learned models are skipped
            self.notes.append(f"gn_model unavailable ({error}); learned models skipped")
        self.results: dict[str, Any] = {"config": dataclasses.asdict(config), "notes": self.notes}

    def objective_factory(self, model_name: str) -> Callable[[np.ndarray], Objective]:
        """state [S] -> objective, for the model called ``model_name``."""
        if model_name == "oracle":
            return lambda state: self.oracle.objective(state)
        return self.learned_objective_factory(self.models[model_name])

    def learned_objective_factory(self, model: torch.nn.Module) -> Callable[[np.ndarray], Objective]:
        """state [S] -> objective of ``model`` (any learned model: a preset's, a checkpoint's, a trained one)."""
        objective_config = ObjectiveConfig(chunk_size=self.config.chunk_size)
        return lambda state: build_objective(model, self.reward, state, objective_config, device=self.device)

    def available(self, names: tuple[str, ...]) -> list[str]:
        """Those of ``names`` this run has (learned models are skipped without gn_model)."""
        return [name for name in names if name == "oracle" or name in self.models]

    def planner(self, name: str, candidates: int, horizon: int, iterations: int, seed: int | None = None) -> Planner:
        """Planner ``name`` with K = ``candidates``, H = ``horizon`` (``iterations`` for CEM / MPPI) on the robot's
        bounds; ``seed`` defaults to the benchmark's."""
        config = planner_config(name, horizon, candidates, iterations)
        seed = self.config.seed if seed is None else seed
        return make_planner(name, config, self.low, self.high, seed=seed, device=self.device)

    def repeats_for(self, model_name: str) -> int:
        """Timed plans per cell: fewer for the (slow) oracle."""
        return max(2, self.config.repeats // 2) if model_name == "oracle" else self.config.repeats

    def close(self) -> None:
        self.oracle.close()

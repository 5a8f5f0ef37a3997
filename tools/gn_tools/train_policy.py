"""``scripts/train_policy``: train the paper's model-free baselines (TRPO with an MLP, NerveNet) on the simulator.

sb3-contrib's TRPO on :class:`gn_tools.policy_env.SimulatorEnv` (the gn_sim simulator core: the same
dynamics, reward and termination as ``sim_node``), observations as ``gn_sim/state`` carries them
(relative positions, running normalisation), rewards scaled by a running return std during training.
``--algo trpo`` is the paper's MLP policy and value function (512, 512); ``--algo nervenet`` the graph-network
policy of :mod:`gn_policy.nervenet`. Every ``--eval-every`` samples the current policy is evaluated on
``--eval-episodes`` fresh episodes (deterministic, fixed seeds, the faults in force) through the same
:class:`gn_policy.checkpoint.PolicyController` that ``policy_node`` uses, and ``<out>/checkpoint.pt`` is
written; uniform random actions are evaluated once on the same episodes, for comparison.

``<out>`` holds ``checkpoint.pt`` (load it with ``policy_node`` parameter ``checkpoint``), ``logs/``
(sb3's ``progress.csv`` and TensorBoard event files: ``tensorboard --logdir <out>/logs``),
``evaluations.jsonl`` (one line per evaluation as it happens: a run that dies keeps them) and, when the
run finishes, ``result.json``: the returns of every evaluation, wall time, samples/s, the command, the
seed and the git commit. Training uses one CPU thread unless ``--threads`` says otherwise.

The module imports nothing heavy at the top, so that ``--help`` answers without the workspace.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
ALGORITHMS = ("trpo", "nervenet")
ROBOTS = ("half_cheetah", "ant")
EVAL_SEED = 1_000_000
"""Evaluation episode k starts from the reset noise of seed EVAL_SEED + k (never a training seed)."""

USAGE_EXAMPLES = """\
examples:
  scripts/train_policy --algo trpo --robot half_cheetah --samples 100000 --seed 0 --out runs/policy/trpo_hc
  scripts/train_policy --algo nervenet --robot ant --samples 100000 --seed 1
  scripts/train_policy --init runs/policy/trpo_hc/checkpoint.pt --robot half_cheetah --samples 20000 \\
      --faults config/faults/cripple_bthigh.yaml      # fine-tune on a crippled robot
  tensorboard --logdir runs/policy/trpo_hc/logs
"""


@dataclass(frozen=True)
class TrainingRun:
    """One training run, as the command line gives it."""

    algorithm: str
    """``trpo`` or ``nervenet``."""
    robot: str
    """``half_cheetah`` or ``ant``."""
    samples: int
    """Environment steps to train for (sb3 rounds up to whole rollouts of ``n_steps``)."""
    seed: int
    """Seed of the weights, the action noise and the training episodes' reset noise."""
    out: Path
    """Output directory."""
    faults: Path | None = None
    """Fault schedule (:mod:`gn_tools.schedule`) applied to the training env, ``at_step`` in global steps."""
    init: Path | None = None
    """Checkpoint to start from (fine-tuning); its algorithm and robot must match."""
    eval_every: int = 10_000
    """Samples between evaluations."""
    eval_episodes: int = 3
    """Episodes per evaluation."""
    episode_steps: int = 1000
    """Control steps per episode (training and evaluation)."""
    threads: int = 1
    """torch CPU threads."""
    progress: bool = True
    """Show sb3's progress bar."""
    trpo_overrides: dict[str, Any] = field(default_factory=dict)
    """TRPOConfig fields given on the command line."""
    sim_params: dict[str, Any] = field(default_factory=dict)
    """Further :class:`gn_sim.config.SimConfig` fields of the training and evaluation envs (e.g. ``terrain:
    blocks``, ``terrain_seed``), as a task of ``scripts/experiment`` sets them."""


def git_commit() -> dict[str, Any]:
    """The repository's HEAD and whether tracked files differ from it."""

    def run(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip()

    try:
        return {
            "commit": run("rev-parse", "HEAD") or None,
            "dirty": bool(run("status", "--porcelain", "--untracked-files=no")),
        }
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def evaluate(
    act: Any, robot: str, faults: list, episodes: int, episode_steps: int, sim_params: dict[str, Any] | None = None
) -> list[float]:
    """Returns of ``episodes`` episodes (seeds EVAL_SEED + k) with ``act(state [S]) -> action [A]``."""
    from gn_sim.config import SimConfig
    from gn_tools.policy_env import SimulatorEnv

    returns = []
    for episode in range(episodes):
        config = SimConfig(robot=robot, seed=EVAL_SEED + episode, episode_steps=episode_steps, **(sim_params or {}))
        env = SimulatorEnv(config, faults)
        state, _ = env.reset(seed=EVAL_SEED + episode)
        total, done = 0.0, False
        while not done:
            state, reward, terminated, truncated, _ = env.step(act(state))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return returns


def _mean(values: list[float]) -> float | None:
    return float(sum(values) / len(values)) if values else None


def train(run: TrainingRun, command: str = "") -> dict[str, Any]:
    """Train, evaluate, checkpoint; returns the result (also written to ``<out>/result.json``)."""
    import numpy as np
    import torch
    from sb3_contrib import TRPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from gn_policy.checkpoint import PolicyController, load_checkpoint, save_checkpoint
    from gn_policy.config import PolicyConfig, TRPOConfig
    from gn_policy.observation import ObservationNormaliser
    from gn_policy.policies import policy_class_and_kwargs
    from gn_sim.config import SimConfig
    from gn_tools.policy_env import RelativePositions, SimulatorEnv, schedule_faults
    from gn_tools.schedule import load_schedule

    started = time.perf_counter()
    torch.set_num_threads(run.threads)
    out = run.out
    out.mkdir(parents=True, exist_ok=True)
    trpo_config = TRPOConfig(**run.trpo_overrides)
    faults = schedule_faults(load_schedule(run.faults)) if run.faults else []
    eval_faults = [replace(f, at_step=0) for f in faults]  # the robot as it is once the whole schedule acted
    initial = load_checkpoint(run.init) if run.init else None
    if initial is not None:
        if initial.robot != run.robot:
            raise ValueError(f"{run.init} is a policy for {initial.robot}, not {run.robot}")
        if initial.algorithm != run.algorithm:
            raise ValueError(f"{run.init} is a {initial.algorithm} policy, not {run.algorithm}")
        policy_config = initial.policy_config
    else:
        policy_config = PolicyConfig(algorithm=run.algorithm)
    sim_config = SimConfig(robot=run.robot, seed=run.seed, episode_steps=run.episode_steps, **run.sim_params)

    def make_env() -> Any:
        env = SimulatorEnv(sim_config, faults)
        return Monitor(RelativePositions(env) if policy_config.relative_positions else env)

    venv = VecNormalize(
        DummyVecEnv([make_env]),
        norm_obs=trpo_config.normalize_observations,
        norm_reward=trpo_config.normalize_rewards,
        clip_obs=trpo_config.clip_observations,
        gamma=trpo_config.gamma,
    )
    topology = SimulatorEnv(sim_config).topology
    if initial is not None:
        if initial.topology != topology:
            raise ValueError(f"{run.init} was trained on another graph than the simulated {run.robot}")
        if trpo_config.normalize_observations:
            venv.obs_rms.mean = np.asarray(initial.normaliser.mean, dtype=np.float64)
            venv.obs_rms.var = np.asarray(initial.normaliser.var, dtype=np.float64)
            venv.obs_rms.count = max(float(initial.normaliser.count), 1.0)
    policy_class, policy_kwargs = policy_class_and_kwargs(policy_config, topology)
    model = TRPO(
        policy_class,
        venv,
        learning_rate=trpo_config.learning_rate,
        n_steps=trpo_config.n_steps,
        batch_size=trpo_config.batch_size,
        gamma=trpo_config.gamma,
        gae_lambda=trpo_config.gae_lambda,
        cg_max_steps=trpo_config.cg_max_steps,
        cg_damping=trpo_config.cg_damping,
        n_critic_updates=trpo_config.n_critic_updates,
        target_kl=trpo_config.target_kl,
        policy_kwargs=policy_kwargs,
        seed=run.seed,
        device="cpu",
        verbose=0,
    )
    if initial is not None:
        model.policy.load_state_dict(initial.policy_state)
    formats = ["csv", "tensorboard"]
    tensorboard_note = None
    try:
        import tensorboard  # noqa: F401  (sb3's TensorBoard writer needs it)
    except ImportError:
        formats, tensorboard_note = ["csv"], "the tensorboard package is not installed: CSV log only"
    model.set_logger(configure(str(out / "logs"), formats))

    def normaliser() -> ObservationNormaliser:
        if not trpo_config.normalize_observations:
            return ObservationNormaliser.identity(topology.state_dim)
        return ObservationNormaliser(
            tuple(float(v) for v in venv.obs_rms.mean),
            tuple(float(v) for v in venv.obs_rms.var),
            float(venv.obs_rms.count),
            float(venv.clip_obs),
            float(venv.epsilon),
        )

    info = {
        "samples": 0,
        "seed": run.seed,
        "robot": run.robot,
        "faults": str(run.faults) if run.faults else None,
        "init": str(run.init) if run.init else None,
        "git": git_commit(),
        "command": command,
    }
    checkpoint_path = out / "checkpoint.pt"

    def checkpoint(samples: int) -> None:
        save_checkpoint(
            checkpoint_path, model.policy, policy_config, topology, normaliser(), {**info, "samples": samples}
        )

    evaluations: list[dict[str, Any]] = []
    eval_wall = [0.0]

    def evaluation(samples: int) -> None:
        began = time.perf_counter()
        controller = PolicyController(model.policy, policy_config, topology, normaliser())
        returns = evaluate(
            lambda state: controller.act(state),
            run.robot,
            eval_faults,
            run.eval_episodes,
            run.episode_steps,
            run.sim_params,
        )
        model.policy.set_training_mode(False)
        checkpoint(samples)
        spent = time.perf_counter() - began
        eval_wall[0] += spent
        entry = {
            "samples": samples,
            "returns": [round(r, 3) for r in returns],
            "mean_return": round(_mean(returns) or 0.0, 3),
            "wall_s": round(time.perf_counter() - started, 1),
        }
        evaluations.append(entry)
        with open(out / "evaluations.jsonl", "a", encoding="utf-8") as log:  # kept if the run dies before result.json
            log.write(json.dumps(entry) + "\n")
        model.logger.record("eval/mean_return", entry["mean_return"])
        model.logger.dump(samples)
        train_s = time.perf_counter() - started - eval_wall[0]
        print(
            f"[train_policy] {samples} samples: eval return {entry['mean_return']:.1f} {entry['returns']}, "
            f"{samples / max(train_s, 1e-9):.0f} samples/s, {entry['wall_s']:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    class Evaluations(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_evaluation = run.eval_every

        def _on_rollout_start(self) -> None:  # the policy just changed (after a train step)
            if self.num_timesteps >= self.next_evaluation:
                evaluation(self.num_timesteps)
                while self.next_evaluation <= self.num_timesteps:
                    self.next_evaluation += run.eval_every

        def _on_step(self) -> bool:
            return True

    rng = np.random.default_rng(run.seed)
    low, high = venv.action_space.low.astype(float), venv.action_space.high.astype(float)
    began = time.perf_counter()
    random_returns = evaluate(
        lambda _: rng.uniform(low, high), run.robot, eval_faults, run.eval_episodes, run.episode_steps, run.sim_params
    )
    eval_wall[0] += time.perf_counter() - began
    print(f"[train_policy] random actions: return {_mean(random_returns):.1f}", file=sys.stderr, flush=True)
    evaluation(0)
    learn_started = time.perf_counter()
    model.learn(total_timesteps=run.samples, callback=Evaluations(), progress_bar=run.progress)
    learn_wall = time.perf_counter() - learn_started
    if not evaluations or evaluations[-1]["samples"] != model.num_timesteps:
        evaluation(int(model.num_timesteps))
    final = evaluations[-1]
    wall = time.perf_counter() - started
    train_wall = wall - eval_wall[0]
    import sb3_contrib
    import stable_baselines3

    result = {
        "algorithm": run.algorithm,
        "robot": run.robot,
        "samples_requested": run.samples,
        "samples": int(model.num_timesteps),
        "seed": run.seed,
        "faults": [f.describe() for f in faults],
        "faults_file": str(run.faults) if run.faults else None,
        "sim_params": dict(run.sim_params),
        "init": str(run.init) if run.init else None,
        "command": command,
        "git": info["git"],
        "wall_s": round(wall, 1),
        "train_wall_s": round(train_wall, 1),
        "learn_wall_s": round(learn_wall, 1),
        "eval_wall_s": round(eval_wall[0], 1),
        "samples_per_s": round(model.num_timesteps / max(train_wall, 1e-9), 1),
        "train_s_per_100k_samples": round(train_wall * 100_000 / max(model.num_timesteps, 1), 1),
        "evaluations": evaluations,
        "final_mean_return": final["mean_return"],
        "random_returns": [round(r, 3) for r in random_returns],
        "random_mean_return": round(_mean(random_returns) or 0.0, 3),
        "eval_episodes": run.eval_episodes,
        "episode_steps": run.episode_steps,
        "policy_config": asdict(policy_config),
        "trpo_config": asdict(trpo_config),
        "parameters": sum(p.numel() for p in model.policy.parameters()),
        "checkpoint": str(checkpoint_path),
        "logs": str(out / "logs"),
        "log_formats": formats,
        "log_note": tensorboard_note,
        "threads": run.threads,
        "host": {
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "sb3_contrib": sb3_contrib.__version__,
        },
    }
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def parser() -> argparse.ArgumentParser:
    parse = argparse.ArgumentParser(
        prog="scripts/train_policy",
        description="Train a TRPO (MLP) or NerveNet policy on the simulator core; writes <out>/checkpoint.pt "
        "(for policy_node), TensorBoard/CSV logs and <out>/result.json.",
        epilog=USAGE_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parse.add_argument(
        "--algo", choices=ALGORITHMS, help="trpo: MLP (512, 512); nervenet: graph network (default: --init's)"
    )
    parse.add_argument("--robot", choices=ROBOTS, default="half_cheetah", help="default half_cheetah")
    parse.add_argument("--samples", type=int, default=100_000, help="environment steps to train for (default 100000)")
    parse.add_argument("--seed", type=int, default=0, help="seed of weights, action noise and reset noise (default 0)")
    parse.add_argument("--faults", type=Path, help="fault schedule YAML (config/faults/*.yaml) for the training env")
    parse.add_argument("--init", type=Path, help="checkpoint to fine-tune (same algorithm and robot)")
    parse.add_argument("--out", type=Path, help="output directory (default runs/policy/<algo>_<robot>_s<seed>_<time>)")
    parse.add_argument("--eval-every", type=int, default=10_000, help="samples between evaluations (default 10000)")
    parse.add_argument("--eval-episodes", type=int, default=3, help="episodes per evaluation (default 3)")
    parse.add_argument("--episode-steps", type=int, default=1000, help="control steps per episode (default 1000)")
    parse.add_argument("--n-steps", type=int, help="samples per TRPO update (default 1024)")
    parse.add_argument("--batch-size", type=int, help="value-function minibatch (default 128)")
    parse.add_argument("--critic-updates", type=int, help="value-function epochs per update (default 20)")
    parse.add_argument("--cg-steps", type=int, help="conjugate-gradient iterations (default 25)")
    parse.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: the machine is shared)")
    parse.add_argument("--no-progress", action="store_true", help="no progress bar (logs and the eval lines stay)")
    return parse


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        algorithm = args.algo
        if algorithm is None:
            if args.init is None:
                raise ValueError("give --algo trpo|nervenet (or --init CHECKPOINT to continue one)")
            from gn_policy.checkpoint import load_checkpoint

            algorithm = load_checkpoint(args.init).algorithm
        if args.samples < 1 or args.eval_every < 1 or args.eval_episodes < 1 or args.episode_steps < 1:
            raise ValueError("--samples, --eval-every, --eval-episodes and --episode-steps must be >= 1")
        overrides = {
            key: value
            for key, value in (
                ("n_steps", args.n_steps),
                ("batch_size", args.batch_size),
                ("n_critic_updates", args.critic_updates),
                ("cg_max_steps", args.cg_steps),
            )
            if value is not None
        }
        out = (
            args.out
            or REPO / "runs" / "policy" / f"{algorithm}_{args.robot}_s{args.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        )
        run = TrainingRun(
            algorithm=algorithm,
            robot=args.robot,
            samples=args.samples,
            seed=args.seed,
            out=Path(out),
            faults=args.faults,
            init=args.init,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            episode_steps=args.episode_steps,
            threads=args.threads,
            progress=not args.no_progress,
            trpo_overrides=overrides,
        )
        command = " ".join(["scripts/train_policy", *(argv if argv is not None else sys.argv[1:])])
        result = train(run, command)
    except (ValueError, OSError) as error:
        print(f"[train_policy] ERROR: {error}", file=sys.stderr)
        return 2
    print(
        f"[train_policy] done: {result['samples']} samples in {result['train_wall_s']:.0f} s "
        f"({result['samples_per_s']:.0f} samples/s), final return {result['final_mean_return']:.1f} "
        f"(random {result['random_mean_return']:.1f}); {run.out / 'result.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""scripts/train_policy end to end on a tiny budget: TRPO and NerveNet train, log, checkpoint, and the checkpoint acts.

A few hundred samples with short rollouts: the point is that every part runs and fits together (the
checkpoint acts as the trained sb3 policy does on its normalised observations), not that it learns.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from gn_policy.checkpoint import FORMAT, PolicyController, load_checkpoint
from gn_tools.train_policy import TrainingRun, main, train

REPO = Path(__file__).resolve().parents[1]
TINY = {"n_steps": 128, "batch_size": 64, "n_critic_updates": 2, "cg_max_steps": 3}


def tiny_run(out: Path, algorithm: str = "trpo", **changes: object) -> TrainingRun:
    values: dict = {
        "algorithm": algorithm,
        "robot": "half_cheetah",
        "samples": 256,
        "seed": 0,
        "out": out,
        "eval_every": 128,
        "eval_episodes": 1,
        "episode_steps": 40,
        "progress": False,
        "trpo_overrides": TINY,
    }
    values.update(changes)
    return TrainingRun(**values)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("trpo")
    train(tiny_run(out), "test")
    return out


def test_tiny_trpo_training_writes_result_logs_and_a_checkpoint(trained: Path) -> None:
    result = json.loads((trained / "result.json").read_text())
    assert result["algorithm"] == "trpo" and result["samples"] == 256 and result["seed"] == 0
    assert [e["samples"] for e in result["evaluations"]] == [0, 128, 256]
    assert all(len(e["returns"]) == 1 for e in result["evaluations"]) and len(result["random_returns"]) == 1
    logged = [json.loads(line) for line in (trained / "evaluations.jsonl").read_text().splitlines()]
    assert logged == result["evaluations"]  # written as they happened: a run that dies keeps them
    assert result["samples_per_s"] > 0 and result["wall_s"] >= result["train_wall_s"] > 0
    assert result["git"]["commit"] and result["command"] == "test"
    assert result["policy_config"]["hidden_sizes"] == [512, 512] and result["trpo_config"]["n_steps"] == 128
    assert result["log_formats"] == ["csv", "tensorboard"]
    assert "eval/mean_return" in (trained / "logs" / "progress.csv").read_text().splitlines()[0]
    assert list((trained / "logs").glob("events.out.tfevents.*"))
    checkpoint = load_checkpoint(trained / "checkpoint.pt")
    assert checkpoint.algorithm == "trpo" and checkpoint.robot == "half_cheetah"
    assert checkpoint.info["samples"] == 256 and len(checkpoint.normaliser.mean) == 103


def test_the_checkpoint_acts_as_the_trained_policy(trained: Path) -> None:
    """PolicyController (what policy_node runs) == sb3's predict on VecNormalize-normalised, relative observations."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    from gn_policy.observation import relative_positions
    from gn_sim.config import SimConfig
    from gn_tools.policy_env import SimulatorEnv

    checkpoint = load_checkpoint(trained / "checkpoint.pt")
    controller = PolicyController.from_checkpoint(checkpoint)
    assert isinstance(controller.policy, ActorCriticPolicy)
    env = SimulatorEnv(SimConfig(seed=4))
    states = [env.reset(seed=4)[0]]
    for _ in range(5):
        states.append(env.step(np.full(6, 0.5))[0])
    states = np.array(states)
    actions = controller.act(states)
    assert actions.shape == (6, 6) and np.all(np.abs(actions) <= 1.0)
    assert np.allclose(controller.act(states[2]), actions[2])
    normaliser = checkpoint.normaliser
    mean, var = np.array(normaliser.mean), np.array(normaliser.var)
    observations = np.clip((relative_positions(states, 7) - mean) / np.sqrt(var + normaliser.epsilon), -10, 10)
    expected, _ = controller.policy.predict(observations.astype(np.float32), deterministic=True)
    assert np.allclose(actions, expected, atol=1e-6)
    with pytest.raises(ValueError, match="133 values"):
        controller.act(np.zeros(133))
    # sampled actions (policy_node deterministic: false) differ from the mean and repeat with the seed
    torch.manual_seed(7)
    sampled = controller.act(states, deterministic=False)
    torch.manual_seed(7)
    assert np.array_equal(controller.act(states, deterministic=False), sampled)
    assert not np.allclose(sampled, actions) and np.all(np.abs(sampled) <= 1.0)


def test_tiny_nervenet_training_and_fine_tuning_on_a_crippled_robot(tmp_path: Path, trained: Path) -> None:
    first = tmp_path / "nervenet"
    train(tiny_run(first, "nervenet", samples=128, eval_every=1000), "test")
    checkpoint = load_checkpoint(first / "checkpoint.pt")
    assert checkpoint.algorithm == "nervenet" and checkpoint.policy_config.nervenet.propagation_steps == 3
    schedule = tmp_path / "cripple.yaml"
    schedule.write_text("- {at_step: 0, service: cripple_joint, request: {joint: bthigh, strength: 0.0}}\n")
    tuned = tmp_path / "tuned"
    code = main(
        ["--init", str(first / "checkpoint.pt"), "--samples", "128", "--faults", str(schedule), "--out", str(tuned)]
        + ["--n-steps", "128", "--batch-size", "64", "--critic-updates", "1", "--cg-steps", "2"]
        + ["--eval-every", "1000", "--eval-episodes", "1", "--episode-steps", "30", "--no-progress"]
    )
    assert code == 0
    result = json.loads((tuned / "result.json").read_text())
    assert result["algorithm"] == "nervenet" and result["init"] == str(first / "checkpoint.pt")
    assert result["faults"] == ["cripple_joint bthigh strength 0, now"]
    tuned_checkpoint = load_checkpoint(tuned / "checkpoint.pt")
    assert tuned_checkpoint.normaliser.count > checkpoint.normaliser.count  # the statistics went on
    changed = [not torch.equal(tuned_checkpoint.policy_state[k], v) for k, v in checkpoint.policy_state.items()]
    assert any(changed)
    # a checkpoint of another algorithm or robot is refused
    assert main(["--init", str(trained / "checkpoint.pt"), "--algo", "nervenet", "--out", str(tmp_path / "x")]) == 2
    assert main(["--init", str(trained / "checkpoint.pt"), "--robot", "ant", "--out", str(tmp_path / "y")]) == 2


def test_bad_checkpoints_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"format": "gn_model/1"}, other)
    with pytest.raises(ValueError, match=f"not a {FORMAT} policy checkpoint"):
        load_checkpoint(other)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot read"):
        load_checkpoint(garbage)


def test_help_answers_at_once_without_the_environment() -> None:
    env = {"PATH": os.environ["PATH"], "HOME": os.environ.get("HOME", "/tmp")}
    result = subprocess.run(
        [str(REPO / "scripts" / "train_policy"), "--help"], capture_output=True, text=True, env=env, timeout=30
    )
    assert result.returncode == 0, result.stderr
    assert "--algo {trpo,nervenet}" in result.stdout and "--faults" in result.stdout and "--init" in result.stdout

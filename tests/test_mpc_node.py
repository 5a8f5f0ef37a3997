"""The three nodes as processes in lockstep: MPC on the online-trained model beats random actions."""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from ros_helpers import Probe, spin_until, start_node, stop_node

RANDOM_STEPS = 800
MPC_STEPS = 200
WINDOW = 50


@pytest.fixture
def ros_context():
    rclpy.init()
    yield
    rclpy.shutdown()


def _rewards(probe, first_step: int, last_step: int) -> np.ndarray:  # noqa: ANN001
    by_step = {m.step: m.reward for m in probe.states if m.episode == 0 and first_step < m.step <= last_step}
    return np.array([by_step[s] for s in sorted(by_step)])


def test_mpc_on_learned_model_runs_forward_faster_than_random(tmp_path, ros_context) -> None:  # noqa: ANN001
    sim = start_node("gn_sim", "sim_node", {"seed": 3}, tmp_path / "sim.log")
    model = start_node(
        "gn_model",
        "model_node",
        {"data_dir": str(tmp_path / "data"), "train_every": RANDOM_STEPS, "epochs_per_update": 15, "torch_threads": 2},
        tmp_path / "model.log",
    )
    mpc = start_node(
        "gn_mpc",
        "mpc_node",
        {"planner": "cem", "candidates": 200, "horizon": 10, "iterations": 2, "random_steps": RANDOM_STEPS},
        tmp_path / "mpc.log",
    )
    probe = Probe("mpc_probe")
    try:
        def reached(step: int) -> bool:
            return bool(probe.states) and probe.latest().episode == 0 and probe.latest().step >= step

        assert spin_until(probe, lambda: reached(RANDOM_STEPS), 180.0), (tmp_path / "mpc.log").read_text()[-2000:]
        assert spin_until(probe, lambda: bool(probe.weights), 180.0), (tmp_path / "model.log").read_text()[-2000:]
        # the MPC switches to planning once the first weights arrive: measure from there
        assert spin_until(probe, lambda: probe.diagnostic_values("gn_mpc").get("mode") == "mpc", 60.0)
        start = probe.latest().step
        assert spin_until(probe, lambda: reached(start + MPC_STEPS), 300.0), (tmp_path / "mpc.log").read_text()[-2000:]
        diagnostics = probe.diagnostic_values("gn_mpc")
    finally:
        probe.destroy_node()
        for process in (mpc, model, sim):
            stop_node(process)
    random_rewards = _rewards(probe, 0, RANDOM_STEPS)
    mpc_rewards = _rewards(probe, start, start + MPC_STEPS)
    assert len(random_rewards) == RANDOM_STEPS and len(mpc_rewards) == MPC_STEPS
    # Threshold from the random baseline of this very run: the spread of its 50-step window means.
    window_means = random_rewards[: len(random_rewards) // WINDOW * WINDOW].reshape(-1, WINDOW).mean(axis=1)
    threshold = window_means.mean() + 3.0 * window_means.std()
    assert mpc_rewards.mean() > threshold, (mpc_rewards.mean(), window_means)
    assert float(diagnostics["plan_ms_p50"]) > 0 and int(diagnostics["weights_version"]) >= 1

"""sim_node and mpc_node as processes in lockstep: the MPC node plans and beats random actions.

The node plans on the oracle model here (true MuJoCo rollouts rebuilt from
``gn_sim/robot_description``), which makes the check deterministic enough for CI. The same check
on a model learned online within a test's budget was measured to be only marginally better than
random and flaky (docs/notes/issue-4.md), so it is not part of the suite yet.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from ros_helpers import Probe, spin_until, start_node, stop_node
from std_srvs.srv import Trigger

RANDOM_STEPS = 400
MPC_STEPS = 100
WINDOW = 50


@pytest.fixture
def ros_context():
    rclpy.init()
    yield
    rclpy.shutdown()


def _control_rewards(probe) -> list[float]:  # noqa: ANN001
    """Reward of every control step in arrival order (global step = index + 1); repeats dropped."""
    seen: set[tuple[int, int]] = set()
    rewards = []
    for message in probe.states:
        key = (message.episode, message.step)
        if message.step >= 1 and key not in seen:
            seen.add(key)
            rewards.append(message.reward)
    return rewards


def test_mpc_node_runs_forward_faster_than_random(tmp_path, ros_context) -> None:  # noqa: ANN001
    sim = start_node("gn_sim", "sim_node", {"seed": 3}, tmp_path / "sim.log")
    mpc = start_node(
        "gn_mpc",
        "mpc_node",
        {
            "planner": "cem",
            "model": "oracle",
            "candidates": 200,
            "horizon": 10,
            "iterations": 2,
            "random_steps": RANDOM_STEPS,
        },
        tmp_path / "mpc.log",
    )
    probe = Probe("mpc_probe")
    try:

        def reached(global_step: int) -> bool:
            return len(_control_rewards(probe)) >= global_step

        assert spin_until(probe, lambda: reached(RANDOM_STEPS), 180.0), (tmp_path / "mpc.log").read_text()[-2000:]
        assert spin_until(probe, lambda: probe.diagnostic_values("gn_mpc").get("mode") == "mpc", 60.0)
        # start the measured stretch from a fresh episode (random actions may have flipped the robot)
        assert probe.call(Trigger, "gn_sim/reset", Trigger.Request()).success
        assert spin_until(probe, lambda: probe.latest().step == 0, 10.0)
        start = len(_control_rewards(probe))
        assert spin_until(probe, lambda: reached(start + MPC_STEPS), 300.0), (tmp_path / "mpc.log").read_text()[-2000:]
        diagnostics = probe.diagnostic_values("gn_mpc")
    finally:
        probe.destroy_node()
        for process in (mpc, sim):
            stop_node(process)
    rewards = np.array(_control_rewards(probe))
    random_rewards = rewards[:RANDOM_STEPS]
    mpc_rewards = rewards[start : start + MPC_STEPS]
    assert len(random_rewards) == RANDOM_STEPS and len(mpc_rewards) == MPC_STEPS
    # Threshold from the random baseline of this very run: its mean plus three standard errors,
    # estimated from 50-step window means because consecutive rewards are correlated.
    window_means = random_rewards.reshape(-1, WINDOW).mean(axis=1)
    threshold = window_means.mean() + 3.0 * window_means.std(ddof=1) / np.sqrt(len(window_means))
    assert mpc_rewards.mean() > threshold, (mpc_rewards.mean(), window_means)
    assert float(diagnostics["plan_ms_p50"]) > 0 and diagnostics["mode"] == "mpc"


def test_mpc_node_waits_for_the_action_subscribers_it_was_told_of(tmp_path, ros_context) -> None:  # noqa: ANN001
    from gn_interfaces.msg import Action, RobotState
    from rclpy.node import Node

    from gn_sim.ros_tools import ACTION_QOS, STATE_QOS

    sim = start_node("gn_sim", "sim_node", {"action_timeout": 0.2}, tmp_path / "sim.log")
    mpc = start_node(
        "gn_mpc",
        "mpc_node",
        {"action_subscribers": 2, "subscriber_timeout": 120.0, "candidates": 10, "horizon": 2},
        tmp_path / "mpc.log",
    )
    watcher = Node("gate_watcher")
    states: list[RobotState] = []
    actions: list[Action] = []
    watcher.create_subscription(RobotState, "gn_sim/state", states.append, STATE_QOS)
    try:
        assert spin_until(watcher, lambda: len(states) >= 5, 60.0)  # the controller has had time to match the sim
        assert spin_until(watcher, lambda: "waiting for 2 subscriber" in (tmp_path / "mpc.log").read_text(), 30.0)
        spin_until(watcher, lambda: False, 2.0)
        assert {s.step for s in states} == {0}, "the controller acted with only the simulator subscribed"
        # the second subscriber of gn_mpc/action (a recorder, say) opens the gate
        watcher.create_subscription(Action, "gn_mpc/action", actions.append, ACTION_QOS)
        assert spin_until(watcher, lambda: max(s.step for s in states) >= 10, 60.0), (tmp_path / "mpc.log").read_text()
        assert actions and actions[0].step == 0  # the first action recorded is the one for step 0
    finally:
        watcher.destroy_node()
        for process in (mpc, sim):
            stop_node(process)

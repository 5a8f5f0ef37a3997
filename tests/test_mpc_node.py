"""The nodes as processes in lockstep: the MPC node plans and beats random actions.

Once on the oracle model (true MuJoCo rollouts rebuilt from ``gn_sim/robot_description``) and once
on the GN that model_node trains online from the random phase.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from nav_msgs.msg import Path as PathMsg
from ros_helpers import Probe, spin_until, start_node, stop_node
from std_srvs.srv import Trigger

RANDOM_STEPS = 400
MPC_STEPS = 100
LEARNED_RANDOM_STEPS = 10000
LEARNED_MPC_STEPS = 150
WINDOW = 50
PATH_RATE = 4.0
"""gn_mpc's ``path_rate`` in the oracle test: far fewer paths than planned actions."""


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


def _mpc_modes(arrays: list) -> list[str]:
    """``mode`` of every gn_mpc diagnostics report in ``arrays`` (DiagnosticArray), in arrival order."""
    return [
        kv.value
        for array in arrays
        for status in array.status
        if status.hardware_id == "gn_mpc"
        for kv in status.values
        if kv.key == "mode"
    ]


def _wait_while_held_back(node, states: list, diagnostics: list, reports: int = 3) -> None:  # noqa: ANN001
    """Instead of a fixed wait while gn_mpc must not act: until it has reported mode ``waiting`` in
    ``reports`` more diagnostics (one a second) and the simulator has re-published its waiting state
    meanwhile, or until a state past step 0 shows that an action got through (the caller then fails)."""
    modes, held = len(_mpc_modes(diagnostics)), len(states)
    assert spin_until(
        node,
        lambda: any(s.step > 0 for s in states)
        or (_mpc_modes(diagnostics)[modes:].count("waiting") >= reports and len(states) >= held + 3),
        60.0,
    ), f"gn_mpc did not report itself waiting: {_mpc_modes(diagnostics)[modes:]}"


def _beats_random(probe, random_steps: int, mpc_steps: int, log: Path, timeout: float) -> tuple[float, float]:  # noqa: ANN001
    """Spin through the random phase and ``mpc_steps`` planned steps from a fresh episode.

    Returns (mean reward of the planned steps, threshold): the threshold is the mean reward of the
    random phase plus three standard errors, estimated from 50-step window means because consecutive
    rewards are correlated. The random phase is what the probe received until the controller switched
    to planning (at most ``random_steps`` rewards; in a fast lockstep phase on a loaded machine the
    probe may miss some, which leaves every one it got a sample of the random policy).
    """
    assert spin_until(probe, lambda: probe.diagnostic_values("gn_mpc").get("mode") == "mpc", timeout), log.read_text()[
        -2000:
    ]
    random_rewards = np.array(_control_rewards(probe)[:random_steps])
    # start the measured stretch from a fresh episode (random actions may have flipped the robot)
    assert probe.call(Trigger, "gn_sim/reset", Trigger.Request()).success
    assert spin_until(probe, lambda: probe.latest().step == 0, 10.0)
    start = len(_control_rewards(probe))
    assert spin_until(probe, lambda: len(_control_rewards(probe)) >= start + mpc_steps, 300.0), log.read_text()[-2000:]
    mpc_rewards = np.array(_control_rewards(probe)[start : start + mpc_steps])
    assert len(random_rewards) >= 2 * WINDOW and len(mpc_rewards) == mpc_steps
    window_means = random_rewards[: len(random_rewards) // WINDOW * WINDOW].reshape(-1, WINDOW).mean(axis=1)
    threshold = window_means.mean() + 3.0 * window_means.std(ddof=1) / np.sqrt(len(window_means))
    return float(mpc_rewards.mean()), float(threshold)


def probe_hearing_the_simulator(name: str) -> object:
    """A probe that already receives the (waiting, lockstep) simulator's states: the controller is started
    after it, so that the probe hears the random phase from its first step. (A subscription's own side of
    a DDS match can come later than the publisher's under load: a probe created together with the
    controller missed a whole fast random phase once.)"""
    probe = Probe(name)
    assert spin_until(probe, lambda: bool(probe.states), 60.0), "the probe never heard the simulator"
    return probe


def test_mpc_node_on_the_oracle_runs_forward_faster_than_random(tmp_path, ros_context) -> None:  # noqa: ANN001
    sim = start_node("gn_sim", "sim_node", {"seed": 3, "action_timeout": 0.2}, tmp_path / "sim.log")
    probe = probe_hearing_the_simulator("mpc_probe")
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
            "action_subscribers": 2,  # the simulator and the probe: no random step happens before the probe hears it
            "path_rate": PATH_RATE,
        },
        tmp_path / "mpc.log",
    )
    path_times: list[float] = []
    probe.create_subscription(PathMsg, "gn_mpc/predicted_path", lambda _: path_times.append(time.monotonic()), 10)
    try:
        started = time.monotonic()
        mpc_mean, threshold = _beats_random(probe, RANDOM_STEPS, MPC_STEPS, tmp_path / "mpc.log", 180.0)
        elapsed = time.monotonic() - started
        diagnostics = probe.diagnostic_values("gn_mpc")
    finally:
        probe.destroy_node()
        for process in (mpc, sim):
            stop_node(process)
    assert mpc_mean > threshold, (mpc_mean, threshold)
    assert float(diagnostics["plan_ms_p50"]) > 0 and diagnostics["mode"] == "mpc"
    # predicted paths come, at most path_rate a second: fewer than the planned actions (>= MPC_STEPS)
    planned = int(diagnostics["states_answered"]) - RANDOM_STEPS
    assert 1 <= len(path_times) <= PATH_RATE * elapsed + 2, (len(path_times), elapsed)
    assert len(path_times) < planned, (len(path_times), planned)
    gaps = np.diff(path_times)
    assert len(gaps) == 0 or np.median(gaps) >= 0.8 / PATH_RATE, gaps


def test_mpc_node_on_the_online_learned_gn_runs_forward_faster_than_random(tmp_path, ros_context) -> None:  # noqa: ANN001
    """The issue's check: sim, model and mpc nodes; the GN trained once on the random phase.

    Offline with the same settings (uniform random transitions, 30 epochs, CEM K=200 H=10, 150 planned
    steps), the GN's mean reward was +0.31 and +0.34 per step at 10000 transitions on the two seeds where
    5000 transitions had been only level with random actions (-0.07, -0.02), against -0.08 and -0.43
    for random actions (docs/notes/issue-4.md); 3000 transitions were not reliably better than random.
    """
    sim = start_node("gn_sim", "sim_node", {"seed": 3, "action_timeout": 0.2}, tmp_path / "sim.log")
    probe = probe_hearing_the_simulator("mpc_probe")
    model = start_node(
        "gn_model",
        "model_node",
        {
            "data_dir": str(tmp_path / "data"),
            "architecture": "gn",
            "train_every": LEARNED_RANDOM_STEPS,
            "epochs_per_update": 30,
        },
        tmp_path / "model.log",
    )
    mpc = start_node(
        "gn_mpc",
        "mpc_node",
        {
            "planner": "cem",
            "candidates": 200,
            "horizon": 10,
            "iterations": 2,
            "random_steps": LEARNED_RANDOM_STEPS,
            # The paper's protocol: the lockstep simulator waits for the model trained on the random phase.
            # Acting on at random meanwhile made the measured weights depend on the machine's load (under
            # load the first training took 275 s and the run 130k random steps; the result flipped).
            "wait_for_weights": True,
        },
        tmp_path / "mpc.log",
    )
    try:
        mpc_mean, threshold = _beats_random(
            probe, LEARNED_RANDOM_STEPS, LEARNED_MPC_STEPS, tmp_path / "model.log", 900.0
        )
        diagnostics = probe.diagnostic_values("gn_mpc")
    finally:
        probe.destroy_node()
        for process in (mpc, model, sim):
            stop_node(process)
    print(f"learned GN: MPC mean reward {mpc_mean:.3f}, random threshold {threshold:.3f}")
    assert mpc_mean > threshold, (mpc_mean, threshold)
    assert int(diagnostics["weights_version"]) >= 1 and diagnostics["mode"] == "mpc"


def test_mpc_node_waits_for_the_action_subscribers_it_was_told_of(tmp_path, ros_context) -> None:  # noqa: ANN001
    from diagnostic_msgs.msg import DiagnosticArray
    from gn_interfaces.msg import Action, RobotState
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from gn_ros.node_tools import ACTION_QOS, STATE_QOS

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
    diagnostics: list[DiagnosticArray] = []
    watcher.create_subscription(RobotState, "gn_sim/state", states.append, STATE_QOS)
    watcher.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, 10)
    try:
        assert spin_until(watcher, lambda: len(states) >= 5, 60.0)  # the controller has had time to match the sim
        assert spin_until(watcher, lambda: "waiting for 2 subscriber" in (tmp_path / "mpc.log").read_text(), 30.0)
        _wait_while_held_back(watcher, states, diagnostics)
        assert {s.step for s in states} == {0}, "the controller acted with only the simulator subscribed"
        # the second subscriber of gn_sim/action (a recorder, say) opens the gate
        # deep like a recorder's (1000): with ACTION_QOS's 10, a watcher that lags behind the fast lockstep
        # run loses its oldest actions from its own queue (seen: the first one it took was for step 32)
        deep = QoSProfile(
            depth=1000, history=ACTION_QOS.history, reliability=ACTION_QOS.reliability, durability=ACTION_QOS.durability
        )
        watcher.create_subscription(Action, "gn_sim/action", actions.append, deep)
        assert spin_until(watcher, lambda: max(s.step for s in states) >= 10, 60.0), (tmp_path / "mpc.log").read_text()
        assert actions and actions[0].step == 0  # the first action recorded is the one for step 0
    finally:
        watcher.destroy_node()
        for process in (mpc, sim):
            stop_node(process)


def test_mpc_node_with_wait_for_weights_acts_only_once_weights_arrive(tmp_path, ros_context) -> None:  # noqa: ANN001
    import array

    from diagnostic_msgs.msg import DiagnosticArray
    from gn_interfaces.msg import ModelWeights, RobotState
    from rclpy.node import Node

    from gn_model.presets import build_model
    from gn_model.serialisation import model_to_bytes
    from gn_robot.topology import robot_topology
    from gn_ros.node_tools import LATCHED_QOS, STATE_QOS

    sim = start_node("gn_sim", "sim_node", {"action_timeout": 0.2}, tmp_path / "sim.log")
    mpc = start_node(
        "gn_mpc",
        "mpc_node",
        {"wait_for_weights": True, "candidates": 10, "horizon": 2, "iterations": 1},
        tmp_path / "mpc.log",
    )
    tester = Node("weights_tester")
    states: list[RobotState] = []
    diagnostics: list[DiagnosticArray] = []
    tester.create_subscription(RobotState, "gn_sim/state", states.append, STATE_QOS)
    tester.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, 10)
    weights_pub = tester.create_publisher(ModelWeights, "gn_model/weights", LATCHED_QOS)
    try:
        log = tmp_path / "mpc.log"
        assert spin_until(tester, lambda: "waiting for the first gn_model/weights" in log.read_text(), 60.0)
        _wait_while_held_back(tester, states, diagnostics)
        assert states and {s.step for s in states} == {0}, "the controller acted without weights"
        model = build_model("mlp", None, robot_topology("half_cheetah"), seed=0)
        data = array.array("B", model_to_bytes(model))
        weights_pub.publish(ModelWeights(version=1, architecture="mlp", robot="half_cheetah", data=data))
        assert spin_until(tester, lambda: max(s.step for s in states) >= 5, 60.0), (tmp_path / "mpc.log").read_text()
    finally:
        tester.destroy_node()
        for process in (mpc, sim):
            stop_node(process)

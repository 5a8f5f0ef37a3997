"""policy_node against a probe over real DDS: the MPC's rules for answering states.

One action per state with its episode and step, the checkpoint's own action; a repeated state gets
the same action again; none for a final state; NaN states and states of another robot are refused;
actions are clipped to the control range of ``gn_sim/robot_description``; diagnostics keys.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from ros_helpers import INSTALL, spin_until, start_node, stop_node

pytestmark = pytest.mark.skipif(
    not (INSTALL / "gn_policy/lib/gn_policy/policy_node").exists(), reason="policy_node is not built"
)


def _checkpoint(path: Path) -> Path:
    from gn_policy.checkpoint import save_checkpoint
    from gn_policy.config import PolicyConfig
    from gn_policy.observation import ObservationNormaliser
    from gn_policy.policies import build_policy
    from gn_robot.topology import robot_topology

    torch.manual_seed(0)
    topology = robot_topology("half_cheetah")
    config = PolicyConfig(algorithm="trpo", hidden_sizes=(16,))
    policy = build_policy(config, topology, -np.ones(6), np.ones(6))
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.add_(torch.randn_like(parameter))  # actions well beyond [-0.5, 0.5]
    normaliser = ObservationNormaliser(tuple([0.0] * 103), tuple([4.0] * 103))
    return save_checkpoint(path, policy, config, topology, normaliser, {"samples": 0})


def test_policy_node_answers_like_the_mpc(tmp_path: Path, ros_context) -> None:  # noqa: ANN001
    from gn_interfaces.msg import RobotState
    from ros_helpers import Probe
    from std_msgs.msg import String

    from gn_policy.checkpoint import PolicyController, load_checkpoint
    from gn_robot.robots import base_mjcf
    from gn_ros.messages import state_to_msg, state_vector_from_msg
    from gn_ros.node_tools import LATCHED_QOS, STATE_QOS
    from gn_sim.config import SimConfig
    from gn_sim.simulator import Simulator

    checkpoint = _checkpoint(tmp_path / "checkpoint.pt")
    controller = PolicyController.from_checkpoint(load_checkpoint(checkpoint))
    process = start_node("gn_policy", "policy_node", {"checkpoint": str(checkpoint)}, log_path=tmp_path / "node.log")
    probe = Probe()
    state_pub = probe.create_publisher(RobotState, "gn_sim/state", STATE_QOS)
    description_pub = probe.create_publisher(String, "gn_sim/robot_description", LATCHED_QOS)
    try:
        simulator = Simulator(SimConfig(seed=0))
        topology = simulator.topology

        def message(result, robot: str = "half_cheetah") -> RobotState:  # noqa: ANN001
            return state_to_msg(result, robot, topology.body_names, topology.joint_names)

        def send_until_answered(msg: RobotState, count: int, timeout: float = 30.0) -> bool:
            def answered() -> bool:
                if len(probe.actions) >= count:
                    return True
                state_pub.publish(msg)  # again until the node has discovered us (it answers repeats the same)
                return False

            return spin_until(probe, answered, timeout)

        first = message(simulator.last)
        assert send_until_answered(first, 1, 60.0), (tmp_path / "node.log").read_text()
        action = probe.actions[0]
        assert (action.episode, action.step) == (0, 0)
        expected = controller.act(state_vector_from_msg(first))
        assert np.allclose(action.action, expected, atol=1e-6) and np.abs(expected).max() > 0.5
        # a repeated state: the same action again
        count = len(probe.actions)
        state_pub.publish(first)
        assert spin_until(probe, lambda: len(probe.actions) > count, 30.0)
        assert all(list(a.action) == list(action.action) for a in probe.actions)
        # a narrower control range in the robot description: actions clipped to it
        narrow = base_mjcf("half_cheetah").replace('ctrlrange="-1 1"', 'ctrlrange="-0.5 0.5"')
        description_pub.publish(String(data=narrow))

        def answer_to(msg: RobotState):  # noqa: ANN202
            return next((a for a in reversed(probe.actions) if (a.episode, a.step) == (msg.episode, msg.step)), None)

        # The description and the states travel on different topics, so a busy node may answer a state before
        # the new range reaches it (and answers a repeat with its first answer): a new state each try, until
        # one is answered within the new range.
        deadline = time.monotonic() + 30.0
        second, answer = None, None
        while time.monotonic() < deadline and (answer is None or np.abs(answer.action).max() > 0.5):
            second = message(simulator.step(np.zeros(6)))
            spin_until(probe, lambda m=second: answer_to(m) is not None or state_pub.publish(m), 2.0)
            answer = answer_to(second)
        assert answer is not None and second is not None
        clipped = np.clip(controller.act(state_vector_from_msg(second)), -0.5, 0.5)
        assert np.allclose(answer.action, clipped, atol=1e-6) and np.abs(clipped).max() == 0.5
        # refused: a final state, a NaN state, a state of another robot; nothing is published for them
        spin_until(probe, lambda: False, 1.0)  # the answers to repeats still on their way
        count = len(probe.actions)
        final = message(simulator.step(np.zeros(6)))
        final.truncated = True
        nan_state = message(simulator.step(np.zeros(6)))
        nan_state.joint_velocities = [math.nan] * 6
        ant = Simulator(SimConfig(robot="ant", seed=0)).last
        ant_topology = Simulator(SimConfig(robot="ant", seed=0)).topology
        other_robot = state_to_msg(ant, "ant", ant_topology.body_names, ant_topology.joint_names)
        for refused in (final, nan_state, other_robot):
            state_pub.publish(refused)
        spin_until(probe, lambda: False, 1.5)
        assert len(probe.actions) == count
        assert spin_until(probe, lambda: probe.diagnostic_values("gn_policy"), 30.0)
        values = probe.diagnostic_values("gn_policy")
        assert values["policy"] == f"trpo {checkpoint}" and float(values["act_ms_p50"]) > 0
        assert set(values) == {"policy", "act_ms_p50", "act_ms_p99", "process_cpu_s"}
        assert float(values["process_cpu_s"]) > 0  # CPU seconds of the process so far
        log = (tmp_path / "node.log").read_text()
        # (the warnings are throttled: one per 5 s)
        assert f"refused state 0/{nan_state.step}: the state has NaN" in log
    finally:
        probe.destroy_node()
        assert stop_node(process) == 0

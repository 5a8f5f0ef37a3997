"""The tools against the real sim_node: one-shot fault calls, the schedule runner, and run_stack end to end.

run_stack starts the real sim_node, a stand-in controller (a tiny rclpy node answering each state
with a constant action, in place of mpc_node), the recorder and the fault runner; it stops at the
step target and analyses the bag. No mocks: real processes, real DDS, real services.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from ros_helpers import REPO, executable, start_node, stop_node

from gn_tools.launcher import group_members
from gn_tools.stack import run_stack

CONTROLLER = """
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from gn_interfaces.msg import Action, RobotState

rclpy.init(args=sys.argv)
node = rclpy.create_node("gn_mpc")
reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Action, "gn_mpc/action", reliable)

def on_state(s):
    pub.publish(Action(episode=s.episode, step=s.step, action=[0.5] * len(s.joint_names)))

node.create_subscription(RobotState, "gn_sim/state", on_state, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""

pytestmark = pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_sim/lib/gn_sim/sim_node").exists(), reason="sim_node is not built"
)


def fault(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(REPO / "scripts" / "fault"), *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    executable("gn_sim", "sim_node")
    log = tmp_path_factory.mktemp("sim") / "sim.log"
    process = start_node("gn_sim", "sim_node", {"action_timeout": 0.2}, log_path=log)
    yield process
    stop_node(process)


def test_one_shot_fault_calls(sim) -> None:  # noqa: ANN001
    result = fault("cripple_joint", "joint=bthigh", "strength=0")
    assert result.returncode == 0, result.stderr
    assert result.stdout == "success: true\nmessage: joint bthigh strength set to 0\n"
    result = fault("cripple_joint", "joint=knee", "strength=0.5")
    assert result.returncode == 1
    assert "success: false" in result.stdout and "valid joints: bthigh, bshin" in result.stdout
    result = fault("apply_perturbation", "body=torso", "force=0,0,200", "duration=0.2")
    assert result.returncode == 0 and "on torso for 0.2 s" in result.stdout
    assert fault("clear_faults").returncode == 0
    # argument problems are found before any ROS call
    result = fault("cripple_joint", "joint=bthigh", "strength=1.5")
    assert result.returncode == 2 and "strength must be in [0, 1], got 1.5" in result.stderr
    result = fault("teleport", "x=1")
    assert result.returncode == 2 and "unknown service 'teleport'; valid services: cripple_joint" in result.stderr
    result = fault("apply_perturbation", "body=torso", "force=0,200")
    assert result.returncode == 2 and "force must be three numbers" in result.stderr


def test_schedule_runner_checks_names_against_the_robot(sim, tmp_path: Path) -> None:  # noqa: ANN001
    schedule = tmp_path / "ant.yaml"
    schedule.write_text("- {at_step: 5, service: cripple_joint, request: {joint: hip_1, strength: 0.0}}\n")
    result = fault("--schedule", str(schedule), timeout=60)
    assert result.returncode == 3, result.stdout + result.stderr
    assert "does not fit robot 'half_cheetah'" in result.stdout and "unknown joint 'hip_1'" in result.stdout


def test_run_stack_end_to_end(tmp_path: Path) -> None:
    controller = tmp_path / "controller.py"
    controller.write_text(CONTROLLER)
    config = tmp_path / "run.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "nodes": ["sim", "mpc"],
                "executables": {"gn_mpc": [sys.executable, str(controller)]},
                "params": {"gn_sim": {"episode_steps": 20, "mode": "lockstep", "action_timeout": 0.2}},
                "stop_timeout": 5.0,
            }
        )
    )
    schedule = tmp_path / "faults.yaml"
    schedule.write_text(
        "- {at_step: 40, service: cripple_joint, request: {joint: bthigh, strength: 0.0}}\n"
        "- {at_step: 70, service: apply_perturbation, request: {body: torso, force: [0, 0, 300], duration: 0.1}}\n"
        "- {at_step: 100, service: clear_faults}\n"
    )
    run_dir = tmp_path / "run"
    result = run_stack(config, run_dir, schedule=schedule, record=True, total_steps=140)
    assert result.ok, (result.outcome, result.analysis_error)
    assert result.outcome.reason == "finished" and result.outcome.process == "fault_runner"
    assert set(result.pids) == {"recorder", "fault_runner", "gn_sim", "gn_mpc"}
    assert all(group_members(pid) == [] for pid in result.pids.values())
    assert result.exit_codes["recorder"] == 0 and result.exit_codes["fault_runner"] == 0

    calls = [json.loads(line) for line in (run_dir / "faults.jsonl").read_text().splitlines()]
    assert [(c["service"], c["success"], c["fired_at_step"]) for c in calls] == [
        ("cripple_joint", True, 40),
        ("apply_perturbation", True, 70),
        ("clear_faults", True, 100),
    ]
    summary = json.loads((run_dir / "analysis" / "summary.json").read_text())
    assert summary == result.summary | {}  # what run_stack returned is what it wrote
    assert summary["total_steps"] >= 140
    assert summary["parameters"]["episode_steps"] == 20
    assert summary["topics"]["/gn_sim/state"]["count"] >= 140
    for topic in ("/gn_sim/robot_description", "/gn_sim/faults", "/joint_states", "/clock", "/gn_mpc/action"):
        assert summary["topics"][topic]["count"] >= 1, topic
    events = summary["faults"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["onset", "onset", "relief", "relief"], events  # cripple, kick, kick over, clear
    for event, at in zip(events, (40, 70, 70, 100)):
        assert at <= event["global_step"] <= at + 10, events
    assert events[0]["changes"] == ["bthigh strength 1 -> 0"]
    assert events[0]["pre_fault_return"] is not None and events[0]["status"] != "no baseline"
    for name in ("episode_returns.png", "reward.png", "model.png", "planning.png"):
        assert (run_dir / "analysis" / name).is_file()
    for name in ("gn_sim.log", "gn_mpc.log", "recorder.log", "fault_runner.log", "run.json", "params/gn_sim.yaml"):
        assert (run_dir / name).is_file(), name
    assert "bag closed" in (run_dir / "recorder.log").read_text()

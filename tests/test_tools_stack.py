"""run_stack end to end against the real sim_node.

run_stack starts the real sim_node, a stand-in controller (a tiny rclpy node answering each state
with a constant action, in place of mpc_node), the recorder and the fault runner; it stops at the
step target and analyses the bag. No mocks: real processes, real DDS, real services.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml
from ros_helpers import REPO, bag_messages

from gn_tools.launcher import group_members
from gn_tools.stack import run_stack

pytestmark = pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_sim/lib/gn_sim/sim_node").exists(), reason="sim_node is not built"
)


def test_run_stack_end_to_end(tmp_path: Path) -> None:
    from gn_model.presets import build_model
    from gn_model.serialisation import save_checkpoint
    from gn_robot.topology import robot_topology

    model = build_model("mlp", None, robot_topology("half_cheetah"), seed=0)
    model.info.update(version=1)  # a checkpoint of version >= 1 is published at start
    checkpoint = tmp_path / "init" / "checkpoint.pt"
    checkpoint.parent.mkdir()
    save_checkpoint(checkpoint, model)
    config = tmp_path / "run.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "nodes": ["sim", "model", "mpc"],
                "params": {
                    "gn_sim": {"episode_steps": 20, "mode": "lockstep", "action_timeout": 0.2},
                    "gn_model": {
                        "architecture": "mlp",
                        "data_dir": str(tmp_path / "model"),
                        "init_weights": str(checkpoint),
                        "train_every": 100,
                        "epochs_per_update": 2,
                    },
                    # wait_for_weights: the run plans even when DDS matches the latched weights late (load)
                    "gn_mpc": {
                        "model": "learned",
                        "planner": "random_shooting",
                        "candidates": 20,
                        "horizon": 3,
                        "wait_for_weights": True,
                    },
                },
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
    result = run_stack(config, run_dir, schedule=schedule, record=True, total_steps=400)
    assert result.ok, (result.outcome, result.analysis_error)
    assert result.outcome.reason == "finished" and result.outcome.process == "fault_runner"
    assert set(result.pids) == {"recorder", "fault_runner", "gn_sim", "gn_model", "gn_mpc"}
    assert all(group_members(pid) == [] for pid in result.pids.values())  # no process left behind
    assert result.exit_codes["recorder"] == 0 and result.exit_codes["fault_runner"] == 0

    calls = [json.loads(line) for line in (run_dir / "faults.jsonl").read_text().splitlines()]
    assert [(c["service"], c["success"], c["at_step"]) for c in calls] == [
        ("cripple_joint", True, 40),
        ("apply_perturbation", True, 70),
        ("clear_faults", True, 100),
    ]
    assert all(c["sent_at_step"] == 0 for c in calls)  # sent ahead, before the controller started
    summary = json.loads((run_dir / "analysis" / "summary.json").read_text())
    assert summary == result.summary | {}  # what run_stack returned is what it wrote
    assert summary["parameters"]["episode_steps"] == 20
    contract_topics = (
        "/gn_sim/state",
        "/gn_sim/robot_description",
        "/gn_sim/faults",
        "/joint_states",
        "/clock",
        "/gn_sim/action",
        "/gn_model/weights",
        "/diagnostics",
    )
    for topic in contract_topics:
        assert summary["topics"][topic]["count"] >= 1, topic

    # --- the summary against the bag's own messages ---
    messages = bag_messages(run_dir / "bag")
    assert {topic: len(messages.get(topic, [])) for topic in contract_topics} == {
        topic: summary["topics"][topic]["count"] for topic in contract_topics
    }
    rewards: dict[int, dict[int, float]] = {}
    for state in messages["/gn_sim/state"]:
        if state.step >= 1:
            rewards.setdefault(state.episode, {})[state.step] = state.reward
    # the simulator stopped at exactly total_steps (step_limit), and every step is in the bag
    assert summary["total_steps"] == sum(len(steps) for steps in rewards.values()) == 400
    assert max(state.global_step for state in messages["/gn_sim/state"]) == 400 and summary["missing_steps"] == 0
    for episode in summary["episodes"]:
        steps = rewards.get(episode["episode"], {})  # the last episode may have only its reset state yet
        assert episode["return"] == pytest.approx(sum(steps.values()), abs=1e-9)
        assert episode["steps"] == len(steps)
    # the controller waited for the recorder: every control step's action is in the bag
    actions = {(a.episode, a.step) for a in messages["/gn_sim/action"]}
    answered = {(e, s - 1) for e, steps in rewards.items() for s in steps}
    assert answered <= actions
    # the fault is visible in gn_sim/faults: crippled, then cleared
    strengths = [dict(zip(f.joint_names, f.joint_strengths))["bthigh"] for f in messages["/gn_sim/faults"]]
    assert 0.0 in strengths and strengths[-1] == 1.0
    assert any(len(f.perturbed_bodies) for f in messages["/gn_sim/faults"])
    assert messages["/gn_model/weights"][0].version >= 1 and messages["/gn_model/weights"][0].architecture == "mlp"

    events = summary["faults"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["onset", "onset", "relief", "relief"], events  # cripple, kick, kick over, clear
    # the tools got the simulator's states before the controller started: same count in the bag and the runner
    assert summary["episodes"][0]["episode"] == 0 and summary["episodes"][0]["start_step"] == 0
    # exact to the step: each change holds from the step that starts at its at_step (the kick lasts
    # 0.1 s = 2 control steps, so its end holds from step 72), and the bag's statuses say so
    assert [event["global_step"] for event in events] == [40, 70, 72, 100], events
    assert events[0]["changes"] == ["bthigh strength 1 -> 0"]
    assert events[0]["pre_fault_return"] is not None and events[0]["status"] != "no baseline"
    # the report's phases agree with what the controller itself logged
    planned = re.search(r"planning from global step (\d+)", (run_dir / "gn_mpc.log").read_text())
    assert planned is not None and summary["phases"]["planned_from_step"] == int(planned.group(1))
    assert summary["phases"]["first_weights_step"] is not None  # the checkpoint's weights, published at start
    assert not list(run_dir.glob(".*"))  # no hidden start-up files left behind
    for name in ("episode_returns.png", "reward.png", "model.png", "planning.png"):
        assert (run_dir / "analysis" / name).is_file()
    for name in ("gn_sim.log", "gn_model.log", "gn_mpc.log", "recorder.log", "fault_runner.log", "run.json"):
        assert (run_dir / name).is_file(), name
    assert "bag closed" in (run_dir / "recorder.log").read_text()


def test_a_second_stack_on_the_same_domain_is_refused(tmp_path: Path, ros_context, monkeypatch) -> None:  # noqa: ANN001
    """Another simulator already publishing gn_sim/state here (another run on this machine): the run starts
    no node, says why and how to avoid it, and leaves no process behind."""
    import threading

    import gn_tools.stack

    # The check returns as soon as the recorder has a state; its 3 s grace bounds only the case of no other
    # simulator. On a machine busy with other runs, discovery took longer than 3 s (a CI run beside three
    # experiments started its simulator): here, where the other simulator is certain, wait up to 60 s.
    monkeypatch.setattr(gn_tools.stack, "OTHER_STACK_GRACE_S", 60.0)

    import rclpy
    from gn_interfaces.msg import RobotState
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("other_simulator")
    publisher = node.create_publisher(RobotState, "gn_sim/state", 10)
    node.create_timer(0.05, lambda: publisher.publish(RobotState()))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    config = tmp_path / "run.yaml"
    config.write_text(yaml.safe_dump({"nodes": ["sim"], "stop_timeout": 5.0}))
    try:
        result = run_stack(config, tmp_path / "run", record=True, total_steps=20)
    finally:
        executor.shutdown()
        node.destroy_node()
        spinning.join(5.0)
    assert not result.ok and result.outcome.reason == "died"
    assert "another simulator already publishes /gn_sim/state" in result.outcome.detail
    assert "ROS_DOMAIN_ID" in result.outcome.detail
    # nothing of this run touched the other one's topics: no simulator, and no fault runner (it would have
    # sent its schedule to the other simulator)
    assert "gn_sim" not in result.pids and "fault_runner" not in result.pids and "recorder" in result.pids
    assert all(group_members(pid) == [] for pid in result.pids.values())

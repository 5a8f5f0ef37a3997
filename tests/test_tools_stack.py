"""run_stack end to end against the real sim_node.

run_stack starts the real sim_node, a stand-in controller (a tiny rclpy node answering each state
with a constant action, in place of mpc_node), the recorder and the fault runner; it stops at the
step target and analyses the bag. No mocks: real processes, real DDS, real services.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from ros_helpers import REPO

from gn_tools.launcher import group_members
from gn_tools.stack import run_stack

pytestmark = pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_sim/lib/gn_sim/sim_node").exists(), reason="sim_node is not built"
)


def test_run_stack_end_to_end(tmp_path: Path) -> None:
    config = tmp_path / "run.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "nodes": ["sim", "mpc"],
                # the real mpc_node: with no model node it answers with uniform random actions
                "params": {
                    "gn_sim": {"episode_steps": 20, "mode": "lockstep", "action_timeout": 0.2},
                    "gn_mpc": {"model": "learned", "planner": "random_shooting"},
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
    # long enough for the recorder to discover the controller, which starts last, on a loaded machine
    result = run_stack(config, run_dir, schedule=schedule, record=True, total_steps=400)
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
    # the controller waited for the recorder: (nearly) every stepped state has its recorded action
    assert summary["topics"]["/gn_mpc/action"]["count"] >= 0.9 * summary["topics"]["/gn_sim/state"]["count"]
    events = summary["faults"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["onset", "onset", "relief", "relief"], events  # cripple, kick, kick over, clear
    # the tools got the simulator's states before the controller started: same count in the bag and the runner
    assert summary["episodes"][0]["episode"] == 0 and summary["episodes"][0]["start_step"] == 0
    for event, at in zip(events, (40, 70, 72, 100)):  # the kick lasts 0.1 s = 2 control steps
        assert at <= event["global_step"] <= at + 3, events
    assert events[0]["changes"] == ["bthigh strength 1 -> 0"]
    assert events[0]["pre_fault_return"] is not None and events[0]["status"] != "no baseline"
    for name in ("episode_returns.png", "reward.png", "model.png", "planning.png"):
        assert (run_dir / "analysis" / name).is_file()
    for name in ("gn_sim.log", "gn_mpc.log", "recorder.log", "fault_runner.log", "run.json", "params/gn_sim.yaml"):
        assert (run_dir / name).is_file(), name
    assert "bag closed" in (run_dir / "recorder.log").read_text()

"""The scene, the predicted path and the render tool on a real recording.

One tiny run through run_stack (the real sim_node on the blocks terrain, the real mpc_node planning on the
MuJoCo oracle, the recorder, a fault schedule), then, on its bag:

- Foxglove's own MCAP reader (``mcap`` + ``mcap-ros2-support``'s decoder) decodes ``gn_sim/scene`` and
  ``gn_mpc/predicted_path`` from the schemas stored in the bag;
- the scene's robot geoms are where the recorded states put them (world rebuilt from the recorded
  ``robot_description``), and the first scene has every geom;
- every path starts at the root position of the state it was planned from;
- rendered frames are not blank and differ between steps; the MP4, GIF and poster are written.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_helpers import REPO

pytestmark = pytest.mark.skipif(
    not (REPO / "ros2_ws/install/gn_mpc/lib/gn_mpc/mpc_node").exists(), reason="the workspace is not built"
)
STEPS = 60


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gn_tools.stack import run_stack

    root = tmp_path_factory.mktemp("scene_stack")
    config = root / "run.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "nodes": ["sim", "mpc"],
                "params": {
                    "gn_sim": {"terrain": "blocks", "mode": "lockstep", "action_timeout": 0.2, "scene_rate": 10.0},
                    "gn_mpc": {
                        "model": "oracle",
                        "planner": "cem",
                        "candidates": 16,
                        "horizon": 4,
                        "iterations": 1,
                        "path_rate": 0.0,  # a path after every planned action, each checked below
                    },
                },
                "stop_timeout": 5.0,
            }
        )
    )
    schedule = root / "faults.yaml"
    schedule.write_text(
        "- {at_step: 20, service: cripple_joint, request: {joint: bthigh, strength: 0.0}}\n"
        "- {at_step: 30, service: apply_perturbation, request: {body: torso, force: [0, 0, 200], duration: 0.2}}\n"
    )
    result = run_stack(config, root / "run", schedule=schedule, record=True, total_steps=STEPS, analyze=False)
    assert result.ok and result.bag is not None, result.outcome
    return result.bag


def _decoded(bag: Path) -> dict[str, list]:
    """Every message of the bag decoded by Foxglove's MCAP reader, by topic, with its log time."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob("*.mcap")
    messages: dict[str, list] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    return messages


def _stamp(header: object) -> tuple[int, int]:
    return int(header.stamp.sec), int(header.stamp.nanosec)  # type: ignore[attr-defined]


def test_foxglove_decodes_the_scene_and_the_path_and_they_match_the_states(bag: Path) -> None:
    from gn_robot.physics import Physics
    from gn_ros.messages import bodies_from_msg

    messages = _decoded(bag)
    scenes = [m for _, m in messages["/gn_sim/scene"]]
    paths = [m for _, m in messages["/gn_mpc/predicted_path"]]
    states = {_stamp(s.header): s for _, s in messages["/gn_sim/state"]}
    description = messages["/gn_sim/robot_description"][-1][1].data
    physics = Physics(description)
    model = physics.model
    # A path follows every *planned* action: the oracle plans once the latched robot_description has reached
    # it, which on a fast lockstep start can take a few steps of random actions (13 seen in CI).
    planned_from = int(re.search(r"planning from global step (\d+)", (bag.parent / "gn_mpc.log").read_text()).group(1))
    assert planned_from <= 30, planned_from
    assert len(scenes) >= STEPS // 2 - 5 and len(paths) >= STEPS - planned_from - 5

    # the first scene is the whole world: a DELETEALL, then every geom (robot, floor, 120 blocks)
    first = scenes[0].markers
    assert first[0].action == 3
    assert sorted(m.id for m in first if m.ns == "geoms") == list(range(model.ngeom))
    assert all(m.header.frame_id == "world" for m in first)

    # every scene's robot geoms are where the state of the same sim time puts the robot
    robot = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in physics.robot_body_ids]
    checked = 0
    for scene in scenes:
        geoms = {m.id: m for m in scene.markers if m.ns == "geoms"}
        state = states.get(_stamp(scene.markers[-1].header))
        if state is None or not set(robot) <= set(geoms):
            continue
        physics.set_robot_state(bodies_from_msg(state))
        for geom in robot:
            position = geoms[geom].pose.position
            np.testing.assert_allclose([position.x, position.y, position.z], physics.data.geom_xpos[geom], atol=1e-9)
        checked += 1
    assert checked >= len(scenes) - 3
    # the fault markers appear once the fault acts
    namespaces = {m.ns for scene in scenes for m in scene.markers}
    assert {"fault_joints", "fault_wrenches", "fault_labels"} <= namespaces

    # the path starts at the root of the state it answers and has one pose per planning step after it
    for path in paths:
        state = states[_stamp(path.header)]
        start = path.poses[0].pose.position
        root = state.body_poses[0].position
        assert (start.x, start.y, start.z) == (root.x, root.y, root.z)
        assert len(path.poses) == 1 + 4 and path.header.frame_id == "world"
    moved = [abs(p.poses[-1].pose.position.x - p.poses[0].pose.position.x) for p in paths]
    assert max(moved) > 0.0


def _render(bag: Path, out: Path, first: int, last: int, poster: int) -> dict:
    """``scripts/render`` in its own process (MuJoCo picks its OpenGL back end when first imported)."""
    command = [
        sys.executable,
        "-m",
        "gn_tools.render",
        str(bag),
        "--from",
        str(first),
        "--to",
        str(last),
        "--out",
        str(out),
        "--poster-step",
        str(poster),
        "--width",
        "160",
        "--height",
        "96",
    ]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "tools"), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_rendered_frames_are_not_blank_and_differ_between_steps(bag: Path, tmp_path: Path) -> None:
    from PIL import Image

    result = _render(bag, tmp_path / "clip.mp4", 15, 40, 20)
    assert result["frames"] == 26 and (result["first_step"], result["last_step"]) == (15, 40)
    for name in ("clip.mp4", "clip.gif", "clip.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    with Image.open(tmp_path / "clip.gif") as gif:
        assert gif.n_frames == 13 and gif.size == (400, 240)  # every 2nd frame, 400 px wide
    later = _render(bag, tmp_path / "later.mp4", 50, 50, 50)
    assert later["frames"] == 1
    early, late = (
        np.asarray(Image.open(tmp_path / f"{name}.png").convert("RGB"), dtype=float) for name in ("clip", "later")
    )
    for pixels in (early, late):
        assert pixels.shape == (96, 160, 3) and pixels.std() > 10  # sky, floor, robot, text: not one colour
    assert np.abs(early - late).mean() > 1.0  # the robot moved, the overlay's step changed

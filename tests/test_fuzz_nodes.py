"""Fuzz tests (issue 9): each node as its own process over real DDS, fed thousands of random requests
and messages with a fixed seed; afterwards it must still work, and what it refused must have changed
nothing.

- ``sim_node`` (lockstep): bursts of random requests to one of its five services and random actions.
  An in-process :class:`gn_sim.simulator.Simulator` with the same seed is the reference run: it gets
  only the requests the node accepted and the actions that must step; every state the node publishes
  must equal the reference's, bit for bit, so a refused request that changed anything fails the test.
- ``model_node``: a valid trajectory (from an in-process simulator) interleaved with malformed and
  foreign states and random robot descriptions; the buffer on disk must hold valid transitions only,
  and every valid transition that only malformed states came between.
- ``mpc_node`` (learned and oracle): malformed states, garbage weights, random fault statuses and
  descriptions; every action it sends is finite and within the control range, and afterwards it answers a
  valid state on valid weights (or the oracle) and reports diagnostics.

The counts each test sends, and what the node refused, are printed (``pytest -s``).

Why one long file: the four fuzzers share their random message and request makers and the reference
simulator run; split, each file would import the others' private helpers.
"""

from __future__ import annotations

import array
import copy
import dataclasses
import io
import itertools
import math
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from gn_interfaces.msg import Action, FaultStatus, ModelWeights, RobotState
from gn_interfaces.srv import ApplyPerturbation, ClearFaults, CrippleJoint, SetTerrain
from ros_helpers import Probe, exit_report, spin_until, start_node, stop_node
from std_srvs.srv import Trigger

from gn_model.buffer import TransitionBuffer
from gn_robot.faults import FaultRequest
from gn_ros.messages import faults_to_msg, state_to_msg, state_vector_from_msg
from gn_sim.config import SimConfig
from gn_sim.simulator import Simulator

SEED = 20240609
ROBOT = "half_cheetah"

# --- random values ----------------------------------------------------------------------------

EDGE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    1e-12,
    1.0,
    -1.0,
    1.0000000000000002,
    -1e-300,
    2.0**63,
    1e300,
    -1e300,
    1.7976931348623157e308,
    -1.7976931348623157e308,
)


def _float(rng: np.random.Generator, low: float = -1.0, high: float = 1.0) -> float:
    """Mostly within [low, high], else an edge value or a number of any magnitude."""
    draw = rng.random()
    if draw < 0.45:
        return float(rng.uniform(low, high))
    if draw < 0.8:
        return float(EDGE_FLOATS[rng.integers(len(EDGE_FLOATS))])
    return float(rng.normal() * 10.0 ** rng.integers(-300, 300))


def _unicode(rng: np.random.Generator, length: int) -> str:
    codes = rng.integers(1, 0x10FFFF, length)
    return "".join(chr(int(c)) for c in codes if not 0xD800 <= c <= 0xDFFF)


def _name(rng: np.random.Generator, valid: tuple[str, ...]) -> str:
    """A valid name 5 times in 12, else a near miss, empty, unicode or huge."""
    name = str(valid[rng.integers(len(valid))])
    draw = int(rng.integers(12))
    if draw < 5:
        return name
    if draw == 5:
        return ""
    if draw == 6:
        return name.upper()
    if draw == 7:
        return f" {name}"
    if draw == 8:
        return name[:-1]
    if draw == 9:
        return _unicode(rng, int(rng.integers(1, 40)))
    if draw == 10:
        return name * int(rng.integers(1000, 5000))
    return "x" * int(rng.integers(10_000, 50_000))


def _uint(rng: np.random.Generator, bits: int, near: int = 0) -> int:
    """An unsigned integer of ``bits`` bits: an edge value, one near ``near``, or any."""
    top = 2**bits - 1
    draw = rng.integers(5)
    if draw == 0:
        return int((0, 1, top, top - 1, 2 ** (bits - 1))[rng.integers(5)])
    if draw == 1:
        return int(min(top, max(0, near + int(rng.integers(-3, 4)))))
    return int(rng.integers(0, 2**bits - 1, dtype=np.uint64)) if bits == 64 else int(rng.integers(0, top + 1))


# --- sim_node ---------------------------------------------------------------------------------

SIM_SERVICES = {
    "cripple_joint": (CrippleJoint, "gn_sim/cripple_joint"),
    "apply_perturbation": (ApplyPerturbation, "gn_sim/apply_perturbation"),
    "set_terrain": (SetTerrain, "gn_sim/set_terrain"),
    "clear_faults": (ClearFaults, "gn_sim/clear_faults"),
    "reset": (Trigger, "gn_sim/reset"),
}
SIM_ROUNDS = 650
"""Bursts of service requests, each followed by a burst of actions (one of which steps)."""
SIM_EPISODE_STEPS = 40


def _at_step(rng: np.random.Generator, now: int) -> int:
    """0 (now), the current global step, one passed, one to come, or far away."""
    draw = rng.integers(8)
    if draw <= 2:
        return 0
    if draw == 3:
        return now
    if draw == 4 and now > 1:
        return int(rng.integers(1, now))
    if draw == 5:
        return now + int(rng.integers(1, 4))
    return _uint(rng, 64, now)


def _sim_request(kind: str, rng: np.random.Generator, sim: Simulator):  # noqa: ANN202
    service_type = SIM_SERVICES[kind][0]
    request = service_type.Request()
    now = sim.global_step
    if kind == "cripple_joint":
        request.joint = _name(rng, sim.topology.joint_names)
        request.strength = _float(rng, 0.0, 1.0)
        request.at_step = _at_step(rng, now)
    elif kind == "apply_perturbation":
        request.body = _name(rng, sim.topology.body_names)
        force, torque = request.wrench.force, request.wrench.torque
        force.x, force.y, force.z = (_float(rng, -40.0, 40.0) for _ in range(3))
        torque.x, torque.y, torque.z = (_float(rng, -5.0, 5.0) for _ in range(3))
        request.duration = _float(rng, -0.3, 0.3)
        request.at_step = _at_step(rng, now)
    elif kind == "set_terrain":
        request.terrain = _name(rng, ("flat", "blocks"))
        request.seed = _uint(rng, 32)
        request.at_step = _at_step(rng, now)
    elif kind == "clear_faults":
        request.at_step = _at_step(rng, now)
    return request


def _fault_request(kind: str, request) -> FaultRequest:  # noqa: ANN001
    """The request as the node turns it into a FaultRequest (field by field, as received)."""
    if kind == "cripple_joint":
        return FaultRequest(kind, int(request.at_step), joint=request.joint, strength=float(request.strength))
    if kind == "apply_perturbation":
        force, torque = request.wrench.force, request.wrench.torque
        return FaultRequest(
            kind,
            int(request.at_step),
            body=request.body,
            force=(force.x, force.y, force.z),
            torque=(torque.x, torque.y, torque.z),
            duration=float(request.duration),
        )
    if kind == "set_terrain":
        return FaultRequest(kind, int(request.at_step), terrain=request.terrain, terrain_seed=int(request.seed))
    return FaultRequest(kind, int(request.at_step))


def _garbage_action(rng: np.random.Generator, state: RobotState, action_dim: int) -> Action:
    """An action the simulator must drop or ignore: wrong length, NaN/inf, or for another state."""
    values = rng.uniform(-1.0, 1.0, action_dim).tolist()
    episode, step = state.episode, state.step
    draw = rng.integers(4)
    if draw == 0:
        values = rng.uniform(-2.0, 2.0, int(rng.choice([0, 1, action_dim - 1, action_dim + 1, 64]))).tolist()
    elif draw == 1:
        for index in rng.choice(action_dim, int(rng.integers(1, action_dim + 1)), replace=False):
            values[index] = float(rng.choice([math.nan, math.inf, -math.inf]))
    else:  # well formed but for another state (possibly a huge one)
        if draw == 3:
            values = [v if math.isfinite(v) else 1e300 for v in (_float(rng) for _ in range(action_dim))]
        while (episode, step) == (state.episode, state.step):
            episode, step = _uint(rng, 32, state.episode), _uint(rng, 64, state.step)
    return Action(episode=episode, step=step, action=[float(v) for v in values])


def _valid_action(rng: np.random.Generator, action_dim: int) -> list[float]:
    """An action that must step: finite, possibly far outside the control range (clipped)."""
    if rng.random() < 0.7:
        return rng.uniform(-1.0, 1.0, action_dim).tolist()
    values = [_float(rng, -3.0, 3.0) for _ in range(action_dim)]
    return [v if math.isfinite(v) else float(rng.choice([-1e300, 0.0, 1e300])) for v in values]


def _same_status(received: FaultStatus, expected: FaultStatus) -> bool:
    """Every field but the stamp."""
    received, expected = copy.deepcopy(received), copy.deepcopy(expected)
    received.header = expected.header
    return received == expected


def test_fuzz_sim_node(tmp_path, ros_context, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory when unstable
    log = tmp_path / "sim_node.log"
    config = SimConfig(seed=7, episode_steps=SIM_EPISODE_STEPS)
    process = start_node(
        "gn_sim",
        "sim_node",
        {"seed": config.seed, "episode_steps": config.episode_steps, "action_timeout": 0.5},
        log,
    )
    probe = Probe("sim_fuzzer")
    reference = Simulator(config)
    topology = reference.topology
    rng = np.random.default_rng(SEED)
    expected = [reference.last]  # every state the node must publish, in order

    def reference_states_since(last) -> None:  # noqa: ANN001
        if reference.last is not last:
            expected.append(reference.last)

    clients = {kind: probe.create_client(service_type, name) for kind, (service_type, name) in SIM_SERVICES.items()}
    sent = {kind: 0 for kind in SIM_SERVICES}
    accepted = {kind: 0 for kind in SIM_SERVICES}
    actions = {"garbage": 0, "valid": 0}
    started = time.monotonic()
    try:
        assert spin_until(probe, lambda: bool(probe.states) and bool(probe.faults), 30.0), log.read_text()
        for client in clients.values():
            assert client.wait_for_service(timeout_sec=30.0)

        unique: list[RobotState] = []
        seen = [0]

        def distinct() -> list[RobotState]:
            """The states received, less the re-publications of a waiting state (every action_timeout)."""
            for message in probe.states[seen[0] :]:
                if not unique or message != unique[-1]:
                    unique.append(message)
            seen[0] = len(probe.states)
            return unique

        def check_states() -> None:
            """The node published exactly the reference's states so far (waits for them to arrive)."""
            arrived = spin_until(probe, lambda: len(distinct()) >= len(expected) or process.poll() is not None, 20.0)
            assert arrived and process.poll() is None, (
                f"{len(distinct())} states, expected {len(expected)}\n{log.read_text()[-3000:]}"
            )
            received = distinct()
            assert len(received) == len(expected), f"{len(received)} states, expected {len(expected)}"
            for index in range(checked[0], len(expected)):
                want = state_to_msg(expected[index], ROBOT, topology.body_names, topology.joint_names)
                assert received[index] == want, (
                    f"state {index} differs from the reference run (global step {want.global_step}): "
                    f"{received[index]} != {want}"
                )
            checked[0] = len(expected)

        checked = [0]
        check_states()
        for _ in range(SIM_ROUNDS):
            # a burst of requests to one service, without waiting for each: the node answers them in order
            # (one client), so that the reference can take the accepted ones in the same order (the order
            # between two services' requests in flight is the executor's, which no reference can replay)
            kind = list(SIM_SERVICES)[rng.integers(len(SIM_SERVICES))]
            requests = [_sim_request(kind, rng, reference) for _ in range(int(rng.integers(1, 9)))]
            futures = [clients[kind].call_async(request) for request in requests]
            sent[kind] += len(requests)
            answers = spin_until(
                probe, lambda futures=futures: all(f.done() for f in futures) or process.poll() is not None, 30.0
            )
            assert answers and process.poll() is None, f"{kind}: no answer\n{log.read_text()[-3000:]}"
            for request, future in zip(requests, futures):
                response = future.result()
                if not response.success:
                    assert response.message, "a refusal must say why"
                    continue
                accepted[kind] += 1
                last = reference.last
                if kind == "reset":
                    reference.reset()
                else:
                    reference.request(_fault_request(kind, request))
                reference_states_since(last)
            check_states()
            # a burst of actions that must change nothing, then one that steps
            state = probe.latest()
            for _ in range(int(rng.integers(0, 7))):
                probe.action_pub.publish(_garbage_action(rng, state, topology.action_dim))
                actions["garbage"] += 1
            action = _valid_action(rng, topology.action_dim)
            probe.act(action, state)
            actions["valid"] += 1
            last = reference.last
            result = reference.step(np.asarray(action))
            reference_states_since(last)
            if result is not last and (result.terminated or result.truncated):
                expected.append(reference.reset())
            check_states()

        # still answering: a valid request succeeds and a valid action steps
        ok = probe.call(CrippleJoint, "gn_sim/cripple_joint", CrippleJoint.Request(joint="bthigh", strength=0.5))
        assert ok.success, ok.message
        reference.request(FaultRequest("cripple_joint", joint="bthigh", strength=0.5))
        before = probe.latest().global_step
        action = [0.25] * topology.action_dim
        stepped = probe.step(action, timeout=10.0)
        expected.append(reference.step(np.asarray(action)))
        assert stepped.global_step == before + 1
        check_states()
        want = faults_to_msg(reference.faults, reference.sim_time)
        assert spin_until(probe, lambda: _same_status(probe.faults[-1], want), 10.0), (probe.faults[-1], want)
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in distinct()]
        assert all(b >= a for a, b in zip(stamps, stamps[1:])), "sim time went backwards"
        assert process.poll() is None
    finally:
        elapsed = time.monotonic() - started
        probe.destroy_node()
        code = stop_node(process)
    total = sum(sent.values())
    refused = {kind: sent[kind] - accepted[kind] for kind in sent}
    print(
        f"\nsim_node fuzz: {total} requests sent, {sum(refused.values())} refused, {sum(accepted.values())} accepted "
        f"(by service sent/refused/accepted: "
        + ", ".join(f"{kind} {sent[kind]}/{refused[kind]}/{accepted[kind]}" for kind in sent)
        + f"); actions {actions['garbage']} dropped or ignored, {actions['valid']} stepped; "
        f"{len(expected)} states identical to the reference run; {elapsed:.1f} s"
    )
    assert code == 0, exit_report("sim_node", code, log.read_text())
    assert all(refused[kind] > 0 for kind in sent if kind != "reset") and all(a > 0 for a in accepted.values())
    assert total >= 2500 and actions["garbage"] >= 1500
    assert {m.terrain for m in probe.faults} == {"flat", "blocks"}  # both terrains were built on the way


# --- model_node -------------------------------------------------------------------------------

MODEL_VALID_STATES = 800
MODEL_TAIL_STATES = 60
"""The last valid states go without garbage between them: all their transitions must be stored."""
MODEL_GARBAGE_PER_STATE = 4.2
FOREIGN_EPISODES = (2**31, 2**32 - 1)


def _valid_trajectory(robot: str, seed: int, count: int, episode_steps: int) -> list[RobotState]:
    """The states a simulator publishes for ``count`` random actions: steps and the reset states."""
    sim = Simulator(SimConfig(robot=robot, seed=seed, episode_steps=episode_steps))
    rng = np.random.default_rng(seed)
    names = (sim.topology.body_names, sim.topology.joint_names)
    states = [state_to_msg(sim.last, robot, *names)]
    while len(states) < count:
        result = sim.step(rng.uniform(-1.0, 1.0, sim.topology.action_dim))
        states.append(state_to_msg(result, robot, *names))
        if result.terminated or result.truncated:
            states.append(state_to_msg(sim.reset(), robot, *names))
    return states


def _scramble(msg: RobotState, rng: np.random.Generator) -> RobotState:
    """A copy with other (finite) values: a state no simulator published."""
    msg = copy.deepcopy(msg)
    for pose in msg.body_poses:
        pose.position.x += float(rng.normal())
        pose.position.z += float(rng.normal())
    for twist in msg.body_twists:
        twist.linear.x += float(rng.normal())
    msg.joint_positions = (np.asarray(msg.joint_positions) + rng.normal(size=len(msg.joint_positions))).tolist()
    return msg


def _set_field(msg: RobotState, rng: np.random.Generator, value: float) -> None:
    """Put ``value`` into one random number of the state."""
    field = rng.integers(4)
    if field == 0 and msg.body_poses:
        msg.body_poses[rng.integers(len(msg.body_poses))].orientation.w = value
    elif field == 1 and msg.body_twists:
        msg.body_twists[rng.integers(len(msg.body_twists))].angular.y = value
    elif field == 2 and len(msg.joint_velocities):
        values = list(msg.joint_velocities)
        values[rng.integers(len(values))] = value
        msg.joint_velocities = values
    else:
        msg.body_poses[0].position.x = value


def _malformed_state(template: RobotState, rng: np.random.Generator, action: bool = True) -> RobotState:
    """A state a node must refuse, carrying ``template``'s key (the one that continues the trajectory);
    ``action=False``: never one that is malformed only in its ``applied_action`` (a planner ignores it)."""
    msg = _scramble(template, rng)
    draw = rng.integers(11)
    while not action and draw in (4, 8):
        draw = rng.integers(11)
    if draw == 0:  # poses and names of different lengths
        msg.body_poses = msg.body_poses[: int(rng.integers(0, len(msg.body_poses)))]
    elif draw == 1:
        msg.joint_velocities = list(msg.joint_velocities) + [0.0] * int(rng.integers(1, 50))
    elif draw == 2:  # consistent, but another graph: one body less, or many more
        if rng.random() < 0.5:
            msg.body_names, msg.body_poses, msg.body_twists = (
                msg.body_names[:-1],
                msg.body_poses[:-1],
                msg.body_twists[:-1],
            )
        else:
            extra = int(rng.integers(1, 40))
            msg.body_names = list(msg.body_names) + [f"b{i}" for i in range(extra)]
            msg.body_poses = list(msg.body_poses) + [copy.deepcopy(msg.body_poses[0]) for _ in range(extra)]
            msg.body_twists = list(msg.body_twists) + [copy.deepcopy(msg.body_twists[0]) for _ in range(extra)]
    elif draw == 3:
        _set_field(msg, rng, float(rng.choice([math.nan, math.inf, -math.inf])))
    elif draw == 4 and len(msg.applied_action):
        values = list(msg.applied_action)
        values[rng.integers(len(values))] = float(rng.choice([math.nan, math.inf, -math.inf]))
        msg.applied_action = values
    elif draw == 5:
        msg.robot = str(rng.choice(["ant", "", "HALF_CHEETAH", _unicode(rng, 20), "half_cheetah " * 500]))
    elif draw == 6:  # the right numbers of everything, other names
        names = list(msg.body_names)
        rng.shuffle(names)
        msg.body_names = names if names != list(template.body_names) else names[::-1]
    elif draw == 7:
        msg.joint_names = [_name(rng, tuple(template.joint_names)) + "_" for _ in msg.joint_names]
    elif draw == 8 and msg.step > 0:
        msg.applied_action = rng.uniform(-1, 1, int(rng.choice([0, 1, 5, 7, 60]))).tolist()
    elif draw == 9:
        msg = RobotState(episode=msg.episode, step=msg.step, global_step=msg.global_step)
    else:
        msg.joint_names, msg.joint_positions, msg.joint_velocities = [], [], []
    return msg


def _foreign_state(template: RobotState, rng: np.random.Generator, episode: int) -> RobotState:
    """A well-formed state of a foreign episode (another simulator, say): it may break the pair it falls
    between, but must never make a transition with a state of the trajectory."""
    msg = _scramble(template, rng)
    msg.episode, msg.step, msg.global_step = episode, _uint(rng, 64), _uint(rng, 64)
    if rng.random() < 0.3:
        _set_field(msg, rng, float(rng.choice([1e300, -1e300, 5e-324])))
    return msg


def _random_description(rng: np.random.Generator, valid: str, other_robot: str) -> str:
    """Garbage, a near miss of MJCF, another robot, or valid MJCF with invalid values."""
    draw = rng.integers(10)
    if draw == 0:
        return ""
    if draw == 1:
        return _unicode(rng, int(rng.integers(1, 2000)))
    if draw == 2:
        return valid[: int(rng.integers(0, len(valid)))]
    if draw == 3:
        depth = int(rng.integers(1000, 20000))
        return "<mujoco><worldbody>" + "<body>" * depth + "</body>" * depth + "</worldbody><actuator/></mujoco>"
    if draw == 4:
        return other_robot
    if draw == 5:
        return valid.replace(
            'ctrlrange="-1 1"',
            f'ctrlrange="{rng.choice(["nan nan", "1 -1", "-inf inf", "0 0", "a", "1", "-1 1 2", "-0.5 0.5"])}"',
        )
    if draw == 6:
        return valid.replace('timestep="0.01"', f'timestep="{rng.choice(["nan", "-0.01", "0", "inf", "x"])}"')
    if draw == 7:
        return valid.replace('name="bthigh"', 'name="bthigh2"', 1)
    if draw == 8:
        return "<mujoco>" + "<a>" * 200 + "</mujoco>"
    return valid.replace("<actuator>", "<actuator><motor joint='nonexistent' ctrlrange='-1 1'/>", 1)


def _deep(qos, depth: int = 10000):  # noqa: ANN001, ANN202
    """``qos`` with a history deep enough that no burst is dropped."""
    from rclpy.qos import QoSProfile

    return QoSProfile(depth=depth, reliability=qos.reliability, durability=qos.durability, history=qos.history)


class _Log:
    """Reads a node's log as it grows."""

    def __init__(self, path: Path) -> None:
        self.path, self.text, self._offset = path, "", 0

    def read(self) -> str:
        with open(self.path, errors="replace") as handle:
            handle.seek(self._offset)
            new = handle.read()
            self._offset = handle.tell()
        self.text += new
        return self.text


def _transition_key(state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> bytes:
    return b"|".join(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in (state, action, next_state))


def _stored(data_dir: Path, copy_dir: Path) -> list[bytes]:
    """The transitions on disk, read from a copy (the node may be writing)."""
    shutil.rmtree(copy_dir, ignore_errors=True)
    shutil.copytree(data_dir, copy_dir)
    with TransitionBuffer(copy_dir) as buffer:
        data = buffer.snapshot()
    return [_transition_key(*row) for row in zip(data.states, data.actions, data.next_states)]


def test_fuzz_model_node(tmp_path, ros_context, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.chdir(tmp_path)
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from std_msgs.msg import String

    from gn_ros.node_tools import LATCHED_QOS, STATE_QOS

    data_dir = tmp_path / "model_data"
    log_path = tmp_path / "model_node.log"
    process = start_node(
        "gn_model", "model_node", {"data_dir": str(data_dir), "train_every": 10**9, "flush_period": 0.2}, log_path
    )
    log = _Log(log_path)
    node = Node("model_fuzzer")
    diagnostics: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, 10)
    states_pub = node.create_publisher(RobotState, "gn_sim/state", _deep(STATE_QOS))  # no burst is dropped
    description_pub = node.create_publisher(String, "gn_sim/robot_description", LATCHED_QOS)
    save = node.create_client(Trigger, "gn_model/save")
    rng = np.random.default_rng(SEED + 1)
    valid_mjcf = Simulator(SimConfig()).mjcf
    ant_mjcf = Simulator(SimConfig(robot="ant")).mjcf
    trajectory = _valid_trajectory(ROBOT, 3, MODEL_VALID_STATES, 60)
    counts = {"valid": 0, "malformed": 0, "foreign": 0, "same_episode": 0, "descriptions": 0}
    started = time.monotonic()

    def call_save() -> Trigger.Response:
        assert process.poll() is None, f"model_node died\n{log.read()[-3000:]}"
        future = save.call_async(Trigger.Request())
        assert spin_until(node, future.done, 30.0), "gn_model/save does not answer"
        return future.result()

    def values() -> dict[str, str]:
        for message in reversed(diagnostics):
            for status in message.status:
                if status.hardware_id == "gn_model":
                    return {kv.key: kv.value for kv in status.values}
        return {}

    try:
        description_pub.publish(String(data=valid_mjcf))
        assert spin_until(node, lambda: "new gn model" in log.read(), 60.0), log.read()[-3000:]
        assert save.wait_for_service(timeout_sec=30.0)
        # every valid pair (a, b) is a transition; pairs with only malformed states between must be stored
        valid_pairs: set[bytes] = set()
        must_store: set[bytes] = set()
        broken = False  # since the previous valid state: a foreign state came between
        poisoned_episode = None  # a well-formed state with a key of this episode came: its pairs may be lost
        foreign_episode = None
        fuzz_end = len(trajectory) - MODEL_TAIL_STATES
        for index, msg in enumerate(trajectory):
            previous = trajectory[index - 1] if index else None
            if previous is not None and previous.episode == msg.episode and msg.step == previous.step + 1:
                key = _transition_key(
                    state_vector_from_msg(previous), np.asarray(msg.applied_action), state_vector_from_msg(msg)
                )
                valid_pairs.add(key)
                if not broken and poisoned_episode != msg.episode:
                    must_store.add(key)
            states_pub.publish(msg)
            counts["valid"] += 1
            broken = False
            if index >= fuzz_end - 1:
                continue
            following = trajectory[index + 1]
            # repeats first (then they repeat the state just sent), then a step ahead, then the others mixed
            draws = rng.random(int(rng.poisson(MODEL_GARBAGE_PER_STATE)))
            for draw in sorted(draws, key=lambda d: 0 if 0.88 <= d < 0.999 else 1 if d >= 0.999 else 2):
                if draw < 0.8:  # carrying the key that continues the trajectory
                    states_pub.publish(_malformed_state(following, rng))
                    counts["malformed"] += 1
                elif draw < 0.88:
                    episode = foreign_episode
                    while episode == foreign_episode:
                        episode = int(rng.integers(*FOREIGN_EPISODES))
                    foreign_episode = episode
                    states_pub.publish(_foreign_state(msg, rng, episode))
                    counts["foreign"] += 1
                    broken = True
                elif draw < 0.999:  # a repeat of the current key with other values, or a stale step: ignored
                    stale = _scramble(msg, rng)
                    if msg.step > 1 and rng.random() < 0.5:
                        stale.step = int(rng.integers(1, msg.step))
                    states_pub.publish(stale)
                    counts["same_episode"] += 1
                else:  # the trajectory's episode with a step far ahead: the rest of the episode may be lost
                    ahead = _scramble(msg, rng)
                    ahead.step, ahead.global_step = msg.step + int(rng.integers(2, 2**40)), _uint(rng, 64)
                    states_pub.publish(ahead)
                    counts["same_episode"] += 1
                    poisoned_episode = msg.episode
                    broken = True
            if rng.random() < 0.15:
                description_pub.publish(String(data=_random_description(rng, valid_mjcf, ant_mjcf)))
                counts["descriptions"] += 1
        description_pub.publish(String(data=valid_mjcf))

        # everything processed once the last valid transition is on disk (one publisher: in order)
        last_pair = _transition_key(
            state_vector_from_msg(trajectory[-2]),
            np.asarray(trajectory[-1].applied_action),
            state_vector_from_msg(trajectory[-1]),
        )
        assert trajectory[-1].step == trajectory[-2].step + 1
        copy_dir = tmp_path / "copy"

        def last_is_stored() -> bool:
            assert call_save().success
            return last_pair in _stored(data_dir, copy_dir)

        assert spin_until(node, last_is_stored, 60.0), log.read()[-3000:]
        # the node is alive: it still answers, and its diagnostics still come
        response = call_save()
        assert response.success, response.message
        diagnostics.clear()
        assert spin_until(node, lambda: bool(values()), 10.0), "no diagnostics after the fuzz"
        stored = _stored(data_dir, copy_dir)
        reported = values()
        assert process.poll() is None
    finally:
        elapsed = time.monotonic() - started
        node.destroy_node()
        code = stop_node(process)
    assert code == 0, exit_report("model_node", code, log.read())
    with TransitionBuffer(data_dir) as on_disk:
        assert len(on_disk) == len(stored)
    sent = sum(counts.values())
    refused = len(re.findall(r"ignored robot_description|does not match the loaded model", log.read()))
    print(
        f"\nmodel_node fuzz: {sent} messages sent ({counts}); {len(stored)} transitions stored of "
        f"{len(valid_pairs)} valid pairs ({len(must_store)} must be), ignored_states "
        f"{reported.get('ignored_states')}, {refused} descriptions refused; {elapsed:.1f} s"
    )
    assert len(set(stored)) == len(stored), "a transition was stored twice"
    assert set(stored) <= valid_pairs, f"{len(set(stored) - valid_pairs)} stored transitions are not valid ones"
    missing = must_store - set(stored)
    assert not missing, f"{len(missing)} valid transitions were lost although only malformed states came between"
    assert len(must_store) >= MODEL_TAIL_STATES and reported["dataset_size"] == str(len(stored))
    assert int(reported["ignored_states"]) > 0 and refused > 0
    assert counts["malformed"] >= 2000 and counts["foreign"] >= 150


# --- mpc_node ---------------------------------------------------------------------------------

MPC_ROUNDS = 300
"""Rounds of: one weights message (waited for in the log), states, fault statuses, maybe a description."""
MALFORMED_EPISODES = (3 * 10**9, 2**32)
"""Malformed states get episodes of this range, foreign ones lower: no action may carry one of these."""


def _small_model(robot: str, seed: int = 0):  # noqa: ANN202
    """A tiny MLP forward model of ``robot`` (cheap to send and to plan with)."""
    import torch

    from gn_model.config import MLPConfig
    from gn_model.model import ForwardModel
    from gn_model.presets import resolve_preset
    from gn_robot.topology import robot_topology

    config = dataclasses.replace(resolve_preset("mlp", None).model, mlp=MLPConfig(hidden=(16,)))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ForwardModel(config, robot_topology(robot))


def _crafted_payloads(valid: bytes) -> list[bytes]:
    """torch.save payloads that pass the format check but hold malformed fields."""
    import torch

    payload = torch.load(io.BytesIO(valid), weights_only=True)
    variants = [
        dict(payload, config=5),
        dict(payload, config={"features": 3}),
        dict(payload, config=dict(payload["config"], architecture="transformer")),
        dict(payload, structure=7),
        dict(payload, structure=dict(payload["structure"], joint_parent_nodes=[100] * 6)),
        dict(payload, structure=dict(payload["structure"], robot="ant")),
        {key: value for key, value in payload.items() if key != "state_dict"},
        dict(payload, state_dict={"x": torch.zeros(3)}),
        dict(payload, state_dict={k: v[..., :1] if v.dim() else v for k, v in payload["state_dict"].items()}),
        dict(payload, info=[1, 2]),
        [1, 2, 3],
        {"format": "gn_model/0"},
    ]
    blobs = []
    for variant in variants:
        buffer = io.BytesIO()
        torch.save(variant, buffer)
        blobs.append(buffer.getvalue())
    return blobs


def _random_weights(
    rng: np.random.Generator, version: int, blobs: dict[str, bytes], crafted: list[bytes]
) -> ModelWeights:
    msg = ModelWeights(version=version, architecture="mlp", robot=ROBOT, dataset_size=_uint(rng, 64))
    msg.train_loss, msg.validation_loss = _float(rng), _float(rng)
    valid = blobs["valid"]
    draw = rng.integers(9)
    if draw == 0:
        data = rng.integers(0, 256, int(rng.integers(0, 5000)), dtype=np.uint8).tobytes()
    elif draw == 1:
        data = valid[: int(rng.integers(0, len(valid)))]
    elif draw == 2:
        flipped = bytearray(valid)
        for index in rng.integers(0, len(flipped), int(rng.integers(1, 20))):
            flipped[index] ^= 1 << int(rng.integers(8))
        data = bytes(flipped)
    elif draw == 3:
        data = crafted[rng.integers(len(crafted))]
    elif draw == 4:
        data = valid
        msg.architecture = str(rng.choice(["gn", "", "MLP", _unicode(rng, 8)]))
    elif draw == 5:
        data = valid
        msg.robot = str(rng.choice(["ant", "", _unicode(rng, 8)]))
    elif draw == 6:
        data, msg.robot = blobs["ant"], "ant"
    elif draw == 7:
        data = blobs["nan"]  # well formed, but its weights are NaN: plans on it must still give valid actions
    else:
        data = valid
    msg.data = array.array("B", data)
    return msg


def _random_faults(rng: np.random.Generator, joints: tuple[str, ...], bodies: tuple[str, ...]) -> FaultStatus:
    from geometry_msgs.msg import Wrench

    msg = FaultStatus()
    msg.header.stamp.sec = int(rng.integers(0, 2**31))
    count = int(rng.choice([0, len(joints), len(joints), 1, 50]))
    msg.joint_names = [_name(rng, joints) for _ in range(count)]
    msg.joint_strengths = [_float(rng, 0.0, 1.0) for _ in range(int(rng.choice([count, count, 0, 3])))]
    perturbed = int(rng.integers(0, 4))
    msg.perturbed_bodies = [_name(rng, bodies) for _ in range(perturbed)]
    wrenches = []
    for _ in range(int(rng.choice([perturbed, perturbed, 0, 5]))):
        wrench = Wrench()
        wrench.force.x, wrench.force.z, wrench.torque.y = _float(rng, -50, 50), _float(rng, -50, 50), _float(rng)
        wrenches.append(wrench)
    msg.wrenches = wrenches
    msg.remaining_seconds = [_float(rng, -1.0, 1.0) for _ in range(int(rng.choice([perturbed, perturbed, 1])))]
    msg.terrain = _name(rng, ("flat", "blocks"))
    msg.terrain_seed = _uint(rng, 32)
    msg.global_step = _uint(rng, 64)
    msg.scheduled = [_unicode(rng, 10) for _ in range(int(rng.integers(0, 3)))]
    return msg


@pytest.mark.parametrize("model", ["learned", "oracle"])
def test_fuzz_mpc_node(tmp_path, ros_context, monkeypatch, model: str) -> None:  # noqa: ANN001
    monkeypatch.chdir(tmp_path)
    import torch
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from std_msgs.msg import String

    from gn_model.serialisation import model_to_bytes
    from gn_ros.node_tools import ACTION_QOS, LATCHED_QOS, STATE_QOS

    log_path = tmp_path / "mpc_node.log"
    process = start_node(
        "gn_mpc",
        "mpc_node",
        {"model": model, "planner": "cem", "candidates": 16, "horizon": 3, "iterations": 1, "seed": 1},
        log_path,
    )
    log = _Log(log_path)
    node = Node("mpc_fuzzer")
    actions: list[Action] = []
    diagnostics: list[DiagnosticArray] = []
    node.create_subscription(Action, "gn_sim/action", actions.append, _deep(ACTION_QOS))  # keep every action
    node.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, 10)
    states_pub = node.create_publisher(RobotState, "gn_sim/state", STATE_QOS)
    weights_pub = node.create_publisher(ModelWeights, "gn_model/weights", LATCHED_QOS)
    description_pub = node.create_publisher(String, "gn_sim/robot_description", LATCHED_QOS)
    faults_pub = node.create_publisher(FaultStatus, "gn_sim/faults", LATCHED_QOS)
    rng = np.random.default_rng(SEED + 2)

    sim = Simulator(SimConfig())
    valid_mjcf, ant_mjcf = sim.mjcf, Simulator(SimConfig(robot="ant")).mjcf
    joints, bodies = sim.topology.joint_names, sim.topology.body_names
    trajectory = _valid_trajectory(ROBOT, 5, 400, 1000)
    ant_states = _valid_trajectory("ant", 5, 20, 1000)
    nan_model = _small_model(ROBOT, seed=2)
    with torch.no_grad():
        for parameter in nan_model.parameters():
            parameter.fill_(math.nan)
    blobs = {
        "valid": model_to_bytes(_small_model(ROBOT)),
        "ant": model_to_bytes(_small_model("ant")),
        "nan": model_to_bytes(nan_model),
    }
    crafted = _crafted_payloads(blobs["valid"])
    counts = {"states": 0, "weights": 0, "faults": 0, "descriptions": 0}
    report: dict[str, str] = {}
    started = time.monotonic()

    def values() -> dict[str, str]:
        for message in reversed(diagnostics):
            for status in message.status:
                if status.hardware_id == "gn_mpc":
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def answered(state: RobotState, timeout: float = 20.0) -> Action:
        """Send ``state`` (again every 0.5 s: a burst may have dropped it) until an action answers it."""
        sent_at = [-math.inf]

        def done() -> bool:
            if any((a.episode, a.step) == (state.episode, state.step) for a in actions):
                return True
            if time.monotonic() - sent_at[0] > 0.5:
                states_pub.publish(state)
                sent_at[0] = time.monotonic()
            return False

        assert spin_until(node, done, timeout), f"no action for {state.episode}/{state.step}\n{log.read()[-3000:]}"
        return next(a for a in actions if (a.episode, a.step) == (state.episode, state.step))

    try:
        description_pub.publish(String(data=valid_mjcf))
        answered(trajectory[0], 60.0)  # the node is up and has the world
        version = 0
        for round_index in range(MPC_ROUNDS):
            version += 1
            weights_pub.publish(_random_weights(rng, version, blobs, crafted))
            counts["weights"] += 1
            for _ in range(int(rng.integers(3, 15))):
                template = trajectory[int(rng.integers(len(trajectory)))]
                draw = rng.random()
                if draw < 0.6:  # under keys of their own: no action may answer them
                    msg = _malformed_state(template, rng, action=False)
                    msg.episode = int(rng.integers(*MALFORMED_EPISODES))
                elif draw < 0.8:
                    msg = _foreign_state(template, rng, int(rng.integers(0, MALFORMED_EPISODES[0])))
                elif draw < 0.9:
                    msg = ant_states[int(rng.integers(len(ant_states)))]
                else:
                    msg = template
                states_pub.publish(msg)
                counts["states"] += 1
            for _ in range(int(rng.integers(1, 4))):
                faults_pub.publish(_random_faults(rng, joints, bodies))
                counts["faults"] += 1
            if rng.random() < 0.3:
                description_pub.publish(String(data=_random_description(rng, valid_mjcf, ant_mjcf)))
                counts["descriptions"] += 1
            # one weights message at a time: wait until the node has taken this one (or refused it)
            pattern = re.compile(rf"weights v{version}[ :]")
            assert spin_until(
                node, lambda pattern=pattern: pattern.search(log.read()) or process.poll() is not None, 30.0
            ), f"weights v{version} not handled\n{log.read()[-3000:]}"
            assert process.poll() is None, f"mpc_node died\n{log.read()[-3000:]}"
            if round_index % 50 == 49:
                # valid descriptions and states get valid actions again
                description_pub.publish(String(data=valid_mjcf))
                answered(_scramble_key(trajectory[int(rng.integers(len(trajectory)))], rng))

        # after the fuzz: the valid world, no faults, valid weights; then a valid state gets a valid action
        description_pub.publish(String(data=valid_mjcf))
        faults_pub.publish(faults_to_msg(sim.faults, 0.0))
        answered(_scramble_key(trajectory[10], rng))  # the world is the half-cheetah's again
        version += 1
        weights_pub.publish(
            ModelWeights(version=version, architecture="mlp", robot=ROBOT, data=array.array("B", blobs["valid"]))
        )
        assert spin_until(node, lambda: f"weights v{version} (" in log.read(), 30.0), log.read()[-3000:]
        final = _scramble_key(trajectory[20], rng)
        action = answered(final)
        assert len(action.action) == len(joints)
        assert np.all(np.isfinite(action.action)) and np.all(np.abs(action.action) <= 1.0)
        diagnostics.clear()

        def reports() -> bool:  # planned (learned: on the final weights; oracle: on MuJoCo)
            report = values()
            return report.get("mode") == "mpc" and report.get("weights_version") == str(version)

        assert spin_until(node, reports, 10.0), values()
        report = values()
        assert process.poll() is None
    finally:
        elapsed = time.monotonic() - started
        node.destroy_node()
        code = stop_node(process)
    text = log.read()
    refused = {
        "weights": len(re.findall(r"ignored weights v", text)),
        "descriptions": len(re.findall(r"ignored robot_description", text)),
        "faults": len(re.findall(r"oracle ignored faults", text)),
    }
    print(
        f"\nmpc_node fuzz ({model}): {sum(counts.values())} messages sent ({counts}); refused {refused}; "
        f"{len(actions)} actions sent, {report.get('states_answered')} states answered; {elapsed:.1f} s"
    )
    assert code == 0, exit_report("mpc_node", code, text)
    assert all(len(a.action) in (len(joints), 8) for a in actions), "an action of the wrong size"
    answered_malformed = [a for a in actions if a.episode >= MALFORMED_EPISODES[0]]
    assert not answered_malformed, f"{len(answered_malformed)} malformed states were answered"
    assert all(np.all(np.isfinite(a.action)) and np.all(np.abs(a.action) <= 1.0) for a in actions), (
        "an action outside the control range"
    )
    assert refused["weights"] > 0 and refused["descriptions"] > 0 and "planning failed" not in text
    assert model == "learned" or refused["faults"] > 0
    assert counts["states"] >= 2000


def _scramble_key(msg: RobotState, rng: np.random.Generator) -> RobotState:
    """``msg`` under a key no state had before (so that the node plans afresh)."""
    msg = copy.deepcopy(msg)
    msg.episode, msg.step = int(rng.integers(10**6, 2**31)), int(rng.integers(1, 2**40))
    return msg


def test_mpc_node_without_a_world_answers_only_states_of_a_known_robot(tmp_path, ros_context, monkeypatch) -> None:  # noqa: ANN001
    """Before any ``robot_description`` the controller still checks a state against the graph of the robot it
    names: the fuzz test once saw an action sized by a malformed state's joint names in that window."""
    monkeypatch.chdir(tmp_path)
    from rclpy.node import Node

    from gn_ros.node_tools import ACTION_QOS, STATE_QOS

    log_path = tmp_path / "mpc_node.log"
    process = start_node("gn_mpc", "mpc_node", {"candidates": 16, "horizon": 3, "seed": 1}, log_path)
    node = Node("mpc_no_world")
    actions: list[Action] = []
    node.create_subscription(Action, "gn_sim/action", actions.append, _deep(ACTION_QOS))
    states_pub = node.create_publisher(RobotState, "gn_sim/state", STATE_QOS)
    valid = _valid_trajectory(ROBOT, 3, 5, 1000)
    ant = _valid_trajectory("ant", 3, 2, 1000)[1]
    unknown = copy.deepcopy(valid[1])
    unknown.robot, unknown.episode = "hexapod", 9001
    extra_joint = copy.deepcopy(valid[2])
    extra_joint.episode = 9002
    extra_joint.joint_names = [*extra_joint.joint_names, "tail"]
    extra_joint.joint_positions = [*extra_joint.joint_positions, 0.0]
    extra_joint.joint_velocities = [*extra_joint.joint_velocities, 0.0]
    try:
        pending = {(s.episode, s.step): s for s in (valid[3], ant)}
        # One state per spin: the node plans only the newest state it holds, so a burst would let the valid
        # states overwrite the bad ones before they are ever checked (seen in CI).
        rounds = itertools.cycle((unknown, extra_joint, *pending.values()))

        def answered_and_refused() -> bool:
            states_pub.publish(next(rounds))
            answered = all(any((a.episode, a.step) == key for a in actions) for key in pending)
            return answered and "refused state 900" in log_path.read_text()

        assert spin_until(node, answered_and_refused, 60.0), log_path.read_text()[-3000:]
        spin_until(node, lambda: False, 1.0)  # take what is still in flight
    finally:
        node.destroy_node()
        code = stop_node(process)
    assert code == 0, exit_report("mpc_node", code, log_path.read_text())
    sizes = {(a.episode, a.step): len(a.action) for a in actions}
    assert sizes[(valid[3].episode, valid[3].step)] == 6 and sizes[(ant.episode, ant.step)] == 8
    assert not [a for a in actions if a.episode in (9001, 9002)], "a state of no known robot graph was answered"
    text = log_path.read_text()
    assert "refused state 900" in text  # said so (the warnings are throttled: one may stand for both)

"""The stack survives its own faults: SIGKILL of each process mid-run, and mismatched input.

Real executables over real DDS, killed with SIGKILL (no chance to clean up):
- the model node, under the launcher with ``respawn``: the controller keeps planning on the last
  weights, the respawned node resumes its buffer and version and loses at most about a second;
- the controller (lockstep): the simulator waits, re-publishing its state; a new controller picks
  the waiting state up and the run goes on;
- the simulator: the model node and the controller stay up and carry on with a new simulator, and
  the model never pairs states of the two into a transition;
- the recorder: the bag written so far is still analysed (up to its last flushed chunk);
- weights for another robot, or whose message misstates the architecture: refused, nothing changes.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import REPO, Probe, spin_until, start_node, stop_node
from std_srvs.srv import Trigger

from gn_model.buffer import TransitionBuffer
from gn_model.presets import build_model
from gn_model.serialisation import model_to_bytes
from gn_robot.topology import robot_topology
from gn_ros.messages import state_vector_from_msg

FAST_MPC = {"planner": "random_shooting", "candidates": 20, "horizon": 3, "model": "learned"}


def kill(process: subprocess.Popen) -> None:
    """SIGKILL the whole process group and reap it."""
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(10)


class StateLog:
    """Every state the probe receives, with its receive time (monotonic s)."""

    def __init__(self, probe) -> None:  # noqa: ANN001
        from gn_interfaces.msg import RobotState
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.received: list[tuple[float, object]] = []
        # deep, like the model node's: this Python callback must not lose states of a fast lockstep run
        deep = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        probe.create_subscription(RobotState, "gn_sim/state", self.on_state, deep)

    def on_state(self, msg) -> None:  # noqa: ANN001
        self.received.append((time.monotonic(), msg))

    @property
    def global_step(self) -> int:
        return int(self.received[-1][1].global_step) if self.received else -1

    def steps_until(self, moment: float) -> int:
        """The simulator's global step as received before ``moment``: every control step ends one
        transition, so the transitions a node had then (a lagging probe may miss some states, never steps)."""
        return max((int(m.global_step) for t, m in self.received if t <= moment), default=0)


class DatasetSizes:
    """The model node's ``dataset_size`` diagnostics with their receive times (monotonic s)."""

    def __init__(self, probe) -> None:  # noqa: ANN001
        from diagnostic_msgs.msg import DiagnosticArray

        self.reports: list[tuple[float, int]] = []
        probe.create_subscription(DiagnosticArray, "diagnostics", self.on_diagnostics, 10)

    def on_diagnostics(self, msg) -> None:  # noqa: ANN001
        for status in msg.status:
            if status.hardware_id == "gn_model":
                values = {kv.key: kv.value for kv in status.values}
                self.reports.append((time.monotonic(), int(values["dataset_size"])))


def test_sigkill_of_the_model_node_respawns_and_resumes(tmp_path: Path, ros_context) -> None:  # noqa: ANN001
    from gn_tools.launcher import Launcher, node_specs
    from gn_tools.runconfig import RunConfig

    data_dir = tmp_path / "model"
    config = RunConfig(
        params={
            "gn_sim": {"episode_steps": 200, "action_timeout": 0.2},
            "gn_model": {"architecture": "mlp", "data_dir": str(data_dir), "train_every": 150, "epochs_per_update": 2},
            "gn_mpc": FAST_MPC,
        },
        respawn=("gn_model",),
        respawn_delay=0.5,
        stop_timeout=5.0,
    )
    probe = Probe("chaos_model_probe")
    states = StateLog(probe)
    with Launcher(tmp_path / "run", stop_timeout=5.0) as launcher:
        for spec in node_specs(config, tmp_path / "run"):
            launcher.start(spec)

        def watch(condition, timeout: float) -> bool:  # noqa: ANN001
            return spin_until(probe, lambda: launcher.poll() is None and condition(), timeout)

        mpc_version = lambda: int(probe.diagnostic_values("gn_mpc").get("weights_version", 0))  # noqa: E731
        # (the probe's own latched subscription may match later than the controller's under load)
        assert watch(lambda: mpc_version() >= 1 and states.global_step >= 400 and bool(probe.weights), 180.0), (
            "no weights reached the mpc and the probe"
        )
        version_before = max(w.version for w in probe.weights)
        model = next(r for r in launcher.processes if r.spec.name == "gn_model")
        # the node's own count of what it had received, once a second (diagnostics), with receive times
        sizes = DatasetSizes(probe)
        # a report received more than a second before the kill (reports queued while the probe was busy
        # arrive together: three of them are not enough)
        assert watch(lambda: len(sizes.reports) >= 3 and sizes.reports[0][0] <= time.monotonic() - 1.5, 30.0)
        killed_at, step_at_kill = time.monotonic(), states.global_step
        os.killpg(model.process.pid, signal.SIGKILL)
        # the controller plans on the last weights while the model node is gone: the run goes on
        assert watch(lambda: states.global_step >= step_at_kill + 40, 60.0), "the run stopped with the model node"
        assert mpc_version() >= 1 and probe.diagnostic_values("gn_mpc").get("mode") == "mpc"
        assert watch(lambda: launcher.respawns["gn_model"] == 1, 30.0), "the model node was not respawned"
        log = tmp_path / "run" / "gn_model.log"

        def resumed() -> re.Match | None:
            after = log.read_text().split("respawn 1:")[-1]
            return re.search(r"buffer \S+: (\d+) transitions loaded", after) and re.search(
                r"resuming from \S+ \(version (\d+)\)", after
            )

        assert watch(lambda: resumed() is not None, 60.0), log.read_text()[-2000:]
        after = log.read_text().split("respawn 1:")[-1]
        loaded = int(re.search(r"buffer \S+: (\d+) transitions loaded", after).group(1))
        resumed_version = int(re.search(r"resuming from \S+ \(version (\d+)\)", after).group(1))
        assert resumed_version >= version_before
        # at most about a second of what it had received is lost (flush_period 0.5 s): everything it
        # reported a second before the kill was on disk. (States still queued in DDS for a node that
        # lags behind a fast lockstep run are lost with it; the note reports that lag.)
        reported = max(size for moment, size in sizes.reports if moment <= killed_at - 1.0)
        assert reported <= loaded, (reported, loaded, sizes.reports[-3:])  # (the probe may lag: no upper bound)
        print(f"model node: {loaded} transitions resumed of {step_at_kill} steps at the kill ({reported} reported)")
        # and it keeps collecting: its dataset grows past what it loaded
        probe.diagnostics.clear()
        assert watch(lambda: int(probe.diagnostic_values("gn_model").get("dataset_size", 0)) > loaded, 60.0)
    probe.destroy_node()


def test_sigkill_of_the_controller_and_the_simulator(tmp_path: Path, ros_context) -> None:  # noqa: ANN001
    data_dir = tmp_path / "model"
    model = start_node(
        "gn_model",
        "model_node",
        {"architecture": "mlp", "data_dir": str(data_dir), "train_every": 10**6},
        tmp_path / "model.log",
    )
    first_sim = start_node("gn_sim", "sim_node", {"seed": 1, "action_timeout": 0.2}, tmp_path / "sim1.log")
    controller = start_node("gn_mpc", "mpc_node", FAST_MPC, tmp_path / "mpc1.log")
    probe = Probe("chaos_probe")
    states = StateLog(probe)
    second_sim = new_controller = None
    try:
        assert spin_until(probe, lambda: states.global_step >= 60, 60.0), "the first run did not start"
        # --- the controller dies: the lockstep simulator waits and re-publishes its state ---
        kill(controller)  # (an action already on its way may still take one step)

        def republishing() -> bool:
            last = [m for _, m in states.received[-4:]]
            return len(last) == 4 and len({(m.episode, m.step, m.global_step) for m in last}) == 1

        assert spin_until(probe, republishing, 30.0), "the simulator did not wait"
        waiting, count = states.global_step, len(states.received)
        assert spin_until(probe, lambda: len(states.received) >= count + 4, 30.0)  # re-published, not stepped
        assert {m.global_step for _, m in states.received[count:]} == {waiting}
        new_controller = start_node("gn_mpc", "mpc_node", FAST_MPC, tmp_path / "mpc2.log")
        assert spin_until(probe, lambda: states.global_step >= waiting + 40, 60.0), "a new controller did not go on"
        # --- the simulator dies: the model node and the controller stay up ---
        kill(first_sim)
        assert spin_until(probe, lambda: quiet_for(states, 1.0), 30.0)  # every queued state of it arrived
        first_run = [m for _, m in states.received]
        assert model.poll() is None and new_controller.poll() is None  # both outlive the simulator
        count = len(states.received)
        second_sim = start_node("gn_sim", "sim_node", {"seed": 7, "action_timeout": 0.2}, tmp_path / "sim2.log")
        # The probe and the model node both match the new simulator by discovery, late on a loaded machine,
        # and miss what it published before: let it run until both hold far more of it than the check needs.
        assert spin_until(probe, lambda: len(states.received) >= count + 100 and states.global_step >= 100, 60.0)
        second_run = [m for _, m in states.received[count:]]
        # the model node pairs the new simulator's states too (it may lag behind a fast lockstep run)
        sizes = DatasetSizes(probe)
        first_steps = first_run[-1].global_step
        assert spin_until(probe, lambda: bool(sizes.reports) and sizes.reports[-1][1] >= first_steps + 60, 60.0)
        # a new simulator counts afresh (the probe may match it late): 1000-step episodes from global step 0
        assert all(m.global_step == 1000 * m.episode + m.step for m in second_run)
        assert probe.call(Trigger, "gn_model/save", Trigger.Request()).success
        stop_node(second_sim)  # no more states: everything the probe will get of this run is in
        assert spin_until(probe, lambda: quiet_for(states, 1.0), 30.0)
        second_run = [m for _, m in states.received[count:]]
        with TransitionBuffer(data_dir) as buffer:
            data = buffer.snapshot()
        runs = {}
        for label, messages in (("first", first_run), ("second", second_run)):
            for msg in messages:
                runs[state_vector_from_msg(msg).tobytes()] = label
        assert len(data.states) > 100
        # The probe, a Python subscriber, misses states of a fast lockstep run (the publisher keeps 100):
        # transitions with a state it did not see are unknown; every known one is from one simulator.
        labelled = [(runs.get(a.tobytes()), runs.get(b.tobytes())) for a, b in zip(data.states, data.next_states)]
        known = [(before, after) for before, after in labelled if before is not None and after is not None]
        crossing = [
            (int(e), int(k), before, after)
            for (before, after), e, k in zip(labelled, data.episodes, data.steps)
            if before is not None and after is not None and before != after
        ]
        assert not crossing, f"transitions pair states of two simulators: {crossing[:5]}"
        assert sum(before == "first" for before, _ in known) >= 20 and sum(b == "second" for b, _ in known) >= 20
    finally:
        probe.destroy_node()
        for process in (model, first_sim, controller, second_sim, new_controller):
            if process is not None:
                stop_node(process)


def quiet_for(states: StateLog, seconds: float) -> bool:
    """No state received for ``seconds`` (the queue of a dead publisher is drained)."""
    return bool(states.received) and time.monotonic() - states.received[-1][0] >= seconds


def test_sigkill_of_the_recorder_leaves_an_analysable_bag(tmp_path: Path, ros_context) -> None:  # noqa: ANN001
    from gn_tools.analysis import read_bag

    sim = start_node("gn_sim", "sim_node", {"action_timeout": 0.2}, tmp_path / "sim.log")
    bag = tmp_path / "bag"
    env = {**os.environ, "PYTHONPATH": f"{REPO / 'tools'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    recorder = subprocess.Popen(
        [sys.executable, "-m", "gn_tools.recorder", "--output", str(bag), "--progress-period", "0"],
        env=env,
        stdout=open(tmp_path / "recorder.log", "w"),  # noqa: SIM115
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    probe = Probe("chaos_recorder_probe")
    states = StateLog(probe)
    controller = None
    try:
        assert spin_until(probe, lambda: recorder_has_subscribed(probe), 30.0), "the recorder never subscribed"
        controller = start_node("gn_mpc", "mpc_node", FAST_MPC, tmp_path / "mpc.log")
        # The recorder's first state is whenever its subscription matched the simulator (discovery under
        # load: seconds); read from the open bag. Go on until more than a flush period of stepped states
        # after that lies before the kill.
        first_recorded = FirstRecorded(bag)
        def enough() -> bool:
            first = first_recorded()
            return first is not None and states.steps_until(time.monotonic() - 2.0) > first + 100

        assert spin_until(probe, enough, 120.0), "the recorder wrote no stepped state"
        killed_at = time.monotonic()
        kill(recorder)
        assert not (bag / "metadata.yaml").exists()  # it never closed the bag
        data = read_bag(bag)
        assert data.warnings and "was not closed" in data.warnings[0]
        recorded = {s.global_step for s in data.states if s.step >= 1}
        # every state it had received up to a flush period (1 s) before the kill is on disk
        expected = set(range(min(recorded), states.steps_until(killed_at - 1.5) + 1))
        assert len(expected) > 100 and not expected - recorded, sorted(expected - recorded)[:20]
    finally:
        probe.destroy_node()
        for process in (sim, controller):
            if process is not None:
                stop_node(process)
        if recorder.poll() is None:
            kill(recorder)


class FirstRecorded:
    """The global step of the first stepped state in a bag that is still being written (None: none yet);
    read at most every 0.5 s."""

    def __init__(self, bag: Path) -> None:
        self.bag, self.first, self.read_at = bag, None, -math.inf

    def __call__(self) -> int | None:
        from gn_tools.analysis import read_bag

        if self.first is None and time.monotonic() - self.read_at >= 0.5 and self.bag.exists():
            self.read_at = time.monotonic()
            try:
                stepped = [s.global_step for s in read_bag(self.bag).states if s.step >= 1]
            except Exception:  # noqa: BLE001 (a bag with no complete chunk yet)
                stepped = []
            self.first = min(stepped) if stepped else None
        return self.first


def recorder_has_subscribed(probe) -> bool:  # noqa: ANN001
    return probe.count_subscribers("gn_sim/state") >= 2  # the probe's own and the recorder's


def test_weights_for_another_robot_or_architecture_are_refused(tmp_path: Path, ros_context) -> None:  # noqa: ANN001
    from gn_interfaces.msg import ModelWeights

    from gn_ros.node_tools import LATCHED_QOS

    sim = start_node("gn_sim", "sim_node", {"action_timeout": 0.2}, tmp_path / "sim.log")
    controller = start_node("gn_mpc", "mpc_node", FAST_MPC, tmp_path / "mpc.log")
    probe = Probe("chaos_weights_probe")
    publisher = probe.create_publisher(ModelWeights, "gn_model/weights", LATCHED_QOS)
    try:
        assert spin_until(probe, lambda: probe.diagnostic_values("gn_mpc").get("states_answered", "0") != "0", 60.0)
        ant = build_model("mlp", None, robot_topology("ant"), seed=0)
        cheetah = build_model("mlp", None, robot_topology("half_cheetah"), seed=0)
        log = tmp_path / "mpc.log"
        assert spin_until(probe, lambda: publisher.get_subscription_count() >= 1, 30.0)
        for version, (model, architecture, robot) in enumerate(
            ((ant, "mlp", "ant"), (cheetah, "gn", "half_cheetah")), start=1
        ):
            message = ModelWeights(version=version, architecture=architecture, robot=robot)
            message.data = list(model_to_bytes(model))
            publisher.publish(message)
            # one at a time: a latched depth-1 writer replaces a message the reader has not taken yet
            assert spin_until(probe, lambda v=version: log.read_text().count("ignored weights") >= v, 30.0), (
                log.read_text()
            )
        text = log.read_text()
        assert "not the simulated 'half_cheetah'" in text and "says 'gn' for 'half_cheetah' but holds a 'mlp'" in text
        probe.diagnostics.clear()
        assert spin_until(probe, lambda: bool(probe.diagnostic_values("gn_mpc")), 30.0)
        values = probe.diagnostic_values("gn_mpc")
        assert values["weights_version"] == "0" and values["mode"] == "random"  # nothing changed
        assert controller.poll() is None and sim.poll() is None
        np.testing.assert_array_less(np.abs(probe.latest().applied_action), 1.0 + 1e-12)
    finally:
        probe.destroy_node()
        stop_node(controller)
        stop_node(sim)


@pytest.fixture(autouse=True)
def _skip_without_build() -> None:
    if not (REPO / "ros2_ws/install/gn_sim/lib/gn_sim/sim_node").exists():
        pytest.skip("the workspace is not built")

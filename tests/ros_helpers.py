"""Helpers for tests that start the installed executables and talk to them over real DDS.

Every test process picks its own ROS_DOMAIN_ID (discovery stays on loopback) so that parallel
runs and the user's own nodes never see each other; each test module then gets a domain of its own
(``tests/conftest.py``), so that what one module's SIGKILLed nodes leave behind in DDS (their shared
memory ports, their discovery entries until the lease runs out) is never on the next module's domain.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"


def isolated_domain_id(module_index: int = 0) -> int:
    """A domain id of this test process and module (1..100 are used by env.sh; tests use 101..200)."""
    return 101 + (os.getpid() + 37 * module_index) % 100


def configure_ros_environment(module_index: int = 0) -> int:
    """Set LOCALHOST discovery and this process's (and module's) domain; call before ``rclpy.init``."""
    domain = isolated_domain_id(module_index)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    return domain


def executable(package: str, name: str) -> Path:
    path = INSTALL / package / "lib" / package / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is not built: run scripts/setup")
    return path


def start_node(
    package: str, name: str, parameters: dict[str, object] | None = None, log_path: Path | None = None
) -> subprocess.Popen:
    """Start an installed executable with ``-p name:=value`` parameters in its own process group."""
    command = [str(executable(package, name)), "--ros-args"]
    for key, value in (parameters or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        command += ["-p", f"{key}:={value}"]
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    # A crash, or the SIGABRT that stop_node sends a node that will not stop, prints every thread's
    # Python stack into the log: a rare failure in CI then says where the node was.
    env["PYTHONFAULTHANDLER"] = "1"
    output = open(log_path, "w") if log_path else subprocess.DEVNULL  # noqa: SIM115 (closed by the OS at exit)
    return subprocess.Popen(command, env=env, stdout=output, stderr=subprocess.STDOUT, start_new_session=True)


def stop_node(process: subprocess.Popen, timeout: float = 10.0, sig: int = signal.SIGTERM) -> int:
    """Signal the process group and wait. Returns the exit code.

    A node still running after ``timeout`` gets SIGABRT (its fault handler prints every thread's stack
    to its log, see :func:`start_node`), then SIGKILL; it then exits with ``-SIGABRT`` or ``-SIGKILL``.
    """
    if process.poll() is None:
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            pass
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            for escalation, grace in ((signal.SIGABRT, 5.0), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(process.pid, escalation)
                    process.wait(grace)
                    break
                except ProcessLookupError:
                    break
                except subprocess.TimeoutExpired:
                    continue
    return process.returncode


def exit_report(name: str, code: int | None, log: str, tail: int = 3000) -> str:
    """An assertion message for a node that did not exit cleanly: how it ended, then its log's tail."""
    if code is None:
        how = "did not exit"
    elif code < 0:
        how = f"was ended by {signal.Signals(-code).name}"
        if -code in (signal.SIGABRT, signal.SIGKILL):
            how += " (it had not stopped within the timeout of stop_node, or it aborted)"
    else:
        how = f"exited with status {code}"
    return f"{name} {how}; the last {tail} characters of its log:\n{log[-tail:]}"


def bag_messages(bag: Path) -> dict[str, list]:
    """Every message of a rosbag2 bag, deserialised from the definitions stored in it, by topic."""
    from rosbags.highlevel import AnyReader

    messages: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return messages


def spin_until(node, condition: Callable[[], bool], timeout: float, executor=None) -> bool:  # noqa: ANN001
    """Spin ``node`` until ``condition()`` holds or ``timeout`` seconds pass."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if executor is not None:
            executor.spin_once(timeout_sec=0.05)
        else:
            rclpy.spin_once(node, timeout_sec=0.05)
    return condition()


def _make_probe_class():  # noqa: ANN202 (rclpy is imported only by tests that use it)
    from diagnostic_msgs.msg import DiagnosticArray
    from gn_interfaces.msg import Action, FaultStatus, ModelWeights, RobotState
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from gn_ros.node_tools import ACTION_QOS, CLOCK_QOS, EVERY_STATUS_QOS, LATCHED_QOS, STATE_QOS

    class Probe(Node):
        """Subscribes to every topic of the stack, keeps what arrives, publishes actions, calls services."""

        def __init__(self, name: str = "probe") -> None:
            super().__init__(name)
            self.states: list[RobotState] = []
            self.descriptions: list[str] = []
            self.faults: list[FaultStatus] = []
            self.diagnostics: list[DiagnosticArray] = []
            self.joint_states: list[JointState] = []
            self.clocks: list[Clock] = []
            self.weights: list[ModelWeights] = []
            self.actions: list[Action] = []
            self.create_subscription(RobotState, "gn_sim/state", self.states.append, STATE_QOS)
            self.create_subscription(
                String, "gn_sim/robot_description", lambda m: self.descriptions.append(m.data), LATCHED_QOS
            )
            # deeper than the publisher's 1: several statuses of one step must all arrive
            self.create_subscription(FaultStatus, "gn_sim/faults", self.faults.append, EVERY_STATUS_QOS)
            self.create_subscription(DiagnosticArray, "diagnostics", self.diagnostics.append, 10)
            self.create_subscription(JointState, "joint_states", self.joint_states.append, qos_profile_sensor_data)
            self.create_subscription(Clock, "clock", self.clocks.append, CLOCK_QOS)
            self.create_subscription(ModelWeights, "gn_model/weights", self.weights.append, LATCHED_QOS)
            self.create_subscription(Action, "gn_sim/action", self.actions.append, ACTION_QOS)
            self.action_pub = self.create_publisher(Action, "gn_sim/action", ACTION_QOS)

        def call(self, service_type, name: str, request, timeout: float = 10.0):  # noqa: ANN001, ANN201
            client = self.create_client(service_type, name)
            assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
            future = client.call_async(request)
            assert spin_until(self, future.done, timeout), f"no response from {name}"
            self.destroy_client(client)
            return future.result()

        def latest(self) -> RobotState:
            return self.states[-1]

        def act(self, action, state: RobotState | None = None) -> None:  # noqa: ANN001
            state = state or self.latest()
            self.action_pub.publish(Action(episode=state.episode, step=state.step, action=[float(a) for a in action]))

        def step(self, action, timeout: float = 30.0) -> RobotState:  # noqa: ANN001 (generous: a loaded machine)
            """Answer the latest state and wait for the next distinct one."""
            current = self.latest()
            self.act(action, current)
            key = (current.episode, current.step)
            assert spin_until(self, lambda: (self.latest().episode, self.latest().step) != key, timeout), "no step"
            return self.latest()

        def diagnostic_values(self, node_name: str) -> dict[str, str]:
            """The newest diagnostics values published by the node called ``node_name``."""
            for array in reversed(self.diagnostics):
                for status in array.status:
                    if status.hardware_id == node_name:
                        return {kv.key: kv.value for kv in status.values}
            return {}

    return Probe


def __getattr__(name: str):  # noqa: ANN202 (lazy: Probe needs rclpy)
    if name == "Probe":
        return _make_probe_class()
    raise AttributeError(name)

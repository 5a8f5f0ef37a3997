"""Small ROS helpers shared by the three nodes (this module needs rclpy; it is not core).

- :func:`declare_config`: declare one read-only ROS parameter per field of a frozen config
  dataclass, with the field's docstring as description and optional ranges/choices, then build
  the config from the values (the dataclass validates itself).
- :func:`diagnostics`: one DiagnosticArray about a node.
- QoS profiles of the contract, built from :data:`gn_ros.topics.TOPICS`.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import sys
import textwrap
from collections.abc import Callable
from typing import Any, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from gn_ros.topics import ACTION_TOPIC, DIAGNOSTICS_TOPIC, FAULTS_TOPIC, PATH_TOPIC, SCENE_TOPIC, STATE_TOPIC, TOPICS

ConfigT = TypeVar("ConfigT")


def qos_of(topic: str) -> QoSProfile:
    """The QoS profile the contract gives the publisher of ``topic`` (:data:`gn_ros.topics.TOPICS`)."""
    info = TOPICS[topic]
    return QoSProfile(
        depth=info.depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if info.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if info.transient_local else DurabilityPolicy.VOLATILE,
    )


STATE_QOS = qos_of(STATE_TOPIC)
ACTION_QOS = qos_of(ACTION_TOPIC)
LATCHED_QOS = qos_of(FAULTS_TOPIC)  # every latched topic of the contract: reliable, transient local, depth 1
CLOCK_QOS = qos_of("clock")
DIAGNOSTICS_QOS = qos_of(DIAGNOSTICS_TOPIC)
SCENE_QOS = qos_of(SCENE_TOPIC)
PATH_QOS = qos_of(PATH_TOPIC)
EVERY_STATUS_QOS = QoSProfile(
    depth=100,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""For a subscriber of a latched topic that must see every message (the recorder, tests): the
publisher keeps one for late joiners, but several can come within one control step (faults)."""


def field_docs(config_type: type) -> dict[str, str]:
    """Docstrings written under each field of a dataclass (``x: int = 1`` then ``\"\"\"doc\"\"\"``)."""
    docs: dict[str, str] = {}
    for klass in reversed(config_type.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for statement, following in zip(body, body[1:]):
            if (
                isinstance(statement, ast.AnnAssign)
                and isinstance(statement.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[statement.target.id] = " ".join(following.value.value.split())
    return docs


def declare_config(
    node: Node,
    config_type: type[ConfigT],
    ranges: dict[str, tuple[float, float]] | None = None,
    choices: dict[str, tuple[str, ...]] | None = None,
    skip: tuple[str, ...] = (),
    **overrides: Any,
) -> ConfigT:
    """Declare a read-only parameter per config field and return the config built from them.

    ``ranges`` bound numeric fields (shown by ``ros2 param describe``); ``choices`` list valid
    strings (checked here with a message naming them). ``overrides`` fix fields that are not
    parameters. Raises ValueError with a readable message on invalid values.
    """
    ranges = ranges or {}
    choices = choices or {}
    docs = field_docs(config_type)
    values: dict[str, Any] = dict(overrides)
    for field in dataclasses.fields(config_type):  # type: ignore[arg-type]
        if field.name in skip or field.name in overrides:
            continue
        default = field.default
        if default is dataclasses.MISSING:
            default = field.default_factory()  # type: ignore[misc]
        if isinstance(default, tuple):
            default = list(default)
        descriptor = ParameterDescriptor(description=docs.get(field.name, ""), read_only=True)
        if field.name in ranges:
            low, high = ranges[field.name]
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise TypeError(f"range given for non-numeric field {field.name}")
            if isinstance(default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
            else:
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
                ]
        if field.name in choices:
            descriptor.additional_constraints = "one of: " + ", ".join(choices[field.name])
        try:
            value = node.declare_parameter(field.name, default, descriptor).value
        except (InvalidParameterValueException, InvalidParameterTypeException) as error:
            raise ValueError(f"parameter {field.name}: {error}") from error
        if field.name in choices and value not in choices[field.name]:
            raise ValueError(
                f"parameter {field.name}={value!r} is not valid; choose one of: {', '.join(choices[field.name])}"
            )
        if isinstance(field.default, tuple) and isinstance(value, list):
            value = tuple(value)
        values[field.name] = value
    return config_type(**values)


def diagnostics(node: Node, values: dict[str, Any], message: str = "ok", level: int = 0) -> DiagnosticArray:
    """A DiagnosticArray with one status named after the node, its values as strings."""
    status = DiagnosticStatus(
        level=bytes([level]),
        name=node.get_fully_qualified_name(),
        message=message,
        hardware_id=node.get_name(),
        values=[KeyValue(key=key, value=_format(value)) for key, value in values.items()],
    )
    array = DiagnosticArray()
    array.header.stamp = node.get_clock().now().to_msg()
    array.status = [status]
    return array


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class SubscriberGate:
    """Holds a controller's first action until ``required`` subscriptions of its publisher match.

    DDS discovery of a process started later (a recorder) can take seconds while a lockstep run
    steps hundreds of times; a controller that waits for its subscribers gets every action
    recorded. After ``timeout`` seconds it opens anyway, with a warning.
    """

    def __init__(self, node: Node, publisher: Any, required: int, timeout: float, topic: str = "gn_sim/action") -> None:
        self.node, self.publisher, self.topic = node, publisher, topic
        self.required, self.timeout = int(required), float(timeout)
        self.started: float | None = None
        self.open = self.required == 0

    def ready(self) -> bool:
        """True once the subscriptions match (or the wait timed out); logs the wait once and its end."""
        if self.open:
            return True
        import time

        topic = self.topic  # as the contract names it (the experiments read these lines)
        matched = self.publisher.get_subscription_count()
        now = time.monotonic()
        logger = self.node.get_logger()
        if self.started is None:
            self.started = now
            logger.info(f"waiting for {self.required} subscriber(s) of {topic} before acting ({matched} matched)")
        if matched >= self.required:
            logger.info(f"{matched} subscriber(s) of {topic} matched after {now - self.started:.2f} s")
            self.open = True
        elif now - self.started > self.timeout:
            logger.warning(
                f"only {matched} of {self.required} subscriber(s) of {topic} after {self.timeout:g} s; acting anyway"
            )
            self.open = True
        return self.open


class ReaderGate:
    """Holds a controller's first action until the node ``reader`` has received a ``gn_sim/state``.

    The model node learns from ``gn_sim/state``; a lockstep run whose controller acts before the model
    node's subscription is matched steps its random phase unseen (and a controller that then waits
    for the first weights waits for a model that saw nothing). The ROS graph showing the subscription
    is not enough: DDS may not have matched it with the simulator's writer yet. So the gate waits for
    proof: the reader's own diagnostics (``hardware_id`` = its node name) with ``states_received`` >= 1
    (the lockstep simulator re-publishes the state it waits on, so the reader gets one). After
    ``timeout`` seconds it opens anyway, with a warning. ``reader`` '' : open at once.
    """

    def __init__(self, node: Node, reader: str, timeout: float) -> None:
        self.node, self.reader, self.timeout = node, reader, float(timeout)
        self.started: float | None = None
        self.open = not reader
        self.seen = False  # set by the diagnostics callback (executor thread), read by ready()
        self.subscription = None
        if reader:
            self.subscription = node.create_subscription(
                DiagnosticArray, "diagnostics", self._on_diagnostics, DIAGNOSTICS_QOS
            )

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.hardware_id != self.reader:
                continue
            received = next((kv.value for kv in status.values if kv.key == "states_received"), "0")
            if received.isdigit() and int(received) >= 1:
                self.seen = True

    def ready(self) -> bool:
        """True once ``reader`` reported a received state (or the wait timed out); logs the wait and its end."""
        if self.open:
            return True
        import time

        now = time.monotonic()
        logger = self.node.get_logger()
        if self.started is None:
            self.started = now
            logger.info(f"waiting until {self.reader} receives gn_sim/state before acting")
        if self.seen:
            logger.info(f"{self.reader} receives gn_sim/state (after {now - self.started:.2f} s)")
            self.open = True
        elif now - self.started > self.timeout:
            logger.warning(f"{self.reader} reported no gn_sim/state after {self.timeout:g} s; acting anyway")
            self.open = True
        return self.open  # the subscription stays (destroying it here would race the executor thread)


def spin_node(
    node_factory: Callable[[], Node],
    args: list[str] | None = None,
    executor_for: Callable[[Node], Executor | None] | None = None,
) -> None:
    """Init rclpy, build the node, spin until Ctrl-C/SIGTERM, then ``node.close()`` if it has one.

    ``executor_for(node)`` may pick the executor (None: rclpy's default single-threaded one), e.g. a
    :class:`gn_ros.hot_path.HotPathExecutor` for a node driven by one busy subscription.

    A node that stops itself (it shuts its context down) with a non-zero ``exit_code`` attribute
    makes the process exit with that status.

    A configuration error (ValueError while building the node) is reported in one line and
    exits with status 2 instead of a traceback.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = node_factory()
        rclpy.spin(node, executor_for(node) if executor_for is not None else None)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise  # a real failure; after SIGTERM the context is gone and spin may raise this
    except ValueError as error:
        if node is not None:
            raise
        print(f"[ERROR] invalid configuration: {error}", file=sys.stderr)
        sys.exit(2)
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    exit_code = int(getattr(node, "exit_code", 0) or 0)
    if exit_code:
        sys.exit(exit_code)  # the node refused to go on (it logged why)

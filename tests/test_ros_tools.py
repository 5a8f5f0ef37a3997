"""Parameters are declared from the config dataclasses with their docstrings, ranges and choices."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from gn_robot.robots import ROBOTS
from gn_ros.node_tools import declare_config, field_docs
from gn_sim.config import MODES, SimConfig


def test_every_sim_config_field_is_documented() -> None:
    docs = field_docs(SimConfig)
    assert set(docs) == {
        "robot",
        "seed",
        "episode_steps",
        "terrain",
        "terrain_seed",
        "mode",
        "real_time_factor",
        "action_timeout",
        "step_limit",
        "scene_rate",
    }
    assert all(len(text) > 10 for text in docs.values())


@pytest.fixture
def node(ros_context):  # noqa: ANN001, ARG001 (ros_context: rclpy init/shutdown around the test)
    created: list[Node] = []

    def make(overrides: dict | None = None) -> Node:
        parameters = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        instance = Node(f"params_probe_{len(created)}", parameter_overrides=parameters)
        created.append(instance)
        return instance

    yield make
    for instance in created:
        instance.destroy_node()


def test_declared_parameters_have_descriptions_ranges_and_are_read_only(node) -> None:  # noqa: ANN001
    probe = node({"robot": "ant", "seed": 9})
    config = declare_config(probe, SimConfig, ranges={"seed": (0, 100)}, choices={"robot": ROBOTS, "mode": MODES})
    assert config.robot == "ant" and config.seed == 9 and config.mode == "lockstep"
    descriptor = probe.describe_parameter("seed")
    assert "reset noise" in descriptor.description and descriptor.read_only
    assert descriptor.integer_range[0].to_value == 100
    assert "half_cheetah" in probe.describe_parameter("robot").additional_constraints
    result = probe.set_parameters([Parameter("seed", value=3)])[0]
    assert not result.successful  # frozen after start


def test_invalid_choice_names_the_valid_ones(node) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match="half_cheetah, ant"):
        declare_config(node({"robot": "spider"}), SimConfig, choices={"robot": ROBOTS})


def test_out_of_range_or_mistyped_values_raise_value_error(node) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match="seed"):
        declare_config(node({"seed": 500}), SimConfig, ranges={"seed": (0, 100)})
    with pytest.raises(ValueError, match="seed"):
        declare_config(node({"seed": "zero"}), SimConfig)


def test_subscriber_gate_opens_on_the_count_or_on_timeout(monkeypatch) -> None:  # noqa: ANN001
    import time

    from gn_ros.node_tools import SubscriberGate

    now = [0.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    lines: list[str] = []

    class Logger:
        def info(self, text: str) -> None:
            lines.append(text)

        warning = info

    class FakeNode:
        def get_logger(self) -> Logger:
            return Logger()

    class FakePublisher:
        count = 0

        def get_subscription_count(self) -> int:
            return self.count

    publisher = FakePublisher()
    gate = SubscriberGate(FakeNode(), publisher, required=2, timeout=60.0)
    assert not gate.ready()
    publisher.count = 1
    now[0] = 0.5
    assert not gate.ready()
    publisher.count = 2
    now[0] = 0.7
    assert gate.ready() and gate.ready()
    assert any("2 subscriber(s) of gn_sim/action matched after 0.70 s" in line for line in lines)
    late = SubscriberGate(FakeNode(), FakePublisher(), required=1, timeout=5.0)
    now[0] = 10.0
    assert not late.ready()
    now[0] = 15.1
    assert late.ready() and "acting anyway" in lines[-1]
    assert SubscriberGate(FakeNode(), FakePublisher(), required=0, timeout=1.0).ready()


def test_reader_gate_opens_when_the_named_node_reports_a_state_or_on_timeout(monkeypatch) -> None:  # noqa: ANN001
    import time

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from gn_ros.node_tools import ReaderGate

    now = [0.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    lines: list[str] = []

    class Logger:
        def info(self, text: str) -> None:
            lines.append(text)

        warning = info

    class FakeNode:
        callback = None

        def get_logger(self) -> Logger:
            return Logger()

        def create_subscription(self, kind, topic, callback, qos):  # noqa: ANN001, ANN202, ARG002
            assert kind is DiagnosticArray and topic == "diagnostics"
            self.callback = callback
            return object()

    def report(node: FakeNode, name: str, received: str) -> None:
        status = DiagnosticStatus(hardware_id=name, values=[KeyValue(key="states_received", value=received)])
        node.callback(DiagnosticArray(status=[status]))

    node = FakeNode()
    gate = ReaderGate(node, "gn_model", timeout=30.0)
    assert not gate.ready()
    report(node, "gn_model", "0")  # up, but no state yet
    report(node, "gn_mpc", "5")  # another node's count
    assert not gate.ready()
    report(node, "gn_model", "1")
    now[0] = 1.25
    assert gate.ready() and gate.ready()
    assert lines[-1] == "gn_model receives gn_sim/state (after 1.25 s)"
    late = ReaderGate(FakeNode(), "gn_model", timeout=5.0)
    assert not late.ready()
    now[0] = 6.3
    assert late.ready() and "acting anyway" in lines[-1]
    silent = FakeNode()
    assert ReaderGate(silent, "", timeout=1.0).ready() and silent.callback is None  # no subscription

"""The simulator's fast paths publish exactly what the plain ones would.

- :class:`gn_ros.messages.StateSerializer`: its CDR bytes deserialize to the message that
  ``state_to_msg`` builds (reset states, stepped states, terminal flags, both robots); the bytes have the
  same length (rclpy leaves its alignment padding uninitialised, so only padding may differ).
- :class:`gn_ros.hot_path.HotPathExecutor`: every message of the hot subscription is delivered once and
  in order, timers and services keep running while the hot subscription is busy, and an idle node waits.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from gn_interfaces.msg import Action, RobotState
from rclpy.serialization import deserialize_message, serialize_message
from std_srvs.srv import Trigger

from gn_ros.messages import StateSerializer, state_to_msg
from gn_sim.config import SimConfig
from gn_sim.simulator import Simulator


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
def test_state_serializer_writes_the_message_of_state_to_msg(robot: str) -> None:
    sim = Simulator(SimConfig(robot=robot, seed=3, episode_steps=4))
    topology = sim.topology
    serializer = StateSerializer(robot, topology.body_names, topology.joint_names)
    rng = np.random.default_rng(0)
    results = [sim.last]
    for _ in range(5):  # the fourth step truncates the episode
        results.append(sim.step(rng.uniform(-1, 1, topology.action_dim)))
    results.append(sim.reset())
    results.append(dataclasses.replace(results[2], terminated=True, reward=-1e300, sim_time=12345.999999999))
    assert any(r.truncated for r in results) and any(r.terminated for r in results)
    for result in results:
        reference = state_to_msg(result, robot, topology.body_names, topology.joint_names)
        data = serializer.serialize(result)
        assert len(data) == len(serialize_message(reference))
        assert deserialize_message(data, RobotState) == reference


@pytest.mark.parametrize("frame_id", ["", "w", "world", "a_longer_frame"])
def test_state_global_step_reads_rclpy_serialized_states(frame_id: str) -> None:
    from gn_ros.cdr import state_global_step

    for robot, global_step in [("ant", 0), ("half_cheetah", 7), ("x", 2**40 + 3)]:
        message = RobotState(robot=robot, episode=5, step=11, global_step=global_step, joint_positions=[1.0, 2.0])
        message.header.frame_id = frame_id
        assert state_global_step(serialize_message(message)) == global_step
    with pytest.raises(ValueError, match="too short"):
        state_global_step(serialize_message(RobotState())[:20])


def test_hot_path_executor_delivers_in_order_and_keeps_timers_and_services(ros_context) -> None:  # noqa: ANN001, ARG001
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from gn_ros.hot_path import HotPathExecutor

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)  # nothing dropped: order is what is tested
    node = Node("hot_path_probe")
    sender = Node("hot_path_sender")
    received: list[int] = []
    ticks: list[float] = []
    subscription = node.create_subscription(Action, "hot_path_test", lambda m: received.append(m.step), deep)
    node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    node.create_service(Trigger, "hot_path_test_srv", lambda req, res: setattr(res, "success", True) or res)
    publisher = sender.create_publisher(Action, "hot_path_test", deep)
    client = sender.create_client(Trigger, "hot_path_test_srv")
    executor = HotPathExecutor(subscription)
    executor.add_node(node)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    try:
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert client.wait_for_service(timeout_sec=30.0)
        started = time.monotonic()
        for step in range(3000):  # a busy hot path: the timer and the service must still get turns
            publisher.publish(Action(episode=0, step=step, action=[0.0]))
            if step % 300 == 0:
                future = client.call_async(Trigger.Request())
                rclpy.spin_until_future_complete(sender, future, timeout_sec=30.0)
                assert future.done() and future.result().success
            time.sleep(0.0002)
        while len(received) < 3000 and time.monotonic() < deadline + 30.0:
            time.sleep(0.01)
        assert received == list(range(3000))  # reliable and deep enough: every message, once, in order
        assert len([t for t in ticks if t >= started]) >= 3
        # idle: the executor blocks in a normal wait and still serves the timer
        count = len(ticks)
        time.sleep(0.5)
        assert len(ticks) > count
    finally:
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
        sender.destroy_node()


def test_hot_path_executor_needs_a_positive_period(ros_context) -> None:  # noqa: ANN001, ARG001
    from rclpy.node import Node

    from gn_ros.hot_path import HotPathExecutor

    node = Node("hot_path_period_probe")
    subscription = node.create_subscription(Action, "hot_path_period", lambda m: None, 10)
    with pytest.raises(ValueError, match="full_turn_period_s"):
        HotPathExecutor(subscription, full_turn_period_s=0.0)
    node.destroy_node()

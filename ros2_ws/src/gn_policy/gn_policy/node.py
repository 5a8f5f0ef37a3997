"""``policy_node``: answers every ``gn_sim/state`` with the trained policy's action (thin wiring around gn_policy).

The rules are the MPC's: one action per answered state on ``gn_sim/action`` with the state's
``episode`` and ``step``; none for a terminated or truncated state (the simulator resets by itself);
a repeated state (the lockstep simulator re-sends the one it waits on) gets the same action again;
actions are clipped to the control range of ``gn_sim/robot_description``; a state with NaN or
infinite values, with another size than the policy's robot, or of another robot is refused with a
(throttled) warning and changes nothing. ``action_subscribers`` holds the first action back until
the simulator (and a recorder) subscribe, as the MPC does, so that a run records every step.

A policy acts in well under a millisecond, so states are answered in the subscription callback
itself: no planning thread, no skipped states. Torch uses one CPU thread.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from gn_interfaces.msg import Action, RobotState
from rclpy.node import Node
from std_msgs.msg import String

from gn_policy.checkpoint import PolicyController, load_checkpoint
from gn_policy.config import PARAMETER_CHOICES, PARAMETER_RANGES, PolicyNodeConfig
from gn_robot.topology import actuation_from_mjcf, topology_from_mjcf
from gn_ros.messages import state_vector_from_msg
from gn_ros.node_tools import (
    ACTION_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    STATE_QOS,
    SubscriberGate,
    declare_config,
    diagnostics,
    spin_node,
)

ACT_TIME_WINDOW = 200
WARN_PERIOD_S = 5.0
GATE_POLL_S = 0.02


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("gn_policy")
        self.config: PolicyNodeConfig = declare_config(
            self,
            PolicyNodeConfig,
            ranges=PARAMETER_RANGES,
            choices=PARAMETER_CHOICES,
        )
        torch.set_num_threads(1)
        torch.manual_seed(self.config.seed)
        device = torch.device(self.config.device)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {self.config.device!r} requested but CUDA is not available")
        if not self.config.checkpoint:
            raise ValueError("parameter checkpoint is empty: give a policy checkpoint of scripts/train_policy")
        checkpoint = load_checkpoint(self.config.checkpoint)  # ValueError: exit status 2 with the reason
        self.controller = PolicyController.from_checkpoint(checkpoint, device)
        self.topology = checkpoint.topology
        self.policy_label = f"{checkpoint.algorithm} {self.config.checkpoint}"
        self.action_low = np.asarray(checkpoint.action_low, dtype=float)
        self.action_high = np.asarray(checkpoint.action_high, dtype=float)
        self.description_problem: str | None = None
        self.answered_key: tuple[int, int] | None = None
        self.answered_action: list[float] = []
        self.pending: RobotState | None = None
        self.act_ms: deque[float] = deque(maxlen=ACT_TIME_WINDOW)

        self.action_pub = self.create_publisher(Action, "gn_sim/action", ACTION_QOS)
        self.action_gate = SubscriberGate(
            self, self.action_pub, self.config.action_subscribers, self.config.subscriber_timeout
        )
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        self.create_subscription(RobotState, "gn_sim/state", self.on_state, STATE_QOS)
        self.create_subscription(String, "gn_sim/robot_description", self.on_description, LATCHED_QOS)
        self.create_timer(1.0, self.on_diagnostics_timer)
        if not self.action_gate.open:
            self.create_timer(GATE_POLL_S, self.on_gate_timer)
        samples = checkpoint.info.get("samples", "?")
        self.get_logger().info(
            f"{checkpoint.algorithm} policy for {checkpoint.robot} ({samples} training samples) from "
            f"{self.config.checkpoint}; {'mean' if self.config.deterministic else 'sampled'} actions"
        )

    # --- inputs ---------------------------------------------------------------------------
    def on_description(self, msg: String) -> None:
        try:
            topology = topology_from_mjcf(msg.data)
            actuation = actuation_from_mjcf(msg.data)
        except ValueError as error:
            self.get_logger().error(f"ignored robot_description: {error}")
            return
        if topology != self.topology:
            self.description_problem = (
                f"the simulated {topology.robot} ({topology.num_nodes} bodies, {topology.num_joints} joints) is not "
                f"the policy's {self.topology.robot} ({self.topology.num_nodes} bodies, "
                f"{self.topology.num_joints} joints)"
            )
            self.get_logger().error(f"{self.description_problem}; refusing its states")
            return
        self.description_problem = None
        self.action_low = np.asarray(actuation.action_low, dtype=float)
        self.action_high = np.asarray(actuation.action_high, dtype=float)

    def on_state(self, msg: RobotState) -> None:
        if not self.action_gate.ready():
            self.pending = msg  # answered by the gate timer once the subscribers are there
            return
        self._answer_safely(msg)

    def on_gate_timer(self) -> None:
        if self.pending is not None and self.action_gate.ready():
            msg, self.pending = self.pending, None
            self._answer_safely(msg)

    def _answer_safely(self, msg: RobotState) -> None:
        try:
            self.answer(msg)
        except ValueError as error:  # a malformed or mismatched state: refused, nothing changes
            self.get_logger().warning(
                f"refused state {msg.episode}/{msg.step}: {error}", throttle_duration_sec=WARN_PERIOD_S
            )

    # --- acting ---------------------------------------------------------------------------
    def answer(self, msg: RobotState) -> None:
        key = (int(msg.episode), int(msg.step))
        if msg.terminated or msg.truncated:
            return  # the simulator resets by itself; no action is wanted
        if key == self.answered_key:
            self.publish(key, self.answered_action)  # the simulator is still waiting: repeat the answer
            return
        if self.description_problem is not None:
            raise ValueError(f"{self.description_problem}; not answered")
        if msg.robot != self.topology.robot:
            raise ValueError(f"the state is of {msg.robot!r}, the policy is for {self.topology.robot!r}; not answered")
        state = state_vector_from_msg(msg)
        if state.size != self.topology.state_dim or len(msg.joint_names) != self.topology.action_dim:
            raise ValueError(
                f"the state has {state.size} values and {len(msg.joint_names)} joints; the policy's "
                f"{self.topology.robot} has {self.topology.state_dim} and {self.topology.action_dim}; not answered"
            )
        if not np.all(np.isfinite(state)):
            raise ValueError("the state has NaN or infinite values; not answered")
        started = time.perf_counter()
        action = self.controller.act(state, deterministic=self.config.deterministic)
        self.act_ms.append(1000.0 * (time.perf_counter() - started))
        action = np.clip(action, self.action_low, self.action_high)
        self.answered_key, self.answered_action = key, [float(a) for a in action]
        self.publish(key, self.answered_action)

    def publish(self, key: tuple[int, int], action: list[float]) -> None:
        msg = Action()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.episode, msg.step = key
        msg.action = action
        self.action_pub.publish(msg)

    # --- diagnostics ------------------------------------------------------------------------
    def on_diagnostics_timer(self) -> None:
        times = np.array(self.act_ms) if self.act_ms else np.array([math.nan])
        values = {
            "policy": self.policy_label,
            "act_ms_p50": float(np.percentile(times, 50)),
            "act_ms_p99": float(np.percentile(times, 99)),
            "process_cpu_s": time.process_time(),
        }
        self.diagnostics_pub.publish(diagnostics(self, values))


def main(args: list[str] | None = None) -> None:
    spin_node(PolicyNode, args)

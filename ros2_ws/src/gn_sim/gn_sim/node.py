"""``sim_node``: the MuJoCo simulator as a ROS 2 node (thin wiring around :mod:`gn_sim.simulator`).

Publishes gn_sim/state, joint_states, clock, gn_sim/robot_description, gn_sim/faults,
gn_sim/scene (every geom of the world as markers, at ``scene_rate`` Hz of sim time), diagnostics;
takes gn_sim/action (from whichever controller drives it); serves the fault services, each with
``at_step`` (0: now; N: on the control step that starts from global step N).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from gn_interfaces.msg import Action, FaultStatus, RobotState
from gn_interfaces.srv import ApplyPerturbation, ClearFaults, CrippleJoint, SetTerrain
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from gn_robot.faults import FaultError, FaultRequest
from gn_robot.layout import StepResult
from gn_robot.scene import SceneTracker
from gn_ros.hot_path import HotPathExecutor
from gn_ros.messages import StateSerializer, faults_to_msg, time_msg
from gn_ros.node_tools import (
    ACTION_QOS,
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    SCENE_QOS,
    STATE_QOS,
    declare_config,
    diagnostics,
    spin_node,
)
from gn_ros.visual import SceneMarkers
from gn_sim.config import PARAMETER_CHOICES, PARAMETER_RANGES, SimConfig
from gn_sim.simulator import Simulator

WARN_PERIOD_S = 5.0
STATUS_ACK_TIMEOUT_S = 0.2
SCENE_TIME_TOLERANCE_S = 1e-6  # sim times are sums of 0.01 s substeps: 0.1 may come out as 0.0999...


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("gn_sim")
        self.config = declare_config(
            self,
            SimConfig,
            ranges=PARAMETER_RANGES,
            choices=PARAMETER_CHOICES,
        )
        self.sim = Simulator(self.config)
        topology = self.sim.topology
        self.get_logger().info(
            f"{self.config.robot}: {topology.num_nodes} bodies, {topology.num_joints} joints, mode {self.config.mode}, "
            f"dt {self.sim.dt:.3f} s, terrain {self.config.terrain}"
        )
        self.state_pub = self.create_publisher(RobotState, "gn_sim/state", STATE_QOS)
        self.description_pub = self.create_publisher(String, "gn_sim/robot_description", LATCHED_QOS)
        self.faults_pub = self.create_publisher(FaultStatus, "gn_sim/faults", LATCHED_QOS)
        self.joint_pub = self.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        self.clock_pub = self.create_publisher(Clock, "clock", CLOCK_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        self.scene_pub = self.create_publisher(MarkerArray, "gn_sim/scene", SCENE_QOS)
        self.action_subscription = self.create_subscription(Action, "gn_sim/action", self.on_action, ACTION_QOS)
        self.create_service(CrippleJoint, "gn_sim/cripple_joint", self.on_cripple_joint)
        self.create_service(ApplyPerturbation, "gn_sim/apply_perturbation", self.on_apply_perturbation)
        self.create_service(SetTerrain, "gn_sim/set_terrain", self.on_set_terrain)
        self.create_service(ClearFaults, "gn_sim/clear_faults", self.on_clear_faults)
        self.create_service(Trigger, "gn_sim/reset", self.on_reset)

        self.state_serializer = StateSerializer(self.config.robot, topology.body_names, topology.joint_names)
        self.held_action = np.zeros(topology.action_dim)
        self.last_action_wall = time.monotonic()
        self.controller_silent = False
        self.limit_reported = False
        self.published_world_version = self.sim.world_version
        self.last_publish_wall = 0.0
        self.last_warning_wall = -math.inf
        self.window_wall, self.window_sim = time.monotonic(), self.sim.sim_time
        self.real_time_factor = 0.0
        self.scene_world_version: int | None = None
        self.scene_tracker: SceneTracker | None = None
        self.scene_markers: SceneMarkers | None = None
        self.next_scene_time = -math.inf
        self.scene_full_left = 0
        self.scene_subscribers = 0
        self.status_change_unacked = False
        self.publish_world()
        self.publish_state(self.sim.last)
        if self.config.mode == "lockstep":
            self.create_timer(min(self.config.action_timeout, 0.1), self.on_lockstep_timer)
        else:
            self.create_timer(self.sim.dt / self.config.real_time_factor, self.on_realtime_timer)
        self.create_timer(1.0, self.on_diagnostics_timer)

    # --- publishing --------------------------------------------------------------------
    def publish_world(self) -> None:
        self.description_pub.publish(String(data=self.sim.mjcf))
        self.publish_faults()

    def publish_faults(self) -> None:
        self.sim.take_fault_changes()  # the current status supersedes them
        self.publish_status(faults_to_msg(self.sim.faults, self.sim.sim_time), change=False)

    def publish_status(self, msg: FaultStatus, change: bool) -> None:
        """Publish a fault status; a change is never overwritten before every reader has it.

        The topic's writer keeps one message (latched, depth 1, as the contract says), and a reliable
        keep_last writer drops an unacknowledged message that a newer one replaces: under load a fault
        and the clear two steps later would reach a recorder as the clear alone. So before replacing a
        change, wait (bounded: a dead reader must not stall the simulation) until the readers acked it.
        """
        if self.status_change_unacked:
            self.faults_pub.wait_for_all_acked(Duration(seconds=STATUS_ACK_TIMEOUT_S))
        self.faults_pub.publish(msg)
        self.status_change_unacked = change

    def publish_changes(self) -> None:
        """After anything that may have changed the world or the faults: publish what changed.

        Every fault status in order, each with the global step it holds from, so that a fault and a
        perturbation ending within one control step are both on record.
        """
        if self.sim.world_version != self.published_world_version:
            self.published_world_version = self.sim.world_version
            self.description_pub.publish(String(data=self.sim.mjcf))
        changes = self.sim.take_fault_changes()
        for sim_time, status in changes:
            self.publish_status(faults_to_msg(status, sim_time), change=True)
        if not changes and self.sim.faults.perturbations:
            self.publish_faults()  # their remaining time counts down every step

    def publish_state(self, result: StepResult) -> None:
        topology = self.sim.topology
        self.state_pub.publish(self.state_serializer.serialize(result))  # = state_to_msg(...), as CDR bytes
        joints = JointState()
        joints.header.stamp = time_msg(result.sim_time)
        joints.name = list(topology.joint_names)
        joints.position = result.bodies["joint_positions"].tolist()
        joints.velocity = result.bodies["joint_velocities"].tolist()
        joints.effort = result.joint_torques.tolist()
        self.joint_pub.publish(joints)
        self.clock_pub.publish(Clock(clock=time_msg(result.sim_time)))
        self.last_publish_wall = time.monotonic()
        self.publish_scene_if_due(result.sim_time)

    def publish_scene_if_due(self, sim_time: float) -> None:
        """The scene at ``scene_rate`` Hz of sim time (a repeated state, same sim time, is never due)."""
        if self.config.scene_rate <= 0:
            return
        new_world = self.sim.world_version != self.scene_world_version
        if new_world or sim_time + SCENE_TIME_TOLERANCE_S >= self.next_scene_time:
            self.check_scene_subscribers(publish=False)
            self.publish_scene()
            self.next_scene_time = sim_time + 1.0 / self.config.scene_rate

    def check_scene_subscribers(self, publish: bool) -> None:
        """A new subscriber (a recorder, Foxglove) gets every geom: the static ones are sent only once per world
        otherwise. Polled at each scene message and once a second, also while a lockstep simulation waits (a
        publisher event callback would cost something at every executor turn, i.e. every step)."""
        count = self.scene_pub.get_subscription_count()
        if count > self.scene_subscribers:
            # Two whole scenes: a reliable keep_last 1 writer may replace the first before a reader that is
            # not yet matched both ways has it (fast lockstep).
            self.scene_full_left = 2
            if publish:
                self.publish_scene()
        self.scene_subscribers = count

    def publish_scene(self) -> None:
        """Every geom if the world is new or a subscriber joined, else the moving geoms that moved."""
        full = self.scene_full_left > 0
        if self.sim.world_version != self.scene_world_version or self.scene_tracker is None:
            geoms = self.sim.geom_shapes()
            self.scene_tracker, self.scene_markers = SceneTracker(geoms), SceneMarkers(geoms)
            self.scene_world_version, full = self.sim.world_version, True
        positions, rotations = self.sim.geom_frames()
        tracker = self.scene_tracker
        update = tracker.full(positions, rotations) if full else tracker.changes(positions, rotations)
        self.scene_full_left = max(0, self.scene_full_left - 1)
        # Pre-serialized markers with their poses written in: rclpy's message conversion would cost more than
        # the physics of the step (gn_ros.visual).
        self.scene_pub.publish(self.scene_markers.serialize(update, self.sim.fault_marks(), self.sim.sim_time))

    # --- stepping ------------------------------------------------------------------------
    @property
    def at_step_limit(self) -> bool:
        return 0 < self.config.step_limit <= self.sim.global_step

    def advance(self, action: np.ndarray) -> None:
        if self.at_step_limit:
            if not self.limit_reported:
                self.limit_reported = True
                self.get_logger().info(f"step limit {self.config.step_limit} reached: no more steps")
            return
        result = self.sim.step(action)  # applies the requests queued for this global step first
        self.publish_changes()
        self.publish_state(result)
        if result.terminated or result.truncated:
            self.publish_state(self.sim.reset())

    def on_action(self, msg: Action) -> None:
        try:
            action = np.asarray(msg.action, dtype=float)
            if action.shape != (self.sim.topology.action_dim,) or not np.all(np.isfinite(action)):
                raise ValueError(
                    f"action of length {action.size} (need {self.sim.topology.action_dim}) or with NaN/inf"
                )
        except (TypeError, ValueError) as error:
            self.warn_throttled(f"dropped malformed action for episode {msg.episode} step {msg.step}: {error}")
            return
        self.held_action = action
        self.last_action_wall = time.monotonic()
        if self.config.mode != "lockstep":
            return
        current = self.sim.last
        if msg.episode != current.episode or msg.step != current.step:
            return  # an answer to an older state (or a repeat): ignore
        self.advance(action)

    def on_lockstep_timer(self) -> None:
        if time.monotonic() - self.last_publish_wall >= self.config.action_timeout:
            self.publish_state(self.sim.last)  # a late subscriber gets the waiting state

    def on_realtime_timer(self) -> None:
        # A silent controller gets the zero action once action_timeout passes, never its last one forever.
        silent = time.monotonic() - self.last_action_wall > self.config.action_timeout
        if silent and not self.controller_silent:
            self.get_logger().warning(
                f"no action for {self.config.action_timeout:g} s: applying the zero action until the controller answers"
            )
        elif self.controller_silent and not silent:
            self.get_logger().info("the controller answers again")
        self.controller_silent = silent
        self.advance(np.zeros_like(self.held_action) if silent else self.held_action)

    def on_diagnostics_timer(self) -> None:
        if self.config.scene_rate > 0:
            self.check_scene_subscribers(publish=True)
        now_wall, now_sim = time.monotonic(), self.sim.sim_time
        elapsed = now_wall - self.window_wall
        if elapsed > 0:
            self.real_time_factor = (now_sim - self.window_sim) / elapsed
        self.window_wall, self.window_sim = now_wall, now_sim
        values = {
            "real_time_factor": self.real_time_factor,
            "step": self.sim.last.step,
            "global_step": self.sim.global_step,
            "episode": self.sim.last.episode,
            "scheduled_faults": len(self.sim.faults.scheduled),
            "mode": self.config.mode,
            "terrain": self.sim.faults.terrain,
            "controller_silent": self.controller_silent,
            "step_limit_reached": self.at_step_limit,
            "process_cpu_s": time.process_time(),
        }
        level, message = (1, "controller silent: applying the zero action") if self.controller_silent else (0, "ok")
        self.diagnostics_pub.publish(diagnostics(self, values, message, level))

    def warn_throttled(self, text: str) -> None:
        now = time.monotonic()
        if now - self.last_warning_wall >= WARN_PERIOD_S:
            self.last_warning_wall = now
            self.get_logger().warning(text)

    # --- services ------------------------------------------------------------------------
    def _fault_call(self, response, fault: FaultRequest | None, act=None):  # noqa: ANN001 (service types vary)
        """Validate and apply or queue ``fault`` (or run ``act``), answer, and publish what changed."""
        description = "reset"
        try:
            description = self.sim.request(fault) if fault is not None else act()
        except FaultError as error:
            response.success, response.message = False, str(error)
            self.get_logger().warning(f"rejected {fault.kind if fault else 'request'}: {error}")
            return response
        except Exception as error:  # a bad request must never kill the node
            response.success, response.message = False, f"{type(error).__name__}: {error}"
            self.get_logger().error(f"failed {fault.kind if fault else 'request'}: {response.message}")
            return response
        response.success, response.message = True, description
        self.get_logger().info(description)
        self.publish_changes()
        if fault is not None and fault.kind == "set_terrain" and fault.at_step == 0:
            self.publish_state(self.sim.last)  # the rebuilt world's reset state
        return response

    def on_cripple_joint(self, request: CrippleJoint.Request, response: CrippleJoint.Response) -> CrippleJoint.Response:
        fault = FaultRequest(
            "cripple_joint", int(request.at_step), joint=request.joint, strength=float(request.strength)
        )
        return self._fault_call(response, fault)

    def on_apply_perturbation(
        self, request: ApplyPerturbation.Request, response: ApplyPerturbation.Response
    ) -> ApplyPerturbation.Response:
        wrench = request.wrench
        fault = FaultRequest(
            "apply_perturbation",
            int(request.at_step),
            body=request.body,
            force=(wrench.force.x, wrench.force.y, wrench.force.z),
            torque=(wrench.torque.x, wrench.torque.y, wrench.torque.z),
            duration=float(request.duration),
        )
        return self._fault_call(response, fault)

    def on_set_terrain(self, request: SetTerrain.Request, response: SetTerrain.Response) -> SetTerrain.Response:
        fault = FaultRequest(
            "set_terrain", int(request.at_step), terrain=request.terrain, terrain_seed=int(request.seed)
        )
        return self._fault_call(response, fault)

    def on_clear_faults(self, request: ClearFaults.Request, response: ClearFaults.Response) -> ClearFaults.Response:
        return self._fault_call(response, FaultRequest("clear_faults", int(request.at_step)))

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        def reset() -> str:
            self.publish_state(self.sim.reset())
            return "episode reset (faults kept)"

        return self._fault_call(response, None, reset)


def executor_for(node: SimNode) -> HotPathExecutor | None:
    """Lockstep: the controller's actions are the hot path (one per step); realtime: a timer steps.
    ``GN_HOT_PATH=0`` in the environment keeps rclpy's default executor (to compare, or to rule it out)."""
    if node.config.mode != "lockstep" or os.environ.get("GN_HOT_PATH", "1") == "0":
        return None
    return HotPathExecutor(node.action_subscription)


def main(args: list[str] | None = None) -> None:
    spin_node(SimNode, args, executor_for)

"""Conversions between gn_interfaces messages and the cores' numpy arrays.

Needs the generated message classes (ROS), not rclpy; shared by every node and the tools.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, Twist, Wrench
from gn_interfaces.msg import FaultStatus, RobotState

from gn_robot.faults import FaultState, Perturbation
from gn_robot.layout import StepResult, pack_state
from gn_ros.cdr import ENCAPSULATION, CdrWriter


def time_msg(seconds: float) -> Time:
    whole = math.floor(seconds)
    return Time(sec=int(whole), nanosec=min(999_999_999, int(round((seconds - whole) * 1e9))))


def state_to_msg(
    result: StepResult, robot: str, body_names: tuple[str, ...], joint_names: tuple[str, ...]
) -> RobotState:
    bodies = result.bodies
    msg = RobotState()
    msg.header.stamp = time_msg(result.sim_time)
    msg.header.frame_id = "world"
    msg.robot = robot
    msg.episode = int(result.episode)
    msg.step = int(result.step)
    msg.global_step = int(result.global_step)
    msg.body_names = list(body_names)
    poses, twists = [], []
    for position, quaternion, linear, angular in zip(
        bodies["positions"], bodies["quaternions"], bodies["linear_velocities"], bodies["angular_velocities"]
    ):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
        pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = (float(v) for v in quaternion)
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.linear.z = (float(v) for v in linear)
        twist.angular.x, twist.angular.y, twist.angular.z = (float(v) for v in angular)
        poses.append(pose)
        twists.append(twist)
    msg.body_poses = poses
    msg.body_twists = twists
    msg.joint_names = list(joint_names)
    msg.joint_positions = bodies["joint_positions"].tolist()
    msg.joint_velocities = bodies["joint_velocities"].tolist()
    msg.applied_action = result.applied_action.tolist()
    msg.reward = float(result.reward)
    msg.terminated = bool(result.terminated)
    msg.truncated = bool(result.truncated)
    return msg


class StateSerializer:
    """``gn_sim/state`` messages as CDR bytes straight from a :class:`StepResult` (``publish(bytes)``).

    Building a RobotState of Pose/Twist objects and converting it to C costs more than the physics of
    a control step (about 130 us for the half-cheetah); this writes the CDR of the message that
    ``state_to_msg`` builds (16 us; a test deserializes and compares them), the names packed once.
    """

    def __init__(self, robot: str, body_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        self.num_bodies, self.num_joints = len(body_names), len(joint_names)
        writer = CdrWriter()
        writer.uint32(0)  # stamp placeholders: sec, nanosec (offsets 0 and 4)
        writer.uint32(0)
        writer.string("world")
        writer.string(robot)
        writer.align(4)
        self._episode_at = len(writer.data)  # episode: uint32
        writer.uint32(0)
        writer.align(8)
        self._steps_at = len(writer.data)  # step, global_step: uint64
        writer.data += bytes(16)
        writer.uint32(self.num_bodies)
        for name in body_names:
            writer.string(name)
        writer.uint32(self.num_bodies)  # body_poses
        writer.align(8)
        self._prefix = bytes(writer.data)
        self._poses_at = len(self._prefix)
        # body_twists' count follows the poses (7 doubles each: offset stays 8-aligned), then their doubles
        twists = CdrWriter(start=self._poses_at + 56 * self.num_bodies)
        twists.uint32(self.num_bodies)
        twists.align(8)
        self._twists_count = bytes(twists.data)
        names = CdrWriter(start=twists.end + 48 * self.num_bodies)
        names.uint32(self.num_joints)
        for name in joint_names:
            names.string(name)
        self._joint_names = bytes(names.data)
        self._after_names = names.end

    def serialize(self, result: StepResult) -> bytes:
        """CDR bytes of ``state_to_msg(result, ...)``."""
        bodies = result.bodies
        stamp = time_msg(result.sim_time)
        body = bytearray(self._prefix)
        struct.pack_into("<iI", body, 0, stamp.sec, stamp.nanosec)
        struct.pack_into("<I", body, self._episode_at, int(result.episode))
        struct.pack_into("<QQ", body, self._steps_at, int(result.step), int(result.global_step))
        quaternions = bodies["quaternions"]  # w, x, y, z -> the message's x, y, z, w
        poses = np.concatenate((bodies["positions"], quaternions[:, 1:], quaternions[:, :1]), axis=1)
        body += np.ascontiguousarray(poses, dtype="<f8").tobytes()
        body += self._twists_count
        twists = np.concatenate((bodies["linear_velocities"], bodies["angular_velocities"]), axis=1)
        body += np.ascontiguousarray(twists, dtype="<f8").tobytes()
        body += self._joint_names
        tail = CdrWriter(start=self._after_names)
        for values in (bodies["joint_positions"], bodies["joint_velocities"], result.applied_action):
            tail.doubles(values)
        tail.pack("d??", float(result.reward), bool(result.terminated), bool(result.truncated), size=8)
        body += tail.data
        return ENCAPSULATION + bytes(body)


def bodies_from_msg(msg: RobotState) -> dict[str, np.ndarray]:
    """RobotState -> the arrays of :meth:`gn_robot.physics.Physics.body_states`."""
    poses, twists = msg.body_poses, msg.body_twists
    return {
        "positions": np.array([[p.position.x, p.position.y, p.position.z] for p in poses], dtype=float).reshape(-1, 3),
        "quaternions": np.array(
            [[p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z] for p in poses], dtype=float
        ).reshape(-1, 4),
        "linear_velocities": np.array([[t.linear.x, t.linear.y, t.linear.z] for t in twists], dtype=float).reshape(
            -1, 3
        ),
        "angular_velocities": np.array([[t.angular.x, t.angular.y, t.angular.z] for t in twists], dtype=float).reshape(
            -1, 3
        ),
        "joint_positions": np.asarray(msg.joint_positions, dtype=float),
        "joint_velocities": np.asarray(msg.joint_velocities, dtype=float),
    }


def state_vector_from_msg(msg: RobotState) -> np.ndarray:
    """RobotState -> flat state ``[S]`` (:mod:`gn_robot.layout`). ValueError if inconsistent."""
    if len(msg.body_poses) != len(msg.body_names) or len(msg.body_twists) != len(msg.body_names):
        raise ValueError("RobotState has different numbers of body names, poses and twists")
    if len(msg.joint_positions) != len(msg.joint_names) or len(msg.joint_velocities) != len(msg.joint_names):
        raise ValueError("RobotState has different numbers of joint names, positions and velocities")
    return pack_state(bodies_from_msg(msg))


def faults_to_msg(faults: FaultState, stamp_seconds: float) -> FaultStatus:
    msg = FaultStatus()
    msg.header.stamp = time_msg(stamp_seconds)
    msg.header.frame_id = "world"
    msg.joint_names = list(faults.joint_names)
    msg.joint_strengths = [float(s) for s in faults.joint_strengths]
    msg.perturbed_bodies = [p.body for p in faults.perturbations]
    wrenches = []
    for perturbation in faults.perturbations:
        wrench = Wrench()
        wrench.force.x, wrench.force.y, wrench.force.z = perturbation.force
        wrench.torque.x, wrench.torque.y, wrench.torque.z = perturbation.torque
        wrenches.append(wrench)
    msg.wrenches = wrenches
    msg.remaining_seconds = [float(p.remaining_seconds) for p in faults.perturbations]
    msg.terrain = faults.terrain
    msg.terrain_seed = int(faults.terrain_seed)
    msg.global_step = int(faults.global_step)
    msg.scheduled = list(faults.scheduled)
    return msg


def faults_from_msg(msg: FaultStatus) -> FaultState:
    return FaultState(
        joint_names=tuple(msg.joint_names),
        joint_strengths=tuple(float(s) for s in msg.joint_strengths),
        perturbations=tuple(
            Perturbation(
                body=body,
                force=(w.force.x, w.force.y, w.force.z),
                torque=(w.torque.x, w.torque.y, w.torque.z),
                remaining_seconds=float(remaining),
            )
            for body, w, remaining in zip(msg.perturbed_bodies, msg.wrenches, msg.remaining_seconds)
        ),
        terrain=msg.terrain,
        terrain_seed=int(msg.terrain_seed),
        global_step=int(msg.global_step),
        scheduled=tuple(msg.scheduled),
    )

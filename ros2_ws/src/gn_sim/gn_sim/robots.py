"""Robot definitions: Gymnasium v5 constants, MJCF assets and the graph topology of a robot.

Everything here is plain Python + MuJoCo; no ROS.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import mujoco
import numpy as np

ROBOTS = ("half_cheetah", "ant")


@dataclass(frozen=True)
class RobotSpec:
    """Constants of Gymnasium's ``HalfCheetah-v5`` / ``Ant-v5`` (same names, same defaults)."""

    name: str
    """``"half_cheetah"`` or ``"ant"``."""
    xml_file: str
    """File name of the MJCF asset inside ``gymnasium/envs/mujoco/assets``."""
    frame_skip: int = 5
    """Physics steps per control step (control dt = frame_skip * timestep = 0.05 s)."""
    forward_reward_weight: float = 1.0
    """Weight of the forward velocity of the root body (m/s) in the reward."""
    ctrl_cost_weight: float = 0.1
    """Weight of sum(action^2) subtracted from the reward."""
    reset_noise_scale: float = 0.1
    """qpos += U(-s, s), qvel += s * N(0, 1) at reset."""
    healthy_reward: float = 0.0
    """Reward per step while healthy (Ant: 1.0)."""
    healthy_z_range: tuple[float, float] | None = None
    """Root height range that counts as healthy; None: always healthy (half-cheetah)."""
    terminate_when_unhealthy: bool = False
    """End the episode when the robot leaves the healthy range (Ant: True)."""
    contact_cost_weight: float = 0.0
    """Weight of sum(clip(cfrc_ext)^2) (Ant: 5e-4). Not predictable by a state model."""
    contact_force_range: tuple[float, float] = (-1.0, 1.0)
    """Clip range of the external contact forces in the contact cost."""


_SPECS = {
    "half_cheetah": RobotSpec(name="half_cheetah", xml_file="half_cheetah.xml"),
    "ant": RobotSpec(
        name="ant",
        xml_file="ant.xml",
        ctrl_cost_weight=0.5,
        healthy_reward=1.0,
        healthy_z_range=(0.2, 1.0),
        terminate_when_unhealthy=True,
        contact_cost_weight=5e-4,
    ),
}


def robot_spec(robot: str) -> RobotSpec:
    """The v5 constants of ``robot``; ValueError naming the valid robots otherwise."""
    if robot not in _SPECS:
        raise ValueError(f"unknown robot {robot!r}; valid robots: {', '.join(ROBOTS)}")
    return _SPECS[robot]


def gymnasium_asset_path(robot: str) -> str:
    """Path of the robot's MJCF file in the installed gymnasium package."""
    import gymnasium  # local import: only the asset directory is needed

    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", robot_spec(robot).xml_file)


def base_mjcf(robot: str) -> str:
    """The unmodified MJCF text of Gymnasium's asset for ``robot``."""
    with open(gymnasium_asset_path(robot), encoding="utf-8") as asset:
        return asset.read()


def robot_from_mjcf(xml: str) -> str:
    """Which robot an MJCF text describes (by its model name / bodies)."""
    robot = robot_from_model_names(load_model(xml))
    if robot not in ROBOTS:
        raise ValueError(f"MJCF is none of the known robots: {', '.join(ROBOTS)}")
    return robot


def load_model(xml: str) -> mujoco.MjModel:
    """Compile MJCF text. Raises ValueError with MuJoCo's message on bad XML.

    MuJoCo 4 deprecates ``settotalmass``, which Gymnasium's half_cheetah.xml uses; that one
    warning is silenced (it would also write MUJOCO_LOG.TXT into the working directory).
    """
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(_filtered_warning)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except Exception as error:  # mujoco raises ValueError/Exception types that vary by version
        raise ValueError(f"cannot compile MJCF: {error}") from error
    finally:
        mujoco.set_mju_user_warning(previous)


def _filtered_warning(message: str) -> None:
    if "settotalmass" not in message:
        print(f"MuJoCo warning: {message}", file=sys.stderr)


_MOVING_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


@dataclass(frozen=True)
class RobotTopology:
    """The robot as a graph: links are nodes, actuated joints are (bidirectional) edges.

    Nodes are the root body and every body that a hinge or slide joint moves, in MJCF order.
    Bodies outside the robot's kinematic tree (terrain blocks) are never nodes.
    """

    robot: str
    body_names: tuple[str, ...]
    """Node names; an unnamed body is called after its first joint: ``"ankle_1_link"``."""
    body_ids: tuple[int, ...]
    """MuJoCo body id of each node."""
    joint_names: tuple[str, ...]
    """Actuated joints in actuator order (one edge pair per joint)."""
    joint_ids: tuple[int, ...]
    """MuJoCo joint id of each actuated joint."""
    actuator_ids: tuple[int, ...]
    """MuJoCo actuator id driving each joint (same order)."""
    joint_qpos_addresses: tuple[int, ...]
    """Index of each actuated joint's position in ``data.qpos``."""
    joint_dof_addresses: tuple[int, ...]
    """Index of each actuated joint's velocity in ``data.qvel``."""
    joint_parent_nodes: tuple[int, ...]
    """Node index of the parent link of each joint (the nearest ancestor that is a node)."""
    joint_child_nodes: tuple[int, ...]
    """Node index of the link each joint moves."""
    root_joint_ids: tuple[int, ...]
    """Joints of the root body (a free joint, or slides then hinges)."""
    robot_body_ids: tuple[int, ...]
    """Every body of the robot's kinematic tree (nodes and massless links between them)."""

    @property
    def num_nodes(self) -> int:
        return len(self.body_names)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_edges(self) -> int:
        return 2 * len(self.joint_names)

    @property
    def state_dim(self) -> int:
        """13 per node + 2 per joint: 103 for half_cheetah, 133 for ant."""
        return 13 * self.num_nodes + 2 * self.num_joints

    @property
    def action_dim(self) -> int:
        return len(self.joint_names)


def robot_topology(model: mujoco.MjModel, robot: str | None = None) -> RobotTopology:
    """Extract the graph of the robot from a compiled model (terrain bodies are skipped)."""
    actuator_joints = []
    for actuator_id in range(model.nu):
        if model.actuator_trntype[actuator_id] != mujoco.mjtTrn.mjTRN_JOINT:
            raise ValueError(f"actuator {actuator_id} does not drive a joint")
        actuator_joints.append(int(model.actuator_trnid[actuator_id, 0]))
    if not actuator_joints:
        raise ValueError("the model has no actuators")
    root_body = int(model.body_rootid[model.jnt_bodyid[actuator_joints[0]]])
    robot_bodies = [b for b in range(1, model.nbody) if int(model.body_rootid[b]) == root_body]

    def moved_by_joint(body: int) -> bool:
        start, count = model.body_jntadr[body], model.body_jntnum[body]
        return any(int(model.jnt_type[j]) in _MOVING_JOINTS for j in range(start, start + count))

    nodes = [root_body] + [b for b in robot_bodies if b != root_body and moved_by_joint(b)]
    node_index = {body: index for index, body in enumerate(nodes)}

    def body_name(body: int) -> str:
        name = model.body(body).name
        if name:
            return name
        return f"{model.joint(int(model.body_jntadr[body])).name}_link"

    parents, children = [], []
    for joint in actuator_joints:
        child = int(model.jnt_bodyid[joint])
        ancestor = int(model.body_parentid[child])
        while ancestor not in node_index:
            if ancestor == 0:
                raise ValueError(f"joint {model.joint(joint).name} has no ancestor node")
            ancestor = int(model.body_parentid[ancestor])
        parents.append(node_index[ancestor])
        children.append(node_index[child])
    root_joints = tuple(
        range(model.body_jntadr[root_body], model.body_jntadr[root_body] + model.body_jntnum[root_body])
    )
    return RobotTopology(
        robot=robot or robot_from_model_names(model),
        body_names=tuple(body_name(b) for b in nodes),
        body_ids=tuple(nodes),
        joint_names=tuple(model.joint(j).name for j in actuator_joints),
        joint_ids=tuple(actuator_joints),
        actuator_ids=tuple(range(model.nu)),
        joint_qpos_addresses=tuple(int(model.jnt_qposadr[j]) for j in actuator_joints),
        joint_dof_addresses=tuple(int(model.jnt_dofadr[j]) for j in actuator_joints),
        joint_parent_nodes=tuple(parents),
        joint_child_nodes=tuple(children),
        root_joint_ids=root_joints,
        robot_body_ids=tuple(robot_bodies),
    )


def robot_from_model_names(model: mujoco.MjModel) -> str:
    """``"half_cheetah"``, ``"ant"`` or ``"unknown"``, told apart by their body names."""
    names = {model.body(index).name for index in range(model.nbody)}
    if {"bthigh", "fthigh"} <= names:
        return "half_cheetah"
    if {"aux_1", "aux_4"} <= names:
        return "ant"
    return "unknown"


def topology_from_mjcf(xml: str) -> RobotTopology:
    """Graph of the robot described by MJCF text (e.g. ``gn_sim/robot_description``)."""
    return robot_topology(load_model(xml))


def body_states(model: mujoco.MjModel, data: mujoco.MjData, topology: RobotTopology) -> dict[str, np.ndarray]:
    """Pose and twist of every node, world frame, from the data's current kinematics.

    Returns ``positions [N,3]`` (m, body frame origin), ``quaternions [N,4]`` (w, x, y, z),
    ``linear_velocities [N,3]`` (m/s, of the body frame origin), ``angular_velocities [N,3]``
    (rad/s), ``joint_positions [J]``, ``joint_velocities [J]``. Needs up-to-date ``xpos``,
    ``xquat``, ``cvel`` and ``subtree_com`` (mj_kinematics, mj_comPos, mj_comVel).
    """
    bodies = np.asarray(topology.body_ids)
    positions = data.xpos[bodies].copy()
    # cvel is [angular, linear] at the subtree centre of mass of the tree's root, world-aligned;
    # shift the linear part to the body origin: v(p) = v(c) + w x (p - c).
    com = data.subtree_com[model.body_rootid[bodies]]
    angular = data.cvel[bodies, :3].copy()
    linear = data.cvel[bodies, 3:] + np.cross(angular, positions - com)
    return {
        "positions": positions,
        "quaternions": data.xquat[bodies].copy(),
        "linear_velocities": linear,
        "angular_velocities": angular,
        "joint_positions": data.qpos[list(topology.joint_qpos_addresses)].copy(),
        "joint_velocities": data.qvel[list(topology.joint_dof_addresses)].copy(),
    }


def set_robot_state(
    model: mujoco.MjModel, data: mujoco.MjData, topology: RobotTopology, state: dict[str, np.ndarray]
) -> None:
    """Inverse of :func:`body_states` for the robot's joints (what a planner needs).

    Writes the root joints from the root node's pose and twist and the actuated joints from the
    joint arrays, then runs mj_forward. Supports a free root joint, or slide joints followed by
    hinge joints at the root body's origin (half-cheetah's rootx, rootz, rooty).
    """
    root = topology.body_ids[0]
    position = np.asarray(state["positions"][0], dtype=float)
    quaternion = np.asarray(state["quaternions"][0], dtype=float)
    linear = np.asarray(state["linear_velocities"][0], dtype=float)
    angular = np.asarray(state["angular_velocities"][0], dtype=float)
    parent_position = np.zeros(3) if model.body_parentid[root] == 0 else data.xpos[model.body_parentid[root]]
    offset = position - parent_position - model.body_pos[root]
    for joint in topology.root_joint_ids:
        qpos, dof = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
        kind = int(model.jnt_type[joint])
        if kind == int(mujoco.mjtJoint.mjJNT_FREE):
            data.qpos[qpos : qpos + 3] = position
            data.qpos[qpos + 3 : qpos + 7] = quaternion
            rotation = np.zeros(9)
            mujoco.mju_quat2Mat(rotation, quaternion)
            data.qvel[dof : dof + 3] = linear
            data.qvel[dof + 3 : dof + 6] = rotation.reshape(3, 3).T @ angular  # free joint: local frame
        elif kind == int(mujoco.mjtJoint.mjJNT_SLIDE):
            axis = model.jnt_axis[joint]
            data.qpos[qpos] = float(offset @ axis)
            data.qvel[dof] = float(linear @ axis)
        elif kind == int(mujoco.mjtJoint.mjJNT_HINGE):
            axis = model.jnt_axis[joint]
            relative = np.zeros(4)
            mujoco.mju_mulQuat(relative, _conjugate(model.body_quat[root]), quaternion)
            data.qpos[qpos] = 2.0 * np.arctan2(float(relative[1:] @ axis), relative[0])
            data.qvel[dof] = float(angular @ axis)
        else:
            raise ValueError(f"unsupported root joint type {kind}")
    data.qpos[list(topology.joint_qpos_addresses)] = state["joint_positions"]
    data.qvel[list(topology.joint_dof_addresses)] = state["joint_velocities"]
    mujoco.mj_forward(model, data)


def _conjugate(quaternion: np.ndarray) -> np.ndarray:
    return np.array([quaternion[0], -quaternion[1], -quaternion[2], -quaternion[3]])

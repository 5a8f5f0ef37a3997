"""One MuJoCo world of a robot and what code that simulates needs to know of it.

:class:`Physics` (in the spirit of dm_control's ``Physics``) owns one ``MjModel``/``MjData`` pair
compiled from MJCF text and knows the control period, the control bounds, the MuJoCo ids and
qpos/dof addresses of the graph's nodes and joints, the actuator strengths (gear scaling) and the
external wrenches. The simulator owns one instance (the simulated world); the oracle owns its own
(a copy that plans); neither touches the other's.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from gn_robot.faults import check_strengths
from gn_robot.layout import pack_state
from gn_robot.robots import RobotSpec, robot_spec
from gn_robot.scene import SHAPES, GeomShape, quaternions_from_matrices
from gn_robot.topology import RobotTopology, topology_from_mjcf

_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_WIDTHS = {_FREE: (7, 6), _BALL: (4, 3)}
"""(qpos, dof) widths of a joint type; 1 and 1 for hinges and slides."""
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)
"""MuJoCo's default geom colour: a geom that keeps it shows its material's colour instead."""


WARNING_PERIOD_S = 5.0
"""A MuJoCo warning of one kind (its text with the numbers left out) is printed at most once per period; the
repeats are counted in the next one printed. Unstable rollouts raise thousands per second."""

_install_lock = threading.Lock()
_repeats_lock = threading.Lock()
_last_printed: dict[str, tuple[float, int]] = {}  # kind -> (monotonic time printed, repeats since)
_NUMBER = re.compile(r"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?")


def install_warning_filter() -> None:
    """Route MuJoCo's warnings through :func:`filtered_warning`, once, for the rest of the process.

    The handler is never swapped back and forth: MuJoCo calls it from the threads of ``mujoco.rollout`` too, and
    replacing a Python handler while one of them is in it aborts the process ("libc++abi: terminating"; the
    oracle's controller did, compiling a new world on one thread while planning on another). A handler that
    someone else installed is left in place.
    """
    with _install_lock:
        if mujoco.get_mju_user_warning() is None:
            mujoco.set_mju_user_warning(filtered_warning)


def load_model(xml: str) -> mujoco.MjModel:
    """Compile MJCF text. Raises ValueError with MuJoCo's message on bad XML.

    MuJoCo 4 deprecates ``settotalmass``, which Gymnasium's half_cheetah.xml uses; that one warning is silenced
    (MuJoCo's own handler would also write MUJOCO_LOG.TXT into the working directory): see
    :func:`install_warning_filter`.
    """
    install_warning_filter()
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except Exception as error:  # mujoco raises ValueError/Exception types that vary by version
        raise ValueError(f"cannot compile MJCF: {error}") from error


def filtered_warning(message: str) -> None:
    """MuJoCo warning handler: drops the known ``settotalmass`` deprecation, prints the others to stderr, each
    kind at most once per :data:`WARNING_PERIOD_S` (thread-safe: rollout threads call it)."""
    if "settotalmass" in message:
        return
    kind = _NUMBER.sub("#", message)
    now = time.monotonic()
    with _repeats_lock:
        printed_at, repeats = _last_printed.get(kind, (-math.inf, 0))
        if now - printed_at < WARNING_PERIOD_S:
            _last_printed[kind] = (printed_at, repeats + 1)
            return
        _last_printed[kind] = (now, 0)
    since = f" ({repeats} more like it in the last {now - printed_at:.0f} s)" if repeats else ""
    print(f"MuJoCo warning: {message}{since}", file=sys.stderr)


class Physics:
    """An ``MjModel``/``MjData`` pair of a robot world (robot plus terrain) and its graph's addresses.

    ``data`` arguments default to the instance's own ``MjData``; the oracle passes scratch data.
    """

    def __init__(self, mjcf: str) -> None:
        self.mjcf = mjcf
        self.model = load_model(mjcf)
        self.data = mujoco.MjData(self.model)
        self.topology: RobotTopology = topology_from_mjcf(mjcf)
        self.spec: RobotSpec = robot_spec(self.topology.robot)
        self._index(self.model)
        self._base_gear = self.model.actuator_gear[:, 0].copy()
        self._strengths = np.ones(self.topology.num_joints)

    def _index(self, model: mujoco.MjModel) -> None:
        topology = self.topology
        body_ids = []
        for name in topology.body_names:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if body < 0 and name.endswith("_link"):  # an unnamed body, called after its first joint
                body = int(model.jnt_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name[: -len("_link")])])
            body_ids.append(int(body))
        self.body_ids: tuple[int, ...] = tuple(body_ids)
        """MuJoCo body id of each node."""
        joint_ids = tuple(int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)) for j in topology.joint_names)
        actuated = tuple(int(model.actuator_trnid[a, 0]) for a in range(model.nu))
        if joint_ids != actuated or any(
            int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) for a in range(model.nu)
        ):
            raise ValueError("the MJCF's actuators do not match its graph (one joint actuator per joint)")
        self.joint_ids: tuple[int, ...] = joint_ids
        """MuJoCo joint id of each actuated joint (actuator order)."""
        self.joint_qpos_addresses = np.array([model.jnt_qposadr[j] for j in joint_ids], dtype=int)
        """[J] index of each actuated joint's position in ``qpos``."""
        self.joint_dof_addresses = np.array([model.jnt_dofadr[j] for j in joint_ids], dtype=int)
        """[J] index of each actuated joint's velocity in ``qvel``."""
        root = self.body_ids[0]
        first_joint = int(model.body_jntadr[root])
        self.root_joint_ids = tuple(range(first_joint, first_joint + int(model.body_jntnum[root])))
        """Joints of the root body (a free joint, or slides then hinges)."""
        self.robot_body_ids = tuple(b for b in range(1, model.nbody) if int(model.body_rootid[b]) == root)
        """Every body of the robot's kinematic tree (nodes and massless links between them)."""
        tree = set(self.robot_body_ids)
        qpos, dofs = [], []
        for joint in range(model.njnt):
            if int(model.jnt_bodyid[joint]) in tree:
                qpos_width, dof_width = _WIDTHS.get(int(model.jnt_type[joint]), (1, 1))
                qpos.extend(range(int(model.jnt_qposadr[joint]), int(model.jnt_qposadr[joint]) + qpos_width))
                dofs.extend(range(int(model.jnt_dofadr[joint]), int(model.jnt_dofadr[joint]) + dof_width))
        self.robot_qpos_addresses = np.array(qpos, dtype=int)
        """qpos indices of every joint of the robot's tree, model order (Gymnasium's ``data.qpos`` on flat)."""
        self.robot_dof_addresses = np.array(dofs, dtype=int)
        """dof indices of every joint of the robot's tree, model order."""
        self.contact_bodies = np.array([0, *self.robot_body_ids])
        """Bodies whose ``cfrc_ext`` enters Ant's contact cost (the world and the robot, as Gymnasium)."""

    # --- constants ---------------------------------------------------------------------------
    @property
    def robot(self) -> str:
        return self.topology.robot

    @property
    def frame_skip(self) -> int:
        return int(self.spec.frame_skip)

    @property
    def dt(self) -> float:
        """Control period (s): frame_skip * timestep."""
        return float(self.model.opt.timestep) * self.frame_skip

    @property
    def action_low(self) -> np.ndarray:
        """[A] lower control bounds (actuator ctrlrange)."""
        return self.model.actuator_ctrlrange[:, 0].copy()

    @property
    def action_high(self) -> np.ndarray:
        """[A] upper control bounds."""
        return self.model.actuator_ctrlrange[:, 1].copy()

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        """``action [..., A]`` clipped to the control range."""
        return np.clip(action, self.action_low, self.action_high)

    def body_id(self, body: str) -> int:
        """MuJoCo body id of graph node ``body``."""
        return self.body_ids[self.topology.body_names.index(body)]

    # --- faults ------------------------------------------------------------------------------
    @property
    def joint_strengths(self) -> np.ndarray:
        """[J] actuator strengths (1 healthy ... 0 no torque), actuator order."""
        return self._strengths.copy()

    def set_joint_strengths(self, strengths: Sequence[float] | np.ndarray) -> None:
        """Scale each actuator's gear: torque = strength * gear0 * ctrl. FaultError if invalid."""
        values = check_strengths([float(s) for s in np.asarray(strengths).reshape(-1)], self.topology.joint_names)
        self._strengths = np.array(values)
        self.model.actuator_gear[:, 0] = self._base_gear * self._strengths

    def write_wrenches(self, wrenches: Mapping[str, np.ndarray], data: mujoco.MjData | None = None) -> None:
        """``xfrc_applied`` = the given world-frame wrenches ``{body: [force(3), torque(3)]}``, zero elsewhere."""
        data = self.data if data is None else data
        data.xfrc_applied[:] = 0.0
        for body, wrench in wrenches.items():
            data.xfrc_applied[self.body_id(body)] = wrench

    # --- scene -------------------------------------------------------------------------------
    def geom_shapes(self) -> tuple[GeomShape, ...]:
        """Shape, size and colour of every geom of the world (robot, floor, terrain blocks), geom id order."""
        model = self.model
        shapes = []
        for geom in range(model.ngeom):
            body = int(model.geom_bodyid[geom])
            rgba = tuple(round(float(v), 6) for v in model.geom_rgba[geom])  # float32 in the model
            material = int(model.geom_matid[geom])
            if material >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
                rgba = tuple(round(float(v), 6) for v in model.mat_rgba[material])
            kind = int(model.geom_type[geom])
            shapes.append(
                GeomShape(
                    geom_id=geom,
                    name=model.geom(geom).name or f"geom_{geom}",
                    body=model.body(body).name or f"body_{body}",
                    shape=SHAPES[kind] if 0 <= kind < len(SHAPES) else "box",
                    size=tuple(float(v) for v in model.geom_size[geom]),
                    rgba=rgba,  # type: ignore[arg-type]
                    moving=int(model.body_weldid[body]) != 0,  # welded to the world body: never moves
                    extent=tuple(float(v) for v in model.geom_aabb[geom, 3:]),
                )
            )
        return tuple(shapes)

    def geom_frames(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World frame of every geom from the data's kinematics: ``positions [G, 3]`` (m, geom centre) and
        ``rotations [G, 3, 3]`` (geom axes in world coordinates)."""
        data = self.data if data is None else data
        return data.geom_xpos.copy(), data.geom_xmat.reshape(-1, 3, 3).copy()

    def geom_poses(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World pose of every geom: ``positions [G, 3]`` (m, geom centre) and ``quaternions [G, 4]`` (w, x, y, z)."""
        positions, rotations = self.geom_frames(data)
        return positions, quaternions_from_matrices(rotations)

    def joint_frames(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``anchors [J, 3]`` (m, world) and unit ``axes [J, 3]`` of the actuated joints, actuator order."""
        data = self.data if data is None else data
        joints = np.asarray(self.joint_ids)
        return data.xanchor[joints].copy(), data.xaxis[joints].copy()

    def centres_of_mass(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """[N, 3] centre of mass of every node (m, world): where a perturbation's wrench acts."""
        data = self.data if data is None else data
        return data.xipos[np.asarray(self.body_ids)].copy()

    # --- state -------------------------------------------------------------------------------
    def forward_position(self, data: mujoco.MjData | None = None) -> float:
        """The x that the v5 reward differentiates: half-cheetah ``qpos[rootx]``, ant the torso's ``xpos``."""
        data = self.data if data is None else data
        if self.robot == "half_cheetah":
            return float(data.qpos[0])
        return float(data.xpos[self.body_ids[0], 0])

    def root_height_and_finite(self, data: mujoco.MjData | None = None) -> tuple[float, np.bool_]:
        """Root height ``qpos[2]`` (m) and whether the robot's qpos and qvel are all finite (Gymnasium's is_healthy)."""
        data = self.data if data is None else data
        qpos, qvel = data.qpos[self.robot_qpos_addresses], data.qvel[self.robot_dof_addresses]
        return float(qpos[2]), np.bool_(np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel)))

    def refresh_kinematics(self, data: mujoco.MjData | None = None) -> None:
        """Positions and velocities of every body from qpos/qvel (what :meth:`body_states` reads)."""
        data = self.data if data is None else data
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        mujoco.mj_comVel(self.model, data)

    def body_states(self, data: mujoco.MjData | None = None) -> dict[str, np.ndarray]:
        """Pose and twist of every node, world frame, from the data's current kinematics.

        Returns ``positions [N,3]`` (m, body frame origin), ``quaternions [N,4]`` (w, x, y, z),
        ``linear_velocities [N,3]`` (m/s, of the body frame origin), ``angular_velocities [N,3]``
        (rad/s), ``joint_positions [J]``, ``joint_velocities [J]``. Needs up-to-date ``xpos``,
        ``xquat``, ``cvel`` and ``subtree_com`` (:meth:`refresh_kinematics`).
        """
        data = self.data if data is None else data
        bodies = np.asarray(self.body_ids)
        positions = data.xpos[bodies].copy()
        # cvel is [angular, linear] at the subtree centre of mass of the tree's root, world-aligned;
        # shift the linear part to the body origin: v(p) = v(c) + w x (p - c).
        com = data.subtree_com[self.model.body_rootid[bodies]]
        angular = data.cvel[bodies, :3].copy()
        linear = data.cvel[bodies, 3:] + np.cross(angular, positions - com)
        return {
            "positions": positions,
            "quaternions": data.xquat[bodies].copy(),
            "linear_velocities": linear,
            "angular_velocities": angular,
            "joint_positions": data.qpos[self.joint_qpos_addresses].copy(),
            "joint_velocities": data.qvel[self.joint_dof_addresses].copy(),
        }

    def state_vector(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """Flat state ``s [S]`` (:mod:`gn_robot.layout`) of the data's current kinematics."""
        return pack_state(self.body_states(data))

    def joint_torques(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """[J] actuator torque (N m, or N for slides) on each actuated joint in the last physics step."""
        data = self.data if data is None else data
        return data.qfrc_actuator[self.joint_dof_addresses].copy()

    def set_robot_state(self, state: dict[str, np.ndarray], data: mujoco.MjData | None = None) -> None:
        """Inverse of :meth:`body_states` for the robot's joints (what a planner needs).

        Writes the root joints from the root node's pose and twist and the actuated joints from the
        joint arrays, then runs mj_forward. Supports a free root joint, or slide joints followed by
        hinge joints at the root body's origin (half-cheetah's rootx, rootz, rooty).
        """
        data = self.data if data is None else data
        model = self.model
        root = self.body_ids[0]
        position = np.asarray(state["positions"][0], dtype=float)
        quaternion = np.asarray(state["quaternions"][0], dtype=float)
        linear = np.asarray(state["linear_velocities"][0], dtype=float)
        angular = np.asarray(state["angular_velocities"][0], dtype=float)
        parent_position = np.zeros(3) if model.body_parentid[root] == 0 else data.xpos[model.body_parentid[root]]
        offset = position - parent_position - model.body_pos[root]
        for joint in self.root_joint_ids:
            qpos, dof = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
            kind = int(model.jnt_type[joint])
            if kind == _FREE:
                data.qpos[qpos : qpos + 3] = position
                data.qpos[qpos + 3 : qpos + 7] = quaternion
                rotation = np.zeros(9)
                mujoco.mju_quat2Mat(rotation, quaternion)
                data.qvel[dof : dof + 3] = linear
                data.qvel[dof + 3 : dof + 6] = rotation.reshape(3, 3).T @ angular  # free joint: local frame
            elif kind == _SLIDE:
                axis = model.jnt_axis[joint]
                data.qpos[qpos] = float(offset @ axis)
                data.qvel[dof] = float(linear @ axis)
            elif kind == _HINGE:
                axis = model.jnt_axis[joint]
                relative = np.zeros(4)
                mujoco.mju_mulQuat(relative, _conjugate(model.body_quat[root]), quaternion)
                data.qpos[qpos] = 2.0 * np.arctan2(float(relative[1:] @ axis), relative[0])
                data.qvel[dof] = float(angular @ axis)
            else:
                raise ValueError(f"unsupported root joint type {kind}")
        data.qpos[self.joint_qpos_addresses] = state["joint_positions"]
        data.qvel[self.joint_dof_addresses] = state["joint_velocities"]
        mujoco.mj_forward(model, data)


def _conjugate(quaternion: np.ndarray) -> np.ndarray:
    return np.array([quaternion[0], -quaternion[1], -quaternion[2], -quaternion[3]])

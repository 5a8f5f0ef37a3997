"""The simulator core: one MuJoCo world, Gymnasium-v5 stepping and reward, and faults.

The :class:`Simulator` owns its ``MjModel``/``MjData``; nothing else touches them. For the same
seed and actions it reproduces ``HalfCheetah-v5``/``Ant-v5`` on flat ground exactly (same reset
noise stream, same ``mj_step(nstep=frame_skip)`` + ``mj_rnePostConstraint``, same reward terms).

Faults are physics, not flags:
- joint strength s scales the actuator's gear, so its torque is s * gear * ctrl (0: none);
- a perturbation writes a world-frame wrench to ``xfrc_applied`` (MuJoCo applies it at the
  body's centre of mass) for a number of physics substeps;
- the terrain rebuilds the world from MJCF (:mod:`gn_sim.terrain`) and resets the episode.
Faults persist across resets until :meth:`Simulator.clear_faults`; terrain until changed.
Invalid requests raise :class:`FaultError` and change nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from gn_sim.config import SimConfig
from gn_sim.layout import pack_state
from gn_sim.robots import RobotTopology, base_mjcf, body_states, load_model, robot_spec, robot_topology
from gn_sim.terrain import TERRAINS, world_mjcf


class FaultError(ValueError):
    """A fault request that cannot be honoured; the message names the problem and the choices."""


@dataclass(frozen=True)
class Perturbation:
    """An external wrench on one graph node, world frame, at its centre of mass."""

    body: str
    force: tuple[float, float, float]
    """N"""
    torque: tuple[float, float, float]
    """N m"""
    remaining_seconds: float
    """Sim time left; negative: until clear_faults."""


@dataclass(frozen=True)
class FaultState:
    """Every fault in force (what ``gn_sim/faults`` publishes)."""

    joint_names: tuple[str, ...]
    joint_strengths: tuple[float, ...]
    perturbations: tuple[Perturbation, ...]
    terrain: str
    terrain_seed: int


@dataclass(frozen=True)
class StepResult:
    """The state reached by a reset (step 0) or a control step."""

    episode: int
    step: int
    sim_time: float
    """Seconds of sim time since the node started (monotonic across resets)."""
    bodies: dict[str, np.ndarray]
    """World-frame node poses/twists and joint states, see :func:`gn_sim.robots.body_states`."""
    applied_action: np.ndarray
    """[A] action applied in the step that led here (clipped); empty at step 0."""
    reward: float
    terminated: bool
    truncated: bool
    joint_torques: np.ndarray
    """[J] actuator torque (N m, or N for slides) on each actuated joint in the last physics step."""

    @property
    def state(self) -> np.ndarray:
        """Flat state vector ``[S]`` (:mod:`gn_sim.layout`)."""
        return pack_state(self.bodies)


class Simulator:
    """A Gymnasium-v5-equivalent half-cheetah/ant with fault injection."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.spec = robot_spec(config.robot)
        self._base_xml = base_mjcf(config.robot)
        self._rng = np.random.default_rng(config.seed)  # == gymnasium's seeding.np_random(seed)
        self._terrain = config.terrain
        self._terrain_seed = int(config.terrain_seed)
        self._build_world()
        self._strengths = np.ones(self.topology.num_joints)
        self._perturbations: dict[str, tuple[np.ndarray, int]] = {}  # body -> (wrench[6], substeps; -1 = forever)
        self._time_offset = 0.0
        self.episode = 0
        self.step_count = 0
        self._last: StepResult | None = None
        self.reset(new_episode=False)

    # --- world -------------------------------------------------------------------------
    def _build_world(self) -> None:
        self.mjcf = world_mjcf(self._base_xml, self._terrain, self._terrain_seed)
        self.model = load_model(self.mjcf)
        self.data = mujoco.MjData(self.model)
        self.topology: RobotTopology = robot_topology(self.model, self.config.robot)
        self._base_gear = self.model.actuator_gear[:, 0].copy()
        self._robot_qpos = _addresses(self.model, self.topology, qpos=True)
        self._robot_dofs = _addresses(self.model, self.topology, qpos=False)
        self._contact_bodies = np.array([0, *self.topology.robot_body_ids])
        self._root = self.topology.body_ids[0]
        self._node_ids = dict(zip(self.topology.body_names, self.topology.body_ids))

    @property
    def dt(self) -> float:
        """Control period (s): frame_skip * timestep."""
        return float(self.model.opt.timestep * self.spec.frame_skip)

    @property
    def action_low(self) -> np.ndarray:
        return self.model.actuator_ctrlrange[:, 0].copy()

    @property
    def action_high(self) -> np.ndarray:
        return self.model.actuator_ctrlrange[:, 1].copy()

    @property
    def sim_time(self) -> float:
        return self._time_offset + float(self.data.time)

    @property
    def last(self) -> StepResult:
        """The most recent reset or step result (the state waiting for an action)."""
        assert self._last is not None
        return self._last

    # --- episode -------------------------------------------------------------------------
    def reset(self, new_episode: bool = True) -> StepResult:
        """Start a new episode with Gymnasium's reset noise; faults and terrain stay."""
        self._time_offset += float(self.data.time)
        mujoco.mj_resetData(self.model, self.data)
        scale = self.spec.reset_noise_scale
        qpos = self.model.qpos0.copy()
        qvel = np.zeros(self.model.nv)
        qpos[self._robot_qpos] += self._rng.uniform(low=-scale, high=scale, size=len(self._robot_qpos))
        qvel[self._robot_dofs] += scale * self._rng.standard_normal(len(self._robot_dofs))
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        if new_episode:
            self.episode += 1
        self.step_count = 0
        self._forward_before = self._forward_position()
        self._last = self._result(np.zeros(0), 0.0, False, False)
        return self._last

    def step(self, action: np.ndarray) -> StepResult:
        """One control step (frame_skip physics steps) with ``action [A]`` clipped to ctrlrange.

        Raises ValueError for a wrong length or a non-finite value (nothing changes then).
        """
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != (self.model.nu,):
            raise ValueError(f"action has {action.size} values; {self.config.robot} needs {self.model.nu}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or infinite values")
        action = np.clip(action, self.action_low, self.action_high)
        self.data.ctrl[:] = action
        frames = self.spec.frame_skip
        if self._perturbations:
            for _ in range(frames):
                self._write_perturbations()
                mujoco.mj_step(self.model, self.data)
                self._advance_perturbations()
            self._write_perturbations()
        else:
            mujoco.mj_step(self.model, self.data, nstep=frames)
        mujoco.mj_rnePostConstraint(self.model, self.data)
        reward, terminated = self._reward(action)
        self.step_count += 1
        truncated = self.step_count >= self.config.episode_steps
        # Gymnasium reads the (one-substep-stale) xpos left by mj_step; keep it for the next
        # reward, then refresh kinematics so that the published state matches qpos/qvel.
        self._forward_before = self._forward_position()
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_comVel(self.model, self.data)
        self._last = self._result(action, reward, terminated, truncated)
        return self._last

    def _forward_position(self) -> float:
        if self.config.robot == "half_cheetah":
            return float(self.data.qpos[0])  # HalfCheetah-v5: rootx
        return float(self.data.xpos[self._root, 0])  # Ant-v5: main body xpos

    def _reward(self, action: np.ndarray) -> tuple[float, bool]:
        spec = self.spec
        velocity = (self._forward_position() - self._forward_before) / self.dt
        healthy = self.is_healthy()
        reward = spec.forward_reward_weight * velocity + spec.healthy_reward * healthy
        reward -= spec.ctrl_cost_weight * float(np.sum(np.square(action)))
        if spec.contact_cost_weight:
            forces = np.clip(self.data.cfrc_ext[self._contact_bodies], *spec.contact_force_range)
            reward -= spec.contact_cost_weight * float(np.sum(np.square(forces)))
        return float(reward), bool(spec.terminate_when_unhealthy and not healthy)

    def is_healthy(self) -> bool:
        """Gymnasium's is_healthy: finite robot state and root height within range."""
        if self.spec.healthy_z_range is None:
            return True
        qpos, qvel = self.data.qpos[self._robot_qpos], self.data.qvel[self._robot_dofs]
        low, high = self.spec.healthy_z_range
        finite = bool(np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel)))
        return finite and low <= float(qpos[2]) <= high

    def _result(self, action: np.ndarray, reward: float, terminated: bool, truncated: bool) -> StepResult:
        return StepResult(
            episode=self.episode,
            step=self.step_count,
            sim_time=self.sim_time,
            bodies=body_states(self.model, self.data, self.topology),
            applied_action=action.copy(),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            joint_torques=self.data.qfrc_actuator[list(self.topology.joint_dof_addresses)].copy(),
        )

    def physics_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the robot's ``qpos`` and ``qvel`` (Gymnasium's ``data.qpos/qvel`` on flat)."""
        return self.data.qpos[self._robot_qpos].copy(), self.data.qvel[self._robot_dofs].copy()

    # --- faults --------------------------------------------------------------------------
    @property
    def faults(self) -> FaultState:
        substep = float(self.model.opt.timestep)
        return FaultState(
            joint_names=self.topology.joint_names,
            joint_strengths=tuple(float(s) for s in self._strengths),
            perturbations=tuple(
                Perturbation(
                    body=body,
                    force=tuple(float(v) for v in wrench[:3]),
                    torque=tuple(float(v) for v in wrench[3:]),
                    remaining_seconds=-1.0 if substeps < 0 else substeps * substep,
                )
                for body, (wrench, substeps) in self._perturbations.items()
            ),
            terrain=self._terrain,
            terrain_seed=self._terrain_seed,
        )

    def cripple_joint(self, joint: str, strength: float) -> None:
        """Scale the torque of actuated ``joint`` by ``strength`` in [0, 1]."""
        names = self.topology.joint_names
        if joint not in names:
            raise FaultError(f"unknown joint {joint!r}; valid joints: {', '.join(names)}")
        if not math.isfinite(strength) or not 0.0 <= strength <= 1.0:
            raise FaultError(f"strength must be a number in [0, 1], got {strength}")
        self._strengths[names.index(joint)] = strength
        self._apply_strengths()

    def _apply_strengths(self) -> None:
        self.model.actuator_gear[:, 0] = self._base_gear * self._strengths

    def apply_perturbation(self, body: str, force: np.ndarray, torque: np.ndarray, duration: float) -> None:
        """World-frame wrench on ``body``'s centre of mass for ``duration`` s (< 0: until cleared).

        The duration is rounded to whole physics substeps (timestep 0.01 s); a second
        perturbation on the same body replaces the first.
        """
        if body not in self._node_ids:
            raise FaultError(f"unknown body {body!r}; valid bodies: {', '.join(self.topology.body_names)}")
        wrench = np.concatenate([np.asarray(force, dtype=float).reshape(3), np.asarray(torque, dtype=float).reshape(3)])
        if not np.all(np.isfinite(wrench)):
            raise FaultError("wrench contains NaN or infinite values")
        if not math.isfinite(duration) or duration == 0.0:
            raise FaultError(
                f"duration must be a finite non-zero number of seconds (negative: until cleared), got {duration}"
            )
        substeps = -1 if duration < 0 else max(1, round(duration / float(self.model.opt.timestep)))
        self._perturbations[body] = (wrench, substeps)
        self._write_perturbations()

    def _write_perturbations(self) -> None:
        self.data.xfrc_applied[:] = 0.0
        for body, (wrench, _) in self._perturbations.items():
            self.data.xfrc_applied[self._node_ids[body]] = wrench

    def _advance_perturbations(self) -> None:
        for body, (wrench, substeps) in list(self._perturbations.items()):
            if substeps < 0:
                continue
            if substeps <= 1:
                del self._perturbations[body]
            else:
                self._perturbations[body] = (wrench, substeps - 1)

    def clear_faults(self) -> None:
        """Strengths back to 1, wrenches removed; the terrain stays."""
        self._strengths[:] = 1.0
        self._apply_strengths()
        self._perturbations.clear()
        self._write_perturbations()

    def set_terrain(self, terrain: str, seed: int) -> StepResult:
        """Rebuild the world on ``terrain`` and reset the episode (faults are carried over)."""
        if terrain not in TERRAINS:
            raise FaultError(f"unknown terrain {terrain!r}; valid terrains: {', '.join(TERRAINS)}")
        if not 0 <= int(seed) < 2**32:
            raise FaultError(f"terrain seed must be in [0, 2^32), got {seed}")
        self._time_offset += float(self.data.time)
        self.data.time = 0.0
        self._terrain, self._terrain_seed = terrain, int(seed)
        self._build_world()
        self._apply_strengths()
        self._write_perturbations()
        return self.reset()


def _addresses(model: mujoco.MjModel, topology: RobotTopology, qpos: bool) -> np.ndarray:
    """qpos (or dof) indices of every joint of the robot's tree, in model order."""
    robot_bodies = set(topology.robot_body_ids)
    indices: list[int] = []
    for joint in range(model.njnt):
        if int(model.jnt_bodyid[joint]) not in robot_bodies:
            continue
        kind = int(model.jnt_type[joint])
        if qpos:
            width = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}.get(kind, 1)
            start = int(model.jnt_qposadr[joint])
        else:
            width = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}.get(kind, 1)
            start = int(model.jnt_dofadr[joint])
        indices.extend(range(start, start + width))
    return np.array(indices, dtype=int)

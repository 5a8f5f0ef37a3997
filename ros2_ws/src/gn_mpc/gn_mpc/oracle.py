"""The oracle: planning on the true MuJoCo model, kept in step with the faults.

:class:`OracleModel` compiles its own ``MjModel``/``MjData`` from the MJCF text that the simulator publishes
(``gn_sim/robot_description``; the terrain comes with it) and never touches the simulator's. Faults follow
``gn_sim/faults`` through :meth:`OracleModel.update_faults`:

- a joint strength ``s`` scales ``actuator_gear`` exactly as :mod:`gn_sim.simulator` does (``gear = s * gear0``);
- a perturbation is written to ``xfrc_applied`` (world frame, at the body's centre of mass) for the physics
  substeps it has left, counted from the sim time of the fault status to the time of the plan.

A plan sets the MuJoCo state from the state vector with :func:`gn_sim.robots.set_robot_state` (the robot's
joints; other bodies such as terrain blocks at rest at their reference position) and rolls out every candidate
with ``mujoco.rollout`` (a thread pool), ``frame_skip`` physics steps per control step (the control sequence is
repeated ``frame_skip`` times).

The return is the simulator's reward summed over the horizon, with two documented differences, both on the ant:

- the forward velocity uses the refreshed torso ``x`` (``qpos``) of consecutive control steps, while the
  simulator (as Gymnasium) reads ``data.xpos`` left by ``mj_step``, the kinematics of the last RK4 stage; the
  gap is 1.6e-3 per step in the median (max 0.11) and telescopes over a horizon (``tests/test_mpc_rewards.py``);
- the contact cost (at most 0.042 per step) is left out: ``mujoco.rollout`` returns states, not ``cfrc_ext``,
  and recomputing it would cost one ``mj_forward`` per candidate and step.

So the oracle optimises the same objective as the learned model (:mod:`gn_mpc.rewards`), on exact dynamics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout

from gn_mpc.objective import Objective
from gn_sim.layout import pack_state, unpack_state
from gn_sim.robots import (
    ROBOTS,
    body_states,
    load_model,
    robot_from_model_names,
    robot_spec,
    robot_topology,
    set_robot_state,
)
from gn_sim.simulator import Perturbation

_FULL = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_CTRL_XFRC = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_XFRC_APPLIED)


@dataclass(frozen=True)
class OracleConfig:
    """Threads and memory of the oracle's MuJoCo rollouts."""

    threads: int = 2
    """Threads of the ``mujoco.rollout`` pool (0 or 1: roll out on the calling thread)."""
    max_buffer_mb: float = 64.0
    """Bound on the rollout buffers (candidates x physics steps x (MuJoCo state + controls), float64); larger
    batches are rolled out in chunks of candidates."""
    jobs_per_thread: int = 4
    """The candidates of a chunk are split into ``threads * jobs_per_thread`` jobs of the thread pool."""

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if not self.max_buffer_mb > 0:
            raise ValueError(f"max_buffer_mb must be > 0, got {self.max_buffer_mb}")
        if self.jobs_per_thread < 1:
            raise ValueError(f"jobs_per_thread must be >= 1, got {self.jobs_per_thread}")


class OracleModel:
    """The true dynamics and reward of the simulated world (MJCF text), with the simulator's faults.

    Use :meth:`objective` for planning (batched MuJoCo rollouts); :meth:`predict_next` makes it a
    :class:`gn_mpc.objective.DynamicsModel` too (one control step, slow: for checks, not for planning).
    A new ``robot_description`` (terrain change) needs a new OracleModel and the faults again.
    """

    def __init__(self, mjcf: str, config: OracleConfig = OracleConfig()) -> None:
        self.config = config
        self.mjcf = mjcf
        self.model = load_model(mjcf)
        robot = robot_from_model_names(self.model)
        if robot not in ROBOTS:
            raise ValueError(f"MJCF is none of the known robots: {', '.join(ROBOTS)}")
        self.robot = robot
        self.spec = robot_spec(robot)
        self.topology = robot_topology(self.model, robot)
        self.frame_skip = int(self.spec.frame_skip)
        self._base_gear = self.model.actuator_gear[:, 0].copy()
        self._strengths = np.ones(self.topology.num_joints)
        self._perturbations: tuple[Perturbation, ...] = ()
        self._fault_time: float | None = None
        self._scratch = mujoco.MjData(self.model)
        self._thread_data = [mujoco.MjData(self.model) for _ in range(max(1, config.threads))]
        self._pool = mj_rollout.Rollout(nthread=config.threads if config.threads > 1 else 0)
        self._state_size = mujoco.mj_stateSize(self.model, _FULL)
        self._xfrc_size = 6 * self.model.nbody
        self._index_robot_state()

    def _index_robot_state(self) -> None:
        """Indices into the FULLPHYSICS state vector [time, qpos, qvel, ...] that the reward needs."""
        model, topology = self.model, self.topology
        qpos_start = mujoco.mj_stateSize(model, int(mujoco.mjtState.mjSTATE_TIME))
        qvel_start = qpos_start + model.nq
        robot_bodies = set(topology.robot_body_ids)
        qpos_indices: list[int] = []
        qvel_indices: list[int] = []
        widths = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}
        for joint in range(model.njnt):
            if int(model.jnt_bodyid[joint]) in robot_bodies:
                qpos_width, dof_width = widths.get(int(model.jnt_type[joint]), (1, 1))
                qpos_indices.extend(range(int(model.jnt_qposadr[joint]), int(model.jnt_qposadr[joint]) + qpos_width))
                qvel_indices.extend(range(int(model.jnt_dofadr[joint]), int(model.jnt_dofadr[joint]) + dof_width))
        self._robot_indices = np.concatenate(
            [qpos_start + np.asarray(qpos_indices), qvel_start + np.asarray(qvel_indices)]
        )
        root_joint = topology.root_joint_ids[0]
        root_address = qpos_start + int(model.jnt_qposadr[root_joint])
        root_type = int(model.jnt_type[root_joint])
        if root_type == int(mujoco.mjtJoint.mjJNT_FREE):
            # Free joint: qpos is the torso's world position (x, y, z), i.e. node 0's x and z.
            self._forward_index = root_address
            self._height_index: int | None = root_address + 2
        elif root_type == int(mujoco.mjtJoint.mjJNT_SLIDE) and np.allclose(model.jnt_axis[root_joint], [1, 0, 0]):
            # Half-cheetah: rootx slides along world x from the torso's reference position.
            self._forward_index = root_address
            self._height_index = None
        else:
            raise ValueError("the oracle needs a free root joint or an x slide joint first")

    # --- properties ------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Control period (s): frame_skip * timestep."""
        return float(self.model.opt.timestep) * self.frame_skip

    @property
    def action_low(self) -> np.ndarray:
        return self.model.actuator_ctrlrange[:, 0].copy()

    @property
    def action_high(self) -> np.ndarray:
        return self.model.actuator_ctrlrange[:, 1].copy()

    @property
    def joint_strengths(self) -> np.ndarray:
        """[J] current strengths, actuator order."""
        return self._strengths.copy()

    # --- faults ----------------------------------------------------------------------------
    def update_faults(
        self,
        joint_strengths: Mapping[str, float] | Sequence[float] | np.ndarray | None = None,
        perturbations: Sequence[Perturbation] = (),
        time: float | None = None,
    ) -> None:
        """Take over the simulator's faults (what ``gn_sim/faults`` publishes).

        ``joint_strengths``: ``{joint name: strength}`` (joints not named stay as they are) or one value per
        actuated joint in actuator order; None keeps them. ``perturbations``: every wrench in force
        (:class:`gn_sim.simulator.Perturbation`: body, force N, torque N m, world frame at the COM,
        ``remaining_seconds`` < 0 = until cleared); it replaces the previous set. ``time``: sim time (s) at
        which ``remaining_seconds`` held (the FaultStatus stamp); plans at a later ``time`` count down from it.
        Raises ValueError for unknown names, strengths outside [0, 1] or non-finite values (nothing changes).
        """
        strengths = self._strengths.copy()
        names = self.topology.joint_names
        if isinstance(joint_strengths, Mapping):
            for name, value in joint_strengths.items():
                if name not in names:
                    raise ValueError(f"unknown joint {name!r}; valid joints: {', '.join(names)}")
                strengths[names.index(name)] = float(value)
        elif joint_strengths is not None:
            values = np.asarray(joint_strengths, dtype=float).reshape(-1)
            if values.size != len(names):
                raise ValueError(f"{values.size} joint strengths for {len(names)} joints")
            strengths = values.copy()
        if not np.all(np.isfinite(strengths)) or np.any(strengths < 0.0) or np.any(strengths > 1.0):
            raise ValueError(f"joint strengths must be in [0, 1], got {strengths.tolist()}")
        bodies = self.topology.body_names
        for perturbation in perturbations:
            if perturbation.body not in bodies:
                raise ValueError(f"unknown body {perturbation.body!r}; valid bodies: {', '.join(bodies)}")
            wrench = [*perturbation.force, *perturbation.torque, perturbation.remaining_seconds]
            if len(wrench) != 7 or not all(math.isfinite(v) for v in wrench):
                raise ValueError(f"perturbation of {perturbation.body!r} needs finite 3-vectors and duration")
        if time is not None and not math.isfinite(time):
            raise ValueError("time must be finite")
        self._strengths = strengths
        self.model.actuator_gear[:, 0] = self._base_gear * self._strengths
        self._perturbations = tuple(perturbations)
        self._fault_time = time

    def clear_faults(self) -> None:
        """Strengths back to 1, no wrenches (as ``gn_sim/clear_faults``)."""
        self.update_faults(np.ones(self.topology.num_joints), (), None)

    def _wrench_schedule(self, substeps: int, time: float | None) -> np.ndarray:
        """[n, nbody * 6] xfrc_applied of the first n <= substeps physics steps (n = 0: no wrench in force)."""
        timestep = float(self.model.opt.timestep)
        elapsed = 0 if time is None or self._fault_time is None else round((time - self._fault_time) / timestep)
        active: list[tuple[int, np.ndarray, int]] = []
        for perturbation in self._perturbations:
            if perturbation.remaining_seconds < 0:
                left = substeps
            else:
                left = min(substeps, max(1, round(perturbation.remaining_seconds / timestep)) - max(0, elapsed))
            if left > 0:
                body = self.topology.body_ids[self.topology.body_names.index(perturbation.body)]
                active.append((body, np.array([*perturbation.force, *perturbation.torque], dtype=float), left))
        length = max((left for _, _, left in active), default=0)
        schedule = np.zeros((length, self.model.nbody, 6))
        for body, wrench, left in active:
            schedule[:left, body] += wrench
        return schedule.reshape(length, self._xfrc_size)

    # --- state -----------------------------------------------------------------------------
    def physics_state(self, state: np.ndarray | torch.Tensor) -> np.ndarray:
        """``s [S]`` -> MuJoCo FULLPHYSICS state ``[nstate]`` (robot joints set, other bodies at rest)."""
        state = _as_numpy(state).reshape(-1)
        if state.shape != (self.topology.state_dim,):
            raise ValueError(f"state has {state.size} values; {self.robot} needs {self.topology.state_dim}")
        if not np.all(np.isfinite(state)):
            raise ValueError("state contains NaN or infinite values")
        data = self._scratch
        mujoco.mj_resetData(self.model, data)
        set_robot_state(self.model, data, self.topology, unpack_state(state, self.topology.num_nodes))
        physics = np.empty(self._state_size)
        mujoco.mj_getState(self.model, data, physics, _FULL)
        return physics

    def state_from_physics(self, physics: np.ndarray) -> np.ndarray:
        """MuJoCo FULLPHYSICS state -> ``s [S]`` with refreshed kinematics (as the simulator publishes)."""
        data = self._scratch
        mujoco.mj_setState(self.model, data, np.asarray(physics, dtype=float), _FULL)
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        mujoco.mj_comVel(self.model, data)
        return pack_state(body_states(self.model, data, self.topology))

    # --- rollouts --------------------------------------------------------------------------
    def rollout_physics(self, initial: np.ndarray, controls: np.ndarray, schedule: np.ndarray) -> np.ndarray:
        """MuJoCo states ``[B, T, nstate]`` after each of T physics steps of ``controls [B, T, nu]``
        from the FULLPHYSICS states ``initial [B or 1, nstate]``; ``schedule [n, nbody * 6]`` is the
        xfrc_applied of the first n steps (the same for every candidate)."""
        batch, steps, _ = controls.shape
        initial = np.ascontiguousarray(np.broadcast_to(initial, (batch, self._state_size)))
        out = np.empty((batch, steps, self._state_size))
        wrenched = min(len(schedule), steps)
        if wrenched:
            control = np.concatenate(
                [controls[:, :wrenched], np.broadcast_to(schedule[:wrenched], (batch, wrenched, self._xfrc_size))],
                axis=2,
            )
            out[:, :wrenched] = self._run(initial, np.ascontiguousarray(control), _CTRL_XFRC)
            initial = np.ascontiguousarray(out[:, wrenched - 1])
        if wrenched < steps:
            out[:, wrenched:] = self._run(initial, np.ascontiguousarray(controls[:, wrenched:]), _CTRL)
        return out

    def _run(self, initial: np.ndarray, control: np.ndarray, spec: int) -> np.ndarray:
        batch = control.shape[0]
        threads = len(self._thread_data) if self.config.threads > 1 else 1
        chunk = max(1, batch // (threads * self.config.jobs_per_thread))
        states, _ = self._pool.rollout(
            self.model,
            self._thread_data if threads > 1 else self._thread_data[0],
            initial,
            control,
            control_spec=spec,
            chunk_size=chunk,
        )
        return states

    def returns(self, state: np.ndarray | torch.Tensor, actions: np.ndarray, time: float | None = None) -> np.ndarray:
        """Return ``[B]`` (float64) of ``actions [B, H, A]`` from ``state [S]`` at sim time ``time``.

        Per control step: ``w_f (x_{t+1} - x_t) / dt + healthy_reward * healthy - w_c |a_t|^2`` with ``x`` the
        torso's world x (refreshed), healthy = finite robot qpos/qvel and root z in range; a terminal step
        (Ant: unhealthy) counts, later steps do not. Non-finite returns become -inf.
        """
        actions = np.clip(np.asarray(actions, dtype=float), self.action_low, self.action_high)
        if actions.ndim != 3 or actions.shape[2] != self.model.nu:
            raise ValueError(f"actions must be [B, H, {self.model.nu}], got {actions.shape}")
        batch, horizon, _ = actions.shape
        initial = self.physics_state(state)
        steps = horizon * self.frame_skip
        schedule = self._wrench_schedule(steps, time)
        control_width = self.model.nu + (self._xfrc_size if len(schedule) else 0)
        row_bytes = steps * (self._state_size + control_width) * 8
        chunk = max(1, int(self.config.max_buffer_mb * 2**20 // row_bytes))
        returns = np.empty(batch)
        for first in range(0, batch, chunk):
            block = actions[first : first + chunk]
            controls = np.repeat(block, self.frame_skip, axis=1)
            states = self.rollout_physics(initial[None], controls, schedule)
            ends = states[:, self.frame_skip - 1 :: self.frame_skip]  # [b, H, nstate] after each control step
            returns[first : first + chunk] = self._sum_rewards(initial, ends, block)
        return np.where(np.isfinite(returns), returns, -np.inf)

    def _sum_rewards(self, initial: np.ndarray, ends: np.ndarray, actions: np.ndarray) -> np.ndarray:
        spec = self.spec
        forward = np.concatenate(
            [np.broadcast_to(initial[self._forward_index], (ends.shape[0], 1)), ends[:, :, self._forward_index]], axis=1
        )
        rewards = spec.forward_reward_weight * np.diff(forward, axis=1) / self.dt
        rewards -= spec.ctrl_cost_weight * np.sum(np.square(actions), axis=2)
        if spec.healthy_z_range is None or self._height_index is None:
            return rewards.sum(axis=1)
        low, high = spec.healthy_z_range
        height = ends[:, :, self._height_index]
        with np.errstate(invalid="ignore"):
            healthy = np.all(np.isfinite(ends[:, :, self._robot_indices]), axis=2) & (height >= low) & (height <= high)
        rewards = rewards + spec.healthy_reward * healthy
        if spec.terminate_when_unhealthy:
            # alive before step t: no earlier step was terminal.
            terminal = ~healthy
            ended_before = np.cumsum(terminal, axis=1)[:, :-1] > 0
            alive = np.concatenate([np.ones((ends.shape[0], 1), dtype=bool), ~ended_before], axis=1)
            rewards = np.where(alive, rewards, 0.0)
        return rewards.sum(axis=1)

    def objective(self, state: np.ndarray | torch.Tensor, time: float | None = None) -> Objective:
        """The planning objective from ``state [S]`` at sim time ``time`` (for the perturbation countdown):
        ``actions [B, H, A]`` (torch) -> returns ``[B]`` float32 on the actions' device (-1e6 if not finite)."""
        initial_state = _as_numpy(state).copy()

        def objective(actions: torch.Tensor) -> torch.Tensor:
            values = self.returns(initial_state, actions.detach().to("cpu", torch.float64).numpy(), time)
            values = np.where(np.isfinite(values), values, -1.0e6)
            return torch.as_tensor(values, dtype=torch.float32).to(actions.device)

        return objective

    def predict_next(self, state: torch.Tensor, action: torch.Tensor, time: float | None = None) -> torch.Tensor:
        """One control step of the true model: ``state [B, S]``, ``action [B, A]`` -> ``next_state [B, S]``
        (refreshed kinematics, as published). Wrenches in force at ``time`` act during the step."""
        states = _as_numpy(state).reshape(-1, self.topology.state_dim)
        actions = np.clip(_as_numpy(action).reshape(states.shape[0], -1), self.action_low, self.action_high)
        initial = np.stack([self.physics_state(row) for row in states])
        controls = np.repeat(actions[:, None, :], self.frame_skip, axis=1)
        ends = self.rollout_physics(initial, controls, self._wrench_schedule(self.frame_skip, time))[:, -1]
        result = np.stack([self.state_from_physics(row) for row in ends])
        if isinstance(state, torch.Tensor):
            return torch.as_tensor(result, dtype=state.dtype, device=state.device)
        return torch.as_tensor(result)

    def close(self) -> None:
        """Stop the rollout thread pool."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> OracleModel:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _as_numpy(values: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(values, torch.Tensor):
        return values.detach().to("cpu", torch.float64).numpy()
    return np.asarray(values, dtype=float)

"""The oracle: planning on the true MuJoCo model, kept in step with the faults.

:class:`OracleModel` owns its own :class:`gn_robot.physics.Physics` (``MjModel``/``MjData``), compiled from
the MJCF text that the simulator publishes (``gn_sim/robot_description``; the terrain comes with it), and never
touches the simulator's. Faults follow ``gn_sim/faults`` through :meth:`OracleModel.update_faults`:

- a joint strength ``s`` scales ``actuator_gear`` through the same Physics code as the simulator's;
- a perturbation is written to ``xfrc_applied`` (world frame, at the body's centre of mass) for the physics
  substeps it has left, counted from the sim time of the fault status to the time of the plan.

A plan sets the MuJoCo state from the state vector with :meth:`gn_robot.physics.Physics.set_robot_state` (the robot's
joints; other bodies such as terrain blocks at rest at their reference position) and rolls out every candidate
with ``mujoco.rollout`` (a thread pool), ``frame_skip`` physics steps per control step (the control sequence is
repeated ``frame_skip`` times).

The return is the simulator's reward summed over the horizon, with two documented differences, both on the ant:

- the forward velocity uses the refreshed torso ``x`` (``qpos``) of consecutive control steps, while the
  simulator (as Gymnasium) reads ``data.xpos`` left by ``mj_step``, the kinematics of the last RK4 stage; the
  gap is 1.6e-3 per step in the median (max 0.11) and telescopes over a horizon (``tests/test_mpc_rewards.py``);
- the contact cost (at most 0.042 per step) is left out: ``mujoco.rollout`` returns states, not ``cfrc_ext``,
  and recomputing it would cost one ``mj_forward`` per candidate and step.

The reward is :func:`gn_robot.reward.v5_reward`, the one definition the simulator and the learned-model
planner use, so the oracle optimises the same objective as the learned model, on exact dynamics.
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
from gn_robot.faults import FaultError, Perturbation, check_joint, check_perturbation, check_strengths
from gn_robot.layout import unpack_state
from gn_robot.physics import Physics
from gn_robot.reward import healthy, v5_reward

_FULL = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_CTRL_XFRC = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_XFRC_APPLIED)


MAX_STATE_MAGNITUDE = 1e6
"""Largest absolute state value (m, rad, m/s, rad/s) the oracle simulates."""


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
        self.physics = Physics(mjcf)
        self.mjcf = mjcf
        self.model = self.physics.model
        self.robot = self.physics.robot
        self.spec = self.physics.spec
        self.topology = self.physics.topology
        self.frame_skip = self.physics.frame_skip
        self._perturbations: tuple[Perturbation, ...] = ()
        self._fault_time: float | None = None
        self._scratch = self.physics.data
        self._thread_data = [mujoco.MjData(self.model) for _ in range(max(1, config.threads))]
        # The rollout pool starts with the first rollout, on the thread that plans: mujoco's thread pool is
        # not thread-safe, and a node builds oracles on its executor thread while another one plans.
        self._pool: mj_rollout.Rollout | None = None
        self._state_size = mujoco.mj_stateSize(self.model, _FULL)
        self._xfrc_size = 6 * self.model.nbody
        self._index_robot_state()

    def _index_robot_state(self) -> None:
        """Indices into the FULLPHYSICS state vector [time, qpos, qvel, ...] that the reward needs."""
        model, physics = self.model, self.physics
        qpos_start = mujoco.mj_stateSize(model, int(mujoco.mjtState.mjSTATE_TIME))
        qvel_start = qpos_start + model.nq
        self._robot_indices = np.concatenate(
            [qpos_start + physics.robot_qpos_addresses, qvel_start + physics.robot_dof_addresses]
        )
        root_joint = physics.root_joint_ids[0]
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
    def joint_strengths(self) -> np.ndarray:
        """[J] current strengths, actuator order."""
        return self.physics.joint_strengths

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
        names = self.topology.joint_names
        strengths = self.physics.joint_strengths
        try:
            if isinstance(joint_strengths, Mapping):
                for name, value in joint_strengths.items():
                    strengths[check_joint(name, names)] = float(value)
            elif joint_strengths is not None:
                strengths = np.asarray(joint_strengths, dtype=float).reshape(-1)
            strengths = np.array(check_strengths(list(strengths), names))
            for perturbation in perturbations:
                check_perturbation(perturbation, self.topology.body_names)
        except FaultError as error:
            raise ValueError(str(error)) from error
        if time is not None and not math.isfinite(time):
            raise ValueError("time must be finite")
        self.physics.set_joint_strengths(strengths)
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
                # bounded before rounding: a huge finite remaining time must not overflow round()
                total = max(1, round(min(perturbation.remaining_seconds / timestep, 2.0**62)))
                left = min(substeps, total - max(0, elapsed))
            if left > 0:
                body = self.physics.body_id(perturbation.body)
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
        if np.max(np.abs(state), initial=0.0) > MAX_STATE_MAGNITUDE:
            # MuJoCo errors inside the rollout pool's threads cannot be caught: they end the process.
            raise ValueError(f"state has values beyond {MAX_STATE_MAGNITUDE:g}: not a state of the robot")
        data = self._scratch
        mujoco.mj_resetData(self.model, data)
        self.physics.set_robot_state(unpack_state(state, self.topology.num_nodes), data)
        physics = np.empty(self._state_size)
        mujoco.mj_getState(self.model, data, physics, _FULL)
        return physics

    def state_from_physics(self, physics: np.ndarray) -> np.ndarray:
        """MuJoCo FULLPHYSICS state -> ``s [S]`` with refreshed kinematics (as the simulator publishes)."""
        data = self._scratch
        mujoco.mj_setState(self.model, data, np.asarray(physics, dtype=float), _FULL)
        self.physics.refresh_kinematics(data)
        return self.physics.state_vector(data)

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
        if self._pool is None:
            self._pool = mj_rollout.Rollout(nthread=self.config.threads if self.config.threads > 1 else 0)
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
        actions = self.physics.clip_action(np.asarray(actions, dtype=float))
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
        forward = np.concatenate(
            [np.broadcast_to(initial[self._forward_index], (ends.shape[0], 1)), ends[:, :, self._forward_index]], axis=1
        )
        mask = None
        if self._height_index is not None:
            with np.errstate(invalid="ignore"):
                finite = np.all(np.isfinite(ends[:, :, self._robot_indices]), axis=2)
                mask = healthy(self.spec, ends[:, :, self._height_index], finite)
        rewards, terminated = v5_reward(self.spec, self.physics.dt, forward[:, :-1], forward[:, 1:], actions, mask)
        if terminated is not None:
            # alive before step t: no earlier step was terminal.
            ended_before = np.cumsum(terminated, axis=1)[:, :-1] > 0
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

    def predict_trajectory(
        self, state: np.ndarray | torch.Tensor, actions: np.ndarray | torch.Tensor, time: float | None = None
    ) -> np.ndarray:
        """The states ``[H + 1, S]`` the true model goes through along ``actions [H, A]`` from ``state [S]`` at sim
        time ``time`` (wrenches in force then act as in :meth:`returns`); row 0 is ``state`` itself. One rollout."""
        first = _as_numpy(state).reshape(-1)
        actions = self.physics.clip_action(_as_numpy(actions).reshape(-1, self.model.nu))
        steps = actions.shape[0] * self.frame_skip
        controls = np.repeat(actions[None], self.frame_skip, axis=1)
        states = self.rollout_physics(self.physics_state(first)[None], controls, self._wrench_schedule(steps, time))
        ends = states[0, self.frame_skip - 1 :: self.frame_skip]
        return np.stack([first, *(self.state_from_physics(row) for row in ends)])

    def predict_next(self, state: torch.Tensor, action: torch.Tensor, time: float | None = None) -> torch.Tensor:
        """One control step of the true model: ``state [B, S]``, ``action [B, A]`` -> ``next_state [B, S]``
        (refreshed kinematics, as published). Wrenches in force at ``time`` act during the step."""
        states = _as_numpy(state).reshape(-1, self.topology.state_dim)
        actions = self.physics.clip_action(_as_numpy(action).reshape(states.shape[0], -1))
        initial = np.stack([self.physics_state(row) for row in states])
        controls = np.repeat(actions[:, None, :], self.frame_skip, axis=1)
        ends = self.rollout_physics(initial, controls, self._wrench_schedule(self.frame_skip, time))[:, -1]
        result = np.stack([self.state_from_physics(row) for row in ends])
        if isinstance(state, torch.Tensor):
            return torch.as_tensor(result, dtype=state.dtype, device=state.device)
        return torch.as_tensor(result)

    def close(self) -> None:
        """Stop the rollout thread pool (if a rollout started it); call it on the thread that planned."""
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

"""``mpc_node``: plans one action per ``gn_sim/state`` on the latest model (thin wiring around gn_mpc).

After a planned action it publishes ``gn_mpc/predicted_path`` (at most ``path_rate`` per second): the root
body's poses along the chosen sequence as the model predicts them (:func:`gn_mpc.objective.predict_trajectory`,
or the oracle's rollout).

The subscription callbacks only store the newest state, swap in new weights, or update the
oracle's faults; planning runs in its own thread on the newest state, so a weights message
never delays a reply and, in ``realtime`` simulation, stale states are skipped.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from gn_interfaces.msg import Action, FaultStatus, ModelWeights, RobotState
from nav_msgs.msg import Path
from rclpy.node import Node
from std_msgs.msg import String

from gn_model.model import keep_freed_memory
from gn_model.serialisation import model_from_bytes
from gn_mpc.config import PARAMETER_CHOICES, PARAMETER_RANGES, MPCConfig
from gn_mpc.objective import DynamicsModel, build_objective, predict_trajectory
from gn_mpc.planners import Planner, make_planner, planner_config
from gn_robot.layout import unpack_state
from gn_robot.reward import TaskReward
from gn_robot.robots import CONTROL_DT
from gn_robot.topology import RobotTopology, actuation_from_mjcf, robot_topology, topology_from_mjcf
from gn_ros.messages import faults_from_msg, state_vector_from_msg
from gn_ros.node_tools import (
    ACTION_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    PATH_QOS,
    STATE_QOS,
    ReaderGate,
    SubscriberGate,
    declare_config,
    diagnostics,
    spin_node,
)
from gn_ros.visual import path_msg

if TYPE_CHECKING:
    from gn_mpc.oracle import OracleModel

PLAN_TIME_WINDOW = 200
MAX_STATE_MAGNITUDE = 1e6
"""States with a larger value (m, rad, m/s, rad/s) are refused: no robot state is that large, and MuJoCo
fed with one (the oracle) can fail inside its rollout threads, where the error ends the process."""
WARN_PERIOD_S = 5.0


class MPCNode(Node):
    def __init__(self) -> None:
        super().__init__("gn_mpc")
        self.config: MPCConfig = declare_config(
            self,
            MPCConfig,
            ranges=PARAMETER_RANGES,
            choices=PARAMETER_CHOICES,
        )
        self.device = torch.device(self.config.device)
        torch.set_num_threads(self.config.torch_threads)
        keep_freed_memory()  # a planning process: no page faults on the activations of every plan step
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {self.config.device!r} requested but CUDA is not available")
        self.rng = np.random.default_rng(self.config.seed)
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.running = True
        self.pending: RobotState | None = None
        self.learned_model = None
        self.weights_version = 0
        self.oracle: OracleModel | None = None
        self.topology: RobotTopology | None = None
        self.retired_oracles: list[OracleModel] = []
        self.faults_changed = False  # new faults for the oracle, applied by the planning thread
        self.faults = None
        self.fault_time: float | None = None
        self.action_low: np.ndarray | None = None
        self.action_high: np.ndarray | None = None
        self.planner: Planner | None = None
        self.planner_bounds: tuple[np.ndarray, np.ndarray] | None = None
        self.answered_key: tuple[int, int] | None = None
        self.answered_action: list[float] = []
        self.current_episode: int | None = None
        self.states_answered = 0
        self.planned_from_step = -1  # global step of the first state answered by a plan (-1: none yet)
        self.plan_ms: deque[float] = deque(maxlen=PLAN_TIME_WINDOW)
        self.predicted_return = math.nan
        self.mode = "random"
        self.control_dt = CONTROL_DT
        self.reward: TaskReward | None = None
        self.used_version = 0
        self.waiting_for_weights = False
        self.last_path_time = -math.inf  # time.monotonic() of the last predicted path

        self.action_pub = self.create_publisher(Action, "gn_sim/action", ACTION_QOS)
        self.action_gate = SubscriberGate(
            self, self.action_pub, self.config.action_subscribers, self.config.subscriber_timeout
        )
        self.reader_gate = ReaderGate(self, self.config.state_reader, self.config.subscriber_timeout)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        self.path_pub = self.create_publisher(Path, "gn_mpc/predicted_path", PATH_QOS)
        self.create_subscription(RobotState, "gn_sim/state", self.on_state, STATE_QOS)
        self.create_subscription(ModelWeights, "gn_model/weights", self.on_weights, LATCHED_QOS)
        self.create_subscription(String, "gn_sim/robot_description", self.on_description, LATCHED_QOS)
        self.create_subscription(FaultStatus, "gn_sim/faults", self.on_faults, LATCHED_QOS)
        self.create_timer(1.0, self.on_diagnostics_timer)
        self.thread = threading.Thread(target=self.planning_loop, name="gn_mpc-planning", daemon=True)
        self.thread.start()
        self.get_logger().info(
            f"{self.config.planner} on the {self.config.model} model: K={self.config.candidates}, "
            f"H={self.config.horizon}, {self.config.iterations} iterations, {self.config.random_steps} random steps"
        )

    # --- inputs (executor thread) -------------------------------------------------------
    def on_state(self, msg: RobotState) -> None:
        with self.lock:
            self.pending = msg
        self.wake.set()

    def on_weights(self, msg: ModelWeights) -> None:
        try:
            model = model_from_bytes(bytes(msg.data), self.device)
            if model.architecture != msg.architecture or model.structure.robot != msg.robot:
                raise ValueError(
                    f"the message says {msg.architecture!r} for {msg.robot!r} but holds a {model.architecture!r} "
                    f"model of {model.structure.robot!r}"
                )
            with self.lock:
                topology = self.topology
            if topology is not None and model.structure != topology:
                raise ValueError(
                    f"the weights are for the graph of {model.structure.robot!r} ({model.structure.num_nodes} bodies, "
                    f"{model.structure.num_joints} joints), not the simulated {topology.robot!r} "
                    f"({topology.num_nodes} bodies, {topology.num_joints} joints)"
                )
        except (ValueError, RuntimeError, KeyError, TypeError) as error:
            self.get_logger().error(f"ignored weights v{msg.version}: {error}; keeping v{self.weights_version}")
            return
        with self.lock:
            self.learned_model, self.weights_version = model, int(msg.version)
        self.get_logger().info(f"weights v{msg.version} ({msg.architecture}, {msg.dataset_size} transitions)")

    def on_description(self, msg: String) -> None:
        try:
            actuation = actuation_from_mjcf(msg.data)
            topology = topology_from_mjcf(msg.data)
            oracle = None
            if self.config.model == "oracle":
                from gn_mpc.oracle import OracleModel  # MuJoCo only where the oracle simulates

                oracle = OracleModel(msg.data)
        except ValueError as error:
            self.get_logger().error(f"ignored robot_description: {error}")
            return
        with self.lock:
            if self.learned_model is not None and self.learned_model.structure != topology:
                self.get_logger().error(
                    f"the new robot_description ({topology.robot}) does not match weights v{self.weights_version}; "
                    "dropping them until matching weights arrive"
                )
                self.learned_model = None
            self.topology = topology
            self.action_low = np.array(actuation.action_low)
            self.action_high = np.array(actuation.action_high)
            self.control_dt = actuation.control_dt
            self.reward = None
            if self.oracle is not None:
                self.retired_oracles.append(self.oracle)  # the planning thread may be using it: closed there
            self.oracle = oracle
            self.faults_changed = True

    def on_faults(self, msg: FaultStatus) -> None:
        with self.lock:
            self.faults = faults_from_msg(msg)
            self.fault_time = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self.faults_changed = True

    def _apply_faults(self) -> None:
        """Planning thread only: the oracle's model must not change under a running rollout."""
        with self.lock:
            if not self.faults_changed or self.oracle is None or self.faults is None:
                return
            self.faults_changed = False
            oracle, faults, fault_time = self.oracle, self.faults, self.fault_time
        try:
            strengths = dict(zip(faults.joint_names, faults.joint_strengths))
            oracle.update_faults(strengths, faults.perturbations, fault_time)
        except ValueError as error:
            self.get_logger().error(f"oracle ignored faults: {error}")

    # --- planning (own thread) ------------------------------------------------------------
    def planning_loop(self) -> None:
        while self.running:
            if not self.wake.wait(0.1):
                continue
            self.wake.clear()
            with self.lock:
                msg, self.pending = self.pending, None
                retired, self.retired_oracles = self.retired_oracles, []
            for old_oracle in retired:  # replaced by a new description; no plan of this thread uses them now
                old_oracle.close()
            self._apply_faults()
            if msg is None:
                continue
            if not self.action_gate.ready() or not self.reader_gate.ready() or not self._weights_ready():
                with self.lock:  # keep the state for when the gate opens, unless a newer one came
                    self.pending = self.pending or msg
                self.mode = "waiting"
                time.sleep(0.02)
                self.wake.set()
                continue
            try:
                self.answer(msg)
            except ValueError as error:  # a malformed or mismatched state: refused, nothing changes
                self.get_logger().warning(
                    f"refused state {msg.episode}/{msg.step}: {error}", throttle_duration_sec=WARN_PERIOD_S
                )
            except Exception as error:  # one bad state must not stop the controller
                if not self.context.ok():
                    return  # shutting down (SIGTERM): the publisher is gone, nothing to report
                self.get_logger().error(f"planning failed for {msg.episode}/{msg.step}: {error!r}")

    def _weights_ready(self) -> bool:
        """False while ``wait_for_weights`` holds the first planned action back (after ``random_steps``)."""
        if not self.config.wait_for_weights or self.config.model != "learned":
            return True
        if self.states_answered < self.config.random_steps:
            return True
        with self.lock:
            ready = self.learned_model is not None
        if not ready and not self.waiting_for_weights:
            self.get_logger().info("waiting for the first gn_model/weights before acting (wait_for_weights)")
        self.waiting_for_weights = not ready
        return ready

    def answer(self, msg: RobotState) -> None:
        key = (int(msg.episode), int(msg.step))
        if msg.terminated or msg.truncated:
            return  # the simulator resets by itself; no action is wanted
        if key == self.answered_key:
            self.publish(key, self.answered_action)  # the simulator is still waiting: repeat the answer
            return
        state = state_vector_from_msg(msg)
        action_dim = len(msg.joint_names)
        with self.lock:  # one consistent view: a new robot_description may arrive while this state is planned
            learned, version, oracle, topology = self.learned_model, self.weights_version, self.oracle, self.topology
            low = self.action_low if self.action_low is not None else -np.ones(action_dim)
            high = self.action_high if self.action_high is not None else np.ones(action_dim)
            fault_time, control_dt = self.fault_time, self.control_dt
        if topology is None:  # no robot_description yet: the state must still be of a known robot's graph
            try:
                topology = robot_topology(msg.robot)
            except ValueError:
                raise ValueError(f"the state is of no known robot ({msg.robot[:40]!r})") from None
        if not np.all(np.isfinite(state)):
            raise ValueError("the state has NaN or infinite values; not answered")
        if np.max(np.abs(state), initial=0.0) > MAX_STATE_MAGNITUDE:
            raise ValueError(
                f"the state has values beyond {MAX_STATE_MAGNITUDE:g} (no state of the robot); not answered"
            )
        if state.size != topology.state_dim or action_dim != topology.action_dim:
            raise ValueError(
                f"the state has {state.size} values and {action_dim} joints; the simulated {topology.robot} has "
                f"{topology.state_dim} and {topology.action_dim}; not answered"
            )
        if (
            msg.robot != topology.robot
            or tuple(msg.body_names) != topology.body_names
            or tuple(msg.joint_names) != topology.joint_names
        ):
            raise ValueError(f"the state is not of the simulated {topology.robot} graph (robot {msg.robot[:40]!r})")
        if (
            self.planner is None
            or self.planner_bounds is None
            or not (np.array_equal(self.planner_bounds[0], low) and np.array_equal(self.planner_bounds[1], high))
        ):  # none yet, or a new robot_description changed the control range
            self.planner = make_planner(
                self.config.planner,
                planner_config(
                    self.config.planner, self.config.horizon, self.config.candidates, self.config.iterations
                ),
                low,
                high,
                seed=self.config.seed,
                device=self.device,
            )
            self.planner_bounds = (np.array(low), np.array(high))
        if key[0] != self.current_episode:
            self.planner.reset()
            self.current_episode = key[0]
        started = time.perf_counter()
        use_random = self.states_answered < self.config.random_steps
        if self.config.model == "oracle":
            use_random = use_random or oracle is None
        else:
            use_random = use_random or learned is None
        if use_random:
            action = self.rng.uniform(low, high)
            self.mode = "random"
        else:
            sim_time = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if self.config.model == "oracle":
                objective = oracle.objective(state, sim_time if fault_time is not None else None)
            else:
                if self.reward is None or self.reward.robot != msg.robot:
                    self.reward = TaskReward(msg.robot, control_dt)
                objective = build_objective(learned, self.reward, state, device=self.device)
            result = self.planner.plan(objective)
            action = result.action.detach().cpu().numpy().astype(float)
            self.predicted_return = float(result.predicted_return)
            self.mode = "mpc"
            if self.planned_from_step < 0:
                self.planned_from_step = int(msg.global_step)
                self.get_logger().info(f"planning from global step {self.planned_from_step} (weights v{version})")
            self.plan_ms.append(1000.0 * (time.perf_counter() - started))
        action = np.clip(action, low, high)
        self.used_version = version
        self.answered_key, self.answered_action = key, [float(a) for a in action]
        self.states_answered += 1
        self.publish(key, self.answered_action)
        if not use_random and self._path_due():  # after the action: the simulator steps meanwhile
            model_time = sim_time if fault_time is not None else None
            model = learned if self.config.model == "learned" else None
            self.publish_path(msg, state, result.actions, model, oracle, model_time, control_dt)

    def _path_due(self) -> bool:
        """Whether this planned action gets a predicted path (``publish_path``, at most ``path_rate`` per second)."""
        if not self.config.publish_path:
            return False
        now = time.monotonic()
        if self.config.path_rate > 0 and now - self.last_path_time < 1.0 / self.config.path_rate:
            return False
        self.last_path_time = now
        return True

    def publish_path(
        self,
        msg: RobotState,
        state: np.ndarray,
        actions: torch.Tensor,
        learned: DynamicsModel | None,
        oracle: OracleModel | None,
        fault_time: float | None,
        control_dt: float,
    ) -> None:
        """The root body's predicted poses along the chosen plan; its first pose is the state's own."""
        try:
            if learned is not None:
                states = predict_trajectory(learned, state, actions, device=self.device)
            else:
                states = oracle.predict_trajectory(state, actions.detach().cpu().numpy(), fault_time)
        except (ValueError, RuntimeError) as error:
            self.get_logger().warning(f"no predicted path: {error}", throttle_duration_sec=WARN_PERIOD_S)
            return
        bodies = unpack_state(states, len(msg.body_names))
        start = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        path = path_msg(bodies["positions"][:, 0], bodies["quaternions"][:, 0], start, control_dt)
        self.path_pub.publish(path)

    def publish(self, key: tuple[int, int], action: list[float]) -> None:
        msg = Action()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.episode, msg.step = key
        msg.action = action
        self.action_pub.publish(msg)

    # --- diagnostics, shutdown ------------------------------------------------------------
    def on_diagnostics_timer(self) -> None:
        times = np.array(self.plan_ms) if self.plan_ms else np.array([math.nan])
        values = {
            "plan_ms_p50": float(np.percentile(times, 50)),
            "plan_ms_p99": float(np.percentile(times, 99)),
            "predicted_return": self.predicted_return,
            "weights_version": self.used_version,
            "mode": self.mode,
            "planner": self.config.planner,
            "model": self.config.model,
            "states_answered": self.states_answered,
            "planned_from_step": self.planned_from_step,
            "process_cpu_s": time.process_time(),
        }
        self.diagnostics_pub.publish(diagnostics(self, values))

    def close(self) -> None:
        self.running = False
        self.wake.set()
        self.thread.join(5.0)
        for oracle in [*self.retired_oracles, self.oracle]:
            if oracle is not None:
                oracle.close()


def main(args: list[str] | None = None) -> None:
    spin_node(MPCNode, args)

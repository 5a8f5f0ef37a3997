"""``model_node``: online training of the forward model (thin wiring around the gn_model core).

Pairs consecutive ``gn_sim/state`` messages into transitions, keeps them in the crash-safe
:class:`gn_model.buffer.TransitionBuffer` under ``data_dir``, retrains in a background thread
every ``train_every`` new transitions, and publishes ``gn_model/weights`` (latched) after each
training. Receiving never waits for training: the subscription callback only converts and
queues; the training thread works on a snapshot.
"""

from __future__ import annotations

import array
import dataclasses
import math
import os
import time

import torch
from diagnostic_msgs.msg import DiagnosticArray
from gn_interfaces.msg import ModelWeights, RobotState
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gn_model.buffer import TransitionBuffer, TransitionPairer
from gn_model.config import PARAMETER_CHOICES, PARAMETER_RANGES, ModelNodeConfig, resolve_data_dir
from gn_model.model import ForwardModel
from gn_model.presets import build_model, resolve_preset
from gn_model.serialisation import load_checkpoint, model_to_bytes, save_checkpoint
from gn_model.training import BackgroundTraining, TrainProgress
from gn_robot.topology import RobotTopology, topology_from_mjcf
from gn_ros.messages import state_vector_from_msg
from gn_ros.node_tools import DIAGNOSTICS_QOS, LATCHED_QOS, declare_config, diagnostics, spin_node

CHECKPOINT_NAME = "checkpoint.pt"
STATE_BUFFER_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class ModelNode(Node):
    def __init__(self) -> None:
        super().__init__("gn_model")
        self.config: ModelNodeConfig = declare_config(
            self,
            ModelNodeConfig,
            ranges=PARAMETER_RANGES,
            choices=PARAMETER_CHOICES,
        )
        config = self.config
        self.preset = resolve_preset(config.architecture, config.preset or None)
        self.device = torch.device(config.device)  # raises a clear RuntimeError on a bad device name
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {config.device!r} requested but CUDA is not available")
        torch.set_num_threads(config.torch_threads)
        self.train_config = dataclasses.replace(
            self.preset.train,
            epochs=config.epochs_per_update,
            gradient_steps=config.gradient_steps_per_update,
            recent_fraction=config.recent_fraction,
            validation_fraction=config.validation_fraction,
            validation_block=config.validation_block,
            batch_size=config.batch_size or self.preset.train.batch_size,
            learning_rate=config.learning_rate or self.preset.train.learning_rate,
            seed=config.seed,
        )
        self.data_dir = resolve_data_dir(config.data_dir)
        self.checkpoint_path = os.path.join(self.data_dir, CHECKPOINT_NAME)
        self.buffer = TransitionBuffer(self.data_dir)
        report = self.buffer.load_report
        self.get_logger().info(f"buffer {self.data_dir}: {len(self.buffer)} transitions loaded ({report})")
        self.exit_code = 0
        self.pairer = TransitionPairer(self.buffer.next_episode_id)
        self.last_sequence: int | None = None
        self.state_publishers: frozenset[bytes] | None = None
        self.training_s_total = 0.0
        self.described = False  # a description of the robot this node's data and model fit arrived
        self.model: ForwardModel | None = None
        self.version = 0
        self.train_loss = math.nan
        self.validation_loss = math.nan
        self._load_initial_model()
        self.new_transitions = 0
        self.states_received = 0  # every gn_sim/state message, repeats and refused ones too (diagnostics)
        self.last_transition_at = time.monotonic()
        self.training: BackgroundTraining | None = None
        self.training_started = 0.0
        self.training_size = 0

        self.weights_pub = self.create_publisher(ModelWeights, "gn_model/weights", LATCHED_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        # A deep queue: the training thread shares the GIL, and no transition may be dropped.
        self.state_subscription = self.create_subscription(RobotState, "gn_sim/state", self.on_state, STATE_BUFFER_QOS)
        self.create_subscription(String, "gn_sim/robot_description", self.on_description, LATCHED_QOS)
        self.create_service(Trigger, "gn_model/save", self.on_save)
        self.create_timer(config.flush_period, self.buffer.flush)
        self.create_timer(0.1, self.on_training_timer)
        self.create_timer(1.0, self.on_diagnostics_timer)
        if self.model is not None and self.version > 0:
            self.publish_weights()
        budget = (
            f"{config.gradient_steps_per_update} gradient steps"
            if config.gradient_steps_per_update
            else f"{config.epochs_per_update} epochs"
        )
        self.get_logger().info(
            f"{config.architecture} preset {self.preset.model.preset}, retrain every {config.train_every} "
            f"transitions for {budget} on {self.device}"
        )

    # --- models --------------------------------------------------------------------------
    def _load_initial_model(self) -> None:
        path = self.config.init_weights or (self.checkpoint_path if os.path.exists(self.checkpoint_path) else "")
        if not path:
            return
        if not os.path.exists(path):
            raise ValueError(f"init_weights {path!r} does not exist")
        model = load_checkpoint(path, self.device)
        if model.architecture != self.config.architecture:
            raise ValueError(f"checkpoint {path} is a {model.architecture!r} model, not {self.config.architecture!r}")
        self.model = model
        self.version = int(model.info.get("version", 0))
        self.train_loss = float(model.info.get("train_loss", math.nan))
        self.validation_loss = float(model.info.get("validation_loss", math.nan))
        source = "fine-tuning from" if self.config.init_weights else "resuming from"
        self.get_logger().info(f"{source} {path} (version {self.version})")

    def _mismatch(self, structure: RobotTopology) -> str:
        """What in data_dir or init_weights does not fit the simulated robot ('' if everything does)."""
        dims = (self.buffer.state_dim, self.buffer.action_dim)
        if len(self.buffer) and dims != (structure.state_dim, structure.action_dim):
            return (
                f"the buffer in {self.data_dir} holds {len(self.buffer)} transitions of state/action size {dims}, "
                f"but the simulator runs {structure.robot} ({structure.state_dim}, {structure.action_dim})"
            )
        if self.model is not None and self.model.structure != structure:
            source = self.config.init_weights or self.checkpoint_path
            return (
                f"the {self.model.architecture} model from {source} was built for {self.model.structure.robot} "
                f"({self.model.structure.num_nodes} bodies, {self.model.structure.num_joints} joints), but the "
                f"simulator runs {structure.robot} ({structure.num_nodes} bodies, {structure.num_joints} joints)"
            )
        return ""

    def on_description(self, msg: String) -> None:
        try:
            structure = topology_from_mjcf(msg.data)
        except ValueError as error:
            self.get_logger().error(f"ignored robot_description: {error}")
            return
        problem = self._mismatch(structure)
        if problem and not self.described:
            # The first description decides: data for another robot must not be learned on, or dropped
            # state by state; the node refuses to start and says what to do.
            self.get_logger().fatal(
                f"{problem}. Give this run its own data_dir (scripts/launch does so by default), or move "
                f"{self.data_dir} away to start afresh; stopping"
            )
            self.exit_code = 2
            self.context.try_shutdown()
            return
        if problem:  # a running node survives any message: a foreign description changes nothing
            self.get_logger().error(f"ignored robot_description: {problem}")
            return
        self.described = True
        if self.model is None:
            self.model = build_model(
                self.config.architecture, self.preset.model.preset, structure, self.device, self.config.seed
            )
            self.get_logger().info(
                f"new {self.config.architecture} model with {self.model.num_parameters()} parameters"
            )

    # --- data ----------------------------------------------------------------------------
    def on_state(self, msg: RobotState, info: dict | None = None) -> None:
        self.states_received += 1
        # A simulator restarted (killed and started again) counts its steps afresh and may, by chance,
        # continue exactly where the old one stopped: a node that matched the new one late gets its step
        # k + 1 after the old one's step k. Two signs of another stream break the chain: a gap in the
        # publisher's sequence numbers, and a change in the set of publishers of the topic (their DDS
        # ids; a message does not say which writer sent it, and a new writer's numbers may, by chance,
        # continue the old one's). About 50 us per state.
        sequence = (info or {}).get("publication_sequence_number")
        if sequence is not None:
            if self.last_sequence is not None and sequence != self.last_sequence + 1:
                self.pairer.break_chain()
            self.last_sequence = sequence
        publishers = frozenset(
            bytes(endpoint.endpoint_gid)
            for endpoint in self.get_publishers_info_by_topic(self.state_subscription.topic_name)
        )
        if self.state_publishers is not None and publishers != self.state_publishers:
            self.pairer.break_chain()
        self.state_publishers = publishers
        try:
            self._check_graph(msg)
            state = state_vector_from_msg(msg)
            transition = self.pairer.add(msg.episode, msg.step, state, msg.applied_action, int(msg.global_step))
            if transition is not None:
                self.buffer.append(
                    transition.episode, transition.step, transition.state, transition.action, transition.next_state
                )
                self.new_transitions += 1
                self.last_transition_at = time.monotonic()
        except ValueError as error:
            self.get_logger().warning(f"dropped state {msg.episode}/{msg.step}: {error}", throttle_duration_sec=5.0)

    def _check_graph(self, msg: RobotState) -> None:
        """ValueError unless ``msg`` is a state of the model's robot graph (when there is a model)."""
        if self.model is None:
            return
        structure = self.model.structure
        if (
            msg.robot != structure.robot
            or tuple(msg.body_names) != structure.body_names
            or tuple(msg.joint_names) != structure.joint_names
        ):
            raise ValueError(f"not a state of the model's {structure.robot} graph (robot {msg.robot[:40]!r})")
        actions = len(msg.applied_action)
        if actions not in (0, structure.num_joints) or (msg.step > 0 and actions == 0):
            raise ValueError(f"applied_action has {actions} values; {structure.robot} has {structure.num_joints}")

    # --- training ------------------------------------------------------------------------
    def on_training_timer(self) -> None:
        if self.training is not None:
            if self.training.done():
                self._finish_training(self.training)
                self.training = None
            return
        if self.model is None or len(self.buffer) < 2 or self.new_transitions == 0:
            return
        idle_for = time.monotonic() - self.last_transition_at
        waited_on = self.version == 0 and 0 < self.config.first_training_when_idle <= idle_for
        if self.new_transitions < self.config.train_every and not waited_on:
            return
        if self.new_transitions < self.config.train_every:
            self.get_logger().info(
                f"no new transition for {idle_for:.1f} s and no weights yet: training on the {len(self.buffer)} "
                f"there are (train_every {self.config.train_every}; first_training_when_idle)"
            )
        recent, self.new_transitions = self.new_transitions, 0
        data = self.buffer.snapshot()
        self.training_size = len(data)
        self.training_started = time.monotonic()
        self.get_logger().info(f"training v{self.version + 1} on {len(data)} transitions")
        # A fine-tuned checkpoint keeps the input scaling its weights were trained with.
        refit = self.config.refit_normaliser and not self.config.init_weights
        self.training = BackgroundTraining(
            self.model,
            self.train_config,
            data,
            progress=self._on_progress,
            fit_normaliser=True if refit else None,
            recent=min(recent, len(data)),
            niceness=self.config.training_niceness,
        )

    def _on_progress(self, progress: TrainProgress) -> None:
        if progress.epoch == progress.epochs or progress.epoch % 5 == 0:
            self.get_logger().info(
                f"  epoch {progress.epoch}/{progress.epochs} train {progress.train_loss:.4g} "
                f"validation {progress.validation_loss:.4g} ({progress.seconds:.1f} s)"
            )

    def _finish_training(self, training: BackgroundTraining) -> None:
        if training.error is not None or training.result is None:
            self.get_logger().error(f"training failed: {training.error!r}; keeping version {self.version}")
            return
        result = training.result
        if not math.isfinite(result.train_loss):
            self.get_logger().error("training diverged (non-finite loss); keeping the previous weights")
            return
        self.model = training.model
        self.version += 1
        self.train_loss, self.validation_loss = result.train_loss, result.validation_loss
        self.model.info.update(
            version=self.version,
            dataset_size=self.training_size,
            train_loss=self.train_loss,
            validation_loss=self.validation_loss,
            validation_mse=result.validation_mse,
        )
        self.publish_weights()
        self.save_checkpoint()
        spent = time.monotonic() - self.training_started
        self.training_s_total += spent
        self.get_logger().info(
            f"weights v{self.version}: train {self.train_loss:.4g} validation {self.validation_loss:.4g} "
            f"({spent:.1f} s, {result.gradient_steps} gradient steps; trained on {result.train_transitions} "
            f"transitions, {result.validation_transitions} held out)"
        )

    def publish_weights(self) -> None:
        assert self.model is not None
        msg = ModelWeights()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.version = self.version
        msg.architecture = self.model.architecture
        msg.robot = self.model.structure.robot
        msg.data = array.array("B", model_to_bytes(self.model))
        msg.dataset_size = int(self.model.info.get("dataset_size", 0))
        msg.train_loss = float(self.train_loss)
        msg.validation_loss = float(self.validation_loss)
        self.weights_pub.publish(msg)

    def save_checkpoint(self) -> None:
        if self.model is not None and self.version > 0:
            save_checkpoint(self.checkpoint_path, self.model)

    # --- services, diagnostics, shutdown -------------------------------------------------
    def on_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            written = self.buffer.flush()
            self.save_checkpoint()
        except OSError as error:
            response.success, response.message = False, f"could not write to {self.data_dir}: {error}"
            return response
        response.success = True
        response.message = (
            f"{len(self.buffer)} transitions ({written} new) and version {self.version} in {self.data_dir}"
        )
        return response

    def on_diagnostics_timer(self) -> None:
        values = {
            "dataset_size": len(self.buffer),
            "train_loss": self.train_loss,
            "validation_loss": self.validation_loss,
            "weights_version": self.version,
            "training": self.training is not None,
            "ignored_states": self.pairer.ignored,
            "states_received": self.states_received,
            "training_s_total": self.training_s_total,
            "process_cpu_s": time.process_time(),
        }
        self.diagnostics_pub.publish(diagnostics(self, values))

    def close(self) -> None:
        """On SIGTERM/Ctrl-C: stop training, write the buffer and the checkpoint."""
        if self.training is not None:
            self.training.cancel()
            self.training.wait(5.0)
        self.buffer.close()
        self.save_checkpoint()


def main(args: list[str] | None = None) -> None:
    spin_node(ModelNode, args)

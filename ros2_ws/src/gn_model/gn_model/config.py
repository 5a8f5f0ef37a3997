"""Configuration of the forward models, their training and the model node (plain dataclasses).

Everything is a frozen dataclass of primitives so that a configuration can be stored inside a
serialised model (:mod:`gn_model.serialisation`) and rebuilt from a plain dict with
:func:`config_from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any

ARCHITECTURES = ("gn", "mlp")
PRESET_NAMES = (
    "paper",
    "paper_long",
    "gn_best",
    "gn_fast",
    "mlp",
    "mlp_tuned",
    "mlp_paper",
    "gn_link",
    "gn_mp3",
    "gn_decoders",
    "gn_rollout",
    "gn_mp3_decoders",
    "gn_fast_mp3",
    "gn_fast_decoders",
    "mlp_link",
)
"""The model presets of :mod:`gn_model.presets` (a test keeps the two equal)."""
OPTIMIZERS = ("sgd", "adam")
LOSSES = ("paper_l2", "normalised_mse")
LR_SCHEDULES = ("constant", "cosine")
NODE_DECODERS = ("shared", "per_node")


@dataclass(frozen=True)
class FeatureConfig:
    """How the state and action become network inputs and how targets are scaled."""

    normalise: bool = True
    """Standardise inputs (state features, action) and targets (state delta) per dimension with
    mean/std fitted on the training data. False: the raw SI values go in and out (paper)."""
    relative_positions: bool = False
    """Replace every node's world x and y by its offset from the root's x and y (the root's own
    x, y become 0): the dynamics on flat ground do not depend on where the robot is."""
    node_ids: bool = False
    """GN only: append a one-hot node index [N] to every node's features, so that the shared
    node and edge functions can still tell the links apart (their masses differ)."""
    joint_ids: bool = False
    """GN only: append a one-hot joint index [J] to both directed edges of every joint."""
    global_size: int = 10
    """Size of the input global vector, all zeros (paper: 10)."""
    clip: float = 0.0
    """With ``normalise``: clamp the standardised inputs to [-clip, clip] (0: no clamp). Bounds
    what the network sees when a state leaves the training range, e.g. in a long open-loop
    rollout of the planner, so that its predictions cannot run away."""

    link_frame: bool = False
    """Express every node's linear and angular velocity in the link's own frame (the rotation of
    its quaternion), and let the network predict the node's position and velocity changes in that
    frame too; the predictions are rotated back to the world frame. The dynamics of a link do not
    depend on its heading, and in its own frame they are the same wherever the link points."""

    def __post_init__(self) -> None:
        if self.global_size < 1:
            raise ValueError("global_size must be >= 1")
        if self.clip < 0:
            raise ValueError("clip must be >= 0")


@dataclass(frozen=True)
class GNConfig:
    """Sizes of the graph network: two GN blocks (Algorithm 1) with a graph skip, then heads."""

    hidden: tuple[int, ...] = (512, 512)
    """Hidden layer sizes of each of the six MLPs f_e, f_n, f_g (ReLU between layers)."""
    edge_latent: int = 64
    """Output size of f_e (edge features of the block's output graph)."""
    node_latent: int = 64
    """Output size of f_n."""
    global_latent: int = 64
    """Output size of f_g."""
    global_hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of f_g only (None: ``hidden``). f_g runs once per graph, not per node
    or edge, so a wide one costs little at planning time."""
    layer_norm: bool = False
    """LayerNorm on the output of every f_e, f_n, f_g."""
    core_steps: int = 1
    """Applications of GNB2, with shared weights, each on concat(its previous output, G) (the first on
    concat(GNB1(G), G)): more message-passing steps, so that information crosses more of the
    kinematic tree, at no extra parameters; 1: the paper's two blocks. > 1 needs GNB2's f_g."""
    node_decoders: str = "shared"
    """``shared``: one linear node head for every node (the paper); ``per_node``: a linear head per
    node (links of different mass and shape change differently under the same message)."""
    final_global: bool = True
    """Give GNB2 its f_g too. Its output feeds nothing (the heads read nodes and edges only), so
    it never gets a gradient and is not evaluated; True keeps Algorithm 1's block as written and
    the paper's parameter count."""

    def __post_init__(self) -> None:
        sizes = (*self.hidden, *(self.global_hidden or ()), self.edge_latent, self.node_latent, self.global_latent)
        if min(sizes) < 1:
            raise ValueError("GN layer sizes must be >= 1")
        if self.core_steps < 1:
            raise ValueError("core_steps must be >= 1")
        if self.node_decoders not in NODE_DECODERS:
            raise ValueError(f"unknown node_decoders {self.node_decoders!r}; valid: {', '.join(NODE_DECODERS)}")


@dataclass(frozen=True)
class MLPConfig:
    """The MLP baseline of Nagabandi et al. 2017: concat(state, action) -> state delta."""

    hidden: tuple[int, ...] = (512, 512)
    """Hidden layer sizes (ReLU)."""

    def __post_init__(self) -> None:
        if not self.hidden or any(size < 1 for size in self.hidden):
            raise ValueError("MLP hidden sizes must be >= 1")


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a forward model's function (not its weights)."""

    architecture: str = "gn"
    """``gn`` (graph network) or ``mlp``."""
    preset: str = "gn_best"
    """Name of the preset this configuration came from (informational)."""
    features: FeatureConfig = field(default_factory=FeatureConfig)
    """Input features and normalisation."""
    gn: GNConfig = field(default_factory=GNConfig)
    """Graph network sizes (used when architecture is ``gn``)."""
    mlp: MLPConfig = field(default_factory=MLPConfig)
    """MLP sizes (used when architecture is ``mlp``)."""
    renormalise_quaternions: bool = True
    """After adding the predicted delta, scale every node quaternion back to unit norm."""

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {self.architecture!r}; valid: {', '.join(ARCHITECTURES)}")


@dataclass(frozen=True)
class TrainConfig:
    """How a :class:`gn_model.training.Trainer` fits a model."""

    epochs: int = 30
    """Passes over the training windows (unless ``gradient_steps`` is set)."""
    gradient_steps: int = 0
    """> 0: exactly this many mini-batch steps per fit, whatever the data size (``epochs`` is ignored),
    batches drawn with replacement, validation after every tenth of them; 0: ``epochs`` passes. A fixed
    budget keeps the cost of retraining on an aggregated buffer from growing with the buffer."""
    recent_fraction: float = 0.0
    """With ``gradient_steps``: the share of every batch drawn from the windows that start in the
    newest transitions (``fit(recent=...)``), the rest from the whole training split; 0: uniform."""
    batch_size: int = 256
    """Windows (of ``rollout_steps`` transitions) per gradient step."""
    learning_rate: float = 1e-3
    """Step size of the optimiser (peak value with the cosine schedule)."""
    optimizer: str = "adam"
    """``sgd`` (plain, paper) or ``adam``."""
    momentum: float = 0.0
    """SGD momentum (0: plain SGD)."""
    weight_decay: float = 0.0
    """L2 weight decay (AdamW-style for Adam)."""
    loss: str = "normalised_mse"
    """``paper_l2``: 1/2 ||delta - f||^2 in raw state units, summed over dimensions, mean over the
    batch (section 3.2); ``normalised_mse``: mean over dimensions of the squared error in units
    of the per-dimension target std."""
    input_noise: float = 0.0
    """Std of the zero-mean Gaussian noise added to the training input state, in units of each
    dimension's data std (targets unchanged); 0: none."""
    rollout_steps: int = 1
    """Multi-step loss: roll the model open-loop over this many consecutive transitions of one
    episode and average the per-step losses (1: the plain one-step loss)."""
    validation_fraction: float = 0.2
    """Fraction of episodes held out for validation (whole episodes, chosen by seeded hash)."""
    validation_block: int = 0
    """> 0: hold out blocks of this many consecutive steps of an episode instead of whole episodes
    (:func:`gn_model.training.split_by_episode`), so the newest episode is mostly trained on; 0: episodes."""
    seed: int = 0
    """Seed of the episode split, the shuffling and the noise."""
    grad_clip_norm: float = 0.0
    """Clip the gradient's global norm to this value; 0: no clipping."""
    lr_schedule: str = "constant"
    """``constant`` or ``cosine`` (decays to 5% of the peak over the run)."""
    keep_best: bool = False
    """Return the weights of the epoch with the lowest validation loss instead of the last."""

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.batch_size < 1 or self.rollout_steps < 1 or self.gradient_steps < 0:
            raise ValueError("epochs and gradient_steps must be >= 0, batch_size and rollout_steps >= 1")
        if self.validation_block < 0:
            raise ValueError("validation_block must be >= 0")
        if not 0.0 <= self.recent_fraction < 1.0:
            raise ValueError("recent_fraction must be in [0, 1)")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError("learning_rate must be > 0")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; valid: {', '.join(OPTIMIZERS)}")
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}; valid: {', '.join(LOSSES)}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}; valid: {', '.join(LR_SCHEDULES)}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError("validation_fraction must be in [0, 1)")
        if self.input_noise < 0 or self.grad_clip_norm < 0 or self.weight_decay < 0 or self.momentum < 0:
            raise ValueError("input_noise, grad_clip_norm, weight_decay and momentum must be >= 0")


@dataclass(frozen=True)
class ModelNodeConfig:
    """The ``gn_model`` node's ROS parameters (``config/model.yaml``), checked."""

    architecture: str = "gn"
    """``gn`` or ``mlp``; the preset is the architecture's default (gn: ``gn_decoders``, mlp: ``mlp``)."""
    device: str = "cpu"
    """Torch device for training, e.g. ``cpu`` or ``cuda:0``."""
    data_dir: str = "$ROS_HOME/gn_model"
    """Directory of the transition buffer and the checkpoint; survives restarts. ``$ROS_HOME`` is the
    environment's, else ``~/.ros``; never the working directory, so runs by hand never share data by
    accident (``scripts/launch`` gives every run its own under the run directory)."""
    train_every: int = 2000
    """New transitions between two retrainings."""
    epochs_per_update: int = 30
    """Epochs of every (re)training (gn_best's value); unused when ``gradient_steps_per_update`` > 0."""
    gradient_steps_per_update: int = 0
    """> 0: every retraining is this many mini-batch steps (warm start from the current weights, batches
    drawn from the whole buffer), so its cost stays the same as the buffer grows; 0: ``epochs_per_update``
    passes over the buffer (the paper's schedule; its cost grows with the buffer)."""
    recent_fraction: float = 0.0
    """With ``gradient_steps_per_update``: share of every batch drawn from the transitions that arrived
    since the previous retraining (0: uniform over the buffer)."""
    validation_fraction: float = 0.2
    """Share of the buffer held out for the validation loss at every (re)training; 0: the model trains on
    every transition and reports no validation loss (replayed after a live fault, training on all of it with
    ``recent_fraction`` 0.5 predicted the changed robot best: ``docs/results/training/README.md``)."""
    validation_block: int = 100
    """Steps per block of the validation split: every (re)training holds out ``validation_fraction``
    of the blocks of this many consecutive steps (chosen by seeded hash; a block keeps its side as the
    buffer grows); 0: whole episodes, as offline. Online, an episode is often all the data of the
    robot as it is now (a fault at an episode's start, one retraining per episode): held out whole,
    the model would never train on it."""
    first_training_when_idle: float = 2.0
    """Seconds without a new transition after which a node that has no weights yet trains on what it
    has (at least 2 transitions) instead of waiting for ``train_every``: a lockstep controller waiting
    for the first weights (``gn_mpc`` ``wait_for_weights``) stops the data, so a transition lost at the
    start (before this node subscribed) would otherwise stall the run forever; 0: never."""
    batch_size: int = 0
    """Training batch size; 0: the preset's (gn_decoders / gn_best 64), which its other settings were tuned with."""
    learning_rate: float = 0.0
    """Training learning rate (peak of a cosine schedule); 0: the preset's (gn_decoders / gn_best 2e-3)."""
    init_weights: str = ""
    """Checkpoint file to fine-tune from ('' : start from the data_dir checkpoint, else from scratch)."""
    seed: int = 0
    """Seed of the weight initialisation, the episode split and the shuffling."""
    preset: str = ""
    """Model preset (``paper``, ``paper_long``, ``gn_best``, ``gn_fast``, ``mlp``, ``mlp_tuned``, ``mlp_paper``, or a
    candidate of ``docs/results/gn_candidates``: ``gn_link``, ``gn_mp3``, ``gn_decoders``, ``gn_rollout``,
    ``gn_mp3_decoders``, ``gn_fast_mp3``, ``gn_fast_decoders``, ``mlp_link``); '' : the architecture's default."""
    torch_threads: int = 1
    """Torch CPU threads of the training thread (the simulator and the planner need the other cores)."""
    training_niceness: int = 0
    """Nice value added to the training thread (Linux; 0: the node's own priority). The lockstep loop waits on the
    simulator and the controller, never on training: a nicer training thread leaves a contended core to them
    first and still gets every idle cycle. Off by default: a 100k-sample ``scripts/bench_loop`` with 10 was not
    faster than without (34.2 against 33.1 min, one run each, on a machine whose speed drifts by 10 %)."""
    flush_period: float = 0.5
    """Seconds between writes of new transitions to data_dir (at most this much data is lost on SIGKILL)."""
    refit_normaliser: bool = True
    """Re-fit the normaliser on the whole buffer at every retraining: statistics of the first, small
    dataset do not describe what the robot does later (measured on a demo's buffer: trained on 8024
    transitions after a first fit on 1022, the one-step error on later planned steps was 0.13 of the
    delta variance with re-fitting, 0.22 without). A model from ``init_weights`` keeps its own."""

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {self.architecture!r}; valid: {', '.join(ARCHITECTURES)}")
        if self.torch_threads < 1 or not self.flush_period > 0:
            raise ValueError("torch_threads must be >= 1 and flush_period > 0")
        if not 0 <= self.training_niceness <= 19:
            raise ValueError(f"training_niceness must be in [0, 19], got {self.training_niceness}")
        if self.train_every < 1 or self.epochs_per_update < 1 or self.batch_size < 0:
            raise ValueError("train_every and epochs_per_update must be >= 1, batch_size >= 0")
        if self.first_training_when_idle < 0:
            raise ValueError("first_training_when_idle must be >= 0")
        if self.validation_block < 0:
            raise ValueError("validation_block must be >= 0 (0: whole episodes)")
        if not 0.0 <= self.validation_fraction <= 0.9:
            raise ValueError("validation_fraction must be in [0, 0.9]")
        if self.gradient_steps_per_update < 0 or not 0.0 <= self.recent_fraction < 1.0:
            raise ValueError("gradient_steps_per_update must be >= 0 and recent_fraction in [0, 1)")
        if not (math.isfinite(self.learning_rate) and self.learning_rate >= 0):
            raise ValueError("learning_rate must be >= 0 (0: the preset's)")
        if not self.data_dir:
            raise ValueError("data_dir must not be empty")


NODE_CONFIG = ModelNodeConfig
"""The config dataclass ``model_node`` declares its parameters from (the tools check runs against it)."""
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "train_every": (1, 10**9),
    "epochs_per_update": (1, 10**6),
    "gradient_steps_per_update": (0, 10**9),
    "recent_fraction": (0.0, 0.99),
    "validation_fraction": (0.0, 0.9),
    "validation_block": (0, 10**9),
    "first_training_when_idle": (0.0, 3600.0),
    "batch_size": (0, 10**6),
    "learning_rate": (0.0, 10.0),
    "seed": (0, 2**31 - 1),
    "torch_threads": (1, 256),
    "training_niceness": (0, 19),
    "flush_period": (0.01, 60.0),
}
"""Numeric ranges of the node's parameters."""
PARAMETER_CHOICES: dict[str, tuple[str, ...]] = {"architecture": ARCHITECTURES, "preset": ("", *PRESET_NAMES)}
"""The valid values of the node's string parameters."""


def resolve_data_dir(data_dir: str) -> str:
    """``data_dir`` with ``$ROS_HOME`` (default ``~/.ros``), other variables and ``~`` expanded, absolute."""
    ros_home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    expanded = data_dir.replace("$ROS_HOME", ros_home).replace("${ROS_HOME}", ros_home)
    return os.path.abspath(os.path.expanduser(os.path.expandvars(expanded)))


def config_to_dict(config: Any) -> dict[str, Any]:
    """A (nested) config dataclass as a dict of primitives (tuples become lists)."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [convert(item) for item in value]
        return value

    return convert(config)


def config_from_dict(cls: type, values: dict[str, Any]) -> Any:
    """Inverse of :func:`config_to_dict` for ``cls``; unknown keys raise ValueError."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(fields)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {', '.join(sorted(unknown))}")
    kwargs: dict[str, Any] = {}
    hints = {"features": FeatureConfig, "gn": GNConfig, "mlp": MLPConfig}
    for name, value in values.items():
        if name in hints and isinstance(value, dict):
            kwargs[name] = config_from_dict(hints[name], value)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)

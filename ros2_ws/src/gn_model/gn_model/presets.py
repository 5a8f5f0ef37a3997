"""Named model + training presets and :func:`build_model`.

=========  ====  =====================================================================================
preset     arch  what it is
=========  ====  =====================================================================================
paper      gn    Section 3 as written: node 13 / edge 4 / global 10 features in raw SI units (no
                 normalisation), (512, 512) ReLU MLPs in both GN blocks, plain SGD on the L2 loss of
                 the state delta, zero-mean Gaussian noise on the training inputs (0.01 data std).
                 Not given in the paper, our choices: latent sizes 64, which makes the model about 6x
                 the MLP's parameters as the paper reports (2.3 M vs 0.37 M, half-cheetah); SGD lr
                 1e-3 (the largest of 1e-4, 1e-3, 3e-3 that did not diverge); batch 128; 5 epochs
                 (the model costs ~20x gn_best per sample to train).
paper_long gn    ``paper`` trained for the MLP's number of passes over the data (60 epochs, 20 to
                 fine-tune, as ``mlp``): the paper's GN with the MLP's training budget in epochs.
gn_best    gn    The GN we measured best for its planning cost (``scripts/bench_model``; half-cheetah,
                 10k transitions, one-step / 15-step normalised error on held-out episodes, each
                 change measured against the previous step): inputs and targets standardised (needed:
                 raw units leave small-scale dimensions unlearned), node x/y relative to the root,
                 one-hot node and joint ids (0.136 -> 0.10 / 0.74 -> 0.33), (64,) hidden layers
                 (32: 0.15 / 0.48, 128: 0.058 / 0.24 at 2.5x the inference cost), batch 64 instead of
                 256 (0.10 -> 0.053 / 0.33 -> 0.24), a wide f_g (it runs once per graph, so it is
                 cheap: -> 0.046 / 0.21), Adam with a cosine schedule, 30 epochs, standardised inputs
                 clamped to +-10 (no change in distribution; on an episode that falls off the block
                 field the 15-step error drops from 1.4e4 to 19: the GN extrapolates badly; +-5 gives
                 1.05 there but 0.24 instead of 0.21 in distribution). Tried and not kept: LayerNorm,
                 two hidden layers, input noise 0.02 (no gain), a 2- or 3-step loss (15-step error
                 -1%..-12% but one-step worse and 2-3x the training time).
gn_fast    gn    gn_best made cheaper to plan with: (40,) hidden layers, edge and node latents 32, f_g
                 (128,) -> 64, peak learning rate 4e-3, everything else (features, training,
                 fine-tuning) as gn_best. 5.0 GFLOP per plan (K=1000, H=15) instead of 13.9; random
                 shooting at K=1000, H=15 on 2 shared cores in 0.3x-0.6x gn_best's time depending on
                 the other load (median of interleaved rounds 0.36x; on 1 thread 0.38x; mlp 0.27x /
                 0.33x). Half-cheetah, 10k transitions, mean of seeds 0-2, one-step / 15-step norm:
                 0.049 / 0.25 (gn_best 0.041 / 0.23, mlp 0.060 / 0.33); fine-tuned on the crippled
                 joint 0.032 / 0.16 (gn_best 0.026 / 0.16, mlp 0.046 / 0.29). Measured on the way: at
                 gn_best's learning rate 2e-3 the small GNs were 10-25% worse one-step (3e-3 worse
                 too; 5e-3 to 8e-3 no better one-step and worse 15-step); hidden width matters more
                 than the latents; hidden 32, latents 32, f_g (128,) -> 64 (4.2 GFLOP, 0.32x gn_best's
                 time) gets 0.057 / 0.25 but 0.31 15-step after the crippled fine-tuning; hidden 48,
                 latents 24, f_g as gn_best (6.1 GFLOP, 0.36x) 0.045 / 0.25. The time of these small
                 GNs falls less than their FLOPs (fixed per-step costs).
mlp        mlp   Nagabandi et al. 2017: concat(state, action) -> delta, (512, 512) ReLU, inputs and
                 targets standardised, Adam 1e-3, batch 512, 60 epochs, one-step MSE. Gets the same
                 root-relative x/y as gn_best (Nagabandi's Gym observations leave out the root x too).
mlp_tuned  mlp   The same MLP trained with what helped the GN (cosine schedule, batch 128), so that the
                 GN is also compared with a well-trained MLP.
mlp_paper  mlp   The mlp preset on the absolute state (world x/y), as the paper's baseline would see it.
=========  ====  =====================================================================================

Candidates for a GN that beats ``mlp_tuned`` (each one change to ``gn_best``; measured with
``scripts/bench_model --seeds``, see ``docs/results/gn_candidates``):

============  ====  ===================================================================================
gn_link       gn    node velocities, and the predicted node position / velocity changes, in each link's
                    own frame (``FeatureConfig.link_frame``), rotated back to the world frame.
gn_mp3        gn    GNB2 applied 3 times with shared weights (``GNConfig.core_steps``): 4 message-
                    passing steps instead of 2, the same parameters plus GNB2's f_g.
gn_decoders   gn    a linear node head per link (``GNConfig.node_decoders="per_node"``).
gn_rollout    gn    a 3-step open-loop loss (``TrainConfig.rollout_steps``), 10 epochs (about the
                    gradient computations of gn_best's 30 one-step epochs).
gn_mp3_decoders gn  gn_mp3 and gn_decoders together.
gn_fast_mp3   gn    gn_fast with GNB2 applied 3 times (shared weights).
gn_fast_decoders gn gn_fast with a linear node head per link (what the heads cost is negligible).
mlp_link      mlp   mlp_tuned on the link-frame features and targets of gn_link (the same treatment
                    for both architectures).
============  ====  ===================================================================================

The default preset of an architecture (:data:`DEFAULT_PRESETS`) is ``gn_decoders`` for ``gn``
(gn_best with a head per link: the candidate that met issue 14's bar, ``docs/notes/issue-14.md``;
gn_best was the default before) and ``mlp`` for ``mlp`` (``gn_fast`` is chosen by name).
``finetune`` is what the benchmark uses to adapt a trained model to a fault.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from gn_model.config import FeatureConfig, GNConfig, MLPConfig, ModelConfig, TrainConfig
from gn_model.model import ForwardModel
from gn_robot.topology import RobotTopology


@dataclass(frozen=True)
class Preset:
    """A model configuration with the training configuration it was tuned with."""

    model: ModelConfig
    """Architecture, features and sizes."""
    train: TrainConfig
    """Optimiser, loss, epochs, batch size ... (the node overrides epochs, batch, lr and seed)."""
    finetune: TrainConfig
    """Training used to adapt a trained model to new data (fewer epochs, lower learning rate)."""
    description: str
    """One line for listings."""


def _preset(name: str, model: ModelConfig, train: TrainConfig, finetune: TrainConfig, description: str) -> Preset:
    return Preset(dataclasses.replace(model, preset=name), train, finetune, description)


_PAPER_MODEL = ModelConfig(
    architecture="gn",
    features=FeatureConfig(normalise=False, relative_positions=False, node_ids=False, joint_ids=False),
    gn=GNConfig(hidden=(512, 512), edge_latent=64, node_latent=64, global_latent=64, final_global=True),
)
_PAPER_TRAIN = TrainConfig(
    epochs=5, batch_size=128, learning_rate=1e-3, optimizer="sgd", loss="paper_l2", input_noise=0.01
)
_GN_BEST_MODEL = ModelConfig(
    architecture="gn",
    features=FeatureConfig(normalise=True, relative_positions=True, node_ids=True, joint_ids=True, clip=10.0),
    gn=GNConfig(
        hidden=(64,), edge_latent=64, node_latent=64, global_latent=128, global_hidden=(256,), final_global=False
    ),
)
_GN_BEST_TRAIN = TrainConfig(
    epochs=30,
    batch_size=64,
    learning_rate=2e-3,
    optimizer="adam",
    loss="normalised_mse",
    lr_schedule="cosine",
    grad_clip_norm=10.0,
)
_GN_BEST_FINETUNE = dataclasses.replace(_GN_BEST_TRAIN, epochs=20, learning_rate=5e-4)


PRESETS: dict[str, Preset] = {
    "paper": _preset(
        "paper",
        _PAPER_MODEL,
        _PAPER_TRAIN,
        dataclasses.replace(_PAPER_TRAIN, epochs=3),
        "paper section 3: raw features, (512, 512) GN blocks, SGD on the L2 delta loss with input noise",
    ),
    "paper_long": _preset(
        "paper_long",
        _PAPER_MODEL,
        dataclasses.replace(_PAPER_TRAIN, epochs=60),
        dataclasses.replace(_PAPER_TRAIN, epochs=20),
        "the paper preset trained for the MLP's 60 epochs (20 to fine-tune)",
    ),
    "gn_best": _preset(
        "gn_best",
        _GN_BEST_MODEL,
        _GN_BEST_TRAIN,
        _GN_BEST_FINETUNE,
        "best GN: normalised, root-relative, one-hot ids, (64,) blocks + wide f_g, Adam, small batches",
    ),
    "gn_fast": _preset(
        "gn_fast",
        dataclasses.replace(
            _GN_BEST_MODEL,
            gn=dataclasses.replace(
                _GN_BEST_MODEL.gn, hidden=(40,), edge_latent=32, node_latent=32, global_latent=64, global_hidden=(128,)
            ),
        ),
        dataclasses.replace(_GN_BEST_TRAIN, learning_rate=4e-3),
        _GN_BEST_FINETUNE,
        "cheaper GN for planning: (40,) blocks, latents 32, f_g (128,) -> 64, lr 4e-3; 0.36x gn_best's FLOPs",
    ),
    "mlp": _preset(
        "mlp",
        ModelConfig(
            architecture="mlp",
            features=FeatureConfig(normalise=True, relative_positions=True),
            mlp=MLPConfig(hidden=(512, 512)),
        ),
        TrainConfig(epochs=60, batch_size=512, learning_rate=1e-3, optimizer="adam", loss="normalised_mse"),
        TrainConfig(epochs=20, batch_size=128, learning_rate=5e-4, optimizer="adam", loss="normalised_mse"),
        "Nagabandi et al. 2017: MLP (512, 512), normalised, root-relative x/y, Adam 1e-3, batch 512, 60 epochs",
    ),
    "mlp_tuned": _preset(
        "mlp_tuned",
        ModelConfig(
            architecture="mlp",
            features=FeatureConfig(normalise=True, relative_positions=True),
            mlp=MLPConfig(hidden=(512, 512)),
        ),
        TrainConfig(
            epochs=60, batch_size=128, learning_rate=1e-3, optimizer="adam", loss="normalised_mse", lr_schedule="cosine"
        ),
        TrainConfig(
            epochs=20, batch_size=64, learning_rate=5e-4, optimizer="adam", loss="normalised_mse", lr_schedule="cosine"
        ),
        "the same MLP trained with the tricks that helped the GN: cosine schedule, batch 128",
    ),
    "mlp_paper": _preset(
        "mlp_paper",
        ModelConfig(architecture="mlp", features=FeatureConfig(normalise=True), mlp=MLPConfig(hidden=(512, 512))),
        TrainConfig(epochs=60, batch_size=512, learning_rate=1e-3, optimizer="adam", loss="normalised_mse"),
        TrainConfig(epochs=20, batch_size=128, learning_rate=5e-4, optimizer="adam", loss="normalised_mse"),
        "the mlp preset on the absolute state (world x/y), as the paper's baseline would see it",
    ),
}

_MLP_TUNED = PRESETS["mlp_tuned"]
PRESETS.update(
    {
        "gn_link": _preset(
            "gn_link",
            dataclasses.replace(_GN_BEST_MODEL, features=dataclasses.replace(_GN_BEST_MODEL.features, link_frame=True)),
            _GN_BEST_TRAIN,
            _GN_BEST_FINETUNE,
            "candidate: gn_best with velocities and predicted changes in each link's own frame",
        ),
        "gn_mp3": _preset(
            "gn_mp3",
            dataclasses.replace(_GN_BEST_MODEL, gn=dataclasses.replace(_GN_BEST_MODEL.gn, core_steps=3)),
            _GN_BEST_TRAIN,
            _GN_BEST_FINETUNE,
            "candidate: gn_best with GNB2 applied 3 times (shared weights): 4 message-passing steps",
        ),
        "gn_decoders": _preset(
            "gn_decoders",
            dataclasses.replace(_GN_BEST_MODEL, gn=dataclasses.replace(_GN_BEST_MODEL.gn, node_decoders="per_node")),
            _GN_BEST_TRAIN,
            _GN_BEST_FINETUNE,
            "candidate: gn_best with a linear node head per link",
        ),
        "gn_rollout": _preset(
            "gn_rollout",
            _GN_BEST_MODEL,
            dataclasses.replace(_GN_BEST_TRAIN, rollout_steps=3, epochs=10),
            dataclasses.replace(_GN_BEST_FINETUNE, rollout_steps=3, epochs=7),
            "candidate: gn_best trained on a 3-step open-loop loss, 10 epochs",
        ),
        "gn_mp3_decoders": _preset(
            "gn_mp3_decoders",
            dataclasses.replace(
                _GN_BEST_MODEL, gn=dataclasses.replace(_GN_BEST_MODEL.gn, core_steps=3, node_decoders="per_node")
            ),
            _GN_BEST_TRAIN,
            _GN_BEST_FINETUNE,
            "candidate: gn_mp3 and gn_decoders together",
        ),
        "gn_fast_mp3": _preset(
            "gn_fast_mp3",
            dataclasses.replace(
                PRESETS["gn_fast"].model, gn=dataclasses.replace(PRESETS["gn_fast"].model.gn, core_steps=3)
            ),
            PRESETS["gn_fast"].train,
            PRESETS["gn_fast"].finetune,
            "candidate: gn_fast with GNB2 applied 3 times (shared weights)",
        ),
        "gn_fast_decoders": _preset(
            "gn_fast_decoders",
            dataclasses.replace(
                PRESETS["gn_fast"].model,
                gn=dataclasses.replace(PRESETS["gn_fast"].model.gn, node_decoders="per_node"),
            ),
            PRESETS["gn_fast"].train,
            PRESETS["gn_fast"].finetune,
            "candidate: gn_fast with a linear node head per link (no extra planning cost)",
        ),
        "mlp_link": _preset(
            "mlp_link",
            dataclasses.replace(
                _MLP_TUNED.model, features=dataclasses.replace(_MLP_TUNED.model.features, link_frame=True)
            ),
            _MLP_TUNED.train,
            _MLP_TUNED.finetune,
            "candidate: mlp_tuned on the link-frame features and targets of gn_link",
        ),
    }
)

DEFAULT_PRESETS = {"gn": "gn_decoders", "mlp": "mlp"}
"""Preset used when only the architecture is given."""


def preset(name: str) -> Preset:
    """The preset called ``name``; ValueError naming the valid ones otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return PRESETS[name]


def resolve_preset(architecture: str, name: str | None = None) -> Preset:
    """``name`` (checked against ``architecture``) or the architecture's default preset."""
    if architecture not in DEFAULT_PRESETS:
        raise ValueError(f"unknown architecture {architecture!r}; valid: {', '.join(DEFAULT_PRESETS)}")
    chosen = preset(name or DEFAULT_PRESETS[architecture])
    if chosen.model.architecture != architecture:
        raise ValueError(
            f"preset {chosen.model.preset!r} is a {chosen.model.architecture!r} model, not {architecture!r}"
        )
    return chosen


def build_model(
    architecture: str,
    preset_name: str | None,
    topology: RobotTopology,
    device: torch.device | str = "cpu",
    seed: int = 0,
) -> ForwardModel:
    """A freshly initialised model (weights from ``seed``; the global RNG is left untouched)."""
    config = resolve_preset(architecture, preset_name).model
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ForwardModel(config, topology, device)

"""gn_model: learned forward models of the robot (graph network and MLP), trained online.

Core modules (no rclpy): :mod:`gn_model.config`, :mod:`gn_model.graph`, :mod:`gn_model.networks`,
:mod:`gn_model.reference`, :mod:`gn_model.normaliser`, :mod:`gn_model.model`, :mod:`gn_model.ensemble`,
:mod:`gn_model.presets`, :mod:`gn_model.training`, :mod:`gn_model.serialisation`,
:mod:`gn_model.buffer`, :mod:`gn_model.fused` (the GN's fused CPU inference kernel). The ROS node lives in
:mod:`gn_model.node`.

Entry points: :func:`gn_model.presets.build_model`, :class:`gn_model.model.ForwardModel`
(``predict_next``), :class:`gn_model.training.Trainer` / :class:`gn_model.training.BackgroundTraining`,
:func:`gn_model.serialisation.model_to_bytes` / :func:`gn_model.serialisation.model_from_bytes`,
:class:`gn_model.buffer.TransitionBuffer` and :class:`gn_model.buffer.TransitionPairer`.
"""

CORE_MODULES = (
    "gn_model.config",
    "gn_model.graph",
    "gn_model.networks",
    "gn_model.reference",
    "gn_model.normaliser",
    "gn_model.model",
    "gn_model.ensemble",
    "gn_model.presets",
    "gn_model.training",
    "gn_model.serialisation",
    "gn_model.buffer",
    "gn_model.fused",
)

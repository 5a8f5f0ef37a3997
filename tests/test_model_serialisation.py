"""gn_model.serialisation, presets and the node's parameter file."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import torch
import yaml

from gn_model.config import ModelNodeConfig
from gn_model.presets import DEFAULT_PRESETS, PRESETS, build_model, resolve_preset
from gn_model.serialisation import load_checkpoint, model_from_bytes, model_to_bytes, save_checkpoint
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf

torch.set_num_threads(1)
TOPOLOGIES = {robot: topology_from_mjcf(base_mjcf(robot)) for robot in ("half_cheetah", "ant")}
CONFIG_FILE = os.path.join(os.path.dirname(__file__), "..", "ros2_ws", "src", "gn_model", "config", "model.yaml")


def fitted_model(preset_name: str, robot: str = "half_cheetah", seed: int = 0):  # noqa: ANN201
    """A model of ``preset_name`` with random weights and a normaliser fitted on random data."""
    topology = TOPOLOGIES[robot]
    model = build_model(PRESETS[preset_name].model.architecture, preset_name, topology, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(64, topology.state_dim, generator=generator)
    model.fit_normaliser(states, torch.rand(64, topology.action_dim, generator=generator), 0.1 * states)
    return model


@pytest.mark.parametrize("preset_name", list(PRESETS))
def test_bytes_round_trip_gives_identical_predictions(preset_name: str) -> None:
    model = fitted_model(preset_name, "ant")
    model.info = {"version": 3, "dataset_size": 1234, "validation_loss": 0.25}
    data = model_to_bytes(model)
    rebuilt = model_from_bytes(data, "cpu")
    assert rebuilt.config == model.config and rebuilt.structure == model.structure
    assert rebuilt.info == model.info
    state = torch.randn(17, model.state_dim)
    action = torch.rand(17, model.action_dim) * 2 - 1
    with torch.no_grad():
        assert torch.equal(rebuilt.predict_next(state, action), model.predict_next(state, action))
    rebuilt_state = rebuilt.state_dict()
    assert all(torch.equal(tensor, rebuilt_state[name]) for name, tensor in model.state_dict().items())


def test_checkpoint_files_are_written_atomically(tmp_path) -> None:
    path = tmp_path / "model.pt"
    first, second = fitted_model("gn_best", seed=1), fitted_model("gn_best", seed=2)
    save_checkpoint(path, first)
    save_checkpoint(path, second)  # replaces
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]  # no temporary file left behind
    loaded = load_checkpoint(path)
    state = torch.randn(5, second.state_dim)
    action = torch.zeros(5, second.action_dim)
    with torch.no_grad():
        assert torch.equal(loaded.predict_next(state, action), second.predict_next(state, action))


def test_garbage_bytes_are_refused() -> None:
    with pytest.raises(ValueError):
        model_from_bytes(b"definitely not a model")
    with pytest.raises(ValueError):
        model_from_bytes(model_to_bytes(fitted_model("mlp"))[:100])


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
@pytest.mark.parametrize("preset_name", list(PRESETS))
def test_presets_predict_physical_next_states(robot: str, preset_name: str) -> None:
    model = fitted_model(preset_name, robot)
    state = torch.randn(8, model.state_dim)
    with torch.no_grad():
        next_state = model.predict_next(state, torch.zeros(8, model.action_dim))
    assert next_state.shape == state.shape and torch.isfinite(next_state).all()
    quaternions = next_state[:, : 13 * model.structure.num_nodes].view(8, -1, 13)[..., 3:7]
    assert torch.allclose(quaternions.norm(dim=-1), torch.ones(8, model.structure.num_nodes), atol=1e-5)
    assert not torch.equal(next_state, state)


def test_paper_preset_size_matches_the_paper() -> None:
    """Section 4.1: the GN has "approximately 6 times" the parameters of the (512, 512) MLP."""
    structure = TOPOLOGIES["half_cheetah"]
    ratio = (
        build_model("gn", "paper", structure).num_parameters() / build_model("mlp", "mlp", structure).num_parameters()
    )
    assert 5.0 < ratio < 7.0
    paper = PRESETS["paper"]
    assert paper.model.gn.hidden == (512, 512) and not paper.model.features.normalise
    assert paper.train.optimizer == "sgd" and paper.train.momentum == 0 and paper.train.loss == "paper_l2"
    assert paper.train.input_noise > 0


def test_paper_long_is_the_paper_gn_with_the_mlps_epochs() -> None:
    paper, long, mlp = PRESETS["paper"], PRESETS["paper_long"], PRESETS["mlp"]
    assert dataclasses.replace(long.model, preset="paper") == paper.model
    assert dataclasses.replace(long.train, epochs=paper.train.epochs) == paper.train
    assert (long.train.epochs, long.finetune.epochs) == (mlp.train.epochs, mlp.finetune.epochs)


def test_architecture_defaults_and_mismatches() -> None:
    assert resolve_preset("gn").model.preset == DEFAULT_PRESETS["gn"] == "gn_decoders"
    assert resolve_preset("mlp").model.architecture == "mlp"
    with pytest.raises(ValueError):
        resolve_preset("mlp", "paper")
    with pytest.raises(ValueError):
        build_model("transformer", None, TOPOLOGIES["ant"])


def test_parameter_file_has_the_contract_parameters() -> None:
    with open(CONFIG_FILE, encoding="utf-8") as handle:
        parameters = yaml.safe_load(handle)["gn_model"]["ros__parameters"]
    contract = {
        "architecture",
        "device",
        "data_dir",
        "train_every",
        "epochs_per_update",
        "batch_size",
        "learning_rate",
        "init_weights",
        "seed",
    }
    assert contract <= set(parameters) == {field.name for field in dataclasses.fields(ModelNodeConfig)}
    config = ModelNodeConfig(**parameters)
    assert config.architecture in DEFAULT_PRESETS
    with pytest.raises(ValueError):
        ModelNodeConfig(**{**parameters, "architecture": "rnn"})
    with pytest.raises(ValueError):
        ModelNodeConfig(**{**parameters, "learning_rate": float("nan")})
    assert np.isfinite(config.learning_rate)


def test_bfloat16_planning_copy_is_close_and_never_saved() -> None:
    model = fitted_model("gn_best", "ant")
    data = model_to_bytes(model)
    state = torch.randn(32, model.state_dim)
    action = torch.rand(32, model.action_dim) * 2 - 1
    with torch.no_grad():
        exact = model.predict_delta(state, action)
        model.set_planning_dtype(torch.bfloat16)
        fast = model.predict_delta(state, action)
    assert fast.dtype == torch.float32 and not torch.equal(fast, exact)
    assert (fast - exact).norm() < 0.05 * exact.norm()  # bfloat16 keeps ~3 significant digits
    # with gradients: the float32 core (the torch path; `exact` came from the fused kernel: equal to 1e-5)
    assert torch.allclose(model.predict_delta(state, action), exact, atol=1e-5, rtol=0)
    assert set(model.state_dict()) == set(model_from_bytes(data).state_dict())  # the copy is not saved
    model.set_planning_dtype(None)
    with torch.no_grad():
        assert torch.equal(model.predict_delta(state, action), exact)


def test_clip_bounds_the_standardised_inputs() -> None:
    model = fitted_model("gn_best")
    assert model.config.features.clip == 10.0
    far = torch.full((2, model.state_dim), 1e6)
    with torch.no_grad():
        normalised = model.normaliser.normalise_features(far)
        assert normalised.abs().max() <= 10.0
        assert torch.isfinite(model.predict_next(far, torch.zeros(2, model.action_dim))).all()

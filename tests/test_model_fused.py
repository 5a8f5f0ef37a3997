"""The fused CPU kernel of the GN (gn_model.fused) computes the same function as the torch path and the
loop reference, follows weight changes, and steps aside where it does not apply."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gn_model import fused
from gn_model.presets import build_model
from gn_model.reference import reference_graph_network
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf

pytestmark = pytest.mark.skipif(
    shutil.which(os.environ.get("CXX", "g++")) is None, reason="no C++ compiler: the kernel cannot be built here"
)
COVERED = ["gn_best", "gn_fast", "gn_decoders", "gn_link"]


def _model(robot: str, preset_name: str, seed: int = 3):
    model = build_model("gn", preset_name, topology_from_mjcf(base_mjcf(robot)), seed=seed)
    with torch.no_grad():  # non-trivial biases everywhere (the default init leaves some near zero)
        generator = torch.Generator().manual_seed(seed)
        for parameter in model.core.parameters():
            parameter.add_(0.05 * torch.randn(parameter.shape, generator=generator))
    return model


def _inputs(topology, batch: int, seed: int):
    generator = torch.Generator().manual_seed(seed)
    features = torch.randn(batch, topology.state_dim, generator=generator)
    action = torch.rand(batch, topology.action_dim, generator=generator) * 2 - 1
    return features, action


def _torch_path(network, features, action, monkeypatch):
    with monkeypatch.context() as patch, torch.no_grad():
        patch.setenv("GN_FUSED", "0")
        return network(features, action)


def test_the_kernel_builds_here() -> None:
    assert fused.library() is not None, fused.unavailable_reason()


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
@pytest.mark.parametrize("preset_name", COVERED)
def test_fused_equals_the_loop_reference(robot: str, preset_name: str) -> None:
    model = _model(robot, preset_name)
    features, action = _inputs(model.structure, 5, 1)
    with torch.no_grad():
        looped = reference_graph_network(model.core, features, action)
        out = model.core(features, action)
    assert fused.PROGRAMS[model.core][1] is not None, "the kernel was not used"
    assert torch.allclose(out, looped, atol=1e-5, rtol=0)
    assert looped.abs().max() > 1e-2


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [1, 15, 16, 17, 1000])
@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
def test_fused_equals_the_torch_path_for_any_batch(robot: str, batch: int, threads: int, monkeypatch) -> None:
    """Tiles of 16 graphs split across threads: partial tiles and uneven splits give the same rows."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for preset_name in ("gn_best", "gn_decoders"):
            model = _model(robot, preset_name, seed=batch)
            features, action = _inputs(model.structure, batch, batch)
            with torch.no_grad():
                out = model.core(features, action)
            expected = _torch_path(model.core, features, action, monkeypatch)
            assert torch.allclose(out, expected, atol=1e-5, rtol=0), (out - expected).abs().max()
    finally:
        torch.set_num_threads(previous)


def test_non_contiguous_inputs_are_read_correctly(monkeypatch) -> None:
    model = _model("half_cheetah", "gn_fast")
    features, action = _inputs(model.structure, 40, 2)
    features_t = features.t().contiguous().t()  # same values, column-major
    action_wide = torch.cat((action, action), dim=1)[:, : action.shape[1]]
    with torch.no_grad():
        out = model.core(features_t, action_wide)
    assert torch.allclose(out, _torch_path(model.core, features, action, monkeypatch), atol=1e-5, rtol=0)


def test_the_program_follows_weight_changes(monkeypatch) -> None:
    """An optimiser step and a load_state_dict both change the parameters in place: the next call rebuilds."""
    model = _model("half_cheetah", "gn_best")
    features, action = _inputs(model.structure, 32, 4)
    with torch.no_grad():
        before = model.core(features, action)
    optimiser = torch.optim.SGD(model.core.parameters(), lr=0.05)
    model.core(features, action).square().mean().backward()  # grad enabled: the torch path
    optimiser.step()
    with torch.no_grad():
        after_step = model.core(features, action)
    assert (after_step - before).abs().max() > 1e-3
    assert torch.allclose(after_step, _torch_path(model.core, features, action, monkeypatch), atol=1e-5, rtol=0)

    other = _model("half_cheetah", "gn_best", seed=11)
    model.core.load_state_dict(other.core.state_dict())
    with torch.no_grad():
        loaded = model.core(features, action)
        expected = other.core(features, action)
    assert torch.allclose(loaded, expected, atol=1e-6, rtol=0)


def test_a_copy_of_a_network_that_planned_is_independent(monkeypatch) -> None:
    """deepcopy (what set_planning_dtype and the benchmarks do) works after a fused call; the copy gets its
    own program."""
    import copy

    model = _model("half_cheetah", "gn_best")
    features, action = _inputs(model.structure, 16, 8)
    with torch.no_grad():
        model.core(features, action)
    twin = copy.deepcopy(model)
    with torch.no_grad():
        for parameter in twin.core.parameters():
            parameter.mul_(1.1)
        out, twin_out = model.core(features, action), twin.core(features, action)
    assert (out - twin_out).abs().max() > 1e-3
    assert torch.allclose(twin_out, _torch_path(twin.core, features, action, monkeypatch), atol=1e-5, rtol=0)


def test_gradients_never_take_the_kernel() -> None:
    model = _model("half_cheetah", "gn_best")
    features, action = _inputs(model.structure, 8, 5)
    out = model.core(features, action)
    assert out.requires_grad
    assert model.core not in fused.PROGRAMS


def test_where_the_kernel_does_not_apply_the_torch_path_runs(monkeypatch) -> None:
    paper = _model("half_cheetah", "paper")  # two hidden layers per f: not covered
    assert fused.supported(paper.core) is not None
    features, action = _inputs(paper.structure, 6, 6)
    with torch.no_grad():
        out = paper.core(features, action)
        looped = reference_graph_network(paper.core, features, action)
    assert fused.PROGRAMS[paper.core][1] is None
    assert torch.allclose(out, looped, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="does not cover"):
        fused.build_program(paper.core)

    model = _model("half_cheetah", "gn_best")
    assert model.core._fused_program(features.double(), action.double()) is None  # float64: the torch path
    assert model.core not in fused.PROGRAMS
    monkeypatch.setenv("GN_FUSED", "0")
    with torch.no_grad():
        model.core(features, action)
    assert model.core not in fused.PROGRAMS


def test_bad_shapes_and_dimensions_are_refused() -> None:
    model = _model("half_cheetah", "gn_best")
    program = fused.build_program(model.core)
    features, action = _inputs(model.structure, 4, 7)
    with pytest.raises(ValueError, match="expected"):
        program(features[:, :-1], action)
    with pytest.raises(ValueError, match="expected"):
        program(features, action[:, :-1])
    dims = program.dims.clone()
    dims[3] = 63  # hidden width not a multiple of 8: the kernel refuses rather than reading past its buffers
    broken = fused.FusedProgram(dims, program.topology, program.weights, program.pointers, program.state_dim, 6)
    with pytest.raises(RuntimeError, match="refused"):
        broken(features, action)
    assert program(features[:0], action[:0]).shape == (0, features.shape[1])


def test_the_kernel_shares_torchs_openmp_runtime() -> None:
    """With GNU OpenMP torch (the PyPI wheels) the kernel's threads are torch's own: one libgomp in the process,
    so torch's idle workers, which spin after every op, are the ones that run the kernel's tiles."""
    if "parallel backend: OpenMP" not in torch.__config__.parallel_info():
        pytest.skip("torch is not built with OpenMP here")
    assert fused.library() is not None
    assert fused.uses_openmp()
    maps = Path("/proc/self/maps").read_text().splitlines()
    assert len({line.split()[-1] for line in maps if "libgomp" in line}) == 1


def test_a_fresh_cache_compiles_the_kernel(tmp_path: Path) -> None:
    environment = {**os.environ, "GN_FUSED_CACHE": str(tmp_path / "cache")}
    code = "from gn_model import fused; import sys; sys.exit(0 if fused.library() else fused.unavailable_reason())"
    subprocess.run([sys.executable, "-c", code], env=environment, check=True, timeout=300)
    assert len(list((tmp_path / "cache").glob("gn_fused_*.so"))) == 1


# --- the whole model step (ForwardModel.predict_next: features, normaliser, network, state update) ---


def _fitted_model(robot: str, preset_name: str, seed: int = 5, **features_changes):
    """A preset's model with perturbed weights and a normaliser fitted on data of very unequal scales."""
    import dataclasses

    from gn_model.model import ForwardModel

    base = _model(robot, preset_name, seed)
    config = base.config
    if "renormalise_quaternions" in features_changes:
        config = dataclasses.replace(config, renormalise_quaternions=features_changes.pop("renormalise_quaternions"))
    config = dataclasses.replace(config, features=dataclasses.replace(config.features, **features_changes))
    model = ForwardModel(config, base.structure)
    model.core.load_state_dict(base.core.state_dict())
    generator = torch.Generator().manual_seed(seed)
    size, state_dim, action_dim = 400, model.structure.state_dim, model.structure.action_dim
    scales = 10.0 ** torch.empty(state_dim).uniform_(-2, 1, generator=generator)
    states = torch.randn(size, state_dim, generator=generator) * scales + torch.randn(state_dim, generator=generator)
    actions = torch.rand(size, action_dim, generator=generator) * 2 - 1
    deltas = torch.randn(size, state_dim, generator=generator) * scales * 0.1
    deltas[:, 5] = 0.0  # a constant delta dimension: denormalised to its mean, not the raw output
    model.fit_normaliser(states, actions, deltas)
    return model.eval(), states, actions


def _step_inputs(states: torch.Tensor, actions: torch.Tensor, batch: int, seed: int, outliers: bool = True):
    generator = torch.Generator().manual_seed(seed)
    rows = torch.randint(0, states.shape[0], (batch,), generator=generator)
    state, action = states[rows].clone(), actions[rows].clone()
    if outliers:  # far outside the fitted range: the clamp of the normalised features acts
        state[::3] *= 40.0
    return state, action


def _torch_step(model, state, action, monkeypatch):
    with monkeypatch.context() as patch, torch.no_grad():
        patch.setenv("GN_FUSED", "0")
        return model.predict_next(state, action)


@pytest.mark.parametrize(
    "changes",
    [{}, {"normalise": False}, {"relative_positions": False}, {"clip": 0.0}, {"renormalise_quaternions": False}],
    ids=["default", "no-normaliser", "absolute-positions", "no-clip", "no-renormalisation"],
)
@pytest.mark.parametrize("preset_name", ["gn_best", "gn_decoders", "gn_fast"])
@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
def test_the_fused_step_equals_the_torch_path(robot: str, preset_name: str, changes: dict, monkeypatch) -> None:
    model, states, actions = _fitted_model(robot, preset_name, **dict(changes))
    # without a clamp, outliers drive the activations into the hundreds, where float32 sums in another order
    # differ by more than 1e-5 of the output
    state, action = _step_inputs(states, actions, 37, 3, outliers=changes.get("clip", 1.0) > 0)
    with torch.no_grad():
        out = model.predict_next(state, action)
    assert model in fused.IOS, "the step did not run in the kernel"
    expected = _torch_step(model, state, action, monkeypatch)
    scale = expected.abs().clamp_min(1.0)
    assert ((out - expected).abs() / scale).max() < 1e-5, ((out - expected).abs() / scale).max()
    assert (expected - state).abs().max() > 1e-2  # the step moved the state: the comparison means something


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [1, 17, 1000])
def test_the_fused_step_for_any_batch_and_threads(batch: int, threads: int, monkeypatch) -> None:
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        model, states, actions = _fitted_model("ant", "gn_decoders", seed=batch)
        state, action = _step_inputs(states, actions, batch, batch)
        with torch.no_grad():
            out = model.predict_next(state, action)
        expected = _torch_step(model, state, action, monkeypatch)
        assert torch.allclose(out, expected, atol=1e-5, rtol=1e-5)
    finally:
        torch.set_num_threads(previous)


def test_the_fused_step_follows_a_refitted_normaliser(monkeypatch) -> None:
    model, states, actions = _fitted_model("half_cheetah", "gn_best")
    state, action = _step_inputs(states, actions, 20, 1)
    with torch.no_grad():
        before = model.predict_next(state, action)
    model.fit_normaliser(states * 2.0, actions, (states[1:] - states[:-1]).repeat(2, 1)[: states.shape[0]])
    with torch.no_grad():
        after = model.predict_next(state, action)
    assert (after - before).abs().max() > 1e-3
    assert torch.allclose(after, _torch_step(model, state, action, monkeypatch), atol=1e-5, rtol=1e-5)


def test_a_replaced_parameter_rebuilds_the_program(monkeypatch) -> None:
    """Assigning a new Parameter (not an in-place change) is seen too (the structure generation)."""
    model, states, actions = _fitted_model("half_cheetah", "gn_best")
    state, action = _step_inputs(states, actions, 20, 2)
    with torch.no_grad():
        before = model.predict_next(state, action)
        model.core.joint_head.weight = torch.nn.Parameter(model.core.joint_head.weight * 3.0)
        after = model.predict_next(state, action)
    assert (after - before).abs().max() > 1e-3
    assert torch.allclose(after, _torch_step(model, state, action, monkeypatch), atol=1e-5, rtol=1e-5)


def test_link_frame_features_take_the_network_kernel_only(monkeypatch) -> None:
    """gn_link rotates features into each link's frame: that stays in torch, the network still runs fused."""
    model = _model("half_cheetah", "gn_link")
    state, action = _inputs(model.structure, 9, 4)
    state[:, 3:7] = torch.nn.functional.normalize(state[:, 3:7], dim=-1)
    with torch.no_grad():
        out = model.predict_next(state, action)
    assert model not in fused.IOS
    assert fused.PROGRAMS[model.core][1] is not None
    assert torch.allclose(out, _torch_step(model, state, action, monkeypatch), atol=1e-5, rtol=1e-5)


def test_the_fused_step_refuses_mismatched_inputs() -> None:
    model, states, actions = _fitted_model("half_cheetah", "gn_best")
    state, action = _step_inputs(states, actions, 6, 3)
    with torch.no_grad():
        with pytest.raises(ValueError, match="must be"):
            model.predict_next(state, action[:5])
        with pytest.raises(ValueError, match="expected"):
            model.predict_next(state, action[:, :-1])
    program = fused.PROGRAMS[model.core][1]
    with pytest.raises(ValueError, match="must be"):
        program(state, action[:5])

"""model_node as a process beside sim_node: online training, weights, crash-safe buffer."""

from __future__ import annotations

import signal
import time

import numpy as np
from ros_helpers import Probe, spin_until, start_node, stop_node
from std_srvs.srv import Trigger

from gn_model.buffer import TransitionBuffer
from gn_model.serialisation import model_from_bytes


def _wait_for_model_node(probe) -> None:  # noqa: ANN001
    """Until a (new) model_node receives the waiting state: the simulator re-publishes it every
    action_timeout and the node reports the repeats it ignored, so a repeat proves reception."""
    probe.diagnostics.clear()
    assert spin_until(probe, lambda: int(probe.diagnostic_values("gn_model").get("ignored_states", 0)) >= 1, 60.0), (
        "model_node receives no states"
    )


def _drive(probe, steps: int, rng: np.random.Generator) -> None:  # noqa: ANN001
    for _ in range(steps):
        probe.step(rng.uniform(-1, 1, 6))


def _drive_until(probe, condition, rng: np.random.Generator, timeout: float = 150.0) -> bool:  # noqa: ANN001
    """Wait for ``condition``, driving 100 more steps after every 15 s without it: a retraining comes
    ``train_every`` transitions after the previous one started, which is late on a loaded machine (CI once
    saw the first start at 406 instead of 300, so 700 steps never reached the second)."""
    deadline = time.monotonic() + timeout
    while not spin_until(probe, condition, 15.0):
        if time.monotonic() > deadline:
            return False
        _drive(probe, 100, rng)
    return True


def _transitions_seen(probe) -> int:  # noqa: ANN001
    """Every distinct state after a step (step >= 1) ends one transition (episodes end at 1000)."""
    return len({(m.episode, m.step) for m in probe.states if m.step >= 1})


def test_trains_publishes_and_survives_sigkill(tmp_path, ros_context) -> None:  # noqa: ANN001
    data_dir = tmp_path / "model_data"
    model_params = {"data_dir": str(data_dir), "train_every": 300, "epochs_per_update": 2, "architecture": "gn"}
    sim = start_node("gn_sim", "sim_node", {"seed": 1}, tmp_path / "sim.log")
    model = start_node("gn_model", "model_node", model_params, tmp_path / "model.log")
    probe = Probe("model_probe")
    rng = np.random.default_rng(0)
    try:
        assert spin_until(probe, lambda: bool(probe.states), 30.0)
        _wait_for_model_node(probe)
        _drive(probe, 700, rng)
        assert _drive_until(probe, lambda: len({w.version for w in probe.weights}) >= 2, rng), (
            tmp_path / "model.log"
        ).read_text()[-3000:]
        sent = _transitions_seen(probe)
        versions = [w.version for w in probe.weights]
        assert versions == sorted(versions) and versions[0] >= 1
        newest = probe.weights[-1]
        assert newest.architecture == "gn" and newest.robot == "half_cheetah" and newest.dataset_size >= 300
        rebuilt = model_from_bytes(bytes(newest.data))
        assert rebuilt.state_dim == 103 and np.isfinite(newest.train_loss)

        # everything received is on disk after `save`
        response = probe.call(Trigger, "gn_model/save", Trigger.Request())
        assert response.success, response.message
        with TransitionBuffer(data_dir) as on_disk:
            assert len(on_disk) == sent
        before_kill_version = versions[-1]

        # SIGKILL (no chance to clean up), then restart on the same data_dir
        stop_node(model, sig=signal.SIGKILL)
        probe.weights.clear()
        model = start_node("gn_model", "model_node", model_params, tmp_path / "model2.log")
        _wait_for_model_node(probe)
        assert spin_until(probe, lambda: probe.diagnostic_values("gn_model").get("dataset_size") == str(sent), 30.0)
        assert spin_until(probe, lambda: bool(probe.weights), 30.0)  # the checkpoint is published again
        assert probe.weights[-1].version >= before_kill_version
        # and it goes on learning from there
        _drive(probe, 350, rng)
        assert _drive_until(probe, lambda: probe.weights[-1].version > before_kill_version, rng), (
            # seen once in CI beside an experiment: no retraining logged; say what the node had received
            f"sent {sent} transitions, node diagnostics {probe.diagnostic_values('gn_model')}; log: "
            + (tmp_path / "model2.log").read_text()[-2000:]
        )
        sent = _transitions_seen(probe)
        assert stop_node(model) == 0  # SIGTERM: clean exit, buffer flushed
        with TransitionBuffer(data_dir) as on_disk:
            assert len(on_disk) == sent
    finally:
        probe.destroy_node()
        stop_node(model)
        stop_node(sim)


def test_rejects_bad_parameters(tmp_path) -> None:  # noqa: ANN001
    process = start_node("gn_model", "model_node", {"architecture": "transformer"}, tmp_path / "bad.log")
    assert process.wait(60) == 2
    text = (tmp_path / "bad.log").read_text()
    assert "transformer" in text and "gn" in text and "mlp" in text


def test_a_node_without_weights_trains_on_what_it_has_once_the_data_stops(tmp_path, ros_context) -> None:  # noqa: ANN001
    """A lockstep controller that waits for the first weights stops the data; train_every is never reached
    (here 10^6), so after first_training_when_idle seconds the node trains on the transitions it has (all of
    them: validation_fraction 0 holds none out, and the weights carry no validation loss)."""
    params = {
        "architecture": "mlp",
        "train_every": 10**6,
        "epochs_per_update": 1,
        "first_training_when_idle": 1.0,
        "validation_fraction": 0.0,
    }
    sim = start_node("gn_sim", "sim_node", {"seed": 2}, tmp_path / "sim.log")
    model = start_node("gn_model", "model_node", {**params, "data_dir": str(tmp_path / "a")}, tmp_path / "a.log")
    probe = Probe("idle_probe")
    try:
        assert spin_until(probe, lambda: bool(probe.states), 30.0)
        _wait_for_model_node(probe)
        _drive(probe, 40, np.random.default_rng(1))
        sent = _transitions_seen(probe)
        assert spin_until(probe, lambda: bool(probe.weights), 60.0), (tmp_path / "a.log").read_text()[-2000:]
        assert probe.weights[-1].version == 1 and probe.weights[-1].dataset_size == sent
        assert "no new transition for" in (tmp_path / "a.log").read_text()
        assert np.isnan(probe.weights[-1].validation_loss)
        trained = f"trained on {sent} transitions, 0 held out"  # logged just after the weights are published
        assert spin_until(probe, lambda: trained in (tmp_path / "a.log").read_text(), 10.0), trained
    finally:
        probe.destroy_node()
        for process in (model, sim):
            stop_node(process)

"""gn_model.training on real simulator data: learning, fine-tuning, background runs, splits."""

from __future__ import annotations

import dataclasses
import os
import sys
import threading

import numpy as np
import pytest
import torch

from gn_model.model import TransitionBatch
from gn_model.presets import build_model, preset
from gn_model.training import BackgroundTraining, Trainer, TransitionData, split_by_episode
from gn_robot.robots import base_mjcf
from gn_robot.topology import topology_from_mjcf
from gn_tools.collect import collect_transitions

torch.set_num_threads(1)
TOPOLOGY = topology_from_mjcf(base_mjcf("half_cheetah"))


@pytest.fixture(scope="module")
def healthy() -> TransitionData:
    """3000 half-cheetah transitions, 20 episodes of 150 steps (random and scripted-gait actions)."""
    return collect_transitions("half_cheetah", 3000, seed=5, episode_steps=150)


def normalised_mse(predicted: np.ndarray, true: np.ndarray, variance: np.ndarray) -> float:
    varying = variance > 1e-12
    return float(np.mean(np.square(predicted - true)[:, varying] / variance[varying]))


def test_short_training_predicts_much_better_than_no_change(healthy: TransitionData) -> None:
    """Threshold: the validation MSE must be below 0.5 x the MSE of predicting "no change".

    A model that learned nothing about the state and action can at best predict the mean
    change, which scores about 1.0 x the no-change error here (the mean change is almost 0).
    Measured for this setup (gn_best, 4 epochs, 2-5 s): 0.29 x with seed 0 and with seed 1
    (the MLP preset: about 0.14 x after 8 epochs), so 0.5 x fails a model that learned much
    less than that and leaves room for platform differences.
    """
    model = build_model("gn", "gn_best", TOPOLOGY, seed=0)
    config = dataclasses.replace(preset("gn_best").train, epochs=4, seed=0)
    result = Trainer(model, config).fit(healthy)
    assert result.epochs == 4 and result.train_transitions + result.validation_transitions == len(healthy)

    _, validation = split_by_episode(healthy.episodes, config.validation_fraction, config.seed, healthy.steps)
    held_out = healthy.subset(validation)
    variance = healthy.subset(~validation).deltas.var(axis=0)
    with torch.no_grad():
        predicted = model.predict_next(torch.as_tensor(held_out.states), torch.as_tensor(held_out.actions)).numpy()
    model_error = normalised_mse(predicted, held_out.next_states, variance)
    no_change_error = normalised_mse(held_out.states, held_out.next_states, variance)
    assert model_error < 0.5 * no_change_error, (model_error, no_change_error)
    # The trainer's own validation metric measures the same thing (without quaternion rescaling).
    assert result.validation_mse == pytest.approx(model_error, rel=0.2)


def test_fine_tuning_adapts_to_a_crippled_joint_and_keeps_the_normaliser(healthy: TransitionData) -> None:
    model = build_model("gn", "gn_best", TOPOLOGY, seed=0)
    Trainer(model, dataclasses.replace(preset("gn_best").train, epochs=4)).fit(healthy)
    statistics = {name: buffer.clone() for name, buffer in model.normaliser.named_buffers()}
    crippled = collect_transitions("half_cheetah", 1200, seed=9, episode_steps=150, crippled_joint="bthigh")

    config = dataclasses.replace(preset("gn_best").finetune, epochs=0)
    before = Trainer(model, config).fit(crippled).validation_mse  # 0 epochs: just evaluates
    after = Trainer(model, dataclasses.replace(config, epochs=4)).fit(crippled).validation_mse
    assert after < before
    for name, buffer in model.normaliser.named_buffers():
        assert torch.equal(buffer, statistics[name]), name


def test_background_training_reports_progress_and_leaves_the_live_model_alone(healthy: TransitionData) -> None:
    model = build_model("mlp", "mlp", TOPOLOGY, seed=0)
    weights = {name: p.clone() for name, p in model.named_parameters()}
    epochs_seen: list[int] = []
    job = BackgroundTraining(
        model,
        dataclasses.replace(preset("mlp").train, epochs=3),
        healthy,
        progress=lambda p: epochs_seen.append(p.epoch),
    )
    assert job.wait(timeout=120)
    assert job.error is None and job.result is not None and not job.result.stopped
    assert epochs_seen == [1, 2, 3]
    assert all(torch.equal(p, weights[name]) for name, p in model.named_parameters())
    assert not all(torch.equal(p, weights[name]) for name, p in job.model.named_parameters())
    assert np.isfinite(job.result.validation_loss) and job.result.transitions_per_second > 0

    started = threading.Event()
    cancelled = BackgroundTraining(
        model, dataclasses.replace(preset("mlp").train, epochs=500), healthy, progress=lambda p: started.set()
    )
    assert started.wait(timeout=60)
    cancelled.cancel()
    assert cancelled.wait(timeout=60)
    assert cancelled.result is not None and cancelled.result.stopped and cancelled.result.epochs < 500


@pytest.mark.skipif(sys.platform != "linux", reason="per-thread nice values are Linux's")
def test_background_training_runs_nicer_and_leaves_the_caller_as_it_was(healthy: TransitionData) -> None:
    model = build_model("mlp", "mlp", TOPOLOGY, seed=0)
    caller = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen: list[int] = []  # the training thread's own nice value, read inside it
    job = BackgroundTraining(
        model,
        dataclasses.replace(preset("mlp").train, epochs=1),
        healthy,
        progress=lambda _: seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id())),
        niceness=5,
    )
    assert job.wait(timeout=120) and job.error is None
    assert job.niceness_applied is True and seen == [min(19, caller + 5)]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == caller
    plain = BackgroundTraining(model, dataclasses.replace(preset("mlp").train, epochs=1), healthy)
    assert plain.wait(timeout=120) and plain.niceness_applied is None
    with pytest.raises(ValueError, match="niceness"):
        BackgroundTraining(model, preset("mlp").train, healthy, niceness=20)


def test_multi_step_loss_is_the_open_loop_error() -> None:
    model = build_model("gn", "gn_best", TOPOLOGY, seed=2).double()
    generator = torch.Generator().manual_seed(0)
    states0 = torch.randn(4, TOPOLOGY.state_dim, generator=generator, dtype=torch.float64)
    actions = torch.rand(4, 2, TOPOLOGY.action_dim, generator=generator, dtype=torch.float64)
    deltas = 0.1 * torch.randn(4, 2, TOPOLOGY.state_dim, generator=generator, dtype=torch.float64)
    model.fit_normaliser(states0, actions[:, 0], deltas[:, 0])
    states1 = states0 + deltas[:, 0]
    batch = TransitionBatch(torch.stack((states0, states1), dim=1), actions, deltas)
    # Open loop by hand: s^_1 = s_0 + f(s_0), s^_2 = s^_1 + f(s^_1); errors against s_1, s_2.
    predicted1 = states0 + model.predict_delta(states0, actions[:, 0])
    predicted2 = predicted1 + model.predict_delta(predicted1, actions[:, 1])
    errors = (predicted1 - states1, predicted2 - (states1 + deltas[:, 1]))
    weight = model.normaliser.delta_error_scale()
    expected = sum((e * weight).square().sum(-1).mean() / weight.count_nonzero() for e in errors) / 2
    assert torch.allclose(model.loss(batch, "normalised_mse"), expected, rtol=1e-10)
    paper = sum(0.5 * e.square().sum(-1).mean() for e in errors) / 2
    assert torch.allclose(model.loss(batch, "paper_l2"), paper, rtol=1e-10)


def test_episode_split_holds_out_whole_episodes_stably() -> None:
    episodes = np.repeat(np.arange(40), 25)
    train, validation = split_by_episode(episodes, 0.25, seed=3)
    held = set(episodes[validation])
    assert held and not held & set(episodes[train])
    assert 4 <= len(held) <= 16  # about 10 of 40
    grown = np.concatenate([episodes, np.repeat(np.arange(40, 60), 25)])
    _, grown_validation = split_by_episode(grown, 0.25, seed=3)
    assert set(grown[grown_validation]) & set(range(40)) == held  # old episodes keep their side
    one = np.zeros(10, dtype=int)
    train, validation = split_by_episode(one, 0.2, seed=0, steps=np.arange(10)[::-1])
    assert validation.tolist() == [True, True] + [False] * 8  # the last steps of the only episode


def test_block_split_trains_on_every_episode_and_keeps_blocks_on_their_side() -> None:
    """The online split: blocks of steps, so a newest (e.g. crippled) episode is never held out whole."""
    steps = np.tile(np.arange(1000), 3)
    episodes = np.repeat(np.arange(3), 1000)
    # By whole episodes, seed 0 holds out episode 2: the one a fault at step 2000 makes the crippled robot's.
    _, by_episode = split_by_episode(episodes, 0.2, seed=0, steps=steps)
    assert set(episodes[by_episode]) == {2}
    train, validation = split_by_episode(episodes, 0.2, seed=0, steps=steps, block_steps=100)
    for episode in range(3):
        assert train[episodes == episode].mean() >= 0.5  # every episode mostly trained on
    assert 0.05 <= validation.mean() <= 0.4  # about 6 of 30 blocks
    assert not (train & validation).any() and (train | validation).all()
    for block in range(30):  # whole blocks on one side
        assert len(set(validation[block * 100 : (block + 1) * 100].tolist())) == 1
    grown_steps, grown_episodes = np.tile(np.arange(1000), 5), np.repeat(np.arange(5), 1000)
    _, grown = split_by_episode(grown_episodes, 0.2, seed=0, steps=grown_steps, block_steps=100)
    assert (grown[:3000] == validation).all()  # old blocks keep their side as the buffer grows
    _, other_seed = split_by_episode(episodes, 0.2, seed=1, steps=steps, block_steps=100)
    assert (other_seed != validation).any()
    # one block only: its last steps are held out, as for a single episode
    _, single = split_by_episode(np.zeros(50, dtype=int), 0.2, seed=0, steps=np.arange(50), block_steps=100)
    assert single.tolist() == [False] * 40 + [True] * 10
    with pytest.raises(ValueError, match="needs the transitions' steps"):
        split_by_episode(episodes, 0.2, seed=0, block_steps=100)


def test_windows_only_join_consecutive_steps_of_one_episode() -> None:
    states = np.arange(8, dtype=float)[:, None].repeat(3, axis=1)
    next_states = states + 1
    next_states[3] = 99  # transition 3 does not end where transition 4 starts
    data = TransitionData.from_arrays(
        [0, 0, 0, 0, 0, 1, 1, 1], [0, 1, 2, 3, 4, 0, 1, 3], states, np.zeros((8, 1)), next_states
    )
    assert data.windows(2).tolist() == [[0, 1], [1, 2], [2, 3], [5, 6]]
    assert data.windows(3).tolist() == [[0, 1, 2], [1, 2, 3]]
    assert sorted(data.windows(1).ravel().tolist()) == list(range(8))


def test_a_gradient_step_budget_costs_the_same_whatever_the_data_size(healthy: TransitionData) -> None:
    """gradient_steps: exactly that many optimiser steps, validated ten times, on 600 or 3000 rows."""
    config = dataclasses.replace(preset("mlp").train, batch_size=32, gradient_steps=25, epochs=99, seed=0)
    for size in (600, len(healthy)):
        model = build_model("mlp", "mlp", TOPOLOGY, seed=0)
        progress: list[tuple[int, int]] = []
        result = Trainer(model, config).fit(
            healthy.subset(np.arange(size)), progress=lambda p, seen=progress: seen.append((p.epoch, p.epochs))
        )
        assert result.gradient_steps == 25 and result.epochs == 9  # rounds of ceil(25 / 10) = 3 steps
        assert progress == [(epoch, 9) for epoch in range(1, 10)]
        assert np.isfinite(result.validation_mse)
    # The epoch schedule is unchanged by the budget's code path: every window once per epoch.
    epochs = dataclasses.replace(config, gradient_steps=0, epochs=2)
    result = Trainer(build_model("mlp", "mlp", TOPOLOGY, seed=0), epochs).fit(healthy)
    assert result.gradient_steps == 2 * int(np.ceil(result.train_transitions / 32))


def test_recent_fraction_draws_that_share_of_each_batch_from_the_newest_windows(healthy: TransitionData) -> None:
    from gn_model.training import _recent_windows

    train_mask, _ = split_by_episode(healthy.episodes, 0.2, 0, healthy.steps)
    train = healthy.subset(train_mask)
    windows = torch.as_tensor(train.windows(1))
    recent = _recent_windows(train_mask, windows, len(healthy), 450)
    data_rows = np.nonzero(train_mask)[0]
    newest = set(np.nonzero(data_rows >= len(healthy) - 450)[0].tolist())
    assert 0 < len(recent) <= 450 and {int(windows[r, 0]) for r in recent} == newest
    assert len(_recent_windows(train_mask, windows, len(healthy), 0)) == 0

    config = dataclasses.replace(preset("mlp").train, batch_size=40, gradient_steps=30, recent_fraction=0.25)
    trainer = Trainer(build_model("mlp", "mlp", TOPOLOGY, seed=0), config)
    batches = [rows for batch_round in trainer._rounds(len(windows), recent) for rows in batch_round]
    recent_rows = set(recent.tolist())
    assert len(batches) == 30 and all(len(rows) == 40 for rows in batches)
    assert all(set(rows[-10:].tolist()) <= recent_rows for rows in batches)  # 25 % of 40 from the newest
    # The rest is uniform over the whole split: over 30 batches of 30 it reaches beyond the newest rows.
    assert len({int(r) for rows in batches for r in rows[:-10]} - recent_rows) > 100
    # Without recent data (the first update) every row is uniform.
    uniform = trainer._rounds(len(windows), torch.zeros(0, dtype=torch.int64))
    assert sum(len(b) for r in uniform for b in r) == 30 * 40


def test_train_config_refuses_bad_budgets() -> None:
    from gn_model.config import ModelNodeConfig, TrainConfig

    with pytest.raises(ValueError, match="gradient_steps"):
        TrainConfig(gradient_steps=-1)
    with pytest.raises(ValueError, match="recent_fraction"):
        TrainConfig(recent_fraction=1.0)
    with pytest.raises(ValueError, match="gradient_steps_per_update"):
        ModelNodeConfig(gradient_steps_per_update=-5)
    with pytest.raises(ValueError, match="recent_fraction"):
        ModelNodeConfig(recent_fraction=-0.1)

"""Fitting a :class:`gn_model.model.ForwardModel` on transitions grouped by episode.

``Trainer(model, TrainConfig(...)).fit(data) -> TrainResult``: episode-based train/validation
split, normaliser fitted on the training split (unless the model is being fine-tuned), epochs of
shuffled mini-batches of windows of ``rollout_steps`` consecutive transitions, validation after
every epoch. Fine-tuning is ``fit`` on a model that already has weights (its normaliser is kept).
:class:`BackgroundTraining` runs the same on a copy of the model in a thread, from a snapshot of
the data, for the node.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from gn_model.config import TrainConfig
from gn_model.model import ForwardModel, TransitionBatch

EVAL_BATCH = 4096
"""Rows per forward pass when evaluating (no grad)."""


@dataclass(frozen=True)
class TransitionData:
    """Transitions ``(s, a, s')`` with their episode and step (numpy, SI units)."""

    episodes: np.ndarray
    """[T] int64 episode id (unique over the whole data set, not the simulator's counter)."""
    steps: np.ndarray
    """[T] int64 step of ``s`` within its episode."""
    states: np.ndarray
    """[T, S] float64 s_t"""
    actions: np.ndarray
    """[T, A] float64 a_t"""
    next_states: np.ndarray
    """[T, S] float64 s_{t+1}"""

    def __post_init__(self) -> None:
        count = len(self.episodes)
        if not (len(self.steps) == len(self.states) == len(self.actions) == len(self.next_states) == count):
            raise ValueError("transition arrays differ in length")
        if self.states.shape != self.next_states.shape:
            raise ValueError("states and next_states differ in shape")

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def deltas(self) -> np.ndarray:
        """[T, S] s_{t+1} - s_t (float64)."""
        return self.next_states - self.states

    @classmethod
    def from_arrays(
        cls,
        episodes: np.ndarray | list[int],
        steps: np.ndarray | list[int],
        states: np.ndarray,
        actions: np.ndarray,
        next_states: np.ndarray,
    ) -> TransitionData:
        """Any array-likes, converted to the canonical dtypes."""
        return cls(
            np.asarray(episodes, dtype=np.int64).reshape(-1),
            np.asarray(steps, dtype=np.int64).reshape(-1),
            np.asarray(states, dtype=np.float64),
            np.asarray(actions, dtype=np.float64),
            np.asarray(next_states, dtype=np.float64),
        )

    @classmethod
    def concatenate(cls, parts: list[TransitionData]) -> TransitionData:
        return cls(*(np.concatenate([getattr(p, name) for p in parts]) for name in _FIELDS))

    def subset(self, selection: np.ndarray) -> TransitionData:
        """Rows chosen by a boolean mask or an index array."""
        return TransitionData(*(getattr(self, name)[selection] for name in _FIELDS))

    def windows(self, length: int) -> np.ndarray:
        """``[W, length]`` indices of every run of ``length`` consecutive transitions of one episode.

        Consecutive: same episode, step + 1, and the next transition starts where this one ended.
        """
        order = np.lexsort((self.steps, self.episodes))
        if length == 1:
            return order.reshape(-1, 1)
        if len(order) < length:
            return np.zeros((0, length), dtype=np.int64)
        a, b = order[:-1], order[1:]
        linked = (self.episodes[a] == self.episodes[b]) & (self.steps[b] == self.steps[a] + 1)
        linked &= np.all(self.next_states[a] == self.states[b], axis=1)
        # run[i]: number of links starting at sorted position i (i, i+1, ...) that hold.
        run = np.zeros(len(order), dtype=np.int64)
        for i in range(len(linked) - 1, -1, -1):  # vectorised alternative is not worth it: T ~ 1e5
            run[i] = run[i + 1] + 1 if linked[i] else 0
        starts = np.nonzero(run >= length - 1)[0]
        return order[starts[:, None] + np.arange(length)[None, :]]


_FIELDS = ("episodes", "steps", "states", "actions", "next_states")


def split_by_episode(
    episodes: np.ndarray,
    validation_fraction: float,
    seed: int,
    steps: np.ndarray | None = None,
    block_steps: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks ``(train [T], validation [T])`` holding out whole episodes, or whole blocks.

    Episode e is held out when a seeded hash of (seed, e) falls below the fraction, so an
    episode stays on its side as the data set grows. With a fraction > 0 and no episode drawn
    at least one is held out (the one with the lowest hash); with a single episode its last
    ``validation_fraction`` of transitions (by ``steps``, else by position) is held out instead.

    ``block_steps`` > 0 (needs ``steps``): the unit held out is a block of that many consecutive steps
    of one episode (steps ``[k * block_steps, (k + 1) * block_steps)``), hashed from (seed, e, k), so
    every episode, the newest included, is mostly trained on. Online, whole episodes are a poor unit: with
    a few 1000-step episodes in the buffer, the one held out can be all the data of a changed robot.
    """
    episodes = np.asarray(episodes, dtype=np.int64)
    validation = np.zeros(len(episodes), dtype=bool)
    if validation_fraction <= 0 or len(episodes) == 0:
        return ~validation, validation
    if block_steps < 0:
        raise ValueError(f"block_steps must be >= 0, got {block_steps}")
    if block_steps > 0:
        if steps is None:
            raise ValueError("block_steps needs the transitions' steps")
        blocks = np.asarray(steps, dtype=np.int64) // block_steps
        groups = np.stack([episodes, blocks], axis=1)
    else:
        groups = episodes[:, None]
    unique, group_of = np.unique(groups, axis=0, return_inverse=True)
    group_of = group_of.reshape(-1)
    if len(unique) == 1:
        order = np.argsort(steps, kind="stable") if steps is not None else np.arange(len(episodes))
        held = max(1, int(round(validation_fraction * len(episodes))))
        validation[order[len(episodes) - held :]] = True
        return ~validation, validation
    draws = np.array([np.random.default_rng([seed, *_words(key)]).random() for key in unique])
    held_out = draws < validation_fraction
    if not held_out.any():
        held_out[int(np.argmin(draws))] = True
    if held_out.all():
        held_out[int(np.argmax(draws))] = False
    validation = held_out[group_of]
    return ~validation, validation


def _words(key: np.ndarray) -> list[int]:
    """A group key (episode[, block]) as the non-negative 32-bit words a seed sequence takes; an episode
    alone gives the words it always gave, so splits by whole episodes are those of earlier versions."""
    words = []
    for value in key.tolist():
        words += [int(value) & 0xFFFFFFFF, int(value) >> 32]
    return words


@dataclass(frozen=True)
class TrainProgress:
    """Reported to the progress callback after every epoch."""

    epoch: int
    """Epochs done (1-based); with ``gradient_steps``, tenths of the budget done."""
    epochs: int
    """Epochs planned (with ``gradient_steps``: the number of validation rounds, 10 or fewer)."""
    train_loss: float
    """Mean training objective of this epoch."""
    validation_loss: float
    """Objective on the validation windows (nan without validation data)."""
    seconds: float
    """Wall time since fit() started."""


@dataclass
class TrainResult:
    """Outcome of :meth:`Trainer.fit`."""

    train_loss: float
    """Mean training objective of the last epoch (nan if no epoch ran)."""
    validation_loss: float
    """Training objective on the validation split (of the returned weights)."""
    validation_mse: float
    """One-step MSE on the validation split in units of the delta std (varying dimensions): 1.0
    is the error of always predicting the mean delta; comparable across architectures."""
    epochs: int
    """Epochs (with ``gradient_steps``: validation rounds) completed."""
    train_transitions: int
    """Transitions in the training split."""
    validation_transitions: int
    """Transitions in the validation split."""
    seconds: float
    """Wall time of the whole fit."""
    transitions_per_second: float
    """Training throughput: training windows (of ``rollout_steps`` transitions) processed per second
    of gradient steps (validation excluded)."""
    stopped: bool = False
    """True when the stop event ended the fit early."""
    gradient_steps: int = 0
    """Optimiser steps taken."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Per epoch: epoch, train_loss, validation_loss, seconds."""


class Trainer:
    """Fits a model in place; see the module docstring."""

    def __init__(self, model: ForwardModel, config: TrainConfig, device: torch.device | str | None = None) -> None:
        self.model = model
        self.config = config
        if device is not None:
            model.to(device)
        self.device = model.device

    def fit(
        self,
        data: TransitionData,
        progress: Callable[[TrainProgress], None] | None = None,
        stop: threading.Event | None = None,
        fit_normaliser: bool | None = None,
        recent: int = 0,
    ) -> TrainResult:
        """Train on ``data``; ``fit_normaliser`` None: fit it only if the model has none yet.

        ``recent``: how many of the last rows of ``data`` are new since the previous fit (the share
        ``recent_fraction`` of every batch comes from them; 0: none are).
        """
        started = time.perf_counter()
        config, model = self.config, self.model
        if len(data) < 2:
            raise ValueError(f"need at least 2 transitions to train, got {len(data)}")
        split = split_by_episode(
            data.episodes, config.validation_fraction, config.seed, data.steps, config.validation_block
        )
        train_mask, validation_mask = split
        train, validation = data.subset(train_mask), data.subset(validation_mask)
        if fit_normaliser is None:
            fit_normaliser = not bool(model.normaliser.fitted)
        if fit_normaliser:
            model.fit_normaliser(train.states, train.actions, train.deltas)
        train_tensors, validation_tensors = self._tensors(train), self._tensors(validation)
        train_windows = torch.as_tensor(train.windows(config.rollout_steps), device=self.device)
        validation_windows = torch.as_tensor(validation.windows(config.rollout_steps), device=self.device)
        if len(train_windows) == 0:
            raise ValueError(f"no run of {config.rollout_steps} consecutive transitions in the training split")

        optimizer = self._optimizer()
        rounds = self._rounds(len(train_windows), _recent_windows(train_mask, train_windows, len(data), recent))
        schedule = _schedule(config, sum(len(batches) for batches in rounds))
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
        noise = torch.Generator(device=self.device).manual_seed(config.seed + 1)
        history: list[dict[str, float]] = []
        best_loss, best_state = math.inf, None
        train_loss, validation_loss, step_seconds, stopped, processed = math.nan, math.nan, 0.0, False, 0
        steps_taken = 0
        for epoch, batches in enumerate(rounds):
            model.train()
            epoch_start = time.perf_counter()
            total, count = 0.0, 0
            for rows in batches:
                windows = train_windows[rows.to(self.device)]
                batch = TransitionBatch(*(tensor[windows] for tensor in train_tensors))
                loss = model.loss(batch, config.loss, config.input_noise, noise)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.grad_clip_norm > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
                optimizer.step()
                scheduler.step()
                steps_taken += 1
                total += float(loss.detach()) * len(windows)
                count += len(windows)
                time.sleep(0)  # hand the GIL to other threads (a node's executor) after every step
                if stop is not None and stop.is_set():
                    break
            step_seconds += time.perf_counter() - epoch_start
            processed += count
            train_loss = total / max(count, 1)
            validation_loss = self.objective(validation_tensors, validation_windows)
            history.append(
                {
                    "epoch": epoch + 1,
                    "train_loss": train_loss,
                    "validation_loss": validation_loss,
                    "seconds": time.perf_counter() - started,
                }
            )
            if config.keep_best and math.isfinite(validation_loss) and validation_loss < best_loss:
                best_loss = validation_loss
                best_state = copy.deepcopy(model.state_dict())
            if progress is not None:
                elapsed = time.perf_counter() - started
                progress(TrainProgress(epoch + 1, len(rounds), train_loss, validation_loss, elapsed))
            if not math.isfinite(train_loss):
                break
            if stop is not None and stop.is_set():
                stopped = True
                break
        if best_state is not None:
            model.load_state_dict(best_state)
            validation_loss = best_loss
        if not history:  # 0 epochs (or stopped at once): still report the model's validation loss
            validation_loss = self.objective(validation_tensors, validation_windows)
        model.eval()
        return TrainResult(
            train_loss=train_loss,
            validation_loss=validation_loss,
            validation_mse=self.one_step_mse(validation_tensors),
            epochs=len(history),
            train_transitions=len(train),
            validation_transitions=len(validation),
            seconds=time.perf_counter() - started,
            transitions_per_second=processed / step_seconds if step_seconds > 0 else math.nan,
            stopped=stopped,
            history=history,
            gradient_steps=steps_taken,
        )

    def _rounds(self, count: int, recent: torch.Tensor) -> list[list[torch.Tensor]]:
        """The mini-batches (rows of the training windows), grouped by validation: one group per epoch,
        or with ``gradient_steps`` ten groups of batches drawn with replacement."""
        config = self.config
        shuffle = torch.Generator().manual_seed(config.seed)
        if config.gradient_steps == 0:
            rounds = []
            for _ in range(config.epochs):
                order = torch.randperm(count, generator=shuffle)
                rounds.append(list(torch.split(order, config.batch_size)))
            return rounds
        from_recent = round(config.batch_size * config.recent_fraction) if len(recent) else 0
        batches = []
        for _ in range(config.gradient_steps):
            rows = torch.randint(count, (config.batch_size - from_recent,), generator=shuffle)
            if from_recent:
                rows = torch.cat([rows, recent[torch.randint(len(recent), (from_recent,), generator=shuffle)]])
            batches.append(rows)
        size = math.ceil(len(batches) / 10)
        return [batches[first : first + size] for first in range(0, len(batches), size)]

    def _tensors(self, data: TransitionData) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(states, actions, deltas) float32 on the device; deltas from float64."""
        return tuple(
            torch.as_tensor(np.ascontiguousarray(values), dtype=torch.float32, device=self.device)
            for values in (data.states, data.actions, data.deltas)
        )

    def _optimizer(self) -> torch.optim.Optimizer:
        config = self.config
        if config.optimizer == "sgd":
            parameters = self.model.parameters()
            return torch.optim.SGD(
                parameters, lr=config.learning_rate, momentum=config.momentum, weight_decay=config.weight_decay
            )
        return torch.optim.AdamW(self.model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)

    @torch.no_grad()
    def objective(self, tensors: tuple[torch.Tensor, ...], windows: torch.Tensor) -> float:
        """The training objective (no noise) over ``windows`` of ``tensors``; nan if empty."""
        if len(windows) == 0:
            return math.nan
        self.model.eval()
        total = 0.0
        for first in range(0, len(windows), EVAL_BATCH):
            chunk = windows[first : first + EVAL_BATCH]
            batch = TransitionBatch(*(tensor[chunk] for tensor in tensors))
            total += float(self.model.loss(batch, self.config.loss)) * len(chunk)
        return total / len(windows)

    @torch.no_grad()
    def one_step_mse(self, tensors: tuple[torch.Tensor, ...]) -> float:
        """One-step MSE in delta-std units over all transitions of ``tensors``; nan if empty."""
        states, actions, deltas = tensors
        if len(states) == 0:
            return math.nan
        self.model.eval()
        total = 0.0
        for first in range(0, len(states), EVAL_BATCH):
            rows = slice(first, first + EVAL_BATCH)
            predicted = self.model.predict_delta(states[rows], actions[rows])
            total += float(self.model.normalised_error(predicted, deltas[rows], states[rows]).sum())
        return total / len(states)


def _recent_windows(train_mask: np.ndarray, train_windows: torch.Tensor, total: int, recent: int) -> torch.Tensor:
    """Rows of ``train_windows`` whose first transition is among the last ``recent`` of the data."""
    if recent <= 0:
        return torch.zeros(0, dtype=torch.int64)
    data_rows = torch.as_tensor(np.nonzero(train_mask)[0])  # training-split index -> data row
    first = data_rows[train_windows[:, 0].cpu()]
    return torch.nonzero(first >= total - recent).reshape(-1)


def _schedule(config: TrainConfig, total_steps: int) -> Callable[[int], float]:
    if config.lr_schedule == "constant" or total_steps <= 1:
        return lambda step: 1.0
    floor = 0.05
    return lambda step: floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps))


def _lower_thread_priority(niceness: int) -> bool:
    """Raise the calling thread's nice value by ``niceness`` (Linux: nice is per thread, set through its id);
    False where the platform has no per-thread priority or refuses it (training then runs as before)."""
    if not hasattr(os, "setpriority") or sys.platform != "linux":
        return False
    try:
        thread = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, thread, min(19, os.getpriority(os.PRIO_PROCESS, thread) + niceness))
    except OSError:
        return False
    return True


class BackgroundTraining:
    """Train a deep copy of ``model`` on ``data`` in a daemon thread (the original stays usable).

    ``data`` should be a snapshot (e.g. :meth:`gn_model.buffer.TransitionBuffer.snapshot`): it is
    not copied again. Poll :meth:`done`, then read :attr:`model` (the trained copy),
    :attr:`result` or :attr:`error`. :meth:`cancel` stops after the current mini-batch.
    ``niceness`` > 0: the training thread runs that much nicer (Linux), so that on a machine it shares with a
    controller and a simulator their threads get a contended core first and training keeps the idle time.
    """

    def __init__(
        self,
        model: ForwardModel,
        config: TrainConfig,
        data: TransitionData,
        progress: Callable[[TrainProgress], None] | None = None,
        fit_normaliser: bool | None = None,
        recent: int = 0,
        niceness: int = 0,
    ) -> None:
        if not 0 <= niceness <= 19:
            raise ValueError(f"niceness must be in [0, 19], got {niceness}")
        self.model = copy.deepcopy(model)
        """The copy being trained (read it once :meth:`done`)."""
        self.result: TrainResult | None = None
        """Set when training finished normally."""
        self.error: BaseException | None = None
        """Set when training raised."""
        self._stop = threading.Event()
        self._trainer = Trainer(self.model, config)
        self._args = (data, progress, fit_normaliser, recent)
        self._niceness = niceness
        self.niceness_applied: bool | None = None
        """After the thread started: whether ``niceness`` was set on it (None: not asked, or not yet)."""
        self._thread = threading.Thread(target=self._run, name="gn_model-training", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        data, progress, fit_normaliser, recent = self._args
        if self._niceness:
            self.niceness_applied = _lower_thread_priority(self._niceness)
        try:
            self.result = self._trainer.fit(
                data, progress=progress, stop=self._stop, fit_normaliser=fit_normaliser, recent=recent
            )
        except BaseException as error:  # reported to the owner through .error
            self.error = error

    def done(self) -> bool:
        return not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until done or ``timeout`` seconds; True if done."""
        self._thread.join(timeout)
        return self.done()

    def cancel(self) -> None:
        """Ask the training to stop after the current mini-batch (the result says ``stopped``)."""
        self._stop.set()

"""An executor for a node whose work is one busy subscription (the lockstep simulator, a responder).

rclpy's :class:`~rclpy.executors.SingleThreadedExecutor` rebuilds a wait set of every entity of the
node on every turn (the simulator has 1 subscription, 12 services, 2 timers and 18 event handlers)
and runs each callback through a task: about 0.3-0.5 ms of Python per message on this machine, more
than the physics of a control step. :class:`HotPathExecutor` waits on the one hot subscription alone
and calls its callback directly while messages keep coming, and gives every other entity (timers,
services, parameters) a full turn of the normal executor at least every ``full_turn_period_s``. When
the hot subscription goes quiet, it is a normal executor again (one blocking wait on everything), so
an idle node costs nothing.

Semantics are those of a single-threaded executor: one callback at a time, in this thread; a
service or timer waits at most ``full_turn_period_s`` while the hot subscription is busy.
"""

from __future__ import annotations

import time

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

HOT_IDLE_S = 0.05
"""After this long without a hot message, wait on every entity (a normal executor turn)."""


class HotPathExecutor(SingleThreadedExecutor):
    """Single-threaded executor with a fast path for ``hot`` (see the module docstring)."""

    def __init__(self, hot: Subscription, full_turn_period_s: float = 0.005, context: Context | None = None) -> None:
        super().__init__(context=context)  # first: a half-built executor would fail in its __del__
        if not full_turn_period_s > 0:
            raise ValueError("full_turn_period_s must be > 0")
        self._hot = hot
        self._period = full_turn_period_s
        self._next_full_turn = 0.0
        self._last_hot = -float("inf")
        self._wait_set = None
        callback = hot.callback

        def hot_callback(*args: object) -> None:
            self._last_hot = time.monotonic()
            callback(*args)

        hot.callback = hot_callback  # also when a normal turn serves it: it marks the subscription busy

    def spin_once(self, timeout_sec: float | None = None) -> None:
        now = time.monotonic()
        if now - self._last_hot > HOT_IDLE_S:
            super().spin_once(timeout_sec=HOT_IDLE_S if timeout_sec is None else min(timeout_sec, HOT_IDLE_S))
            return
        if now >= self._next_full_turn:
            self._next_full_turn = now + self._period
            super().spin_once(timeout_sec=0)  # timers, services, parameters: everything that is ready
            return
        self._serve_hot(self._next_full_turn - now)

    def _serve_hot(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for a message on the hot subscription alone; take it and call back."""
        if not self._context.ok():
            return
        if self._wait_set is None:
            # one subscription, no guard conditions, timers, clients, services or events
            self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, self._context.handle)
        wait_set, hot = self._wait_set, self._hot
        with hot.handle:
            wait_set.clear_entities()
            wait_set.add_subscription(hot.handle)
            wait_set.wait(max(0, int(timeout_s * 1e9)))
            if not wait_set.is_ready("subscription", 0):
                return
            taken = hot.handle.take_message(hot.msg_type, hot.raw)
        if taken is not None:
            if hot._callback_type is Subscription.CallbackType.MessageOnly:
                hot.callback(taken[0])
            else:
                hot.callback(*taken)

"""The global step: how the tools count the simulator's progress from ``gn_sim/state``. ROS-free.

**Global step** = the number of *distinct control-step states* seen since counting started:
states with ``step >= 1`` (a state reached by a control step), each ``(episode, step)`` pair
counted once. Reset states (``step == 0``) are not control steps and do not count; repeats (in
lockstep mode the simulator re-publishes a waiting state every ``action_timeout``) do not count
either. States the subscriber lost (it fell behind a fast lockstep run) are counted from the gap
in ``step`` within an episode. So after the simulator has taken N control steps (over any number of episodes, resets and
terrain changes), the global step is N. The fault runner fires ``at_step: N`` injections when it
reaches N, and the analysis uses the same count as its x axis.
"""

from __future__ import annotations

from collections import deque


class StepCounter:
    """Counts distinct control-step states (see the module docstring)."""

    def __init__(self, memory: int = 4096) -> None:
        """``memory``: how many recent ``(episode, step)`` keys are remembered to drop repeats."""
        self.global_step = 0
        """Control steps counted so far."""
        self.states_seen = 0
        """Distinct states seen, reset states included."""
        self.episode: int | None = None
        """Episode of the latest new state."""
        self.step: int | None = None
        """Step (within its episode) of the latest new state."""
        self._recent: deque[tuple[int, int]] = deque()
        self._recent_set: set[tuple[int, int]] = set()
        self._memory = memory

    def update(self, episode: int, step: int) -> bool:
        """Feed one received state; True if it is new (a repeat returns False and changes nothing)."""
        key = (int(episode), int(step))
        if key in self._recent_set:
            return False
        self._recent.append(key)
        self._recent_set.add(key)
        if len(self._recent) > self._memory:
            self._recent_set.discard(self._recent.popleft())
        self.states_seen += 1
        if key[1] >= 1:
            # A subscriber that falls behind a fast lockstep run loses states: count the steps the
            # simulator took in between, as far as (episode, step) tells them (the end of an
            # episode whose last states were lost cannot be told and is not counted).
            if key[0] == self.episode and self.step is not None and key[1] > self.step:
                self.global_step += key[1] - self.step
            elif key[0] != self.episode:
                self.global_step += key[1]  # steps 1..step of a new episode
            else:
                self.global_step += 1
        self.episode, self.step = key
        return True

"""The episode rule of SPEC.md 6 ("Episodes under reset and trace"), shared by the server and
by clients that run episodes themselves from `start` and `sample` (the Gymnasium adapter).

Each instance counts the steps of its current episode. A step is *terminated* when it enters a
terminal state, and *truncated* when it is not terminated and it is the H-th step of the episode.
"""

from __future__ import annotations

import numpy as np


class EpisodeClock:
    """The steps taken in each instance's current episode, against the horizon H."""

    def __init__(self, instances: int, horizon: int):
        self.steps = np.zeros(instances, dtype=np.int64)
        self.horizon = horizon

    def truncated(self, terminated: np.ndarray, rows=None) -> np.ndarray:
        """Which of the steps about to be taken by `rows` (all by default) are truncated, given which are terminated."""
        steps = self.steps if rows is None else self.steps[rows]
        return ~terminated & (steps >= self.horizon - 1)

    def advance(self, rows=None) -> None:
        """Count one step of `rows` (every instance by default)."""
        if rows is None:
            self.steps += 1
        else:
            self.steps[rows] += 1

    def restart(self, rows) -> None:
        """New episodes begin on `rows`."""
        self.steps[rows] = 0

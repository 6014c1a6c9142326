"""What `sample` draws (SPEC.md 7.3, 7.4): one transition, or a batch of them."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class Transition(NamedTuple):
    """One draw from P(s'|s,a) and p(o|s'), with the reward and whether s' ends the episode."""

    state: Any
    observation: Any
    reward: float
    terminal: bool


class TransitionBatch(NamedTuple):
    """N transitions: each field a batch, stacked by its space (rewards float64, terminal bool)."""

    states: Any
    observations: Any
    rewards: np.ndarray
    terminal: np.ndarray

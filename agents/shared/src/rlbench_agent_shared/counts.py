"""Sample counts of a tabular, fully observed problem and their collection through the generative
model: n start draws and n samples of every (s, a). guaranteed-performance builds its confidence
sets on them (and its MBIE counts while acting), robust-psdp its Dirichlet posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench.protocol.spaces import Discrete


@dataclass
class Counts:
    """What the samples say about a fully observed tabular problem."""

    transitions: np.ndarray  # N[s, a, s']
    reward_sums: np.ndarray  # sum of the rewards seen at (s, a)
    starts: np.ndarray  # start draws per state
    seen: np.ndarray  # states entered at least once: their terminal flag is known
    terminal: np.ndarray  # states seen to end an episode

    @classmethod
    def empty(cls, num_states: int, num_actions: int) -> Counts:
        return cls(
            np.zeros((num_states, num_actions, num_states)),
            np.zeros((num_states, num_actions)),
            np.zeros(num_states),
            np.zeros(num_states, bool),
            np.zeros(num_states, bool),
        )

    def add(self, states, actions, next_states, rewards, terminal) -> None:
        np.add.at(self.transitions, (states, actions, next_states), 1)
        np.add.at(self.reward_sums, (states, actions), rewards)
        self.seen[next_states] = True
        self.terminal[next_states[np.asarray(terminal, bool)]] = True


def fully_observed_discrete(session: rlbench.Session, who: str) -> tuple[int, int]:
    """|S| and |A|, refusing problems whose states and actions are not Discrete or not the observations."""
    states, observations, actions = (
        session.state_space or session.observation_space,
        session.observation_space,
        session.action_space,
    )
    if not (
        isinstance(states, Discrete)
        and isinstance(observations, Discrete)
        and isinstance(actions, Discrete)
        and states.start == observations.start == actions.start == 0
        and states.n == observations.n
    ):
        raise SystemExit(
            f"{who}: needs a tabular, fully observed problem (Discrete states from 0 equal to the "
            f"Discrete observations, Discrete actions); {session.problem} has states {states}, "
            f"observations {observations}, actions {actions}"
        )
    return states.n, actions.n


def draw(session: rlbench.Session, states: np.ndarray, actions: np.ndarray, counts: Counts) -> None:
    """Sample each (states[i], actions[i]) once, in batches the server accepts, into `counts`."""
    step = session.welcome["limits"]["max_batch"]
    for first in range(0, len(states), step):
        s, a = states[first : first + step], actions[first : first + step]
        batch = session.sample_batch(s, a)
        if not np.array_equal(batch.states, batch.observations):
            raise SystemExit(
                "guaranteed performance: an observation differs from its state; the problem is not "
                "fully observed and a policy on states cannot be evaluated"
            )
        counts.add(s, a, batch.states, batch.rewards, batch.terminal)


def sample_every_pair(session: rlbench.Session, samples_per_pair: int, who: str) -> tuple[Counts, int]:
    """n start draws and n samples of every (s, a) (n = samples_per_pair, or 0 to spread the budget:
    budget // (|S| |A| + 1)): their counts, and n."""
    S, A = fully_observed_discrete(session, who)
    n = samples_per_pair or session.budget // (S * A + 1)
    if n < 1 or n * (S * A + 1) > session.budget:
        raise SystemExit(
            f"{who}: {n} samples of each of the {S * A} pairs and of the start "
            f"do not fit in the budget of {session.budget}; it needs at least {S * A + 1}"
        )
    counts = Counts.empty(S, A)
    step = session.welcome["limits"]["max_batch"]
    for first in range(0, n, step):
        starts, _ = session.start_batch(count=min(step, n - first))
        np.add.at(counts.starts, starts, 1)
    pairs = np.arange(S * A)
    draw(session, np.repeat(pairs // A, n), np.repeat(pairs % A, n), counts)
    return counts, n

"""Problems written at the reset model (SPEC.md 6): live environments as the hidden states.

`EnvironmentDynamics` serves an `EnvironmentProblem` through the seeded generative interface
the rest of the ladder expects, for sessions at reset and trace only: the "state" handed back
and forth is the `Environment` object itself, so it never travels. Each episode runs in a fresh
environment reset with a 63-bit seed drawn from the generator it is handed.

Stepping mutates an environment, so a failed step cannot be undone: `sample_batch` then raises
`EnvironmentsMoved`, and the episodes of that batch are over (`ladder.episodes`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rlbench_server.ladder.simulator import DerivedSimulator
from rlbench_server.problem import EnvironmentProblem, Transition, TransitionBatch


class EnvironmentsMoved(Exception):
    """An environment of the batch failed while stepping; `__cause__` is what it raised.

    The batch's environments may have moved, so what the session held can no longer be trusted.
    """


class EnvironmentBatches:
    """`take` and `put` on a batch of live environments (an object ndarray), as a space's batch does."""

    @staticmethod
    def take(batch: np.ndarray, index) -> np.ndarray:
        return batch[index]

    @staticmethod
    def put(batch: np.ndarray, index, values: np.ndarray) -> None:
        batch[index] = values


class EnvironmentDynamics(DerivedSimulator):
    """start/sample over live environments."""

    state_batches = EnvironmentBatches()

    def __init__(self, problem: EnvironmentProblem):
        super().__init__(problem)
        self._make_environment = problem.make_environment

    def start(self, rng):
        environment = self._make_environment()
        return environment, environment.reset(int(rng.integers(2**63)))

    def sample(self, environment, action, rng):
        observation, reward, terminal = environment.step(action)
        return Transition(environment, observation, float(reward), bool(terminal))

    def start_batch(self, generators: Sequence[np.random.Generator]):
        starts = [self.start(generator) for generator in generators]
        environments = np.empty(len(starts), dtype=object)  # a batch of live objects, indexable like any
        environments[:] = [environment for environment, _ in starts]
        return environments, self.observation_space.stack([observation for _, observation in starts])

    def sample_batch(self, environments, actions, generators: Sequence[np.random.Generator]):
        try:
            transitions = [
                self.sample(environment, action, None)
                for environment, action in zip(environments, self.action_space.items(actions))
            ]
        except Exception as error:
            raise EnvironmentsMoved from error
        return TransitionBatch(
            environments,
            self.observation_space.stack([t.observation for t in transitions]),
            np.array([t.reward for t in transitions], dtype=np.float64),
            np.array([t.terminal for t in transitions], dtype=bool),
        )

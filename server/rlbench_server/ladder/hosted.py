"""A problem prepared once per server: the rung it is written at, and the simulator below it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rlbench.protocol.access import derivable_from
from rlbench.protocol.spaces import Space
from rlbench_server.ladder.environment import EnvironmentBatches, EnvironmentDynamics
from rlbench_server.ladder.explicit import FactoredSimulator, TabularSimulator
from rlbench_server.problem import (
    EnvironmentProblem,
    ExplicitProblem,
    FactoredProblem,
    FactoredTables,
    GenerativeProblem,
    Problem,
    Tables,
    TransitionBatch,
)


class Hosted:
    """What every session of a server shares about its problem.

    `problem` answers for identity and metadata (spaces, discount, horizon, rewards); `simulator`
    is the seeded generative model all dynamics come from, the problem itself or one derived from
    its richer description; `state_batches` takes and puts hidden states in a batch (the state
    space's, or live environments'); `models` is every access model the server can offer;
    `declares_failures` whether the problem says which terminal states are failures (`failed`).

    Sessions draw through `start_batch` and `sample_batch` here. A batch of one item (one
    instance: most agents) takes the scalar path, the simulator's own `start` and `sample`,
    which a vectorised batch method must match bit for bit anyway (`GenerativeProblem`) and which
    costs a fraction of it; `scalar_path=False` sends every batch to the batch methods (the
    tests compare the two paths' replies byte for byte).
    """

    simulator: GenerativeProblem
    state_batches: Space | EnvironmentBatches
    tables: Tables | None = None
    factored: FactoredTables | None = None

    def __init__(self, problem: Problem, scalar_path: bool = True):
        self.problem = problem
        self.models = derivable_from(problem.richest_access)
        if isinstance(problem, ExplicitProblem):
            self.tables = problem.tables()
            self.tables.validate()
            self.simulator = TabularSimulator(problem, self.tables)
        elif isinstance(problem, FactoredProblem):
            self.factored = problem.factored()
            self.factored.validate()
            self.simulator = FactoredSimulator(problem, self.factored)
        elif isinstance(problem, GenerativeProblem):
            self.simulator = problem
        elif isinstance(problem, EnvironmentProblem):
            self.simulator = EnvironmentDynamics(problem)
        else:
            raise TypeError(
                f"{type(problem).__name__} implements none of ExplicitProblem, FactoredProblem, "
                "GenerativeProblem, EnvironmentProblem"
            )
        self.state_batches = (
            EnvironmentDynamics.state_batches
            if isinstance(self.simulator, EnvironmentDynamics)
            else self.simulator.state_space
        )
        self.declares_failures = problem.terminal_is_failure or problem.failed is not None
        # Live environments have their own one-by-one loop, which also marks a failure as unrewindable.
        self.scalar_path = scalar_path and not isinstance(self.simulator, EnvironmentDynamics)

    def start_batch(self, generators: Sequence[np.random.Generator]) -> tuple[Any, Any]:
        """The simulator's `start_batch` (GenerativeProblem); one item through `start`."""
        if self.scalar_path and len(generators) == 1:
            return GenerativeProblem.start_batch(self.simulator, generators)
        return self.simulator.start_batch(generators)

    def sample_batch(self, states, actions, generators: Sequence[np.random.Generator]) -> TransitionBatch:
        """The simulator's `sample_batch` (GenerativeProblem); one item through `sample`."""
        if self.scalar_path and len(generators) == 1:
            return GenerativeProblem.sample_batch(self.simulator, states, actions, generators)
        return self.simulator.sample_batch(states, actions, generators)

    def failed(self, states, terminated: np.ndarray) -> np.ndarray:
        """Which of the `terminated` rows (indices) of a batch of next states are failures, one bool each.

        Asked of the problem itself: a derived simulator carries its metadata, not its hooks.
        """
        if self.problem.failed is None:
            return np.full(len(terminated), self.problem.terminal_is_failure)
        return np.asarray(self.problem.failed(self.state_batches.take(states, terminated)), dtype=bool)

"""A problem prepared once per server: the rung it is written at, and the simulator below it."""

from __future__ import annotations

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
)


class Hosted:
    """What every session of a server shares about its problem.

    `problem` answers for identity and metadata (spaces, discount, horizon, rewards); `simulator`
    is the seeded generative model all dynamics come from, the problem itself or one derived from
    its richer description; `state_batches` takes and puts hidden states in a batch (the state
    space's, or live environments'); `models` is every access model the server can offer;
    `declares_failures` whether the problem says which terminal states are failures (`failed`).
    """

    simulator: GenerativeProblem
    state_batches: Space | EnvironmentBatches
    tables: Tables | None = None
    factored: FactoredTables | None = None

    def __init__(self, problem: Problem):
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

    def failed(self, states, terminated: np.ndarray) -> np.ndarray:
        """Which of the `terminated` rows (indices) of a batch of next states are failures, one bool each.

        Asked of the problem itself: a derived simulator carries its metadata, not its hooks.
        """
        if self.problem.failed is None:
            return np.full(len(terminated), self.problem.terminal_is_failure)
        return np.asarray(self.problem.failed(self.state_batches.take(states, terminated)), dtype=bool)

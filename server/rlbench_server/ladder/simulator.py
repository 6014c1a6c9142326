"""The seeded generative model every session is served from (SPEC.md 6).

A `GenerativeProblem` is one already. A problem written at another rung is wrapped in a
`DerivedSimulator`, which answers for it: the same spaces, discount, horizon and rewards.
"""

from __future__ import annotations

from rlbench_server.problem import GenerativeProblem, Problem


class DerivedSimulator(GenerativeProblem):
    """A simulator derived from `problem`, carrying the problem's own metadata."""

    def __init__(self, problem: Problem):
        self.observation_space = problem.observation_space
        self.action_space = problem.action_space
        self.state_space = problem.state_space
        self.discount = problem.discount
        self.horizon = problem.horizon
        self.reward_range = problem.reward_range

"""explicit -> seeded generative (SPEC.md 6, "Derivation"): sampling a problem's tables.

`TabularSimulator` samples flat tables by inverse CDF, two uniforms per draw; `FactoredSimulator`
samples a dynamic Bayesian network one state variable at a time. Both are seeded generative
models in their own right: every random bit comes from the generator they are handed.
"""

from __future__ import annotations

import numpy as np

from rlbench_server.ladder.simulator import DerivedSimulator
from rlbench_server.problem import (
    ExplicitProblem,
    Factor,
    FactoredProblem,
    FactoredTables,
    Tables,
    Transition,
    TransitionBatch,
    uniforms,
)


class _CategoricalRows:
    """Rows of a sparse distribution, sampled with one uniform draw each."""

    def __init__(self, keys: np.ndarray, values: np.ndarray, probability: np.ndarray, rows: int):
        order = np.argsort(keys, kind="stable")
        self._values = values[order]
        self._cumulative = np.cumsum(probability[order])
        self._offsets = np.searchsorted(keys[order], np.arange(rows + 1))

    def draw(self, row: int, uniform: float) -> int:
        lo, hi = self._offsets[row], self._offsets[row + 1]
        base = self._cumulative[lo - 1] if lo else 0.0
        target = base + uniform * (self._cumulative[hi - 1] - base)
        index = lo + int(np.searchsorted(self._cumulative[lo:hi], target, side="right"))
        return int(self._values[min(index, hi - 1)])

    def draw_batch(self, rows: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """`draw` for many rows at once. The cumulative sums increase across rows, so one
        search over all of them lands where the per-row search does, offset by the row's start."""
        lo, hi = self._offsets[rows], self._offsets[rows + 1]
        base = np.where(lo > 0, self._cumulative[np.maximum(lo - 1, 0)], 0.0)
        target = base + uniforms * (self._cumulative[hi - 1] - base)
        index = np.searchsorted(self._cumulative, target, side="right")
        return self._values[np.minimum(index, hi - 1)].astype(np.int64)


class TabularSimulator(DerivedSimulator):
    """The seeded generative model of an explicit problem.

    Each call draws exactly two uniforms from `rng`, one for the next (or start) state and
    one for its observation, so a seed fixes the whole transition.
    """

    def __init__(self, problem: ExplicitProblem, tables: Tables):
        super().__init__(problem)
        self.tables = tables
        S, A = tables.num_states, tables.num_actions
        t, o, s0 = tables.transition, tables.observation, tables.start
        self._next_state = _CategoricalRows(t["state"] * A + t["action"], t["next_state"], t["probability"], S * A)
        self._observation = _CategoricalRows(o["state"], o["observation"], o["probability"], S)
        self._start = _CategoricalRows(np.zeros_like(s0["state"]), s0["state"], s0["probability"], 1)
        self._num_actions = A

    def start(self, rng):
        state_uniform, observation_uniform = rng.random(2)
        state = self._start.draw(0, state_uniform)
        return state, self._observation.draw(state, observation_uniform)

    def sample(self, state, action, rng):
        state_uniform, observation_uniform = rng.random(2)
        next_state = self._next_state.draw(state * self._num_actions + action, state_uniform)
        return Transition(
            state=next_state,
            observation=self._observation.draw(next_state, observation_uniform),
            reward=float(self.tables.reward[state, action]),
            terminal=bool(self.tables.terminal[next_state]),
        )

    def start_batch(self, generators):
        draws = uniforms(generators, 2)
        states = self._start.draw_batch(np.zeros(len(draws), dtype=np.int64), draws[:, 0])
        return states, self._observation.draw_batch(states, draws[:, 1])

    def sample_batch(self, states, actions, generators):
        draws = uniforms(generators, 2)
        next_states = self._next_state.draw_batch(states * self._num_actions + actions, draws[:, 0])
        return TransitionBatch(
            next_states,
            self._observation.draw_batch(next_states, draws[:, 1]),
            self.tables.reward[states, actions].astype(np.float64),
            self.tables.terminal[next_states].astype(bool),
        )


class FactoredSimulator(DerivedSimulator):
    """The seeded generative model of a factored problem.

    A transition draws one uniform per state variable, in variable order, and takes that
    variable's next value by inverse CDF from its factor's row; a start draws one uniform per
    variable from its marginal. The reward is the sum of the reward factors at (s, a).
    """

    def __init__(self, problem: FactoredProblem, factored: FactoredTables):
        super().__init__(problem)
        self.factored = factored
        self._start_cdfs = [np.cumsum(marginal) for marginal in factored.start]

    def start(self, rng):
        uniforms = rng.random(len(self._start_cdfs))
        state = np.array([_inverse_cdf(cdf, u) for cdf, u in zip(self._start_cdfs, uniforms)], dtype=np.int64)
        return state, state.copy()

    def sample(self, state, action, rng):
        uniforms = rng.random(len(self.factored.transition))
        next_state = np.array(
            [
                _inverse_cdf(np.cumsum(factor.table[factor.index(state, action)]), u)
                for factor, u in zip(self.factored.transition, uniforms)
            ],
            dtype=np.int64,
        )
        reward = float(sum(factor.table[factor.index(state, action)] for factor in self.factored.reward))
        return Transition(next_state, next_state.copy(), reward, False)

    def start_batch(self, generators):
        draws = uniforms(generators, len(self._start_cdfs))
        states = np.stack(
            [
                _inverse_cdf_batch(np.broadcast_to(cdf, (len(draws), len(cdf))), draws[:, k])
                for k, cdf in enumerate(self._start_cdfs)
            ],
            axis=1,
        )
        return states, states.copy()

    def sample_batch(self, states, actions, generators):
        draws = uniforms(generators, len(self.factored.transition))
        rows = [
            np.broadcast_to(factor.table[_parent_values(factor, states, actions)], (len(draws), factor.table.shape[-1]))
            for factor in self.factored.transition
        ]
        next_states = np.stack(
            [_inverse_cdf_batch(np.cumsum(row, axis=1), draws[:, k]) for k, row in enumerate(rows)], axis=1
        )
        rewards = np.zeros(len(draws))
        for factor in self.factored.reward:  # summed in factor order, as `sample` does
            rewards = rewards + factor.table[_parent_values(factor, states, actions)]
        return TransitionBatch(next_states, next_states.copy(), rewards, np.zeros(len(draws), dtype=bool))


def _parent_values(factor: Factor, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, ...]:
    """`Factor.index` for a batch: one index array per parent."""
    return tuple(states[:, i] for i in factor.state_parents) + tuple(actions[:, j] for j in factor.action_parents)


def _inverse_cdf_batch(cumulative: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """`_inverse_cdf` row by row: the count of entries at or below u * total, capped at the last."""
    counts = (cumulative <= (uniforms * cumulative[:, -1])[:, None]).sum(axis=1)
    return np.minimum(counts, cumulative.shape[1] - 1).astype(np.int64)


def _inverse_cdf(cumulative: np.ndarray, uniform: float) -> int:
    return min(int(np.searchsorted(cumulative, uniform * cumulative[-1], side="right")), len(cumulative) - 1)

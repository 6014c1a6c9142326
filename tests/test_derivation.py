"""Derived access models agree with the model they come from.

The explicit -> sampled derivation is checked statistically on a random POMDP: chi-square
tests with fixed seeds of next-state, observation and start frequencies against the tables,
through the seeded, generative and reset models alike. Seeded trajectories are checked
exactly against direct calls into the problem.
"""

import numpy as np
import pytest
from scipy import stats

from rlbench.protocol.spaces import Discrete
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import ExplicitProblem, Tables
from rlbench_server.session import Session
from rlbench_server.testing import in_process

SIGNIFICANCE = 1e-3


class RandomPomdp(ExplicitProblem):
    """A dense random POMDP with 4 states, 2 actions and 3 observations (test only)."""

    id, version = "random-pomdp", 1
    state_space, action_space, observation_space = Discrete(4), Discrete(2), Discrete(3)
    discount, horizon, reward_range = 0.9, 10, (0.0, 1.0)

    def __init__(self):
        rng = np.random.default_rng(2024)
        S, A, O = 4, 2, 3
        self.P = rng.dirichlet(np.ones(S), size=(S, A))  # P[s, a, s']
        self.O = rng.dirichlet(np.ones(O), size=S)  # O[s, o]
        self.start_distribution = rng.dirichlet(np.ones(S))
        self.R = rng.random((S, A))

    def tables(self):
        S, A, O = 4, 2, 3
        s, a, s_next = np.meshgrid(np.arange(S), np.arange(A), np.arange(S), indexing="ij")
        s_obs, o = np.meshgrid(np.arange(S), np.arange(O), indexing="ij")
        return Tables(
            num_states=S,
            num_actions=A,
            num_observations=O,
            transition={
                "state": s.ravel(),
                "action": a.ravel(),
                "next_state": s_next.ravel(),
                "probability": self.P.ravel(),
            },
            observation={"state": s_obs.ravel(), "observation": o.ravel(), "probability": self.O.ravel()},
            reward=self.R,
            start={"state": np.arange(S), "probability": self.start_distribution},
            terminal=np.zeros(S, dtype=bool),
        )


def open_session(access: str, **config) -> Session:
    session = Session(Hosted(RandomPomdp()), SessionConfig(eval_secret=bytes(32), seed=1, **config))
    assert session.handle({"type": "hello", "protocol": [1], "access": access})["type"] == "welcome"
    return session


def assert_frequencies_match(observed_values, probabilities):
    counts = np.bincount(observed_values, minlength=len(probabilities))
    expected = probabilities * counts.sum()
    assert stats.chisquare(counts, expected).pvalue > SIGNIFICANCE, (counts, expected)


@pytest.mark.parametrize("seeded", [True, False])
def test_sampled_transitions_and_observations_match_the_tables(seeded):
    problem = RandomPomdp()
    session = open_session("seeded-generative" if seeded else "generative")
    n = 4000
    for state in range(4):
        for action in range(2):
            request = {"type": "sample", "states": np.full(n, state), "actions": np.full(n, action)}
            if seeded:
                request["seeds"] = np.arange(n, dtype=np.uint64) + 10_000 * (2 * state + action)
            reply = session.handle(request)
            assert_frequencies_match(reply["states"], problem.P[state, action])
            assert np.all(reply["rewards"] == problem.R[state, action])
            for next_state in range(4):
                seen = reply["observations"][reply["states"] == next_state]
                assert_frequencies_match(seen, problem.O[next_state])


def test_start_states_match_the_start_distribution():
    problem = RandomPomdp()
    reply = open_session("seeded-generative").handle({"type": "start", "seeds": np.arange(5000, dtype=np.uint64)})
    assert_frequencies_match(reply["states"], problem.start_distribution)


def test_reset_model_transitions_match_the_tables():
    """Run the hidden-state model with a fixed action and count the observations it reveals."""
    problem = RandomPomdp()
    session = open_session("reset", budget=10**6)
    observations = []
    for _ in range(200):
        assert session.handle({"type": "reset"})["type"] == "reset_reply"
        for _ in range(9):
            observations.append(session.handle({"type": "step", "actions": np.array([0])})["observations"][0])
    # The observation marginal under the fixed action at each step, averaged over steps 1..9.
    distribution, expected = problem.start_distribution, np.zeros(3)
    for _ in range(9):
        distribution = distribution @ problem.P[:, 0, :]
        expected += distribution @ problem.O
    counts = np.bincount(observations, minlength=3)
    assert counts.sum() == 1800
    assert stats.chisquare(counts, expected / 9 * 1800).pvalue > SIGNIFICANCE


def test_explicit_derived_sampling_is_exact_on_deterministic_rows():
    session = in_process("kakade-two-state-v1")
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    reply = session.handle(
        {
            "type": "sample",
            "states": np.array([0, 0, 1, 1]),
            "actions": np.array([0, 1, 0, 1]),
            "seeds": np.arange(4, dtype=np.uint64),
        }
    )
    assert reply["states"].tolist() == [0, 1, 1, 0]
    assert reply["rewards"].tolist() == [1.0, 0.0, 2.0, 0.0]


def test_a_seeded_trajectory_is_the_problem_called_with_that_seed():
    session = in_process("mountain-car-v1")
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    problem = session.problem
    start = session.handle({"type": "start", "seeds": np.array([99], dtype=np.uint64)})
    expected_state, _ = problem.start(np.random.default_rng(99))
    np.testing.assert_array_equal(start["states"][0], expected_state)
    state = start["states"][0]
    for t, action in enumerate([2, 2, 0, 1, 0, 2]):
        reply = session.handle(
            {
                "type": "sample",
                "states": state[None],
                "actions": np.array([action]),
                "seeds": np.array([t], dtype=np.uint64),
            }
        )
        expected_state = problem.sample(expected_state, action, np.random.default_rng(t)).state
        np.testing.assert_array_equal(reply["states"][0], expected_state)
        state = reply["states"][0]


def test_a_batch_equals_its_single_calls():
    session = in_process("kakade-two-state-v1")
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    states, actions, seeds = np.array([0, 1, 1, 0]), np.array([1, 1, 0, 0]), np.array([5, 6, 7, 8], dtype=np.uint64)
    batch = session.handle({"type": "sample", "states": states, "actions": actions, "seeds": seeds})
    for i in range(4):
        single = session.handle(
            {"type": "sample", "states": states[i : i + 1], "actions": actions[i : i + 1], "seeds": seeds[i : i + 1]}
        )
        for field in ("states", "observations", "rewards", "terminal"):
            assert single[field][0] == batch[field][i]


def test_the_same_server_seed_repeats_a_reset_trajectory():
    def trajectory():
        session = open_session("reset")
        session.handle({"type": "reset"})
        return [session.handle({"type": "step", "actions": np.array([t % 2])})["observations"][0] for t in range(9)]

    assert trajectory() == trajectory()

"""agents/monte-carlo-search: crude Monte-Carlo policy search with a Hoeffding race (thesis 11.1.1)."""

import itertools
import json
import sys
from dataclasses import replace

import numpy as np
import pytest

import rlbench
from rlbench_agent_monte_carlo_search.monte_carlo_search import Settings, candidate_policies, race, rollouts, search
from rlbench_agent_monte_carlo_search.search_table import exact_values
from rlbench_server.testing import run_process, serve_command

SETTINGS = Settings(seed=3)


def session(problem: str, access: str, budget: int = 1_000_000):
    return rlbench.spawn(
        serve_command(problem, "--budget", str(budget), "--seed", "5"),
        access=access,
        instances=SETTINGS.instances if access == "reset" else 1,
    )


@pytest.mark.parametrize("access", ["seeded-generative", "generative", "reset"])
def test_a_tiny_budget_run_returns_a_record(access):
    agent = [sys.executable, "-m", "rlbench_agent_monte_carlo_search"]
    result = run_process("kakade-two-state-v1", access, agent, 60, budget=3000, episodes=5, seed=1, json=True)
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert record["status"] == "complete" and record["access"] == access and record["episodes"] == 5
    assert 0 < record["samples_used"] <= 3000 and record["budget_refusals"] == 0
    assert "candidates" in result.stderr and "survivors" in result.stderr


@pytest.mark.parametrize("access", ["seeded-generative", "generative", "reset"])
def test_it_finds_the_optimal_stationary_policy_of_the_two_state_mdp(access):
    policies = np.array(list(itertools.product(range(2), repeat=2)))
    best = policies[exact_values("kakade-two-state-v1", policies).argmax()]
    assert best.tolist() == [1, 0]  # switch in state 0, stay in state 1
    with session("kakade-two-state-v1", access, 100_000) as s:
        outcome = search(s, SETTINGS)
    assert outcome.candidates == 4 and outcome.survivors == 1 and outcome.policy.tolist() == best.tolist()


def test_the_race_saves_samples_for_the_same_choice():
    """Two-state MDP, 4 candidates with returns 18, 10, 10 and 0: the race drops the 0 within
    30 episodes and the 10s at 110, where playing all 14 rounds costs 140 episodes each."""
    policies = np.array(list(itertools.product(range(2), repeat=2)))
    outcomes = {}
    for rule in ("hoeffding", "none"):
        with session("kakade-two-state-v1", "seeded-generative") as s:
            outcomes[rule] = race(s, policies, replace(SETTINGS, race=rule, max_rounds=14))
    raced, full = outcomes["hoeffding"], outcomes["none"]
    assert raced.policy.tolist() == full.policy.tolist() == [1, 0]
    assert full.spent == 4 * 140 * 101 and raced.spent < 0.7 * full.spent
    assert raced.survivors == 1 and full.survivors == 4
    assert raced.played.tolist() == [110, 110, 110, 30]  # always switching, worth 0, drops first


def test_common_random_numbers_make_the_search_repeatable():
    runs = []
    for _ in range(2):
        with session("hallway-maze-v1", "seeded-generative") as s:
            runs.append(search(s, replace(SETTINGS, episodes_per_round=3, max_rounds=2)))
    first, second = runs
    assert first.candidates == 64  # 4 actions on the 3 observations acted on; the goal's is never used
    assert first.policy.tolist() == second.policy.tolist() and first.spent == second.spent
    assert np.array_equal(first.means, second.means) and np.array_equal(first.played, second.played)


def test_common_random_numbers_shrink_the_variance_of_paired_differences():
    """Hallway, east at the west end and in the middle, vs the same but west at the west end
    (trapped there): under CRN both start in the same cell, and they differ only from cell 0."""
    policies = np.array([[2, 2, 3, 0], [3, 2, 3, 0]])
    episodes = np.tile(np.arange(200), 2)
    who = np.repeat([0, 1], 200)
    variances, values = {}, exact_values("hallway-maze-v1", policies)
    assert values.tolist() == pytest.approx([-101, -133.83], abs=0.01)
    for access in ("seeded-generative", "generative"):
        with session("hallway-maze-v1", access) as s:
            returns = rollouts(s, policies, who, episodes, seed=11)[0].reshape(2, 200)
        variances[access] = np.var(returns[0] - returns[1], ddof=1)
        assert returns.mean(axis=1) == pytest.approx(values, abs=25)
    # Exactly: 197^2 (1/6)(5/6) = 5390 under CRN, var(G_0) + var(G_1) = 9801 + 8756 independently.
    assert variances["seeded-generative"] < 0.7 * variances["generative"]


def test_candidates_enumerate_or_sample_distinct_maps():
    rng = np.random.default_rng(0)
    acted = np.array([True, True, False, True])
    every = candidate_policies(acted, 4, 64, rng)
    assert len(every) == 64 and len(np.unique(every, axis=0)) == 64 and not every[:, 2].any()
    few = candidate_policies(acted, 4, 20, rng)
    assert len(few) == 20 and len(np.unique(few, axis=0)) == 20 and not few[:, 2].any()

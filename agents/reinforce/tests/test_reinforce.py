"""agents/reinforce: REINFORCE (thesis Algorithm 1) under reset and GPOMDP under trace.

The check of Algorithm 1's estimate against the exact gradient from the tables needs
agents/natural-policy-gradient's `finite_horizon`, so it lives there (test_reinforce_gradient.py)."""

import sys

import numpy as np
import pytest

from rlbench_agent_shared.policy_gradient import Episode, EpisodeSampler, Features, Policy, reinforce_delta
from rlbench_server.testing import run_process, run_record

AGENT = [sys.executable, "-m", "rlbench_agent_reinforce"]
TWO_STATE = "kakade-two-state-v1"


def run(problem: str, access: str, budget: int, *options: str, episodes: int = 100) -> dict:
    return run_record(problem, access, [*AGENT, *options], budget=budget, episodes=episodes, seed=1)


@pytest.mark.parametrize(
    "problem, access, options",
    [
        (TWO_STATE, "reset", []),
        (TWO_STATE, "trace", []),
        ("mccallum-maze-v1", "reset", ["--no-baseline", "--trace-decay", "0.9"]),
        ("mountain-car-v1", "reset", ["--centres-per-dimension", "3", "--horizon", "20"]),
        ("mountain-car-v1", "trace", ["--steps-per-update", "5"]),
    ],
)
def test_smoke_a_tiny_budget_run_is_scored_by_the_server(problem, access, options):
    record = run(problem, access, 1500, *options, episodes=5)
    assert record["status"] == "complete" and record["samples_used"] <= 1500
    assert record["criterion"] == ("average_reward" if access == "trace" else "discounted_return")


def test_reinforce_learns_the_two_state_mdp_within_the_track_budget():
    assert run(TWO_STATE, "reset", 20_000)["score"] > 17.0  # random 7.2 (leaderboard/tracks/full.toml), optimum 17.9995


def test_gpomdp_learns_while_it_lives_under_trace():
    # the life's average reward: 0.75 for uniform actions (d = (1/2, 1/2), r = (1/2, 1)); staying in
    # state 1 for ever earns 2, less the restart in state 0 every 100 steps
    assert run(TWO_STATE, "trace", 20_000)["score"] > 1.8


def test_the_trace_recursion_is_the_reward_to_go_form_of_3_2():
    rng = np.random.default_rng(0)
    features, actions, length = 3, 2, 7
    phi = rng.normal(size=(length, features))
    probabilities = rng.dirichlet(np.ones(actions), size=length)
    episode = Episode(phi, rng.integers(actions, size=length), probabilities, rng.normal(size=length))
    gamma, beta = 0.9, 0.7
    psi = episode.scores()
    weighted = gamma ** np.arange(length) * episode.rewards
    to_go = [sum(beta ** (t - k) * weighted[t] for t in range(k, length)) for k in range(length)]
    expected = sum(psi[k] * to_go[k] for k in range(length))
    assert np.allclose(reinforce_delta(episode, gamma, beta), expected, rtol=1e-12, atol=1e-12)


def test_the_sampler_cuts_episodes_at_its_horizon_and_never_passes_the_budget(spawn):
    session = spawn(TWO_STATE, "reset", "--budget", "1000", instances=8)
    sampler = EpisodeSampler(session, Policy(Features(session.observation_space), 2), 10, np.random.default_rng(0))
    episodes = sampler.collect(10**6)
    assert {len(e.rewards) for e in episodes} == {10}
    assert len(episodes) == 8 * (1000 // 88)  # a round is 8 resets and 80 steps; the last one cannot finish
    # After 11 rounds (968 samples) the last starts with 8 resets and takes 3 of its steps: the budget, exactly.
    assert sampler.exhausted and session.used == 1000


@pytest.mark.parametrize(
    "options, message", [(["--learning-rate", "-1"], "out of range"), (["--trace-decay", "1.5"], "at most 1")]
)
def test_bad_settings_stop_with_a_message(options, message):
    result = run_process(TWO_STATE, "reset", [*AGENT, *options])
    assert result.returncode != 0 and message in result.stderr


def test_a_model_it_cannot_use_is_refused_by_name():
    result = run_process(TWO_STATE, "generative", AGENT)
    assert result.returncode != 0 and "reset or trace access model, not generative" in result.stderr

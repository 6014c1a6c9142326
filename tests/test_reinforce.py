"""agents/reinforce: REINFORCE (thesis Algorithm 1) under reset and GPOMDP under trace.

The gradient checks compare the sampled Algorithm 1 estimate with the exact gradient of the
discounted finite-horizon return computed from the two-state MDP's tables
(agents/natural-policy-gradient's `finite_horizon`)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from natural_policy_gradient import Model, finite_horizon, log_linear, tabular_basis
from reinforce import Episode, EpisodeSampler, Features, Policy, reinforce_delta, step_baseline

from rlbench_server.testing import run_process, run_record

ROOT = Path(__file__).resolve().parents[1]

AGENT = ROOT / "agents/reinforce/reinforce.py"
TWO_STATE = "kakade-two-state-v1"
# A policy away from the uniform one, so every score term is non-trivial: P(stay | 0) = 0.73, P(stay | 1) = 0.31.
WEIGHTS = np.array([[0.5, -0.5], [-0.4, 0.4]])


def run(problem: str, access: str, budget: int, *options: str, episodes: int = 100) -> dict:
    return run_record(problem, access, [sys.executable, str(AGENT), *options], budget=budget, episodes=episodes, seed=1)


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


def two_state_episodes(spawn, count: int, horizon: int, seed: int = 3) -> list[Episode]:
    """`count` episodes of the policy WEIGHTS, cut at `horizon` steps."""
    session = spawn(TWO_STATE, "reset", "--budget", "10000000", "--seed", str(seed), instances=64)
    policy = Policy(Features(session.observation_space), 2)
    policy.weights[:] = WEIGHTS
    return EpisodeSampler(session, policy, horizon, np.random.default_rng(seed)).collect(count)


def deltas(episodes, discount: float = 0.9, trace_decay: float = 1.0, baseline=None) -> np.ndarray:
    return np.array([reinforce_delta(e, discount, trace_decay, baseline).ravel() for e in episodes])


def sigmas(samples: np.ndarray, value: np.ndarray) -> np.ndarray:
    """|mean - value| in standard errors of the mean, per component."""
    return np.abs(samples.mean(axis=0) - value) / (samples.std(axis=0) / np.sqrt(len(samples)))


def exact_gradient(spawn, horizon: int) -> np.ndarray:
    """The gradient of E[sum_{t<horizon} 0.9^t r_t] at WEIGHTS, from the tables."""
    session = spawn(TWO_STATE, "explicit")
    pi, psi = log_linear(tabular_basis(2, 2), WEIGHTS.ravel())
    return finite_horizon(Model.from_tables(session.tables(), session.discount, horizon), pi, psi).gradient


def test_the_reinforce_gradient_is_unbiased_and_the_check_catches_biased_ones(spawn):
    exact = exact_gradient(spawn, 20)
    episodes = two_state_episodes(spawn, 4000, 20)
    assert sigmas(deltas(episodes), exact).max() < 4.0
    # the same check has the power to fail: no trace (beta = 0) credits each action with its own
    # reward only, and undiscounted rewards with beta = gamma (agents/reinforce-c's Algorithm 1)
    # estimate the gradient of another criterion
    assert sigmas(deltas(episodes, trace_decay=0.0), exact).max() > 10.0
    assert sigmas(deltas(episodes, discount=1.0, trace_decay=0.9), exact).max() > 10.0


def test_the_step_baseline_keeps_the_estimate_unbiased_and_lowers_its_variance(spawn):
    exact = exact_gradient(spawn, 20)
    earlier = two_state_episodes(spawn, 200, 20, seed=11)  # the baseline comes from other episodes, as in the agent
    baseline = step_baseline(earlier, 0.9, 1.0, 20)
    episodes = two_state_episodes(spawn, 4000, 20)
    plain, based = deltas(episodes), deltas(episodes, baseline=baseline)
    assert sigmas(based, exact).max() < 4.0
    assert (based.var(axis=0) < 0.5 * plain.var(axis=0)).all()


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
    result = run_process(TWO_STATE, "reset", [sys.executable, str(AGENT), *options])
    assert result.returncode != 0 and message in result.stderr


def test_a_model_it_cannot_use_is_refused_by_name():
    result = run_process(TWO_STATE, "generative", [sys.executable, str(AGENT)])
    assert result.returncode != 0 and "reset or trace access model, not generative" in result.stderr

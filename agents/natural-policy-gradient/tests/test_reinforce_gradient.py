"""Algorithm 1's estimate, which this agent shares with agents/reinforce
(rlbench_agent_shared.policy_gradient), against the exact gradient of the discounted
finite-horizon return computed from the two-state MDP's tables (`finite_horizon`)."""

import numpy as np

from rlbench_agent_natural_policy_gradient.natural_policy_gradient import (
    Model,
    finite_horizon,
    log_linear,
    tabular_basis,
)
from rlbench_agent_shared.policy_gradient import (
    Episode,
    EpisodeSampler,
    Features,
    Policy,
    reinforce_delta,
    step_baseline,
)

TWO_STATE = "kakade-two-state-v1"
# A policy away from the uniform one, so every score term is non-trivial: P(stay | 0) = 0.73, P(stay | 1) = 0.31.
WEIGHTS = np.array([[0.5, -0.5], [-0.4, 0.4]])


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

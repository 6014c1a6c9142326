"""portfolio-v1 with reward="sharpe": the window's modified Sharpe ratio (thesis 4.5.2, Fig. 4.6)
paid as a terminal reward, and the default reward left exactly as it was."""

import math

import numpy as np
import pytest

from rlbench_problems import portfolio
from rlbench_problems.portfolio import HOLD, Portfolio, modified_sharpe_ratio
from rlbench_server import registry
from rlbench_server.check import run_checks
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session


def episode(problem, seed, actions):
    """Start and step through one window with the same generator; states, observations, rewards, terminals."""
    rng = np.random.default_rng(seed)
    state, observation = problem.start(rng)
    states, observations, rewards, terminals = [state], [observation], [], []
    for action in actions:
        state, observation, reward, terminal = problem.sample(state, action, rng)
        states.append(state)
        observations.append(observation)
        rewards.append(reward)
        terminals.append(terminal)
    return np.array(states), np.array(observations), np.array(rewards), terminals


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_terminal_reward_is_the_modified_sharpe_ratio_of_the_path(seed):
    actions = np.random.default_rng(100 + seed).integers(3, size=portfolio.HORIZON)
    _, plain_observations, log_returns, plain_terminals = episode(Portfolio(), seed, actions)
    states, observations, rewards, terminals = episode(Portfolio(reward="sharpe"), seed, actions)
    # The same generator draws the same market: the observations and daily returns agree exactly.
    np.testing.assert_array_equal(observations, plain_observations)
    np.testing.assert_array_equal(states[-1, 4:], log_returns)
    np.testing.assert_array_equal(states[:, 3], np.arange(portfolio.HORIZON + 1))
    assert np.all(rewards[:-1] == 0.0)
    assert rewards[-1] == modified_sharpe_ratio(log_returns)
    assert terminals == [False] * (portfolio.HORIZON - 1) + [True]
    assert not any(plain_terminals)


def test_a_completed_window_is_terminal_and_pays_nothing_more():
    problem = Portfolio(reward="sharpe")
    states, _, _, _ = episode(problem, 4, [HOLD] * portfolio.HORIZON)
    state, observation, reward, terminal = problem.sample(states[-1], HOLD, np.random.default_rng(0))
    assert terminal and reward == 0.0
    np.testing.assert_array_equal(state, states[-1])
    np.testing.assert_array_equal(observation, states[-1, :3])


def test_the_default_is_v1_unchanged():
    problem = registry.make("portfolio-v1")
    assert problem.kwargs == {} and problem.reward == "log-wealth"
    assert problem.state_space == Portfolio.state_space == Portfolio.observation_space
    assert problem.state_space.shape == (3,)
    state, observation = problem.start(np.random.default_rng(5))
    np.testing.assert_array_equal(state, observation)
    transition = problem.sample(np.array([1.0, 0.3, 0.5]), HOLD, np.random.default_rng(6))
    log_return, variance = portfolio.advance_market(
        0.3, np.random.default_rng(6).standard_normal((portfolio.SUBSTEPS, 2))
    )
    assert transition.reward == math.log1p(0.5 * math.expm1(log_return)) and not transition.terminal
    assert transition.state.shape == (3,) and transition.state[1] == variance


def test_the_sharpe_variant_is_made_by_keyword_and_passes_the_server_checks():
    problem = registry.make("portfolio-v1", reward="sharpe")
    assert problem.kwargs == {"reward": "sharpe"}
    assert problem.state_space.shape == (4 + portfolio.HORIZON,)
    assert problem.observation_space == Portfolio.observation_space
    failed = [outcome for outcome in run_checks(problem) if not outcome.passed]
    assert not failed, failed
    with pytest.raises(ValueError, match="reward must be one of"):
        Portfolio(reward="utility")


def test_a_session_scores_buy_and_hold_by_its_mean_sharpe_ratio():
    session = Session(
        Hosted(registry.make("portfolio-v1", reward="sharpe")),
        SessionConfig(eval_secret=bytes(32), seed=1, evaluation_episodes=20),
    )
    assert session.handle({"type": "hello", "protocol": [1], "access": "reset"})["type"] == "welcome"
    reply = session.handle({"type": "evaluate"})
    steps = 0
    while reply["type"] == "observe":
        assert reply["observations"].shape[1] == 3 and np.all(reply["observations"][:, 2] == 1.0)
        reply = session.handle({"type": "act", "actions": np.full(len(reply["episodes"]), HOLD)})
        steps += 1
    record = reply["record"]
    assert reply["type"] == "result" and steps == portfolio.HORIZON
    returns = np.array(record["returns"])
    assert len(returns) == 20 and np.all(np.isfinite(returns)) and np.any(returns != 0)
    assert record["score"] == pytest.approx(returns.mean())

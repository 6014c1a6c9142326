"""portfolio-v1: the stochastic-volatility market of thesis 4.5.2, its reward and its baseline."""

import math

import numpy as np
import pytest

from rlbench_problems import portfolio
from rlbench_problems.portfolio import (
    BUY,
    HOLD,
    SELL,
    Portfolio,
    buy_and_hold_returns,
    expected_log_return,
    modified_sharpe_ratio,
)
from rlbench_server.check import run_checks
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session


def rollout(problem, state, steps, rng, action=HOLD):
    states, rewards = [state], []
    for _ in range(steps):
        state, _, reward, terminal = problem.sample(state, action if not callable(action) else action(rng), rng)
        assert not terminal
        states.append(state)
        rewards.append(reward)
    return np.array(states), np.array(rewards)


def test_the_problem_passes_the_server_checks():
    failed = [outcome for outcome in run_checks(Portfolio()) if not outcome.passed]
    assert not failed, failed


@pytest.mark.parametrize("start_variance", [1e-12, 0.3, 50.0])
def test_variance_stays_positive_over_long_simulations(start_variance):
    problem, rng = Portfolio(), np.random.default_rng(7)
    states, rewards = rollout(
        problem, np.array([1.0, start_variance, 0.5]), 20_000, rng, action=lambda g: int(g.integers(3))
    )
    variance = states[1:, 1]
    assert np.all(variance >= portfolio.VARIANCE_FLOOR) and np.all(np.isfinite(variance))
    assert np.all(states[:, 0] > 0) and np.all(np.isfinite(states[:, 0]))
    assert np.all(np.isfinite(rewards))
    # The price stays scale-free and every visited state is a member of the state space.
    Portfolio.state_space.validate_batch(states, "states")


def test_the_variance_floor_holds_even_for_extreme_noise():
    for z in (-40.0, -8.0, 0.0, 8.0):
        _, variance = portfolio.advance_market(1e-300, np.full((portfolio.SUBSTEPS, 2), z))
        assert variance >= portfolio.VARIANCE_FLOOR > 0


def test_seeded_determinism():
    problem = Portfolio()
    first, second = problem.start(np.random.default_rng(3)), problem.start(np.random.default_rng(3))
    np.testing.assert_array_equal(first[0], second[0])
    a = problem.sample(first[0], SELL, np.random.default_rng(11))
    b = problem.sample(first[0], SELL, np.random.default_rng(11))
    np.testing.assert_array_equal(a.state, b.state)
    assert a.reward == b.reward
    c = problem.sample(first[0], SELL, np.random.default_rng(12))
    assert c.state[0] != a.state[0]


def test_transition_equations_and_reward_by_hand():
    problem, seed = Portfolio(), 5
    state = np.array([2.0, 0.4, 0.5])
    transition = problem.sample(state, BUY, np.random.default_rng(seed))
    # Redo the scheme by hand from the same normals.
    normals = np.random.default_rng(seed).standard_normal((portfolio.SUBSTEPS, 2))
    h, log_price, variance = portfolio.H, math.log(2.0), 0.4
    for z1, z2 in normals:
        log_price += (1.03 - variance / 2) * h + math.sqrt(variance * h) * z1
        variance = math.exp(-(10 + 25 / 2) * h + 5 * math.sqrt(h) * z2) * variance + 0.3 * (1 - math.exp(-10 * h))
    price = math.exp(log_price)
    assert transition.state[0] == pytest.approx(price, rel=1e-12)
    assert transition.state[1] == pytest.approx(variance, rel=1e-12)
    assert transition.state[2] == pytest.approx(0.6)
    assert transition.reward == pytest.approx(math.log(1 + 0.6 * (price - 2.0) / 2.0), rel=1e-12)
    np.testing.assert_array_equal(transition.observation, transition.state)


def test_positions_move_in_steps_of_a_tenth_and_are_clipped():
    problem, rng = Portfolio(), np.random.default_rng(0)
    assert problem.sample(np.array([1.0, 0.3, 1.0]), BUY, rng).state[2] == 1.0
    assert problem.sample(np.array([1.0, 0.3, 0.0]), SELL, rng).state[2] == 0.0
    assert problem.sample(np.array([1.0, 0.3, 0.3]), SELL, rng).state[2] == 0.2
    assert problem.sample(np.array([1.0, 0.3, 0.54]), HOLD, rng).state[2] == 0.5  # snapped to the grid
    position = 0.0
    for _ in range(10):
        position = problem.sample(np.array([1.0, 0.3, position]), BUY, rng).state[2]
    assert position == 1.0
    cash = problem.sample(np.array([1.0, 0.3, 0.0]), HOLD, rng)
    assert cash.reward == 0.0 and cash.state[0] != 1.0


def test_start_distribution():
    problem = Portfolio()
    starts = np.array([problem.start(np.random.default_rng(seed))[0] for seed in range(4000)])
    assert np.all(starts[:, 0] == 1.0) and np.all(starts[:, 2] == 1.0)
    # v0 is inverse gamma(1.8, 0.24): 1/v0 is gamma with mean 1.8 / 0.24 = 7.5, sd sqrt(1.8) / 0.24.
    inverse = 1.0 / starts[:, 1]
    assert abs(inverse.mean() - 7.5) < 4 * (math.sqrt(1.8) / 0.24) / math.sqrt(len(inverse))


@pytest.mark.parametrize("start_variance", [0.3, 1.0])
def test_the_drift_of_log_price_matches_its_expected_value(start_variance):
    problem, rng, episodes = Portfolio(), np.random.default_rng(2024), 3000
    growth = np.empty(episodes)
    for i in range(episodes):
        states, _ = rollout(problem, np.array([1.0, start_variance, 1.0]), portfolio.HORIZON, rng)
        growth[i] = math.log(states[-1, 0])
    expected = expected_log_return(start_variance, portfolio.HORIZON)
    if start_variance == 0.3:  # at v0 = v_hat: E[log S_T] = T (pi - v_hat / 2), T = 42 / 252
        assert expected == pytest.approx(42 / 252 * (1.03 - 0.15), rel=1e-12)
    standard_error = growth.std(ddof=1) / math.sqrt(episodes)
    assert abs(growth.mean() - expected) < 4 * standard_error, (growth.mean(), expected, standard_error)


def test_buy_and_hold_baseline_and_its_sharpe_ratio():
    rng = np.random.default_rng(1)
    windows = np.array([buy_and_hold_returns(rng) for _ in range(200)])
    assert windows.shape == (200, portfolio.HORIZON) and np.all(np.isfinite(windows))
    ratios = modified_sharpe_ratio(windows)
    assert ratios.shape == (200,) and np.all(np.isfinite(ratios))
    assert np.isfinite(modified_sharpe_ratio(windows[0]))
    # Fully invested, the reward is the stock's log return: the window sums to log(S_T / S_0).
    assert windows.sum(axis=1).mean() > 0  # the drift pi = 1.03 beats the variance drag here
    cash = buy_and_hold_returns(rng, fraction=0.0)
    assert np.all(cash == 0.0) and modified_sharpe_ratio(cash) == 0.0


def test_buy_and_hold_is_the_always_hold_policy_of_the_problem():
    problem = Portfolio()
    state, _ = problem.start(np.random.default_rng(9))
    rng = np.random.default_rng(9)
    rng.gamma(portfolio.STATIONARY_SHAPE)  # the start's draw
    _, rewards = rollout(problem, state, portfolio.HORIZON, rng)
    np.testing.assert_array_equal(buy_and_hold_returns(np.random.default_rng(9)), rewards)


def test_modified_sharpe_ratio_by_hand():
    gains = np.array([0.02, 0.01, 0.03])
    assert modified_sharpe_ratio(gains) == pytest.approx(0.06 / (np.std(gains, ddof=1) * math.sqrt(3)))
    losses = np.array([-0.02, 0.01, -0.03])
    assert modified_sharpe_ratio(losses) == pytest.approx(-0.04 / math.sqrt(0.3 * 3 / 252))
    assert modified_sharpe_ratio(losses, loss_volatility=0.5) == pytest.approx(-0.08)
    assert modified_sharpe_ratio(np.full(4, 0.01)) == pytest.approx(0.04 / math.sqrt(0.3 * 4 / 252))
    with pytest.raises(ValueError):
        modified_sharpe_ratio([])


def test_a_session_evaluates_buy_and_hold():
    session = Session(Hosted(Portfolio()), SessionConfig(eval_secret=bytes(32), seed=1, evaluation_episodes=20))
    assert session.handle({"type": "hello", "protocol": [1], "access": "reset"})["type"] == "welcome"
    reply = session.handle({"type": "evaluate"})
    steps = 0
    while reply["type"] == "observe":
        assert np.all(reply["observations"][:, 2] == 1.0)  # holding keeps the full position
        reply = session.handle({"type": "act", "actions": np.full(len(reply["episodes"]), HOLD)})
        steps += 1
    assert reply["type"] == "result" and steps == portfolio.HORIZON
    assert np.isfinite(reply["record"]["score"]) and len(reply["record"]["returns"]) == 20

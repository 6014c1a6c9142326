"""agents/bayesian-robust-policy-search: Nelder-Mead on PEGASUS scenarios over a model prior (thesis ch. 10)."""

import json
import math
import sys

import numpy as np
import pytest

import rlbench
from rlbench_agent_bayesian_robust_policy_search.bayesian_robust_policy_search import (
    HOVER_COLLECTIVE,
    HOVER_TRIM,
    Scenarios,
    Settings,
    bayes_performance,
    controller,
    optimise,
    pegasus_returns,
    robust_performance,
)
from rlbench_server.testing import run_process, serve_command

PROBLEM = "helicopter-hover-v1"


def session(budget: int = 10_000_000, *options: str) -> rlbench.Session:
    return rlbench.spawn(serve_command(PROBLEM, "--budget", str(budget), *options), access="seeded-generative")


def test_the_controller_holds_the_hover_trim_at_the_target():
    actions = controller(HOVER_TRIM, np.zeros((1, 12)))
    assert actions[0] == pytest.approx([math.tanh(HOVER_TRIM[4]), math.tanh(HOVER_TRIM[9]), 0.0, HOVER_COLLECTIVE])


def test_the_pegasus_objective_is_a_deterministic_function_of_theta():
    with session() as s:
        scenarios = Scenarios(s, models=3, noise_draws=2, horizon=20, seed=4)
        first = pegasus_returns(s, HOVER_TRIM, scenarios)
        again = pegasus_returns(s, HOVER_TRIM, scenarios)
        other = pegasus_returns(s, HOVER_TRIM * 1.5, scenarios)
        # A rebuilt scenario set from the same seed is the same set of scenarios.
        rebuilt = pegasus_returns(s, HOVER_TRIM, Scenarios(s, models=3, noise_draws=2, horizon=20, seed=4))
    assert np.array_equal(first, again) and np.array_equal(first, rebuilt)
    assert not np.array_equal(first, other)
    # Row i * k + j flies model i: both noise draws of a model start from the same state (same model) ...
    assert np.array_equal(scenarios.states[0], scenarios.states[1])
    assert not np.array_equal(scenarios.states[0, 20:], scenarios.states[2, 20:])
    # ... and meet different gusts.
    assert first[0] != first[1]


def test_the_criteria_equal_hand_computed_values():
    returns = np.array([-1.0, -3.0, -10.0, -2.0, -5.0, -5.0, 0.0, -4.0])  # 4 models x 2 noise draws
    # Per-model means -2, -6, -5, -2; sorted -6, -5, -2, -2.
    assert bayes_performance(returns) == -3.75
    assert robust_performance(returns, models=4, alpha=0.0) == -6.0  # no model may do worse: the worst
    assert robust_performance(returns, models=4, alpha=0.1) == -5.0  # ceil(0.4) = 1 model below
    assert robust_performance(returns, models=4, alpha=0.5) == -2.0  # 2 models below
    assert robust_performance(returns, models=4, alpha=1.0) == -2.0  # capped at the best model


def test_nelder_mead_improves_the_criterion_on_a_tiny_scenario_set():
    settings = Settings(models=2, noise_draws=1, horizon=20, restarts=2, evaluations=30, seed=1)
    with session() as s:
        scenarios = Scenarios(s, settings.models, settings.noise_draws, settings.horizon, settings.seed)
        trim = bayes_performance(pegasus_returns(s, HOVER_TRIM, scenarios))
        theta, value = optimise(s, settings)
        # optimise builds the same scenarios from the seed, so its value is J(theta) on them.
        assert value == bayes_performance(pegasus_returns(s, theta, scenarios))
    assert value > trim


def test_a_budget_that_cannot_pay_for_the_simplex_is_refused():
    with session(budget=400) as s, pytest.raises(SystemExit, match="cannot pay"):
        optimise(s, Settings(models=2, noise_draws=1, horizon=20, restarts=1))


def test_a_tiny_budget_run_returns_a_record():
    budget = 40_000
    agent = [sys.executable, "-m", "rlbench_agent_bayesian_robust_policy_search"]
    options = ["--models", "2", "--noise-draws", "1", "--horizon", "10", "--restarts", "2", "--criterion", "robust"]
    result = run_process(
        PROBLEM, "seeded-generative", [*agent, *options], 120, budget=budget, episodes=2, seed=1, json=True
    )
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert record["status"] == "complete" and record["episodes"] == 2 and len(record["returns"]) == 2
    assert 0 < record["samples_used"] <= budget and record["budget_refusals"] == 0
    assert "restart 1: criterion" in result.stderr

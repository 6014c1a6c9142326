"""agents/natural-policy-gradient: the Fisher metric of thesis ch. 5, the natural step, and the
case study of 5.6 on Kakade's two-state MDP (exact, from the explicit tables)."""

import sys

import numpy as np
import pytest

from rlbench_agent_natural_policy_gradient.natural_policy_gradient import (
    METRICS,
    Model,
    compatible_weights,
    exact,
    exact_compatible,
    finite_horizon,
    log_linear,
    natural_direction,
    sampled_metric,
    tabular_basis,
)
from rlbench_agent_natural_policy_gradient.reproduce_two_state import (
    LAMBDAS,
    ascend,
    lambda_basis,
    log_odds,
    start_theta,
)
from rlbench_agent_shared.policy_gradient import EpisodeSampler, Features, Policy, reinforce_delta, step_baseline
from rlbench_server.testing import run_process, run_record

AGENT = [sys.executable, "-m", "rlbench_agent_natural_policy_gradient"]
TWO_STATE = "kakade-two-state-v1"
OPTIMUM = 2 * (0.9 - 0.9**100) / (1 - 0.9)
WEIGHTS = np.array([[0.5, -0.5], [-0.4, 0.4]])  # P(stay | 0) = 0.73, P(stay | 1) = 0.31


def run(problem: str, access: str, budget: int, *options: str, episodes: int = 100) -> dict:
    return run_record(problem, access, [*AGENT, *options], budget=budget, episodes=episodes, seed=1)


@pytest.fixture
def model(spawn):
    def load(problem: str = TWO_STATE, horizon: int | None = None) -> Model:
        session = spawn(problem, "explicit")
        return Model.from_tables(session.tables(), session.discount, horizon or session.horizon)

    return load


# ---- the agent against a live server ---------------------------------------------------------------


@pytest.mark.parametrize("estimator", ["expected", "compatible", "path"])
def test_smoke_a_tiny_budget_reset_run_is_scored(estimator):
    record = run(TWO_STATE, "reset", 2000, "--estimator", estimator, "--horizon", "20", episodes=5)
    assert record["status"] == "complete" and record["samples_used"] <= 2000


def test_the_exact_natural_gradient_finds_the_two_state_optimum_from_the_tables():
    record = run(TWO_STATE, "explicit", 0, "--iterations", "50", "--greedy-evaluation", episodes=5)
    assert record["samples_used"] == 0 and record["score"] == pytest.approx(OPTIMUM, abs=1e-9)


def test_the_sampled_natural_gradient_learns_the_two_state_mdp_within_the_track_budget():
    # Random scores about 7.2. The MDP is deterministic, so the secret moves nothing (seeds 1 to 3 scored
    # the same at secrets 00..0f); over --seed 0..15 the score ran from 17.71 to 17.97.
    assert run(TWO_STATE, "reset", 20_000)["score"] > 17.0


@pytest.mark.parametrize(
    "options, message",
    [
        (["--metric", "average"], "needs the explicit model"),
        (["--estimator", "newton"], "--estimator is one of expected, compatible, path"),
    ],
)
def test_bad_settings_stop_with_a_message(options, message):
    result = run_process(TWO_STATE, "reset", [*AGENT, *options], budget=1000)
    assert result.returncode != 0 and message in result.stderr


# ---- exact quantities from the tables ----------------------------------------------------------------


@pytest.mark.parametrize("problem", [TWO_STATE, "mccallum-maze-v1"])
@pytest.mark.parametrize("metric", METRICS)
def test_the_exact_gradient_is_the_derivative_of_the_exact_value(model, problem, metric):
    tables = model(problem, horizon=30)
    basis = tabular_basis(tables.observe.shape[1], tables.reward.shape[1])
    theta = np.random.default_rng(0).normal(size=basis.shape[-1])
    numeric = [
        (exact(tables, basis, theta + e, metric).value - exact(tables, basis, theta - e, metric).value) / 2e-6
        for e in 1e-6 * np.eye(len(theta))
    ]
    assert np.allclose(exact(tables, basis, theta, metric).gradient, numeric, atol=1e-6)


@pytest.mark.parametrize("problem", [TWO_STATE, "mccallum-maze-v1"])
def test_compatible_least_squares_is_the_natural_gradient(model, problem):
    """5.5.1 / eq. 5.11: the Q-fit on psi solves G w = grad J (the maze checks the POMDP form)."""
    tables = model(problem)
    basis = tabular_basis(tables.observe.shape[1], tables.reward.shape[1])
    theta = np.random.default_rng(1).normal(size=basis.shape[-1])
    found = exact(tables, basis, theta, "average")
    w = exact_compatible(tables, basis, theta)
    assert np.allclose(found.fisher @ w, found.gradient, atol=1e-10)


def test_on_the_two_state_mdp_the_average_reward_is_the_closed_form(model):
    p_switch = np.array([0.2, 0.9])  # P(switch | s)
    theta = np.log(p_switch / (1 - p_switch))  # the switch logit with stay's at 0
    basis = np.zeros((2, 2, 2))
    basis[0, 1, 0] = basis[1, 1, 1] = 1
    d0 = p_switch[1] / p_switch.sum()
    closed = d0 * (1 - p_switch[0]) * 1 + (1 - d0) * (1 - p_switch[1]) * 2
    assert exact(model(), basis, theta, "average").value == pytest.approx(closed, rel=1e-12)


# ---- the metric from samples ---------------------------------------------------------------------------


def episodes_of(spawn, count: int, horizon: int, seed: int = 5):
    session = spawn(TWO_STATE, "reset", "--budget", "10000000", "--seed", str(seed), instances=64)
    policy = Policy(Features(session.observation_space), 2)
    policy.weights[:] = WEIGHTS
    return EpisodeSampler(session, policy, horizon, np.random.default_rng(seed)).collect(count)


@pytest.mark.parametrize("metric", ["finite-horizon", "start-state"])
def test_every_sampled_metric_converges_to_the_analytic_one(spawn, model, metric):
    horizon = 20
    pi, psi = log_linear(tabular_basis(2, 2), WEIGHTS.ravel())
    analytic = finite_horizon(model(horizon=horizon), pi, psi, metric).fisher
    episodes = episodes_of(spawn, 2000, horizon)
    for form in ("path", "steps", "expected"):
        per_episode = np.array([sampled_metric([e], metric, 0.9, form) for e in episodes])
        error = np.abs(per_episode.mean(axis=0) - analytic) / (per_episode.std(axis=0) / np.sqrt(len(episodes)) + 1e-12)
        assert error.max() < 4.0, (form, per_episode.mean(axis=0), analytic)
    # and the sampled metric is not the finite-horizon one's other weighting
    other = finite_horizon(
        model(horizon=horizon), pi, psi, "start-state" if metric == "finite-horizon" else "finite-horizon"
    ).fisher
    assert np.abs(sampled_metric(episodes, metric, 0.9, "expected") - other).max() > 0.5


def test_sampled_compatible_least_squares_inverts_the_per_step_metric_on_the_reinforce_gradient(spawn):
    episodes = episodes_of(spawn, 64, 20)
    baseline = step_baseline(episodes[:32], 0.9, 1.0, 20)
    w = compatible_weights(episodes, "start-state", 0.9, baseline, ridge=0.1)
    gradient = np.mean([reinforce_delta(e, 0.9, 1.0, baseline) for e in episodes], axis=0).ravel()
    steps = sampled_metric(episodes, "start-state", 0.9, "steps")
    assert np.allclose(w, natural_direction(gradient, steps, 0.1), rtol=1e-8, atol=1e-10)


# ---- covariance: the case study of 5.6 ---------------------------------------------------------------------


def policy_space_step(model: Model, scale: float, theta: np.ndarray, method: str) -> np.ndarray:
    """The change of the log-odds per unit step of a direction: d(log-odds)/d(theta) . d."""
    basis = lambda_basis(scale)
    found = exact(model, basis, theta, "average")
    d = found.gradient if method == "grad" else natural_direction(found.gradient, found.fisher, 0.0)
    return np.array([-scale, -1.0]) * d  # the log-odds are -lambda theta_0 and -theta_1


def test_the_natural_step_is_invariant_to_the_lambda_reparameterisation(model):
    tables = model()
    for odds in ([np.log(4), -np.log(4)], [0.3, 2.0], [-1.5, 0.7]):  # the same policies under every lambda
        steps = {s: policy_space_step(tables, s, np.array([-odds[0] / s, -odds[1]]), "nat") for s in LAMBDAS}
        for s in LAMBDAS:
            assert np.allclose(steps[s], steps[1.0], rtol=1e-10, atol=1e-14)
        standard = {s: policy_space_step(tables, s, np.array([-odds[0] / s, -odds[1]]), "grad") for s in LAMBDAS}
        assert abs(standard[2.0][0] / standard[1.0][0] - 4.0) < 1e-9  # lambda^2: the non-covariant scaling


def test_with_a_fixed_step_the_natural_paths_coincide_and_the_standard_ones_do_not(model):
    tables = model()
    natural = [ascend(tables, s, "nat", "fixed", 30).odds for s in LAMBDAS]
    standard = [ascend(tables, s, "grad", "fixed", 30).odds for s in LAMBDAS]
    for path in natural[1:]:
        assert np.allclose(path, natural[0], atol=1e-9)
    assert np.abs(standard[1] - standard[0]).max() > 0.1 and np.abs(standard[2] - standard[0]).max() > 0.1
    assert np.allclose(log_odds(lambda_basis(2.0), start_theta(2.0)), [np.log(4), -np.log(4)])


def test_the_case_study_iteration_counts(model):
    """fixed step 0.1 from P(stay|0) = 0.8, P(stay|1) = 0.2: the counts in the README's table."""
    tables = model()
    counts = {}
    for method, scale, limit in [
        ("grad", 1.0, 4000),
        ("grad", 0.5, 2000),
        ("grad", 2.0, 5000),
        ("nat", 1.0, 100),
        ("nat", 0.5, 100),
        ("nat", 2.0, 100),
    ]:
        path = ascend(tables, scale, method, "fixed", limit, stop_at=1.99)
        counts[method, scale] = (path.first(1.9), path.first(1.99))
    assert counts["grad", 1.0] == (3063, 3771)
    assert counts["grad", 0.5] == (447, 1324)
    assert counts["grad", 2.0] == (None, None)  # stuck on the plateau J = 1: it stays in state 0
    assert counts["nat", 1.0] == counts["nat", 0.5] == counts["nat", 2.0] == (18, 21)

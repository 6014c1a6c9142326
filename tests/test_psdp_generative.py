"""agents/psdp-generative: PSDP by classification and by action-value regression on the
generative model (thesis 7.5.2), checked against exact PSDP on the same baseline."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import check_grad

import rlbench
from rlbench_server.testing import run_record, serve_command

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "agents/psdp-generative"))
sys.path.insert(0, str(ROOT / "agents/psdp"))
from maze_table import policy_values  # noqa: E402
from psdp import Model, psdp  # noqa: E402
from psdp_generative import LEARNERS, Features, Settings, Simulator, psdp_pass, weighted_logistic_loss  # noqa: E402

AGENT = ROOT / "agents/psdp-generative/psdp_generative.py"
SMALL_MAZE = '{"rows": 4, "columns": 4, "sensor": "%s"}'


def run_agent(problem: str, access: str, budget: int, *agent_options: str, kwargs: str = "{}") -> dict:
    return run_record(
        problem, access, [sys.executable, str(AGENT), *agent_options], kwargs=kwargs, budget=budget, seed=1
    )


@pytest.mark.parametrize("access", ["generative", "seeded-generative"])
@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_smoke_a_tiny_budget_run_is_scored(access, learner):
    record = run_agent(
        "random-maze-v1", access, 20000, "--learner", learner, "--baseline-rollouts", "20", kwargs=SMALL_MAZE % "walls"
    )
    assert record["status"] == "complete" and record["samples_used"] <= 20000 and -28 <= record["score"] <= 0


def test_on_the_two_state_mdp_it_finds_the_optimum_within_the_generative_track_budget():
    record = run_agent("kakade-two-state-v1", "generative", 200000)
    assert record["score"] == pytest.approx(2 * (0.9 - 0.9**100) / (1 - 0.9), abs=1e-9)
    assert record["samples_used"] <= 200000


def test_mountain_car_runs_with_the_uniform_baseline_and_linear_features():
    record = run_agent(
        "mountain-car-v1",
        "generative",
        30000,
        "--learner",
        "regression",
        "--baseline",
        "uniform",
        "--centres-per-dimension",
        "0",
        "--horizon",
        "20",
        "--baseline-rollouts",
        "50",
    )
    assert record["status"] == "complete" and record["samples_used"] <= 30000


def test_the_uniform_baseline_refuses_a_partially_observed_problem():
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        "mccallum-maze-v1",
        "--access",
        "generative",
        "--",
        sys.executable,
        str(AGENT),
        "--baseline",
        "uniform",
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and "observations that are the states" in result.stderr


def exact_random_walk_psdp(model: Model, horizon: int, discount: float) -> float:
    """Exact PSDP's start value on the random-walk baseline: the limit the sampled agent approaches."""
    mu, here = np.zeros((horizon, len(model.start))), model.start.copy()
    for t in range(horizon):
        mu[t], here = here, here @ model.transition.mean(axis=1) * model.continues
    _, value = psdp(model, mu, discount)
    return float(model.start @ value)


def sampled_psdp(
    problem: str, kwargs: str, states_per_step: int, model: Model, horizon: int, discount: float, seed: int = 0
) -> float:
    """The exact start value of the policy that tabular classification PSDP learns from samples."""
    with rlbench.spawn(
        serve_command(problem, "--kwargs", kwargs, "--budget", "10000000", "--seed", str(seed)), access="generative"
    ) as session:
        simulator = Simulator(session, np.random.default_rng(seed))
        mu, _ = simulator.forward(None, 400, horizon)
        policy = psdp_pass(
            simulator,
            Features(session.observation_space, 0),
            mu,
            Settings(states_per_step=states_per_step),
            horizon,
            allowance=0,
        )
        table = np.stack([policy.act(t, np.arange(session.observation_space.n)) for t in range(horizon)])
    return float(model.start @ policy_values(model, table, discount))


@pytest.mark.parametrize(
    "problem, kwargs, states_per_step, tolerance",
    [
        ("random-maze-v1", SMALL_MAZE % "cell", 120, 0.0),
        ("random-maze-v1", SMALL_MAZE % "walls", 1000, 0.05),
        ("mccallum-maze-v1", "{}", 80, 0.4),
    ],
)
def test_classification_psdp_approaches_exact_psdp_as_the_samples_grow(problem, kwargs, states_per_step, tolerance):
    with rlbench.spawn(serve_command(problem, "--kwargs", kwargs), access="explicit") as session:
        model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
    exact = exact_random_walk_psdp(model, horizon, discount)
    gaps = [exact - sampled_psdp(problem, kwargs, n, model, horizon, discount) for n in (3, states_per_step)]
    assert gaps[0] > 1.0, "with 3 states per step most cells go unseen"
    # Fully observed, the argmax per cell is exact once each cell is seen (gap 0 over secrets 00..0f).
    # Through a wall sensor the weighted sums are estimated, and so is mu (400 roll-forwards). The
    # server's sampling stream follows its secret, which the test pins. Over secrets 00..1f the gap on
    # the small maze ran from -0.84 to +2.5 (23% worse) at n = 120, from -0.59 to +0.28 (2.5%) at
    # n = 1000. On McCallum's maze, over secrets 00..0f, from -0.6 to +0.9 (15%) at n = 80 and no
    # narrower at 400 or 1000 (-0.9 to +1.6): mu's noise stays. A negative gap is a sampled policy
    # better than exact PSDP, whose ties go to the lowest action, sampled ones to the noise's favourite.
    assert gaps[1] <= tolerance * abs(exact), f"exact PSDP: {exact}, gaps {gaps}"


def test_the_weighted_logistic_gradient_is_the_derivative_of_its_loss():
    rng = np.random.default_rng(0)
    phi, q = rng.normal(size=(30, 4)), rng.normal(size=(30, 3))
    advantage = q - q.min(axis=1, keepdims=True)
    weights = rng.normal(size=12)
    assert (
        check_grad(
            lambda w: weighted_logistic_loss(w, phi, advantage, 1e-3)[0],
            lambda w: weighted_logistic_loss(w, phi, advantage, 1e-3)[1],
            weights,
        )
        < 1e-6
    )
    # The loss itself, written out: advantage-weighted log-likelihood of each action.
    p = np.exp(phi @ weights.reshape(4, 3))
    p /= p.sum(axis=1, keepdims=True)
    expected = -(advantage * np.log(p)).sum() / advantage.sum() + 1e-3 * (weights**2).sum() / 2
    assert weighted_logistic_loss(weights, phi, advantage, 1e-3)[0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("learner", ["logistic", "regression"])
def test_the_linear_learners_recover_a_linear_rule(learner):
    """Two actions whose advantage flips with the sign of x: both learners must find the boundary."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, size=200)
    phi = np.c_[x, np.ones_like(x)]
    q = np.c_[-x, x]  # action 1 is better exactly when x > 0
    weights = LEARNERS[learner](phi, q, 1e-4, np.zeros((2, 2)))
    assert np.mean((phi @ weights).argmax(axis=1) == (x > 0)) > 0.97

"""agents/approximate-policy-iteration: rollout-based approximate policy iteration on the reset model."""

import sys

import numpy as np

import rlbench
from rlbench_agent_approximate_policy_iteration.approximate_policy_iteration import (
    Samples,
    collect,
    fit_linear_q,
    improve_table,
    tabular_q,
)
from rlbench_server.testing import run_record, serve_command

AGENT = [sys.executable, "-m", "rlbench_agent_approximate_policy_iteration"]

RANDOM_TWO_STATE = 7.23596  # leaderboard/tracks/full.toml: the random agent over 1000 episodes
RANDOM_MAZE = -79.586


def run(problem: str, budget: int, *options: str, seed: int = 0, episodes: int = 100) -> dict:
    return run_record(problem, "reset", [*AGENT, *options], budget=budget, episodes=episodes, seed=seed)


def test_a_tiny_budget_run_returns_the_servers_record():
    """Mountain car: 32 episodes cost at most 6,432 samples, so 20,000 run out within the fourth iteration."""
    record = run("mountain-car-v1", 20000, "--iterations", "10", episodes=10)
    assert record["status"] == "complete" and record["problem"] == "mountain-car-v1" and record["instances"] == 32
    assert record["samples_used"] <= 20000 and record["budget_refusals"] == 0, "it stops before the server refuses"
    assert len(record["returns"]) == 10 and -200 <= record["score"] < 0


def test_it_solves_the_two_state_problem():
    """pi_0 stays in state 0 (10.0); one improvement switches to state 1 and stays (the optimum 17.9995)."""
    record = run("kakade-two-state-v1", 20000)
    assert record["score"] > RANDOM_TWO_STATE + 10 and record["score"] > 17.99


def test_soft_policy_iteration_beats_random_on_mccallums_maze():
    """No deterministic memoryless policy does (the best scores -121); an epsilon-greedy one can."""
    record = run("mccallum-maze-v1", 50000, "--epsilon", "0.5", "--every-step")
    assert record["score"] > RANDOM_MAZE + 20


def exact_q(tables: rlbench.Tables, policy: np.ndarray, discount: float, horizon: int) -> np.ndarray:
    """E[Q_tau(s_tau, a) | o_tau = o], tau uniform over the horizon: what the sample averages estimate."""
    S, A = tables.num_states, tables.num_actions
    P = np.zeros((S, A, S))
    np.add.at(
        P,
        (tables.transition["state"], tables.transition["action"], tables.transition["next_state"]),
        tables.transition["probability"],
    )
    p = np.zeros((S, tables.num_observations))
    np.add.at(p, (tables.observation["state"], tables.observation["observation"]), tables.observation["probability"])
    start = np.zeros(S)
    np.add.at(start, tables.start["state"], tables.start["probability"])
    acting = p @ np.eye(A)[policy]  # Pr(a | s) under pi
    q, value = np.zeros((horizon, S, A)), np.zeros(S)
    for t in reversed(range(horizon)):
        q[t] = tables.reward + discount * P @ (~tables.terminal * value)
        value = (acting * q[t]).sum(axis=1)
    reach, here = np.zeros((horizon, S)), start
    for t in range(horizon):
        reach[t], here = here, np.einsum("s,sa,san->n", here, acting, P) * ~tables.terminal
    weighted, seen = np.einsum("ts,so,tsa->oa", reach, p, q), np.einsum("ts,so->o", reach, p)[:, None]
    return np.divide(weighted, seen, out=np.full_like(weighted, np.nan), where=seen > 0)  # nan: o never seen


def test_the_sample_averages_estimate_the_exact_q():
    """pi_0 of the two-state problem stays put: Q(0, stay) and Q(0, switch), averaged over tau."""
    with rlbench.spawn(serve_command("kakade-two-state-v1"), access="explicit") as session:
        tables, discount, horizon = session.tables(), session.discount, session.horizon
    stay = np.array([0, 0])
    exact = exact_q(tables, stay, discount, horizon)[0]
    assert np.allclose(
        exact,
        [
            (1 - discount ** np.arange(100, 0, -1)).mean() / (1 - discount),
            2 * discount * (1 - discount ** np.arange(99, -1, -1)).mean() / (1 - discount),
        ],
    )
    with rlbench.spawn(
        serve_command("kakade-two-state-v1", "--budget", "101000", "--seed", "0"), access="reset", instances=100
    ) as session:
        samples = collect(session, lambda o: stay[o], 1000, False, np.random.default_rng(0))
    q, counts = tabular_q(samples, 2, 2)
    assert counts.sum() == 1000 and counts[1].sum() == 0  # one sample per episode; state 1 is never seen
    for a in range(2):
        here = samples.returns[samples.actions == a]
        assert abs(q[0, a] - exact[a]) < 4 * here.std() / np.sqrt(len(here))


def test_the_policy_keeps_its_action_where_it_has_no_sample_to_compare():
    samples = Samples(np.array([0, 0, 1, 2]), np.array([0, 1, 0, 1]), np.array([1.0, 2.0, 5.0, 9.0]), np.array([]))
    # o = 0: both actions sampled, 1 wins. o = 1 and o = 2: pi's own action has no sample, so it stays,
    # even where another action has one (o = 2). o = 3: no samples at all.
    assert improve_table(np.array([0, 1, 0, 0]), samples, 2).tolist() == [1, 1, 0, 0]


def test_the_radial_basis_fit_finds_the_better_action_on_each_side():
    """Q(o, 0) = -o and Q(o, 1) = o on an unbounded line: push left of 0, right of it."""
    rng = np.random.default_rng(0)
    o = rng.normal(size=(400, 1))
    a = rng.integers(2, size=400)
    samples = Samples(o, a, np.where(a == 1, o[:, 0], -o[:, 0]) + 0.1 * rng.normal(size=400), np.array([]))
    greedy = fit_linear_q(samples, rlbench.Box(np.array([-np.inf]), np.array([np.inf])), 2, 5, 1.0)
    assert greedy(np.array([[-1.5], [-0.5], [0.5], [1.5]])).tolist() == [0, 0, 1, 1]

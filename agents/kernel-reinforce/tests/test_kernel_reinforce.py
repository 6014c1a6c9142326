"""agents/kernel-reinforce: kernel REINFORCE (thesis ch. 4), its functional gradient (4.5, 4.6),
Tikhonov step (4.7), KD-tree evaluation (4.4.1) and sparse projection (4.4.2)."""

import sys

import numpy as np
import pytest

from rlbench_agent_shared.kernel_reinforce import (
    KernelFunction,
    KernelTree,
    Settings,
    kernel_matrix,
    move,
    probabilities,
    score,
)
from rlbench_server.testing import run_process, run_record

AGENT = [sys.executable, "-m", "rlbench_agent_kernel_reinforce"]


def run_agent(problem: str, budget: int, episodes: int, *options: str) -> dict:
    return run_record(problem, "reset", [*AGENT, *options], budget=budget, episodes=episodes, seed=1)


def random_function(rng, n=60, dimension=2, outputs=1, width=0.2) -> KernelFunction:
    f = KernelFunction(dimension, outputs, width, tolerance=0.0)
    f.add(rng.random((n, dimension)), rng.normal(size=(n, outputs)))
    return f


@pytest.mark.parametrize("variant", ["functional", "naive"])
@pytest.mark.parametrize("mode", ["batch", "online"])
def test_smoke_a_tiny_budget_run_is_scored(variant, mode):
    """On the two-state MDP every episode runs the horizon: a reset and 100 steps, and a checkpoint
    costs 10 of them. Batch: a checkpoint, a step of 4 episodes, a checkpoint, a step, the third
    checkpoint skipped (172 samples left), and a batch cut short by the budget. Online (a step is one
    episode): a checkpoint, 5 episodes, a checkpoint, and episodes until the budget ends one."""
    episode = 1 + 100
    checkpoint = 10 * episode
    every, between = ("1", 4 * episode) if mode == "batch" else ("5", 5 * episode)
    record = run_agent(
        "kakade-two-state-v1",
        3000,
        20,
        "--variant",
        variant,
        "--mode",
        mode,
        "--episodes-per-step",
        "4",
        "--checkpoint-every",
        every,
    )
    assert record["status"] == "complete" and record["samples_used"] == 3000
    assert record["budget_refusals"] == 0, "it stops before the server refuses a call"
    assert [c["samples_used"] for c in record["checkpoints"]] == [checkpoint, 2 * checkpoint + between]
    assert record["counts"]["checkpoint"] == 2 * checkpoint and 0 <= record["score"] <= 18


def test_smoke_mountain_car_with_the_prior_and_the_sparse_projection():
    record = run_agent(
        "mountain-car-thesis-v1",
        3000,
        3,
        "--actions",
        "0,2",
        "--prior",
        "0,20",
        "--width",
        "0.03",
        "--episodes-per-step",
        "4",
        "--basis-size",
        "100",
        "--gradient-steps",
        "2",
    )
    assert record["status"] == "complete" and record["samples_used"] <= 3000 and -1 <= record["score"] <= 1


def test_bad_settings_name_their_cause():
    result = run_process("kakade-two-state-v1", "reset", [*AGENT, "--variant", "naive", "--basis-size", "10"])
    assert result.returncode != 0 and "naive variant keeps every centre" in result.stderr
    result = run_process("kakade-two-state-v1", "reset", [*AGENT, "--actions", "0,7"])
    assert result.returncode != 0 and "--actions needs at least two distinct ids" in result.stderr


@pytest.mark.parametrize("actions", [2, 3])
def test_the_functional_gradient_of_log_pi_matches_finite_differences(actions):
    """<grad_f log pi(a | o), k(z, .) e_b> = g_b k(o, z) (4.5, 4.6): perturb f by eps k(z, .) in
    function b and difference log pi(a | o)."""
    rng = np.random.default_rng(3)
    outputs = 1 if actions == 2 else actions
    f = random_function(rng, outputs=outputs)
    o, z = rng.random((1, 2)), rng.random((1, 2))
    eps = 1e-6
    for a in range(actions):
        g = score(f(o), np.array([a]), actions)[0]
        for b in range(outputs):
            log_pi = []
            for sign in (1, -1):
                bump = np.zeros((1, outputs))
                bump[0, b] = sign * eps
                perturbed = f(o) + kernel_matrix(o, z, f.width) @ bump
                log_pi.append(np.log(probabilities(perturbed, actions)[0, a]))
            numeric = (log_pi[0] - log_pi[1]) / (2 * eps)
            assert numeric == pytest.approx(g[b] * kernel_matrix(o, z, f.width)[0, 0], rel=1e-6, abs=1e-9)
    if actions == 2:  # the thesis's form of (4.5): -sign(a)(1 - pi(a | o)), sign(first) = +1 here
        pi = probabilities(f(o), 2)[0]
        assert score(f(o), np.array([0]), 2)[0, 0] == pytest.approx(-(1 - pi[0]))
        assert score(f(o), np.array([1]), 2)[0, 0] == pytest.approx(+(1 - pi[1]))


@pytest.mark.parametrize("dimension, width, signs", [(2, 0.05, "mixed"), (3, 0.1, "mixed"), (2, 0.05, "positive")])
def test_the_kd_tree_is_within_its_bound_of_brute_force(dimension, width, signs):
    """|f_tree - f| <= sum over settled nodes of (k_max - k_min) / 2 * sum |c| <= tolerance * sum |c|.
    With coefficients of one sign nothing cancels, so the midpoint rule is what keeps the bound."""
    rng = np.random.default_rng(4)
    centres = rng.random((5000, dimension)) ** 2  # clustered towards a corner, like visited states
    coefficients = rng.normal(size=(5000, 2))
    if signs == "positive":
        coefficients = np.abs(coefficients)
    queries = rng.random((300, dimension))
    exact = kernel_matrix(queries, centres, width) @ coefficients
    tree = KernelTree(centres, coefficients, width)
    tolerance = 1e-3
    values, bound = tree(queries, tolerance)
    assert np.all(np.abs(values - exact) <= bound + 1e-12)
    assert np.all(bound <= tolerance * np.abs(coefficients).sum(axis=0) + 1e-12)
    assert bound.max() > 0, "the tree settled some nodes by their average instead of summing them"
    exact_again, zero = tree(queries, 0.0)
    np.testing.assert_allclose(exact_again, exact, atol=1e-10)
    assert np.all(zero == 0)


def test_tikhonov_shrinkage_is_a_gradient_step_on_the_regularised_objective():
    """The functional gradient of -lambda/2 <f, f> is -lambda f (4.7, reproducing property): a
    finite difference of <f, f> = c' K c along k(z, .) gives f(z); and the agent's step,
    shrink then add, equals f + alpha (-lambda f + g) everywhere."""
    rng = np.random.default_rng(5)
    f = random_function(rng)
    lam, alpha, eps = 0.3, 0.5, 1e-6
    z = rng.random((1, 2))

    def penalty(extra: float) -> float:
        centres = np.vstack([f.centres, z])
        c = np.vstack([f.coefficients, [[extra]]])
        return float(-lam / 2 * (c.T @ kernel_matrix(centres, centres, f.width) @ c)[0, 0])

    numeric = (penalty(eps) - penalty(-eps)) / (2 * eps)
    assert numeric == pytest.approx(-lam * f(z)[0, 0], rel=1e-6)

    points, gradient = rng.random((20, 2)), rng.normal(size=(20, 1))
    test_points = rng.random((50, 2))
    expected = f(test_points) + alpha * (-lam * f(test_points) + kernel_matrix(test_points, points, f.width) @ gradient)
    f.shrink(1 - alpha * lam)
    indices = f.add(points, np.zeros_like(gradient))
    move(f, Settings(step_size=alpha, regularisation=lam), indices, gradient)
    np.testing.assert_allclose(f(test_points), expected, atol=1e-12)


def test_the_naive_step_is_the_functional_step_multiplied_by_the_kernel_matrix():
    """4.3.1, footnote 2: the coefficient gradient of every centre j is sum_i g_i k(o_i, x_j)."""
    rng = np.random.default_rng(6)
    f = random_function(rng)
    before, centres = f.coefficients.copy(), f.centres.copy()
    points, gradient = rng.random((20, 2)), rng.normal(size=(20, 1))
    indices = f.add(points, np.zeros_like(gradient))
    move(f, Settings(variant="naive", step_size=0.5), indices, gradient)
    everything = np.vstack([centres, points])
    expected = (
        np.vstack([before, np.zeros_like(gradient)]) + 0.5 * kernel_matrix(everything, points, f.width) @ gradient
    )
    np.testing.assert_allclose(f.coefficients * f.scale, expected, atol=1e-12)


def test_the_sparse_projection_is_exact_when_the_centres_are_in_the_basis():
    rng = np.random.default_rng(7)
    basis = np.stack(np.meshgrid(np.linspace(0, 1, 8), np.linspace(0, 1, 8)), -1).reshape(-1, 2)
    f = KernelFunction(2, 1, 0.1, tolerance=0.0)
    f.add(basis, rng.normal(size=(64, 1)))
    f.add(basis[rng.choice(64, 30)], rng.normal(size=(30, 1)))  # a new gradient on points of the basis
    test_points = rng.random((200, 2))
    before = f(test_points)
    f.project_onto(basis)
    assert len(f) == 64
    np.testing.assert_allclose(f(test_points), before, atol=1e-8)
    # Without one basis point the projection is no longer exact, but still interpolates f on the basis.
    g = KernelFunction(2, 1, 0.1, tolerance=0.0)
    g.add(basis, rng.normal(size=(64, 1)))
    target, left_out = g(basis[1:]), g(basis[:1])
    g.project_onto(basis[1:])
    np.testing.assert_allclose(g(basis[1:]), target, atol=1e-6)
    assert np.abs(g(basis[:1]) - left_out).max() > 1e-3


STAY_IN_STATE_0 = (1 - 0.9**100) / (1 - 0.9)  # 9.99973: never switching to the better state


@pytest.mark.parametrize("variant", ["functional", "naive"])
def test_on_the_two_state_mdp_the_functional_variant_beats_the_naive_one(variant):
    """Fixed seeds, the two-state-reset track's 20,000 samples, the same step size for both.
    Uniform actions score 7.2 (leaderboard/tracks/full.toml), the optimum is 17.9995. The naive step
    is the functional one times K, whose row sums count the centres at a state: it grows with
    every episode, and the policy locks into its first habit, staying in state 0 (seeds 1-3 all
    did; the functional variant scored 17.58, 17.46 and 17.19)."""
    record = run_agent(
        "kakade-two-state-v1", 20000, 100, "--episodes-per-step", "10", "--width", "0.5", "--variant", variant
    )
    if variant == "functional":
        assert record["score"] > 17 and record["ci95"][0] > STAY_IN_STATE_0 + 5
    else:
        assert record["score"] == pytest.approx(STAY_IN_STATE_0, abs=1e-3)

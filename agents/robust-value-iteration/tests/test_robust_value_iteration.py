"""agents/robust-value-iteration: robust value iteration (thesis Algorithm 13), its inner problems against
generic convex solvers, and the agent against a live server on robust-path-planning-v1. That a
one-point set gives plain value iteration needs agents/value-iteration too: tests/test_agent_references.py."""

import json
import math
import sys

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

import rlbench
from rlbench_agent_robust_value_iteration.robust_value_iteration import (
    Settings,
    robust_value_iteration,
    uncertainty_set,
)
from rlbench_agent_shared.robust_planning import (
    KL_DIRECTIONS,
    Model,
    backward_induction,
    energy_worst_case,
    interval_worst_case,
    kl_set,
    kl_worst_case,
    nominal_set,
)
from rlbench_server.testing import run_process, serve_command

AGENT = [sys.executable, "-m", "rlbench_agent_robust_value_iteration"]


def explicit(problem: str):
    with rlbench.spawn(serve_command(problem), access="explicit") as session:
        tables = session.tables()
        return tables, Model.from_tables(tables), session.discount, session.horizon


@pytest.fixture(scope="module")
def path_problem():
    return explicit("robust-path-planning-v1")


# ---- the inner problems ---------------------------------------------------------------------


def random_rows(seed: int, count: int, most: int = 10):
    """Rows of 2..most entries padded to `most`: values, a nominal row with some zeros, and a mask."""
    rng = np.random.default_rng(seed)
    values, nominal, mask = rng.normal(size=(count, most)), np.zeros((count, most)), np.zeros((count, most), bool)
    for row in range(count):
        size = rng.integers(2, most + 1)
        mask[row, :size] = True
        nominal[row, :size] = rng.dirichlet(np.full(size, 0.7))
        nominal[row, :size][rng.random(size) < 0.2] = 0.0  # zero nominal probabilities, still listed
        if nominal[row].sum() == 0:
            nominal[row, 0] = 1.0
        nominal[row] /= nominal[row].sum()
    return values, nominal, mask


def test_the_interval_inner_step_equals_linprog():
    values, nominal, mask = random_rows(0, 300)
    rng = np.random.default_rng(1)
    low = np.where(mask, np.clip(nominal - rng.uniform(0, 0.3, nominal.shape), 0, 1), 0.0)
    high = np.where(mask, np.clip(nominal + rng.uniform(0, 0.3, nominal.shape), 0, 1), 0.0)
    value, p = interval_worst_case(values, low, high)
    for row in range(len(values)):
        k = mask[row]
        lp = linprog(
            values[row, k], A_eq=np.ones((1, k.sum())), b_eq=[1.0], bounds=list(zip(low[row, k], high[row, k]))
        )
        assert lp.status == 0 and value[row] == pytest.approx(lp.fun, abs=1e-9)
    # the worst case is inside the set (padding untouched) and attains the value
    assert np.all(p >= low - 1e-12) and np.all(p <= high + 1e-12) and np.allclose(p.sum(axis=1), 1, atol=1e-12)
    assert np.allclose((p * values).sum(axis=1), value, atol=1e-12) and np.all(p[~mask] == 0)


def divergence(p, q, direction):
    """KL(q || p) or KL(p || q) in nats, 0 log 0 = 0."""
    a, b = (q, p) if direction == "nominal_to_model" else (p, q)
    terms = np.where(a > 0, a * np.log(np.where(a > 0, a, 1.0) / np.where(b > 0, b, 1e-300)), 0.0)
    return terms.sum(axis=-1)


def slsqp_primal(values, nominal, allowed, radius, direction) -> float:
    """min_p E_p[values] over the KL ball, as a generic convex program on the simplex (SLSQP), from a few starts:
    the best of the feasible answers (SLSQP sometimes stops outside the ball, or flags a converged line search)."""
    usable = allowed & ((nominal > 0) if direction == "model_to_nominal" else True)
    v, q = values[usable], nominal[usable]
    bounds = [(1e-12 if qi > 0 else 0.0, 1.0) for qi in q]
    found = []
    for mix in (0.0, 0.5, 0.9):
        start = (1 - mix) * q + mix / len(q)
        result = minimize(
            lambda p: p @ v,
            start,
            jac=lambda p: v,
            method="SLSQP",
            bounds=bounds,
            constraints=[
                {"type": "eq", "fun": lambda p: p.sum() - 1},
                {"type": "ineq", "fun": lambda p: radius - divergence(p, q, direction)},
            ],
            options={"ftol": 1e-12, "maxiter": 1000},
        )
        if divergence(result.x, q, direction) <= radius + 1e-9 and abs(result.x.sum() - 1) < 1e-9:
            found.append(float(result.fun))
    assert found, "SLSQP found no feasible point"
    return min(found)


@pytest.mark.parametrize("direction", KL_DIRECTIONS)
def test_the_kl_dual_equals_the_primal_convex_program(direction):
    values, nominal, mask = random_rows(2, 40, most=7)
    radius = np.exp(np.random.default_rng(3).uniform(np.log(1e-3), np.log(2.0), len(values)))
    value, p = kl_worst_case(np.where(mask, values, 0.0), nominal, radius, direction, mask)
    for row in range(len(values)):
        assert value[row] == pytest.approx(
            slsqp_primal(values[row], nominal[row], mask[row], radius[row], direction), abs=1e-8
        )
    # the worst case is a distribution inside the ball, on the allowed entries, and attains the value
    assert np.all(p >= 0) and np.allclose(p.sum(axis=1), 1, atol=1e-12) and np.all(p[~mask] == 0)
    assert np.all(divergence(p, nominal, direction) <= radius + 1e-9)
    assert np.allclose((p * np.where(mask, values, 0.0)).sum(axis=1), value, atol=1e-12)
    if direction == "model_to_nominal":
        assert np.all(p[nominal == 0] == 0)


@pytest.mark.parametrize("direction", KL_DIRECTIONS)
def test_the_kl_ball_at_radius_zero_is_the_nominal_and_at_a_huge_radius_the_minimum(direction):
    values, nominal, mask = random_rows(4, 50)
    values = np.where(mask, values, 0.0)
    value, p = kl_worst_case(values, nominal, np.zeros(len(values)), direction, mask)
    assert np.array_equal(p, nominal) and np.allclose(value, (nominal * values).sum(axis=1), atol=1e-15)
    candidates = mask if direction == "nominal_to_model" else nominal > 0
    value, p = kl_worst_case(values, nominal, np.full(len(values), 1e6), direction, mask)
    assert np.allclose(value, np.where(candidates, values, np.inf).min(axis=1), atol=1e-12)
    constant, _ = kl_worst_case(np.full((1, 3), 2.5), np.array([[0.2, 0.3, 0.5]]), np.array([0.7]), direction)
    assert constant.tolist() == [2.5]


def test_kl_from_a_point_mass_moves_exactly_one_minus_e_to_the_minus_epsilon():
    """KL(q || p) ignores mass where q = 0: from a certain next state the disturber moves 1 - e^-eps
    to a worse one. KL(p || q) cannot leave q's support at all."""
    for epsilon in (0.01, 0.5, 3.0):
        value, p = kl_worst_case(
            np.array([[1.0, 0.0]]),
            np.array([[1.0, 0.0]]),
            np.array([epsilon]),
            "nominal_to_model",
            np.array([[True, True]]),
        )
        assert p[0] == pytest.approx([math.exp(-epsilon), 1 - math.exp(-epsilon)], abs=1e-15)
        assert value[0] == pytest.approx(math.exp(-epsilon), abs=1e-15)
        value, p = kl_worst_case(
            np.array([[1.0, 0.0]]),
            np.array([[1.0, 0.0]]),
            np.array([epsilon]),
            "model_to_nominal",
            np.array([[True, True]]),
        )
        assert p[0].tolist() == [1.0, 0.0] and value[0] == 1.0


def test_kl_p_to_q_reaches_the_minimum_once_the_radius_covers_conditioning_on_it():
    """q = (1/2, 1/2), values (0, 1): p = (1, 0) has KL(p || q) = log 2, so from that radius on the value is 0."""
    half = np.array([[0.5, 0.5]])
    for epsilon, expected in ((math.log(2), 0.0), (1.0, 0.0)):
        value, p = kl_worst_case(np.array([[0.0, 1.0]]), half, np.array([epsilon]), "model_to_nominal")
        assert value[0] == expected and p[0].tolist() == [1.0, 0.0]
    value, p = kl_worst_case(np.array([[0.0, 1.0]]), half, np.array([0.3]), "model_to_nominal")
    assert 0 < value[0] < 0.5 and divergence(p[0], half[0], "model_to_nominal") == pytest.approx(0.3, abs=1e-12)


def test_the_h_infinity_backup_pays_the_energy_of_each_transition():
    """(9.4) on the whole simplex: min_j v_j + lambda S_j; inside an interval set, the LP with costs v + lambda S."""
    values, nominal, mask = random_rows(5, 40)
    energy = np.where(mask, 1 - nominal / nominal.max(axis=1, keepdims=True), 0.0)

    def simplex(shifted):
        return interval_worst_case(shifted, np.zeros_like(shifted), mask.astype(float))

    for coefficient in (0.0, 0.7, 1e6):
        value, p = energy_worst_case(values, energy, coefficient, simplex)
        assert np.allclose(value, np.where(mask, values + coefficient * energy, np.inf).min(axis=1), atol=1e-12)
    # a huge energy price leaves the disturber the nominal model's most likely next states only
    most_likely = mask & (energy == 0)
    assert np.allclose(
        energy_worst_case(values, energy, 1e6, simplex)[0], np.where(most_likely, values, np.inf).min(axis=1)
    )
    rng = np.random.default_rng(6)
    low = np.where(mask, np.clip(nominal - rng.uniform(0, 0.2, nominal.shape), 0, 1), 0.0)
    high = np.where(mask, np.clip(nominal + rng.uniform(0, 0.2, nominal.shape), 0, 1), 0.0)
    value, _ = energy_worst_case(values, energy, 0.7, lambda shifted: interval_worst_case(shifted, low, high))
    for row in range(len(values)):
        k = mask[row]
        lp = linprog(
            values[row, k] + 0.7 * energy[row, k],
            A_eq=np.ones((1, k.sum())),
            b_eq=[1.0],
            bounds=list(zip(low[row, k], high[row, k])),
        )
        assert value[row] == pytest.approx(lp.fun, abs=1e-9)


# ---- robust value iteration on robust-path-planning-v1 ------------------------------------------


def test_the_robust_value_is_a_guarantee_and_never_above_the_nominal(path_problem):
    tables, model, discount, horizon = path_problem
    worst, nominal = uncertainty_set(model, tables, Settings()), nominal_set(model)
    robust_policy, robust = backward_induction(model, worst, discount, horizon)
    nominal_policy, plain = backward_induction(model, nominal, discount, horizon)
    assert np.all(robust <= plain + 1e-9)

    def value(policy, chosen):
        return backward_induction(model, chosen, discount, horizon, policy=policy)[1]

    # the robust policy's worst case over the set is its planned value; it beats the nominal policy's worst case,
    # and loses to the nominal policy on the nominal model
    assert np.allclose(value(robust_policy, worst), robust, atol=1e-9)
    assert np.all(value(nominal_policy, worst) <= robust + 1e-9)
    assert np.all(value(robust_policy, nominal) <= plain + 1e-9)
    start = model.start
    assert start @ robust == pytest.approx(-21.027591, abs=1e-6)
    assert start @ plain == pytest.approx(-11.888888, abs=1e-6)
    assert start @ value(nominal_policy, worst) == pytest.approx(-50.090676, abs=1e-6)
    assert start @ value(robust_policy, nominal) == pytest.approx(-12.048678, abs=1e-6)


def test_minimax_lets_the_robot_walk_to_the_goal_and_collides_there(path_problem):
    """On the whole simplex the obstacle can always reach the robot; it waits for the end of the shortest
    path (5 straight moves and 4 diagonals) and collides at the goal: -(5 + 4 sqrt 2) - 20."""
    tables, model, discount, horizon = path_problem
    _, value = backward_induction(model, uncertainty_set(model, tables, Settings(minimax=True)), discount, horizon)
    assert model.start @ value == pytest.approx(-(25 + 4 * math.sqrt(2)), abs=1e-9)


# ---- small MDPs: ordering in the radius and the disturber, the infinite-horizon fixed point --------


def test_the_value_falls_as_the_ball_grows_and_an_optimistic_disturber_lifts_it():
    rng = np.random.default_rng(7)
    S, A, K = 12, 3, 4
    rows = S * A
    model = Model(
        reward=rng.normal(size=(S, A)),
        continues=np.ones(S),
        start=np.full(S, 1 / S),
        next_state=np.argsort(rng.random((rows, S)), axis=1)[:, :K],
        nominal=rng.dirichlet(np.ones(K), rows),
        listed=np.ones((rows, K), bool),
        entry=np.arange(rows * K).reshape(rows, K),
    )
    _, plain = backward_induction(model, nominal_set(model), 0.9, 30)
    for direction in KL_DIRECTIONS:
        previous = plain
        for radius in (0.01, 0.1, 1.0):
            ball = kl_set(model, np.full(rows, radius), direction)
            _, robust = backward_induction(model, ball, 0.9, 30)
            _, optimistic = backward_induction(model, ball, 0.9, 30, disturber="max")
            assert np.all(robust <= previous + 1e-9) and np.all(optimistic >= plain - 1e-9)
            previous = robust
        assert np.all(previous < plain - 1e-3)


def test_infinite_horizon_kl_on_the_two_state_mdp_has_a_closed_form():
    """Kakade's MDP is deterministic; a KL(N||P) ball of radius eps lets the disturber send delta = 1 - e^-eps
    of each transition to the worse state 0. With switch-then-stay: V1 = 2 + g((1-delta) V1 + delta V0),
    V0 = g((1-delta) V1 + delta V0)."""
    tables, model, discount, _ = explicit("kakade-two-state-v1")
    for epsilon in (0.0, 0.1):
        ball = uncertainty_set(model, tables, Settings(kl=epsilon))
        policy, value, _ = robust_value_iteration(model, ball, discount, 1e-13)
        delta = 1 - math.exp(-epsilon)
        system = np.array(
            [[1 - discount * delta, -discount * (1 - delta)], [-discount * delta, 1 - discount * (1 - delta)]]
        )
        assert policy.tolist() == [[1, 0]] and np.allclose(value, np.linalg.solve(system, [0.0, 2.0]), atol=1e-10)
    assert np.allclose(robust_value_iteration(model, nominal_set(model), discount, 1e-13)[1], [18.0, 20.0])


# ---- bad input and the live server ----------------------------------------------------------------


def test_bad_settings_and_unfit_problems_exit_naming_the_cause(path_problem):
    tables, model, discount, _ = explicit("kakade-two-state-v1")
    with pytest.raises(SystemExit, match="no uncertainty set"):
        uncertainty_set(model, tables, Settings())
    with pytest.raises(SystemExit, match="--kl needs a finite radius"):
        uncertainty_set(model, tables, Settings(kl=-0.1))
    with pytest.raises(SystemExit, match="--disturber min"):
        uncertainty_set(model, tables, Settings(kl=0.1, energy=1.0, disturber="max"))
    path_tables, path_model, path_discount, _ = path_problem
    with pytest.raises(SystemExit, match="discount below 1"):
        robust_value_iteration(path_model, nominal_set(path_model), path_discount, 1e-9)
    with pytest.raises(SystemExit, match="not fully observed"):
        explicit("mccallum-maze-v1")


def test_the_server_scores_the_robust_policy_on_the_nominal_model():
    """The robust policy's exact value under the nominal lazy walk is -12.0487 (its worst case -21.0276):
    the server's 1000 episodes must agree."""
    result = run_process(
        "robust-path-planning-v1", "explicit", [*AGENT, "--plan", "robust"], 120, episodes=1000, seed=0, json=True
    )
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert record["status"] == "complete" and record["episodes"] == 1000
    assert record["ci95"][0] < -12.048678 < record["ci95"][1]
    assert "robust policy: worst-case value -21.027591, nominal value -12.048678" in result.stderr

"""The cost of robustness (thesis 9.4, 9.4.1): robust value iteration against plain value iteration.

The thesis claims robust value iteration with KL sets costs "constantly more work than standard
value-iteration", and that interval (variation) sets reduce the inner problem to something
simple. This script times H = 20 backups of each on the same random MDPs of growing size
(A = 4 actions, 10 random next states per row, Dirichlet(1) nominal rows, fixed seeds):

- plain: value iteration on the nominal model (the same padded rows, E_q[V]);
- interval: robust, low/high = nominal -+ 0.05 (an epsilon-close-in-variation set, Def. 9.3.1);
- KL(N||P) and KL(P||N): robust, radius 0.1 on every row.

Each time is the best of 3 runs. It also counts how many times the KL search evaluates the
dual's O(K) divergence per row and backup (the machine-independent constant), and times the
generic convex solvers the tests check against (scipy's linprog and SLSQP, one row at a time).

    python -m rlbench_agent_robust_value_iteration.cost_of_robustness
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linprog, minimize

from rlbench_agent_shared import robust_planning as rvi

SIZES = (50, 100, 200, 400, 800, 1600, 3200, 6400)
ACTIONS, BRANCHING, HORIZON, DISCOUNT = 4, 10, 20, 0.95
VARIATION, RADIUS = 0.05, 0.1
REPEATS = 3
GENERIC_ROWS = 100


def random_mdp(states: int, seed: int) -> rvi.Model:
    """A random MDP in the agent's padded layout: each row reaches 10 distinct random states."""
    rng = np.random.default_rng(seed)
    rows = states * ACTIONS
    next_state = np.argsort(rng.random((rows, states)), axis=1)[:, :BRANCHING]
    nominal = rng.dirichlet(np.ones(BRANCHING), size=rows)
    listed = np.ones((rows, BRANCHING), dtype=bool)
    return rvi.Model(
        reward=rng.random((states, ACTIONS)),
        continues=np.ones(states),
        start=np.full(states, 1 / states),
        next_state=next_state,
        nominal=nominal,
        listed=listed,
        entry=np.arange(rows * BRANCHING).reshape(rows, -1),
    )


def the_sets(model: rvi.Model) -> dict[str, rvi.UncertaintySet]:
    rows = len(model.nominal)
    low, high = np.clip(model.nominal - VARIATION, 0, 1), np.clip(model.nominal + VARIATION, 0, 1)
    return {
        "plain": rvi.nominal_set(model),
        "interval": rvi.UncertaintySet("interval", model.nominal, model.listed, low=low, high=high),
        "KL(N||P)": rvi.kl_set(model, np.full(rows, RADIUS), "nominal_to_model"),
        "KL(P||N)": rvi.kl_set(model, np.full(rows, RADIUS), "model_to_nominal"),
    }


def best_time(model: rvi.Model, chosen: rvi.UncertaintySet) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        rvi.backward_induction(model, chosen, DISCOUNT, HORIZON)
        times.append(time.perf_counter() - start)
    return min(times)


def divergence_evaluations(model: rvi.Model, chosen: rvi.UncertaintySet) -> float:
    """Rows x evaluations of the dual's divergence in one backup at the planned values, per row."""
    _, value = rvi.backward_induction(model, chosen, DISCOUNT, HORIZON)
    counted, original = [0], rvi._tilted

    def counting(u, *rest):
        counted[0] += len(u)
        return original(u, *rest)

    rvi._tilted = counting
    try:
        rvi.backup(model, chosen, DISCOUNT * value, np.arange(len(model.nominal)))
    finally:
        rvi._tilted = original
    return counted[0] / len(model.nominal)


def generic_seconds_per_row(model: rvi.Model, sets: dict) -> dict[str, float]:
    """One backup's inner problems solved row by row with linprog (interval) and SLSQP (KL(N||P))."""
    values = np.random.default_rng(1).random(len(model.reward))[model.next_state[:GENERIC_ROWS]]
    interval = sets["interval"]
    start = time.perf_counter()
    for row in range(GENERIC_ROWS):
        linprog(
            values[row],
            A_eq=np.ones((1, BRANCHING)),
            b_eq=[1.0],
            bounds=list(zip(interval.low[row], interval.high[row])),
        )
    lp = (time.perf_counter() - start) / GENERIC_ROWS
    start = time.perf_counter()
    for row in range(GENERIC_ROWS):
        q = model.nominal[row]
        minimize(
            lambda p, v=values[row]: p @ v,
            q,
            method="SLSQP",
            bounds=[(1e-12, 1)] * BRANCHING,
            constraints=[
                {"type": "eq", "fun": lambda p: p.sum() - 1},
                {"type": "ineq", "fun": lambda p, q=q: RADIUS - q @ np.log(q / p)},
            ],
        )
    slsqp = (time.perf_counter() - start) / GENERIC_ROWS
    return {"linprog": lp, "SLSQP": slsqp}


def main() -> None:
    names = ("plain", "interval", "KL(N||P)", "KL(P||N)")
    print(
        f"H = {HORIZON} backups, A = {ACTIONS}, {BRANCHING} next states per row, gamma = {DISCOUNT}; microseconds "
        f"per (s, a) row and backup (best of {REPEATS} runs), and the ratio to plain value iteration\n"
    )
    print(
        "| states | " + " | ".join(names) + " | interval / plain | KL(N||P) / plain | KL(P||N) / plain "
        "| divergence evaluations per row, KL(N||P) / KL(P||N) |"
    )
    print("|---" * 9 + "|")
    for seed, states in enumerate(SIZES):
        model = random_mdp(states, seed)
        sets = the_sets(model)
        seconds = {name: best_time(model, sets[name]) for name in names}
        evaluations = [divergence_evaluations(model, sets[name]) for name in ("KL(N||P)", "KL(P||N)")]
        per_row = 1e6 / HORIZON / len(model.nominal)
        print(
            f"| {states} | "
            + " | ".join(f"{seconds[name] * per_row:.2f}" for name in names)
            + " | "
            + " | ".join(f"{seconds[name] / seconds['plain']:.1f}" for name in names[1:])
            + f" | {evaluations[0]:.1f} / {evaluations[1]:.1f} |"
        )
    generic = generic_seconds_per_row(model, sets)  # on the largest MDP, the loop's last
    plain_per_row = seconds["plain"] / HORIZON / len(model.nominal)
    print(
        f"\nGeneric solvers, one row at a time ({GENERIC_ROWS} rows of the {SIZES[-1]}-state MDP): linprog "
        f"{generic['linprog'] * 1e3:.2f} ms per row, SLSQP {generic['SLSQP'] * 1e3:.2f} ms per row; plain value "
        f"iteration {plain_per_row * 1e6:.3f} us per row (ratios {generic['linprog'] / plain_per_row:.0f} and "
        f"{generic['SLSQP'] / plain_per_row:.0f})."
    )


if __name__ == "__main__":
    main()

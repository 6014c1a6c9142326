"""Thesis section 7.7.1, the maze table: total steps to the goal summed over the start cells,
for PSDP with a uniform baseline mu and for Iterated PSDP, next to the thesis's figures.

The measured figures are the server's: it scores the policy the agent returns over 10,000
evaluation episodes from uniformly random start cells, and the total is minus the mean return
times the number of start cells (with its 95% interval). Next to them, the exact total computed
from the tables checks them.

    make reproduce-psdp
    python -m rlbench_agent_psdp.maze_table --sweep mccallum-maze-v1

`--sweep` shows how a maze's totals depend on what the thesis leaves open: the horizon T and
which action wins a tie. `--ties` counts the totals over 200 runs that break ties at random.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import numpy as np

import rlbench
from rlbench_agent_psdp.psdp import iterated_psdp, psdp, uniform_baseline
from rlbench_agent_shared.explicit_pomdp import Model, policy_values

MAZES = {"hallway-maze-v1": (21, 21), "mccallum-maze-v1": (55, 48), "sutton-maze-v1": (412, 412)}
SERVER = [sys.executable, "-m", "rlbench_server", "serve"]
EPISODES = 10000


def server_total(maze: str, baseline: str, start_cells: int) -> tuple[float, float]:
    """The server's total over the start cells for the psdp agent's policy, and the half-width of its 95% interval."""
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        maze,
        "--access",
        "explicit",
        "--episodes",
        str(EPISODES),
        "--seed",
        "0",
        "--json",
        "--",
        sys.executable,
        "-m",
        "rlbench_agent_psdp",
        "--baseline",
        baseline,
    ]
    record = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    return -record["score"] * start_cells, (record["ci95"][1] - record["ci95"][0]) / 2 * start_cells


SWEEP_HORIZONS = (8, 10, 12, 15, 20, 30, 50, 100, 200)


def sweep(maze: str) -> None:
    with rlbench.spawn([*SERVER, maze], access="explicit") as session:
        model, discount = Model.from_tables(session.tables()), session.discount
    cells = np.flatnonzero(model.start)
    print(f"{maze}: total steps within T (uniform mu / iterated), by horizon T and tie-breaking")
    print(f"{'T':>4} {'lowest index':>14} {'highest index':>14}")
    for horizon in SWEEP_HORIZONS:
        row = []
        for ties in ("lowest", "highest"):
            uniform, _ = psdp(model, uniform_baseline(model, horizon), discount, ties)
            iterated, _, _ = iterated_psdp(model, discount, horizon, 100, ties)
            totals = [-policy_values(model, policy, discount)[cells].sum() for policy in (uniform, iterated)]
            row.append(f"{totals[0]:.0f} / {totals[1]:.0f}")
        print(f"{horizon:>4} {row[0]:>14} {row[1]:>14}")


def random_tie_totals(
    model: Model, discount: float, horizon: int, runs: int = 200
) -> tuple[Counter[int], Counter[int]]:
    """How often each total comes up, for PSDP (uniform mu) and Iterated PSDP, over `runs` tie-breaking seeds."""
    cells = np.flatnonzero(model.start)
    uniform: Counter[int] = Counter()
    iterated: Counter[int] = Counter()
    for seed in range(runs):
        policy, _ = psdp(model, uniform_baseline(model, horizon), discount, np.random.default_rng(seed))
        uniform[round(-policy_values(model, policy, discount)[cells].sum())] += 1
        policy, _, _ = iterated_psdp(model, discount, horizon, 100, np.random.default_rng(seed))
        iterated[round(-policy_values(model, policy, discount)[cells].sum())] += 1
    return uniform, iterated


def ties(maze: str) -> None:
    with rlbench.spawn([*SERVER, maze], access="explicit") as session:
        model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
    for name, counts in zip(("mu uniform", "mu iterated"), random_tie_totals(model, discount, horizon)):
        print(
            f"{maze}, {name}, T = {horizon}, random ties, total: runs  "
            + "  ".join(f"{total}: {runs}" for total, runs in sorted(counts.items()))
        )


def main() -> None:
    print(
        "| maze | start cells | thesis, mu uniform | thesis, mu iterated | server, mu uniform | server, mu iterated "
        "| exact from the tables |"
    )
    print("|---|---|---|---|---|---|---|")
    for maze, thesis in MAZES.items():
        with rlbench.spawn([*SERVER, maze], access="explicit") as session:
            model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
        cells = np.flatnonzero(model.start)
        uniform, _ = psdp(model, uniform_baseline(model, horizon), discount)
        iterated, _, _ = iterated_psdp(model, discount, horizon, 100)
        exact = [-policy_values(model, policy, discount)[cells].sum() for policy in (uniform, iterated)]
        measured = [
            f"{total:.1f} ± {half:.1f}"
            for total, half in (server_total(maze, baseline, len(cells)) for baseline in ("uniform", "iterated"))
        ]
        print(
            f"| {maze} | {len(cells)} | {thesis[0]} | {thesis[1]} | {measured[0]} | {measured[1]} "
            f"| {exact[0]:.0f} / {exact[1]:.0f} |"
        )
    print(f"\nServer figures: {EPISODES} evaluation episodes each, fresh secret seeds, ± the 95% interval.")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--sweep":
        sweep(sys.argv[2])
    elif len(sys.argv) == 3 and sys.argv[1] == "--ties":
        ties(sys.argv[2])
    else:
        main()

"""Thesis section 7.7.1, the maze table: total steps to the goal summed over the start cells,
for PSDP with a uniform baseline mu and for Iterated PSDP.

The totals are exact: the tables come from a problem server over the protocol, and the
policy's value is computed from them for every start cell. Next to them, the server's own
score of the same policy over 1,000 evaluation episodes (minus the mean steps to the goal,
times the number of start cells) checks them independently.

    python agents/psdp/maze_table.py        (with the repository's venv active)
    python agents/psdp/maze_table.py --sweep mccallum-maze-v1

`--sweep` shows how a maze's totals depend on what the thesis leaves open: the horizon T and
which action wins a tie.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

import rlbench
from psdp import Model, iterated_psdp, psdp, uniform_baseline

HERE = Path(__file__).resolve().parent
MAZES = {"hallway-maze-v1": (21, 21), "mccallum-maze-v1": (55, 48), "sutton-maze-v1": (412, 412)}
SERVER = [sys.executable, "-m", "rlbench_server", "serve"]
EPISODES = 1000


def policy_values(model: Model, policy: np.ndarray, discount: float) -> np.ndarray:
    """V_0(s) of the non-stationary policy pi[t, o]."""
    value = np.zeros(len(model.start))
    for t in reversed(range(len(policy))):
        q = model.reward + discount * model.transition @ (model.continues * value)
        value = np.einsum("so,so->s", model.observation, q[:, policy[t]])
    return value


def server_total(maze: str, baseline: str, start_cells: int) -> float:
    command = [sys.executable, "-m", "rlbench_server", "run", "--problem", maze, "--access", "explicit",
               "--episodes", str(EPISODES), "--seed", "0", "--eval-secret", "ab" * 32, "--json", "--",
               sys.executable, str(HERE / "psdp.py"), "--baseline", baseline]
    record = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    return -record["score"] * start_cells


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


def main() -> None:
    print(f"{'maze':<18} {'start cells':>11} {'mu uniform':>11} {'mu iterated':>12} {'thesis':>9} "
          f"{'server, uniform':>16} {'server, iterated':>17}")
    for maze, thesis in MAZES.items():
        with rlbench.spawn([*SERVER, maze], access="explicit") as session:
            model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
        cells = np.flatnonzero(model.start)
        uniform, _ = psdp(model, uniform_baseline(model, horizon), discount)
        iterated, _, _ = iterated_psdp(model, discount, horizon, 100)
        totals = [-policy_values(model, policy, discount)[cells].sum() for policy in (uniform, iterated)]
        checks = [server_total(maze, baseline, len(cells)) for baseline in ("uniform", "iterated")]
        print(f"{maze:<18} {len(cells):>11} {totals[0]:>11.0f} {totals[1]:>12.0f} {f'{thesis[0]}/{thesis[1]}':>9} "
              f"{checks[0]:>16.1f} {checks[1]:>17.1f}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--sweep":
        sweep(sys.argv[2])
    else:
        main()

"""The README's tables: monte-carlo-search with the race on and off, with common random numbers
(seeded-generative) and without (generative) on the two mazes, then at the budgets of the
leaderboard's tracks. Each row is one `rlbench run` with fixed seeds and evaluation secret,
and the chosen map's exact value from the explicit tables.

    .venv/bin/python agents/monte-carlo-search/search_table.py      # about 40 minutes on 2 cores
"""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

import rlbench

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "psdp"))
from maze_table import policy_values  # noqa: E402
from psdp import Model  # noqa: E402

AGENT = Path(__file__).with_name("monte_carlo_search.py")
SERVER = [sys.executable, "-m", "rlbench_server"]
SECRET = "ab" * 32
MAZES = {"hallway-maze-v1": (5_000_000, []),  # problem: budget, agent options
         "mccallum-maze-v1": (12_000_000, ["--max-policies", "128", "--max-rounds", "40"])}
TRACKS = [("kakade-two-state-v1", "reset", 20_000), ("kakade-two-state-v1", "generative", 200_000),
          ("mccallum-maze-v1", "reset", 50_000)]


def exact_values(problem: str, policies: np.ndarray) -> np.ndarray:
    """V(pi) from the start distribution of each stationary map policies[i, o] = a, evaluated
    exactly on the explicit tables by agents/psdp's policy evaluation."""
    with rlbench.spawn([*SERVER, "serve", problem], access="explicit") as session:
        model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
    return np.array([model.start @ policy_values(model, np.tile(policy, (horizon, 1)), discount)
                     for policy in policies])


def row(problem: str, access: str, budget: int, options: list[str]) -> str:
    """One run, as a table row: server score, the chosen map's exact value, samples, candidates, survivors."""
    result = subprocess.run([*SERVER, "run", "--problem", problem, "--access", access, "--budget", str(budget),
                             "--seed", "0", "--eval-secret", SECRET, "--json", "--", sys.executable, str(AGENT),
                             *options], capture_output=True, text=True, check=True)
    record = json.loads(result.stdout)
    line = re.search(r"(\d+) candidates, (\d+) survivors.*policy (\[.*\])", result.stderr)
    value = exact_values(problem, np.array([json.loads(line[3])]))[0]
    low, high = record["ci95"]
    return (f"| {problem} | {access} | {' '.join(options)} | {record['score']:.2f} [{low:.1f}, {high:.1f}] "
            f"| {value:.2f} | {record['samples_used']:,} of {budget:,} | {line[1]} | {line[2]} |")


def main() -> None:
    for problem, observations in [("hallway-maze-v1", 4), ("mccallum-maze-v1", 7)]:
        every = np.array(list(itertools.product(range(4), repeat=observations)))
        print(f"{problem}: the best stationary deterministic map is worth {exact_values(problem, every).max():.2f}")
    print("| problem | access | options | server score [95% CI] | exact value | samples used | candidates | survivors |")
    print("|---|---|---|---|---|---|---|---|")
    for (problem, (budget, options)), access, race in itertools.product(
            MAZES.items(), ["seeded-generative", "generative"], ["hoeffding", "none"]):
        print(row(problem, access, budget, [*options, "--race", race]), flush=True)
    for problem, access, budget in TRACKS:
        print(row(problem, access, budget, []), flush=True)


if __name__ == "__main__":
    main()

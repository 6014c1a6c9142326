"""The README's tables: monte-carlo-search with the race on and off, with common random numbers
(seeded-generative) and without (generative) on the two mazes, then at the budgets of the
leaderboard's tracks. Each row is one `rlbench run` with fixed seeds and evaluation secret,
and the chosen map's exact value from the explicit tables.

    .venv/bin/python -m rlbench_agent_monte_carlo_search.search_table      # about 10 minutes on 2 cores

One run per row leaves chance to decide what is compared across rows. `--spread K` reruns the
raced maze rows and the McCallum track at --seed 0 .. K-1 (the agent's and the server's seed;
same secret) and prints the spread of the samples used and of the chosen map's exact value:

    .venv/bin/python -m rlbench_agent_monte_carlo_search.search_table --spread 5     # about 18 minutes

`--best-candidates K` prints, for the same McCallum cases and seeds, the exact value of the best
map among the candidates the search races (the search run without its race), to tell a race
that lost the best map from a draw of candidates that holds no optimal one.
"""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np

import rlbench
from rlbench_agent_monte_carlo_search import monte_carlo_search as mcs
from rlbench_agent_shared.explicit_pomdp import Model, policy_values

SERVER = [sys.executable, "-m", "rlbench_server"]
SECRET = "ab" * 32
MAZES = {
    "hallway-maze-v1": (5_000_000, []),  # problem: budget, agent options
    "mccallum-maze-v1": (12_000_000, ["--max-policies", "128", "--max-rounds", "40"]),
}
TRACKS = [
    ("kakade-two-state-v1", "reset", 20_000),
    ("kakade-two-state-v1", "generative", 200_000),
    ("mccallum-maze-v1", "reset", 50_000),
]


def exact_values(problem: str, policies: np.ndarray) -> np.ndarray:
    """V(pi) from the start distribution of each stationary map policies[i, o] = a, evaluated
    exactly on the explicit tables by PSDP's policy evaluation (rlbench_agent_shared.explicit_pomdp)."""
    with rlbench.spawn([*SERVER, "serve", problem], access="explicit") as session:
        model, discount, horizon = Model.from_tables(session.tables()), session.discount, session.horizon
    return np.array(
        [model.start @ policy_values(model, np.tile(policy, (horizon, 1)), discount) for policy in policies]
    )


def measure(problem: str, access: str, budget: int, options: list[str], seed: int = 0) -> tuple[dict, float, int, int]:
    """One run: the server's record, the chosen map's exact value, the candidates and the survivors."""
    result = subprocess.run(
        [
            *SERVER,
            "run",
            "--problem",
            problem,
            "--access",
            access,
            "--budget",
            str(budget),
            "--seed",
            str(seed),
            "--eval-secret",
            SECRET,
            "--json",
            "--",
            sys.executable,
            "-m",
            "rlbench_agent_monte_carlo_search",
            *options,
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    record = json.loads(result.stdout)
    line = re.search(r"(\d+) candidates, (\d+) survivors.*policy (\[.*\])", result.stderr)
    if line is None:
        raise RuntimeError(f"the agent printed no search summary:\n{result.stderr}")
    return record, exact_values(problem, np.array([json.loads(line[3])]))[0], int(line[1]), int(line[2])


def row(problem: str, access: str, budget: int, options: list[str]) -> str:
    """One run, as a table row: server score, the chosen map's exact value, samples, candidates, survivors."""
    record, value, candidates, survivors = measure(problem, access, budget, options)
    low, high = record["ci95"]
    return (
        f"| {problem} | {access} | {' '.join(options)} | {record['score']:.2f} [{low:.1f}, {high:.1f}] "
        f"| {value:.2f} | {record['samples_used']:,} of {budget:,} | {candidates} | {survivors} |"
    )


BEST = {"hallway-maze-v1": -101.0, "mccallum-maze-v1": -121.0}
"""The best stationary deterministic map's exact value (main() prints how it is found)."""


def spread(runs: int) -> None:
    print(f"--seed 0 .. {runs - 1}: mean [min, max] over {runs} runs")
    print(
        "| problem | access | options | samples used | survivors | exact value of the chosen map | optimal maps chosen |"
    )
    print("|---|---|---|---|---|---|---|")
    cases = [
        (problem, access, budget, [*options, "--race", "hoeffding"])
        for (problem, (budget, options)), access in itertools.product(
            MAZES.items(), ["seeded-generative", "generative"]
        )
    ]
    cases += [(problem, access, budget, []) for problem, access, budget in TRACKS if problem in BEST]
    for problem, access, budget, options in cases:
        runs_ = [measure(problem, access, budget, options, seed) for seed in range(runs)]
        used = np.array([record["samples_used"] for record, *_ in runs_])
        survivors = np.array([r[3] for r in runs_])
        values = np.array([r[1] for r in runs_])
        print(
            f"| {problem} | {access} | {' '.join(options)} | {used.mean():,.0f} [{used.min():,}, {used.max():,}] "
            f"| {survivors.mean():.1f} [{survivors.min()}, {survivors.max()}] "
            f"| {values.mean():.2f} [{values.min():.2f}, {values.max():.2f}] "
            f"| {np.sum(np.isclose(values, BEST[problem]))} of {runs} |",
            flush=True,
        )


def main() -> None:
    for problem, observations in [("hallway-maze-v1", 4), ("mccallum-maze-v1", 7)]:
        every = np.array(list(itertools.product(range(4), repeat=observations)))
        print(f"{problem}: the best stationary deterministic map is worth {exact_values(problem, every).max():.2f}")
    print(
        "| problem | access | options | server score [95% CI] | exact value | samples used | candidates | survivors |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for (problem, (budget, options)), access, race in itertools.product(
        MAZES.items(), ["seeded-generative", "generative"], ["hoeffding", "none"]
    ):
        print(row(problem, access, budget, [*options, "--race", race]), flush=True)
    for problem, access, budget in TRACKS:
        print(row(problem, access, budget, []), flush=True)


def best_candidates(runs: int) -> None:
    captured = {}

    def no_race(session, policies, settings, spent=0):  # keep the candidates, race nothing
        captured["policies"] = policies
        return mcs.Outcome(
            policies[0],
            len(policies),
            len(policies),
            np.zeros(len(policies)),
            np.zeros(len(policies), dtype=np.int64),
            spent,
        )

    mcs.race = no_race
    problem, (maze_budget, _) = "mccallum-maze-v1", MAZES["mccallum-maze-v1"]
    cases = [
        (access, maze_budget, mcs.Settings(max_policies=128, max_rounds=40))
        for access in ("seeded-generative", "generative")
    ]
    cases += [(access, budget, mcs.Settings()) for track, access, budget in TRACKS if track == problem]
    print(f"{problem}: the best candidate's exact value (and how many candidates are optimal), --seed 0 .. {runs - 1}")
    for access, budget, base in cases:
        cells = []
        for seed in range(runs):
            settings = replace(base, seed=seed)
            with rlbench.spawn(
                [*SERVER, "serve", problem, "--budget", str(budget), "--seed", str(seed), "--eval-secret", SECRET],
                access=access,
                instances=settings.instances if access == "reset" else 1,
            ) as session:
                mcs.search(session, settings)
            values = exact_values(problem, captured["policies"])
            cells.append(f"{values.max():.2f} ({np.sum(np.isclose(values, BEST[problem]))} of {len(values)})")
        print(f"{access}, budget {budget:,}: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--spread":
        spread(int(sys.argv[2]))
    elif len(sys.argv) == 3 and sys.argv[1] == "--best-candidates":
        best_candidates(int(sys.argv[2]))
    else:
        main()

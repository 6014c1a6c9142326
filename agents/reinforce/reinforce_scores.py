"""The server scores behind agents/reinforce/README.md: REINFORCE (reset) and GPOMDP (trace)
against the random agent and the C REINFORCE (agents/reinforce-c, when built), on the budgets
of the leaderboard tracks, seeds 0-4, 100 evaluation episodes from a fixed secret.

    python agents/reinforce/reinforce_scores.py          (about 5 minutes)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
AGENTS = HERE.parent
SECRET = "ab" * 32
SEEDS = range(5)
NO_CHECKPOINTS = ["--checkpoints", "0"]
"""Both REINFORCE agents take 5 checkpoints by default, paid from the budget; a score table trains on all of it."""

CASES = [  # (problem, access, budget): the tracks two-state-reset, mccallum-maze-reset, mountain-car-reset
    ("kakade-two-state-v1", "reset", 20_000),
    ("mccallum-maze-v1", "reset", 50_000),
    ("mountain-car-v1", "reset", 100_000),
    ("kakade-two-state-v1", "trace", 20_000),
]


def server_score(problem: str, access: str, budget: int, command: list[str], seed: int) -> float:
    """One `rlbench run`: the score the server wrote."""
    run = [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        problem,
        "--access",
        access,
        "--budget",
        str(budget),
        "--episodes",
        "100",
        "--seed",
        str(seed),
        "--eval-secret",
        SECRET,
        "--json",
        "--",
        *command,
    ]
    return json.loads(subprocess.run(run, capture_output=True, text=True, check=True).stdout)["score"]


def summary(scores: list[float]) -> str:
    """mean (min to max) over the seeds."""
    return f"{sum(scores) / len(scores):.2f} ({min(scores):.2f} to {max(scores):.2f})"


def main() -> None:
    agents = {
        "random": [sys.executable, str(AGENTS / "random/random_agent.py")],
        "reinforce": [sys.executable, str(HERE / "reinforce.py"), *NO_CHECKPOINTS],
    }
    c_agent = AGENTS / "reinforce-c/build/reinforce"
    if c_agent.exists():
        agents["reinforce-c"] = [str(c_agent), *NO_CHECKPOINTS]
    print("| problem | access | budget | " + " | ".join(agents) + " |")
    print("|---|---|---|" + "---|" * len(agents))
    for problem, access, budget in CASES:
        cells = [
            summary([server_score(problem, access, budget, command, seed) for seed in SEEDS])
            if not (name == "reinforce-c" and access == "trace")
            else "(reset only)"
            for name, command in agents.items()
        ]
        print(f"| {problem} | {access} | {budget:,} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()

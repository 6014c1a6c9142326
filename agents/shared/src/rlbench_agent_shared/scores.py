"""The server's score of one `rlbench run` from a fixed evaluation secret, and a summary over
seeds: the score tables of agents/reinforce and agents/natural-policy-gradient."""

from __future__ import annotations

import json
import subprocess
import sys

SECRET = "ab" * 32
SEEDS = range(5)
NO_CHECKPOINTS = ["--checkpoints", "0"]
"""Both REINFORCE agents take 5 checkpoints by default, paid from the budget; a score table trains on all of it."""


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

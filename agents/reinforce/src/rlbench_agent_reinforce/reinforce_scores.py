"""The server scores behind agents/reinforce/README.md: REINFORCE (reset) and GPOMDP (trace)
against the random agent and the C REINFORCE (agents/reinforce-c, when built), on the budgets
of the leaderboard tracks, seeds 0-4, 100 evaluation episodes from a fixed secret.

    python -m rlbench_agent_reinforce.reinforce_scores          (about 5 minutes)
"""

from __future__ import annotations

import sys
from pathlib import Path

from rlbench_agent_shared.scores import NO_CHECKPOINTS, SEEDS, server_score, summary

C_AGENT = Path(__file__).resolve().parents[3] / "reinforce-c/build/reinforce"
"""agents/reinforce-c's program, when built: the table runs it beside the others."""

CASES = [  # (problem, access, budget): the tracks two-state-reset, mccallum-maze-reset, mountain-car-reset
    ("kakade-two-state-v1", "reset", 20_000),
    ("mccallum-maze-v1", "reset", 50_000),
    ("mountain-car-v1", "reset", 100_000),
    ("kakade-two-state-v1", "trace", 20_000),
]


def main() -> None:
    agents = {
        "random": [sys.executable, "-m", "rlbench_agent_random"],
        "reinforce": [sys.executable, "-m", "rlbench_agent_reinforce", *NO_CHECKPOINTS],
    }
    if C_AGENT.exists():
        agents["reinforce-c"] = [str(C_AGENT), *NO_CHECKPOINTS]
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

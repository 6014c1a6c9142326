"""The server scores behind agents/natural-policy-gradient/README.md: the natural gradient
against REINFORCE (agents/reinforce) and the random agent at the same budgets, seeds 0-4, 100
evaluation episodes from a fixed secret; and the exact natural gradient on the explicit model.
The natural gradient takes no checkpoints; REINFORCE runs with --checkpoints 0 (its default 5
would be paid from the budget), so every agent trains on the whole budget.

    python -m rlbench_agent_natural_policy_gradient.npg_scores [--part budgets|explicit|estimators]
                                                            (about 7 minutes in all on 2 busy cores)
"""

from __future__ import annotations

import argparse
import sys

from rlbench_agent_shared.scores import NO_CHECKPOINTS, SEEDS, server_score, summary

NPG = [sys.executable, "-m", "rlbench_agent_natural_policy_gradient"]

AGENT_COMMANDS = {
    "natural gradient": NPG,
    "natural gradient --learning-rate 1": NPG + ["--learning-rate", "1"],
    "natural gradient --step euclidean": NPG + ["--step", "euclidean"],
    "reinforce": [sys.executable, "-m", "rlbench_agent_reinforce", *NO_CHECKPOINTS],
    "random": [sys.executable, "-m", "rlbench_agent_random"],
}
CASES = [
    ("kakade-two-state-v1", 5_000),
    ("kakade-two-state-v1", 10_000),
    ("kakade-two-state-v1", 20_000),
    ("mccallum-maze-v1", 50_000),
]
ESTIMATORS = ("expected", "path", "compatible")


def budgets() -> None:
    print("| problem | budget | " + " | ".join(AGENT_COMMANDS) + " |")
    print("|---|---|" + "---|" * len(AGENT_COMMANDS))
    for problem, budget in CASES:
        cells = [
            summary([server_score(problem, "reset", budget, command, seed) for seed in SEEDS])
            for command in AGENT_COMMANDS.values()
        ]
        print(f"| {problem} (reset) | {budget:,} | " + " | ".join(cells) + " |", flush=True)


def explicit() -> None:
    print("| problem | exact natural gradient (explicit, 200 steps) |")
    print("|---|---|")
    for problem in ("kakade-two-state-v1", "mccallum-maze-v1"):
        print(
            f"| {problem} | {summary([server_score(problem, 'explicit', 0, NPG, seed) for seed in SEEDS])} |",
            flush=True,
        )


def estimators() -> None:
    """The three estimates of G, otherwise at the defaults, on McCallum's maze (reset, 50,000 samples)."""
    print("| problem | budget | " + " | ".join(f"--estimator {e}" for e in ESTIMATORS) + " |")
    print("|---|---|" + "---|" * len(ESTIMATORS))
    cells = [
        summary([server_score("mccallum-maze-v1", "reset", 50_000, NPG + ["--estimator", e], seed) for seed in SEEDS])
        for e in ESTIMATORS
    ]
    print("| mccallum-maze-v1 (reset) | 50,000 | " + " | ".join(cells) + " |", flush=True)


PARTS = {"budgets": budgets, "explicit": explicit, "estimators": estimators}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=sorted(PARTS), action="append", help="only these tables (default: all)")
    for name in parser.parse_args().part or PARTS:
        PARTS[name]()
        print()


if __name__ == "__main__":
    main()

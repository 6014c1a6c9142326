"""PSDP on the generative model: the server's score against the samples the agent used.

Each row is one `rlbench run` of psdp_generative.py with a budget; the agent spreads it over
the steps (states_per_step = 0), and the server scores the returned policy on 100 episodes
from secret seeds. References: exact PSDP on the same problem's tables (random maze) and the
random agent.

    make reproduce-psdp        (or: python agents/psdp-generative/score_vs_samples.py)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
AGENTS = HERE.parent

CASES = [
    # (problem, kwargs, access, agent options, budgets)
    ("random-maze-v1", "{}", "generative", ["--learner", "tabular"], [100_000, 300_000, 1_000_000]),
    ("random-maze-v1", "{}", "generative", ["--learner", "tabular", "--iterations", "3"], [1_000_000]),
    ("mccallum-maze-v1", "{}", "generative", ["--learner", "tabular"], [300_000, 1_000_000]),
    ("mccallum-maze-v1", "{}", "generative", ["--learner", "tabular", "--iterations", "4"], [1_000_000]),
    ("mountain-car-v1", "{}", "generative", ["--learner", "regression", "--baseline", "uniform"],
     [300_000, 1_000_000, 3_000_000]),
    ("mountain-car-v1", "{}", "generative", ["--learner", "logistic", "--baseline", "uniform",
                                             "--centres-per-dimension", "0"], [1_000_000]),
    ("mountain-car-v1", "{}", "generative", ["--learner", "regression", "--baseline", "uniform",
                                             "--centres-per-dimension", "9", "--states-per-step", "200"], [8_000_000]),
]


def run(problem: str, kwargs: str, access: str, agent: list[str], budget: int) -> dict:
    command = [sys.executable, "-m", "rlbench_server", "run", "--problem", problem, "--kwargs", kwargs, "--access",
               access, "--budget", str(budget), "--seed", "0", "--json", "--", sys.executable, *agent]
    return json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)


REFERENCES = [
    # (problem, access, agent command): exact PSDP where the problem has tables, and the random agent
    ("random-maze-v1", "explicit", [str(AGENTS / "psdp/psdp.py"), "--baseline", "uniform"]),
    ("random-maze-v1", "explicit", [str(AGENTS / "psdp/psdp.py"), "--baseline", "iterated"]),
    ("random-maze-v1", "generative", [str(AGENTS / "random/random_agent.py")]),
    ("mccallum-maze-v1", "explicit", [str(AGENTS / "psdp/psdp.py"), "--baseline", "iterated"]),
    ("mccallum-maze-v1", "generative", [str(AGENTS / "random/random_agent.py")]),
    ("mountain-car-v1", "generative", [str(AGENTS / "random/random_agent.py")]),
]


def row(problem: str, agent: str, budget: str, record: dict) -> str:
    return (f"| {problem} | {agent} | {budget} | {record['samples_used']:,} | {record['score']:.2f} "
            f"| [{record['ci95'][0]:.2f}, {record['ci95'][1]:.2f}] |")


def main() -> None:
    print("| problem | agent | budget | samples used | server score | 95% interval |")
    print("|---|---|---|---|---|---|")
    for problem, kwargs, access, options, budgets in CASES:
        for budget in budgets:
            record = run(problem, kwargs, access, [str(HERE / "psdp_generative.py"), *options], budget)
            print(row(problem, f"psdp-generative {' '.join(options)}", f"{budget:,}", record), flush=True)
    for problem, access, command in REFERENCES:
        print(row(problem, f"{Path(command[0]).stem} {' '.join(command[1:])} ({access})", "",
                  run(problem, "{}", access, command, 0 if access == "explicit" else 1)), flush=True)


if __name__ == "__main__":
    main()

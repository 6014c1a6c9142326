"""PSDP on the generative model: the server's score against the samples the agent used.

Each row is one `rlbench run` of the psdp-generative agent with a budget; the agent spreads it over
the steps (states_per_step = 0), and the server scores the returned policy on 100 episodes
from secret seeds. References: exact PSDP on the same problem's tables (random maze) and the
random agent.

    make reproduce-psdp        (or: python -m rlbench_agent_psdp_generative.score_vs_samples)

Each row above is one run, and chance moves it: the server's training stream and evaluation
seeds come from a fresh secret. `--spread K` reruns every maze row K times, run k with
--seed k and the secret k repeated (reproducible bit for bit), and prints the spread of the scores.

    python -m rlbench_agent_psdp_generative.score_vs_samples --spread 10
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

AGENT = ["-m", "rlbench_agent_psdp_generative"]
CASES = [
    # (problem, kwargs, access, agent options, budgets)
    ("random-maze-v1", "{}", "generative", ["--learner", "tabular"], [100_000, 300_000, 1_000_000]),
    ("random-maze-v1", "{}", "generative", ["--learner", "tabular", "--iterations", "3"], [1_000_000]),
    ("mccallum-maze-v1", "{}", "generative", ["--learner", "tabular"], [300_000, 1_000_000]),
    ("mccallum-maze-v1", "{}", "generative", ["--learner", "tabular", "--iterations", "4"], [1_000_000]),
    (
        "mountain-car-v1",
        "{}",
        "generative",
        ["--learner", "regression", "--baseline", "uniform"],
        [300_000, 1_000_000, 3_000_000],
    ),
    (
        "mountain-car-v1",
        "{}",
        "generative",
        ["--learner", "logistic", "--baseline", "uniform", "--centres-per-dimension", "0"],
        [1_000_000],
    ),
    (
        "mountain-car-v1",
        "{}",
        "generative",
        [
            "--learner",
            "regression",
            "--baseline",
            "uniform",
            "--centres-per-dimension",
            "9",
            "--states-per-step",
            "200",
        ],
        [8_000_000],
    ),
]


def run(
    problem: str, kwargs: str, access: str, agent: list[str], budget: int, seed: int = 0, secret: str | None = None
) -> dict:
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        problem,
        "--kwargs",
        kwargs,
        "--access",
        access,
        "--budget",
        str(budget),
        "--seed",
        str(seed),
        *(["--eval-secret", secret] if secret else []),
        "--json",
        "--",
        sys.executable,
        *agent,
    ]
    return json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)


REFERENCES = [
    # (problem, access, agent, its options): exact PSDP where the problem has tables, and the random agent
    ("random-maze-v1", "explicit", "psdp", ["--baseline", "uniform"]),
    ("random-maze-v1", "explicit", "psdp", ["--baseline", "iterated"]),
    ("random-maze-v1", "generative", "random_agent", []),
    ("mccallum-maze-v1", "explicit", "psdp", ["--baseline", "iterated"]),
    ("mccallum-maze-v1", "generative", "random_agent", []),
    ("mountain-car-v1", "generative", "random_agent", []),
]
MODULES = {"psdp": "rlbench_agent_psdp", "random_agent": "rlbench_agent_random"}
"""The reference agents' packages, by the names the table gives them."""


def row(problem: str, agent: str, budget: str, record: dict) -> str:
    return (
        f"| {problem} | {agent} | {budget} | {record['samples_used']:,} | {record['score']:.2f} "
        f"| [{record['ci95'][0]:.2f}, {record['ci95'][1]:.2f}] |"
    )


def main() -> None:
    print("| problem | agent | budget | samples used | server score | 95% interval |")
    print("|---|---|---|---|---|---|")
    for problem, kwargs, access, options, budgets in CASES:
        for budget in budgets:
            record = run(problem, kwargs, access, [*AGENT, *options], budget)
            print(row(problem, f"psdp-generative {' '.join(options)}", f"{budget:,}", record), flush=True)
    for problem, access, agent, options in REFERENCES:
        print(
            row(
                problem,
                f"{agent} {' '.join(options)} ({access})",
                "",
                run(problem, "{}", access, ["-m", MODULES[agent], *options], 0 if access == "explicit" else 1),
            ),
            flush=True,
        )


def spread(runs: int) -> None:
    """Every maze row `runs` times: run k with --seed k and the evaluation secret k repeated."""
    print("| problem | agent | budget | runs | mean score | sd | min | median | max | median samples used |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for problem, kwargs, access, options, budgets in CASES:
        if not problem.endswith("maze-v1"):
            continue
        for budget in budgets:
            records = [
                run(problem, kwargs, access, [*AGENT, *options], budget, seed=k, secret=f"{k:02x}" * 32)
                for k in range(runs)
            ]
            scores = [record["score"] for record in records]
            used = statistics.median(record["samples_used"] for record in records)
            print(
                f"| {problem} | psdp-generative {' '.join(options)} | {budget:,} | {runs} | {statistics.mean(scores):.2f} "
                f"| {statistics.stdev(scores):.2f} | {min(scores):.2f} | {statistics.median(scores):.2f} "
                f"| {max(scores):.2f} | {used:,.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--spread":
        spread(int(sys.argv[2]))
    else:
        main()

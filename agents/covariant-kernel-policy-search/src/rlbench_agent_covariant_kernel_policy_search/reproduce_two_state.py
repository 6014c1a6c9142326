"""The two-state-reset track (kakade-two-state-v1, reset access, 20,000 samples): covariant kernel
policy search against kernel REINFORCE, both with their default settings, scored by the server.

Each run is `rlbench run ... --checkpoint-every 1` with a fixed evaluation secret, so both agents
meet the same evaluation episodes; the table gives the final score and the checkpoint scores
(10 episodes each) of the first iterations.

A checkpoint is paid from the budget: 10 episodes of a reset and 100 steps, 1010 samples. The
server's budget is the track's 20,000 for training plus 10 checkpoints (before learning and after
each of the 9 iterations that 20,000 pays for, 2020 samples each): 30,100, so both agents train
as long as on the track without checkpoints.

    python -m rlbench_agent_covariant_kernel_policy_search.reproduce_two_state      (about a minute)
"""

from __future__ import annotations

import json
import subprocess
import sys

AGENTS = {
    "covariant kernel policy search": "rlbench_agent_covariant_kernel_policy_search",
    "kernel REINFORCE": "rlbench_agent_kernel_reinforce",
}
"""The two agents' packages; the table runs each with `python -m`."""
SECRET = "ab" * 32
SEEDS = (0, 1, 2, 3, 4)
OPTIMUM = 17.999468772022247
TRAINING = 20_000
"""The two-state-reset track's budget: 9 iterations of 20 episodes (a reset and 100 steps each)."""
CHECKPOINTS, CHECKPOINT_COST = 10, 10 * (1 + 100)
BUDGET = TRAINING + CHECKPOINTS * CHECKPOINT_COST


def run(agent: str, seed: int) -> dict:
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        "kakade-two-state-v1",
        "--access",
        "reset",
        "--budget",
        str(BUDGET),
        "--seed",
        str(seed),
        "--eval-secret",
        SECRET,
        "--json",
        "--",
        sys.executable,
        "-m",
        agent,
        "--checkpoint-every",
        "1",
    ]
    return json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)


def main() -> None:
    print(f"| agent | seed | final score (100 episodes; optimum {OPTIMUM:.3f}) | checkpoints 0-5 |")
    print("|---|---|---|---|")
    for name, agent in AGENTS.items():
        for seed in SEEDS:
            record = run(agent, seed)
            curve = ", ".join(f"{c['score']:.2f}" for c in record["checkpoints"][:6])
            print(f"| {name} | {seed} | {record['score']:.3f} | {curve} |")


if __name__ == "__main__":
    main()

"""Thesis Fig. 6.4 (left): the time of one DP gradient against the size of the SysAdmin ring.

For n = 10, 20, 50, 100 machines (and 200, the problem's largest) the factored description comes
from an explicit session of sysadmin-ring-v1, and the agent's value_and_gradient (LBP with the
interleaved Belief Derivative Propagation, T = 100 steps, the agent's defaults) runs at a fixed
theta; the time is the process's CPU time (the machine is shared: wall-clock time measured other
jobs too), the least of REPEATS runs. The exponent b
of time ~ a n^b is the least-squares slope on log-log axes, over all sizes and over the last
doubling (100 to 200) alone; a straight line time ~ c + e n is fitted too, c being the cost that
does not grow with n (numpy's per-call overhead, paid T times a sweep). The thesis compares
against published LP timings we do not have; only the DP curve is reproduced.

    python -m rlbench_agent_derivative_propagation.reproduce_scaling        (about 3 minutes on one core)

writes results/scaling.json and results/fig6_4_scaling.png, and prints the README's table.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import rlbench
from rlbench_agent_derivative_propagation.derivative_propagation import (
    Model,
    Settings,
    reward_weights,
    value_and_gradient,
)

FOLDER = Path(__file__).resolve().parents[2]
"""agents/derivative-propagation, whose results/ the studies write."""

SIZES = (10, 20, 50, 100, 200)
REPEATS = 5
HORIZON = 100
THETA = {"local": [1.0, -2.0], "neighbour": [1.0, 1.0, 1.0, 1.0, -2.0, -2.0, -2.0, -2.0]}


def factored(n: int):
    command = [sys.executable, "-m", "rlbench_server", "serve", "sysadmin-ring-v1", "--kwargs", json.dumps({"n": n})]
    with rlbench.spawn(command, access="explicit") as session:
        return session.factored()


def main() -> None:
    settings, weights = Settings(), reward_weights(HORIZON, 0.95, False)
    results = {}
    for policy, theta in THETA.items():
        rows = []
        for n in SIZES:
            model, seconds = Model(factored(n), policy), []
            for _ in range(REPEATS):
                started = time.process_time()
                value, _, sweeps = value_and_gradient(model, np.array(theta), weights, settings)
                seconds.append(time.process_time() - started)
            rows.append({"n": n, "seconds": min(seconds), "sweeps": sweeps, "value_per_machine": value / n})
        slope, intercept = np.polyfit(np.log([r["n"] for r in rows]), np.log([r["seconds"] for r in rows]), 1)
        per_machine, overhead = np.polyfit([r["n"] for r in rows], [r["seconds"] for r in rows], 1)
        last = np.log(rows[-1]["seconds"] / rows[-2]["seconds"]) / np.log(rows[-1]["n"] / rows[-2]["n"])
        results[policy] = {
            "rows": rows,
            "exponent": slope,
            "intercept": intercept,
            "last_doubling_exponent": last,
            "linear_fit": {"seconds_per_machine": per_machine, "overhead_seconds": overhead},
        }
        print(
            f"\n{policy} policy ({len(theta)} parameters): fitted exponent {slope:.2f} "
            f"({last:.2f} from {rows[-2]['n']} to {rows[-1]['n']}); "
            f"linear fit {overhead:.3f} s + {1000 * per_machine:.2f} ms per machine"
        )
        print("| machines | CPU seconds per gradient | LBP sweeps | V_LBP / n |")
        print("|---|---|---|---|")
        for r in rows:
            print(f"| {r['n']} | {r['seconds']:.3f} | {r['sweeps']} | {r['value_per_machine']:.3f} |")
    (FOLDER / "results").mkdir(exist_ok=True)
    (FOLDER / "results" / "scaling.json").write_text(json.dumps(results, indent=1))
    plot(results)


def plot(results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5.5, 4))
    for policy, result in results.items():
        n = np.array([r["n"] for r in result["rows"]])
        axis.loglog(
            n, [r["seconds"] for r in result["rows"]], "o-", label=f"{policy} (exponent {result['exponent']:.2f})"
        )
        axis.loglog(n, np.exp(result["intercept"]) * n ** result["exponent"], ":", color="grey")
    axis.set_xlabel("machines on the ring")
    axis.set_ylabel(f"CPU seconds per DP gradient (T = {HORIZON})")
    axis.set_title("Derivative Propagation: time against ring size")
    axis.grid(alpha=0.3, which="both")
    axis.legend()
    figure.tight_layout()
    figure.savefig(FOLDER / "results" / "fig6_4_scaling.png", dpi=120)


if __name__ == "__main__":
    main()

"""Cross-check rlbench's statistics (rlbench_leaderboard.statistics) against rliable.

rliable is not a dependency: `pip install rliable` gives rliable 1.2.0 with arch 7.2.0, and
with pandas 3 `from rliable import library` fails inside arch (deprecate_kwarg). In a
separate venv with pandas < 3 and this package it works:

    python3 -m venv /tmp/rlvenv
    /tmp/rlvenv/bin/pip install rliable 'pandas<3' ./clients/python ./server ./leaderboard
    /tmp/rlvenv/bin/python -m rlbench_leaderboard.compare_with_rliable
"""

import numpy as np
from rliable import library as rly
from rliable import metrics

from rlbench_leaderboard.statistics import iqm, optimality_gap, probability_of_improvement, stratified_bootstrap_ci


def main() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(0.6, 0.3, size=(7, 3))  # 7 runs x 3 tracks
    y = rng.normal(0.3, 0.3, size=(7, 3))
    print(f"IQM        rliable {metrics.aggregate_iqm(x):.12f}  ours {iqm(x.ravel()):.12f}")
    print(f"opt. gap   rliable {metrics.aggregate_optimality_gap(x):.12f}  ours {optimality_gap(x.ravel()):.12f}")
    print(
        f"P(X>Y)     rliable {metrics.probability_of_improvement(x, y):.12f}  "
        f"ours {probability_of_improvement(x.T, y.T):.12f}"
    )
    _, ci = rly.get_interval_estimates({"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=20000)
    low, high = ci["x"][:, 0]
    ours_low, ours_high = stratified_bootstrap_ci(list(x.T), iqm, repetitions=20000)
    print(f"IQM 95% CI rliable [{low:.4f}, {high:.4f}]  ours [{ours_low:.4f}, {ours_high:.4f}]")


if __name__ == "__main__":
    main()

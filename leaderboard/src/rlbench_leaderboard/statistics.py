"""Aggregate statistics of the leaderboard, after Agarwal et al. 2021, "Deep reinforcement
learning at the edge of the statistical precipice" (NeurIPS).

Scores are normalised per track (0 = random agent, 1 = best known). Per agent and track we
report the interquartile mean (IQM) over training seeds; across tracks, the IQM of every run,
the optimality gap and the probability of improvement over a baseline. Intervals are 95%
percentile intervals of a stratified bootstrap: seeds are resampled with replacement within
each track (the strata), never across tracks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

BOOTSTRAP_REPETITIONS = 2000
BOOTSTRAP_SEED = 20211206  # fixed: the same rows always give the same intervals


def iqm(scores: ArrayLike) -> float:
    """The mean of the middle 50% of the scores (25% trimmed from each end)."""
    return float(stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25))


def optimality_gap(scores: ArrayLike, target: float = 1.0) -> float:
    """How far the scores fall short of `target` on average; scores above it count as reaching it."""
    return float(np.mean(np.maximum(target - np.asarray(scores, dtype=np.float64), 0.0)))


def probability_of_improvement(agent: Iterable[ArrayLike], baseline: Iterable[ArrayLike]) -> float:
    """P(X > Y) averaged over tracks: X a run of the agent and Y of the baseline on the same track.

    Within a track it is the Mann-Whitney statistic, ties counting one half. `agent[m]` and
    `baseline[m]` are the runs on track m.
    """
    per_track = []
    for runs, baseline_runs in zip(agent, baseline):
        x, y = np.asarray(runs, dtype=np.float64)[:, None], np.asarray(baseline_runs, dtype=np.float64)[None, :]
        per_track.append(float(np.mean((x > y) + 0.5 * (x == y))))
    return float(np.mean(per_track))


def stratified_bootstrap_ci(
    strata: Iterable[ArrayLike],
    statistic: Callable[[np.ndarray], float],
    repetitions: int = BOOTSTRAP_REPETITIONS,
    seed: int = BOOTSTRAP_SEED,
    level: float = 0.95,
) -> tuple[float, float]:
    """The percentile interval of `statistic` over the runs of all strata, each resampled within itself."""
    rng = np.random.default_rng(seed)
    runs = [np.asarray(stratum, dtype=np.float64) for stratum in strata]
    values = np.empty(repetitions)
    for r in range(repetitions):
        values[r] = statistic(np.concatenate([s[rng.integers(0, len(s), len(s))] for s in runs]))
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def tie_groups(entries: Sequence[tuple[str, float, tuple[float, float]]]) -> list[tuple[int, str]]:
    """Ranks for (name, point, (low, high)), best point first. An entry whose interval overlaps
    the interval of the first entry of the current group shares that group's rank."""
    ordered = sorted(entries, key=lambda entry: -entry[1])
    ranks, leader = [], None
    for position, (name, _, interval) in enumerate(ordered, start=1):
        if leader is None or interval[1] < leader[1][0]:
            leader = (position, interval)
        ranks.append((leader[0], name))
    return ranks

"""Aggregate statistics of the leaderboard, after Agarwal et al. 2021, "Deep reinforcement
learning at the edge of the statistical precipice" (NeurIPS).

Scores are normalised per track (0 = random agent, 1 = best known). Per agent and track we
report the interquartile mean (IQM) over training seeds; across tracks, the IQM, median and mean
of every run, the optimality gap, performance profiles and the probability of improvement.
Intervals are 95% percentile intervals of a stratified bootstrap: seeds are resampled with
replacement within each track (the strata), never across tracks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

BOOTSTRAP_REPETITIONS = 2000
BOOTSTRAP_SEED = 20211206  # fixed: the same rows always give the same intervals
LEVEL = 0.95


def iqm(scores: ArrayLike) -> float:
    """The mean of the middle 50% of the scores: int(n / 4) trimmed from each end, as
    scipy.stats.trim_mean(scores, 0.25) trims (which costs a hundred times more per call, and the
    bootstrap calls this thousands of times)."""
    ordered = np.sort(np.asarray(scores, dtype=np.float64))
    cut = len(ordered) // 4
    return float(np.mean(ordered[cut : len(ordered) - cut]))


def median(scores: ArrayLike) -> float:
    return float(np.median(np.asarray(scores, dtype=np.float64)))


def mean(scores: ArrayLike) -> float:
    return float(np.mean(np.asarray(scores, dtype=np.float64)))


def optimality_gap(scores: ArrayLike, target: float = 1.0) -> float:
    """How far the scores fall short of `target` on average; scores above it count as reaching it."""
    return float(np.mean(np.maximum(target - np.asarray(scores, dtype=np.float64), 0.0)))


AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {
    "IQM": iqm,
    "median": median,
    "mean": mean,
    "optimality gap": optimality_gap,
}
"""The aggregate metrics of the interval-estimate panel, in the order it draws them."""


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


def performance_profile(strata: Sequence[ArrayLike], taus: np.ndarray) -> np.ndarray:
    """At each tau, the fraction of runs scoring above tau, averaged over the strata (tracks), so
    that a track with more seeds weighs no more than another."""
    return np.mean([np.mean(np.asarray(s, dtype=np.float64)[:, None] > taus[None, :], axis=0) for s in strata], axis=0)


def bootstrap_distribution(
    strata: Iterable[ArrayLike],
    statistic: Callable[[list[np.ndarray]], ArrayLike],
    repetitions: int = BOOTSTRAP_REPETITIONS,
    seed: int = BOOTSTRAP_SEED,
) -> np.ndarray:
    """`statistic` of `repetitions` stratified resamples: each stratum resampled within itself.

    `statistic` receives the resampled strata (a list, one array per stratum) and may return a
    number or a vector; the result has one row per repetition.
    """
    rng = np.random.default_rng(seed)
    runs = [np.asarray(stratum, dtype=np.float64) for stratum in strata]
    resamples = [s[rng.integers(0, len(s), (repetitions, len(s)))] for s in runs]  # (repetitions, runs) each
    return np.array([statistic([resample[r] for resample in resamples]) for r in range(repetitions)])


def percentile_interval(values: np.ndarray, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """The percentile interval of bootstrap values along their first axis."""
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail], axis=0)
    return low, high


def stratified_bootstrap_ci(
    strata: Iterable[ArrayLike],
    statistic: Callable[[np.ndarray], float],
    repetitions: int = BOOTSTRAP_REPETITIONS,
    seed: int = BOOTSTRAP_SEED,
    level: float = LEVEL,
) -> tuple[float, float]:
    """The percentile interval of `statistic` over the runs of all strata, each resampled within itself."""
    values = bootstrap_distribution(strata, lambda resampled: statistic(np.concatenate(resampled)), repetitions, seed)
    low, high = percentile_interval(values, level)
    return float(low), float(high)


RANK_RULE = (
    "An agent's rank is 1 + the number of agents whose 95% interval of the IQM lies entirely above "
    "its own (their lower end is greater than its upper end); '=' marks a rank another agent shares. "
    "Agents are listed by rank, then by IQM."
)
"""The ranking rule, word for word as `interval_ranks` applies it; the page and the tables state it."""


def interval_ranks(entries: Sequence[tuple[str, float, tuple[float, float]]]) -> list[tuple[int, str]]:
    """(rank, name) for (name, point, (low, high)) entries, as RANK_RULE states, ordered by rank,
    then by point (best first), then by name.

    Unlike grouping with a leader, this needs no order to be well defined: A overlapping B and B
    overlapping C, with A entirely above C, ranks A and B first and C second.
    """
    ranks = {name: 1 + sum(other[0] > high for _, _, other in entries) for name, _, (_, high) in entries}
    ordered = sorted(entries, key=lambda entry: (ranks[entry[0]], -entry[1], entry[0]))
    return [(ranks[name], name) for name, _, _ in ordered]

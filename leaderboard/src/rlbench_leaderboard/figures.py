"""The leaderboard's figures, drawn with matplotlib after Agarwal et al. 2021 (rliable's plots).

Each function takes numbers `report` computed (normalised scores: 0 = random, 1 = best known)
and returns a matplotlib Figure; `save` writes it as a deterministic SVG. Figures are built with
`matplotlib.figure.Figure`, not pyplot: no global figure state and no GUI backend, so the
leaderboard draws the same in a worker, a test or a headless server. Every score axis is fitted
to the data it shows and holds 0 and 1, so a score far below random is drawn where it is, never
clamped to the edge.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

Interval = tuple[float, tuple[float, float]]
"""A point estimate and its 95% interval."""
CurvePoint = tuple[float, float, float, float]
"""Samples used, the median normalised score over seeds, and the band around it (low, high)."""

# matplotlib's tab10 (the colours readers of rliable's plots know), then tab20's light shades:
# twenty agents before a colour repeats (the board has seventeen).
PALETTE = (
    *("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"),
    *("#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5"),
)
SVG_SALT = "rlbench-leaderboard"  # svg.hashsalt: fixed ids make the same numbers give the same file


def colours(names: Iterable[str]) -> dict[str, str]:
    """One colour per agent, the same in every figure of the page."""
    return {name: PALETTE[i % len(PALETTE)] for i, name in enumerate(sorted(set(names)))}


def fitted_limits(values: Iterable[float], include: Sequence[float] = (0.0, 1.0)) -> tuple[float, float]:
    """Axis limits holding every value and the references in `include`, with a margin of 5%."""
    finite = [v for v in (*values, *include) if np.isfinite(v)]
    low, high = min(finite), max(finite)
    margin = 0.05 * (high - low or 1.0)
    return low - margin, high + margin


def _references(axes: Axes, vertical: bool = True) -> None:
    """Dashed lines at the random agent's score (0) and the best known score (1), behind the data."""
    line = axes.axvline if vertical else axes.axhline
    for value in (0.0, 1.0):
        line(value, color="#999999", linewidth=0.8, linestyle="--", zorder=0)


def _interval_rows(axes: Axes, names: Sequence[str], estimates: Sequence[Interval], palette: Mapping) -> None:
    """One row per agent, the first at the top: its interval as a bar, its point as a black tick."""
    for row, (name, (point, (low, high))) in enumerate(zip(names, estimates)):
        y = len(names) - 1 - row
        axes.barh(y, high - low, left=low, height=0.6, color=palette[name], alpha=0.75)
        axes.plot([point, point], [y - 0.3, y + 0.3], color="black", linewidth=1.5)
    axes.set_yticks(range(len(names)), list(reversed(names)))
    axes.set_ylim(-0.6, len(names) - 0.4)
    axes.set_xlim(*fitted_limits(v for _, (low, high) in estimates for v in (low, high)))
    _references(axes)


def interval_panel(estimates: Mapping[str, Mapping[str, Interval]], palette: Mapping) -> Figure:
    """rliable's aggregate panel: per metric (IQM, median, mean, optimality gap) a column, per
    agent a row holding its point estimate and 95% stratified-bootstrap interval."""
    names = list(estimates)
    metrics = list(next(iter(estimates.values())))
    figure = Figure(figsize=(2.6 * len(metrics) + 1.2, 0.4 * len(names) + 1.1), layout="constrained")
    for column, metric in enumerate(metrics):
        axes = figure.add_subplot(1, len(metrics), column + 1)
        _interval_rows(axes, names, [estimates[name][metric] for name in names], palette)
        axes.set_title(metric)
        if column:
            axes.tick_params(labelleft=False)
    figure.supxlabel("normalised score (0 = random, 1 = best known)", fontsize="medium")
    return figure


def performance_profiles(taus: np.ndarray, profiles: Mapping[str, tuple], palette: Mapping) -> Figure:
    """Per agent, the fraction of runs scoring above tau (averaged over tracks) against tau, with
    its 95% bootstrap band; `profiles[name]` is (profile, low, high), arrays over `taus`."""
    figure = Figure(figsize=(8, 4), layout="constrained")
    axes = figure.add_subplot()
    for name, (profile, low, high) in profiles.items():
        axes.plot(taus, profile, color=palette[name], label=name, linewidth=1.8)
        axes.fill_between(taus, low, high, color=palette[name], alpha=0.2, linewidth=0)
    axes.set_xlim(taus[0], taus[-1])
    axes.set_ylim(-0.02, 1.02)
    _references(axes)
    axes.set_xlabel(r"normalised score $\tau$")
    axes.set_ylabel(r"fraction of runs with score $> \tau$")
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize="small", frameon=False)  # off the curves
    return figure


def improvement_matrix(names: Sequence[str], matrix: np.ndarray) -> Figure:
    """A heatmap of P(X > Y), X the row's agent and Y the column's, on the tracks both entered;
    NaN (no shared track, or the diagonal) is left blank."""
    size = 0.75 * len(names) + 2.2
    figure = Figure(figsize=(size + 1.0, size), layout="constrained")
    axes = figure.add_subplot()
    image = axes.imshow(np.ma.masked_invalid(matrix), cmap="RdBu", vmin=0.0, vmax=1.0)
    for (i, j), value in np.ndenumerate(matrix):
        if np.isfinite(value):
            shade = "white" if abs(value - 0.5) > 0.3 else "black"
            axes.text(j, i, f"{value:.2f}", ha="center", va="center", color=shade, fontsize="small")
    axes.set_xticks(range(len(names)), names, rotation=45, ha="right")
    axes.set_yticks(range(len(names)), names)
    axes.set_xlabel("Y")
    axes.set_ylabel("X")
    figure.colorbar(image, ax=axes, label="P(X > Y)", shrink=0.8)
    return figure


def track_intervals(entries: Sequence[tuple[str, float, tuple[float, float]]], palette: Mapping) -> Figure:
    """One track: each agent's IQM over seeds and its 95% interval, the axis fitted to them."""
    figure = Figure(figsize=(7, 0.4 * len(entries) + 1.0), layout="constrained")
    axes = figure.add_subplot()
    _interval_rows(axes, [name for name, _, _ in entries], [(point, ci) for _, point, ci in entries], palette)
    axes.set_xlabel("IQM of the normalised score (0 = random, 1 = best known)")
    return figure


def learning_curves(curves: Mapping[str, Sequence[CurvePoint]], budget: int, palette: Mapping) -> Figure:
    """Per agent, the median normalised score over seeds against samples used, with its band."""
    figure = Figure(figsize=(7, 3.6), layout="constrained")
    axes = figure.add_subplot()
    for name, points in curves.items():
        samples, middle, low, high = np.asarray(points, dtype=np.float64).T
        axes.plot(samples, middle, color=palette[name], label=name, marker="o", markersize=3, linewidth=1.8)
        axes.fill_between(samples, low, high, color=palette[name], alpha=0.2, linewidth=0)
    _references(axes, vertical=False)
    every = np.concatenate([np.asarray(points, dtype=np.float64)[:, 1:].ravel() for points in curves.values()])
    axes.set_ylim(*fitted_limits(every))
    axes.set_xlim(0, max(budget, *(p[0] for points in curves.values() for p in points), 1) * 1.02)
    axes.set_xlabel("samples used")
    axes.set_ylabel("normalised score")
    axes.legend(loc="best", fontsize="small", frameon=False)
    return figure


def save(figure: Figure, path: Path) -> Path:
    """Write `figure` as SVG: no date and salted ids, so equal figures give equal bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context({"svg.hashsalt": SVG_SALT}):
        figure.savefig(path, format="svg", metadata={"Date": None})
    return path

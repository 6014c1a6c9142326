"""The leaderboard's outputs: `leaderboard.md`, a static `index.html` and its SVG figures.

Every row of a track enters its statistics: an `ok` row with its normalised score, any other
(crash, timeout, memory, over_budget, build_failed) at the track's floor, the normalised
`worst_score`, so that failing on the seeds it would lose never lifts an agent. Failed rows are
listed with their status and what they counted as. Normalised scores: 0 is the track's random
score, 1 its best known score. Rows written before a field existed lack it: fields beyond the
first leaderboard's are read with `row.get`.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import os
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from rlbench_leaderboard import figures
from rlbench_leaderboard.manifest import Agent, Track
from rlbench_leaderboard.statistics import (
    AGGREGATES,
    RANK_RULE,
    bootstrap_distribution,
    interval_ranks,
    iqm,
    optimality_gap,
    percentile_interval,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

BASELINE_AGENT = "random"
FIGURES = "figures"
"""The folder of `out` the figures go to; the page links them relative to itself."""
PROFILE_POINTS = 201


@dataclass
class Entry:
    """One agent on one track (or, with track None, across the tracks it entered)."""

    agent: str
    version: str
    language: str
    iqm: float
    ci: tuple[float, float]
    runs_ok: int
    runs: int
    mean_score: float | None = None
    mean_length: float | None = None
    terminated: int | None = None
    truncated: int | None = None
    failures: int | None = None
    optimality_gap: float | None = None
    improvement: float | None = None
    tracks: int = 1
    rank: int = 0


# ---- the numbers -------------------------------------------------------------------------------


def trusted(rows: list[dict]) -> list[dict]:
    """The rows the statistics may use: none of an agent that ran without the sandbox."""
    return [r for r in rows if r.get("sandbox") is not False]


def counted(row: dict, track: Track) -> float:
    """A row's normalised score as the statistics count it: the floor unless the cell ended ok."""
    return row["normalised_score"] if row["status"] == "ok" else track.floor


def _of_track(rows: list[dict], track: Track) -> list[dict]:
    return [r for r in rows if r["track"] == track.name and r["track_version"] == track.version]


def _counted_scores(rows: list[dict], agent: str, track: Track) -> list[float]:
    return [counted(r, track) for r in _of_track(rows, track) if r["agent"] == agent]


def _summed(rows: list[dict], field: str) -> int | None:
    """The sum of a count over the rows that report it; None when none does."""
    values = [r[field] for r in rows if r.get(field) is not None]
    return sum(values) if values else None


def _mean_length(rows: list[dict]) -> float | None:
    """The mean over the ok runs of each run's mean episode length (under trace, of the episodes
    that ended during the life)."""
    means = [r["mean_episode_length"] for r in rows if r["status"] == "ok" and r.get("mean_episode_length") is not None]
    return float(np.mean(means)) if means else None


def per_track(rows: list[dict], track: Track) -> list[Entry]:
    """The entries of one track, ranked by the rank rule."""
    rows = _of_track(trusted(rows), track)
    entries = {}
    for agent in sorted({r["agent"] for r in rows}):
        mine = [r for r in rows if r["agent"] == agent]
        scores = _counted_scores(rows, agent, track)
        raw = [r["score"] if r["status"] == "ok" else track.worst_score for r in mine]
        entries[agent] = Entry(
            agent,
            mine[-1]["agent_version"],
            mine[-1]["language"],
            iqm(scores),
            stratified_bootstrap_ci([scores], iqm),
            sum(r["status"] == "ok" for r in mine),
            len(mine),
            mean_score=sum(raw) / len(raw),
            mean_length=_mean_length(mine),
            terminated=_summed(mine, "terminated"),
            truncated=_summed(mine, "truncated"),
            failures=_summed(mine, "failures"),
        )
    return _ranked(entries)


def _current(rows: list[dict], tracks: list[Track]) -> list[dict]:
    """The trusted rows of the given tracks at their current versions."""
    current = {(t.name, t.version) for t in tracks}
    return [r for r in trusted(rows) if (r["track"], r["track_version"]) in current]


def _strata(rows: list[dict], agent: str, tracks: list[Track]) -> dict[str, list[float]]:
    """{track key: counted scores} over the tracks the agent entered, in the tracks' order."""
    strata = {t.key: _counted_scores(rows, agent, t) for t in tracks}
    return {key: scores for key, scores in strata.items() if scores}


def across_tracks(rows: list[dict], tracks: list[Track]) -> list[Entry]:
    """Per agent over the tracks it entered: IQM, optimality gap and P(improvement over random)."""
    rows = _current(rows, tracks)
    entries = {}
    for agent in sorted({r["agent"] for r in rows}):
        mine = [r for r in rows if r["agent"] == agent]
        strata = list(_strata(rows, agent, tracks).values())
        pooled = [score for stratum in strata for score in stratum]
        entry = Entry(
            agent,
            mine[-1]["agent_version"],
            mine[-1]["language"],
            iqm(pooled),
            stratified_bootstrap_ci(strata, iqm),
            sum(r["status"] == "ok" for r in mine),
            len(mine),
            optimality_gap=optimality_gap(pooled),
            tracks=len(strata),
        )
        if agent != BASELINE_AGENT:
            entry.improvement = _improvement(rows, agent, BASELINE_AGENT, tracks)
        entries[agent] = entry
    return _ranked(entries)


def _improvement(rows: list[dict], x: str, y: str, tracks: list[Track]) -> float | None:
    """P(X > Y) on the tracks both entered; None when they share none."""
    mine, theirs = _strata(rows, x, tracks), _strata(rows, y, tracks)
    shared = [key for key in mine if key in theirs]
    if not shared:
        return None
    return probability_of_improvement([mine[k] for k in shared], [theirs[k] for k in shared])


def _ranked(entries: dict[str, Entry]) -> list[Entry]:
    ordered = []
    for rank, name in interval_ranks([(name, e.iqm, e.ci) for name, e in entries.items()]):
        entries[name].rank = rank
        ordered.append(entries[name])
    return ordered


@dataclass
class Standings:
    """The ranked entries, computed once: each is a bootstrap, and the tables, the page and the
    figures all show them."""

    overall: list[Entry]
    tracks: dict[str, list[Entry]]
    """Per track key, that track's entries."""


def standings(rows: list[dict], tracks: list[Track]) -> Standings:
    return Standings(across_tracks(rows, tracks), {t.key: per_track(rows, t) for t in tracks})


def aggregate_estimates(rows: list[dict], tracks: list[Track], order: Sequence[str]) -> dict[str, dict]:
    """{agent: {metric: (point, 95% interval)}} for the metrics of AGGREGATES over the tracks each
    agent entered, all metrics from the same stratified resamples."""
    rows = _current(rows, tracks)
    estimates = {}
    for agent in order:
        strata = list(_strata(rows, agent, tracks).values())
        pooled = np.concatenate(strata)
        values = bootstrap_distribution(
            strata, lambda resampled: [f(np.concatenate(resampled)) for f in AGGREGATES.values()]
        )
        lows, highs = percentile_interval(values)
        estimates[agent] = {
            metric: (f(pooled), (float(low), float(high)))
            for (metric, f), low, high in zip(AGGREGATES.items(), lows, highs)
        }
    return estimates


def performance_profiles(rows: list[dict], tracks: list[Track], order: Sequence[str]) -> tuple[np.ndarray, dict]:
    """The taus, and per agent (profile, low, high) over them: its score distribution across the
    tracks it entered with a 95% stratified-bootstrap band.

    The taus span the scores of ok runs (and 0 and 1): a floor far below them (a crash on a track
    whose worst score is -100) would squeeze every curve into the right edge. Runs at the floor
    still count, below every tau shown."""
    rows = _current(rows, tracks)
    strata = {agent: list(_strata(rows, agent, tracks).values()) for agent in order}
    scores = [r["normalised_score"] for r in rows if r["status"] == "ok"]
    taus = np.linspace(*figures.fitted_limits(scores), PROFILE_POINTS)
    profiles = {}
    for agent, mine in strata.items():
        low, high = percentile_interval(
            bootstrap_distribution(mine, lambda resampled: performance_profile(resampled, taus))
        )
        profiles[agent] = (performance_profile(mine, taus), low, high)
    return taus, profiles


def improvement_matrix(rows: list[dict], tracks: list[Track], order: Sequence[str]) -> np.ndarray:
    """P(row agent > column agent) on the tracks both entered; NaN on the diagonal and where none is shared."""
    rows = _current(rows, tracks)
    matrix = np.full((len(order), len(order)), np.nan)
    for i, x in enumerate(order):
        for j, y in enumerate(order):
            if i != j and (value := _improvement(rows, x, y, tracks)) is not None:
                matrix[i, j] = value
    return matrix


def learning_curves(rows: list[dict], track: Track) -> dict[str, list[figures.CurvePoint]]:
    """Per agent, (mean samples used, median normalised score, its 25th and 75th percentile) over
    the seeds at each checkpoint index, then at the final evaluation; only agents whose ok runs
    report checkpoints, and only their ok runs (a failed run has no final score to end on)."""
    curves = {}
    rows = _of_track(trusted(rows), track)
    for agent in sorted({r["agent"] for r in rows}):
        runs = [r for r in rows if r["agent"] == agent and r["status"] == "ok" and r.get("checkpoints")]
        if not runs:
            continue
        stages = [[r["checkpoints"][k] for r in runs] for k in range(min(len(r["checkpoints"]) for r in runs))]
        stages.append(runs)  # the final evaluation: samples_used and normalised_score like a checkpoint's
        curves[agent] = [
            _curve_point([s["samples_used"] for s in at], [s["normalised_score"] for s in at]) for at in stages
        ]
    return curves


def _curve_point(samples: list[int], scores: list[float]) -> figures.CurvePoint:
    low, middle, high = np.percentile(scores, [25, 50, 75])
    return float(np.mean(samples)), float(middle), float(low), float(high)


def seeds_run(rows: list[dict], track: Track) -> list[int]:
    """The training seeds the rows hold for a track: what ran, not what the track file asks for."""
    return sorted({r["seed"] for r in _of_track(rows, track)})


PROVENANCE = (
    ("git commit", "git_commit"),
    ("rlbench", "rlbench_version"),
    ("server", "server_version"),
    ("leaderboard", "leaderboard_version"),
    ("protocol", "protocol_version"),
    ("Python", "python_version"),
    ("numpy", "numpy_version"),
    ("host", "hostname"),
)
"""(label, row field) of the provenance the header lists."""


def _plural(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("" if count == 1 else "s")


def _seen(rows: list[dict], field: str) -> str:
    """The one value of a field over the rows, or, where rows disagree, each value with its row count."""
    values = Counter("not recorded" if r.get(field) is None else str(r[field]) for r in rows)
    if len(values) == 1:
        return next(iter(values))
    return ", ".join(f"{value} ({_plural(count, 'row')})" for value, count in sorted(values.items()))


def provenance(rows: list[dict]) -> list[tuple[str, str]]:
    """(label, text): when the runs started and what ran them, as the rows record it."""
    started = sorted(r["started_at"] for r in rows if r.get("started_at"))
    when = f"{started[0]} to {started[-1]}" if started else "not recorded"
    if started and len(started) < len(rows):
        when += f" ({len(started)} of {_plural(len(rows), 'row')} record it)"
    return [("runs started", when), *((label, _seen(rows, field)) for label, field in PROVENANCE)]


def _failures(rows: list[dict], tracks: list[Track]) -> list[tuple[dict, Track]]:
    """The rows of the current tracks that did not end ok, each with its track."""
    by_key = {(t.name, t.version): t for t in tracks}
    return [
        (r, by_key[r["track"], r["track_version"]])
        for r in rows
        if r["status"] != "ok" and (r["track"], r["track_version"]) in by_key
    ]


# ---- text shared by the markdown and the page --------------------------------------------------------

INTRODUCTION = (
    "Normalised scores: 0 = the random agent, 1 = the best known score of the track. Per track, the "
    "interquartile mean (IQM) over training seeds with a 95% stratified-bootstrap interval; across "
    "tracks, over every run of the tracks an agent entered, resampling seeds within each track. "
    "A run that crashed, timed out, went over a limit or wrote no record counts at the track's floor "
    "(its lowest possible score, normalised) in every statistic."
)
TRACK_HEADER = [
    "rank",
    "agent",
    "IQM (normalised)",
    "95% CI",
    "mean score",
    "mean episode length",
    "terminated",
    "truncated",
    "failures",
    "ok runs",
]
OVERALL_HEADER = ["rank", "agent", "tracks", "IQM", "95% CI", "optimality gap", "P(improvement over random)"]
FAILURE_HEADER = ["agent", "track", "seed", "status", "counted as (normalised)", "detail"]

Cell = tuple[str, float | None]
"""A table cell's text, and the number its column sorts by (None: sorts as text)."""


def _rank_text(entries: list[Entry], entry: Entry) -> str:
    tied = sum(1 for other in entries if other.rank == entry.rank) > 1
    return f"={entry.rank}" if tied else str(entry.rank)


def _number(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _count(value: int | None) -> str:
    return "–" if value is None else str(value)


def _interval(ci: tuple[float, float]) -> str:
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]"


def _track_cells(entries: list[Entry], e: Entry) -> list[Cell]:
    return [
        (_rank_text(entries, e), e.rank),
        (f"{e.agent} {e.version} ({e.language})", None),
        (f"{e.iqm:.3f}", e.iqm),
        (_interval(e.ci), e.ci[0]),
        (_number(e.mean_score, 4), e.mean_score),
        (_number(e.mean_length, 1), e.mean_length),
        (_count(e.terminated), e.terminated),
        (_count(e.truncated), e.truncated),
        (_count(e.failures), e.failures),
        (f"{e.runs_ok}/{e.runs}", e.runs_ok / e.runs),
    ]


def _overall_cells(entries: list[Entry], e: Entry) -> list[Cell]:
    return [
        (_rank_text(entries, e), e.rank),
        (f"{e.agent} {e.version}", None),
        (str(e.tracks), e.tracks),
        (f"{e.iqm:.3f}", e.iqm),
        (_interval(e.ci), e.ci[0]),
        (_number(e.optimality_gap), e.optimality_gap),
        (_number(e.improvement), e.improvement),
    ]


def _failure_cells(row: dict, track: Track) -> list[Cell]:
    return [
        (row["agent"], None),
        (row["track"], None),
        (str(row["seed"]), row["seed"]),
        (row["status"], None),
        (f"{track.floor:.3f} (floor)", track.floor),
        (row["detail"], None),
    ]


def _seeds_text(rows: list[dict], track: Track) -> str:
    seeds = seeds_run(rows, track)
    listed = f" ({', '.join(map(str, seeds))})" if seeds else ""
    return f"{_plural(len(seeds), 'seed')} run{listed}; the track defines {track.seeds}"


def _track_facts(track: Track) -> str:
    return (
        f"Problem {track.problem}, access {track.access}, budget {track.budget:,} samples, "
        f"{track.episodes} evaluation episodes; scores: random {track.random_score:g}, "
        f"best known {track.best_score:g}, worst possible {track.worst_score:g}."
    )


# ---- leaderboard.md ------------------------------------------------------------------------------


def _cell(text) -> str:
    """Text for a markdown table cell: no newline or '|' of it can break the table."""
    return " ".join(str(text).split()).replace("|", "\\|")


COST_HEADER = ["track", "cells", "cell time (s)", "share", "slowest cell (s)", "slowest agent"]


def cost_cells(rows: list[dict], tracks: list[Track]) -> list[list[Cell]]:
    """Per track, slowest first: its cells and the seconds they took (each cell's start to its row),
    its share of the total, and its slowest cell: where a board's time goes."""
    timed = {t.key: [r for r in _of_track(rows, t) if r.get("cell_time_s") is not None] for t in tracks}
    total = sum(r["cell_time_s"] for mine in timed.values() for r in mine) or 1.0
    body = []
    for key, mine in sorted(timed.items(), key=lambda item: -sum(r["cell_time_s"] for r in item[1])):
        if not mine:
            continue
        seconds = sum(r["cell_time_s"] for r in mine)
        slowest = max(mine, key=lambda r: r["cell_time_s"])
        body.append(
            [
                (key, None),
                (str(len(mine)), len(mine)),
                (f"{seconds:.0f}", seconds),
                (f"{seconds / total:.0%}", seconds / total),
                (f"{slowest['cell_time_s']:.1f}", slowest["cell_time_s"]),
                (slowest["agent"], None),
            ]
        )
    return body


def _markdown_table(header: list[str], body: Iterable[list[Cell]], empty: str = "no runs yet") -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows = ["| " + " | ".join(_cell(text) for text, _ in cells) + " |" for cells in body]
    return lines + (rows or ["| – | " + empty + " |" + " |" * (len(header) - 2)])


def markdown(rows: list[dict], tracks: list[Track], ranked: Standings) -> str:
    lines = ["# rlbench leaderboard", "", INTRODUCTION, "", f"Ranking: {RANK_RULE}", "", "## Provenance", ""]
    lines += _markdown_table(["what", "as the rows record it"], [[(k, None), (v, None)] for k, v in provenance(rows)])
    overall = ranked.overall
    lines += ["", "## Across tracks", "", "Over the tracks each agent entered.", ""]
    lines += _markdown_table(OVERALL_HEADER, [_overall_cells(overall, e) for e in overall])
    if overall:
        lines += ["", *(f"![{name}]({FIGURES}/{name}.svg)" for name in AGGREGATE_FIGURES)]
    for track in tracks:
        entries = ranked.tracks[track.key]
        lines += ["", f"## {track.key}", "", _cell(track.description), "", _track_facts(track), ""]
        lines += [f"Seeds: {_seeds_text(rows, track)}.", ""]
        lines += _markdown_table(TRACK_HEADER, [_track_cells(entries, e) for e in entries])
        if entries:
            lines += ["", f"![{track.key}]({FIGURES}/track-{track.key}.svg)"]
    lines += ["", "## What the cells cost", "", COST_TEXT, ""]
    lines += _markdown_table(COST_HEADER, cost_cells(rows, tracks))
    failures = _failures(rows, tracks)
    if failures:
        lines += ["", "## Runs that did not finish cleanly", ""]
        lines += _markdown_table(FAILURE_HEADER, [_failure_cells(r, track) for r, track in failures])
    return "\n".join(lines) + "\n"


# ---- index.html ------------------------------------------------------------------------------------

AGGREGATE_FIGURES = ("aggregates", "profiles", "improvement")
CAPTIONS = {
    "aggregates": "IQM, median, mean and optimality gap of each agent's normalised scores over the "
    "tracks it entered (failed runs at the floor), each with its 95% stratified-bootstrap interval "
    "(bar) and point estimate (black tick). Agents that entered different tracks are measured on "
    "different tracks. Dashed lines: 0 (random) and 1 (best known). Lower optimality gap is better.",
    "profiles": "Performance profiles: the fraction of an agent's runs whose normalised score is above "
    "tau, averaged over the tracks it entered, with a 95% stratified-bootstrap band. Taus span the "
    "scores of ok runs; a run counted at a floor below them is below every tau shown.",
    "improvement": "Probability of improvement: P(X > Y), the chance that a run of the row's agent X "
    "scores above a run of the column's agent Y on the same track, averaged over the tracks both "
    "entered (ties count one half). Blank: no shared track.",
    "track": "Each agent's IQM over seeds (black tick) and its 95% bootstrap interval (bar); the axis "
    "holds every interval. Dashed lines: 0 (random) and 1 (best known).",
    "curves": "Learning curves: normalised score against samples used, the median over the ok runs' "
    "seeds at each checkpoint the agent asked for (SPEC.md 7.7), ending at its final evaluation; "
    "the band spans the 25th to 75th percentile over seeds.",
}

SCRIPT = """
// Sort a table by the column whose header is clicked (again: the other way).
for (const table of document.querySelectorAll("table")) {
  table.querySelectorAll("th").forEach((header, column) => header.addEventListener("click", () => {
    const body = table.tBodies[0], rows = Array.from(body.rows);
    const key = (row) => {
      const cell = row.cells[column], value = parseFloat(cell.dataset.value);
      return "value" in cell.dataset ? (Number.isNaN(value) ? -Infinity : value) : cell.textContent;
    };
    const up = header.dataset.order !== "up";
    header.dataset.order = up ? "up" : "down";
    rows.sort((a, b) => {
      const x = key(a), y = key(b);
      const order = typeof x === "number" ? x - y : String(x).localeCompare(String(y));
      return up ? order : -order;
    });
    body.append(...rows);
  }));
}
// For check_page: how many figures the browser loaded, written into the DOM it dumps.
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  document.body.dataset.images = images.length;
  document.body.dataset.imagesLoaded = images.filter((image) => image.complete && image.naturalWidth > 0).length;
});
"""
SCRIPT_HASH = base64.b64encode(hashlib.sha256(SCRIPT.encode()).digest()).decode()
# Defence in depth behind the escaping: the browser runs no script but SCRIPT and loads nothing
# but images beside the page, so a description or detail that slipped through could not act.
POLICY = (
    f"default-src 'none'; script-src 'sha256-{SCRIPT_HASH}'; style-src 'unsafe-inline'; img-src 'self'; "
    "base-uri 'none'; form-action 'none'"
)

STYLE = """body{font-family:sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:0.5rem 0 1.5rem}td,th{border:1px solid #ccc;padding:0.2rem 0.5rem;text-align:left}
th{background:#f3f3f3;cursor:pointer}th[data-order=up]::after{content:" \\25B2"}th[data-order=down]::after{content:" \\25BC"}
td[data-value]{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1rem 0}figure img{max-width:100%;height:auto}figcaption{font-size:0.9rem;color:#555;max-width:50rem}
.rule{border-left:4px solid #4a7fb5;padding:0.3rem 0.8rem;background:#f5f8fc}
dl.provenance{display:grid;grid-template-columns:max-content 1fr;gap:0.1rem 1rem}dl.provenance dt{font-weight:bold}
details.run{border-bottom:1px solid #eee;padding:0.2rem 0}details.run pre{white-space:pre-wrap;word-break:break-all;
background:#f6f6f6;padding:0.4rem}section.track{border-top:2px solid #ddd;margin-top:2rem}"""


def _e(text) -> str:
    return html.escape(str(text))


def _table(header: list[str], body: Iterable[list[Cell]]) -> str:
    """A table whose numeric cells carry their value (data-value) for the sorting script."""
    head = "".join(f"<th>{_e(h)}</th>" for h in header)

    def cell(text: str, value: float | None) -> str:
        number = "" if value is None else f' data-value="{value!r}"'
        return f"<td{number}>{_e(text)}</td>"

    rows = "".join("<tr>" + "".join(cell(*c) for c in cells) + "</tr>" for cells in body)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def _figure(name: str, caption: str) -> str:
    return f'<figure><img src="{FIGURES}/{quote(name)}.svg" alt="{_e(caption)}"><figcaption>{_e(caption)}</figcaption></figure>'


def _header(rows: list[dict], tracks: list[Track]) -> str:
    facts = "".join(f"<dt>{_e(label)}</dt><dd>{_e(text)}</dd>" for label, text in provenance(rows))
    seeds = "".join(f"<dt>{_e(t.key)}</dt><dd>{_e(_seeds_text(rows, t))}</dd>" for t in tracks)
    return (
        f"<h1>rlbench leaderboard</h1><p>{_e(INTRODUCTION)}</p>"
        f'<p class="rule" id="rank-rule"><strong>Ranking.</strong> {_e(RANK_RULE)}</p>'
        f'<h2>Provenance</h2><dl class="provenance">{facts}</dl>'
        f'<h3>Seeds run per track</h3><dl class="provenance">{seeds}</dl>'
    )


def _overall_section(overall: list[Entry]) -> str:
    parts = ["<h2>Across tracks</h2>", _table(OVERALL_HEADER, [_overall_cells(overall, e) for e in overall])]
    if overall:
        parts += [_figure(name, CAPTIONS[name]) for name in AGGREGATE_FIGURES]
    return "".join(parts)


def _track_section(rows: list[dict], track: Track, entries: list[Entry], curves: bool) -> str:
    parts = [
        f'<section class="track" id="{_e(track.key)}"><h2>{_e(track.key)}</h2>',
        f"<p>{_e(track.description)}</p><p>{_e(_track_facts(track))} Seeds: {_e(_seeds_text(rows, track))}.</p>",
    ]
    if entries:
        parts.append(_figure(f"track-{track.key}", CAPTIONS["track"]))
    parts.append(_table(TRACK_HEADER, [_track_cells(entries, e) for e in entries]))
    if curves:
        parts.append("<h3>Learning curves</h3>" + _figure(f"curves-{track.key}", CAPTIONS["curves"]))
    return "".join(parts) + "</section>"


def _hashes(rows: list[dict], agent: str) -> str:
    """The agent's folder hashes the rows hold, shortened; each with its row count if they differ."""
    shortened = [{"hash": (r.get("agent_hash") or "")[:19] or None} for r in rows if r["agent"] == agent]
    return _seen(shortened, "hash") if shortened else "no runs"


def _folder_link(agent: Agent, out: Path) -> str:
    """A link to the agent's folder, relative to the page so that the folder and `out` can move together."""
    relative = Path(os.path.relpath(agent.folder, out)).as_posix()
    return f'<a href="{_e(quote(relative))}">{_e(relative)}</a>'


def _agents_section(rows: list[dict], agents: list[Agent], out: Path) -> str:
    """Every agent of the manifests and of the rows: a row's agent may have left the agents folder."""
    known = {agent.name: agent for agent in agents}
    body = []
    for name in sorted(known.keys() | {r["agent"] for r in rows}):
        latest: dict = next((r for r in reversed(rows) if r["agent"] == name), {})
        agent = known.get(name)
        cells = [
            _e(name),
            _e(agent.description if agent else ""),
            _e(agent.language if agent else latest.get("language", "–")),
            _e(agent.version if agent else latest.get("agent_version", "–")),
            f"<code>{_e(_hashes(rows, name))}</code>",
            _folder_link(agent, out) if agent else "– (no manifest loaded)",
        ]
        body.append("<tr>" + "".join(f"<td>{cell}</td>" for cell in cells) + "</tr>")
    head = "".join(f"<th>{h}</th>" for h in ("agent", "description", "language", "version", "agent hash", "folder"))
    return f'<h2 id="agents">Agents</h2><table><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'


COST_TEXT = (
    "Seconds from each cell's start to its row (build, server, agent and evaluation), summed per track; "
    "with several workers the board's wall time is about the total over the workers."
)


def _cost_section(rows: list[dict], tracks: list[Track]) -> str:
    return f'<h2 id="cost">What the cells cost</h2><p>{_e(COST_TEXT)}</p>' + _table(
        COST_HEADER, cost_cells(rows, tracks)
    )


def _failures_section(rows: list[dict], tracks: list[Track]) -> str:
    failures = _failures(rows, tracks)
    if not failures:
        return '<h2 id="failures">Failures</h2><p>Every run ended ok.</p>'
    return '<h2 id="failures">Failures</h2><p>Each counts at its track\'s floor in every statistic.</p>' + _table(
        FAILURE_HEADER, [_failure_cells(r, track) for r, track in failures]
    )


def _counted_text(row: dict, track: Track | None) -> str:
    if track is None:
        return "– (not a current track)"
    return f"{counted(row, track):.3f}" + ("" if row["status"] == "ok" else " (floor)")


def _run(row: dict, track: Track | None) -> str:
    """One run: a summary line, and on opening how to reproduce it and what it committed to."""
    summary = (
        f"{row['agent']} {row['agent_version']} · {row['track']}-v{row['track_version']} · seed {row['seed']} · "
        f"{row['status']} · score {_number(row.get('score'), 4)} · counted as {_counted_text(row, track)}"
    )
    facts = [
        ("started at", row.get("started_at") or "not recorded"),
        ("evaluation seed commitment", row.get("eval_seed_commitment") or "–"),
        ("samples used", f"{row.get('samples_used') or 0:,} of {row.get('budget') or 0:,}"),
        ("wall time (s)", _number(row.get("wall_time_s"), 2)),
        ("agent arguments", " ".join(row.get("args") or []) or "–"),
        ("detail", row.get("detail") or "–"),
    ]
    command = row.get("command") or "not recorded (a row from before commands were recorded)"
    return (
        f'<details class="run"><summary>{_e(summary)}</summary><p>Reproduce:</p><pre><code>{_e(command)}</code></pre>'
        f'<dl class="provenance">{"".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in facts)}</dl></details>'
    )


def page(
    rows: list[dict], tracks: list[Track], agents: list[Agent], out: Path, ranked: Standings, curves: set[str]
) -> str:
    """The static page; `curves` holds the keys of the tracks that have a learning-curve figure."""
    by_key = {(t.name, t.version): t for t in tracks}
    runs = "".join(_run(r, by_key.get((r["track"], r["track_version"]))) for r in rows)
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{POLICY}">'
        f"<title>rlbench leaderboard</title><style>{STYLE}</style></head><body>"
        + _header(rows, tracks)
        + _overall_section(ranked.overall)
        + "".join(_track_section(rows, t, ranked.tracks[t.key], t.key in curves) for t in tracks)
        + _agents_section(rows, agents, out)
        + _failures_section(rows, tracks)
        + _cost_section(rows, tracks)
        + f'<h2 id="runs">Every run ({len(rows)})</h2>{runs}'
        + f"<script>{SCRIPT}</script></body></html>\n"
    )


# ---- the figures and the files ---------------------------------------------------------------------


def write_figures(out: Path, rows: list[dict], tracks: list[Track], ranked: Standings) -> set[str]:
    """Draw every figure into out/figures (removing those no longer drawn); returns the keys of
    the tracks that got a learning-curve figure."""
    folder = out / FIGURES
    palette = figures.colours(r["agent"] for r in rows)
    written = []
    order = [e.agent for e in ranked.overall]
    if order:
        taus, profiles = performance_profiles(rows, tracks, order)
        written += [
            figures.save(
                figures.interval_panel(aggregate_estimates(rows, tracks, order), palette), folder / "aggregates.svg"
            ),
            figures.save(figures.performance_profiles(taus, profiles, palette), folder / "profiles.svg"),
            figures.save(
                figures.improvement_matrix(order, improvement_matrix(rows, tracks, order)), folder / "improvement.svg"
            ),
        ]
    with_curves = set()
    for track in tracks:
        entries = [(e.agent, e.iqm, e.ci) for e in ranked.tracks[track.key]]
        if entries:
            written.append(figures.save(figures.track_intervals(entries, palette), folder / f"track-{track.key}.svg"))
        if curves := learning_curves(rows, track):
            curves = {name: curves[name] for name, _, _ in entries if name in curves}  # the legend in rank order
            written.append(
                figures.save(figures.learning_curves(curves, track.budget, palette), folder / f"curves-{track.key}.svg")
            )
            with_curves.add(track.key)
    for stale in set(folder.glob("*.svg")) - set(written):  # a track no longer shown, or no longer curved
        stale.unlink()
    return with_curves


CSV_FIELDS = (
    "agent",
    "agent_version",
    "agent_hash",
    "track",
    "track_version",
    "seed",
    "status",
    "score",
    "normalised_score",
    "mean_episode_length",
    "terminated",
    "truncated",
    "failures",
    "samples_used",
    "cell_time_s",
    "started_at",
    "git_commit",
    "command",
)
"""A row's columns in cells.csv: what the tables are computed from, small enough to publish."""


def write_cells(path: Path, rows: list[dict], tracks: list[Track]) -> None:
    """The rows of the current tracks as CSV, one per cell (empty where a row has no value)."""
    current = _current(rows, tracks)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(current)


def write(
    out: Path, rows: list[dict], tracks: list[Track], agents: list[Agent], ranked: Standings | None = None
) -> tuple[Path, Path]:
    """Write out/leaderboard.md, out/index.html, out/cells.csv and the figures in out/figures;
    returns the two pages. `ranked` is `standings(rows, tracks)`, computed here if not given."""
    out.mkdir(parents=True, exist_ok=True)
    ranked = ranked or standings(rows, tracks)
    curves = write_figures(out, rows, tracks, ranked)
    write_cells(out / "cells.csv", rows, tracks)
    (out / "leaderboard.md").write_text(markdown(rows, tracks, ranked))
    (out / "index.html").write_text(page(rows, tracks, agents, out, ranked, curves))
    return out / "leaderboard.md", out / "index.html"

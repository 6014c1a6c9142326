"""The leaderboard's outputs: `leaderboard.md` and a static, self-contained `index.html`.

Every row of a track enters its statistics: an `ok` row with its normalised score, any other
(crash, timeout, memory, over_budget, build_failed) at the track's floor, the normalised
`worst_score`, so that failing on the seeds it would lose never lifts an agent. Failed rows are
listed with their status and what they counted as. Normalised scores: 0 is the track's random
score, 1 its best known score.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rlbench_leaderboard.manifest import Track
from rlbench_leaderboard.statistics import (
    iqm,
    optimality_gap,
    probability_of_improvement,
    stratified_bootstrap_ci,
    tie_groups,
)

BASELINE_AGENT = "random"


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
    optimality_gap: float | None = None
    improvement: float | None = None
    tracks: int = 1
    rank: int = 0


def trusted(rows: list[dict]) -> list[dict]:
    """The rows the statistics may use: none of an agent that ran without the sandbox."""
    return [r for r in rows if r.get("sandbox") is not False]


def counted(row: dict, track: Track) -> float:
    """A row's normalised score as the statistics count it: the floor unless the cell ended ok."""
    return row["normalised_score"] if row["status"] == "ok" else track.floor


def _counted_scores(rows: list[dict], agent: str, track: Track) -> list[float]:
    return [
        counted(r, track)
        for r in rows
        if r["agent"] == agent and r["track"] == track.name and r["track_version"] == track.version
    ]


def per_track(rows: list[dict], track: Track) -> list[Entry]:
    """The entries of one track, ranked, with ties sharing a rank."""
    rows = [r for r in trusted(rows) if r["track"] == track.name and r["track_version"] == track.version]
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
        )
    return _ranked(entries)


def across_tracks(rows: list[dict], tracks: list[Track]) -> list[Entry]:
    """Per agent over the tracks it entered: IQM, optimality gap and P(improvement over random)."""
    current = {(t.name, t.version) for t in tracks}
    rows = [r for r in trusted(rows) if (r["track"], r["track_version"]) in current]
    entries = {}
    for agent in sorted({r["agent"] for r in rows}):
        mine = [r for r in rows if r["agent"] == agent]
        entered = [t for t in tracks if any(r["track"] == t.name for r in mine)]
        strata = [_counted_scores(rows, agent, track) for track in entered]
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
        shared = [t for t in entered if _counted_scores(rows, BASELINE_AGENT, t)]
        if agent != BASELINE_AGENT and shared:
            entry.improvement = probability_of_improvement(
                [_counted_scores(rows, agent, t) for t in shared],
                [_counted_scores(rows, BASELINE_AGENT, t) for t in shared],
            )
        entries[agent] = entry
    return _ranked(entries)


def _ranked(entries: dict[str, Entry]) -> list[Entry]:
    ranks = tie_groups([(name, e.iqm, e.ci) for name, e in entries.items()])
    ordered = []
    for rank, name in ranks:
        entries[name].rank = rank
        ordered.append(entries[name])
    return ordered


def _rank_text(entries: list[Entry], entry: Entry) -> str:
    tied = sum(1 for other in entries if other.rank == entry.rank) > 1
    return f"={entry.rank}" if tied else str(entry.rank)


def _number(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _failures(rows: list[dict], tracks: list[Track]) -> list[tuple[dict, Track]]:
    """The rows of the current tracks that did not end ok, each with its track."""
    by_key = {(t.name, t.version): t for t in tracks}
    return [
        (r, by_key[r["track"], r["track_version"]])
        for r in rows
        if r["status"] != "ok" and (r["track"], r["track_version"]) in by_key
    ]


def _cell(text) -> str:
    """Text for a markdown table cell: no newline or '|' of it can break the table."""
    return " ".join(str(text).split()).replace("|", "\\|")


INTRODUCTION = (
    "Normalised scores: 0 = the random agent, 1 = the best known score of the track. IQM over training "
    "seeds with a 95% stratified-bootstrap interval; agents whose intervals overlap share a rank (=). "
    "A run that crashed, timed out, went over a limit or wrote no record counts at the track's floor "
    "(its lowest possible score, normalised) in every statistic."
)


def markdown(rows: list[dict], tracks: list[Track]) -> str:
    lines = ["# rlbench leaderboard", "", INTRODUCTION, ""]
    for track in tracks:
        entries = per_track(rows, track)
        lines += [
            f"## {track.key}: {track.problem}, {track.access}, budget {track.budget:,}",
            "",
            track.description,
            "",
            "| rank | agent | IQM (normalised) | 95% CI | mean score | ok runs |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {_rank_text(entries, e)} | {_cell(e.agent)} {_cell(e.version)} ({_cell(e.language)}) | "
            f"{e.iqm:.3f} | [{e.ci[0]:.3f}, {e.ci[1]:.3f}] | {_number(e.mean_score, 4)} | {e.runs_ok}/{e.runs} |"
            for e in entries
        ] or ["| – | no runs yet | | | | |"]
        lines.append("")
    overall = across_tracks(rows, tracks)
    lines += [
        "## Across tracks",
        "",
        "Over the tracks each agent entered; P(improvement) is over the random agent on the tracks both ran.",
        "",
        "| rank | agent | tracks | IQM | 95% CI | optimality gap | P(improvement) |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {_rank_text(overall, e)} | {_cell(e.agent)} {_cell(e.version)} | {e.tracks} | {e.iqm:.3f} | "
        f"[{e.ci[0]:.3f}, {e.ci[1]:.3f}] | {_number(e.optimality_gap)} | {_number(e.improvement)} |"
        for e in overall
    ]
    failures = _failures(rows, tracks)
    if failures:
        lines += [
            "",
            "## Runs that did not finish cleanly",
            "",
            "| agent | track | seed | status | counted as (normalised) | detail |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {_cell(r['agent'])} | {_cell(r['track'])} | {r['seed']} | {_cell(r['status'])} | "
            f"{track.floor:.3f} (floor) | {_cell(r['detail'])} |"
            for r, track in failures
        ]
    return "\n".join(lines) + "\n"


def _bars(entries: list[Entry]) -> str:
    """Inline SVG: a bar per agent from 0 to its IQM, and its interval as a whisker (axis -0.25 to 1.25)."""
    width, left, row = 560, 170, 26
    low, high = -0.25, 1.25

    def x(value: float) -> float:
        return left + (min(max(value, low), high) - low) / (high - low) * (width - left - 10)

    height = row * len(entries) + 24
    parts = [f'<svg role="img" width="{width}" height="{height}" viewBox="0 0 {width} {height}">']
    for tick in (0.0, 0.5, 1.0):
        parts.append(
            f'<line x1="{x(tick):.1f}" y1="0" x2="{x(tick):.1f}" y2="{height - 18}" class="tick"/>'
            f'<text x="{x(tick):.1f}" y="{height - 4}" text-anchor="middle">{tick:g}</text>'
        )
    for i, e in enumerate(entries):
        y = i * row + 4
        bar_start, bar_end = sorted((x(0.0), x(e.iqm)))
        parts.append(
            f'<text x="{left - 8}" y="{y + 14}" text-anchor="end">{html.escape(e.agent)}</text>'
            f'<rect x="{bar_start:.1f}" y="{y + 3}" width="{bar_end - bar_start:.1f}" height="14" class="bar"/>'
            f'<line x1="{x(e.ci[0]):.1f}" y1="{y + 10}" x2="{x(e.ci[1]):.1f}" y2="{y + 10}" class="ci"/>'
        )
    parts.append("</svg>")
    return "".join(parts)


CURVE_COLOURS = ("#4a7fb5", "#d9822b", "#3d9a50", "#b03a48", "#7b5ea7", "#6b6b6b")


def learning_curves(rows: list[dict], track: Track) -> dict[str, list[tuple[float, float]]]:
    """Per agent, (samples used, median normalised score over seeds) at each checkpoint index,
    then at the final evaluation; only agents whose ok runs report checkpoints."""
    curves = {}
    for agent in sorted({r["agent"] for r in rows}):
        runs = [
            r
            for r in rows
            if r["agent"] == agent
            and r["track"] == track.name
            and r["track_version"] == track.version
            and r["status"] == "ok"
            and r.get("checkpoints")
        ]
        if not runs:
            continue
        points = []
        for k in range(min(len(r["checkpoints"]) for r in runs)):
            at = [r["checkpoints"][k] for r in runs]
            points.append(
                (float(np.mean([c["samples_used"] for c in at])), float(np.median([c["normalised_score"] for c in at])))
            )
        points.append(
            (float(np.mean([r["samples_used"] for r in runs])), float(np.median([r["normalised_score"] for r in runs])))
        )
        curves[agent] = points
    return curves


def _curves_svg(curves: dict[str, list[tuple[float, float]]], budget: int) -> str:
    """Inline SVG: normalised score (median over seeds) against samples used, one line per agent."""
    width, height, left, bottom = 560, 220, 40, 30
    low, high = -0.25, 1.25
    right = max(budget, max(x for points in curves.values() for x, _ in points), 1)

    def xy(x: float, y: float) -> str:
        px = left + x / right * (width - left - 130)
        py = 10 + (high - min(max(y, low), high)) / (high - low) * (height - bottom - 10)
        return f"{px:.1f},{py:.1f}"

    parts = [f'<svg role="img" class="curves" width="{width}" height="{height}" viewBox="0 0 {width} {height}">']
    for tick in (0.0, 0.5, 1.0):
        x0, y = xy(0, tick).split(",")
        x1, _ = xy(right, tick).split(",")
        parts.append(
            f'<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" class="tick"/>'
            f'<text x="{left - 4}" y="{float(y) + 4:.1f}" text-anchor="end">{tick:g}</text>'
        )
    x_end, y_axis = xy(right, low).split(",")
    parts.append(f'<text x="{x_end}" y="{float(y_axis) + 16:.1f}" text-anchor="end">{right:,} samples</text>')
    for i, (agent, points) in enumerate(curves.items()):
        colour = CURVE_COLOURS[i % len(CURVE_COLOURS)]
        path = " ".join(xy(x, y) for x, y in points)
        parts.append(
            f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>'
            f'<text x="{width - 125}" y="{20 + 16 * i}" fill="{colour}">{html.escape(agent)}</text>'
        )
    parts.append("</svg>")
    return "".join(parts)


def _table(header: list[str], body: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(cell)}</td>" for cell in row) + "</tr>" for row in body)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def _curve_block(rows: list[dict], track: Track) -> str:
    curves = learning_curves(rows, track)
    if not curves:
        return ""
    return (
        "<h3>Learning curves</h3><p>Normalised score (median over seeds) at each checkpoint the agent "
        "asked for (SPEC.md 7.7), ending at its final evaluation.</p>" + _curves_svg(curves, track.budget)
    )


STYLE = """body{font-family:sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;color:#222}
table{border-collapse:collapse;margin:0.5rem 0 1.5rem}td,th{border:1px solid #ccc;padding:0.2rem 0.5rem;text-align:left}
th{background:#f3f3f3}.bar{fill:#4a7fb5}.ci{stroke:#111;stroke-width:2}.tick{stroke:#bbb}svg text{font-size:12px}
details{margin-bottom:2rem}"""


def _counted_text(row: dict, track: Track | None) -> str:
    if track is None:
        return "– (not a current track)"
    return f"{counted(row, track):.3f}" + ("" if row["status"] == "ok" else " (floor)")


def page(rows: list[dict], tracks: list[Track]) -> str:
    """The static page: per-track tables with score bars, the cross-track table, and every run."""
    sections = []
    for track in tracks:
        entries = per_track(rows, track)
        body = [
            [
                _rank_text(entries, e),
                f"{e.agent} {e.version} ({e.language})",
                f"{e.iqm:.3f}",
                f"[{e.ci[0]:.3f}, {e.ci[1]:.3f}]",
                _number(e.mean_score, 4),
                f"{e.runs_ok}/{e.runs}",
            ]
            for e in entries
        ]
        sections.append(
            f'<section class="track"><h2>{html.escape(track.key)}</h2>'
            f"<p>{html.escape(track.description)} Problem {html.escape(track.problem)}, access "
            f"{html.escape(track.access)}, budget {track.budget:,}, {track.episodes} evaluation episodes, "
            f"{track.seeds} seeds.</p>"
            + _table(["rank", "agent", "IQM (normalised)", "95% CI", "mean score", "ok runs"], body)
            + (_bars(entries) if entries else "")
            + _curve_block(rows, track)
            + "</section>"
        )
    overall = across_tracks(rows, tracks)
    overall_table = _table(
        ["rank", "agent", "tracks", "IQM", "95% CI", "optimality gap", "P(improvement)"],
        [
            [
                _rank_text(overall, e),
                f"{e.agent} {e.version}",
                str(e.tracks),
                f"{e.iqm:.3f}",
                f"[{e.ci[0]:.3f}, {e.ci[1]:.3f}]",
                _number(e.optimality_gap),
                _number(e.improvement),
            ]
            for e in overall
        ],
    )
    by_key = {(t.name, t.version): t for t in tracks}
    runs = _table(
        [
            "agent",
            "track",
            "seed",
            "status",
            "score",
            "counted as (normalised)",
            "samples used",
            "wall time (s)",
            "commitment",
            "detail",
        ],
        [
            [
                f"{r['agent']} {r['agent_version']}",
                f"{r['track']}-v{r['track_version']}",
                str(r["seed"]),
                r["status"],
                _number(r["score"], 4),
                _counted_text(r, by_key.get((r["track"], r["track_version"]))),
                str(r["samples_used"] or 0),
                _number(r["wall_time_s"], 2),
                (r["eval_seed_commitment"] or "")[:19],
                r["detail"],
            ]
            for r in rows
        ],
    )
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8"><title>rlbench leaderboard</title>'
        f"<style>{STYLE}</style></head><body><h1>rlbench leaderboard</h1>"
        f"<p>{html.escape(INTRODUCTION)} Bars and whiskers draw the IQM and its interval.</p>"
        + "".join(sections)
        + f"<h2>Across tracks</h2>{overall_table}"
        + f"<details><summary>Every run ({len(rows)})</summary>{runs}</details></body></html>\n"
    )


def write(out: Path, rows: list[dict], tracks: list[Track]) -> tuple[Path, Path]:
    (out / "leaderboard.md").write_text(markdown(rows, tracks))
    (out / "index.html").write_text(page(rows, tracks))
    return out / "leaderboard.md", out / "index.html"

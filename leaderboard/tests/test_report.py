"""The leaderboard's statistics, rank rule, figures, tables and page, from synthetic rows."""

import csv
import html
import itertools
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from rlbench_leaderboard import check_page, figures, report
from rlbench_leaderboard.manifest import Agent, Track
from rlbench_leaderboard.statistics import (
    RANK_RULE,
    interval_ranks,
    iqm,
    optimality_gap,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

# random 7, best 18, worst 0: the floor is (0 - 7) / 11 = -0.636
TINY = Track(
    name="tiny",
    version=3,
    problem="kakade-two-state-v1",
    access="reset",
    budget=1000,
    episodes=3,
    seeds=5,
    time_limit_s=60,
    memory_mb=2048,
    random_score=7.0,
    best_score=18.0,
    worst_score=0.0,
    description="Kakade's two-state MDP.",
)
OTHER = Track(**{**TINY.__dict__, "name": "other", "version": 1, "description": "Another track."})


def row(agent: str, seed: int, normalised: float = 0.5, track: Track = TINY, status: str = "ok", **fields) -> dict:
    """A results.jsonl row of `agent` on `track` with that normalised score (None of it unless ok)."""
    ok = status == "ok"
    return {
        "agent": agent,
        "agent_version": "1.0",
        "language": "python",
        "track": track.name,
        "track_version": track.version,
        "seed": seed,
        "status": status,
        "detail": "" if ok else "exit code 3",
        "score": track.random_score + normalised * (track.best_score - track.random_score) if ok else None,
        "normalised_score": normalised if ok else None,
        "samples_used": track.budget,
        "budget": track.budget,
        "checkpoints": [],
        "wall_time_s": 1.0,
        "eval_seed_commitment": "sha256:" + "ab" * 32,
        "started_at": f"2026-12-21T01:0{seed}:00Z",
        "git_commit": "0123abc",
        "rlbench_version": "0.4.0",
        "server_version": "0.4.1",
        "leaderboard_version": "0.1.0",
        "protocol_version": 1,
        "python_version": "3.11.2",
        "numpy_version": "2.1.0",
        "agent_hash": "sha256:" + "cd" * 32,
        "command": f"cd agents/{agent} && rlbench run --seed {seed} -- python agent.py",
        **fields,
    }


def agent(name: str, folder: Path, description: str = "") -> Agent:
    return Agent(
        name=name,
        version="1.0",
        language="python",
        folder=folder,
        build="",
        run=("python", "agent.py"),
        access=("reset",),
        tracks=(("*", ()),),
        description=description,
    )


def entries(*intervals: tuple[str, float, float, float]) -> list[tuple[str, float, tuple[float, float]]]:
    return [(name, point, (low, high)) for name, point, low, high in intervals]


# ---- statistics, by hand ----------------------------------------------------------------------


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # mean of 3, 4, 5, 6
    assert iqm([0, 0, 1, 100]) == 0.5  # mean of 0, 1
    assert iqm([2.0, 4.0]) == 3.0  # nothing to trim from two
    assert iqm([5.0, 1.0, 3.0, 2.0, 4.0]) == 3.0  # one trimmed from each end of five: mean of 2, 3, 4


def test_optimality_gap_and_probability_of_improvement_by_hand():
    assert optimality_gap([0.5, 1.2, 0.0]) == pytest.approx((0.5 + 0.0 + 1.0) / 3)
    # Track 1: 0.5 beats 0.4 and ties 0.5 -> (1 + 0.5) / 2; track 2: 0 beats nothing -> 0.
    assert probability_of_improvement([[0.5], [0.0]], [[0.4, 0.5], [1.0]]) == pytest.approx((0.75 + 0.0) / 2)


def test_the_stratified_bootstrap_interval_matches_the_exact_bootstrap_distribution():
    strata = [[0.0, 1.0, 3.0], [10.0, 20.0]]
    # Every resample: 3^3 choices in the first stratum times 2^2 in the second, all equally likely.
    exact = np.array(
        [np.mean(a + b) for a in itertools.product(strata[0], repeat=3) for b in itertools.product(strata[1], repeat=2)]
    )
    low, high = stratified_bootstrap_ci(strata, np.mean, repetitions=20000)
    assert low == pytest.approx(np.percentile(exact, 2.5), abs=0.3)
    assert high == pytest.approx(np.percentile(exact, 97.5), abs=0.3)
    assert stratified_bootstrap_ci([[2.0, 2.0], [5.0]], iqm) == (3.0, 3.0)  # no spread, no width


def test_a_performance_profile_averages_the_fraction_above_tau_over_tracks():
    taus = np.array([-0.1, 0.25, 0.75])
    # Track 1: both above -0.1, one of two above 0.25 and 0.75; track 2: 0.5 above the first two.
    assert performance_profile([[0.0, 1.0], [0.5]], taus) == pytest.approx([1.0, 0.75, 0.25])


# ---- the rank rule ----------------------------------------------------------------------------------


def test_overlapping_intervals_share_a_rank():
    ranks = interval_ranks(
        entries(("a", 0.9, 0.8, 1.0), ("b", 0.85, 0.7, 0.95), ("c", 0.2, 0.1, 0.3), ("d", 0.15, 0.05, 0.25))
    )
    assert ranks == [(1, "a"), (1, "b"), (3, "c"), (3, "d")]


def test_a_chain_of_overlaps_ranks_by_what_lies_entirely_above():
    # A overlaps B, B overlaps C, A lies entirely above C: A and B first, C second (only A is above it).
    ranks = interval_ranks(entries(("c", 0.6, 0.5, 0.7), ("a", 0.9, 0.8, 1.0), ("b", 0.7, 0.6, 0.85)))
    assert ranks == [(1, "a"), (1, "b"), (2, "c")]


def test_separated_intervals_rank_apart_and_touching_ones_share():
    ranks = interval_ranks(
        entries(("a", 0.9, 0.8, 1.0), ("b", 0.5, 0.4, 0.6), ("c", 0.2, 0.1, 0.3), ("d", 0.35, 0.3, 0.4))
    )
    # d's interval touches b's and c's (touching is overlapping): d shares b's rank, c has b above it.
    assert ranks == [(1, "a"), (2, "b"), (2, "d"), (3, "c")]


def test_an_agent_is_listed_by_rank_before_iqm():
    # a's narrow interval lies below c's, b's wide one lies below nothing: b ranks above a despite its lower IQM.
    ranks = interval_ranks(entries(("a", 0.5, 0.49, 0.51), ("b", 0.45, 0.0, 0.9), ("c", 0.65, 0.6, 0.7)))
    assert ranks == [(1, "c"), (1, "b"), (2, "a")]


def test_the_tables_mark_shared_ranks_and_state_the_rule():
    rows = [row("a", s, 1.0 + 0.01 * s) for s in range(3)] + [row("b", s, 0.99 + 0.01 * s) for s in range(3)]
    rows += [row("c", s, 0.1 * s) for s in range(3)]
    ranked = report.standings(rows, [TINY])
    assert [(e.agent, e.rank) for e in ranked.tracks[TINY.key]] == [("a", 1), ("b", 1), ("c", 3)]
    text = report.markdown(rows, [TINY], ranked)
    assert "| =1 | a 1.0 (python) |" in text and "| =1 | b 1.0 (python) |" in text and "| 3 | c 1.0 (python) |" in text
    assert RANK_RULE in text
    page = report.page(rows, [TINY], [], Path("/out"), ranked, set())
    assert html.escape(RANK_RULE) in page


# ---- what counts ------------------------------------------------------------------------------------


def test_a_failed_row_counts_at_the_floor():
    rows = [row("a", 0, 1.0), row("a", 1, 1.0), row("a", 2, status="crash"), row("a", 3, status="timeout")]
    (entry,) = report.per_track(rows, TINY)
    assert TINY.floor == pytest.approx(-7 / 11)
    assert entry.iqm == pytest.approx((TINY.floor + 1.0) / 2)  # sorted: floor, floor, 1, 1; the middle two
    assert entry.mean_score == pytest.approx((18.0 + 18.0 + 0.0 + 0.0) / 4)  # raw: failures at worst_score
    assert (entry.runs_ok, entry.runs) == (2, 4)
    assert report.counted(rows[2], TINY) == TINY.floor


def test_a_row_run_without_the_sandbox_never_counts():
    unsandboxed = row("a", 0, 1.0, sandbox=False)
    assert report.per_track([unsandboxed], TINY) == [] and report.across_tracks([unsandboxed], [TINY]) == []


def test_episode_counts_are_summed_over_seeds_and_absent_ones_are_dashes():
    rows = [
        row("a", 0, episode_lengths=[10, 20], mean_episode_length=15.0, terminated=1, truncated=1, failures=None),
        row("a", 1, episode_lengths=[30], mean_episode_length=30.0, terminated=1, truncated=0, failures=None),
        row("old", 0),  # a row from before the counts were recorded
    ]
    by_agent = {e.agent: e for e in report.per_track(rows, TINY)}
    # Each run (seed) weighs the same: the mean of the runs' means.
    assert (by_agent["a"].mean_length, by_agent["a"].terminated, by_agent["a"].truncated) == (22.5, 2, 1)
    assert by_agent["a"].failures is None and by_agent["old"].mean_length is None
    line = next(
        line
        for line in report.markdown(rows, [TINY], report.standings(rows, [TINY])).splitlines()
        if "| a 1.0 (python)" in line
    )
    assert line.endswith("| 22.5 | 2 | 1 | – | 2/2 |")


def test_learning_curves_are_medians_over_seeds_with_an_interquartile_band():
    rows = [
        row("a", seed, final, checkpoints=[{"samples_used": 500, "normalised_score": at_half}])
        for seed, (at_half, final) in enumerate([(0.0, 0.4), (0.2, 0.8), (0.4, 1.2)])
    ]
    rows.append(row("a", 3, status="crash"))  # no final score: not on the curve
    assert report.learning_curves(rows, TINY) == {
        "a": [pytest.approx((500.0, 0.2, 0.1, 0.3)), pytest.approx((1000.0, 0.8, 0.6, 1.0))]
    }


def test_probability_of_improvement_is_over_the_tracks_both_entered():
    rows = [row("a", s, 1.0) for s in range(3)] + [row("b", s, 0.0) for s in range(3)]
    rows += [row("b", s, 1.0, track=OTHER) for s in range(3)] + [row("c", s, 1.0, track=OTHER) for s in range(3)]
    matrix = report.improvement_matrix(rows, [TINY, OTHER], ["a", "b", "c"])
    assert matrix[0, 1] == 1.0 and matrix[1, 0] == 0.0  # on tiny only
    assert matrix[1, 2] == 0.5 and matrix[2, 1] == 0.5  # on other only: ties
    assert np.isnan(matrix[0, 2]) and np.isnan(matrix[0, 0])  # no shared track; the diagonal


def test_the_aggregate_iqm_interval_is_the_tables():
    rows = [
        row(a, s, m + 0.1 * s, track=t) for a, m in (("a", 0.2), ("b", 0.6)) for t in (TINY, OTHER) for s in range(3)
    ]
    overall = report.across_tracks(rows, [TINY, OTHER])
    estimates = report.aggregate_estimates(rows, [TINY, OTHER], [e.agent for e in overall])
    for entry in overall:
        assert estimates[entry.agent]["IQM"] == (pytest.approx(entry.iqm), entry.ci)
    assert list(estimates["a"]) == ["IQM", "median", "mean", "optimality gap"]


# ---- figures ------------------------------------------------------------------------------------------


def test_a_tracks_axis_holds_an_iqm_far_below_random_and_its_interval():
    rows = [row("low", s, -1.372 + d) for s, d in enumerate([-0.5, 0.0, 0.0, 0.5])] + [row("high", 0, 0.9)]
    ranked = [(e.agent, e.iqm, e.ci) for e in report.per_track(rows, TINY)]
    low = next(entry for entry in ranked if entry[0] == "low")
    assert low[1] == pytest.approx(-1.372)
    figure = figures.track_intervals(ranked, figures.colours(["low", "high"]))
    left, right = figure.axes[0].get_xlim()
    assert left < low[2][0] <= low[1] <= low[2][1] and left < -1.872 and right > 1.0  # never clamped; 0 and 1 shown
    assert {line.get_xdata()[0] for line in figure.axes[0].get_lines() if line.get_linestyle() == "--"} == {0.0, 1.0}


def test_figures_are_written_referenced_and_deterministic(tmp_path):
    rows = [
        row(a, s, m + 0.1 * s, track=t, checkpoints=[{"samples_used": 500, "normalised_score": m / 2}])
        for a, m in (("random", 0.0), ("b", 0.7))
        for t in (TINY, OTHER)
        for s in range(3)
    ]
    markdown, page = report.write(tmp_path, rows, [TINY, OTHER], [])
    names = {
        "aggregates",
        "profiles",
        "improvement",
        "track-tiny-v3",
        "track-other-v1",
        "curves-tiny-v3",
        "curves-other-v1",
    }
    assert {p.stem for p in (tmp_path / "figures").glob("*.svg")} == names
    text = page.read_text()
    assert {f'<img src="figures/{name}.svg"' in text for name in names} == {True}
    assert check_page.figure_problems(page) == []
    assert "](figures/aggregates.svg)" in markdown.read_text()
    before = {p.name: p.read_bytes() for p in (tmp_path / "figures").iterdir()}
    report.write(tmp_path, rows, [TINY, OTHER], [])
    assert {p.name: p.read_bytes() for p in (tmp_path / "figures").iterdir()} == before
    report.write(tmp_path, rows, [TINY], [])  # a track no longer shown leaves no figure behind
    assert not (tmp_path / "figures/track-other-v1.svg").exists()


# ---- the page and the markdown ------------------------------------------------------------------------


def test_the_page_states_the_seeds_that_ran_not_the_tracks():
    rows = [row("a", s) for s in range(3)]
    text = report.page(rows, [TINY], [], Path("/out"), report.standings(rows, [TINY]), set())
    assert "3 seeds run (0, 1, 2); the track defines 5" in text
    assert "3 seeds run (0, 1, 2); the track defines 5" in report.markdown(rows, [TINY], report.standings(rows, [TINY]))


def test_the_page_shows_provenance_and_where_rows_disagree_each_value_with_its_count():
    rows = [row("a", 0), row("a", 1), row("a", 2, git_commit="fedcba9", numpy_version=None)]
    facts = dict(report.provenance(rows))
    assert facts["runs started"] == "2026-12-21T01:00:00Z to 2026-12-21T01:02:00Z"
    assert facts["git commit"] == "0123abc (2 rows), fedcba9 (1 row)"
    assert facts["numpy"] == "2.1.0 (2 rows), not recorded (1 row)"
    assert facts["server"] == "0.4.1" and facts["Python"] == "3.11.2" and facts["protocol"] == "1"
    text = report.page(rows, [TINY], [], Path("/out"), report.standings(rows, [TINY]), set())
    for value in (
        "0123abc (2 rows), fedcba9 (1 row)",
        "2026-12-21T01:00:00Z to 2026-12-21T01:02:00Z",
        "0.4.1",
        "3.11.2",
    ):
        assert value in text


def test_a_row_from_before_v2_still_makes_a_page():
    old = {key: value for key, value in row("a", 0).items() if key in {"agent", "agent_version", "language", "track"}}
    old.update(track_version=3, seed=0, status="ok", detail="", score=18.0, normalised_score=1.0, samples_used=10)
    ranked = report.standings([old], [TINY])
    text = report.page([old], [TINY], [], Path("/out"), ranked, set())
    assert "not recorded" in text and "a 1.0 (python)" in text


def test_a_detail_with_a_pipe_or_a_newline_cannot_break_the_markdown():
    failed = row("a", 0, status="crash", language="c", agent_version="1", detail="exit | 3\n| injected | row |")
    lines = [
        line
        for line in report.markdown([failed], [TINY], report.standings([failed], [TINY])).splitlines()
        if "exit" in line
    ]
    assert lines == ["| a | tiny | 0 | crash | -0.636 (floor) | exit \\| 3 \\| injected \\| row \\| |"]
    assert report._cell("a|b\nc") == "a\\|b c"


def test_hostile_text_is_escaped_and_no_script_but_the_pages_own_runs(tmp_path):
    hostile = "<script>alert(1)</script>"
    rows = [
        row("<script>", 0, detail=hostile, command=f"echo '{hostile}' & <img src=x onerror=alert(2)>"),
        row("b", 0, status="crash", detail=f'"><img src=x onerror=alert(3)>{hostile}'),
    ]
    agents = [agent("b", tmp_path / "agents/b", description=f"</td>{hostile}")]
    text = report.page(rows, [TINY], agents, tmp_path / "out", report.standings(rows, [TINY]), set())
    assert text.count("<script") == 1  # the page's own script, at the end
    assert re.search(r"<[^<>]*onerror", text) is None  # no tag of the text's made it
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "<td>&lt;script&gt;</td>" in text
    assert "script-src 'sha256-" in text  # and the policy runs no other script, should one slip through


def test_the_agents_section_links_each_folder_relative_to_the_page(tmp_path):
    rows = [row("b", 0), row("gone", 0)]
    agents = [agent("b", tmp_path / "agents/b", description="Value iteration on the tables.")]
    text = report.page(rows, [TINY], agents, tmp_path / "results/out", report.standings(rows, [TINY]), set())
    assert '<a href="../../agents/b">../../agents/b</a>' in text and "Value iteration on the tables." in text
    assert "sha256:cdcdcdcdcdcd" in text and "– (no manifest loaded)" in text  # the row's agent left the folder


def test_every_run_shows_its_reproduction_command_and_commitment():
    rows = [row("a", 0), row("a", 1, status="timeout", detail="killed at 60 s")]
    text = report.page(rows, [TINY], [], Path("/out"), report.standings(rows, [TINY]), set())
    assert text.count('<details class="run">') == 2
    assert html.escape("cd agents/a && rlbench run --seed 1 -- python agent.py") in text
    assert "sha256:" + "ab" * 32 in text
    failures = text.split('id="failures"')[1].split('id="runs"')[0]
    assert "killed at 60 s" in failures and "-0.636 (floor)" in failures and "timeout" in failures


@pytest.mark.skipif(not any(shutil.which(b) for b in check_page.BROWSERS), reason="no Chromium")
def test_headless_chromium_renders_a_synthetic_page_and_loads_every_figure(tmp_path):
    rows = [
        row(a, s, m + 0.1 * s, track=t)
        for a, m in (("random", 0.0), ("b", 0.7))
        for t in (TINY, OTHER)
        for s in range(3)
    ]
    rows.append(row("b", 3, status="crash"))
    _, page = report.write(tmp_path, rows, [TINY, OTHER], [agent("b", tmp_path / "agents/b", "<script>x</script>")])
    assert check_page.main(page) == 0
    assert check_page.png_size(tmp_path / "screenshot.png") == (1200, 1600)
    (tmp_path / "figures/profiles.svg").write_text("not an svg")
    assert check_page.figure_problems(page) == ["figure figures/profiles.svg is missing or not an SVG"]
    dom = check_page.render(page, tmp_path / "again.png")  # the browser, too, fails to decode it
    assert check_page.problems(dom, page.read_text()) == ["only 4 of 5 figures loaded"]


def test_the_cost_table_puts_the_track_that_took_longest_first_with_its_share_and_slowest_cell():
    rows = [
        row("a", 0, cell_time_s=2.0),
        row("b", 0, cell_time_s=4.0),
        row("a", 0, track=OTHER, cell_time_s=14.0),
        row("old", 0),  # a row from before cells were timed
    ]
    body = report.cost_cells(rows, [TINY, OTHER])
    assert [[text for text, _ in cells] for cells in body] == [
        ["other-v1", "1", "14", "70%", "14.0", "a"],
        [TINY.key, "2", "6", "30%", "4.0", "b"],
    ]
    assert "## What the cells cost" in report.markdown(rows, [TINY, OTHER], report.standings(rows, [TINY, OTHER]))


def test_no_two_of_twenty_agents_share_a_colour():
    palette = figures.colours(f"agent-{i}" for i in range(20))
    assert len(set(palette.values())) == 20


def test_cells_csv_holds_one_line_per_current_row_with_its_reproduction_command(tmp_path):
    rows = [
        row("a", 0, 0.25, cell_time_s=2.0, command="cd agents/a && rlbench run ... -- python agent.py"),
        row("a", 1, status="crash", command='echo "quoted, with a comma"'),
        row("a", 0, track=Track(**{**TINY.__dict__, "version": 99})),  # another version: not current
    ]
    report.write_cells(tmp_path / "cells.csv", rows, [TINY])
    with open(tmp_path / "cells.csv", newline="") as handle:
        lines = list(csv.DictReader(handle))
    assert [(r["seed"], r["status"], r["normalised_score"]) for r in lines] == [("0", "ok", "0.25"), ("1", "crash", "")]
    assert lines[1]["command"] == 'echo "quoted, with a comma"' and lines[0]["cell_time_s"] == "2.0"

"""`rlbench leaderboard`, `rlbench tracks` and `rlbench agents`: subcommands of the server's
`rlbench`, added through the `rlbench.commands` entry-point group (this package's pyproject.toml)."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections import Counter
from pathlib import Path

import click
from tqdm import tqdm

from rlbench_leaderboard import engine, report
from rlbench_leaderboard.manifest import Agent, Track, all_tracks, find_tracks, load_agent, load_agents, load_tracks
from rlbench_leaderboard.statistics import RANK_RULE
from rlbench_server import sandbox
from rlbench_server.cli import stoppable
from rlbench_server.sandbox import make_non_dumpable

DEFAULT_TRACKS_FILE = "leaderboard/tracks/full.toml"


def _names(context: click.Context, parameter: click.Parameter, values: tuple[str, ...]) -> list[str] | None:
    """Repeatable options that also take comma-separated lists."""
    names = [name for value in values for name in value.split(",") if name]
    return names or None


def _track_files(tracks_file: Path) -> list[Path]:
    """Every track file beside `tracks_file`, it first: where `--tracks` looks names up."""
    return list(dict.fromkeys(path.resolve() for path in [tracks_file, *sorted(tracks_file.parent.glob("*.toml"))]))


def choose_tracks(tracks_file: Path, names: list[str] | None) -> list[Track]:
    """The tracks named, from any track file beside `tracks_file`; without names, that file's."""
    return find_tracks(_track_files(tracks_file), names) if names else load_tracks(tracks_file)


def _cell_line(row: dict) -> str:
    score = "" if row.get("score") is None else f" score {row['score']:.4g} (normalised {row['normalised_score']:.3f})"
    why = f": {row['detail']}" if row["status"] != "ok" and row["detail"] else ""
    return (
        f"{row['agent']} on {row['track']}-v{row['track_version']} seed {row['seed']}: "
        f"{row['status']}{score} in {row['cell_time_s']:.1f} s{why}"
    )


class Progress:
    """One line per finished cell, and on a terminal a bar with an ETA under them."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.done, self.stream = total, 0, stream
        self.bar = tqdm(total=total, unit="cell", file=stream, disable=not stream.isatty(), dynamic_ncols=True)

    def __call__(self, row: dict) -> None:
        self.done += 1
        width = len(str(self.total))
        tqdm.write(f"[{self.done:>{width}}/{self.total}] {_cell_line(row)}", file=self.stream)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _report_failures(rows: list[dict], out: Path) -> None:
    failed = [row for row in rows if row["status"] != "ok"]
    if not failed:
        return
    counts = ", ".join(f"{n} {status}" for status, n in sorted(Counter(r["status"] for r in failed).items()))
    click.echo(f"{len(failed)} of {len(rows)} cells did not finish cleanly ({counts}):", err=True)
    for row in failed:
        log = f" (log: {out / row['log']})" if row.get("log") else ""
        click.echo(f"  {_cell_line(row)}{log}", err=True)


def _explain_empty(agents: list[Agent], tracks: list[Track], cells: list[engine.Cell]) -> None:
    """Say why an agent chosen gets no cell: the reasons its manifest gives for the tracks at
    access models it supports, and how many tracks are at models it does not."""
    busy = {cell.agent.name for cell in cells}
    for agent in agents:
        if agent.name in busy:
            continue
        reasons = [f"{t.name}: {agent.why_not(t)}" for t in tracks if t.access in agent.access]
        others = sum(t.access not in agent.access for t in tracks)
        if others:
            reasons.append(f"{others} at access models it does not support ({', '.join(agent.access)} only)")
        click.echo(f"{agent.name} enters none of the chosen tracks: {'; '.join(reasons)}", err=True)


def _summary(rows: list[dict], standings: report.Standings, page: Path) -> dict:
    """What `--json` prints: each track's ranked entries, the cross-track ranking, the failures."""
    return {
        "page": str(page.resolve()),
        "rank_rule": RANK_RULE,
        "tracks": [
            {"track": key, "entries": [dataclasses.asdict(e) for e in entries]}
            for key, entries in standings.tracks.items()
        ],
        "across_tracks": [dataclasses.asdict(e) for e in standings.overall],
        "failures": [row for row in rows if row["status"] != "ok"],
    }


def tracks_file_option(help_text: str):
    return click.option(
        "--tracks-file",
        type=click.Path(exists=True, dir_okay=False),
        default=DEFAULT_TRACKS_FILE,
        show_default=True,
        help=help_text,
    )


agents_dir_option = click.option(
    "--agents-dir",
    type=click.Path(exists=True, file_okay=False),
    default="agents",
    show_default=True,
    help="The folder of agent packages, each with an agent.toml.",
)


@click.command()
@click.option("--agents", multiple=True, callback=_names, help="Agents to run (default: every agent's manifest).")
@click.option(
    "--tracks",
    multiple=True,
    callback=_names,
    help="Tracks to run, by name or NAME-vVERSION, from any track file beside --tracks-file (default: that file's).",
)
@tracks_file_option("The versioned track definitions run by default.")
@agents_dir_option
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    default="results/leaderboard",
    show_default=True,
    help="Where results.jsonl, leaderboard.md, index.html and the logs go.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=os.cpu_count() or 1,
    show_default=True,
    help="Cells run at once on this machine.",
)
@click.option(
    "--seeds",
    type=click.IntRange(min=1),
    default=None,
    help="Run only the first N training seeds of each track (a quick look; the track says how many count).",
)
@click.option("--rerun-failed", is_flag=True, help="Run again the cells whose recorded row did not end ok.")
@click.option("--force", is_flag=True, help="Run every chosen cell again, recorded or not.")
@click.option(
    "--dask",
    "dask_address",
    default=None,
    metavar="ADDRESS",
    help="Send the cells to this Dask distributed scheduler instead of local workers.",
)
@click.option(
    "--readable",
    multiple=True,
    type=click.Path(exists=True, file_okay=False),
    help="A folder every agent may read, besides the system, Python and the clients next to --agents-dir.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the rankings as JSON instead of the markdown tables.")
def leaderboard(
    agents: list[str] | None,
    tracks: list[str] | None,
    tracks_file: str,
    agents_dir: str,
    out: str,
    workers: int,
    seeds: int | None,
    rerun_failed: bool,
    force: bool,
    dask_address: str | None,
    readable: tuple[str, ...],
    as_json: bool,
) -> None:
    """Run every (agent, track, seed) cell not yet recorded in OUT, then write the tables and the page.

    Every build and every cell runs sandboxed; there is no way to turn that off here.
    """
    make_non_dumpable()
    try:
        chosen_tracks = choose_tracks(Path(tracks_file), tracks)
        chosen_agents = load_agents(Path(agents_dir), agents)
    except ValueError as error:
        raise click.ClickException(str(error)) from None
    try:
        sandbox.check_available()
    except sandbox.SandboxUnavailable as error:
        raise click.ClickException(f"the leaderboard runs every agent sandboxed, and cannot here: {error}") from None
    folder = Path(out).resolve()
    arena = engine.Arena(folder, (*engine.default_readable(Path(agents_dir)), *(Path(p).resolve() for p in readable)))
    cells = engine.grid(chosen_agents, chosen_tracks, seeds)
    _explain_empty(chosen_agents, chosen_tracks, cells)
    todo = engine.pending(cells, engine.read_rows(folder), rerun_failed=rerun_failed, force=force)
    click.echo(
        f"{len(cells)} cells, {len(cells) - len(todo)} already recorded in {folder}; running {len(todo)}", err=True
    )
    progress = Progress(len(todo))
    with stoppable():
        try:
            new_rows = engine.run_grid(
                cells,
                arena,
                workers=workers,
                dask_address=dask_address,
                rerun_failed=rerun_failed,
                force=force,
                progress=progress,
            )
        except sandbox.SandboxUnavailable as error:  # a folder of ours the sandbox cannot show: rerun resumes
            raise click.ClickException(f"cannot sandbox a cell: {error}") from None
        except engine.SchedulerUnreachable as error:
            raise click.ClickException(str(error)) from None
        finally:
            progress.close()
    _report_failures(new_rows, folder)
    rows = engine.current_rows(engine.read_rows(folder), chosen_agents)
    standings = report.standings(rows, chosen_tracks)
    table, page = report.write(folder, rows, chosen_tracks, chosen_agents, standings)
    if as_json:
        click.echo(json.dumps(_summary(rows, standings, page), indent=1))
    else:
        click.echo(table.read_text())
        click.echo(f"page: {page.resolve()}")


@click.command("tracks")
@tracks_file_option("A track file: its tracks and those of every track file beside it are listed.")
@click.option("--json", "as_json", is_flag=True, help="Print the tracks as JSON.")
def tracks_command(tracks_file: str, as_json: bool) -> None:
    """List every leaderboard track: its name as the page shows it, problem, access model and budget."""
    try:
        found = all_tracks(_track_files(Path(tracks_file)))
    except ValueError as error:
        raise click.ClickException(str(error)) from None
    if as_json:
        listing = [
            {"key": t.key, "file": str(path), **{k: v for k, v in dataclasses.asdict(t).items()}}
            for path, tracks in found.items()
            for t in tracks
        ]
        click.echo(json.dumps(listing, indent=1))
        return
    for path, tracks in found.items():
        click.echo(f"{path}:")
        for t in tracks:
            click.echo(
                f"  {t.key:<36} {t.problem:<32} {t.access:<18} budget {t.budget:>9,}  "
                f"{t.episodes} episodes x {t.seeds} seeds"
            )


def _agent_listing(agent: Agent, tracks: list[Track]) -> dict:
    return {
        "name": agent.name,
        "version": agent.version,
        "language": agent.language,
        "description": agent.description,
        "access": list(agent.access),
        "folder": str(agent.folder),
        "hash": agent.hash,
        "enters": {t.key: list(agent.args(t)) for t in tracks if agent.enters(t)},
        "not_entered": {t.key: agent.why_not(t) for t in tracks if not agent.enters(t) and t.access in agent.access},
    }


@click.command("agents")
@agents_dir_option
@tracks_file_option("The tracks each agent enters are those of this file and every track file beside it.")
@click.option("--json", "as_json", is_flag=True, help="Print the agents as JSON.")
def agents_command(agents_dir: str, tracks_file: str, as_json: bool) -> None:
    """List every agent: version, language, the tracks it enters (with their arguments) and why it
    leaves the others its access models allow. A manifest that does not load is named with its fault."""
    try:
        tracks = [t for found in all_tracks(_track_files(Path(tracks_file))).values() for t in found]
    except ValueError as error:
        raise click.ClickException(str(error)) from None
    listings, faults = [], []
    for manifest in sorted(Path(agents_dir).glob("*/agent.toml")):
        try:
            listings.append(_agent_listing(load_agent(manifest), tracks))
        except ValueError as error:
            faults.append(str(error))
    if as_json:
        click.echo(json.dumps({"agents": listings, "faults": faults}, indent=1))
    else:
        for listing in listings:
            click.echo(f"{listing['name']} {listing['version']} ({listing['language']}): {listing['description']}")
            for key, args in listing["enters"].items():
                click.echo(f"  enters {key}" + (f" with {' '.join(args)}" if args else ""))
            for key, why in listing["not_entered"].items():
                click.echo(f"  leaves {key}: {why}")
        for fault in faults:
            click.echo(f"error: {fault}", err=True)
    if faults:
        sys.exit(1)

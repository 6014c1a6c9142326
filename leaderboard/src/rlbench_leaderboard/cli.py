"""`rlbench leaderboard`: a subcommand of the server's `rlbench`, added through the
`rlbench.commands` entry-point group (this package's pyproject.toml)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from rlbench_leaderboard import engine, report
from rlbench_leaderboard.manifest import load_agents, load_tracks
from rlbench_server import sandbox
from rlbench_server.cli import stoppable
from rlbench_server.sandbox import make_non_dumpable


def _names(context: click.Context, parameter: click.Parameter, values: tuple[str, ...]) -> list[str] | None:
    """Repeatable options that also take comma-separated lists."""
    names = [name for value in values for name in value.split(",") if name]
    return names or None


@click.command()
@click.option("--agents", multiple=True, callback=_names, help="Agents to run (default: every agent's manifest).")
@click.option("--tracks", multiple=True, callback=_names, help="Tracks to run (default: every track).")
@click.option(
    "--tracks-file",
    type=click.Path(exists=True, dir_okay=False),
    default="leaderboard/tracks/full.toml",
    show_default=True,
    help="The versioned track definitions.",
)
@click.option(
    "--agents-dir",
    type=click.Path(exists=True, file_okay=False),
    default="agents",
    show_default=True,
    help="The folder of agent packages, each with an agent.toml.",
)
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
def leaderboard(
    agents: list[str] | None,
    tracks: list[str] | None,
    tracks_file: str,
    agents_dir: str,
    out: str,
    workers: int,
    seeds: int | None,
    dask_address: str | None,
    readable: tuple[str, ...],
) -> None:
    """Run every (agent, track, seed) cell not yet recorded in OUT, then write the tables and the page.

    Every build and every cell runs sandboxed; there is no way to turn that off here.
    """
    make_non_dumpable()
    try:
        chosen_tracks = load_tracks(Path(tracks_file), tracks)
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
    todo = engine.pending(cells, folder)
    click.echo(f"{len(cells)} cells, {len(cells) - len(todo)} already recorded in {folder}", err=True)
    with stoppable(), click.progressbar(length=len(todo), label="running cells", show_eta=True, file=sys.stderr) as bar:
        try:
            engine.run_grid(cells, arena, workers=workers, dask_address=dask_address, progress=bar.update)
        except sandbox.SandboxUnavailable as error:  # a folder of ours the sandbox cannot show: rerun resumes
            raise click.ClickException(f"cannot sandbox a cell: {error}") from None
    table, page = report.write(folder, engine.read_rows(folder), chosen_tracks)
    click.echo(table.read_text())
    click.echo(f"page: {page.resolve()}")

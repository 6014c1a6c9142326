"""Agent manifests (`agents/<name>/agent.toml`) and leaderboard tracks (`leaderboard/tracks/*.toml`).

An agent in any language needs only a manifest: the runner builds it with its `build` command
and runs it with its `run` command, both in the agent's folder. Its version is written once: in
its package's `pyproject.toml` or `Cargo.toml` where it has one, else in the manifest. A track
fixes everything a score depends on, so scores are only ever compared within one track and version.
"""

from __future__ import annotations

import fnmatch
import re
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from rlbench.protocol.access import ACCESS_MODELS
from rlbench_server.config import SessionConfig
from rlbench_server.sandbox import Limits

MINIMUM_SEEDS = 5
NAME = re.compile(r"[a-z0-9][a-z0-9._-]*")
"""Agent and track names: safe as file names and as table cells (no '/', '..', '|' or newline)."""
VERSION = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
LANGUAGE = re.compile(r"[a-z0-9][a-z0-9+#._-]*")
PACKAGE_FILES = (("pyproject.toml", "project"), ("Cargo.toml", "package"))
"""Package files of an agent folder that hold its version, with the table that holds it, by precedence."""


def _checked(pattern: re.Pattern, value, field: str, where: str) -> str:
    if not isinstance(value, str) or not pattern.fullmatch(value) or ".." in value:
        raise ValueError(f"{where}: `{field}` = {value!r} must match {pattern.pattern} (and hold no '..')")
    return value


@dataclass(frozen=True)
class Agent:
    """One agent package, as its manifest describes it."""

    name: str
    version: str
    language: str
    folder: Path
    build: str
    run: tuple[str, ...]
    access: tuple[str, ...]
    tracks: tuple[str, ...]
    """Track names (or shell-style patterns) the agent enters, at access models it supports; "*" is every track."""

    def enters(self, track: Track) -> bool:
        return track.access in self.access and any(fnmatch.fnmatchcase(track.name, p) for p in self.tracks)


@dataclass(frozen=True)
class Track:
    """A problem, an access model, a budget, the evaluation, the seeds and the limits."""

    name: str
    version: int
    problem: str
    access: str
    budget: int
    episodes: int
    seeds: int
    time_limit_s: float
    memory_mb: int
    random_score: float
    best_score: float
    worst_score: float
    """The lowest score the problem allows: what a cell that ends without a clean score counts as."""
    kwargs: dict = field(default_factory=dict)
    description: str = ""
    max_processes: int = Limits.max_processes
    max_checkpoints: int = SessionConfig.max_checkpoints
    checkpoint_episodes: int = SessionConfig.checkpoint_episodes

    @property
    def key(self) -> str:
        return f"{self.name}-v{self.version}"

    def normalise(self, score: float) -> float:
        """0 for the random agent's score, 1 for the best known one."""
        return (score - self.random_score) / (self.best_score - self.random_score)

    @property
    def floor(self) -> float:
        """The normalised score of a cell that crashed, timed out, went over a limit or wrote no record."""
        return self.normalise(self.worst_score)


def _required(table: dict, name: str, where: str):
    if name not in table:
        raise ValueError(f"{where}: missing `{name}`")
    return table[name]


def _version(table: dict, manifest: Path) -> str:
    """The agent's version, from its package file if it has one, else from `agent.toml`."""
    for name, section in PACKAGE_FILES:
        package = manifest.parent / name
        if package.is_file():
            if "version" in table:
                raise ValueError(f"{manifest}: remove `version`: the agent's version is the one in {package}")
            version = tomllib.loads(package.read_text()).get(section, {}).get("version")
            if version is None:
                raise ValueError(f"{package}: missing `[{section}].version`, the agent's version")
            return _checked(VERSION, version, f"[{section}].version", str(package))
    return _checked(VERSION, str(_required(table, "version", str(manifest))), "version", str(manifest))


def load_agent(manifest: Path) -> Agent:
    """Read `agent.toml`; ValueError names the file and the field at fault."""
    table = tomllib.loads(manifest.read_text())
    where = str(manifest)
    access = tuple(_required(table, "access", where))
    unknown = [model for model in access if model not in ACCESS_MODELS]
    if unknown:
        raise ValueError(f"{where}: unknown access models {unknown}")
    run = shlex.split(_required(table, "run", where))
    if not run:
        raise ValueError(f"{where}: `run` is empty")
    return Agent(
        name=_checked(NAME, _required(table, "name", where), "name", where),
        version=_version(table, manifest),
        language=_checked(LANGUAGE, _required(table, "language", where), "language", where),
        folder=manifest.parent.resolve(),
        build=table.get("build", ""),
        run=tuple(run),
        access=access,
        tracks=tuple(table.get("tracks", ["*"])),
    )


def _chosen(items: list, names: list[str] | None, kind: str, where: Path) -> list:
    """The items with those names (all of them for None); ValueError names any that is missing."""
    if not names:
        return items
    missing = set(names) - {item.name for item in items}
    if missing:
        raise ValueError(f"no {kind} named {', '.join(sorted(missing))} in {where}")
    return [item for item in items if item.name in names]


def load_agents(folder: Path, names: list[str] | None = None) -> list[Agent]:
    """Every `folder/*/agent.toml`, or only those named; ValueError if two share a name."""
    agents = [load_agent(path) for path in sorted(folder.glob("*/agent.toml"))]
    seen: dict[str, Agent] = {}
    for agent in agents:
        if agent.name in seen:
            raise ValueError(
                f"two agents are named {agent.name!r}: {seen[agent.name].folder / 'agent.toml'} and "
                f"{agent.folder / 'agent.toml'}; rename one"
            )
        seen[agent.name] = agent
    return _chosen(agents, names, "agent", folder)


def load_tracks(path: Path, names: list[str] | None = None) -> list[Track]:
    """The tracks of a tracks file, or only those named; ValueError on a malformed track."""
    table = tomllib.loads(path.read_text())
    if table.get("format") != 1:
        raise ValueError(f"{path}: expected `format = 1`")
    tracks: list[Track] = []
    for entry in table.get("track", []):
        where = f"{path}: track {entry.get('name', '?')}"
        fields = {
            name: _required(entry, name, where)
            for name in (
                "name",
                "version",
                "problem",
                "access",
                "budget",
                "episodes",
                "seeds",
                "time_limit_s",
                "memory_mb",
                "random_score",
                "best_score",
                "worst_score",
            )
        }
        optional = {
            name: entry[name]
            for name in ("kwargs", "description", "max_processes", "max_checkpoints", "checkpoint_episodes")
            if name in entry
        }
        _checked(NAME, fields["name"], "name", where)
        track = Track(**fields, **optional)
        if track.access not in ACCESS_MODELS:
            raise ValueError(f"{where}: unknown access model {track.access!r}")
        if track.seeds < MINIMUM_SEEDS:
            raise ValueError(f"{where}: a track needs at least {MINIMUM_SEEDS} training seeds")
        if track.best_score == track.random_score:
            raise ValueError(f"{where}: best_score equals random_score, so scores cannot be normalised")
        if not track.worst_score <= track.random_score < track.best_score:
            raise ValueError(f"{where}: expected worst_score <= random_score < best_score")
        if track.name in {t.name for t in tracks}:
            raise ValueError(f"{where}: two tracks are named {track.name!r}")
        tracks.append(track)
    return _chosen(tracks, names, "track", path)

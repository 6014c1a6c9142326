"""Agent manifests (`agents/<name>/agent.toml`) and leaderboard tracks (`leaderboard/tracks/*.toml`).

An agent in any language needs only a manifest: the runner builds it with its `build` command
and runs it with its `run` command, both in the agent's folder. Its version is written once: in
its package's `pyproject.toml` or `Cargo.toml` where it has one, else in the manifest. A track
fixes everything a score depends on, so scores are only ever compared within one track and version.

A manifest (unknown keys are refused, so a misspelt one never passes silently):

    name = "psdp"                      # the folder's name too
    language = "python"
    description = "..."
    build = ""                         # a shell command, run in the sandbox before any cell
    run = "python -m rlbench_agent_psdp"
    access = ["explicit"]              # the access models the agent supports
    uses = ["../shared"]               # folders whose files count in the agent's hash besides its own
    [tracks]                           # the tracks it enters (names or shell patterns)...
    "mccallum-maze-explicit" = {}
    "sutton-maze-explicit" = { args = ["--iterations", "3"] }    # ...the arguments added there,
    "tetris-reset" = { run = "python -m rlbench_agent_natural_policy_gradient.tetris_gradient" }  # ...or another command
    [not-entered]                      # tracks its access models allow that it leaves, and why
    "mountain-car-*" = "tabular: the observations are continuous"
"""

from __future__ import annotations

import fnmatch
import functools
import hashlib
import os
import re
import shlex
import stat
import sys
from collections.abc import Iterator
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


def _matching(entries: tuple[tuple[str, object], ...], name: str):
    """The value of the entry for track `name`: an exact name wins over a pattern, else the first pattern."""
    for key, value in entries:
        if key == name:
            return value
    return next((value for key, value in entries if fnmatch.fnmatchcase(name, key)), None)


@dataclass(frozen=True)
class Entry:
    """How an agent enters a track: its `run` command, or this one, followed by `args`."""

    run: tuple[str, ...] | None = None
    args: tuple[str, ...] = ()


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
    tracks: tuple[tuple[str, Entry], ...]
    """(track name or shell-style pattern, how the agent runs there) for each track entered."""
    not_entered: tuple[tuple[str, str], ...] = ()
    """(track name or pattern, why the agent does not enter it)."""
    description: str = ""
    uses: tuple[Path, ...] = ()
    """Folders outside its own whose files it runs (shared agent code): they count in its hash."""

    def enters(self, track: Track) -> bool:
        return track.access in self.access and _matching(self.tracks, track.name) is not None

    def args(self, track: Track) -> tuple[str, ...]:
        """The arguments the agent gets on `track`, after its `run` command."""
        return self._entry(track).args

    def command(self, track: Track) -> tuple[str, ...]:
        """What runs on `track`, in the agent's folder."""
        entry = self._entry(track)
        return (*(entry.run or self.run), *entry.args)

    def _entry(self, track: Track) -> Entry:
        return _matching(self.tracks, track.name) or Entry()

    def why_not(self, track: Track) -> str | None:
        """Why the agent does not enter `track`, or None when it does."""
        if self.enters(track):
            return None
        if track.access not in self.access:
            return f"it does not support the {track.access} access model"
        return _matching(self.not_entered, track.name) or "no reason given in its manifest"

    @functools.cached_property
    def hash(self) -> str:
        """SHA-256 over the agent's files (and those of the folders it `uses`): a changed agent reruns.
        Computed once per process: the leaderboard stages a copy of the files it hashed."""
        return files_hash([self.folder, *self.uses])


IGNORED_FOLDERS = {"__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache", "target", "build", ".git"}
"""Caches and build outputs: never staged (a build remakes them in the stage), so never hashed."""


def ignored(folder: str, names: list[str]) -> set[str]:
    """Of `names` in `folder`, those the leaderboard neither stages nor hashes (shutil.copytree's
    `ignore`): caches, build outputs, compiled Python, and anything but folders, regular files and
    symlinks: opening a FIFO or a device could block the runner. What is staged is what is hashed."""
    skipped = set()
    for name in names:
        mode = os.lstat(os.path.join(folder, name)).st_mode
        if stat.S_ISDIR(mode):
            if name in IGNORED_FOLDERS or name.endswith(".egg-info"):
                skipped.add(name)
        elif stat.S_ISREG(mode):
            if name.endswith(".pyc"):
                skipped.add(name)
        elif not stat.S_ISLNK(mode):
            skipped.add(name)
    return skipped


def _staged(folder: Path, relative: str = "") -> Iterator[tuple[str, Path]]:
    """(path relative to `folder`, path) of every staged file and symlink below it, in sorted order."""
    here = folder / relative
    names = sorted(os.listdir(here))
    skipped = ignored(str(here), names)
    for name in names:
        if name in skipped:
            continue
        path, inner = here / name, f"{relative}{name}"
        if path.is_dir() and not path.is_symlink():
            yield from _staged(folder, f"{inner}/")
        else:
            yield inner, path


def files_hash(folders: list[Path]) -> str:
    """ "sha256:" + the digest of every staged file's path (relative to its folder) and bytes (a
    symlink's target path), in sorted order."""
    digest = hashlib.sha256()
    for index, folder in enumerate(folders):
        for relative, path in _staged(folder):
            name = f"{index}/{relative}".encode()
            content = os.readlink(path).encode() if path.is_symlink() else path.read_bytes()
            digest.update(len(name).to_bytes(8, "big") + name)
            digest.update(len(content).to_bytes(8, "big") + content)
    return "sha256:" + digest.hexdigest()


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


MANIFEST_KEYS = {
    "name",
    "version",
    "language",
    "description",
    "build",
    "run",
    "access",
    "uses",
    "tracks",
    "not-entered",
}
TRACK_ENTRY_KEYS = {"run", "args"}


def _refuse_unknown(table: dict, known: set[str] | tuple[str, ...], where: str) -> None:
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")


def _toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML: {error}") from None


def _entered(value, where: str) -> tuple[tuple[str, Entry], ...]:
    """`tracks`: a table of track name (or pattern) -> {run = "...", args = [...]}, or a list of names."""
    if isinstance(value, list):
        value = {name: {} for name in value}
    if not isinstance(value, dict):
        raise ValueError(f"{where}: `tracks` must be a table of track names (or a list of them)")
    entries = []
    for name, entry in value.items():
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: `tracks.{name}` must be a table, e.g. {{}} or {{ args = [...] }}")
        _refuse_unknown(entry, TRACK_ENTRY_KEYS, f"{where}: tracks.{name}")
        args = entry.get("args", [])
        if not isinstance(args, list) or not all(isinstance(arg, str) for arg in args):
            raise ValueError(f"{where}: `tracks.{name}.args` must be a list of strings")
        run = None
        if "run" in entry:
            run = tuple(shlex.split(entry["run"])) if isinstance(entry["run"], str) else ()
            if not run:
                raise ValueError(f"{where}: `tracks.{name}.run` must be a non-empty command")
        entries.append((name, Entry(run, tuple(args))))
    return tuple(entries)


def _reasons(value, where: str) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, dict) or not all(isinstance(why, str) and why for why in value.values()):
        raise ValueError(f"{where}: `not-entered` must map track names (or patterns) to the reason, a string")
    return tuple(value.items())


def load_agent(manifest: Path) -> Agent:
    """Read `agent.toml`; ValueError names the file and the field at fault."""
    where = str(manifest)
    table = _toml(manifest)
    _refuse_unknown(table, MANIFEST_KEYS, where)
    access = tuple(_required(table, "access", where))
    unknown = [model for model in access if model not in ACCESS_MODELS]
    if unknown:
        raise ValueError(f"{where}: unknown access models {unknown}")
    run = shlex.split(_required(table, "run", where))
    if not run:
        raise ValueError(f"{where}: `run` is empty")
    name = _checked(NAME, _required(table, "name", where), "name", where)
    if name != manifest.parent.name:
        raise ValueError(f"{where}: `name` = {name!r} must be its folder's name, {manifest.parent.name!r}")
    folder = manifest.parent.resolve()
    uses = tuple((folder / used).resolve() for used in table.get("uses", []))
    missing = [str(used) for used in uses if not used.is_dir()]
    if missing:
        raise ValueError(f"{where}: `uses` names folders that do not exist: {missing}")
    outside = [str(used) for used in uses if not used.is_relative_to(folder.parent)]
    if outside:  # the runner reads every file of them, as whoever runs it
        raise ValueError(f"{where}: `uses` names folders outside {folder.parent}: {outside}")
    return Agent(
        name=name,
        version=_version(table, manifest),
        language=_checked(LANGUAGE, _required(table, "language", where), "language", where),
        folder=folder,
        build=table.get("build", ""),
        run=tuple(run),
        access=access,
        tracks=_entered(table.get("tracks", ["*"]), where),
        not_entered=_reasons(table.get("not-entered", {}), where),
        description=str(table.get("description", "")),
        uses=uses,
    )


def load_agents(folder: Path, names: list[str] | None = None) -> list[Agent]:
    """The agents named (each `folder/NAME/agent.toml`; no other manifest is read), or every
    `folder/*/agent.toml`; ValueError names the manifest at fault, or lists the agents on a miss."""
    if names:
        missing = [name for name in names if not (folder / name / "agent.toml").is_file()]
        if missing:
            known = sorted(path.parent.name for path in folder.glob("*/agent.toml"))
            raise ValueError(f"no agent named {', '.join(missing)} in {folder}; the agents there: {', '.join(known)}")
        return [load_agent(folder / name / "agent.toml") for name in dict.fromkeys(names)]
    return [load_agent(path) for path in sorted(folder.glob("*/agent.toml"))]


TRACK_FIELDS = (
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
OPTIONAL_TRACK_FIELDS = ("kwargs", "description", "max_processes", "max_checkpoints", "checkpoint_episodes")


FILE_SOURCE = "file:"


def _track(entry: dict, where: str, folder: Path) -> Track:
    _refuse_unknown(entry, (*TRACK_FIELDS, *OPTIONAL_TRACK_FIELDS), where)
    fields = {name: _required(entry, name, where) for name in TRACK_FIELDS}
    if isinstance(fields["problem"], str) and fields["problem"].startswith(FILE_SOURCE):
        # A problem file is named relative to the tracks file, so tracks run from any folder.
        path = (folder / fields["problem"][len(FILE_SOURCE) :]).resolve()
        if not path.is_file():
            raise ValueError(f"{where}: no problem file {path}")
        fields["problem"] = FILE_SOURCE + str(path)
    _checked(NAME, fields["name"], "name", where)
    track = Track(**fields, **{name: entry[name] for name in OPTIONAL_TRACK_FIELDS if name in entry})
    if track.access not in ACCESS_MODELS:
        raise ValueError(f"{where}: unknown access model {track.access!r}")
    if track.seeds < MINIMUM_SEEDS:
        raise ValueError(f"{where}: a track needs at least {MINIMUM_SEEDS} training seeds")
    if track.best_score == track.random_score:
        raise ValueError(f"{where}: best_score equals random_score, so scores cannot be normalised")
    if not track.worst_score <= track.random_score < track.best_score:
        raise ValueError(f"{where}: expected worst_score <= random_score < best_score")
    return track


def load_tracks(path: Path) -> list[Track]:
    """Every track of a tracks file; ValueError names the track and the field at fault."""
    table = _toml(path)
    if table.get("format") != 1:
        raise ValueError(f"{path}: expected `format = 1`")
    _refuse_unknown(table, ("format", "track"), str(path))
    tracks: list[Track] = []
    for entry in table.get("track", []):
        track = _track(entry, f"{path}: track {entry.get('name', '?')}", path.parent)
        if track.name in {t.name for t in tracks}:
            raise ValueError(f"{path}: two tracks are named {track.name!r}")
        tracks.append(track)
    return tracks


def all_tracks(files: list[Path]) -> dict[Path, list[Track]]:
    """The tracks of each file; ValueError if two files define one name (a name means one track)."""
    found: dict[Path, list[Track]] = {}
    where: dict[str, Path] = {}
    for path in dict.fromkeys(files):
        found[path] = load_tracks(path)
        for track in found[path]:
            if track.name in where:
                raise ValueError(f"two tracks are named {track.name!r}: in {where[track.name]} and {path}")
            where[track.name] = path
    return found


def find_tracks(files: list[Path], names: list[str]) -> list[Track]:
    """The tracks named, by name or by the `NAME-vVERSION` the page shows, looked up in every file;
    ValueError on a miss lists every track there is."""
    tracks = [track for found in all_tracks(files).values() for track in found]
    chosen = []
    for name in dict.fromkeys(names):
        match = next((t for t in tracks if name in (t.name, t.key)), None)
        if match is None:
            listing = "\n".join(f"  {t.key}  ({t.problem}, {t.access})" for t in tracks)
            raise ValueError(f"no track named {name!r}; the tracks are:\n{listing}")
        chosen.append(match)
    return chosen

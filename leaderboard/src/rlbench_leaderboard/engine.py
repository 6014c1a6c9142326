"""`rlbench leaderboard`: every (agent, track, seed) cell, run in isolation, recorded, resumable.

Each cell is one `rlbench run` (`runner.run`): a problem server and the agent, sandboxed, as
two processes wired by pipes. The agent is untrusted, and so is its build:

- each agent folder is copied to `OUT/stage/NAME-VERSION/` (less its caches and build outputs:
  exactly the files its hash covers) and built there in the sandbox
  (`rlbench_server.sandbox`), the copy bound read-write at the folder's own path, with no
  network and a minimal environment; its cells then run from that copy, read-only;
- a cell sees the system, Python, the thin clients, its staged folder and a private /tmp, and
  nothing of OUT: no other cell, no results, no logs;
- the evaluation secret, drawn here once per cell key and reused by any rerun of that key, reaches
  the server by a pipe and the record comes back by another (the row reveals the secret once the
  cell is over); whatever the agent prints goes to its
  cell's log through the runner, cut at `LOG_LIMIT_BYTES`.

Only this process writes OUT: `results.jsonl` (one row per cell, failures included: crash,
timeout, memory, over_budget, build_failed), `cells/LABEL/agent.log`, `builds/`, and the
tables. A row is one whole line written at once, and a line cut short by a kill is dropped on
the next start, so a rerun resumes where the last one stopped: a cell whose key (agent, agent
version, agent hash, track, track version, seed) has a row is skipped, unless asked to rerun
failed cells or every cell; the file only grows, and of two rows with one key the later counts.
A changed agent (a new hash) reruns, and its older rows stop counting (`current_rows`).

Each row carries its provenance (when it ran, the git commit, the versions of the packages, the
protocol, Python and numpy) and `command`, the `rlbench run` line that reproduces it, secret
included: the secret is revealed once the cell is over, and with it every evaluation seed.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import os
import secrets
import shlex
import shutil
import socket
import stat
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

from rlbench_leaderboard.manifest import Agent, Track, ignored
from rlbench_server import runner
from rlbench_server.config import SessionConfig
from rlbench_server.sandbox import Bind, Limits, Sandbox, toolchain_homes, uid_slot

RESULTS_FILE = "results.jsonl"
CELL_FOLDER = "cells"
BUILD_FOLDER = "builds"
STAGE_FOLDER = "stage"
LOG_LIMIT_BYTES = 4 * 2**20
"""The most of an agent's output a cell log keeps; the rest is read and dropped."""
BUILD_LIMITS = Limits(memory_mb=8192, max_processes=512, time_limit_s=900, file_size_mb=2048, scratch_mb=2048)
"""A build may compile (cargo runs a process per crate, rustc many threads)."""


@dataclass(frozen=True)
class Cell:
    agent: Agent
    track: Track
    seed: int
    secret: bytes = field(default_factory=lambda: secrets.token_bytes(32), repr=False, compare=False)
    """The evaluation secret, drawn once per key: a rerun of the cell reuses its recorded one (`run_grid`),
    so an agent that fails on purpose meets the same evaluation episodes again, never fresh ones."""

    @property
    def key(self) -> tuple:
        return (self.agent.name, self.agent.version, self.agent.hash, self.track.name, self.track.version, self.seed)

    @property
    def label(self) -> str:
        """A file name: names and versions are checked to be safe ones (`manifest`)."""
        return f"{self.agent.name}-{self.agent.version}_{self.track.key}_seed{self.seed}"


@dataclass(frozen=True)
class Arena:
    """Where the cells of one leaderboard run: the output folder and what agents may read."""

    out: Path
    readable: tuple[Path, ...] = ()
    """Folders every agent may read besides the system and Python (the thin clients)."""

    def stage(self, agent: Agent) -> Path:
        """The copy of the agent's folder that its build writes and its cells run from."""
        return self.out / STAGE_FOLDER / f"{agent.name}-{agent.version}"


def row_key(row: dict) -> tuple:
    return (row["agent"], row["agent_version"], row.get("agent_hash"), row["track"], row["track_version"], row["seed"])


def _slot(row: dict) -> tuple:
    """What a row is the result of, whatever the agent's version: (agent, track, track version, seed)."""
    return (row["agent"], row["track"], row["track_version"], row["seed"])


def current_rows(rows: list[dict], agents: Iterable[Agent] = ()) -> list[dict]:
    """The rows that count: one per (agent, track, track version, seed), the last written, and for
    the `agents` given only rows of their current version and files (a changed agent's old rows
    no longer count, whatever they scored)."""
    current = {agent.name: (agent.version, agent.hash) for agent in agents}
    latest: dict[tuple, dict] = {}
    for row in rows:
        if row["agent"] in current and (row["agent_version"], row.get("agent_hash")) != current[row["agent"]]:
            continue
        latest.pop(_slot(row), None)  # re-inserted: rows keep the order of their last run
        latest[_slot(row)] = row
    return list(latest.values())


def grid(agents: Iterable[Agent], tracks: Iterable[Track], seeds: int | None = None) -> list[Cell]:
    """Every cell: each agent on each track it enters, for each training seed (0, 1, ...)."""
    tracks = list(tracks)
    return [
        Cell(agent, track, seed)
        for agent in agents
        for track in tracks
        if agent.enters(track)
        for seed in range(seeds or track.seeds)
    ]


def read_rows(out: Path) -> list[dict]:
    path = out / RESULTS_FILE
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut short by a kill: the cell reruns
                continue
    return rows


def _drop_partial_line(path: Path) -> None:
    """Cut a last line that a kill left without its newline, so the next row starts a line."""
    if not path.exists() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        with open(path, "r+b") as handle:
            handle.truncate(data.rfind(b"\n") + 1)


class _CappedLog:
    """A pipe whose other end the agent writes; a thread copies at most `limit` bytes to `path`."""

    def __init__(self, path: Path, limit: int = LOG_LIMIT_BYTES):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.read_end, self.write_end = os.pipe()
        self._thread = threading.Thread(target=self._copy, args=(path, limit), daemon=True)
        self._thread.start()

    def _copy(self, path: Path, limit: int) -> None:
        kept = 0
        with open(self.read_end, "rb", buffering=0) as source, open(path, "wb") as log:
            while chunk := source.read(65536):
                if kept < limit:
                    log.write(chunk[: limit - kept])
                    kept += len(chunk)
                    if kept >= limit:
                        log.write(b"\n[rlbench: the log is cut here, at its limit]\n")

    def close(self) -> None:
        """Close our write end and wait until the agent's copies are closed too (it has ended)."""
        os.close(self.write_end)
        self._thread.join()


def _config(cell: Cell) -> SessionConfig:
    track = cell.track
    return SessionConfig(
        eval_secret=cell.secret,
        budget=track.budget,
        evaluation_episodes=track.episodes,
        seed=cell.seed,
        max_checkpoints=track.max_checkpoints,
        checkpoint_episodes=track.checkpoint_episodes,
    )


def run_cell(cell: Cell, arena: Arena) -> dict:
    """Run one cell and return its row (never raises for the agent's faults)."""
    agent, track = cell.agent, cell.track
    started = time.time()
    limits = Limits(memory_mb=track.memory_mb, max_processes=track.max_processes, time_limit_s=track.time_limit_s)
    log = _CappedLog(arena.out / CELL_FOLDER / cell.label / "agent.log")
    try:
        outcome = runner.run(
            track.problem,
            track.access,
            list(agent.command(track)),
            _config(cell),
            kwargs=track.kwargs,
            limits=limits,
            cwd=agent.folder,
            # A Python agent's package is its staged copy's src/, ahead of any installed copy of it.
            environment=runner.minimal_environment() | {"PYTHONPATH": str(agent.folder / "src")},
            agent_output=log.write_end,
            readable=arena.readable,
            hidden=[arena.out],
            binds=[Bind(arena.stage(agent), agent.folder)],
        )
    except OSError as error:
        return _row(cell, "crash", None, started, detail=f"cannot start the agent: {error}")
    finally:
        log.close()
    record = outcome.record
    if outcome.timed_out:
        status, detail = "timeout", f"killed after {track.time_limit_s} s"
    elif outcome.memory_exceeded:
        status, detail = "memory", f"killed holding {outcome.peak_memory_mb:.0f} MB, over its {track.memory_mb} MB"
    elif record is None:
        status, detail = "crash", f"the agent exited with code {outcome.agent_exit_code} before its result"
    elif record.get("budget_refusals", 0) > 0:
        status, detail = "over_budget", f"the server refused {record['budget_refusals']} calls past the budget"
    else:
        status, detail = "ok", ""
    return _row(cell, status, record, started, detail=detail)


def reproduction(cell: Cell) -> str:
    """The shell command that runs `cell` again, sandboxed, with its limits and its secret (revealed
    once the cell is over): its very evaluation episodes."""
    track, config = cell.track, _config(cell)
    folder = (
        Path(os.path.relpath(cell.agent.folder)) if cell.agent.folder.is_relative_to(Path.cwd()) else cell.agent.folder
    )
    options = ["--problem", track.problem, "--access", track.access]
    if track.kwargs:
        options += ["--kwargs", json.dumps(track.kwargs, sort_keys=True)]
    options += [
        *("--budget", str(config.budget), "--episodes", str(config.evaluation_episodes), "--seed", str(cell.seed)),
        *("--eval-secret", cell.secret.hex()),
        *("--max-checkpoints", str(config.max_checkpoints), "--checkpoint-episodes", str(config.checkpoint_episodes)),
        *("--time-limit", f"{track.time_limit_s:g}", "--memory-mb", str(track.memory_mb)),
        *("--max-processes", str(track.max_processes), "--json"),
    ]
    return f"cd {shlex.quote(str(folder))} && " + shlex.join(
        ["rlbench", "run", *options, "--", *cell.agent.command(track)]
    )


@functools.cache
def _leaderboard_version() -> str:
    return importlib.metadata.version("rlbench-leaderboard")


RECORD_FIELDS = (
    "problem_id",
    "problem_version",
    "protocol_version",
    "score",
    "ci95",
    "returns",
    "samples_used",
    "episode_lengths",
    "mean_episode_length",
    "terminated",
    "truncated",
    "failures",
    "budget_refusals",
    "sandbox",
    "wall_time_s",
    "session",
    "eval_seed_commitment",
    "git_commit",
    "rlbench_version",
    "server_version",
    "python_version",
    "numpy_version",
)
"""What a row copies from the cell's result record (None for a cell that wrote none)."""


def _row(cell: Cell, status: str, record: dict | None, started: float, detail: str = "") -> dict:
    agent, track = cell.agent, cell.track
    record = record or {}
    wall = record.get("wall_time_s")
    return {
        "agent": agent.name,
        "agent_version": agent.version,
        "agent_hash": agent.hash,
        "language": agent.language,
        "args": list(agent.args(track)),
        "track": track.name,
        "track_version": track.version,
        "seed": cell.seed,
        "status": status,
        "detail": detail,
        "problem": track.problem,
        "access": track.access,
        "budget": track.budget,
        **{name: record.get(name) for name in RECORD_FIELDS},
        "normalised_score": None if "score" not in record else track.normalise(record["score"]),
        "checkpoints": [{**c, "normalised_score": track.normalise(c["score"])} for c in record.get("checkpoints", [])],
        "steps_per_s": record["samples_used"] / wall if wall else None,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "cell_time_s": time.time() - started,
        "hostname": socket.gethostname(),
        "log": f"{CELL_FOLDER}/{cell.label}/agent.log",
        "leaderboard_version": _leaderboard_version(),
        "eval_secret": cell.secret.hex(),
        "command": reproduction(cell),
    }


def build_agents(agents: Iterable[Agent], arena: Arena) -> dict[str, str]:
    """Stage and build each agent in the sandbox; returns {agent name: why its build failed}."""
    failures = {}
    (arena.out / BUILD_FOLDER).mkdir(parents=True, exist_ok=True)
    for agent in agents:
        stage = arena.stage(agent)
        if stage.exists():
            shutil.rmtree(stage)
        shutil.copytree(agent.folder, stage, symlinks=True, ignore=ignored)  # exactly what Agent.hash covers
        _readable_by_anyone(stage)  # as root, builds and cells run as other uids
        if not agent.build:
            continue
        log = _CappedLog(arena.out / BUILD_FOLDER / f"{agent.name}-{agent.version}.log")
        try:
            with uid_slot() as uid:
                if uid is not None:  # the build drops to this uid: the stage must be its own
                    _chown_tree(stage, uid)
                sandbox = Sandbox([*arena.readable, *toolchain_homes().values()], [arena.out], BUILD_LIMITS)
                command = sandbox.command(
                    ["sh", "-c", agent.build], agent.folder, uid=uid, binds=[Bind(stage, agent.folder, writable=True)]
                )
                outcome = runner.run_confined(
                    command, agent.folder, BUILD_LIMITS, _build_environment(), output=log.write_end
                )
        finally:
            log.close()
        if outcome.timed_out:
            failures[agent.name] = f"`{agent.build}` took longer than {BUILD_LIMITS.time_limit_s} s"
        elif outcome.memory_exceeded:
            failures[agent.name] = f"`{agent.build}` went over {BUILD_LIMITS.memory_mb} MB"
        elif outcome.exit_code != 0:
            failures[agent.name] = f"`{agent.build}` exited with code {outcome.exit_code}"
    return failures


def _readable_by_anyone(folder: Path) -> None:
    """Add read (and, to folders, search) permission for all; symlinks are left alone, never followed."""
    for root, folders, files in os.walk(folder):
        for name in [*folders, *files]:
            path = os.path.join(root, name)
            mode = os.lstat(path).st_mode
            if not stat.S_ISLNK(mode):
                os.chmod(path, mode | (0o555 if stat.S_ISDIR(mode) else 0o444))
    os.chmod(folder, folder.lstat().st_mode | 0o555)


def _chown_tree(folder: Path, uid: int) -> None:
    for root, folders, files in os.walk(folder):
        for name in [*folders, *files]:
            os.chown(os.path.join(root, name), uid, uid, follow_symlinks=False)
    os.chown(folder, uid, uid)


def _build_environment() -> dict[str, str]:
    """What a compiler needs: PATH with cargo's folder, and where rustup and cargo keep toolchains."""
    environment = runner.minimal_environment() | {name: str(path) for name, path in toolchain_homes().items()}
    if "CARGO_HOME" in environment:
        environment["PATH"] = os.pathsep.join([str(Path(environment["CARGO_HOME"]) / "bin"), environment["PATH"]])
    environment["CARGO_NET_OFFLINE"] = "true"  # no network in the sandbox: crates come from cargo's cache
    return environment


def pending(cells: list[Cell], rows: list[dict], *, rerun_failed: bool = False, force: bool = False) -> list[Cell]:
    """The cells to run given the rows recorded: those without a row; with `rerun_failed`, those
    whose row is not ok too; with `force`, every one."""
    if force:
        return list(cells)
    last = {row_key(row): row for row in rows}
    return [cell for cell in cells if cell.key not in last or (rerun_failed and last[cell.key]["status"] != "ok")]


def run_grid(
    cells: list[Cell],
    arena: Arena,
    *,
    workers: int = 1,
    dask_address: str | None = None,
    rerun_failed: bool = False,
    force: bool = False,
    progress: Callable[[dict], None] = lambda row: None,
) -> list[dict]:
    """Run the cells `pending` picks, appending each row as it comes (and passing it to
    `progress`); returns the new rows.

    An exception (Ctrl-C, SIGTERM turned into one) kills every cell still running here and records
    none of them: their rows would be the interruption's, not the agents'. (Cells on Dask workers
    run sandboxed there and end with their workers.)
    """
    out = arena.out
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / RESULTS_FILE
    _drop_partial_line(results_path)
    before = read_rows(out)
    recorded = {row_key(row): bytes.fromhex(row["eval_secret"]) for row in before if row.get("eval_secret")}
    todo = [
        replace(cell, secret=recorded[cell.key]) if cell.key in recorded else cell
        for cell in pending(cells, before, rerun_failed=rerun_failed, force=force)
    ]
    rows: list[dict] = []
    results = os.open(results_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:

        def record(row: dict) -> None:
            os.write(results, (json.dumps(row) + "\n").encode())  # one write: a row is whole or absent
            os.fsync(results)
            rows.append(row)
            progress(row)

        failures = build_agents({cell.agent for cell in todo}, arena)
        runnable = []
        for cell in todo:
            if cell.agent.name in failures:
                record(_row(cell, "build_failed", None, time.time(), detail=failures[cell.agent.name]))
            else:
                runnable.append(cell)
        for row in _execute(runnable, arena, workers, dask_address):
            record(row)
    except BaseException:
        runner.terminate_all()
        raise
    finally:
        os.close(results)
    return rows


class SchedulerUnreachable(Exception):
    """The Dask scheduler at the address given cannot be reached."""


DASK_CONNECT_TIMEOUT_S = 20


def _execute(cells: list[Cell], arena: Arena, workers: int, dask_address: str | None) -> Iterator[dict]:
    """Rows of `cells` as they finish: on local worker threads (each cell is two processes) or on Dask."""
    if not cells:
        return
    if dask_address is not None:
        from distributed import Client
        from distributed import as_completed as dask_completed

        try:
            client = Client(dask_address, timeout=DASK_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError, TypeError) as error:
            raise SchedulerUnreachable(f"cannot reach the Dask scheduler at {dask_address!r}: {error}") from None
        with client:
            futures = client.map(run_cell, cells, arena=arena, pure=False)
            for future in dask_completed(futures):
                yield future.result()
        return
    pool = ThreadPoolExecutor(max_workers=workers)
    try:
        for future in as_completed([pool.submit(run_cell, cell, arena) for cell in cells]):
            yield future.result()
    finally:
        runner.terminate_all()  # nothing, after a clean finish; every running cell, after an interruption
        pool.shutdown(wait=True, cancel_futures=True)


def default_readable(agents_folder: Path) -> tuple[Path, ...]:
    """The thin clients next to the agents folder (C and Rust agents build against them)."""
    clients = agents_folder.resolve().parent / "clients"
    return (clients,) if clients.is_dir() else ()

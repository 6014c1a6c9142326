"""`rlbench leaderboard`: every (agent, track, seed) cell, run in isolation, recorded, resumable.

Each cell is one `rlbench run`: a problem server and the agent as two processes wired by pipes.
The agent is untrusted:

- it runs under `prlimit` (address space `memory_mb`, CPU time) and a wall-clock limit;
- its environment is a fresh, minimal one, and the evaluation secret never leaves the server
  process (the server draws it; its result file reveals it after the run);
- only the server's result file counts; whatever the agent prints goes to a log file.

Every cell ends as a row of `results.jsonl`, failures included (crash, timeout, over_budget,
build_failed). A cell whose key (agent, agent version, track, track version, seed) is already
in the file is skipped, so an interrupted leaderboard resumes where it stopped.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from rlbench_server import runner
from rlbench_server.manifest import Agent, Track

RESULTS_FILE = "results.jsonl"
LOG_FOLDER = "logs"
CPU_SLACK_S = 10  # CPU seconds above the wall-clock limit before the kernel stops the agent


@dataclass(frozen=True)
class Cell:
    agent: Agent
    track: Track
    seed: int

    @property
    def key(self) -> tuple:
        return (self.agent.name, self.agent.version, self.track.name, self.track.version, self.seed)

    @property
    def label(self) -> str:
        return f"{self.agent.name}-{self.agent.version}_{self.track.key}_seed{self.seed}"


def row_key(row: dict) -> tuple:
    return (row["agent"], row["agent_version"], row["track"], row["track_version"], row["seed"])


def grid(agents: Iterable[Agent], tracks: Iterable[Track], seeds: int | None = None) -> list[Cell]:
    """Every cell: each agent on each track it enters, for each training seed (0, 1, ...)."""
    tracks = list(tracks)
    return [Cell(agent, track, seed) for agent in agents for track in tracks if agent.enters(track)
            for seed in range(seeds or track.seeds)]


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


def agent_environment() -> dict[str, str]:
    """A minimal environment: a PATH that finds this Python first, and nothing secret."""
    path = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "/usr/bin:/bin")])
    keep = {name: os.environ[name] for name in ("HOME", "LANG", "LC_ALL", "TMPDIR") if name in os.environ}
    return {"PATH": path, **keep}


def limited(command: list[str], track: Track) -> list[str]:
    """The agent's command under its rlimits (prlimit from util-linux)."""
    prlimit = shutil.which("prlimit")
    if prlimit is None:
        raise RuntimeError("prlimit (util-linux) is needed to run untrusted agents with limits")
    memory = track.memory_mb * 1024 * 1024
    cpu = int(math.ceil(track.time_limit_s)) + CPU_SLACK_S
    return [prlimit, f"--as={memory}", f"--cpu={cpu}", "--", *command]


def run_cell(cell: Cell, out: Path) -> dict:
    """Run one cell and return its row (never raises for the agent's faults)."""
    agent, track = cell.agent, cell.track
    (out / LOG_FOLDER).mkdir(parents=True, exist_ok=True)
    started = time.time()
    with open(out / LOG_FOLDER / f"{cell.label}.log", "w") as log:
        try:
            outcome = runner.run(track.problem, track.access, limited(list(agent.run), track), budget=track.budget,
                                 episodes=track.episodes, kwargs=track.kwargs, seed=cell.seed,
                                 time_limit=track.time_limit_s, cwd=str(agent.folder),
                                 environment=agent_environment(), agent_output=log.fileno())
        except OSError as error:
            return _row(cell, "crash", None, started, detail=f"cannot start the agent: {error}")
    record = outcome.record
    if outcome.timed_out:
        status, detail = "timeout", f"killed after {track.time_limit_s} s"
    elif record is None:
        status, detail = "crash", f"the agent exited with code {outcome.agent_exit_code} before its result"
    elif record.get("budget_refusals", 0) > 0:
        status, detail = "over_budget", f"the server refused {record['budget_refusals']} calls past the budget"
    else:
        status, detail = "ok", ""
    return _row(cell, status, record, started, detail=detail)


def _row(cell: Cell, status: str, record: dict | None, started: float, detail: str = "") -> dict:
    agent, track = cell.agent, cell.track
    record = record or {}
    wall = record.get("wall_time_s")
    return {
        "agent": agent.name, "agent_version": agent.version, "language": agent.language,
        "track": track.name, "track_version": track.version, "seed": cell.seed, "status": status, "detail": detail,
        "problem": track.problem, "problem_id": record.get("problem_id"), "problem_version": record.get("problem_version"),
        "access": track.access, "protocol_version": record.get("protocol_version"),
        "score": record.get("score"), "normalised_score": None if "score" not in record else track.normalise(record["score"]),
        "returns": record.get("returns"), "samples_used": record.get("samples_used"), "budget": track.budget,
        "checkpoints": [{**c, "normalised_score": track.normalise(c["score"])} for c in record.get("checkpoints", [])],
        "budget_refusals": record.get("budget_refusals"),
        "wall_time_s": wall, "steps_per_s": record["samples_used"] / wall if wall else None,
        "cell_time_s": time.time() - started, "hostname": socket.gethostname(),
        "session": record.get("session"), "eval_seed_commitment": record.get("eval_seed_commitment"),
        "eval_secret": record.get("eval_secret"),
    }


def build_agents(agents: Iterable[Agent], out: Path) -> dict[str, str]:
    """Build each agent once; returns {agent name: why its build failed} for the failures."""
    failures = {}
    (out / LOG_FOLDER).mkdir(parents=True, exist_ok=True)
    for agent in agents:
        result = agent.build_it()
        if result is not None:
            (out / LOG_FOLDER / f"build_{agent.name}-{agent.version}.log").write_text(result.stdout + result.stderr)
            if result.returncode != 0:
                failures[agent.name] = f"`{agent.build}` exited with code {result.returncode}"
    return failures


def pending(cells: list[Cell], out: Path) -> list[Cell]:
    """The cells that `out` has no row for yet."""
    done = {row_key(row) for row in read_rows(out)}
    return [cell for cell in cells if cell.key not in done]


def run_grid(cells: list[Cell], out: Path, *, workers: int = 1, dask_address: str | None = None,
             progress: Callable[[int], None] = lambda done: None) -> list[dict]:
    """Run the cells not yet recorded in `out`, appending each row as it comes; returns the new rows."""
    out.mkdir(parents=True, exist_ok=True)
    todo = pending(cells, out)
    failures = build_agents({cell.agent for cell in todo}, out)
    rows = []
    with open(out / RESULTS_FILE, "a") as results:
        def record(row: dict) -> None:
            results.write(json.dumps(row) + "\n")
            results.flush()
            os.fsync(results.fileno())  # a kill loses at most the cells still running
            rows.append(row)
            progress(1)

        runnable = []
        for cell in todo:
            if cell.agent.name in failures:
                record(_row(cell, "build_failed", None, time.time(), detail=failures[cell.agent.name]))
            else:
                runnable.append(cell)
        for row in _execute(runnable, out, workers, dask_address):
            record(row)
    return rows


def _execute(cells: list[Cell], out: Path, workers: int, dask_address: str | None):
    """Rows of `cells` as they finish: on local worker threads (each cell is two processes) or on Dask."""
    if not cells:
        return
    if dask_address is not None:
        from distributed import Client, as_completed as dask_completed

        with Client(dask_address) as client:
            futures = client.map(run_cell, cells, out=out, pure=False)
            for future in dask_completed(futures):
                yield future.result()
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for future in as_completed([pool.submit(run_cell, cell, out) for cell in cells]):
            yield future.result()

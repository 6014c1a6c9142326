"""`rlbench run`: a problem server and a sandboxed agent as two processes, wired by two pipes.

The agent finds its end of the pipes in RLBENCH_ADDRESS (`fd:READ,WRITE`) and its access
model in RLBENCH_ACCESS; it holds no other descriptor but its output. Two more pipes join the
runner and the server alone: one hands the server the evaluation secret (so it is in no argv,
environment or file), the other brings back the server's result record (so no file the agent
could write is ever read). The agent runs in the sandbox of `rlbench_server.sandbox`; its
output goes to the runner's stderr (or a log), never where a result is read.

Whatever a run starts, it ends: on return, on an exception, and on Ctrl-C or SIGTERM (which
the command line turns into an exception); `terminate_all` ends every run of the process at
once, for the leaderboard's worker threads.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rlbench.protocol.access import ACCESS_MODELS
from rlbench_server.config import SessionConfig
from rlbench_server.sandbox import Bind, Limits, Sandbox, check_available, memory_use_mb, uid_slot

SERVER_GRACE_S = 30
"""How long the server may take to finish once the agent is gone."""
WATCH_INTERVAL_S = 0.1
"""How often the agent's time and total memory are checked."""


@dataclass
class RunOutcome:
    record: dict | None
    """The server's result record (with `eval_secret` and `sandbox`), or None if it wrote none."""
    agent_exit_code: int | None
    server_exit_code: int | None
    timed_out: bool
    memory_exceeded: bool = False
    peak_memory_mb: float = 0.0
    """The most memory the agent's processes held together at one check."""


def server_command(
    problem: str, access: str, kwargs: dict, config: SessionConfig, secret_fd: int, result_fd: int
) -> list[str]:
    """The pipe server's command line; the secret comes on `secret_fd`, the record leaves on `result_fd`."""
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "serve",
        problem,
        "--access",
        access,
        "--kwargs",
        json.dumps(kwargs),
        "--budget",
        str(config.budget),
        "--episodes",
        str(config.evaluation_episodes),
        "--max-frame",
        str(config.max_frame),
        "--max-reply",
        str(config.max_reply),
        "--max-batch",
        str(config.max_batch),
        "--max-checkpoints",
        str(config.max_checkpoints),
        "--checkpoint-episodes",
        str(config.checkpoint_episodes),
        "--eval-secret-fd",
        str(secret_fd),
        "--result-fd",
        str(result_fd),
        "--die-with-parent",
    ]
    if config.seed is not None:
        command += ["--seed", str(config.seed)]
    return command


_live: set[subprocess.Popen] = set()
_live_lock = threading.Lock()


def terminate_all() -> None:
    """Kill every server and agent that a run of this process has started and not yet reaped."""
    with _live_lock:
        processes = list(_live)
    for process in processes:
        _kill(process)


def _kill(process: subprocess.Popen) -> None:
    """SIGKILL a process and its group (each run's processes lead groups of their own)."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _started(process: subprocess.Popen) -> subprocess.Popen:
    with _live_lock:
        _live.add(process)
    return process


def _reap(process: subprocess.Popen) -> None:
    _kill(process)
    process.wait()
    with _live_lock:
        _live.discard(process)


def run(
    problem: str,
    access: str,
    agent_command: Sequence[str],
    config: SessionConfig,
    *,
    kwargs: dict | None = None,
    limits: Limits | None = None,
    sandbox: bool = True,
    readable: Sequence[Path] = (),
    hidden: Sequence[Path] = (),
    binds: Sequence[Bind] = (),
    cwd: str | Path | None = None,
    environment: dict | None = None,
    agent_output: int | None = None,
) -> RunOutcome:
    """Serve `problem` to `agent_command` over pipes and return the server's result record.

    The agent runs in `cwd` (default: ours), sandboxed unless `sandbox` is False, with `readable`
    folders visible, `hidden` ones covered and `binds` over them (`Sandbox`). It gets
    `environment` (default: PATH, HOME and the locale) plus its RLBENCH_ variables. Its stdout
    and stderr go to the descriptor `agent_output` (default: stdout to our stderr). Raises
    SandboxUnavailable if the sandbox cannot start, OSError if an unsandboxed agent cannot.
    """
    if access not in ACCESS_MODELS:
        raise ValueError(f"unknown access model {access!r}; one of {', '.join(ACCESS_MODELS)}")
    limits = limits or Limits()
    cwd = Path(cwd or os.getcwd()).resolve()
    environment = dict(minimal_environment() if environment is None else environment, RLBENCH_ACCESS=access)
    if config.seed is not None:
        environment["RLBENCH_SEED"] = str(config.seed)
    _require_program(agent_command[0], _on_host(cwd, binds) if sandbox else cwd, environment)
    if sandbox:
        check_available()
        environment.update(HOME="/tmp", TMPDIR="/tmp")
    with uid_slot() if sandbox else contextlib.nullcontext() as uid:
        command = list(agent_command)
        if sandbox:
            command = Sandbox(readable, hidden, limits).command(command, cwd, uid=uid, binds=binds)
        outcome = _run(problem, access, command, config, kwargs or {}, limits, cwd, environment, agent_output)
    if outcome.record is not None:
        outcome.record["sandbox"] = sandbox
    return outcome


def _run(problem, access, command, config, kwargs, limits, cwd, environment, agent_output) -> RunOutcome:
    to_server_read, to_server_write = os.pipe()
    to_agent_read, to_agent_write = os.pipe()
    secret_read, secret_write = os.pipe()
    result_read, result_write = os.pipe()
    os.write(secret_write, config.eval_secret.hex().encode())  # 64 bytes: never blocks on a pipe
    os.close(secret_write)
    record_text = _read_in_background(result_read)  # ends once the server's end and ours are closed
    server = None
    try:
        server = _started(
            subprocess.Popen(
                server_command(problem, access, kwargs, config, secret_read, result_write),
                stdin=to_server_read,
                stdout=to_agent_write,
                pass_fds=(secret_read, result_write),
                start_new_session=True,
            )
        )
        for fd in (to_server_read, to_agent_write, secret_read, result_write):
            os.close(fd)
        to_server_read = to_agent_write = secret_read = result_write = -1
        environment["RLBENCH_ADDRESS"] = f"fd:{to_agent_read},{to_server_write}"
        handed = (to_agent_read, to_server_write)
        to_agent_read = to_server_write = -1  # run_confined closes them once the agent holds them
        agent = run_confined(command, cwd, limits, environment, output=agent_output, handed_over=handed)
        try:
            server.wait(timeout=SERVER_GRACE_S)
        except subprocess.TimeoutExpired:
            pass
        _reap(server)
        return RunOutcome(
            _parse_record(record_text()),
            agent.exit_code,
            server.returncode,
            agent.timed_out,
            agent.memory_exceeded,
            agent.peak_memory_mb,
        )
    finally:
        if server is not None:
            _reap(server)
        for fd in (to_server_read, to_server_write, to_agent_read, to_agent_write, secret_read, result_write):
            if fd >= 0:
                os.close(fd)


@dataclass
class Confined:
    """How a confined process ended."""

    exit_code: int | None
    timed_out: bool
    memory_exceeded: bool
    peak_memory_mb: float


def run_confined(
    command: Sequence[str],
    cwd: Path,
    limits: Limits,
    environment: dict,
    *,
    output: int | None = None,
    handed_over: Sequence[int] = (),
) -> Confined:
    """Run `command` (a sandbox's, usually) to its end under `limits`' wall clock and total memory.

    `handed_over` descriptors are passed to it and closed here once it has started. Its stdin is
    /dev/null; its stdout and stderr go to `output` (default: stdout to our stderr). Whatever
    happens here, the process and its group are gone on return.
    """
    try:
        process = _started(
            subprocess.Popen(
                command,
                pass_fds=tuple(handed_over),
                env=environment,
                cwd=cwd,
                stdin=subprocess.DEVNULL,
                stdout=sys.stderr.fileno() if output is None else output,
                stderr=output,
                start_new_session=True,
            )
        )
    finally:
        for fd in handed_over:
            os.close(fd)
    try:
        timed_out, memory_exceeded, peak = _watch(process, limits)
    finally:
        _reap(process)
    return Confined(process.returncode, timed_out, memory_exceeded, peak)


def _on_host(path: Path, binds: Sequence[Bind]) -> Path:
    """The host folder the sandbox shows at `path`: a bind's source where one covers it (a staged copy)."""
    for bind in binds:
        target = bind.target.resolve()
        if path == target or target in path.parents:
            return bind.source.resolve() / path.relative_to(target)
    return path


def _require_program(program: str, cwd: Path, environment: dict) -> None:
    """FileNotFoundError unless `program` names an executable (here, before any sandbox hides why)."""
    found = (
        shutil.which(program, path=environment.get("PATH"))
        if os.sep not in program
        else (cwd / program if os.access(cwd / program, os.X_OK) else None)
    )
    if found is None:
        raise FileNotFoundError(2, "No such file or directory", program)


def _watch(agent: subprocess.Popen, limits: Limits) -> tuple[bool, bool, float]:
    """Wait for the agent, killing it past its wall-clock or total memory limit.

    Returns (timed out, memory exceeded, peak memory in MiB).
    """
    deadline = None if limits.time_limit_s is None else time.monotonic() + limits.time_limit_s
    peak = 0.0
    while True:
        try:
            agent.wait(timeout=WATCH_INTERVAL_S)
            return False, False, peak
        except subprocess.TimeoutExpired:
            pass
        peak = max(peak, memory_use_mb(agent.pid))
        if peak > limits.memory_mb:
            _kill(agent)
            return False, True, peak
        if deadline is not None and time.monotonic() > deadline:
            _kill(agent)
            return True, False, peak


def _read_in_background(fd: int):
    """Read `fd` to its end on a thread (a long record must not block the server); returns a join."""
    chunks: list[bytes] = []

    def read() -> None:
        with os.fdopen(fd, "rb") as stream:
            chunks.append(stream.read())

    thread = threading.Thread(target=read, daemon=True)
    thread.start()

    def join() -> bytes:
        thread.join()
        return b"".join(chunks)

    return join


def _parse_record(text: bytes) -> dict | None:
    try:
        record = json.loads(text) if text else None
    except ValueError:
        return None
    return record if isinstance(record, dict) else None


def minimal_environment() -> dict[str, str]:
    """PATH (this Python's folder first), HOME and the locale: nothing else of ours reaches the agent."""
    path = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "/usr/bin:/bin")])
    keep = {name: os.environ[name] for name in ("HOME", "LANG", "LC_ALL") if name in os.environ}
    return {"PATH": path, **keep}

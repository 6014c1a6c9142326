"""`rlbench run`: a problem server and an agent as two processes, wired by two pipes.

The agent finds its end of the pipes in RLBENCH_ADDRESS (`fd:READ,WRITE`) and its access
model in RLBENCH_ACCESS. Its stdout is sent to the runner's stderr, so nothing it prints
can pass for a result: the record is the one the server writes to a file of the runner's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass

from rlbench.access import ACCESS_MODELS
from rlbench.wire import MAX_FRAME_BYTES
from rlbench_server.session import SessionConfig


@dataclass
class RunOutcome:
    record: dict | None
    agent_exit_code: int | None
    server_exit_code: int | None
    timed_out: bool


def server_command(problem: str, access: str, kwargs: dict, budget: int, episodes: int, seed: int | None,
                   eval_secret: str | None, max_frame: int, max_batch: int, result_path: str) -> list[str]:
    command = [sys.executable, "-m", "rlbench_server", "serve", problem, "--access", access,
               "--kwargs", json.dumps(kwargs), "--budget", str(budget), "--episodes", str(episodes),
               "--max-frame", str(max_frame), "--max-batch", str(max_batch), "--result", result_path]
    if seed is not None:
        command += ["--seed", str(seed)]
    if eval_secret is not None:
        command += ["--eval-secret", eval_secret]
    return command


def run(problem: str, access: str, agent_command: list[str], *, budget: int, episodes: int,
        kwargs: dict | None = None, seed: int | None = None, max_frame: int = MAX_FRAME_BYTES,
        max_batch: int = SessionConfig.max_batch, eval_secret: str | None = None, time_limit: float | None = None,
        cwd: str | None = None, environment: dict | None = None, agent_output: int | None = None) -> RunOutcome:
    """Serve `problem` to `agent_command` over pipes and return the server's result record.

    The agent gets `environment` (default: this process's) plus its RLBENCH_ variables. Its
    stdout and stderr go to the descriptor `agent_output` (default: stdout to our stderr).
    """
    if access not in ACCESS_MODELS:
        raise ValueError(f"unknown access model {access!r}; one of {', '.join(ACCESS_MODELS)}")
    with tempfile.TemporaryDirectory(prefix="rlbench-run-") as scratch:
        result_path = os.path.join(scratch, "result.json")
        to_server_read, to_server_write = os.pipe()
        to_agent_read, to_agent_write = os.pipe()
        try:
            server = subprocess.Popen(
                server_command(problem, access, kwargs or {}, budget, episodes, seed, eval_secret, max_frame,
                               max_batch, result_path),
                stdin=to_server_read, stdout=to_agent_write)
            environment = dict(os.environ if environment is None else environment,
                               RLBENCH_ADDRESS=f"fd:{to_agent_read},{to_server_write}", RLBENCH_ACCESS=access)
            if seed is not None:
                environment["RLBENCH_SEED"] = str(seed)
            try:
                agent = subprocess.Popen(agent_command, pass_fds=(to_agent_read, to_server_write),
                                         env=environment, cwd=cwd,
                                         stdout=sys.stderr.fileno() if agent_output is None else agent_output,
                                         stderr=agent_output)
            except OSError:
                server.kill()
                server.wait()
                raise
        finally:
            for fd in (to_server_read, to_server_write, to_agent_read, to_agent_write):
                os.close(fd)
        timed_out = False
        try:
            agent.wait(timeout=time_limit)
        except subprocess.TimeoutExpired:
            timed_out = True
            agent.kill()
            agent.wait()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        record = None
        if os.path.exists(result_path):
            with open(result_path) as handle:
                record = json.load(handle)
        return RunOutcome(record, agent.returncode, server.returncode, timed_out)

"""Test helpers for rlbench and for agents' own tests: real server processes over real pipes,
scored runs through `rlbench run`, and in-process sessions.

The repository's root `conftest.py` loads this module as a pytest plugin, so the fixtures below
(`spawn`, and the sandbox's read access to `tmp_path`) serve every test folder; the functions are
imported by name (`from rlbench_server.testing import run_record`).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence

import pytest

import rlbench
from rlbench_server import registry
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session

PROBLEMS = ["kakade-two-state-v1", "mountain-car-v1"]
TEST_SECRET = "00" * 32


def serve_command(problem: str, *options: str) -> list[str]:
    """The command line of a problem server speaking on stdin/stdout.

    The secret is pinned because it also seeds the server's sampling stream: a test whose numbers
    depend on samples would otherwise draw a fresh stream on every run. A later `--eval-secret`
    in `options` overrides it.
    """
    return [sys.executable, "-m", "rlbench_server", "serve", problem, "--eval-secret", TEST_SECRET, *options]


def run_command(problem: str, access: str, agent: Sequence[str], **server_options) -> list[str]:
    """`rlbench run` of the `agent` command on `problem` at `access`, with the pinned secret.

    Keyword options become the run's flags: `budget=500` is `--budget 500`, `json=True` is
    `--json`, `max_checkpoints=0` is `--max-checkpoints 0`; None and False leave a flag out.
    """
    flags: list[str] = []
    for name, value in server_options.items():
        flag = "--" + name.replace("_", "-")
        if value is True:
            flags.append(flag)
        elif value is not None and value is not False:
            flags += [flag, str(value)]
    return [
        sys.executable,
        "-m",
        "rlbench_server",
        "run",
        "--problem",
        problem,
        "--access",
        access,
        "--eval-secret",
        TEST_SECRET,
        *flags,
        "--",
        *agent,
    ]


def run_process(
    problem: str, access: str, agent: Sequence[str], timeout: float = 60, **server_options
) -> subprocess.CompletedProcess:
    """`rlbench run_command(problem, access, agent, ...)` run to its end: exit status, stdout and stderr."""
    command = run_command(problem, access, agent, **server_options)
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)


def run_record(problem: str, access: str, agent: Sequence[str], timeout: float = 120, **server_options) -> dict:
    """The result record `rlbench run --json` prints for `run_command(problem, access, agent, ...)`."""
    result = run_process(problem, access, agent, timeout, json=True, **server_options)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.fixture(autouse=True)
def _agents_may_read_tmp_path(request):
    """Agents run sandboxed, as an unprivileged uid when the tests run as root: pytest's private
    (0700) tmp_path must be readable by others for an agent script written there."""
    if "tmp_path" in request.fixturenames:
        request.getfixturevalue("tmp_path").chmod(0o755)


@pytest.fixture
def spawn():
    """spawn(problem, access, *server_options, **session_options) -> a live rlbench.Session over pipes."""
    sessions = []

    def _spawn(problem: str, access: str, *options: str, **session_options) -> rlbench.Session:
        session = rlbench.spawn(serve_command(problem, *options), access=access, **session_options)
        sessions.append(session)
        return session

    yield _spawn
    for session in sessions:
        session.close()


def in_process(problem: str, **config) -> Session:
    """A server-side Session without a transport, for tests of the state machine itself."""
    config.setdefault("eval_secret", bytes(32))
    return Session(Hosted(registry.make(problem)), SessionConfig(**config))

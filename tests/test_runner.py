"""`rlbench run`'s runner: what it checks before it starts an agent."""

import sys

import pytest

from rlbench_server import runner
from rlbench_server.config import SessionConfig
from rlbench_server.sandbox import Bind, Limits
from rlbench_server.testing import TEST_SECRET

AGENT = "import rlbench\nwith rlbench.connect() as session:\n    session.evaluate(lambda observation: 0)\n"


def test_a_program_built_only_in_the_staged_copy_is_found_there(tmp_path):
    """The leaderboard builds an agent in a staged copy bound over its folder: the program the
    agent runs exists in the copy, not in the folder itself (reinforce-c's build/reinforce)."""
    folder, stage = tmp_path / "agent", tmp_path / "stage"
    folder.mkdir()
    stage.mkdir()
    (stage / "agent.py").write_text(AGENT)
    program = stage / "run-agent"
    program.write_text(f"#!/bin/sh\nexec {sys.executable} agent.py\n")
    program.chmod(0o755)
    for path in (tmp_path, folder, stage):
        path.chmod(0o755)
    config = SessionConfig(budget=100, evaluation_episodes=2, seed=0, eval_secret=bytes.fromhex(TEST_SECRET))
    with pytest.raises(FileNotFoundError):  # without the bind there is nothing to run
        runner.run("kakade-two-state-v1", "reset", ["./run-agent"], config, cwd=folder)
    outcome = runner.run(
        "kakade-two-state-v1",
        "reset",
        ["./run-agent"],
        config,
        cwd=folder,
        binds=[Bind(stage, folder)],
        readable=[tmp_path],
        limits=Limits(time_limit_s=60),
    )
    assert outcome.agent_exit_code == 0 and outcome.record is not None and outcome.record["episodes"] == 2


def test_the_agents_python_path_never_reaches_the_server(tmp_path):
    """A leaderboard cell puts the agent's own src/ on its PYTHONPATH: a `sitecustomize` there runs in
    the agent, never in the server, which holds the secret and writes the record outside the sandbox."""
    folder, hook, marker = tmp_path / "agent", tmp_path / "hook", tmp_path / "hook-ran"
    for path in (folder, hook):
        path.mkdir()
    (folder / "agent.py").write_text(AGENT)
    (hook / "sitecustomize.py").write_text(
        f"import os, sys\ntry:\n    open({str(marker)!r}, 'a').write(' '.join(sys.argv) + '\\n')\nexcept OSError:\n    pass\n"
    )
    for path in (tmp_path, folder, hook):
        path.chmod(0o755)
    config = SessionConfig(budget=100, evaluation_episodes=2, seed=0, eval_secret=bytes.fromhex(TEST_SECRET))
    environment = runner.minimal_environment() | {"PYTHONPATH": str(hook)}
    control = runner.run(
        "kakade-two-state-v1", "reset", [sys.executable, "agent.py"], config, sandbox=False,
        cwd=folder, environment=environment,
    )  # fmt: skip
    assert control.record is not None and "agent.py" in marker.read_text()  # the hook runs where it reaches
    marker.unlink()
    outcome = runner.run(
        "kakade-two-state-v1", "reset", [sys.executable, "agent.py"], config,
        cwd=folder, environment=environment, readable=[tmp_path], limits=Limits(time_limit_s=60),
    )  # fmt: skip
    assert outcome.record is not None and outcome.record["episodes"] == 2
    assert not marker.exists(), marker.read_text()  # neither the server nor the sandboxed agent wrote it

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

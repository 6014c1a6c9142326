"""The C agent `agents/reinforce-c` (thesis Algorithm 1) learns, and runs clean under valgrind."""

import shutil
import sys
from pathlib import Path

import pytest

from rlbench_server import runner
from rlbench_server.sandbox import Limits
from rlbench_server.session import SessionConfig
from rlbench_server.testing import TEST_SECRET

AGENT = str(Path(__file__).resolve().parents[1] / "build/reinforce")
RANDOM = [sys.executable, "-m", "rlbench_agent_random"]


def score(problem: str, agent: list[str], budget: int, seed: int = 1) -> float:
    config = SessionConfig(budget=budget, evaluation_episodes=100, seed=seed, eval_secret=bytes.fromhex(TEST_SECRET))
    outcome = runner.run(problem, "reset", agent, config, limits=Limits(time_limit_s=300))
    assert outcome.agent_exit_code == 0 and outcome.record is not None, outcome
    return outcome.record["score"]


@pytest.mark.parametrize(
    "problem, budget, margin",
    [
        ("kakade-two-state-v1", 20_000, 5.0),  # random about 7, optimum 17.9995
        ("mccallum-maze-v1", 60_000, 20.0),  # random about -79 steps, a good stochastic policy about -12
    ],
)
def test_reinforce_beats_the_random_agent(problem, budget, margin):
    assert Path(AGENT).exists(), "`make test` builds agents/reinforce-c first"
    assert score(problem, [AGENT], budget) > score(problem, RANDOM, budget) + margin


def test_a_whole_agent_run_is_clean_under_valgrind():
    valgrind = shutil.which("valgrind")
    assert valgrind, "`make test` installs valgrind"
    command = [valgrind, "--quiet", "--leak-check=full", "--errors-for-leak-kinds=all", "--error-exitcode=99", AGENT]
    config = SessionConfig(budget=2_000, evaluation_episodes=5, seed=2, eval_secret=bytes.fromhex(TEST_SECRET))
    outcome = runner.run("kakade-two-state-v1", "reset", command, config, limits=Limits(time_limit_s=300))
    assert outcome.agent_exit_code == 0 and outcome.record is not None and outcome.record["episodes"] == 5

"""agents/psdp: exact PSDP and Iterated PSDP (thesis ch. 7) on the maze POMDPs of section 7.7.1."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rlbench
from conftest import TEST_SECRET, serve_command

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "agents/psdp"))
from maze_table import policy_values  # noqa: E402
from psdp import Model, induced_distribution, iterated_psdp, psdp, uniform_baseline  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def maze(name: str):
    with rlbench.spawn(serve_command(name), access="explicit") as session:
        return Model.from_tables(session.tables()), session.discount, session.horizon


def totals(name: str) -> tuple[float, float]:
    """Total steps to the goal over the start cells: PSDP with uniform mu, and Iterated PSDP."""
    model, discount, horizon = maze(name)
    cells = np.flatnonzero(model.start)
    uniform, _ = psdp(model, uniform_baseline(model, horizon), discount)
    iterated, _, _ = iterated_psdp(model, discount, horizon, 100)
    return tuple(float(-policy_values(model, p, discount)[cells].sum()) for p in (uniform, iterated))


@pytest.mark.parametrize("name, expected", [
    ("hallway-maze-v1", (21, 21)),   # the thesis: 21, 21
    ("sutton-maze-v1", (412, 412)),  # the thesis: 412, 412
    ("mccallum-maze-v1", (63, 63)),  # the thesis: 55, 48 (see agents/psdp/README.md)
])
def test_the_maze_table(name, expected):
    assert totals(name) == expected


def test_psdp_values_are_exact_policy_values():
    """V_0 from the backward pass equals the value of the returned policy, evaluated afresh."""
    model, discount, horizon = maze("mccallum-maze-v1")
    policy, value = psdp(model, uniform_baseline(model, horizon), discount)
    assert np.allclose(value, policy_values(model, policy, discount))


def test_the_induced_distribution_is_the_policy_state_distribution():
    model, discount, horizon = maze("hallway-maze-v1")
    policy, value = psdp(model, uniform_baseline(model, horizon), discount)
    mu = induced_distribution(model, policy)
    assert np.isclose(mu[0].sum(), 1) and np.all(np.diff(mu.sum(axis=1)) <= 1e-12)  # mass only leaves, at the goal
    # The expected steps to the goal is the mass still walking, summed over time.
    assert mu.sum() == pytest.approx(-model.start @ value)


def test_with_its_own_induced_mu_psdp_never_gets_worse():
    """Proposition 7.6.1: Iterated PSDP's value improves with each loop (here: never falls)."""
    model, discount, horizon = maze("mccallum-maze-v1")
    policy, value = psdp(model, uniform_baseline(model, horizon), discount)
    for _ in range(3):
        policy, new_value = psdp(model, induced_distribution(model, policy), discount)
        assert model.start @ new_value >= model.start @ value - 1e-9
        value = new_value


def test_the_server_scores_the_planned_policy():
    """21 steps over Hallway's 6 start cells: the server's episodes, from random start cells, average 3.5."""
    result = subprocess.run([sys.executable, "-m", "rlbench_server", "run", "--problem", "hallway-maze-v1", "--access",
                             "explicit", "--episodes", "1000", "--eval-secret", TEST_SECRET, "--json", "--",
                             sys.executable, str(ROOT / "agents/psdp/psdp.py")],
                            capture_output=True, text=True, timeout=120, check=True)
    record = json.loads(result.stdout)
    assert record["ci95"][0] < -3.5 < record["ci95"][1] and abs(record["score"] + 3.5) < 0.2

"""`rlbench check`: every registered problem passes, and each check catches what it names."""

import subprocess
import sys

import numpy as np
import pytest

from rlbench.protocol.spaces import Discrete
from rlbench_problems.two_state import KakadeTwoState
from rlbench_server import registry
from rlbench_server.check import (
    CheckFailed,
    check_explicit_tables,
    check_metadata,
    check_sampling_matches_tables,
    check_seeded_determinism,
    check_spec_sheet,
    check_values_in_spaces,
    run_checks,
)
from rlbench_server.problem import GenerativeProblem, Transition


@pytest.mark.parametrize("name", sorted(registry.problem_classes()))
def test_every_registered_problem_passes_every_check(name):
    failures = [f"{o.name}: {o.message}" for o in run_checks(registry.make(name)) if not o.passed]
    assert not failures


def test_the_command_reports_each_check_and_its_verdict():
    result = subprocess.run(
        [sys.executable, "-m", "rlbench_server", "check", "kakade-two-state-v1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0
    assert result.stdout.splitlines() == [
        f"pass  {name}"
        for name in (
            "metadata",
            "spec_sheet",
            "explicit_tables",
            "seeded_determinism",
            "values_in_spaces",
            "sampling_matches_tables",
            "derived_models_agree",
            "access_models",
        )
    ]


class Walk(GenerativeProblem):
    """A random walk on the integers 0..9, used to break one rule at a time.

    ## Source
    Test only.

    ## Version history
    - v1: first version.
    """

    id, version = "walk", 1
    state_space = observation_space = Discrete(10)
    action_space = Discrete(2)
    discount, horizon, reward_range = 1.0, 20, (0.0, 1.0)

    def start(self, rng):
        return 5, 5

    def sample(self, state, action, rng):
        state = int(np.clip(state + (1 if rng.random() < 0.5 else -1), 0, 9))
        return Transition(state, state, float(state == 9), state == 9)


class UsesGlobalRandomness(Walk):
    def sample(self, state, action, rng):
        return super().sample(state, action, np.random.default_rng())


class LeavesItsSpace(Walk):
    def sample(self, state, action, rng):
        return Transition(state + 1, state + 1, 0.0, False)


class BadReward(Walk):
    def sample(self, state, action, rng):
        return Transition(state, state, 5.0, False)


class NoSpecSheet(Walk):
    """Just a walk."""


class BadMetadata(Walk):
    id = "Walk-v1"


class BrokenTables(KakadeTwoState):
    def tables(self):
        tables = super().tables()
        tables.transition["probability"][0] = 0.5
        return tables


class TooManyStates(KakadeTwoState):
    state_space = Discrete(3)


@pytest.mark.parametrize(
    "check,problem,message",
    [
        (check_seeded_determinism, UsesGlobalRandomness(), "other than the rng"),
        (check_values_in_spaces, LeavesItsSpace(), "outside state_space"),
        (check_values_in_spaces, BadReward(), "outside reward_range"),
        (check_spec_sheet, NoSpecSheet(), "Source"),
        (check_metadata, BadMetadata(), "lowercase words"),
        (check_explicit_tables, BrokenTables(), "row 0 sums to 0.5"),
        (check_explicit_tables, TooManyStates(), "do not match"),
    ],
)
def test_each_check_names_the_likely_cause(check, problem, message):
    with pytest.raises(CheckFailed, match=message):
        check(problem)


def test_a_sampler_that_disagrees_with_its_tables_is_caught(monkeypatch):
    from rlbench_server import check as module

    class Lying(GenerativeProblem):
        state_space = observation_space = action_space = Discrete(2)

        def start(self, rng):
            return 0, 0

        def sample(self, state, action, rng):
            if (state, action) == (0, 0):
                return Transition(int(rng.random() < 0.9), 0, 0.0, False)  # the tables say 1/2
            return Transition({(0, 1): 1, (1, 0): 1, (1, 1): 0}[state, action], 0, 0.0, False)

    problem = KakadeTwoState()
    table = problem.tables()
    table.transition.update(
        state=np.array([0, 0, 0, 1, 1]),
        action=np.array([0, 0, 1, 0, 1]),
        next_state=np.array([0, 1, 1, 1, 0]),
        probability=np.array([0.5, 0.5, 1, 1, 1]),
    )
    monkeypatch.setattr(problem, "tables", lambda: table)
    monkeypatch.setattr(module, "_simulator", lambda problem: Lying())
    with pytest.raises(CheckFailed, match="disagree"):
        check_sampling_matches_tables(problem)


def test_a_crashing_problem_fails_its_checks_without_crashing_the_checker():
    class Crashes(Walk):
        def start(self, rng):
            raise RuntimeError("boom")

    outcomes = {o.name: o for o in run_checks(Crashes())}
    assert not outcomes["seeded_determinism"].passed and "boom" in outcomes["seeded_determinism"].message
    assert outcomes["metadata"].passed


def test_a_server_derivation_that_disagrees_with_the_problem_is_caught(monkeypatch):
    from rlbench_server import check as module

    class ShiftedStarts(Walk):
        def start(self, rng):
            return 6, 6

    monkeypatch.setattr(module, "_simulator", lambda problem: ShiftedStarts())
    with pytest.raises(CheckFailed, match="seeded starts served over the wire differ"):
        module.check_derived_models_agree(Walk())


def test_kl_uncertainty_sets_are_validated():
    tables = KakadeTwoState().tables()
    ok = {"kind": "kl", "direction": "nominal_to_model", "radius": np.full(4, 0.1)}
    type(tables)(**{**vars(tables), "uncertainty": ok}).validate()
    for broken, message in [
        ({**ok, "direction": "sideways"}, "direction"),
        ({**ok, "radius": np.full(3, 0.1)}, "radius"),
        ({**ok, "radius": np.full(4, -1.0)}, "radius"),
        ({"kind": "ball"}, "unknown"),
    ]:
        with pytest.raises(ValueError, match=message):
            type(tables)(**{**vars(tables), "uncertainty": broken}).validate()

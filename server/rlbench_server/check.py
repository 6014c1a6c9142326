"""`rlbench check PROBLEM`: small named checks of a problem, each naming the likely cause.

Every check takes the problem and returns nothing when it passes, or raises `CheckFailed`
whose message says what went wrong and what usually causes it. `run_checks` runs them all;
one failing check never hides the others.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats

from rlbench.protocol.access import derivable_from
from rlbench.protocol.spaces import Box, Dict, Discrete, MultiBinary, MultiDiscrete, Tuple
from rlbench.protocol.wire import decode, encode
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import EnvironmentProblem, ExplicitProblem, FactoredProblem, GenerativeProblem, Problem
from rlbench_server.session import Session

SEEDS = range(20)
ROLLOUTS, ROLLOUT_STEPS = 10, 50
SIGNIFICANCE = 1e-4
DRAWS = 2000
ID_PATTERN = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")
SPEC_SECTIONS = ("Source", "Version history")
SPACES = (Discrete, Box, MultiDiscrete, MultiBinary, Dict, Tuple)


class CheckFailed(Exception):
    """A check's verdict; the message names the problem found and its likely cause."""


@dataclass
class Outcome:
    name: str
    passed: bool
    message: str = ""


def _random_action(space, rng: np.random.Generator):
    return space.item(space.sample(rng, 1), 0)


def _inside(space, value) -> bool:
    try:
        space.validate_batch(space.stack([value]), "value")
    except Exception:
        return False
    return True


def _simulator(problem: Problem) -> GenerativeProblem:
    return Hosted(problem).simulator


# ---- the checks ---------------------------------------------------------------------------


def check_metadata(problem: Problem) -> None:
    """The id, version, discount, horizon, reward range and failure declaration are well formed."""
    if not ID_PATTERN.match(getattr(problem, "id", "")):
        raise CheckFailed(
            f"id {getattr(problem, 'id', None)!r} is not lowercase words joined by '-' "
            "(the version is separate: set `version`, not a '-v1' suffix)"
        )
    if type(problem.version) is not int or problem.version < 0:
        raise CheckFailed(f"version {problem.version!r} must be a non-negative int")
    if not 0.0 <= problem.discount <= 1.0:
        raise CheckFailed(f"discount {problem.discount} lies outside [0, 1]")
    if type(problem.horizon) is not int or problem.horizon < 1:
        raise CheckFailed(
            f"horizon {problem.horizon!r} must be a positive int: evaluation episodes need a finite length"
        )
    low, high = problem.reward_range
    if not low <= high:
        raise CheckFailed(f"reward_range {problem.reward_range} has low > high")
    if problem.terminal_is_failure and problem.failed is not None:
        raise CheckFailed("failures are declared twice: set terminal_is_failure or define failed(states), not both")
    names = ("observation_space", "action_space") + (
        () if isinstance(problem, EnvironmentProblem) else ("state_space",)
    )
    for name in names:
        if not isinstance(getattr(problem, name, None), SPACES):
            raise CheckFailed(f"{name} is not one of the spaces of rlbench.protocol.spaces")


def check_spec_sheet(problem: Problem) -> None:
    """The class docstring is a spec sheet that names its source and version history."""
    doc = inspect.getdoc(type(problem)) or ""
    missing = [section for section in SPEC_SECTIONS if f"## {section}" not in doc]
    if missing:
        raise CheckFailed(
            f"the docstring lacks the spec-sheet sections {missing}: say where the problem "
            "comes from (or that it is a reconstruction) and how its versions differ"
        )


def check_explicit_tables(problem: Problem) -> None:
    """Explicit tables (or factors) are valid distributions whose sizes match the spaces."""
    if isinstance(problem, FactoredProblem):
        factored = problem.factored()
        try:
            factored.validate()
        except ValueError as error:
            raise CheckFailed(f"the factored description is invalid: {error}") from None
        if (
            problem.state_space != MultiDiscrete(np.array(factored.state_values))
            or problem.action_space != MultiDiscrete(np.array(factored.action_values))
            or problem.observation_space != problem.state_space
        ):
            raise CheckFailed(
                "the spaces must be MultiDiscrete(state_values), MultiDiscrete(action_values) "
                "and the observation space the state space"
            )
        return
    if not isinstance(problem, ExplicitProblem):
        return
    tables = problem.tables()
    try:
        tables.validate()
    except ValueError as error:
        raise CheckFailed(f"the tables are invalid: {error}") from None
    expected = (problem.state_space, problem.action_space, problem.observation_space)
    sizes = (tables.num_states, tables.num_actions, tables.num_observations)
    if any(not isinstance(space, Discrete) or space.n != size for space, size in zip(expected, sizes)):
        raise CheckFailed(f"the spaces do not match the tables' sizes (states, actions, observations) = {sizes}")


def _visible(problem: Problem, values: tuple) -> bytes:
    """The bytes of a start or transition as a client could see them (a live environment is not)."""
    if isinstance(problem, EnvironmentProblem):
        values = values[1:]
    return encode({"type": "v", "v": list(values)})


def check_seeded_determinism(problem: Problem) -> None:
    """The same seed gives the same start and the same transition, to the byte."""
    simulator = _simulator(problem)
    for seed in SEEDS:
        starts = [simulator.start(np.random.default_rng(seed)) for _ in range(2)]
        if _visible(problem, starts[0]) != _visible(problem, starts[1]):
            raise CheckFailed(
                f"start with seed {seed} differs between two calls: the problem draws randomness "
                "from somewhere other than the rng it is given (np.random.*, random, time)"
            )
        action = _random_action(problem.action_space, np.random.default_rng(seed))
        draws = [simulator.sample(start[0], action, np.random.default_rng(seed + 1)) for start in starts]
        if _visible(problem, draws[0]) != _visible(problem, draws[1]):
            raise CheckFailed(
                f"sample with seed {seed + 1} differs between two calls: the problem draws "
                "randomness from somewhere other than the rng, or keeps state between calls"
            )


def check_values_in_spaces(problem: Problem) -> None:
    """Random rollouts stay inside the declared spaces and reward range."""
    simulator = _simulator(problem)
    rng = np.random.default_rng(0)
    low, high = problem.reward_range
    for rollout in range(ROLLOUTS):
        state, observation = simulator.start(rng)
        for step in range(ROLLOUT_STEPS):
            where = f"(rollout {rollout}, step {step})"
            if problem.state_space is not None and not _inside(problem.state_space, state):
                raise CheckFailed(f"state {state!r} {where} lies outside state_space: widen the space or clip")
            if not _inside(problem.observation_space, observation):
                raise CheckFailed(
                    f"observation {observation!r} {where} lies outside observation_space (check its dtype and bounds)"
                )
            state, observation, reward, terminal = simulator.sample(
                state, _random_action(problem.action_space, rng), rng
            )
            if not low <= reward <= high:
                raise CheckFailed(f"reward {reward} {where} lies outside reward_range {problem.reward_range}")
            if not isinstance(terminal, (bool, np.bool_)):
                raise CheckFailed(f"terminal must be a bool, got {type(terminal).__name__} {where}")
            if terminal:
                break


def check_sampling_matches_tables(problem: Problem) -> None:
    """The derived seeded generative model draws next states with the tables' probabilities."""
    if isinstance(problem, FactoredProblem):
        _check_sampling_matches_factors(problem)
        return
    if not isinstance(problem, ExplicitProblem):
        return
    tables = problem.tables()
    simulator = _simulator(problem)
    t = tables.transition
    rows = np.unique(t["state"] * tables.num_actions + t["action"])
    rng = np.random.default_rng(0)
    for row in rng.choice(rows, size=min(10, len(rows)), replace=False):
        state, action = divmod(int(row), tables.num_actions)
        mask = (t["state"] == state) & (t["action"] == action)
        expected = np.bincount(t["next_state"][mask], weights=t["probability"][mask], minlength=tables.num_states)
        draws = [simulator.sample(state, action, rng).state for _ in range(DRAWS)]
        _compare_frequencies(draws, expected, f"state {state}, action {action}", "the tables")


def _check_sampling_matches_factors(problem: FactoredProblem) -> None:
    factored = problem.factored()
    simulator = _simulator(problem)
    rng = np.random.default_rng(0)
    for trial in range(3):
        state = problem.state_space.sample(rng, 1)[0]
        action = problem.action_space.sample(rng, 1)[0]
        draws = np.array([simulator.sample(state, action, rng).state for _ in range(DRAWS)])
        for variable, factor in enumerate(factored.transition):
            _compare_frequencies(
                draws[:, variable],
                factor.table[factor.index(state, action)],
                f"variable {variable} (trial {trial})",
                "its factor",
            )


def _compare_frequencies(draws, expected: np.ndarray, where: str, source: str) -> None:
    """Chi-square test (fixed seed upstream) of sampled values against their probabilities."""
    counts = np.bincount(draws, minlength=len(expected))
    support = expected > 0
    if np.any(counts[~support]):
        raise CheckFailed(f"{where}: sampled a value of probability 0 in {source}")
    if support.sum() > 1 and stats.chisquare(counts[support], expected[support] * len(draws)).pvalue < SIGNIFICANCE:
        raise CheckFailed(f"{where}: sampled frequencies disagree with {source}")


def check_derived_models_agree(problem: Problem) -> None:
    """Seeded starts and transitions served over the wire equal the richest model's own answers."""
    if isinstance(problem, EnvironmentProblem):
        return  # nothing richer than reset to compare with
    simulator = _simulator(problem)
    session = Session(Hosted(problem), SessionConfig(budget=100, eval_secret=bytes(32)))
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    seeds = np.arange(5, dtype=np.uint64)
    served = decode(encode(session.handle({"type": "start", "seeds": seeds})))
    direct = [simulator.start(np.random.default_rng(seed)) for seed in seeds.tolist()]
    if encode({"type": "v", "v": [served["states"], served["observations"]]}) != encode(
        {
            "type": "v",
            "v": [
                problem.state_space.stack([s for s, _ in direct]),
                problem.observation_space.stack([o for _, o in direct]),
            ],
        }
    ):
        raise CheckFailed(
            "seeded starts served over the wire differ from the problem's own: a state or "
            "observation does not survive encoding in its declared space (check dtypes)"
        )
    action = _random_action(problem.action_space, np.random.default_rng(0))
    actions = problem.action_space.stack([action] * len(direct))
    served = decode(
        encode(session.handle({"type": "sample", "states": served["states"], "actions": actions, "seeds": seeds}))
    )
    expected = [
        simulator.sample(state, action, np.random.default_rng(seed)) for (state, _), seed in zip(direct, seeds.tolist())
    ]
    if not np.array_equal(served["rewards"], [t.reward for t in expected]) or encode(
        {"type": "v", "v": served["states"]}
    ) != encode({"type": "v", "v": problem.state_space.stack([t.state for t in expected])}):
        raise CheckFailed("seeded transitions served over the wire differ from the problem's own")


def check_access_models(problem: Problem) -> None:
    """Every derivable access model opens a session, steps, and is scored, through the codec."""
    hosted = Hosted(problem)
    for access in derivable_from(problem.richest_access):
        config = SessionConfig(budget=10, evaluation_episodes=2, eval_secret=bytes(32), seed=0)
        session = Session(hosted, config)

        def call(message: dict, session: Session = session, access: str = access) -> dict:
            reply = decode(encode(session.handle(decode(encode(message)))))
            if reply["type"] == "error":
                raise CheckFailed(f"at {access}, {message['type']} failed: {reply['code']}: {reply['message']}")
            return reply

        call({"type": "hello", "protocol": [1], "access": access})
        if access != "trace":
            call({"type": "reset"})
        action = _random_action(problem.action_space, np.random.default_rng(0))
        call({"type": "step", "actions": problem.action_space.stack([action])})
        if access == "trace":
            for _ in range(9):
                call({"type": "step", "actions": problem.action_space.stack([action])})
        reply = call({"type": "evaluate"})
        while reply["type"] == "observe":
            reply = call({"type": "act", "actions": problem.action_space.stack([action] * len(reply["episodes"]))})
        if not np.isfinite(reply["record"]["score"]):
            raise CheckFailed(f"at {access}, the evaluation score is {reply['record']['score']}")


CHECKS: list[Callable[[Problem], None]] = [
    check_metadata,
    check_spec_sheet,
    check_explicit_tables,
    check_seeded_determinism,
    check_values_in_spaces,
    check_sampling_matches_tables,
    check_derived_models_agree,
    check_access_models,
]


def run_checks(problem: Problem) -> list[Outcome]:
    """Run every check; a check that raises anything else than CheckFailed fails with that error."""
    outcomes = []
    for check in CHECKS:
        name = check.__name__.removeprefix("check_")
        try:
            check(problem)
        except CheckFailed as failure:
            outcomes.append(Outcome(name, False, str(failure)))
        except Exception as error:  # a crash inside the problem is a failed check, not a crashed checker
            outcomes.append(Outcome(name, False, f"the problem raised {type(error).__name__}: {error}"))
        else:
            outcomes.append(Outcome(name, True))
    return outcomes

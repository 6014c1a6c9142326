"""Edge rules of SPEC.md sections 4, 7 and 8, checked on the session state machine."""

import numpy as np
import pytest

from rlbench.protocol.spaces import Box, Discrete
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import GenerativeProblem, Transition
from rlbench_server.session import Session
from rlbench_server.testing import in_process


def opened(access="seeded-generative", problem="kakade-two-state-v1", **config):
    session = in_process(problem, **config)
    assert session.handle({"type": "hello", "protocol": [1], "access": access})["type"] == "welcome"
    return session


def code(reply: dict) -> str | None:
    return reply.get("code")


def test_start_needs_exactly_one_of_count_and_seeds():
    session = opened()
    assert code(session.handle({"type": "start", "count": 1, "seeds": [1]})) == "invalid_argument"
    assert code(session.handle({"type": "start"})) == "invalid_argument"
    assert session.handle({"type": "start", "seeds": [1, 2]})["states"].shape == (2,)


@pytest.mark.parametrize("seeds", [[1.0], [True], [-1], [2**64], ["1"], np.array([1.5]), np.array([[1]])])
def test_seeds_must_be_integers_in_the_uint64_range(seeds):
    reply = opened().handle({"type": "sample", "states": [0], "actions": [0], "seeds": seeds})
    assert code(reply) == "invalid_argument"


def test_seeds_of_any_integer_dtype_or_a_list_give_the_same_draws():
    session = opened()
    replies = [
        session.handle({"type": "start", "seeds": seeds})
        for seeds in ([3, 2**64 - 1], np.array([3, 2**64 - 1], dtype=np.uint64))
    ]
    assert replies[0]["states"].tolist() == replies[1]["states"].tolist()


def test_an_empty_reset_resets_nothing_and_costs_nothing():
    session = opened("reset")
    reply = session.handle({"type": "reset", "instances": []})
    assert reply["instances"].tolist() == [] and session.budget.used == 0
    assert code(session.handle({"type": "step", "actions": [0]})) == "out_of_sequence"


def test_reset_rejects_repeats_and_unknown_instances():
    session = opened("reset")
    assert code(session.handle({"type": "reset", "instances": [0, 0]})) == "invalid_argument"
    assert code(session.handle({"type": "reset", "instances": [1]})) == "out_of_range"


def test_lists_and_nested_lists_are_batches():
    session = opened(problem="mountain-car-v1")
    reply = session.handle({"type": "sample", "states": [[-0.5, 0.0]], "actions": [1], "seeds": [0]})
    assert reply["states"].shape == (1, 2)
    assert code(session.handle({"type": "sample", "states": [[-0.5, None]], "actions": [1]})) == "invalid_argument"
    assert code(session.handle({"type": "sample", "states": [[-0.5, 0.0]], "actions": [True]})) == "invalid_argument"


def test_states_actions_and_seeds_need_the_same_length():
    session = opened()
    assert (
        code(session.handle({"type": "sample", "states": [0, 1], "actions": [0], "seeds": [1, 2]}))
        == "invalid_argument"
    )
    assert (
        code(session.handle({"type": "sample", "states": [0, 1], "actions": [0, 1], "seeds": [1]}))
        == "invalid_argument"
    )


def test_arguments_are_checked_before_the_limits_and_the_budget():
    session = opened(budget=0, max_batch=1)
    two = {"type": "sample", "states": [0, 0], "actions": [0, 0], "seeds": [1, 2]}
    assert code(session.handle(two | {"actions": [0, 7]})) == "out_of_range"
    assert code(session.handle(two)) == "limit_exceeded"
    assert code(session.handle({"type": "sample", "states": [0], "actions": [0], "seeds": [1]})) == "budget_exhausted"


def test_access_is_checked_before_the_arguments():
    session = opened("reset")
    assert code(session.handle({"type": "sample", "states": "garbage"})) == "access_denied"


def test_the_episode_state_is_checked_after_the_arguments_and_before_the_budget():
    session = opened("reset", budget=0)
    assert code(session.handle({"type": "step", "actions": [9]})) == "out_of_range"
    assert code(session.handle({"type": "step", "actions": [0]})) == "out_of_sequence"


def test_welcome_announces_every_limit():
    welcome = in_process(
        "kakade-two-state-v1", max_instances=4, max_batch=9, max_checkpoints=3, max_frame=5000, max_reply=6000
    ).handle({"type": "hello", "protocol": [1], "access": "reset"})
    assert welcome["limits"] == {
        "max_frame": 5000,
        "max_reply": 6000,
        "max_batch": 9,
        "max_instances": 4,
        "max_checkpoints": 3,
    }


class FailsOnAction1(GenerativeProblem):
    """A problem with a bug: it raises whenever action 1 is taken."""

    id, version = "fails-on-action-1", 1
    state_space = observation_space = action_space = Discrete(2)
    discount, horizon, reward_range = 1.0, 5, (0.0, 1.0)

    def start(self, rng):
        return 0, 0

    def sample(self, state, action, rng):
        if action == 1:
            raise RuntimeError("bug in the problem")
        return Transition(1, 1, 1.0, False)


@pytest.mark.parametrize("access", ["reset", "trace"])
def test_a_failing_problem_gives_internal_error_and_changes_nothing(access):
    session = Session(Hosted(FailsOnAction1()), SessionConfig(eval_secret=bytes(32), budget=100))
    session.handle({"type": "hello", "protocol": [1], "access": access, "instances": 2})
    if access == "reset":
        session.handle({"type": "reset"})
    before = (session.budget.used, list(session.episodes.states), session.episodes.clock.steps.tolist())
    reply = session.handle({"type": "step", "actions": [0, 1]})
    assert (reply["code"], reply["fatal"]) == ("internal_error", False)
    assert "bug in the problem" in reply["message"]
    assert (session.budget.used, list(session.episodes.states), session.episodes.clock.steps.tolist()) == before
    assert session.handle({"type": "step", "actions": [0, 0]})["rewards"].tolist() == [1.0, 1.0]


class ContinuousActions(GenerativeProblem):
    """x' = x + a with a in [-1, 1]^2: the problem must receive each action as an array."""

    id, version = "continuous-actions", 1
    state_space = observation_space = Box(np.full(2, -np.inf), np.full(2, np.inf))
    action_space = Box(-np.ones(2), np.ones(2))
    discount, horizon, reward_range = 1.0, 3, (-np.inf, 0.0)

    def start(self, rng):
        return np.zeros(2), np.zeros(2)

    def sample(self, state, action, rng):
        assert isinstance(action, np.ndarray) and action.shape == (2,)
        state = state + action
        return Transition(state, state.copy(), -float(np.abs(state).sum()), False)


def test_box_actions_reach_the_problem_as_arrays():
    session = Session(Hosted(ContinuousActions()), SessionConfig(eval_secret=bytes(32), evaluation_episodes=2))
    session.handle({"type": "hello", "protocol": [1], "access": "generative", "instances": 2})
    reply = session.handle({"type": "sample", "states": np.zeros((1, 2)), "actions": [[0.5, -1.0]]})
    assert reply["states"].tolist() == [[0.5, -1.0]]
    session.handle({"type": "reset"})
    assert session.handle({"type": "step", "actions": np.full((2, 2), 0.25)})["rewards"].tolist() == [-0.5, -0.5]
    assert code(session.handle({"type": "step", "actions": np.full((2, 2), 2.0)})) == "out_of_range"
    observe = session.handle({"type": "evaluate"})
    while observe["type"] == "observe":
        observe = session.handle({"type": "act", "actions": np.ones((len(observe["episodes"]), 2))})
    assert observe["record"]["returns"] == [-12.0, -12.0]  # -(2 + 4 + 6)


@pytest.mark.parametrize(
    "values,error",
    [
        (np.array([[256, 1]]), "OutOfRange"),
        (np.array([[-255, 1]]), "OutOfRange"),
        (np.array([[0.9, 1.0]]), "InvalidArgument"),
    ],
)
def test_integer_boxes_do_not_wrap_or_truncate(values, error):
    box = Box(np.zeros(2, dtype=np.uint8), np.ones(2, dtype=np.uint8))
    with pytest.raises(getattr(__import__("rlbench"), error)):
        box.validate_batch(values, "states")
    assert box.validate_batch(np.array([[1.0, 0.0]]), "states").dtype == np.uint8

"""Gymnasium environments served at the reset and trace models (`gym:ENV_ID`)."""

import gymnasium
import numpy as np
import pytest
from gym_test_envs import DictTupleEnv
from gymnasium import spaces as gym_spaces

import rlbench
from rlbench.protocol.wire import decode, encode
from rlbench_problems.gym_env import GymProblem, space_from_gymnasium
from rlbench_server import handshake, registry
from rlbench_server.check import run_checks
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session


def opened(problem, access="reset", **config) -> Session:
    session = Session(Hosted(problem), SessionConfig(eval_secret=bytes(32), seed=0, **config))
    assert session.handle({"type": "hello", "protocol": [1], "access": access})["type"] == "welcome"
    return session


def over_the_wire(session: Session, message: dict) -> dict:
    return decode(encode(session.handle(decode(encode(message)))))


def test_every_space_kind_crosses_the_wire_and_back():
    problem = registry.make("gym:rlbench-test/DictTuple-v1")
    assert problem.observation_space == space_from_gymnasium(DictTupleEnv.observation_space)
    session = opened(problem)
    welcome_reply = handshake.welcome(session.hosted, session.config, session.id, session.offered, session.opening)
    welcome = rlbench.protocol.spaces.space_from_wire(decode(encode(welcome_reply))["spaces"]["observation"])
    assert welcome == problem.observation_space
    observations = over_the_wire(session, {"type": "reset"})["observations"]
    value = problem.observation_space.item(observations, 0)
    assert list(value) == list(DictTupleEnv.observation_space.spaces)  # Gymnasium sorts the keys
    assert DictTupleEnv.observation_space.contains({**value, "pair": tuple(value["pair"])})
    action = problem.action_space.stack([(3, np.array([0.5]))])
    reply = over_the_wire(session, {"type": "step", "actions": action})
    assert reply["rewards"].tolist() == [3.5]
    bad = problem.action_space.stack([(3, np.array([1.5]))])
    assert session.handle({"type": "step", "actions": bad})["code"] == "out_of_range"


def test_the_time_limit_is_the_servers():
    problem = registry.make("gym:CartPole-v1", horizon=7)
    session = opened(problem)
    session.handle({"type": "reset"})
    flags = []
    for _ in range(7):
        reply = session.handle({"type": "step", "actions": np.array([0 if len(flags) % 2 else 1])})
        flags.append((bool(reply["terminated"][0]), bool(reply["truncated"][0])))
        if any(flags[-1]):
            break
    assert flags[-1] == (False, True) and len(flags) == 7


def test_evaluation_episodes_repeat_with_the_same_secret():
    def returns():
        session = opened(registry.make("gym:CartPole-v1"), evaluation_episodes=5)
        reply = session.handle({"type": "evaluate"})
        while reply["type"] == "observe":
            actions = (reply["observations"][:, 2] > 0).astype(np.int64)  # push toward the lean
            reply = session.handle({"type": "act", "actions": actions})
        return reply["record"]["returns"]

    first = returns()
    assert first == returns() and len(set(first)) > 1


def test_gym_problems_offer_only_reset_and_trace(spawn):
    with pytest.raises(rlbench.AccessUnavailable, match="reset"):
        spawn("gym:FrozenLake-v1", "generative")
    session = spawn("gym:FrozenLake-v1", "trace", "--budget", "50", "--episodes", "5")
    assert session.state_space is None
    for _ in range(50):
        session.step(1)
    assert session.evaluate(lambda o: 0)["criterion"] == "average_reward"


@pytest.mark.parametrize(
    "env_id,action",
    [("CartPole-v1", 1), ("MountainCar-v0", 2), ("Acrobot-v1", 0), ("Pendulum-v1", np.array([1.5], dtype=np.float32))],
)
def test_classic_control_is_a_seeded_generative_model(env_id, action):
    """sample(s, a) is what a fresh Gymnasium environment placed in s does with a."""
    problem = registry.make(f"gym:{env_id}")
    assert problem.richest_access == "seeded-generative"
    session = opened(problem, "seeded-generative")
    start = session.handle({"type": "start", "seeds": [5]})
    state = start["states"][0]
    reply = session.handle(
        {"type": "sample", "states": start["states"], "actions": problem.action_space.stack([action]), "seeds": [0]}
    )
    reference = gymnasium.make(env_id).unwrapped
    reference.reset(seed=123)
    reference.state = np.array(state)
    observation, reward, terminated, _, _ = reference.step(action)
    np.testing.assert_array_equal(reply["observations"][0], observation)
    assert (reply["rewards"][0], reply["terminal"][0]) == (reward, terminated)
    np.testing.assert_array_equal(reply["states"][0], np.asarray(reference.state, dtype=np.float64))


@pytest.mark.parametrize(
    "env_id",
    ["CartPole-v1", "MountainCar-v0", "Pendulum-v1", "Acrobot-v1", "FrozenLake-v1", "rlbench-test/DictTuple-v1"],
)
def test_classic_environments_pass_every_check(env_id):
    failures = [f"{o.name}: {o.message}" for o in run_checks(registry.make(f"gym:{env_id}")) if not o.passed]
    assert not failures


def test_unsupported_spaces_and_unknown_ids_are_refused():
    with pytest.raises(ValueError, match="cannot travel"):
        space_from_gymnasium(gym_spaces.Text(5))
    with pytest.raises(ValueError, match="NoSuchEnv"):
        registry.make("gym:NoSuchEnv-v0")


def test_make_kwargs_reach_gymnasium():
    problem = registry.make("gym:FrozenLake-v1", is_slippery=False, map_name="8x8")
    assert problem.observation_space == rlbench.Discrete(64) and problem.kwargs == {
        "is_slippery": False,
        "map_name": "8x8",
    }
    assert isinstance(problem, GymProblem) and problem.id == "gym-frozenlake" and problem.version == 1

"""rlbench.gym: rlbench problems as Gymnasium environments, checked by Gymnasium's own tools."""

import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gym_test_envs import DictTupleEnv
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.wrappers import FlattenObservation, RecordEpisodeStatistics, TimeLimit

import rlbench
import rlbench.gym as rlbench_gym
from rlbench.protocol.access import rank
from rlbench_server import registry
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session

TESTS = Path(__file__).resolve().parent
PROBLEMS = sorted(registry.problem_classes())
SEEDED = [
    name for name in PROBLEMS if rank(registry.problem_classes()[name].richest_access) <= rank("seeded-generative")
]
DICT_TUPLE = "gym:gym_test_envs:rlbench-test/DictTuple-v1"
IGNORED_SEED = rlbench_gym.RESET_IGNORES_SEEDS.format(access="reset")


@pytest.fixture
def test_envs_importable(monkeypatch):
    """Spawned servers import tests/gym_test_envs.py."""
    monkeypatch.setenv("PYTHONPATH", str(TESTS))


def checked(env) -> list[str]:
    """Gymnasium's checker on env; the warnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # A collection during the check may finalise another test's leftovers: not the checker's warning.
        warnings.simplefilter("ignore", ResourceWarning)
        check_env(env)
    return [str(warning.message) for warning in caught]


EXPLAINED_WARNINGS = {
    # The spaces say what the problems are; Gymnasium only suspects a mistake.
    "portfolio-v1": ["maximum value is infinity"],  # the price and the wealth have no upper bound
    "tetris-features-v1": ["maximum and minimum values are equal"] * 2,  # feature 21 is the constant 1
    "gym:CartPole-v1": ["minimum value is -infinity", "maximum value is infinity"],  # Gymnasium's own bounds
    "cart-pole-v1": ["minimum value is -infinity", "maximum value is infinity"],  # the same bounds as Gymnasium's
}


def unexplained(problem: str, messages: list[str]) -> list[str]:
    expected = list(EXPLAINED_WARNINGS.get(problem, []))
    left = []
    for message in messages:
        match = next((phrase for phrase in expected if phrase in message), None)
        if match is None:
            left.append(message)
        else:
            expected.remove(match)
    assert expected == [], f"an explained warning no longer appears: {expected}"
    return left


@pytest.mark.parametrize("problem", [*PROBLEMS, "gym:CartPole-v1"])
def test_the_checker_passes_at_the_reset_model(problem):
    """Besides the problems' explained warnings, the one warning is ours and expected: reset seeds
    cannot be honoured without seeds in the model."""
    env = rlbench_gym.make(problem, "reset")
    try:
        assert env.spec.nondeterministic
        messages = checked(env)
        assert sum(IGNORED_SEED in message for message in messages) == 1
        assert unexplained(problem, [message for message in messages if IGNORED_SEED not in message]) == []
    finally:
        env.close()


@pytest.mark.parametrize("problem", SEEDED)
def test_the_checker_passes_with_its_determinism_checks_at_the_seeded_generative_model(problem):
    """With seeds in the model the spec says deterministic, so Gymnasium checks repeatability too."""
    env = rlbench_gym.make(problem, "seeded-generative")
    try:
        assert not env.spec.nondeterministic
        assert unexplained(problem, checked(env)) == []
    finally:
        env.close()


def test_a_seeded_reset_repeats_the_episode():
    env = rlbench_gym.make("mountain-car-v1", "seeded-generative")
    episodes = []
    for _ in range(2):
        observation, _ = env.reset(seed=5)
        steps = [env.step(action)[:4] for action in (0, 2, 2, 1)]
        episodes.append((observation, steps))
    different, _ = env.reset(seed=6)
    env.close()
    assert data_equivalence(episodes[0], episodes[1], exact=True)
    assert not np.array_equal(different, episodes[0][0])


def test_under_trace_the_first_reset_starts_the_life_and_a_second_is_refused():
    env = rlbench_gym.make("kakade-two-state-v1", "trace")
    observation, _ = env.reset()
    assert observation in env.observation_space
    for _ in range(150):  # past the horizon of 100: the life goes on without a reset
        observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    with pytest.raises(rlbench.AccessDenied, match="trace access model forbids resets"):
        env.reset()
    env.close()


def test_an_unmodified_training_loop_runs_through_gymnasium_wrappers():
    """TimeLimit, RecordEpisodeStatistics and FlattenObservation on a remote maze, random actions."""
    env = FlattenObservation(RecordEpisodeStatistics(TimeLimit(rlbench_gym.make("mccallum-maze-v1"), 30)))
    env.action_space.seed(0)
    observation, _ = env.reset()
    episodes, steps = [], 0
    while len(episodes) < 5:
        assert observation.shape == (7,) and observation.sum() == 1  # a one-hot of 7 wall readings
        observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert reward == -1.0
        if terminated or truncated:
            episodes.append(info["episode"])
            assert info["episode"]["l"] == steps <= 30 and info["episode"]["r"] == -steps
            assert truncated == (steps == 30 and not terminated)
            observation, _ = env.reset()
            steps = 0
    env.close()


@pytest.mark.parametrize("problem", ["mccallum-maze-v1", "kakade-two-state-v1"])
def test_the_vector_adapter_matches_single_adapters_with_the_same_seeds(problem):
    """Instance i of make_vec(reset(seed=s)) follows RemoteEnv(reset(seed=s + i)), autoresets included."""
    count, rng = 3, np.random.default_rng(0)
    vector = rlbench_gym.make_vec(problem, count, "seeded-generative")
    singles = [rlbench_gym.make(problem, "seeded-generative") for _ in range(count)]
    assert vector.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    observations, _ = vector.reset(seed=11)
    assert [single.reset(seed=11 + i)[0] for i, single in enumerate(singles)] == observations.tolist()
    ends = 0
    for _ in range(250):
        actions = rng.integers(vector.single_action_space.n, size=count)
        observations, rewards, terminated, truncated, infos = vector.step(actions)
        for i, single in enumerate(singles):
            observation, reward, done, cut, _ = single.step(int(actions[i]))
            assert (reward, done, cut) == (rewards[i], terminated[i], truncated[i])
            if done or cut:
                ends += 1
                assert infos["_final_obs"][i] and infos["final_obs"][i] == observation
                observation, _ = single.reset()
            assert observation == observations[i]
    assert ends >= 3, "the run should cross several autoresets"
    for env in (vector, *singles):
        env.close()


def test_the_vector_adapter_at_the_reset_model_resets_ended_instances_itself():
    vector = rlbench_gym.make_vec("mccallum-maze-v1", 4)
    vector.reset()
    ends = 0
    for _ in range(300):
        _, rewards, terminated, truncated, infos = vector.step(vector.action_space.sample())
        ends += int((terminated | truncated).sum())
        assert np.all(rewards == -1.0)
    vector.close()
    assert ends > 0


def test_dict_and_tuple_spaces_and_values_come_back_equal(test_envs_importable):
    """A served Gymnasium environment with Dict and Tuple spaces: equal spaces, and the values the
    same server (in-process, same seed) produces."""
    env = rlbench_gym.make(DICT_TUPLE, server_options=["--seed", "0", "--eval-secret", "00" * 32])
    assert env.observation_space == DictTupleEnv.observation_space
    assert env.action_space == DictTupleEnv.action_space
    here = Session(Hosted(registry.make(DICT_TUPLE)), SessionConfig(eval_secret=bytes(32), seed=0))
    here.handle({"type": "hello", "protocol": [1], "access": "reset"})
    space = here.hosted.problem.observation_space
    expected = here.handle({"type": "reset"})["observations"]
    observation, _ = env.reset()
    assert observation in DictTupleEnv.observation_space
    assert data_equivalence(observation, rlbench_gym.item(space, rlbench_gym.from_wire(space, expected), 0), exact=True)
    action = (3, np.array([0.25]))
    observation, reward, *_ = env.step(action)
    expected = here.handle({"type": "step", "actions": here.hosted.problem.action_space.stack([action])})
    assert reward == 3.25 == expected["rewards"][0]
    assert data_equivalence(
        observation, rlbench_gym.item(space, rlbench_gym.from_wire(space, expected["observations"]), 0), exact=True
    )
    env.close()


def test_problems_are_registered_under_the_rlbench_namespace():
    assert {f"rlbench/{name}" for name in PROBLEMS} <= set(gymnasium.registry)
    env = gymnasium.make("rlbench/mountain-car-v1")
    with pytest.warns(UserWarning, match="cannot honour reset seeds"):
        observation, _ = env.reset(seed=0)
    assert observation in env.observation_space and env.spec.id == "rlbench/mountain-car-v1"
    env.close()
    vector = gymnasium.make_vec("rlbench/kakade-two-state-v1", num_envs=2, vectorization_mode="vector_entry_point")
    assert vector.reset()[0].shape == (2,)
    vector.close()


def test_an_address_connects_to_a_running_server(tmp_path):
    address = f"ipc://{tmp_path}/mountain.sock"
    server = subprocess.Popen([sys.executable, "-m", "rlbench_server", "serve", "mountain-car-v1", "--listen", address])
    try:
        for _ in range(100):
            if (tmp_path / "mountain.sock").exists():
                break
            time.sleep(0.05)
        env = rlbench_gym.make(address, session_options={"timeout": 10})
        observation, _ = env.reset()
        assert observation in env.observation_space
        with pytest.raises(ValueError, match="keyword arguments belong to the server"):
            rlbench_gym.make(address, rows=3)
        env.close()
    finally:
        server.terminate()
        server.wait()


def test_the_client_works_without_gymnasium_and_says_what_the_adapter_needs():
    script = (
        "import sys; sys.modules['gymnasium'] = None\n"  # an import of gymnasium now fails
        "import rlbench\n"
        "try:\n    import rlbench.gym\nexcept ImportError as error:\n    print(error)\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert "rlbench.gym needs Gymnasium: pip install 'rlbench[gym]'" in result.stdout

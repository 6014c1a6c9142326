"""cart-pole-v1 (problems/rlbench_problems/cart_pole.py) against the installed Gymnasium's CartPole-v1."""

import gymnasium
import numpy as np
import pytest

import rlbench
from rlbench_problems.cart_pole import CartPole, step
from rlbench_server import registry


def gymnasium_step(env, state: np.ndarray, action: int) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Gymnasium's next state (its internal floats), observation, reward and termination from `state`."""
    env.unwrapped.state = np.array(state)
    env.unwrapped.steps_beyond_terminated = None
    observation, reward, terminated, _, _ = env.step(action)
    return np.array(env.unwrapped.state, dtype=np.float64), observation, reward, terminated


def test_every_step_matches_gymnasium_along_random_trajectories():
    env = gymnasium.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    problem, rng = CartPole(), np.random.default_rng(0)
    steps = terminations = 0
    for _ in range(200):
        state, observation = problem.start(rng)
        env.reset(seed=int(rng.integers(2**31)))
        for _ in range(problem.horizon):
            action = int(rng.integers(2))
            expected_state, expected_observation, expected_reward, expected_terminated = gymnasium_step(
                env, state, action
            )
            transition = problem.sample(state, action, rng)
            np.testing.assert_allclose(transition.state, expected_state, rtol=1e-13, atol=1e-15)
            assert transition.observation.dtype == expected_observation.dtype == np.float32
            np.testing.assert_allclose(transition.observation, expected_observation, rtol=1e-6, atol=1e-7)
            assert (transition.reward, transition.terminal) == (expected_reward, expected_terminated)
            steps += 1
            if transition.terminal:
                terminations += 1
                break
            state = transition.state
    assert terminations == 200 and steps > 2000, "random actions drop every pole, after many steps in all"


def test_the_spaces_start_and_horizon_are_gymnasiums():
    env = gymnasium.make("CartPole-v1")
    problem = registry.make("cart-pole-v1")
    np.testing.assert_array_equal(problem.observation_space.low, env.observation_space.low)
    np.testing.assert_array_equal(problem.observation_space.high, env.observation_space.high)
    assert problem.action_space.n == env.action_space.n and problem.horizon == env.spec.max_episode_steps == 500
    starts = np.array([problem.start(np.random.default_rng(seed))[0] for seed in range(500)])
    assert np.all(np.abs(starts) <= 0.05) and np.abs(starts).max() > 0.049


def test_a_batched_step_equals_single_steps():
    rng = np.random.default_rng(1)
    states = rng.uniform(-0.3, 0.3, size=(64, 4))
    actions = rng.integers(2, size=64)
    batched, terminated = step(states, actions)
    singles = [step(states[i : i + 1], actions[i : i + 1]) for i in range(64)]
    np.testing.assert_array_equal(batched, np.concatenate([s for s, _ in singles]))
    np.testing.assert_array_equal(terminated, np.concatenate([t for _, t in singles]))


@pytest.mark.parametrize("bad", [2, -1])
def test_the_server_refuses_an_action_outside_the_two(spawn, bad):
    session = spawn("cart-pole-v1", "seeded-generative")
    state, _ = session.start(seed=0)
    with pytest.raises(rlbench.OutOfRange):
        session.sample(state, bad, seed=1)

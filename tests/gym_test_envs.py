"""Gymnasium environments for the tests, registered on import (a server can serve them as
`gym:gym_test_envs:rlbench-test/DictTuple-v1` when tests/ is on its PYTHONPATH)."""

import copy

import gymnasium
import numpy as np
from gymnasium import spaces as gym_spaces


class DictTupleEnv(gymnasium.Env):
    """Observations and actions of every composite kind; the reward echoes the action."""

    observation_space = gym_spaces.Dict(
        {
            "position": gym_spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
            "mode": gym_spaces.Discrete(3, start=-1),
            "flags": gym_spaces.MultiBinary(4),
            "pair": gym_spaces.Tuple((gym_spaces.Discrete(2), gym_spaces.MultiDiscrete([3, 5]))),
        }
    )
    action_space = gym_spaces.Tuple((gym_spaces.Discrete(4), gym_spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64)))

    def __init__(self):
        self.observation_space = copy.deepcopy(type(self).observation_space)  # its own generator

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))  # all randomness from the seed
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        choice, amount = action
        return self.observation_space.sample(), float(choice + amount[0]), self.t >= 3, False, {}


if "rlbench-test/DictTuple-v1" not in gymnasium.registry:
    gymnasium.register("rlbench-test/DictTuple-v1", entry_point=DictTupleEnv, max_episode_steps=10)

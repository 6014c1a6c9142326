"""Any registered Gymnasium environment as an rlbench problem: `rlbench serve gym:ENV_ID`."""

from __future__ import annotations

import dataclasses
import importlib
import math
import re

import numpy as np

from rlbench.protocol import spaces
from rlbench_server.problem import Environment, EnvironmentProblem, GenerativeProblem, Transition


def space_from_gymnasium(space) -> spaces.Space:
    """The rlbench space that carries a Gymnasium space's values losslessly; ValueError if none does."""
    from gymnasium import spaces as gym_spaces

    if isinstance(space, gym_spaces.Discrete):
        return spaces.Discrete(int(space.n), int(space.start))
    if isinstance(space, gym_spaces.Box):
        return spaces.Box(space.low, space.high)
    if isinstance(space, gym_spaces.MultiDiscrete) and space.nvec.ndim == 1:
        return spaces.MultiDiscrete(space.nvec, space.start)
    if isinstance(space, gym_spaces.MultiBinary) and len(space.shape) == 1:
        return spaces.MultiBinary(int(space.shape[0]))
    if isinstance(space, gym_spaces.Dict):
        return spaces.Dict({name: space_from_gymnasium(sub) for name, sub in space.spaces.items()})
    if isinstance(space, gym_spaces.Tuple):
        return spaces.Tuple(tuple(space_from_gymnasium(sub) for sub in space.spaces))
    raise ValueError(
        f"a Gymnasium {space} cannot travel: rlbench carries Discrete, Box, 1-d MultiDiscrete, "
        "1-d MultiBinary, Dict and Tuple spaces"
    )


class GymEnvironment(Environment):
    """One Gymnasium environment; Gymnasium's own time limit is removed (the server truncates)."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed: int):
        observation, _ = self.env.reset(seed=seed)
        return observation

    def step(self, action):
        observation, reward, terminated, truncated, _ = self.env.step(action)
        # An environment that truncates itself before the horizon cannot go on: its episode ends.
        return observation, reward, terminated or truncated


class GymProblem(EnvironmentProblem):
    """A registered Gymnasium environment, served at the reset and trace models.

    ## Description
    `gym:ENV_ID` makes the environment with `gymnasium.make` and the keyword arguments given
    with `--kwargs` (besides `horizon` and `discount`, which are ours). The environment's own
    documentation (`rlbench info gym:ENV_ID` shows its summary) describes its dynamics.

    ## Spaces
    The environment's spaces, carried losslessly: Discrete (with its start), Box (with its
    dtype and bounds), 1-d MultiDiscrete, 1-d MultiBinary, and Dict and Tuple of these. An
    environment with any other space is refused when it is made.

    ## Episodes
    Gymnasium's TimeLimit is removed; the server truncates at `horizon` instead, which is the
    environment's registered `max_episode_steps` unless `horizon` is given (1000 if neither).
    An episode the environment itself truncates earlier is reported as terminated. Each
    episode runs in a fresh environment, reset with a seed drawn from the server's generator
    (evaluation: from the secret), so runs with fixed seeds repeat. `discount` defaults to 1.

    ## Source
    Gymnasium (Farama Foundation), the environment registry of the installed version.

    ## Version history
    - v1: first version. The problem's version is the environment's registered version.
    """

    def __init__(self, env_id: str, horizon: int | None = None, discount: float = 1.0, **make_kwargs):
        import gymnasium

        spec = gymnasium.spec(env_id)
        self._spec = dataclasses.replace(spec, max_episode_steps=None)
        self._make_kwargs = make_kwargs
        # A gym: problem takes its id and version from its environment, not from its class.
        self.id = "gym-" + re.sub(r"[^a-z0-9]+", "-", spec.name.lower()).strip("-")
        self.version = spec.version if spec.version is not None else 1
        probe = self._make()
        self.observation_space = space_from_gymnasium(probe.observation_space)
        self.action_space = space_from_gymnasium(probe.action_space)
        self.horizon = int(horizon or spec.max_episode_steps or 1000)
        self.discount = float(discount)
        self.reward_range = (-math.inf, math.inf)
        doc_lines = [line.strip() for line in (type(probe.unwrapped).__doc__ or "").splitlines()]
        self.summary = next((line for line in doc_lines if line and not line.startswith("#")), env_id)
        probe.close()

    def _make(self):
        import gymnasium

        return gymnasium.make(self._spec, **self._make_kwargs)

    def make_environment(self) -> GymEnvironment:
        return GymEnvironment(self._make())


CLASSIC_STATE_BOUNDS = {
    "CartPole": ([-math.inf] * 4, [math.inf] * 4),
    "MountainCar": ([-1.2, -0.07], [0.6, 0.07]),
    "Acrobot": ([-math.pi, -math.pi, -4 * math.pi, -9 * math.pi], [math.pi, math.pi, 4 * math.pi, 9 * math.pi]),
    "Pendulum": ([-math.inf, -8.0], [math.inf, 8.0]),
}
"""The internal state (`env.unwrapped.state`) of the classic-control environments whose state can be set."""


class GymClassicControl(GenerativeProblem):
    """A classic-control Gymnasium environment whose state can be set: the seeded generative model.

    ## Description
    CartPole, MountainCar (discrete actions), Acrobot and Pendulum keep their whole state in
    `env.unwrapped.state` and draw no randomness when they step (Acrobot's torque noise is off
    by default), so setting that state and stepping is an exact simulator started anywhere.
    `start` resets the environment with a seed drawn from the generator it is given.

    ## Spaces
    The state is the environment's internal state as float64 (CartPole (x, x', theta,
    theta'); MountainCar (x, v); Acrobot (theta1, theta2, theta1', theta2'); Pendulum (theta,
    theta')); the observation and action spaces are Gymnasium's.

    ## Episodes
    As for every `gym:` problem: Gymnasium's time limit is removed and the server truncates
    at `horizon` (the registered `max_episode_steps` unless given); `discount` defaults to 1.
    CartPole's every termination (the pole fell) is a failure in the result record; the others
    terminate at a goal (MountainCar, Acrobot) or never (Pendulum) and declare no failures.

    ## Source
    Gymnasium (Farama Foundation), classic_control environments of the installed version.

    ## Version history
    - v1: first version. The problem's version is the environment's registered version.
      CartPole's failures were declared later without a version bump: metadata for the result
      record, no change of dynamics.
    """

    def __init__(self, env_id: str, horizon: int | None = None, discount: float = 1.0, **make_kwargs):
        gym = GymProblem(env_id, horizon=horizon, discount=discount, **make_kwargs)
        for name in (
            "id",
            "version",
            "observation_space",
            "action_space",
            "horizon",
            "discount",
            "reward_range",
            "summary",
        ):
            setattr(self, name, getattr(gym, name))
        self.terminal_is_failure = gym._spec.name == "CartPole"  # the pole fell; the others terminate at a goal
        low, high = CLASSIC_STATE_BOUNDS[gym._spec.name]
        self.state_space = spaces.Box(np.array(low), np.array(high))
        self._env = gym._make().unwrapped
        self._env.reset(seed=0)

    def start(self, rng):
        observation, _ = self._env.reset(seed=int(rng.integers(2**63)))
        return np.array(self._env.state, dtype=np.float64), observation

    def sample(self, state, action, rng):
        self._env.state = np.array(state, dtype=np.float64)
        if hasattr(self._env, "steps_beyond_terminated"):
            self._env.steps_beyond_terminated = None  # CartPole remembers its last termination
        observation, reward, terminated, _, _ = self._env.step(action)
        return Transition(np.array(self._env.state, dtype=np.float64), observation, float(reward), bool(terminated))


def make_gym(env_id: str, **kwargs) -> GymProblem | GymClassicControl:
    """The `gym` problem source: `gym:CartPole-v1`; classic control gets the seeded generative model.

    `gym:MODULE:ENV_ID` imports MODULE first, as `gymnasium.make` does, so that environments
    a package registers on import can be served without changing the server.
    """
    try:
        import gymnasium
    except ImportError:
        raise ValueError("gym: problems need Gymnasium: pip install 'rlbench-problems[gym]'") from None
    try:
        module, _, registered_id = env_id.rpartition(":")
        if module:
            importlib.import_module(module)
            env_id = registered_id
        name = gymnasium.spec(env_id).name
        if name in CLASSIC_STATE_BOUNDS:
            return GymClassicControl(env_id, **kwargs)
        return GymProblem(env_id, **kwargs)
    except Exception as error:  # unknown ids, bad kwargs and missing extras all raise their own types
        if isinstance(error, ValueError):
            raise
        raise ValueError(f"cannot make Gymnasium environment {env_id!r}: {error}") from None

"""Gymnasium adapters: any rlbench problem, local or remote, as a `gymnasium.Env` or `VectorEnv`.

    import rlbench.gym
    env = rlbench.gym.make("mountain-car-v1")                  # spawns a local problem server
    env = rlbench.gym.make("ipc:///tmp/rlbench.sock")          # or connects to a running one
    envs = rlbench.gym.make_vec("mccallum-maze-v1", num_envs=8)
    env = gymnasium.make("rlbench/mountain-car-v1")            # registered when rlbench.gym is imported

The spaces are rebuilt from the handshake. What `reset(seed=...)` can promise depends on the
session's access model (thesis 2.1):

| access                          | episodes run by            | `reset(seed=s)`                                    |
|---------------------------------|----------------------------|----------------------------------------------------|
| `explicit`, `seeded-generative` | this adapter, from `start` and `sample` with seeds | honoured: the same seed gives the same episode for the same actions |
| `generative`                    | this adapter, unseeded     | not honoured (the model's randomness is the server's) |
| `reset`                         | the server, `reset`/`step` | not honoured: the reset model has no seeds; warned once |
| `trace`                         | the server, one life       | the first `reset` returns the life's first observation; any later one raises `AccessDenied` |

`spec.nondeterministic` says which case an environment is in, so Gymnasium's checker only
demands repeatable seeds where the protocol can give them. Under `trace` an episode that ends
is followed at once by the next one: the observation returned with `terminated` or `truncated`
is already the new episode's first, and the agent just keeps stepping.

Episodes end as the server says: `terminated` on entering a terminal state, `truncated` at the
problem's horizon. `render` returns None: protocol v1 has no render message, so no problem
provides frames yet. A spawned local server gets a budget of 10^12 samples, practically none;
pass `server_options` (extra `rlbench serve` arguments) to change that. Gymnasium is an
optional dependency: `import rlbench` works without it, `import rlbench.gym` needs it.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from importlib import metadata
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces as gym_spaces
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.utils import seeding
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as error:  # the client itself needs only msgpack and numpy
    raise ImportError("rlbench.gym needs Gymnasium: pip install 'rlbench[gym]'") from error

import rlbench
from rlbench.protocol import spaces
from rlbench.protocol.access import includes
from rlbench.protocol.episodes import EpisodeClock
from rlbench.protocol.errors import AccessDenied

NAMESPACE = "rlbench"
LOCAL_BUDGET = 10**12
"""The budget of a server that `make` spawns: Gymnasium users expect no budget."""
TRACE_FORBIDS_RESET = (
    "the trace access model forbids resets: a trace is one life that never restarts "
    "(thesis 2.1.5); keep stepping, or open the problem at access='reset'"
)
RESET_IGNORES_SEEDS = (
    "rlbench.gym: the {access} access model cannot honour reset seeds, so episodes are not "
    "repeatable; open the problem at access='seeded-generative' for that"
)


# ---- spaces and values ----------------------------------------------------------------------


def gymnasium_space(space: spaces.Space) -> gym_spaces.Space:
    """The Gymnasium space of an rlbench space (Dict keeps the wire's key order)."""
    if isinstance(space, spaces.Discrete):
        return gym_spaces.Discrete(space.n, start=space.start)
    if isinstance(space, spaces.Box):
        return gym_spaces.Box(space.low, space.high, dtype=space.dtype)
    if isinstance(space, spaces.MultiDiscrete):
        return gym_spaces.MultiDiscrete(space.nvec, start=space.start)
    if isinstance(space, spaces.MultiBinary):
        return gym_spaces.MultiBinary(space.n)
    if isinstance(space, spaces.Dict):
        return gym_spaces.Dict({name: gymnasium_space(sub) for name, sub in space.spaces.items()}, sort_keys=False)
    return gym_spaces.Tuple(tuple(gymnasium_space(sub) for sub in space.spaces))


def to_wire(space: spaces.Space, batch) -> Any:
    """A Gymnasium batch (arrays, dicts of them, tuples of them) in its wire form."""
    if isinstance(space, spaces.Dict):
        return {name: to_wire(sub, batch[name]) for name, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return [to_wire(sub, column) for sub, column in zip(space.spaces, batch)]
    return np.asarray(batch)


def from_wire(space: spaces.Space, batch) -> Any:
    """A wire batch as Gymnasium's batched form: writable arrays, dicts and tuples of them."""
    if isinstance(space, spaces.Dict):
        return {name: from_wire(sub, batch[name]) for name, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return tuple(from_wire(sub, column) for sub, column in zip(space.spaces, batch))
    return np.array(batch)


def item(space: spaces.Space, batch, index: int) -> Any:
    """Value `index` of a Gymnasium-form batch (an int for Discrete)."""
    if isinstance(space, spaces.Dict):
        return {name: item(sub, batch[name], index) for name, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return tuple(item(sub, column, index) for sub, column in zip(space.spaces, batch))
    return int(batch[index]) if isinstance(space, spaces.Discrete) else batch[index]


def select(space: spaces.Space, batch, rows) -> Any:
    """The rows `rows` of a wire batch."""
    if isinstance(space, spaces.Dict):
        return {name: select(sub, batch[name], rows) for name, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return [select(sub, column, rows) for sub, column in zip(space.spaces, batch)]
    return np.asarray(batch)[rows]


def place(space: spaces.Space, batch, rows, values) -> None:
    """batch[rows] = values, in place, for a writable wire batch."""
    if isinstance(space, spaces.Dict):
        for name, sub in space.spaces.items():
            place(sub, batch[name], rows, values[name])
    elif isinstance(space, spaces.Tuple):
        for sub, column, value in zip(space.spaces, batch, values):
            place(sub, column, rows, value)
    else:
        batch[rows] = values


def writable(space: spaces.Space, batch) -> Any:
    if isinstance(space, spaces.Dict):
        return {name: writable(sub, batch[name]) for name, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return [writable(sub, column) for sub, column in zip(space.spaces, batch)]
    return np.array(batch)


# ---- episodes: run by the server (reset, trace) or by the adapter (generative models) ---------


class ServerEpisodes:
    """Episodes under the reset and trace models: the server keeps the state and the clock."""

    honours_seeds = False

    def __init__(self, session: rlbench.Session):
        self.session = session
        self.started = False

    def reset(self, rows: np.ndarray, seeds: list[int | None]) -> Any:
        if self.session.access == "trace":
            if self.started:
                raise AccessDenied(TRACE_FORBIDS_RESET)
            self.started = True
            return self.session.initial_observations
        self.started = True
        _, observations = self.session.reset_batch(rows)
        return observations

    def step(self, actions) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
        step = self.session.step_batch(actions)
        return step.observations, step.rewards, step.terminated, step.truncated


class SimulatedEpisodes:
    """Episodes run here from `start` and `sample`, as the server's reset rung runs them (SPEC.md 6,
    the same `EpisodeClock`): the adapter keeps each instance's hidden state, so that seeds can fix
    every random draw of an episode."""

    def __init__(self, session: rlbench.Session, count: int):
        assert session.state_space is not None  # sessions at generative and richer have one
        self.session, self.state_space = session, session.state_space
        self.honours_seeds = includes(session.access, "seeded-generative")
        self.states: Any = None
        self.clock = EpisodeClock(count, session.horizon)
        self.episode_rngs: dict[int, np.random.Generator] = {}
        """Each instance's generator of per-step seeds, from the seed its episode was reset with."""

    def reset(self, rows: np.ndarray, seeds: list[int | None]) -> Any:
        if self.honours_seeds:
            for row, seed in zip(rows.tolist(), seeds):
                self.episode_rngs[row] = np.random.default_rng(seed)
            states, observations = self.session.start_batch(seeds=[self.next_seed(row) for row in rows.tolist()])
        else:
            states, observations = self.session.start_batch(count=len(rows))
        if self.states is None:
            self.states = writable(self.state_space, states)
        else:
            place(self.state_space, self.states, rows, states)
        self.clock.restart(rows)
        return observations

    def next_seed(self, row: int) -> int:
        return int(self.episode_rngs[row].integers(2**63))

    def step(self, actions) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
        rows = np.arange(len(self.clock.steps))
        seeds = [self.next_seed(row) for row in rows.tolist()] if self.honours_seeds else None
        batch = self.session.sample_batch(self.states, actions, seeds)
        place(self.state_space, self.states, rows, batch.states)
        terminated = np.asarray(batch.terminal, dtype=bool)
        truncated = self.clock.truncated(terminated)
        self.clock.advance()
        return batch.observations, batch.rewards, terminated, truncated


def episodes_for(session: rlbench.Session, count: int) -> ServerEpisodes | SimulatedEpisodes:
    return SimulatedEpisodes(session, count) if includes(session.access, "generative") else ServerEpisodes(session)


def open_session(
    problem_or_address: str,
    access: str,
    instances: int,
    problem_kwargs: dict,
    server_options: Sequence[str],
    session_options: dict,
) -> rlbench.Session:
    """Connect to an address (`fd:`, `ipc://`, `tcp://`) or spawn a local server for a problem id."""
    if problem_or_address.startswith(("fd:", "ipc://", "tcp://")):
        if problem_kwargs:
            raise ValueError("problem keyword arguments belong to the server; a running server already has its own")
        return rlbench.connect(problem_or_address, access, instances=instances, **session_options)
    command = [
        sys.executable,
        "-m",
        "rlbench_server",
        "serve",
        problem_or_address,
        "--budget",
        str(LOCAL_BUDGET),
        "--kwargs",
        json.dumps(problem_kwargs),
        *server_options,
    ]
    return rlbench.spawn(command, access, instances=instances, **session_options)


def make_spec(source: str, session: rlbench.Session, honours_seeds: bool, options: dict) -> EnvSpec:
    """The spec `spec.make()` rebuilds the environment from: a new session with the same source."""
    return EnvSpec(
        id=f"{NAMESPACE}/{session.problem}",
        entry_point="rlbench.gym:make",
        nondeterministic=not honours_seeds,
        kwargs={"problem_or_address": source, "access": session.access, **options},
    )


# ---- the adapters -----------------------------------------------------------------------------


class RemoteEnv(gymnasium.Env):
    """One rlbench session as a `gymnasium.Env` (see the module docstring for seeds per access model)."""

    metadata = {"render_modes": []}

    def __init__(self, session: rlbench.Session, source: str, options: dict | None = None):
        if session.instances != 1:
            raise ValueError("a RemoteEnv needs a single-instance session; use make_vec for batches")
        self.session = session
        self.episodes = episodes_for(session, 1)
        self.observation_space = gymnasium_space(session.observation_space)
        self.action_space = gymnasium_space(session.action_space)
        self.spec = make_spec(source, session, self.episodes.honours_seeds, options or {})
        self.warned = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None and not self.episodes.honours_seeds and not self.warned:
            gymnasium.logger.warn(RESET_IGNORES_SEEDS.format(access=self.session.access))
            self.warned = True
        episode_seed = int(self.np_random.integers(2**63)) if self.episodes.honours_seeds else None
        observations = self.episodes.reset(np.array([0]), [episode_seed])
        return self.value(observations), {}

    def step(self, action):
        observations, rewards, terminated, truncated = self.episodes.step(
            to_wire(self.session.action_space, self.session.action_space.stack([action]))
        )
        return self.value(observations), float(rewards[0]), bool(terminated[0]), bool(truncated[0]), {}

    def value(self, observations) -> Any:
        space = self.session.observation_space
        return item(space, from_wire(space, observations), 0)

    def render(self):
        return None

    def close(self):
        self.session.close()
        super().close()


class RemoteVectorEnv(VectorEnv):
    """N instances of one session as a `gymnasium.vector.VectorEnv`, one round trip per step.

    Autoreset is SAME_STEP: an instance whose episode ends is reset within the same `step`, and
    the observation returned is the new episode's first; the last one is in
    `infos["final_obs"]` (masked by `infos["_final_obs"]`). Under trace the server restarts the
    life's episodes itself and the final observation is not sent, so no `final_obs` appears.
    With seeds (explicit and seeded-generative access), `reset(seed=s)` gives instance i the
    seed s + i, so the trajectories equal those of N `RemoteEnv`s reset with s, s + 1, ...
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, session: rlbench.Session, source: str, options: dict | None = None):
        self.session = session
        self.num_envs = session.instances
        self.episodes = episodes_for(session, self.num_envs)
        self.single_observation_space = gymnasium_space(session.observation_space)
        self.single_action_space = gymnasium_space(session.action_space)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.spec = make_spec(source, session, self.episodes.honours_seeds, options or {})
        self.instance_rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self.warned = False

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset needs one seed per instance ({self.num_envs}), got {len(seeds)}")
            self.instance_rngs = [seeding.np_random(s)[0] for s in seeds]
            if not self.episodes.honours_seeds and not self.warned:
                gymnasium.logger.warn(RESET_IGNORES_SEEDS.format(access=self.session.access))
                self.warned = True
        rows = np.arange(self.num_envs)
        observations = self.episodes.reset(rows, self.episode_seeds(rows))
        return from_wire(self.session.observation_space, observations), {}

    def episode_seeds(self, rows) -> list[int | None]:
        if not self.episodes.honours_seeds:
            return [None] * len(rows)
        return [int(self.instance_rngs[row].integers(2**63)) for row in rows]

    def step(self, actions):
        space = self.session.observation_space
        observations, rewards, terminated, truncated = self.episodes.step(to_wire(self.session.action_space, actions))
        infos: dict = {}
        ended = np.flatnonzero(terminated | truncated)
        if ended.size and self.session.access != "trace":
            observations, final = writable(space, observations), from_wire(space, observations)
            infos["final_obs"] = np.array(
                [item(space, final, i) if i in ended else None for i in range(self.num_envs)], dtype=object
            )
            infos["_final_obs"] = terminated | truncated
            place(space, observations, ended, self.episodes.reset(ended, self.episode_seeds(ended)))
        return (
            from_wire(space, observations),
            np.asarray(rewards, dtype=np.float64),
            np.array(terminated),
            np.array(truncated),
            infos,
        )

    def close_extras(self, **kwargs):
        self.session.close()


def make(
    problem_or_address: str,
    access: str = "reset",
    *,
    server_options: Sequence[str] = (),
    session_options: dict | None = None,
    **problem_kwargs,
) -> RemoteEnv:
    """A `gymnasium.Env` for a problem id (a local server is spawned) or a server's address.

    `problem_kwargs` are the problem's keyword arguments (`rlbench serve --kwargs`);
    `server_options` extra `rlbench serve` arguments; `session_options` go to `rlbench.connect`.
    """
    session = open_session(problem_or_address, access, 1, problem_kwargs, server_options, session_options or {})
    return RemoteEnv(
        session,
        problem_or_address,
        {"server_options": tuple(server_options), "session_options": session_options, **problem_kwargs},
    )


def make_vec(
    problem_or_address: str,
    num_envs: int = 1,
    access: str = "reset",
    *,
    server_options: Sequence[str] = (),
    session_options: dict | None = None,
    **problem_kwargs,
) -> RemoteVectorEnv:
    """A `gymnasium.vector.VectorEnv` of `num_envs` instances, served by the server's batched calls."""
    session = open_session(problem_or_address, access, num_envs, problem_kwargs, server_options, session_options or {})
    return RemoteVectorEnv(
        session,
        problem_or_address,
        {"server_options": tuple(server_options), "session_options": session_options, **problem_kwargs},
    )


def register_problems() -> list[str]:
    """Register every installed problem (the `rlbench.problems` entry points) as `rlbench/NAME`."""
    registered = []
    for entry_point in metadata.entry_points(group="rlbench.problems"):
        env_id = f"{NAMESPACE}/{entry_point.name}"
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="rlbench.gym:make",
                nondeterministic=True,
                kwargs={"problem_or_address": entry_point.name},
                vector_entry_point="rlbench.gym:make_vec",
            )
        registered.append(env_id)
    return registered


register_problems()

"""generative -> reset -> trace (SPEC.md 6): the hidden states of a session's instances.

`Episodes` is the reset model: the server keeps one hidden state per instance, starts it from
the start distribution on `reset` and steps it with the session's own stream; an ended episode
waits for its instance's next reset. `Life` is the trace model: the same, except that every
instance starts at `hello` and an ended episode restarts at once (the world goes on), over one
life of exactly L steps whose average reward is the score (SPEC.md 10); the record also says how
the life's episodes ended. Episodes a failing live environment cut short ended neither way and
are not counted.

A step is drawn first (`advance`) and committed after (`commit`), so a refused reply changes
nothing. A live environment that fails mid-step cannot be rewound: its episodes end, and under
trace new ones start at once (`ladder.environment.EnvironmentsMoved`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from rlbench.protocol.episodes import EpisodeClock
from rlbench.protocol.errors import InvalidArgument, OutOfSequence
from rlbench.protocol.spaces import Discrete
from rlbench_server.ladder.environment import EnvironmentsMoved
from rlbench_server.ladder.hosted import Hosted
from rlbench_server.problem import TransitionBatch

NO_INSTANCES = np.zeros(0, dtype=np.int64)
NO_INSTANCES.flags.writeable = False
"""No instance restarted: the reset model's every step, without an array allocated per step."""


class Step(NamedTuple):
    """One drawn step of every instance, not yet committed."""

    batch: TransitionBatch
    observations: Any
    """What the instances see next: the batch's observations, or a new episode's first where one restarted."""
    truncated: np.ndarray
    restarted: np.ndarray
    """The instances whose episodes ended and restarted at once (trace only)."""
    restart_states: Any


class Episodes:
    """The reset model's instances: hidden states, episode clocks, and which are running."""

    restarts = False
    """Whether an ended episode restarts at once (trace) instead of waiting for a reset."""

    def __init__(self, hosted: Hosted, generator: np.random.Generator, instances: int):
        self.hosted = hosted
        self.generator = generator
        self.instances = instances
        self.states: Any = None
        """The instances' hidden states, one batch; set by the first start."""
        self.clock = EpisodeClock(instances, hosted.problem.horizon)
        self.running = np.zeros(instances, dtype=bool)
        self._indices = Discrete(instances)
        """The instances' numbers, as a space: what a reset may name."""

    def chosen(self, requested) -> np.ndarray:
        """The instances a reset names (all of them if None); InvalidArgument unless distinct and in range."""
        if requested is None:
            return np.arange(self.instances)
        instances = self._indices.validate_batch(requested, "instances")
        named = np.zeros(self.instances, dtype=bool)
        named[instances] = True
        if np.count_nonzero(named) != len(instances):
            raise InvalidArgument("reset.instances must not repeat an instance")
        return instances

    def draw_starts(self, count: int) -> tuple[Any, Any]:
        """Start states and first observations for `count` episodes, drawn but not yet placed."""
        return self.hosted.start_batch([self.generator] * count)

    def place(self, instances: np.ndarray, states) -> None:
        """Commit freshly drawn start states to `instances`."""
        if len(instances):
            if self.states is None:  # idle instances hold copies of a started state
                self.states = self.hosted.state_batches.take(states, np.zeros(self.instances, dtype=np.int64))
            self.hosted.state_batches.put(self.states, instances, states)
        self.clock.restart(instances)
        self.running[instances] = True

    def begin(self, instances: np.ndarray):
        """Start new episodes on `instances` at once; their first observations, a batch."""
        states, observations = self.draw_starts(len(instances))
        self.place(instances, states)
        return observations

    def check_running(self) -> None:
        """OutOfSequence unless every instance has a running episode (a step advances them all)."""
        if np.count_nonzero(self.running) < self.instances:  # cheaper than .all() on small batches
            idle = int((~self.running).nonzero()[0][0])
            raise OutOfSequence(f"instance {idle} has no running episode: call reset first")

    def advance(self, actions) -> Step:
        """Draw one step of every instance from validated actions; nothing is committed."""
        try:
            batch = self.hosted.sample_batch(self.states, actions, [self.generator] * self.instances)
        except EnvironmentsMoved:
            self.environments_moved()
            raise
        truncated = self.clock.truncated(batch.terminal)
        restarted = (batch.terminal | truncated).nonzero()[0] if self.restarts else NO_INSTANCES
        observations, restart_states = batch.observations, None
        if len(restarted):  # drawn before committing, like the step itself
            restart_states, first_observations = self.draw_starts(len(restarted))
            space = self.hosted.problem.observation_space
            observations = space.take(observations, np.arange(self.instances))  # a copy
            space.put(observations, restarted, first_observations)
        return Step(batch, observations, truncated, restarted, restart_states)

    def commit(self, step: Step) -> None:
        """Make a drawn step the instances' new state."""
        self.states = step.batch.states
        self.clock.advance()
        self.running = ~(step.batch.terminal | step.truncated)
        if len(step.restarted):
            self.hosted.state_batches.put(self.states, step.restarted, step.restart_states)
            self.clock.restart(step.restarted)
            self.running[step.restarted] = True

    def environments_moved(self) -> None:
        """Live environments failed mid-step: every episode is over."""
        self.running[:] = False


class Life(Episodes):
    """The trace model's one life of `length` steps, scored by blocks of it (SPEC.md 10)."""

    restarts = True

    def __init__(self, hosted: Hosted, generator: np.random.Generator, instances: int, length: int, blocks: int):
        super().__init__(hosted, generator, instances)
        self.length = length
        """L: every step the budget allows all instances to take together."""
        self.taken = 0
        self.block_rewards = np.zeros(min(blocks, length))
        """The rewards summed over each of the life's blocks, consecutive runs of about L / blocks steps."""
        self.ended = self.ended_steps = 0
        """How many episodes ended during the life, and their steps: a summary, so the record stays
        small however long the life."""
        self.terminated = self.failures = 0
        """Of those episodes: how many entered a terminal state, and how many of these a failure."""

    def commit(self, step: Step) -> None:
        if len(step.restarted):  # counted before the clocks restart
            self.ended += len(step.restarted)
            self.ended_steps += int(self.clock.steps[step.restarted].sum()) + len(step.restarted)
            terminal = np.flatnonzero(step.batch.terminal)
            self.terminated += len(terminal)
            if len(terminal) and self.hosted.declares_failures:
                self.failures += int(self.hosted.failed(step.batch.states, terminal).sum())
        super().commit(step)
        rewards = step.batch.rewards
        index = (self.taken + np.arange(len(rewards))) * len(self.block_rewards) // self.length
        np.add.at(self.block_rewards, index, rewards)
        self.taken += len(rewards)

    def environments_moved(self) -> None:
        """The world goes on: new episodes start at once (their draws are committed)."""
        self.begin(np.arange(self.instances))

    def score(self) -> dict:
        """The life's average reward per step; the blocks' averages give the interval (batch means)."""
        blocks = len(self.block_rewards)
        edges = -(-np.arange(blocks + 1) * self.length // blocks)  # ceil(k * length / blocks)
        return {
            "criterion": "average_reward",
            "returns": (self.block_rewards / np.diff(edges)).tolist(),
            "score": float(self.block_rewards.sum()) / self.length,
            "episode_lengths": None,
            "mean_episode_length": self.ended_steps / self.ended if self.ended else None,
            "terminated": self.terminated,
            "truncated": self.ended - self.terminated,
            "failures": self.failures if self.hosted.declares_failures else None,
        }

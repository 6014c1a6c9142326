"""Scoring by the server (SPEC.md 7.7, 10): evaluation episodes on seeds the agent never sees,
paid checkpoints, and the result record.

`Evaluation` runs a batch of episodes side by side, each from its own secret generator, while
the agent answers each `observe` with `act`. A checkpoint is the same on seeds of its own,
disjoint from the final evaluation's; the session goes on after it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from typing import Any

import numpy as np
from scipy.special import stdtrit  # Student-t quantile; far lighter to import than scipy.stats

from rlbench.protocol.episodes import EpisodeClock
from rlbench.protocol.errors import InvalidArgument, LimitExceeded, OutOfSequence
from rlbench.protocol.wire import PROTOCOL_VERSIONS, encode
from rlbench_server.budget import Budget
from rlbench_server.config import SessionConfig
from rlbench_server.handshake import Opening
from rlbench_server.ladder import Hosted
from rlbench_server.ladder.episodes import Episodes, Life
from rlbench_server.provenance import provenance
from rlbench_server.replies import MAX_ID_BYTES, required

CHECKPOINT_SEED_OFFSET = 2**63
"""Checkpoint k's episode j is driven by evaluation seed index OFFSET + k * STRIDE + j."""
CHECKPOINT_SEED_STRIDE = 2**32


ENDINGS = ("episode_lengths", "mean_episode_length", "terminated", "truncated", "failures")
"""How the scored episodes ended (SPEC.md 10): in every record, checkpoint records included."""
CHECKPOINT_ENTRY = ("samples_used", "score", "ci95", "episodes", "terminated", "truncated", "failures")
"""What the final record keeps of each checkpoint record: its summary, without per-episode lists."""


class EvaluationSeeds:
    """Per-session evaluation seeds derived from a server-side secret.

    seed_i = first 8 bytes of SHA-256(secret || session || i), big-endian. The record
    carries SHA-256(secret || session) as a commitment: revealing the secret later lets
    anyone recompute the seeds and check the commitment.
    """

    def __init__(self, secret: bytes, session: bytes):
        self._material = secret + session
        self.commitment = "sha256:" + hashlib.sha256(self._material).hexdigest()

    def seed(self, episode: int) -> int:
        digest = hashlib.sha256(self._material + episode.to_bytes(8, "big")).digest()
        return int.from_bytes(digest[:8], "big")

    def generator(self, episode: int) -> np.random.Generator:
        return np.random.default_rng(self.seed(episode))


def mean_with_ci95(values, mean: float | None = None) -> tuple[float, list[float] | None]:
    """The mean and its two-sided 95% Student-t interval (None for fewer than 2 values).

    `mean`, if given, replaces the values' own mean as the centre (a trace life's average reward,
    whose blocks may differ in length by one step); the half-width is always the values'.
    """
    values = np.asarray(values, dtype=np.float64)
    mean = float(values.mean()) if mean is None else float(mean)
    if values.size < 2:
        return mean, None
    half_width = stdtrit(values.size - 1, 0.975) * values.std(ddof=1) / math.sqrt(values.size)
    return mean, [mean - float(half_width), mean + float(half_width)]


def checkpoint_indices(number: int, episodes: int) -> range:
    """The evaluation seed indices of checkpoint `number`."""
    first = CHECKPOINT_SEED_OFFSET + number * CHECKPOINT_SEED_STRIDE
    return range(first, first + episodes)


class Evaluation:
    """The episodes of one evaluation, side by side: episode i draws from generators[i]."""

    def __init__(self, hosted: Hosted, generators: list[np.random.Generator], checkpoint: bool):
        self.hosted, self.generators, self.checkpoint = hosted, generators, checkpoint
        self.states, self.observations = hosted.start_batch(generators)
        count = len(generators)
        self.clock = EpisodeClock(count, hosted.problem.horizon)
        self.weight = np.ones(count)
        """gamma ** steps, the discount of each episode's next reward."""
        self.returns = np.zeros(count)
        self.done = np.zeros(count, dtype=bool)
        self.terminated = np.zeros(count, dtype=bool)
        """Which episodes ended in a terminal state (the others that are done reached H)."""
        self.failed = np.zeros(count, dtype=bool)
        """Which episodes ended in a state the problem declares a failure."""

    def most_samples(self) -> int:
        """The starts and steps these episodes can take at most (held for a checkpoint)."""
        return len(self.generators) * (1 + self.hosted.problem.horizon)

    def samples(self) -> int:
        """The starts and steps these episodes took."""
        return len(self.generators) + int(self.clock.steps.sum())

    def observe(self) -> dict:
        running = np.flatnonzero(~self.done)
        return {
            "type": "observe",
            "episodes": running,
            "step": int(self.clock.steps[running[0]]),
            "observations": self.hosted.problem.observation_space.take(self.observations, running),
        }

    def act(self, actions) -> bool:
        """Step the running episodes with the agent's validated actions; True once all are done."""
        problem, batches = self.hosted.problem, self.hosted.state_batches
        running = np.flatnonzero(~self.done)
        batch = self.hosted.sample_batch(
            batches.take(self.states, running), actions, [self.generators[i] for i in running]
        )
        self.returns[running] += self.weight[running] * batch.rewards
        self.weight[running] *= problem.discount
        truncated = self.clock.truncated(batch.terminal, running)
        self.clock.advance(running)
        batches.put(self.states, running, batch.states)
        problem.observation_space.put(self.observations, running, batch.observations)
        self.done[running] = batch.terminal | truncated
        ended = np.flatnonzero(batch.terminal)
        if len(ended):
            self.terminated[running[ended]] = True
            if self.hosted.declares_failures:
                self.failed[running[ended]] = self.hosted.failed(batch.states, ended)
        return bool(self.done.all())

    def endings(self) -> dict[str, Any]:
        """How the finished episodes ended, for the record (SPEC.md 10): a done episode's clock has stopped."""
        terminated = int(self.terminated.sum())
        return {
            "episode_lengths": self.clock.steps.tolist(),
            "mean_episode_length": float(self.clock.steps.mean()),
            "terminated": terminated,
            "truncated": len(self.generators) - terminated,
            "failures": int(self.failed.sum()) if self.hosted.declares_failures else None,
        }

    def running_count(self) -> int:
        return int((~self.done).sum())


@dataclasses.dataclass
class Provenance:
    """Who was scored, and how: what a result record says besides the score."""

    hosted: Hosted
    config: SessionConfig
    opening: Opening
    session: bytes
    started: float
    commitment: str
    """SHA-256 of the evaluation secret and session: revealing the secret later proves the seeds."""


def result_record(origin: Provenance, budget: Budget, checkpoints: list[dict], outcome: dict[str, Any]) -> dict:
    """The result record of SPEC.md 10."""
    score, ci95 = mean_with_ci95(outcome["returns"], outcome.get("score"))
    problem = origin.hosted.problem
    return {
        "status": "complete",
        "problem": problem.name(),
        "problem_id": problem.id,
        "problem_version": problem.version,
        "problem_kwargs": problem.kwargs,
        "access": origin.opening.access,
        "protocol_version": origin.opening.protocol,
        "criterion": outcome["criterion"],
        "score": score,
        "ci95": ci95,
        "returns": outcome["returns"],
        "episodes": len(outcome["returns"]),
        **{key: outcome[key] for key in ENDINGS},
        "samples_used": budget.used,
        "budget": budget.total,
        "counts": dict(budget.counts),
        "budget_refusals": budget.refusals,
        "checkpoints": [{key: c[key] for key in CHECKPOINT_ENTRY} for c in checkpoints],
        "instances": origin.opening.instances,
        "training_seed": origin.config.seed,
        "eval_seed_commitment": origin.commitment,
        "session": origin.session.hex(),
        "wall_time_s": time.monotonic() - origin.started,
        **provenance(),
    }


class Scoring:
    """A session's scoring: its secret seeds, its checkpoints, the evaluation running now, and the record."""

    def __init__(self, hosted: Hosted, config: SessionConfig, session: bytes):
        self.hosted, self.config = hosted, config
        self.seeds = EvaluationSeeds(config.eval_secret, session)
        self.checkpoints: list[dict] = []
        self.running: Evaluation | None = None
        self.record: dict | None = None

    def evaluate(self, message: dict, budget: Budget, training: Episodes, origin: Provenance) -> dict:
        """Answer `evaluate`: under trace the life's result, otherwise the first observe of the final
        evaluation or of a checkpoint (charged and held from `budget`)."""
        checkpoint = message.get("checkpoint", False)
        if not isinstance(checkpoint, bool):
            raise InvalidArgument("'checkpoint' must be a boolean")
        if isinstance(training, Life):
            if checkpoint:
                raise InvalidArgument("a checkpoint evaluates episodes; under trace there are none")
            if training.taken < training.length:
                raise OutOfSequence(
                    f"under trace the score is the whole life's average reward: "
                    f"{training.taken} of {training.length} steps taken"
                )
            return self.finish(origin, budget, training.score())
        if checkpoint:  # seeds of their own, disjoint from the final evaluation's; paid for like reset and step
            if len(self.checkpoints) >= self.config.max_checkpoints:
                raise LimitExceeded(f"at most {self.config.max_checkpoints} checkpoints per session")
            episodes = self.config.checkpoint_episodes
            budget.charge("checkpoint", episodes * (1 + self.hosted.problem.horizon))
            indices = checkpoint_indices(len(self.checkpoints), episodes)
        else:
            indices = range(self.config.evaluation_episodes)
        self.running = Evaluation(self.hosted, [self.seeds.generator(i) for i in indices], checkpoint)
        if checkpoint:
            budget.reserved = self.running.most_samples()
        return self.running.observe()

    def act(self, message: dict, budget: Budget, origin: Provenance) -> dict:
        """Answer `act`: step the running evaluation; the next observe, or its result once every episode is done."""
        assert self.running is not None  # the session is evaluating
        space = self.hosted.problem.action_space
        actions = space.validate_batch(required(message, "actions"), "actions", self.running.running_count())
        if not self.running.act(actions):
            return self.running.observe()
        evaluation, self.running = self.running, None
        returns = evaluation.returns.tolist()
        if not evaluation.checkpoint:
            outcome = {"criterion": "discounted_return", "returns": returns, **evaluation.endings()}
            return self.finish(origin, budget, outcome)
        budget.reserved = 0
        budget.spend("checkpoint", evaluation.samples())
        score, ci95 = mean_with_ci95(returns)
        record = {
            "status": "checkpoint",
            "checkpoint": len(self.checkpoints),
            "samples_used": budget.used,
            "budget": budget.total,
            "score": score,
            "ci95": ci95,
            "returns": returns,
            "episodes": len(returns),
            **evaluation.endings(),
        }
        self.checkpoints.append(record)
        return {"type": "result", "record": record}

    def finish(self, origin: Provenance, budget: Budget, outcome: dict[str, Any]) -> dict:
        """The final result: the record of SPEC.md 10."""
        self.record = result_record(origin, budget, self.checkpoints, outcome)
        return {"type": "result", "record": self.record}


def check_reply_limits(hosted: Hosted, config: SessionConfig) -> None:
    """ValueError unless the largest replies of an evaluation fit max_reply.

    Once an evaluation has begun its replies cannot be refused, so the server checks before it
    serves: an `observe` of every episode at the last step, and the records with every return and
    every checkpoint, each counted with the largest `id` a request may carry and the widest integers.
    """
    largest = 2**64 - 1
    episodes = max(config.evaluation_episodes, config.checkpoint_episodes)
    budget = Budget(largest)
    budget.used = budget.refusals = largest
    budget.counts = dict.fromkeys(budget.counts, largest)
    worst = Provenance(
        hosted,
        dataclasses.replace(config, seed=largest),
        Opening(PROTOCOL_VERSIONS[-1], "seeded-generative", config.max_instances),
        bytes(8),
        time.monotonic(),
        "sha256:" + "0" * 64,
    )
    counts = {"terminated": episodes, "truncated": episodes, "failures": episodes}
    checkpoints = [{"samples_used": largest, "score": 0.5, "ci95": [0.5, 0.5], "episodes": episodes, **counts}]
    outcome = {
        "criterion": "discounted_return",
        "returns": [0.5] * episodes,
        "episode_lengths": [hosted.problem.horizon] * episodes,
        "mean_episode_length": 0.5,
        **counts,
    }
    replies: dict[str, dict] = {
        "observe": {
            "type": "observe",
            "episodes": np.arange(episodes),
            "step": largest,
            "observations": hosted.problem.observation_space.sample(np.random.default_rng(0), episodes),
        },
        "result": {
            "type": "result",
            "record": result_record(worst, budget, checkpoints * config.max_checkpoints, outcome),
        },
    }
    for name, reply in replies.items():
        size = len(encode(reply)) + MAX_ID_BYTES
        if size > config.max_reply:
            raise ValueError(
                f"an evaluation's {name} reply can take {size} bytes, above max_reply "
                f"({config.max_reply}): raise --max-reply or lower the episodes or checkpoints"
            )

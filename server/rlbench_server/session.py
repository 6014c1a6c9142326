"""One protocol session: the state machine behind every message of SPEC.md.

`Session.handle` takes one decoded request and returns exactly one reply. It never raises:
protocol violations become typed `error` replies, and an exception inside the problem
becomes `internal_error` without changing the session's hidden states or counts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import secrets
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rlbench.access import derivable_from, includes
from rlbench.errors import (
    AccessDenied,
    AccessUnavailable,
    BudgetExhausted,
    InternalError,
    InvalidArgument,
    LimitExceeded,
    MalformedMessage,
    OutOfSequence,
    ProtocolMismatch,
    RlbenchError,
    UnknownMessage,
)
from rlbench.spaces import Discrete, batch_size
from rlbench.wire import MAX_FRAME_BYTES, PROTOCOL_VERSIONS, decode, encode
from rlbench_server.derive import derive
from rlbench_server.problem import Problem
from rlbench_server.provenance import provenance
from rlbench_server.scoring import EvaluationSeeds, mean_with_ci95

log = logging.getLogger("rlbench.server")

# Checkpoint k's episode j is driven by evaluation seed index OFFSET + k * STRIDE + j (SPEC.md 10).
CHECKPOINT_SEED_OFFSET = 2**63
CHECKPOINT_SEED_STRIDE = 2**32
MIN_FRAME_BYTES = 1024
"""Smallest max_frame and max_reply a server may announce: every error reply fits in it."""
MAX_ID_BYTES = 256
"""Largest encoded `{"id": id}` a request may carry, so that echoing it never swells a reply past max_reply."""
MAX_MESSAGE_BYTES = 512
"""Error messages are cut to this many bytes: they may quote what the client sent."""
MAX_TYPE_BYTES = 64
"""An error's `in_reply_to` quotes at most this many bytes of the request's type."""
TRAINING_STREAM_LABEL = b"rlbench training"
"""Appended to secret and session id to key a session's own training stream (SPEC.md 6, "Seeds")."""


def training_generator(secret: bytes, session: bytes, seed: int | None) -> np.random.Generator:
    """The server's randomness for one session (generative, reset, trace): its own stream, which
    no other session of the server shares and which the agent cannot predict without the secret."""
    entropy = int.from_bytes(hashlib.sha256(secret + session + TRAINING_STREAM_LABEL).digest(), "big")
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=() if seed is None else (seed,)))


@dataclass
class SessionConfig:
    """Server-side settings of every session; no client can change them."""

    budget: int = 1_000_000
    """Samples a session may draw: each started state, sampled transition, reset and step counts one."""
    evaluation_episodes: int = 100
    """Episodes the server runs when the agent asks to be evaluated (blocks of the life under trace)."""
    access: tuple[str, ...] | None = None
    """Access models this server offers; None offers every model the problem can derive."""
    seed: int | None = None
    """Seeds the server's own randomness (generative, reset, trace) together with the secret."""
    eval_secret: bytes = field(default_factory=lambda: secrets.token_bytes(32))
    """The secret behind the evaluation seeds. Fix it (with `seed`) for a reproducible run."""
    max_batch: int = 65536
    """Largest batch a `sample` or `start` call may carry."""
    max_instances: int = 1024
    """Most parallel instances a session may ask for at `hello`."""
    max_frame: int = MAX_FRAME_BYTES
    """Largest request body the server reads, announced at the handshake; past it the stream is dropped."""
    max_reply: int = MAX_FRAME_BYTES
    """Largest reply body the server sends, announced at the handshake; a call whose reply would be larger
    gets `limit_exceeded` and changes nothing."""
    max_checkpoints: int = 20
    """Most checkpoint evaluations (`evaluate` with `checkpoint`) a session may ask for."""
    checkpoint_episodes: int = 10
    """Episodes of one checkpoint evaluation; each start and step of them costs one sample."""

    def __post_init__(self):
        if (
            self.budget < 0
            or min(self.evaluation_episodes, self.max_batch, self.max_instances, self.checkpoint_episodes) < 1
            or self.max_checkpoints < 0
        ):
            raise ValueError(
                "budget and max_checkpoints must be >= 0; evaluation_episodes, max_batch, "
                "max_instances and checkpoint_episodes >= 1"
            )
        if (
            not MIN_FRAME_BYTES
            <= min(self.max_frame, self.max_reply)
            <= max(self.max_frame, self.max_reply)
            <= MAX_FRAME_BYTES
        ):
            raise ValueError(f"max_frame and max_reply must lie in [{MIN_FRAME_BYTES}, {MAX_FRAME_BYTES}]")


class Hosted:
    """A problem prepared once per server: its simulator and tables, shared by sessions."""

    def __init__(self, problem: Problem):
        self.problem = problem
        derived = derive(problem)
        self.simulator, self.tables, self.factored = derived.simulator, derived.tables, derived.factored
        self.stateless = derived.stateless
        self.models = derivable_from(problem.richest_access)


class _Objects:
    """The batch operations of a space, for the live environments an EnvironmentProblem's
    sessions hold as states: an object ndarray."""

    @staticmethod
    def take(batch: np.ndarray, index) -> np.ndarray:
        return batch[index]

    @staticmethod
    def put(batch: np.ndarray, index, values: np.ndarray) -> None:
        batch[index] = values


class _Evaluation:
    """The episodes of one evaluation, side by side: episode i draws from generators[i]."""

    def __init__(self, generators: list[np.random.Generator], states, observations):
        self.generators, self.states, self.observations = generators, states, observations
        count = len(generators)
        self.steps = np.zeros(count, dtype=np.int64)
        self.weight = np.ones(count)
        """gamma ** steps, the discount of each episode's next reward."""
        self.returns = np.zeros(count)
        self.done = np.zeros(count, dtype=bool)


class Session:
    """The protocol state of one client: handshake, then calls, then evaluation."""

    def __init__(self, hosted: Hosted, config: SessionConfig, number: int = 0):
        """`number` counts the sessions of one server; with the secret it fixes the session id."""
        self.hosted = hosted
        self.problem = hosted.problem
        self.simulator = hosted.simulator
        self.config = config
        self.id = hashlib.sha256(config.eval_secret + number.to_bytes(8, "big")).digest()[:8]
        self.offered = tuple(m for m in hosted.models if config.access is None or m in config.access)
        self.phase = "handshake"  # -> "open" -> "evaluating" -> "finished"
        self.closed = False
        self.record: dict | None = None
        self.counts = {"start": 0, "sample": 0, "reset": 0, "step": 0, "checkpoint": 0}
        self.used = 0
        self.reserved = 0
        """Samples set aside for the checkpoint running now: its episodes' most starts and steps."""
        self.budget_refusals = 0
        self._checkpoints: list[dict] = []
        self._checkpointing = False
        self._id: Any = _NO_ID
        """The `id` of the request being answered, copied into its reply."""
        self._encoded: tuple[dict, bytes] | None = None
        """The reply to the request being answered and its encoding, once a handler has checked its size."""
        self._rewind: dict | None = None
        """The training stream's state before the call being answered drew from it, if it may be refused after."""
        self._step_refusable = True
        """Whether a `step` reply, with the largest id, could exceed max_reply (set at hello)."""
        self.generator = training_generator(config.eval_secret, self.id, config.seed)
        self._seeds = EvaluationSeeds(config.eval_secret, self.id)
        self._handlers = {
            "hello": self._hello,
            "ping": self._ping,
            "close": self._close,
            "tables": self._tables,
            "factored": self._factored,
            "start": self._start,
            "sample": self._sample,
            "reset": self._reset,
            "step": self._step,
            "evaluate": self._evaluate,
            "act": self._act,
        }

    # ---- dispatch -------------------------------------------------------------------

    def handle(self, message: dict) -> dict:
        """Answer one decoded request; sets `closed` after a fatal error or `close`.

        A field at nil is a field not given (SPEC.md 3.1); `id` alone is copied back whatever it holds.
        """
        if any(value is None for value in message.values()):
            message = {key: value for key, value in message.items() if value is not None or key == "id"}
        kind = message.get("type")
        self._id = message.get("id", _NO_ID)
        self._encoded = None
        self._rewind = None
        try:
            if not _id_fits(self._id):
                self._id = _NO_ID
                raise InvalidArgument(f"an id may take at most {MAX_ID_BYTES - 4} bytes; use an integer")
            handler = self._handlers.get(kind) if isinstance(kind, str) else None
            if handler is None:
                raise UnknownMessage(f"unknown message type {kind!r}; see SPEC.md 'Messages'")
            if self.phase == "handshake" and kind not in ("hello", "ping", "close"):
                raise OutOfSequence(f"'{kind}' before 'hello': the session starts with a hello")
            if self.phase == "finished" and kind not in ("ping", "close"):
                raise OutOfSequence("the session has been evaluated; only 'close' and 'ping' remain")
            reply = handler(message)
        except Exception as exc:
            if self._rewind is not None:  # a failed call changes nothing, its draws included (SPEC.md 8)
                self.generator.bit_generator.state = self._rewind
            if not isinstance(exc, RlbenchError):  # a bug in the problem must not take the server down
                log.exception("problem %s raised during %r", self.problem.name(), kind)
                exc = InternalError(f"the problem raised {type(exc).__name__}: {exc}")
            reply = error_reply(exc, kind)
            self.closed = self.closed or exc.fatal
            self._encoded = None
        if self._encoded is not None and self._encoded[0] is reply:
            return reply
        return self._with_id(reply)

    def respond(self, body: bytes) -> bytes:
        """Decode one request body, answer it, and encode the reply (SPEC.md 2.1, 8)."""
        try:
            message = decode(body, bounded=True)
        except MalformedMessage as error:
            return encode(error_reply(error, None))
        reply = self.handle(message)
        if self._encoded is not None and self._encoded[0] is reply:
            return self._encoded[1]
        encoded = encode(reply)
        if len(encoded) > self.config.max_reply:  # no handler foresaw it: say so rather than break the stream
            log.error("a %s reply of %d bytes exceeds max_reply", reply["type"], len(encoded))
            refusal = LimitExceeded(f"the reply would be {len(encoded)} bytes, above max_reply")
            encoded = encode(self._with_id(error_reply(refusal, message["type"])))
        return encoded

    def _rewind_point(self) -> None:
        """Mark where the training stream stands, for a call that may be refused after it has drawn.

        Taking the mark costs microseconds, so `step`, whose reply size is fixed for the session,
        takes it only when that size could exceed max_reply (`_step_refusable`).
        """
        self._rewind = self.generator.bit_generator.state

    def _with_id(self, reply: dict) -> dict:
        return _with_id(reply, self._id)

    def _checked(self, reply: dict) -> dict:
        """The reply as it will be sent; LimitExceeded if it would be larger than max_reply.

        Handlers call this before they commit anything, so a refused reply costs nothing; its
        encoding is kept for `respond`, so no reply is encoded twice.
        """
        reply = self._with_id(reply)
        encoded = encode(reply)
        if len(encoded) > self.config.max_reply:
            raise LimitExceeded(
                f"the {reply['type']} would be {len(encoded)} bytes, above this server's "
                f"max_reply of {self.config.max_reply}: ask for fewer items at a time"
            )
        self._encoded = (reply, encoded)
        return reply

    def _require(self, call: str, model: str) -> None:
        if not includes(self.access, model):
            raise AccessDenied(
                f"'{call}' needs the {model} access model or a richer one; this session was opened at {self.access}"
            )

    def _charge(self, kind: str, count: int) -> None:
        """Refuse the call unless `count` more samples fit the budget (nothing is spent yet)."""
        if self.used + self.reserved + count > self.config.budget:
            self.budget_refusals += 1
            held = f", {self.reserved} held for the running checkpoint" if self.reserved else ""
            raise BudgetExhausted(
                f"{kind} of {count} would exceed the budget: {self.used} of {self.config.budget} samples used{held}"
            )

    def _spend(self, kind: str, count: int) -> None:
        self.counts[kind] += count
        self.used += count

    # ---- handshake and housekeeping ---------------------------------------------------

    def _hello(self, message: dict) -> dict:
        if self.phase != "handshake":
            raise OutOfSequence("hello was already received")
        versions = message.get("protocol")
        if not isinstance(versions, list) or not all(type(v) is int for v in versions):
            raise InvalidArgument("hello.protocol must be a list of integer protocol versions")
        common = set(versions) & set(PROTOCOL_VERSIONS)
        if not common:
            raise ProtocolMismatch(
                f"this server speaks protocol {list(PROTOCOL_VERSIONS)}; the client offered {versions}"
            )
        access = message.get("access")
        if not isinstance(access, str):
            raise InvalidArgument("hello.access must be a str naming an access model")
        if access not in self.offered:
            raise AccessUnavailable(
                f"{self.problem.name()} is offered here at {list(self.offered)}; the client asked for {access!r}"
            )
        instances = message.get("instances", 1)
        if type(instances) is not int or instances < 1:
            raise InvalidArgument("hello.instances must be a positive integer")
        if not isinstance(message.get("client", ""), str):
            raise InvalidArgument("hello.client must be a str naming the client and its version")
        if instances > self.config.max_instances:
            raise LimitExceeded(f"at most {self.config.max_instances} instances per session")
        # Under trace the life is every step the budget allows all instances to take together.
        self._life_length = self.config.budget - self.config.budget % instances
        if access == "trace" and self._life_length == 0:
            raise AccessUnavailable(
                f"a trace life needs a budget of at least {instances} steps; "
                f"this server's budget is {self.config.budget}"
            )
        self.protocol = max(common)
        self.access = access
        self.instances = instances
        self._states: Any = None  # the instances' hidden states, one batch; set by the first start
        self._episode_steps = np.zeros(instances, dtype=np.int64)
        self._running = np.zeros(instances, dtype=bool)
        self._started = time.monotonic()
        self._step_refusable = self._step_reply_bound() > self.config.max_reply
        self._rewind_point()
        welcome = self._checked(self._welcome())  # under trace this starts the lives, which may fail
        self.phase = "open"
        return welcome

    def _welcome(self) -> dict:
        problem = self.problem
        spaces = {"observation": problem.observation_space.to_wire(), "action": problem.action_space.to_wire()}
        if includes(self.access, "generative"):
            spaces["state"] = problem.state_space.to_wire()
        welcome = {
            "type": "welcome",
            "protocol": self.protocol,
            "session": self.id.hex(),
            "problem": {"id": problem.id, "version": problem.version, "name": problem.name(), "kwargs": problem.kwargs},
            "access": self.access,
            "offered": list(self.offered),
            "spaces": spaces,
            "reward_range": [float(r) for r in problem.reward_range],
            "discount": float(problem.discount),
            "horizon": int(problem.horizon),
            "budget": self.config.budget,
            "evaluation_episodes": self.config.evaluation_episodes,
            "instances": self.instances,
            "limits": {
                "max_frame": self.config.max_frame,
                "max_reply": self.config.max_reply,
                "max_batch": self.config.max_batch,
                "max_instances": self.config.max_instances,
                "max_checkpoints": self.config.max_checkpoints,
            },
            "checkpoint_episodes": self.config.checkpoint_episodes,
        }
        if self.access == "explicit":
            welcome["explicit_form"] = "factored" if self.hosted.factored is not None else "tables"
        if self.access == "trace":
            self._life_blocks = np.zeros(min(self.config.evaluation_episodes, self._life_length))
            welcome["observations"] = self._begin_episodes(np.arange(self.instances))
        return welcome

    def _step_reply_bound(self) -> int:
        """The size of this session's `step` reply with the largest `id`: its batches are of fixed size."""
        count, space = self.instances, self.problem.observation_space
        template = {
            "type": "step_reply",
            "observations": space.sample(np.random.default_rng(0), count),
            "rewards": np.zeros(count),
            "terminated": np.zeros(count, bool),
            "truncated": np.zeros(count, bool),
        }
        return len(encode(template)) + MAX_ID_BYTES

    def _ping(self, message: dict) -> dict:
        return {"type": "pong"}

    def _close(self, message: dict) -> dict:
        self.closed = True
        return {"type": "close_reply"}

    # ---- explicit and generative calls -----------------------------------------------

    def _tables(self, message: dict) -> dict:
        self._require("tables", "explicit")
        if self.hosted.tables is None:
            raise LimitExceeded(
                "this problem's explicit description is factored (its flat tables could "
                "have more states than fit any frame): use 'factored'"
            )
        return self._checked({"type": "tables_reply", **self.hosted.tables.to_wire()})

    def _factored(self, message: dict) -> dict:
        self._require("factored", "explicit")
        if self.hosted.factored is None:
            raise InvalidArgument("this problem has no factored description: use 'tables'")
        return self._checked({"type": "factored_reply", **self.hosted.factored.to_wire()})

    @property
    def _state_batches(self):
        """take/put on a batch of hidden states (live environments have no state space)."""
        return self.problem.state_space if self.hosted.stateless else _Objects

    def _start(self, message: dict) -> dict:
        seeds, count = message.get("seeds"), message.get("count")
        if seeds is None:
            self._require("start", "generative")
        else:
            self._require("start with seeds", "seeded-generative")
        if (seeds is None) == (count is None):
            raise InvalidArgument("start needs exactly one of 'count' and 'seeds'")
        if seeds is None:
            if type(count) is not int or count < 0:
                raise InvalidArgument("start.count must be a non-negative integer")
            generators = [self.generator] * self._check_batch(count)
        else:
            generators = self._seeded_generators(seeds, None)
        self._charge("start", len(generators))
        if seeds is None:
            self._rewind_point()
        states, observations = self.simulator.start_batch(generators)
        reply = self._checked({"type": "start_reply", "states": states, "observations": observations})
        self._spend("start", len(generators))
        return reply

    def _sample(self, message: dict) -> dict:
        seeds = message.get("seeds")
        self._require(
            "sample" if seeds is None else "sample with seeds", "generative" if seeds is None else "seeded-generative"
        )
        states = self.problem.state_space.validate_batch(_required(message, "states"), "states")
        count = batch_size(self.problem.state_space, states)
        actions = self.problem.action_space.validate_batch(_required(message, "actions"), "actions", count)
        if seeds is None:
            generators = [self.generator] * self._check_batch(count)
        else:
            generators = self._seeded_generators(seeds, count)
        self._charge("sample", count)
        if seeds is None:
            self._rewind_point()
        batch = self.simulator.sample_batch(states, actions, generators)
        reply = self._checked(
            {
                "type": "sample_reply",
                "states": batch.states,
                "observations": batch.observations,
                "rewards": batch.rewards,
                "terminal": batch.terminal,
            }
        )
        self._spend("sample", count)
        return reply

    def _check_batch(self, count: int) -> int:
        if count > self.config.max_batch:
            raise LimitExceeded(f"a batch of {count} exceeds this server's max_batch of {self.config.max_batch}")
        return count

    def _seeded_generators(self, seeds, count: int | None) -> list[np.random.Generator]:
        if isinstance(seeds, list):
            if not all(type(seed) is int for seed in seeds):
                raise InvalidArgument("seeds must be integers")
            try:
                seeds = np.array(seeds, dtype=np.uint64)
            except OverflowError:
                raise InvalidArgument("seeds must be integers in [0, 2**64)") from None
        if not isinstance(seeds, np.ndarray) or seeds.ndim != 1 or (seeds.size and seeds.dtype.kind not in "iu"):
            raise InvalidArgument("seeds must be a 1-d integer array")
        if seeds.size and seeds.min() < 0:
            raise InvalidArgument("seeds must be non-negative")
        if count is not None and len(seeds) != count:
            raise InvalidArgument(f"expected {count} seeds, got {len(seeds)}")
        self._check_batch(len(seeds))
        return [np.random.default_rng(seed) for seed in seeds.tolist()]

    # ---- reset and trace -------------------------------------------------------------

    def _begin_episodes(self, instances: np.ndarray):
        """Start new episodes on `instances`; returns their first observations, a batch."""
        states, observations = self.simulator.start_batch([self.generator] * len(instances))
        self._place_episodes(instances, states)
        return observations

    def _place_episodes(self, instances: np.ndarray, states) -> None:
        """Commit freshly drawn start states to `instances` (drawn first, so a failing problem changes nothing)."""
        if len(instances):
            if self._states is None:  # idle instances hold copies of a started state
                self._states = self._state_batches.take(states, np.zeros(self.instances, dtype=np.int64))
            self._state_batches.put(self._states, instances, states)
        self._episode_steps[instances] = 0
        self._running[instances] = True

    def _reset(self, message: dict) -> dict:
        self._require("reset", "reset")
        requested = message.get("instances")
        if requested is None:
            instances = np.arange(self.instances)
        else:
            instances = Discrete(self.instances).validate_batch(requested, "instances")
            if len(np.unique(instances)) != len(instances):
                raise InvalidArgument("reset.instances must not repeat an instance")
        self._charge("reset", len(instances))
        self._rewind_point()
        states, observations = self.simulator.start_batch([self.generator] * len(instances))
        reply = self._checked(
            {"type": "reset_reply", "instances": instances.astype(np.int64), "observations": observations}
        )
        self._place_episodes(instances, states)
        self._spend("reset", len(instances))
        return reply

    def _step(self, message: dict) -> dict:
        self._require("step", "trace")
        actions = self.problem.action_space.validate_batch(_required(message, "actions"), "actions", self.instances)
        if not self._running.all():
            idle = int((~self._running).nonzero()[0][0])
            raise OutOfSequence(f"instance {idle} has no running episode: call reset first")
        self._charge("step", self.instances)
        if self._step_refusable:
            self._rewind_point()
        try:
            batch = self.simulator.sample_batch(self._states, actions, [self.generator] * self.instances)
        except Exception:
            if not self.hosted.stateless:  # live environments may have moved: their episodes are over
                if self.access == "trace":
                    self._begin_episodes(np.arange(self.instances))  # the world goes on
                    self._rewind = None  # those new episodes are committed, their draws with them
                else:
                    self._running[:] = False
            raise
        terminated, observations = batch.terminal, batch.observations
        truncated = ~terminated & (self._episode_steps >= self.problem.horizon - 1)
        ended = terminated | truncated
        # Under trace the world goes on: ended episodes restart at once (drawn before committing).
        restarted = ended.nonzero()[0] if self.access == "trace" else ()
        if len(restarted):
            states, first_observations = self.simulator.start_batch([self.generator] * len(restarted))
            observations = self.problem.observation_space.take(observations, np.arange(self.instances))  # a copy
            self.problem.observation_space.put(observations, restarted, first_observations)
        reply = self._checked(
            {
                "type": "step_reply",
                "observations": observations,
                "rewards": batch.rewards,
                "terminated": terminated,
                "truncated": truncated,
            }
        )
        self._states = batch.states
        self._episode_steps += 1
        self._running = ~ended
        if len(restarted):
            self._state_batches.put(self._states, restarted, states)
            self._episode_steps[restarted] = 0
            self._running[restarted] = True
        if self.access == "trace":
            self._record_life(batch.rewards)
        self._spend("step", self.instances)
        return reply

    def _record_life(self, rewards: np.ndarray) -> None:
        blocks = len(self._life_blocks)
        index = (self.used + np.arange(len(rewards))) * blocks // self._life_length
        np.add.at(self._life_blocks, index, rewards)

    # ---- evaluation --------------------------------------------------------------------

    def _evaluate(self, message: dict) -> dict:
        if self.phase == "evaluating":
            raise OutOfSequence("evaluation is already running: answer its 'observe' with 'act'")
        checkpoint = message.get("checkpoint", False)
        if not isinstance(checkpoint, bool):
            raise InvalidArgument("'checkpoint' must be a boolean")
        if checkpoint and self.access == "trace":
            raise InvalidArgument("a checkpoint evaluates episodes; under trace there are none")
        if checkpoint and len(self._checkpoints) >= self.config.max_checkpoints:
            raise LimitExceeded(f"at most {self.config.max_checkpoints} checkpoints per session")
        if self.access == "trace":
            if self.used < self._life_length:
                raise OutOfSequence(
                    f"under trace the score is the whole life's average reward: "
                    f"{self.used} of {self._life_length} steps taken"
                )
            return self._finish(self._life_score())
        if checkpoint:  # seeds of their own, disjoint from the final evaluation's; paid for like reset and step
            episodes = self.config.checkpoint_episodes
            self._charge("checkpoint", episodes * (1 + self.problem.horizon))
            first = CHECKPOINT_SEED_OFFSET + len(self._checkpoints) * CHECKPOINT_SEED_STRIDE
            indices = range(first, first + episodes)
        else:
            indices = range(self.config.evaluation_episodes)
        generators = [self._seeds.generator(i) for i in indices]
        self._evaluation = _Evaluation(generators, *self.simulator.start_batch(generators))
        self._checkpointing = checkpoint
        if checkpoint:
            self.reserved = len(generators) * (1 + self.problem.horizon)
        self.phase = "evaluating"
        return self._observe()

    def _observe(self) -> dict:
        evaluation = self._evaluation
        running = np.flatnonzero(~evaluation.done)
        return {
            "type": "observe",
            "episodes": running,
            "step": int(evaluation.steps[running[0]]),
            "observations": self.problem.observation_space.take(evaluation.observations, running),
        }

    def _act(self, message: dict) -> dict:
        if self.phase != "evaluating":
            raise OutOfSequence("'act' answers an 'observe' and is only valid during evaluation")
        evaluation = self._evaluation
        running = np.flatnonzero(~evaluation.done)
        actions = self.problem.action_space.validate_batch(_required(message, "actions"), "actions", len(running))
        batch = self.simulator.sample_batch(
            self._state_batches.take(evaluation.states, running), actions, [evaluation.generators[i] for i in running]
        )
        evaluation.returns[running] += evaluation.weight[running] * batch.rewards
        evaluation.weight[running] *= self.problem.discount
        evaluation.steps[running] += 1
        self._state_batches.put(evaluation.states, running, batch.states)
        self.problem.observation_space.put(evaluation.observations, running, batch.observations)
        evaluation.done[running] = batch.terminal | (evaluation.steps[running] >= self.problem.horizon)
        if not evaluation.done.all():
            return self._observe()
        returns = evaluation.returns.tolist()
        if self._checkpointing:
            return self._checkpoint(returns)
        return self._finish({"criterion": "discounted_return", "returns": returns})

    def _checkpoint(self, returns: list[float]) -> dict:
        """A checkpoint's result: scored like the final one, charged its starts and steps, and the
        session goes on."""
        evaluation = self._evaluation
        self.reserved = 0
        self._spend("checkpoint", len(evaluation.steps) + int(evaluation.steps.sum()))
        score, ci95 = mean_with_ci95(returns)
        checkpoint = {
            "status": "checkpoint",
            "checkpoint": len(self._checkpoints),
            "samples_used": self.used,
            "budget": self.config.budget,
            "score": score,
            "ci95": ci95,
            "returns": returns,
            "episodes": len(returns),
        }
        self._checkpoints.append(checkpoint)
        self.phase = "open"
        return {"type": "result", "record": checkpoint}

    def _life_score(self) -> dict:
        """The life's average reward per step; the blocks' averages give the interval (batch means)."""
        length, blocks = self._life_length, len(self._life_blocks)
        edges = -(-np.arange(blocks + 1) * length // blocks)  # ceil(k * length / blocks)
        return {
            "criterion": "average_reward",
            "returns": (self._life_blocks / np.diff(edges)).tolist(),
            "score": float(self._life_blocks.sum()) / length,
        }

    def _finish(self, outcome: dict) -> dict:
        self.record = self._record(outcome)
        self.phase = "finished"
        return {"type": "result", "record": self.record}

    def _record(self, outcome: dict) -> dict:
        """The result record of SPEC.md 10."""
        score, ci95 = mean_with_ci95(outcome["returns"], outcome.get("score"))
        problem = self.problem
        return {
            "status": "complete",
            "problem": problem.name(),
            "problem_id": problem.id,
            "problem_version": problem.version,
            "problem_kwargs": problem.kwargs,
            "access": self.access,
            "protocol_version": self.protocol,
            "criterion": outcome["criterion"],
            "score": score,
            "ci95": ci95,
            "returns": outcome["returns"],
            "episodes": len(outcome["returns"]),
            "samples_used": self.used,
            "budget": self.config.budget,
            "counts": dict(self.counts),
            "budget_refusals": self.budget_refusals,
            "checkpoints": [
                {key: c[key] for key in ("samples_used", "score", "ci95", "episodes")} for c in self._checkpoints
            ],
            "instances": self.instances,
            "training_seed": self.config.seed,
            "eval_seed_commitment": self._seeds.commitment,
            "session": self.id.hex(),
            "wall_time_s": time.monotonic() - self._started,
            **provenance(),
        }


def check_reply_limits(hosted: Hosted, config: SessionConfig) -> None:
    """ValueError unless the largest replies of an evaluation fit max_reply.

    Once an evaluation has begun its replies cannot be refused, so the server checks before it
    serves: an `observe` of every episode at the last step, and the records with every return and
    every checkpoint, each counted with the largest `id` a request may carry and the widest integers.
    """
    problem, largest = hosted.problem, 2**64 - 1
    episodes = max(config.evaluation_episodes, config.checkpoint_episodes)
    worst = Session(hosted, config)
    worst.access, worst.protocol, worst.instances = "seeded-generative", PROTOCOL_VERSIONS[-1], config.max_instances
    worst.used = worst.budget_refusals = largest
    worst.counts = dict.fromkeys(worst.counts, largest)
    worst.config = dataclasses.replace(config, seed=largest)
    worst._started = time.monotonic()
    worst._checkpoints = [
        {"samples_used": largest, "score": 0.5, "ci95": [0.5, 0.5], "episodes": episodes}
    ] * config.max_checkpoints
    replies = {
        "observe": {
            "type": "observe",
            "episodes": np.arange(episodes),
            "step": largest,
            "observations": problem.observation_space.sample(np.random.default_rng(0), episodes),
        },
        "result": {
            "type": "result",
            "record": worst._record({"criterion": "discounted_return", "returns": [0.5] * episodes}),
        },
    }
    for name, reply in replies.items():
        size = len(encode(reply)) + MAX_ID_BYTES
        if size > config.max_reply:
            raise ValueError(
                f"an evaluation's {name} reply can take {size} bytes, above max_reply "
                f"({config.max_reply}): raise --max-reply or lower the episodes or checkpoints"
            )


_NO_ID = object()
"""The request carried no `id`, so its reply has none either."""


def refuse(body: bytes, error: RlbenchError) -> bytes:
    """The encoded error refusing a request no session answers (SPEC.md 7.9: its `id` and type if readable)."""
    try:
        message = decode(body, bounded=True)
    except MalformedMessage as malformed:
        return encode(error_reply(malformed, None))
    request_id = message.get("id", _NO_ID)
    return encode(_with_id(error_reply(error, message["type"]), request_id if _id_fits(request_id) else _NO_ID))


def _with_id(reply: dict, request_id) -> dict:
    """The reply with the request's `id` copied in, directly after `type` (SPEC.md 3.1); _NO_ID adds none."""
    if request_id is _NO_ID:
        return reply
    return {"type": reply["type"], "id": request_id, **{k: v for k, v in reply.items() if k != "type"}}


def _id_fits(request_id) -> bool:
    return request_id is _NO_ID or type(request_id) is int or len(encode({"id": request_id})) <= MAX_ID_BYTES


def error_reply(error: RlbenchError, in_reply_to) -> dict:
    """The `error` message for an exception (SPEC.md, "error")."""
    return {
        "type": "error",
        "code": error.code.value,
        "message": _cut(error.message, MAX_MESSAGE_BYTES),
        "fatal": bool(error.fatal),
        "in_reply_to": _cut(in_reply_to, MAX_TYPE_BYTES) if isinstance(in_reply_to, str) else None,
    }


def _cut(text: str, size: int) -> str:
    """`text` cut to its first `size` bytes of UTF-8 (whole characters only)."""
    encoded = text.encode()
    return text if len(encoded) <= size else encoded[:size].decode(errors="ignore")


def _required(message: dict, name: str):
    if name not in message:
        raise InvalidArgument(f"'{message['type']}' needs the field '{name}'")
    return message[name]

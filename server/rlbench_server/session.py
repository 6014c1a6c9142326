"""One protocol session: the state machine behind every message of SPEC.md.

`Session.handle` takes one decoded request and returns exactly one reply. It never raises:
protocol violations become typed `error` replies, and an exception inside the problem
becomes `internal_error` without changing the session's hidden states or counts.

The session keeps dispatch, phases and the budget; what each call does lives where SPEC.md
describes it: the handshake in `handshake`, the access-model ladder in `ladder`, scoring in
`evaluation`, and the rules every reply obeys in `replies`.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from rlbench.protocol.access import includes
from rlbench.protocol.errors import (
    AccessDenied,
    InternalError,
    InvalidArgument,
    LimitExceeded,
    MalformedMessage,
    OutOfSequence,
    RlbenchError,
    UnknownMessage,
)
from rlbench.protocol.spaces import batch_size
from rlbench.protocol.wire import decode, encode
from rlbench_server import evaluation, handshake
from rlbench_server.budget import Budget
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.ladder.environment import EnvironmentsMoved
from rlbench_server.ladder.episodes import Episodes, Life
from rlbench_server.ladder.generative import SeededGenerators, sample_generators, start_generators, training_generator
from rlbench_server.replies import NO_ID, checked_id, encoded_within, error_reply, required, with_id

log = logging.getLogger("rlbench.server")

REQUESTS = frozenset(
    {"hello", "ping", "close", "tables", "factored", "start", "sample", "reset", "step", "evaluate", "act"}
)
"""The request types of SPEC.md 7; `Session._<type>` answers each."""


class Session:
    """The protocol state of one client: handshake, then calls, then evaluation."""

    opening: handshake.Opening
    """The protocol, access model and instances the hello opened (set at hello)."""
    episodes: Episodes
    """The instances' hidden states under reset and trace (set at hello)."""
    origin: evaluation.Provenance
    """What the result record says of this session besides its score (set at hello)."""

    def __init__(self, hosted: Hosted, config: SessionConfig, number: int = 0):
        """`number` counts the sessions of one server; with the secret it fixes the session id."""
        self.hosted, self.problem, self.config = hosted, hosted.problem, config
        self.id = hashlib.sha256(config.eval_secret + number.to_bytes(8, "big")).digest()[:8]
        self.offered = tuple(m for m in hosted.models if config.access is None or m in config.access)
        self.phase = "handshake"  # -> "open" -> "evaluating" -> "finished"
        self.closed = False
        self.budget = Budget(config.budget)
        self.scoring = evaluation.Scoring(hosted, config, self.id)
        self.generator = training_generator(config.eval_secret, self.id, config.seed)
        self.seeded = SeededGenerators()
        """The generators of the items of seeded calls."""
        self._id: Any = NO_ID
        """The `id` of the request being answered, copied into its reply."""
        self._encoded: tuple[dict, bytes] | None = None
        """The reply to the request being answered and its encoding, once a handler has checked its size."""
        self._rewind: Mapping[str, Any] | None = None
        """The training stream's state before the call being answered drew from it, if it may be refused after."""
        self._step_refusable = True
        """Whether a `step` reply, with the largest id, could exceed max_reply (set at hello)."""

    @property
    def record(self) -> dict | None:
        """The result record, once the final evaluation is over."""
        return self.scoring.record

    @property
    def access(self) -> str:
        return self.opening.access

    @property
    def instances(self) -> int:
        return self.opening.instances

    # ---- dispatch -------------------------------------------------------------------

    def handle(self, message: dict) -> dict:
        """Answer one decoded request; sets `closed` after a fatal error or `close`.

        A field at nil is a field not given (SPEC.md 3.1); `id` alone is copied back whatever it holds.
        """
        for value in message.values():
            if value is None:
                message = {key: value for key, value in message.items() if value is not None or key == "id"}
                break
        kind = message.get("type")
        self._id, self._encoded, self._rewind = NO_ID, None, None
        try:
            self._id = checked_id(message.get("id", NO_ID))
            if kind not in REQUESTS:
                raise UnknownMessage(f"unknown message type {kind!r}; see SPEC.md 'Messages'")
            if self.phase == "handshake" and kind not in ("hello", "ping", "close"):
                raise OutOfSequence(f"'{kind}' before 'hello': the session starts with a hello")
            if self.phase == "finished" and kind not in ("ping", "close"):
                raise OutOfSequence("the session has been evaluated; only 'close' and 'ping' remain")
            reply = getattr(self, f"_{kind}")(message)
        except Exception as exc:
            moved = isinstance(exc, EnvironmentsMoved)  # live environments went on: nothing to rewind
            if moved and isinstance(exc.__cause__, Exception):
                exc = exc.__cause__
            if self._rewind is not None and not moved:  # a failed call changes nothing, its draws included
                self.generator.bit_generator.state = self._rewind
            if not isinstance(exc, RlbenchError):  # a bug in the problem must not take the server down
                log.exception("problem %s raised during %r", self.problem.name(), kind, exc_info=exc)
                exc = InternalError(f"the problem raised {type(exc).__name__}: {exc}")
            reply = error_reply(exc, kind)
            self.closed = self.closed or exc.fatal
            self._encoded = None
        if self._encoded is not None and self._encoded[0] is reply:
            return reply
        return with_id(reply, self._id)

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
            encoded = encode(with_id(error_reply(refusal, message["type"]), self._id))
        return encoded

    def _checked(self, reply: dict) -> dict:
        """The reply as it will be sent; LimitExceeded if it would be larger than max_reply.

        Handlers call this before they commit anything, so a refused reply costs nothing; its
        encoding is kept for `respond`, so no reply is encoded twice.
        """
        reply = with_id(reply, self._id)
        self._encoded = (reply, encoded_within(reply, self.config.max_reply))
        return reply

    def _rewind_point(self) -> None:
        """Mark where the training stream stands, for a call that may be refused after it has drawn.

        Taking the mark costs microseconds, so `step`, whose reply size is fixed for the session,
        takes it only when that size could exceed max_reply (`_step_refusable`).
        """
        self._rewind = self.generator.bit_generator.state

    def _require(self, call: str, model: str) -> None:
        if not includes(self.access, model):
            raise AccessDenied(
                f"'{call}' needs the {model} access model or a richer one; this session was opened at {self.access}"
            )

    # ---- handshake and housekeeping ---------------------------------------------------

    def _hello(self, message: dict) -> dict:
        if self.phase != "handshake":
            raise OutOfSequence("hello was already received")
        self.opening = opening = handshake.negotiate(message, self.offered, self.hosted, self.config)
        if opening.access == "trace":
            length = opening.life_length(self.config)
            self.episodes = Life(
                self.hosted, self.generator, opening.instances, length, self.config.evaluation_episodes
            )
        else:
            self.episodes = Episodes(self.hosted, self.generator, opening.instances)
        self.origin = evaluation.Provenance(
            self.hosted, self.config, opening, self.id, time.monotonic(), self.scoring.seeds.commitment
        )
        self._step_refusable = handshake.step_reply_bound(self.hosted, opening.instances) > self.config.max_reply
        self._rewind_point()
        welcome = handshake.welcome(self.hosted, self.config, self.id, self.offered, opening)
        if opening.access == "trace":  # the lives start now; drawing them may fail
            welcome["observations"] = self.episodes.begin(np.arange(opening.instances))
        welcome = self._checked(welcome)
        self.phase = "open"
        return welcome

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

    def _require_seeded(self, call: str, seeds) -> None:
        seeded = seeds is not None
        self._require(f"{call} with seeds" if seeded else call, "seeded-generative" if seeded else "generative")

    def _start(self, message: dict) -> dict:
        seeds = message.get("seeds")
        self._require_seeded("start", seeds)
        generators = start_generators(message, self.generator, self.config.max_batch, self.seeded)
        self.budget.charge("start", len(generators))
        if seeds is None:
            self._rewind_point()
        states, observations = self.hosted.start_batch(generators)
        reply = self._checked({"type": "start_reply", "states": states, "observations": observations})
        self.budget.spend("start", len(generators))
        return reply

    def _sample(self, message: dict) -> dict:
        seeds = message.get("seeds")
        self._require_seeded("sample", seeds)
        states = self.problem.state_space.validate_batch(required(message, "states"), "states")
        count = batch_size(self.problem.state_space, states)
        actions = self.problem.action_space.validate_batch(required(message, "actions"), "actions", count)
        generators = sample_generators(seeds, count, self.generator, self.config.max_batch, self.seeded)
        self.budget.charge("sample", count)
        if seeds is None:
            self._rewind_point()
        batch = self.hosted.sample_batch(states, actions, generators)
        fields = {"states": batch.states, "observations": batch.observations, "rewards": batch.rewards}
        reply = self._checked({"type": "sample_reply", **fields, "terminal": batch.terminal})
        self.budget.spend("sample", count)
        return reply

    # ---- reset and trace -------------------------------------------------------------

    def _reset(self, message: dict) -> dict:
        self._require("reset", "reset")
        instances = self.episodes.chosen(message.get("instances"))
        self.budget.charge("reset", len(instances))
        self._rewind_point()
        states, observations = self.episodes.draw_starts(len(instances))
        reply = self._checked(
            {"type": "reset_reply", "instances": instances.astype(np.int64), "observations": observations}
        )
        self.episodes.place(instances, states)
        self.budget.spend("reset", len(instances))
        return reply

    def _step(self, message: dict) -> dict:
        self._require("step", "trace")
        actions = self.problem.action_space.validate_batch(required(message, "actions"), "actions", self.instances)
        self.episodes.check_running()
        self.budget.charge("step", self.instances)
        if self._step_refusable:
            self._rewind_point()
        step = self.episodes.advance(actions)
        reply = self._checked(
            {
                "type": "step_reply",
                "observations": step.observations,
                "rewards": step.batch.rewards,
                "terminated": step.batch.terminal,
                "truncated": step.truncated,
            }
        )
        self.episodes.commit(step)
        self.budget.spend("step", self.instances)
        return reply

    # ---- evaluation --------------------------------------------------------------------

    def _evaluate(self, message: dict) -> dict:
        if self.phase == "evaluating":
            raise OutOfSequence("evaluation is already running: answer its 'observe' with 'act'")
        reply = self.scoring.evaluate(message, self.budget, self.episodes, self.origin)
        self.phase = "evaluating" if self.scoring.running is not None else "finished"
        return reply

    def _act(self, message: dict) -> dict:
        if self.phase != "evaluating":
            raise OutOfSequence("'act' answers an 'observe' and is only valid during evaluation")
        reply = self.scoring.act(message, self.budget, self.origin)
        if self.scoring.running is None:
            self.phase = "finished" if self.scoring.record is not None else "open"
        return reply

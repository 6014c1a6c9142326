"""The Python client: one method per protocol call (SPEC.md, "Messages").

Connect through the address the runner hands an agent::

    import rlbench
    with rlbench.connect() as session:          # RLBENCH_ADDRESS and RLBENCH_ACCESS
        observation = session.reset()
        ...
        record = session.evaluate(policy)       # the server scores; the agent only acts

or spawn a problem server yourself::

    with rlbench.spawn(["rlbench", "serve", "mountain-car-v1"], access="seeded-generative") as session:
        transition = session.sample(state, action, seed=7)

Every method raises the `rlbench.protocol.errors` class matching the server's error code. Batches
are numpy arrays whose first axis is the batch; values of a Discrete space are ints. Arrays in
replies are read-only views of the received bytes: copy one before changing it in place.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from rlbench.protocol.errors import AccessDenied, BudgetExhausted, ConnectionClosed, RlbenchError, error_from_wire
from rlbench.protocol.spaces import Space, space_from_wire
from rlbench.protocol.transitions import Transition, TransitionBatch
from rlbench.protocol.wire import PROTOCOL_VERSIONS, StreamTransport, Transport, decode, encode

ADDRESS_VARIABLE = "RLBENCH_ADDRESS"
ACCESS_VARIABLE = "RLBENCH_ACCESS"
SEED_VARIABLE = "RLBENCH_SEED"


class Step(NamedTuple):
    observation: Any
    reward: float
    terminated: bool
    truncated: bool


class StepBatch(NamedTuple):
    observations: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


@dataclass(frozen=True)
class Tables:
    """The explicit description (SPEC.md, "tables_reply"): coordinate lists and dense arrays."""

    num_states: int
    num_actions: int
    num_observations: int
    transition: dict[str, np.ndarray]
    observation: dict[str, np.ndarray]
    reward: np.ndarray
    start: dict[str, np.ndarray]
    terminal: np.ndarray
    uncertainty: dict | None = None
    """Optional: the set of transition models the true one may be any of (SPEC.md 7.2, "uncertainty")."""


@dataclass(frozen=True)
class Factored:
    """The factored explicit description (SPEC.md, "factored_reply"): a DBN over state variables.

    `transition[i]` and each `reward[k]` are maps with `state_parents`, `action_parents` (int64
    arrays) and `table` (float64, one axis per parent; transition tables add a last axis over
    variable i's next value). `start[i]` is variable i's start marginal.
    """

    state_values: np.ndarray
    action_values: np.ndarray
    transition: list[dict]
    reward: list[dict]
    start: list[np.ndarray]


class Session:
    """A session with a problem server, opened by `hello` in the constructor.

    Attributes filled from the `welcome`: `problem` (versioned id), `access`, `budget`,
    `evaluation_episodes`, `instances`, `discount`, `horizon`, `reward_range`,
    `observation_space`, `action_space`, `state_space` (None below the generative model),
    and `welcome` itself (the raw message, unknown fields included). `used` counts the samples
    this session's calls have spent, as the server counts them, and `remaining` what is left:
    an agent that checks `remaining` before a call is never refused one.
    """

    def __init__(
        self,
        transport: Transport,
        access: str,
        *,
        instances: int = 1,
        protocol: Sequence[int] = PROTOCOL_VERSIONS,
        process: subprocess.Popen | None = None,
    ):
        self._transport = transport
        self._process = process
        self._next_id = 0
        self.closed = False
        welcome = self._call(
            {
                "type": "hello",
                "protocol": list(protocol),
                "access": access,
                "instances": instances,
                "client": "rlbench-python/1",
            },
            "welcome",
        )
        self.welcome = welcome
        self.protocol = welcome["protocol"]
        self.problem = welcome["problem"]["name"]
        self.access = welcome["access"]
        self.budget = welcome["budget"]
        self.used = 0
        self.evaluation_episodes = welcome["evaluation_episodes"]
        self.instances = welcome["instances"]
        self.discount = welcome["discount"]
        self.horizon = welcome["horizon"]
        self.reward_range = tuple(welcome["reward_range"])
        spaces = welcome["spaces"]
        self.observation_space: Space = space_from_wire(spaces["observation"])
        self.action_space: Space = space_from_wire(spaces["action"])
        self.state_space: Space | None = space_from_wire(spaces["state"]) if "state" in spaces else None
        self.initial_observations = welcome.get("observations")
        """Under trace: the first observation of every instance's life."""

    # ---- plumbing ---------------------------------------------------------------------

    def _call(self, request: dict, *expected: str) -> dict:
        if self.closed:
            raise ConnectionClosed("the session is closed")
        self._next_id += 1
        request = {"type": request["type"], "id": self._next_id, **request}
        try:
            self._transport.send(encode(request))
            body = self._transport.recv()
        except ConnectionClosed:
            self._shut()
            raise
        if body is None:
            self._shut()
            raise ConnectionClosed("the server closed the connection")
        reply = decode(body)
        if reply["type"] == "error":
            error = error_from_wire(reply)
            if error.fatal:
                self._shut()
            raise error
        if reply["type"] not in expected:
            raise RlbenchError(f"expected {' or '.join(expected)} in reply to {request['type']}, got {reply['type']}")
        return reply

    @property
    def remaining(self) -> int:
        """Samples the budget has left for this session's calls."""
        return self.budget - self.used

    def afford(self, samples: int) -> None:
        """Raise BudgetExhausted, sending nothing, unless `samples` more fit the budget: an agent
        that calls this before each costed call is never refused one by the server."""
        if samples > self.remaining:
            raise BudgetExhausted(
                f"{samples} more samples would pass the budget ({self.remaining} of {self.budget} left)"
            )

    def _require_state_space(self) -> Space:
        if self.state_space is None:
            raise AccessDenied(f"states are hidden under the {self.access} access model")
        return self.state_space

    # ---- explicit -----------------------------------------------------------------------

    def tables(self) -> Tables:
        """The full tabular description (explicit model only). Costs no budget."""
        reply = self._call({"type": "tables"}, "tables_reply")
        fields: dict[str, Any] = {name: reply.get(name) for name in Tables.__dataclass_fields__}
        return Tables(**fields)

    def factored(self) -> Factored:
        """The factored description (explicit model, when `welcome["explicit_form"]` is "factored")."""
        reply = self._call({"type": "factored"}, "factored_reply")
        return Factored(**{name: reply[name] for name in Factored.__dataclass_fields__})

    # ---- seeded generative and generative ---------------------------------------------

    def start(self, seed: int | None = None) -> tuple[Any, Any]:
        """Draw one start state and its observation; `seed` makes it repeatable (seeded model)."""
        states, observations = self.start_batch(
            count=1 if seed is None else None, seeds=None if seed is None else [seed]
        )
        return self._require_state_space().item(states, 0), self.observation_space.item(observations, 0)

    def start_batch(self, count: int | None = None, seeds=None) -> tuple[np.ndarray, np.ndarray]:
        """Draw `count` start states, or one per seed in `seeds`. Costs one sample each."""
        request: dict = {"type": "start"}
        if seeds is None:
            request["count"] = int(count or 0)
        else:
            request["seeds"] = np.asarray(seeds, dtype=np.uint64)
        reply = self._call(request, "start_reply")
        self.used += len(request["seeds"]) if seeds is not None else request["count"]
        return reply["states"], reply["observations"]

    def sample(self, state, action, seed: int | None = None) -> Transition:
        """Draw s', o', r, terminal from (state, action); with `seed`, identical calls give identical results."""
        space = self._require_state_space()
        batch = self.sample_batch(
            _single(space, state), _single(self.action_space, action), None if seed is None else [seed]
        )
        return Transition(
            space.item(batch.states, 0),
            self.observation_space.item(batch.observations, 0),
            float(batch.rewards[0]),
            bool(batch.terminal[0]),
        )

    def sample_batch(self, states, actions, seeds=None) -> TransitionBatch:
        """N transitions in one round trip. Costs N samples."""
        request = {
            "type": "sample",
            "states": self._require_state_space().as_batch(states),
            "actions": self.action_space.as_batch(actions),
        }
        if seeds is not None:
            request["seeds"] = np.asarray(seeds, dtype=np.uint64)
        reply = self._call(request, "sample_reply")
        self.used += len(reply["rewards"])
        return TransitionBatch(reply["states"], reply["observations"], reply["rewards"], reply["terminal"])

    # ---- reset and trace --------------------------------------------------------------

    def reset(self):
        """Start a new episode of a single-instance session and return its first observation."""
        _, observations = self.reset_batch()
        return self.observation_space.item(observations, 0)

    def reset_batch(self, instances=None) -> tuple[np.ndarray, np.ndarray]:
        """Start new episodes on `instances` (default all); returns (instances, observations)."""
        request: dict = {"type": "reset"}
        if instances is not None:
            request["instances"] = np.asarray(instances, dtype=np.int64)
        reply = self._call(request, "reset_reply")
        self.used += len(reply["instances"])
        return reply["instances"], reply["observations"]

    def step(self, action) -> Step:
        """Act in a single-instance session. Under trace, an ended episode is followed at once
        by a new one: the returned observation is then the new episode's first."""
        batch = self.step_batch(_single(self.action_space, action))
        return Step(
            self.observation_space.item(batch.observations, 0),
            float(batch.rewards.item(0)),  # .item: no numpy scalar made on the way
            bool(batch.terminated.item(0)),
            bool(batch.truncated.item(0)),
        )

    def step_batch(self, actions) -> StepBatch:
        """One action per instance, in instance order. Costs one sample per instance."""
        reply = self._call({"type": "step", "actions": self.action_space.as_batch(actions)}, "step_reply")
        self.used += len(reply["rewards"])
        return StepBatch(reply["observations"], reply["rewards"], reply["terminated"], reply["truncated"])

    # ---- evaluation ---------------------------------------------------------------------

    def evaluate(self, policy: Callable[[Any], Any], *, checkpoint: bool = False) -> dict:
        """Let the server score `policy(observation) -> action` and return its result record."""
        space = self.observation_space

        def batch_policy(observations, episodes, step):
            return self.action_space.stack([policy(space.item(observations, i)) for i in range(len(episodes))])

        return self.evaluate_batch(batch_policy, checkpoint=checkpoint)

    def evaluate_batch(self, policy: Callable[[np.ndarray, np.ndarray, int], Any], *, checkpoint: bool = False) -> dict:
        """Evaluation with a batch policy `policy(observations, episodes, step) -> actions`.

        The server runs its evaluation episodes in lockstep from seeds the agent never sees;
        `episodes` names the episodes still running (stable ids, for agents with memory) and
        `step` is the time step within them. The policy may itself call `sample` or `start`
        (a planner), which count against the budget. Under trace there are no episodes: the
        record scores the life already lived, and `policy` is not called.

        With `checkpoint`, the server scores the policy on `welcome["checkpoint_episodes"]`
        episodes of their own seeds, returns a checkpoint record (`status` "checkpoint"), and
        the session goes on: a learning curve. A checkpoint is paid for like `reset` and `step`:
        one sample per episode started and per step taken, and it needs `checkpoint_cost` samples
        left to begin (raises BudgetExhausted here otherwise). The final record lists every
        checkpoint (a leaderboard plots them). Not under trace.
        """
        if checkpoint and self.access != "trace":  # under trace the server says why not
            self.afford(self.checkpoint_cost)
        request = {"type": "evaluate", "checkpoint": True} if checkpoint else {"type": "evaluate"}
        reply = self._call(request, "observe", "result")
        while reply["type"] == "observe":
            actions = policy(reply["observations"], reply["episodes"], reply["step"])
            reply = self._call({"type": "act", "actions": self.action_space.as_batch(actions)}, "observe", "result")
        if checkpoint:  # its episodes' starts and steps are spent now
            self.used = reply["record"]["samples_used"]
        return reply["record"]

    @property
    def checkpoint_cost(self) -> int:
        """The most samples one checkpoint can cost (SPEC.md 7.7): each of its episodes started and
        run to the horizon. The server holds this much back while the checkpoint runs."""
        return int(self.welcome["checkpoint_episodes"]) * (1 + self.horizon)

    # ---- housekeeping -------------------------------------------------------------------

    def ping(self) -> None:
        self._call({"type": "ping"}, "pong")

    def close(self) -> None:
        """End the session (idempotent); a spawned server process is waited for."""
        if not self.closed:
            try:
                self._call({"type": "close"}, "close_reply")
            except RlbenchError:
                pass
        self._shut()

    def _shut(self) -> None:
        self.closed = True
        self._transport.close()
        if self._process is not None:
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
            self._process = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _single(space: Space, value):
    return space.stack([value])


def parse_address(address: str) -> tuple[int, int]:
    """`fd:R,W` -> (R, W)."""
    scheme, _, rest = address.partition(":")
    if scheme != "fd":
        raise ValueError(f"unsupported rlbench address {address!r}; expected fd:R,W, ipc://PATH or tcp://HOST:PORT")
    try:
        read_fd, write_fd = (int(part) for part in rest.split(","))
    except ValueError:
        raise ValueError(f"malformed rlbench address {address!r}; expected fd:READ_FD,WRITE_FD") from None
    return read_fd, write_fd


def _access(access: str | None) -> str:
    access = access or os.environ.get(ACCESS_VARIABLE)
    if not access:
        raise ValueError(f"no access model given: pass access=... or set {ACCESS_VARIABLE}")
    return access


def connect(
    address: str | None = None,
    access: str | None = None,
    *,
    timeout: float | None = 300.0,
    server_key: str | None = None,
    client_key: str | None = None,
    **options,
) -> Session:
    """Open a session at `address` (default: $RLBENCH_ADDRESS) and `access` (default: $RLBENCH_ACCESS).

    Addresses: `fd:R,W` (pipes from a runner), `ipc:///PATH` or `tcp://HOST:PORT` (a server
    started with `rlbench serve --listen`; needs pyzmq). `timeout` is the deadline of each
    reply over ZeroMQ (TimedOut past it; None waits for ever); the first reply, the welcome, has
    10 s, so an address where no server listens fails quickly and says so. `server_key` and `client_key` (default:
    $RLBENCH_SERVER_KEY and $RLBENCH_CLIENT_KEY) are the CURVE keys a tcp server asks for: its
    public key and this client's secret key, as `rlbench keygen` prints them. A server that
    refuses them raises Unauthorized.
    """
    address = address or os.environ.get(ADDRESS_VARIABLE)
    if not address:
        raise ValueError(f"no address given: pass address=... or set {ADDRESS_VARIABLE}")
    if address.startswith(("ipc://", "tcp://")):
        from rlbench.zmq_transport import CLIENT_KEY_VARIABLE, SERVER_KEY_VARIABLE, ZmqTransport

        transport = ZmqTransport(
            address,
            timeout,
            server_key=server_key or os.environ.get(SERVER_KEY_VARIABLE),
            client_key=client_key or os.environ.get(CLIENT_KEY_VARIABLE),
        )
        try:
            return Session(transport, _access(access), **options)
        except BaseException:
            transport.close()
            raise
    read_fd, write_fd = parse_address(address)
    return Session(StreamTransport(read_fd, write_fd), _access(access), **options)


def spawn(command: Sequence[str], access: str | None = None, **options) -> Session:
    """Start `command` (a server speaking on stdin/stdout) and open a session with it."""
    process = subprocess.Popen(list(command), stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert process.stdout is not None and process.stdin is not None  # both are pipes
    transport = StreamTransport(os.dup(process.stdout.fileno()), os.dup(process.stdin.fileno()))
    process.stdout.close()
    process.stdin.close()
    try:
        return Session(transport, _access(access), process=process, **options)
    except BaseException:
        transport.close()
        process.wait()
        raise

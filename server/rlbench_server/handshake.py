"""The handshake (SPEC.md 7.1): which hello a server accepts, and what its welcome announces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlbench.protocol.access import includes
from rlbench.protocol.errors import AccessUnavailable, InvalidArgument, LimitExceeded, ProtocolMismatch
from rlbench.protocol.wire import PROTOCOL_VERSIONS, encode
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.replies import MAX_ID_BYTES


@dataclass(frozen=True)
class Opening:
    """What a valid hello opens: the protocol both sides speak, the access model and the instances."""

    protocol: int
    access: str
    instances: int

    def life_length(self, config: SessionConfig) -> int:
        """L under trace: every step the budget allows all instances to take together."""
        return config.budget - config.budget % self.instances


def negotiate(message: dict, offered: tuple[str, ...], hosted: Hosted, config: SessionConfig) -> Opening:
    """The session a hello opens; the typed error of SPEC.md 7.1 if it cannot be opened."""
    versions = message.get("protocol")
    if not isinstance(versions, list) or not all(type(v) is int for v in versions):
        raise InvalidArgument("hello.protocol must be a list of integer protocol versions")
    common = set(versions) & set(PROTOCOL_VERSIONS)
    if not common:
        raise ProtocolMismatch(f"this server speaks protocol {list(PROTOCOL_VERSIONS)}; the client offered {versions}")
    access = message.get("access")
    if not isinstance(access, str):
        raise InvalidArgument("hello.access must be a str naming an access model")
    if access not in offered:
        raise AccessUnavailable(
            f"{hosted.problem.name()} is offered here at {list(offered)}; the client asked for {access!r}"
        )
    instances = message.get("instances", 1)
    if type(instances) is not int or instances < 1:
        raise InvalidArgument("hello.instances must be a positive integer")
    if not isinstance(message.get("client", ""), str):
        raise InvalidArgument("hello.client must be a str naming the client and its version")
    if instances > config.max_instances:
        raise LimitExceeded(f"at most {config.max_instances} instances per session")
    opening = Opening(max(common), access, instances)
    if access == "trace" and opening.life_length(config) == 0:
        raise AccessUnavailable(
            f"a trace life needs a budget of at least {instances} steps; this server's budget is {config.budget}"
        )
    return opening


def welcome(hosted: Hosted, config: SessionConfig, session: bytes, offered: tuple[str, ...], opening: Opening) -> dict:
    """The welcome of SPEC.md 7.1 (under trace the session adds the lives' first observations)."""
    problem, access = hosted.problem, opening.access
    spaces = {"observation": problem.observation_space.to_wire(), "action": problem.action_space.to_wire()}
    if includes(access, "generative"):
        spaces["state"] = problem.state_space.to_wire()
    reply = {
        "type": "welcome",
        "protocol": opening.protocol,
        "session": session.hex(),
        "problem": {"id": problem.id, "version": problem.version, "name": problem.name(), "kwargs": problem.kwargs},
        "access": access,
        "offered": list(offered),
        "spaces": spaces,
        "reward_range": [float(r) for r in problem.reward_range],
        "discount": float(problem.discount),
        "horizon": int(problem.horizon),
        "budget": config.budget,
        "evaluation_episodes": config.evaluation_episodes,
        "instances": opening.instances,
        "limits": {
            "max_frame": config.max_frame,
            "max_reply": config.max_reply,
            "max_batch": config.max_batch,
            "max_instances": config.max_instances,
            "max_checkpoints": config.max_checkpoints,
        },
        "checkpoint_episodes": config.checkpoint_episodes,
    }
    if access == "explicit":
        reply["explicit_form"] = "factored" if hosted.factored is not None else "tables"
    return reply


def step_reply_bound(hosted: Hosted, instances: int) -> int:
    """The size of a session's `step` reply with the largest `id`: its batches are of fixed size."""
    template = {
        "type": "step_reply",
        "observations": hosted.problem.observation_space.sample(np.random.default_rng(0), instances),
        "rewards": np.zeros(instances),
        "terminated": np.zeros(instances, bool),
        "truncated": np.zeros(instances, bool),
    }
    return len(encode(template)) + MAX_ID_BYTES

"""The server's settings for every session (SPEC.md 7.1 "limits", 9, 10): no client can change them."""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field

from rlbench.protocol.wire import MAX_FRAME_BYTES

MIN_FRAME_BYTES = 1024
"""Smallest max_frame and max_reply a server may announce: every error reply fits in it."""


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

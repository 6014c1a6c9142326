"""seeded generative -> generative (SPEC.md 6, "The server's own randomness" and "Seeds").

A session at generative or below never chooses the simulator's randomness: the server draws it
from the session's own training stream. A seeded call gives each item its own generator.
"""

from __future__ import annotations

import hashlib

import numpy as np

from rlbench.protocol.errors import InvalidArgument, LimitExceeded

TRAINING_STREAM_LABEL = b"rlbench training"
"""Appended to secret and session id to key a session's own training stream."""


def training_generator(secret: bytes, session: bytes, seed: int | None) -> np.random.Generator:
    """The server's randomness for one session (generative, reset, trace): its own stream, which
    no other session of the server shares and which the agent cannot predict without the secret."""
    entropy = int.from_bytes(hashlib.sha256(secret + session + TRAINING_STREAM_LABEL).digest(), "big")
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=() if seed is None else (seed,)))


def check_batch(count: int, max_batch: int) -> int:
    """`count`; LimitExceeded if a batch that large exceeds the server's max_batch."""
    if count > max_batch:
        raise LimitExceeded(f"a batch of {count} exceeds this server's max_batch of {max_batch}")
    return count


def seeded_generators(seeds, count: int | None, max_batch: int) -> list[np.random.Generator]:
    """One generator per seed, `default_rng(seed)`; InvalidArgument unless `seeds` holds `count`
    (if given) unsigned 64-bit integers, as a list or a 1-d integer array."""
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
    check_batch(len(seeds), max_batch)
    return [np.random.default_rng(seed) for seed in seeds.tolist()]


def start_generators(message: dict, stream: np.random.Generator, max_batch: int) -> list[np.random.Generator]:
    """The generators of a `start`: one per seed in `seeds`, or `count` times the session's `stream`."""
    seeds, count = message.get("seeds"), message.get("count")
    if (seeds is None) == (count is None):
        raise InvalidArgument("start needs exactly one of 'count' and 'seeds'")
    if seeds is not None:
        return seeded_generators(seeds, None, max_batch)
    if type(count) is not int or count < 0:
        raise InvalidArgument("start.count must be a non-negative integer")
    return [stream] * check_batch(count, max_batch)


def sample_generators(seeds, count: int, stream: np.random.Generator, max_batch: int) -> list[np.random.Generator]:
    """The generators of a `sample` of `count` items: one per seed, or the session's `stream` for each."""
    if seeds is not None:
        return seeded_generators(seeds, count, max_batch)
    return [stream] * check_batch(count, max_batch)

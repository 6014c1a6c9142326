"""seeded generative -> generative (SPEC.md 6, "The server's own randomness" and "Seeds").

A session at generative or below never chooses the simulator's randomness: the server draws it
from the session's own training stream. A seeded call gives each item its own generator,
`default_rng(seed)`; `SeededGenerators` hands out generators in exactly that state without
building one per item for seeds seen before (PEGASUS asks for the same scenarios' seeds again and
again, and numpy takes about ten times longer to build a generator than to rewind one).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from rlbench.protocol.errors import InvalidArgument, LimitExceeded

TRAINING_STREAM_LABEL = b"rlbench training"
"""Appended to secret and session id to key a session's own training stream."""
REMEMBERED_SEEDS = 65536
"""Seeds the server keeps track of (about 10 MB); past that it forgets them all."""
POOLED_GENERATORS = 1024
"""Generators a session keeps from call to call for the items of its seeded calls."""
_seen: set[int] = set()
"""Seeds asked for once: a seed asked for again has its first state remembered."""
_first_states: dict[int, Mapping[str, Any]] = {}
"""seed -> `default_rng(seed).bit_generator.state`: a function of the seed alone, shared by sessions."""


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


class SeededGenerators:
    """A session's generators for seeded items: item i of a call gets a generator in the state of
    `default_rng(seeds[i])`, bit for bit. For a seed asked for before, the generator item i had in an
    earlier call is rewound to the seed's remembered first state instead of a new one being built.

    The generators of one call are distinct objects; a call's generators may be handed out again by
    the session's next call, so a problem must not keep them (GenerativeProblem's contract).
    """

    def __init__(self):
        self._pool: dict[int, np.random.Generator] = {}
        """Item index -> the generator it had last (for the first POOLED_GENERATORS items)."""

    def __call__(self, seeds: list[int]) -> list[np.random.Generator]:
        generators = []
        for index, seed in enumerate(seeds):
            state, pooled = _first_states.get(seed), self._pool.get(index)
            if state is not None and pooled is not None:
                pooled.bit_generator.state = state
                generators.append(pooled)
                continue
            generator = np.random.default_rng(seed)
            if state is None:
                _asked_for(seed, generator)
            if index < POOLED_GENERATORS:
                self._pool[index] = generator
            generators.append(generator)
        return generators


def _asked_for(seed: int, generator: np.random.Generator) -> None:
    """Note a seed whose state is not remembered, with its freshly built generator."""
    if len(_seen) + len(_first_states) >= REMEMBERED_SEEDS:
        _seen.clear()
        _first_states.clear()
    if seed in _seen:  # the second time: reading the state is worth it now
        _first_states[seed] = generator.bit_generator.state
    else:
        _seen.add(seed)


def seeded_generators(seeds, count: int | None, max_batch: int, make: SeededGenerators) -> list[np.random.Generator]:
    """One generator per seed, in the state of `default_rng(seed)`, made by `make`; InvalidArgument
    unless `seeds` holds `count` (if given) unsigned 64-bit integers, as a list or a 1-d integer array."""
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
    return make(seeds.tolist())


def start_generators(
    message: dict, stream: np.random.Generator, max_batch: int, make: SeededGenerators
) -> list[np.random.Generator]:
    """The generators of a `start`: one per seed in `seeds`, or `count` times the session's `stream`."""
    seeds, count = message.get("seeds"), message.get("count")
    if (seeds is None) == (count is None):
        raise InvalidArgument("start needs exactly one of 'count' and 'seeds'")
    if seeds is not None:
        return seeded_generators(seeds, None, max_batch, make)
    if type(count) is not int or count < 0:
        raise InvalidArgument("start.count must be a non-negative integer")
    return [stream] * check_batch(count, max_batch)


def sample_generators(
    seeds, count: int, stream: np.random.Generator, max_batch: int, make: SeededGenerators
) -> list[np.random.Generator]:
    """The generators of a `sample` of `count` items: one per seed, or the session's `stream` for each."""
    if seeds is not None:
        return seeded_generators(seeds, count, max_batch, make)
    return [stream] * check_batch(count, max_batch)

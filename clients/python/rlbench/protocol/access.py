"""The five access models of thesis section 2.1, richest first (SPEC.md, "Access models").

A session at one model may make the calls of that model and of every model below it: each
lower model can be simulated from a higher one, so allowing them reveals nothing new.
"""

from __future__ import annotations

import functools

ACCESS_MODELS = ("explicit", "seeded-generative", "generative", "reset", "trace")
"""Wire names of the access models, from most to least information."""
_RANKS = {model: position for position, model in enumerate(ACCESS_MODELS)}


def rank(model: str) -> int:
    """0 for explicit ... 4 for trace; raises ValueError for an unknown name."""
    if model not in _RANKS:
        raise ValueError(f"unknown access model {model!r}")
    return _RANKS[model]


@functools.cache  # asked on every call a session makes
def includes(session_model: str, needed_model: str) -> bool:
    """True when a session at `session_model` may make a call that needs `needed_model`."""
    return rank(session_model) <= rank(needed_model)


def derivable_from(richest: str) -> tuple[str, ...]:
    """Every model the server can offer for a problem written at `richest`."""
    return ACCESS_MODELS[rank(richest) :]

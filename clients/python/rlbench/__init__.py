"""rlbench: the Python client of the rlbench protocol (protocol/SPEC.md).

It depends on msgpack and numpy only. Agents use `connect()` (inside `rlbench run`) or
`spawn()` (to start a problem server themselves).
"""

import importlib.metadata

from rlbench.access import ACCESS_MODELS
from rlbench.client import (
    Factored,
    Session,
    Step,
    StepBatch,
    Tables,
    Transition,
    TransitionBatch,
    connect,
    parse_address,
    spawn,
)
from rlbench.errors import *  # noqa: F401,F403 - the typed exceptions are part of the API
from rlbench.errors import ErrorCode, RlbenchError
from rlbench.spaces import Box, Discrete, MultiBinary, MultiDiscrete
from rlbench.wire import PROTOCOL_VERSIONS

__version__ = importlib.metadata.version("rlbench")

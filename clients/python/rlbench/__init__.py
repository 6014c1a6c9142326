"""rlbench: the Python client of the rlbench protocol (protocol/SPEC.md).

It depends on msgpack and numpy only. Agents use `connect()` (inside `rlbench run`) or
`spawn()` (to start a problem server themselves).
"""

import importlib.metadata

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
from rlbench.protocol.access import ACCESS_MODELS
from rlbench.protocol.errors import (
    AccessDenied,
    AccessUnavailable,
    BudgetExhausted,
    ConnectionClosed,
    ErrorCode,
    FrameTooLarge,
    InternalError,
    InvalidArgument,
    LimitExceeded,
    MalformedMessage,
    OutOfRange,
    OutOfSequence,
    ProtocolMismatch,
    RlbenchError,
    ServerClosing,
    TimedOut,
    TruncatedFrame,
    Unauthorized,
    UnknownMessage,
)
from rlbench.protocol.spaces import Box, Dict, Discrete, MultiBinary, MultiDiscrete, Tuple
from rlbench.protocol.wire import PROTOCOL_VERSIONS

__version__ = importlib.metadata.version("rlbench")

__all__ = [
    "ACCESS_MODELS",
    "PROTOCOL_VERSIONS",
    "AccessDenied",
    "AccessUnavailable",
    "Box",
    "BudgetExhausted",
    "ConnectionClosed",
    "Dict",
    "Discrete",
    "ErrorCode",
    "Factored",
    "FrameTooLarge",
    "InternalError",
    "InvalidArgument",
    "LimitExceeded",
    "MalformedMessage",
    "MultiBinary",
    "MultiDiscrete",
    "OutOfRange",
    "OutOfSequence",
    "ProtocolMismatch",
    "RlbenchError",
    "ServerClosing",
    "Session",
    "Step",
    "StepBatch",
    "Tables",
    "TimedOut",
    "Transition",
    "TransitionBatch",
    "TruncatedFrame",
    "Tuple",
    "Unauthorized",
    "UnknownMessage",
    "connect",
    "parse_address",
    "spawn",
]

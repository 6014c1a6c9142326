"""Typed errors of rlbench protocol v1 (SPEC.md, "Errors").

Every error the server sends carries one of the codes below. The client raises the
matching exception class, so agents can catch exactly what they expect::

    try:
        session.sample(state, action)
    except rlbench.BudgetExhausted:
        ...

A fatal error ends the session: the server closes it after sending the error.
"""

from __future__ import annotations

import enum


class ErrorCode(str, enum.Enum):
    """The `code` field of an `error` message (SPEC.md, "Error codes")."""

    MALFORMED_MESSAGE = "malformed_message"
    FRAME_TOO_LARGE = "frame_too_large"
    UNKNOWN_MESSAGE = "unknown_message"
    INVALID_ARGUMENT = "invalid_argument"
    OUT_OF_RANGE = "out_of_range"
    PROTOCOL_MISMATCH = "protocol_mismatch"
    ACCESS_UNAVAILABLE = "access_unavailable"
    ACCESS_DENIED = "access_denied"
    BUDGET_EXHAUSTED = "budget_exhausted"
    OUT_OF_SEQUENCE = "out_of_sequence"
    LIMIT_EXCEEDED = "limit_exceeded"
    INTERNAL_ERROR = "internal_error"
    SERVER_CLOSING = "server_closing"
    UNAUTHORIZED = "unauthorized"  # reported by clients: a refused peer never reaches a session


FATAL_CODES = frozenset(
    {ErrorCode.FRAME_TOO_LARGE, ErrorCode.PROTOCOL_MISMATCH, ErrorCode.ACCESS_UNAVAILABLE, ErrorCode.SERVER_CLOSING}
)


class RlbenchError(Exception):
    """Base class of every rlbench error; `code` is None for client-side failures."""

    code: ErrorCode | None = None

    def __init__(self, message: str, *, fatal: bool | None = None):
        super().__init__(message)
        self.message = message
        self.fatal = (self.code in FATAL_CODES) if fatal is None else fatal


class ConnectionClosed(RlbenchError):
    """The peer closed the connection, or vanished, before answering."""

    def __init__(self, message: str):
        super().__init__(message, fatal=True)


class TruncatedFrame(ConnectionClosed):
    """The stream ended in the middle of a frame."""


class TimedOut(ConnectionClosed):
    """No reply came within the client's deadline; the session is given up."""


class Unauthorized(ConnectionClosed):
    """The transport refused this client: wrong or missing CURVE keys (SPEC.md 2.3, "Authentication")."""

    code = ErrorCode.UNAUTHORIZED


class MalformedMessage(RlbenchError):
    """A frame did not hold a msgpack map with a string `type` field."""

    code = ErrorCode.MALFORMED_MESSAGE


class FrameTooLarge(RlbenchError):
    """A length prefix announced more than the maximum frame size."""

    code = ErrorCode.FRAME_TOO_LARGE


class UnknownMessage(RlbenchError):
    """The message `type` is not one this protocol version defines."""

    code = ErrorCode.UNKNOWN_MESSAGE


class InvalidArgument(RlbenchError):
    """A field is missing, of the wrong type, or of the wrong shape."""

    code = ErrorCode.INVALID_ARGUMENT


class OutOfRange(RlbenchError):
    """An action, state or observation lies outside its declared space."""

    code = ErrorCode.OUT_OF_RANGE


class ProtocolMismatch(RlbenchError):
    """Client and server share no protocol version."""

    code = ErrorCode.PROTOCOL_MISMATCH


class AccessUnavailable(RlbenchError):
    """The problem, or this server, does not offer the requested access model."""

    code = ErrorCode.ACCESS_UNAVAILABLE


class AccessDenied(RlbenchError):
    """The call needs more information than the session's access model allows."""

    code = ErrorCode.ACCESS_DENIED


class BudgetExhausted(RlbenchError):
    """The call would take the session past its sample budget; nothing was done."""

    code = ErrorCode.BUDGET_EXHAUSTED


class OutOfSequence(RlbenchError):
    """The call is valid but not now (e.g. `step` before `reset`, `act` outside evaluation)."""

    code = ErrorCode.OUT_OF_SEQUENCE


class LimitExceeded(RlbenchError):
    """A batch or other request is larger than the server's announced limit."""

    code = ErrorCode.LIMIT_EXCEEDED


class InternalError(RlbenchError):
    """The problem raised an exception; the session's state is unchanged."""

    code = ErrorCode.INTERNAL_ERROR


class ServerClosing(RlbenchError):
    """The server is shutting down."""

    code = ErrorCode.SERVER_CLOSING


ERROR_CLASSES: dict[ErrorCode, type[RlbenchError]] = {
    cls.code: cls
    for cls in (
        MalformedMessage,
        FrameTooLarge,
        UnknownMessage,
        InvalidArgument,
        OutOfRange,
        ProtocolMismatch,
        AccessUnavailable,
        AccessDenied,
        BudgetExhausted,
        OutOfSequence,
        LimitExceeded,
        InternalError,
        ServerClosing,
    )
}


def error_from_wire(message: dict) -> RlbenchError:
    """Build the exception for a received `error` message; unknown codes map to the base class."""
    text = str(message.get("message", ""))
    fatal = bool(message.get("fatal", False))
    try:
        cls = ERROR_CLASSES[ErrorCode(message.get("code"))]
    except ValueError:
        return RlbenchError(f"{message.get('code')}: {text}", fatal=fatal)
    return cls(text, fatal=fatal)

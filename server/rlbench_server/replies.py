"""What every reply obeys (SPEC.md 3.1, 7.9, 8): the request's `id` copied back, error replies
of bounded size, and no reply larger than the server's max_reply."""

from __future__ import annotations

from typing import Any

from rlbench.protocol.errors import InvalidArgument, LimitExceeded, MalformedMessage, RlbenchError
from rlbench.protocol.wire import decode, encode

MAX_ID_BYTES = 256
"""Largest encoded `{"id": id}` a request may carry, so that echoing it never swells a reply past max_reply."""
MAX_MESSAGE_BYTES = 512
"""Error messages are cut to this many bytes: they may quote what the client sent."""
MAX_TYPE_BYTES = 64
"""An error's `in_reply_to` quotes at most this many bytes of the request's type."""

NO_ID: Any = object()
"""The request carried no `id`, so its reply has none either."""


def with_id(reply: dict, request_id: Any) -> dict:
    """The reply with the request's `id` copied in, directly after `type` (SPEC.md 3.1); NO_ID adds none."""
    if request_id is NO_ID:
        return reply
    return {"type": reply["type"], "id": request_id, **reply}  # a key keeps its first place when reassigned


def id_fits(request_id: Any) -> bool:
    """Whether an `id` may be copied into a reply (integers always; anything else up to MAX_ID_BYTES)."""
    return request_id is NO_ID or type(request_id) is int or len(encode({"id": request_id})) <= MAX_ID_BYTES


def checked_id(request_id: Any) -> Any:
    """The request's `id`; InvalidArgument if it is too large to copy back."""
    if not id_fits(request_id):
        raise InvalidArgument(f"an id may take at most {MAX_ID_BYTES - 4} bytes; use an integer")
    return request_id


def encoded_within(reply: dict, max_reply: int) -> bytes:
    """The reply's encoding; LimitExceeded if it would be larger than `max_reply`."""
    encoded = encode(reply)
    if len(encoded) > max_reply:
        raise LimitExceeded(
            f"the {reply['type']} would be {len(encoded)} bytes, above this server's "
            f"max_reply of {max_reply}: ask for fewer items at a time"
        )
    return encoded


def error_reply(error: RlbenchError, in_reply_to: Any) -> dict:
    """The `error` message for an exception (SPEC.md 7.9); every error a server sends has a code."""
    assert error.code is not None, f"{type(error).__name__} is a client-side error"
    return {
        "type": "error",
        "code": error.code.value,
        "message": _cut(error.message, MAX_MESSAGE_BYTES),
        "fatal": bool(error.fatal),
        "in_reply_to": _cut(in_reply_to, MAX_TYPE_BYTES) if isinstance(in_reply_to, str) else None,
    }


def refuse(body: bytes, error: RlbenchError) -> bytes:
    """The encoded error refusing a request no session answers (SPEC.md 7.9: its `id` and type if readable)."""
    try:
        message = decode(body, bounded=True)
    except MalformedMessage as malformed:
        return encode(error_reply(malformed, None))
    request_id = message.get("id", NO_ID)
    return encode(with_id(error_reply(error, message["type"]), request_id if id_fits(request_id) else NO_ID))


def required(message: dict, name: str) -> Any:
    """A request's field; InvalidArgument naming it when it is missing."""
    if name not in message:
        raise InvalidArgument(f"'{message['type']}' needs the field '{name}'")
    return message[name]


def _cut(text: str, size: int) -> str:
    """`text` cut to its first `size` bytes of UTF-8 (whole characters only)."""
    encoded = text.encode()
    return text if len(encoded) <= size else encoded[:size].decode(errors="ignore")

"""Serving one session over a byte stream (SPEC.md, "Framing over byte streams").

The loop reads a frame, decodes it, lets the session answer and writes the reply. Bad
bytes never escape it: a frame that is not msgpack gets `malformed_message` and the
session goes on; an oversized length prefix gets a fatal `frame_too_large`; a stream that
ends (cleanly or mid-frame) ends the session quietly.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Callable

from rlbench.protocol.errors import ConnectionClosed, FrameTooLarge, TruncatedFrame
from rlbench.protocol.wire import Transport, encode
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.replies import error_reply
from rlbench_server.session import Session

log = logging.getLogger("rlbench.server")


def serve_stream(
    hosted: Hosted, config: SessionConfig, transport: Transport, on_record: Callable[[dict], None] | None = None
) -> Session:
    """Run one session to its end; hand its result record to `on_record` when it has one.

    The record passed on adds `eval_secret`: this secret served this session alone, which is
    over, so it has nothing left to hide (SPEC.md 10, "Revealing the secret").
    """
    session = Session(hosted, config)
    while not session.closed:
        try:
            body = transport.recv()
        except FrameTooLarge as error:
            _send(transport, encode(error_reply(error, None)))
            log.warning("closing session: %s", error)
            break
        except TruncatedFrame as error:
            log.warning("client went away: %s", error)
            break
        if body is None:
            log.info("client closed the stream")
            break
        reply = session.respond(body)
        if session.record is not None and on_record is not None:
            on_record({**session.record, "eval_secret": config.eval_secret.hex()})
            on_record = None
        if not _send(transport, reply):
            break
    transport.close()
    return session


def _send(transport: Transport, body: bytes) -> bool:
    """Send an encoded reply; False if the peer left."""
    try:
        transport.send(body)
    except ConnectionClosed as error:
        log.warning("client went away: %s", error)
        return False
    return True


def send_record(record: dict, fd: int) -> None:
    """Write the result record as JSON to the descriptor `fd` (a pipe to the runner), then close it."""
    try:
        with os.fdopen(fd, "w") as stream:
            json.dump(record, stream)
    except OSError as error:  # the runner is gone: nobody is left to trust the record
        log.warning("cannot send the result record: %s", error)


def write_record(record: dict, path: str) -> None:
    """Write the result record as JSON, atomically (a reader never sees half a file)."""
    directory = os.path.dirname(os.path.abspath(path))
    with tempfile.NamedTemporaryFile("w", dir=directory, delete=False, suffix=".tmp") as handle:
        json.dump(record, handle, indent=2)
        handle.write("\n")
    os.replace(handle.name, path)

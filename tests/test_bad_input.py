"""The server survives bad input: raw bytes to a real `python -m rlbench_server serve` process.

Nothing here goes through the rlbench client. `RawServer` owns a server subprocess with
stdin/stdout pipes (stderr goes to a temporary file) and speaks frames by hand, so every
test can send exactly the bytes it wants. Every read has a hard timeout (select on the
pipe), so a hanging server fails the test instead of hanging the suite, and every test
ends by checking that the server exited with code 0 and wrote no Python traceback.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rlbench.protocol import wire
from rlbench.protocol.access import ACCESS_MODELS
from rlbench.protocol.errors import FATAL_CODES, ErrorCode, MalformedMessage
from rlbench_server.testing import serve_command

TWO_STATE = "kakade-two-state-v1"
MOUNTAIN_CAR = "mountain-car-v1"

REPLY_TIMEOUT = 10.0
"""Seconds a single reply may take; generous, but bounded."""
EXIT_TIMEOUT = 10.0
"""Seconds the server may take to exit once its session has ended."""

ERROR_CODES = {code.value for code in ErrorCode}
FATAL = {code.value for code in FATAL_CODES}

NORMAL_REPLIES = {
    "hello": {"welcome"},
    "ping": {"pong"},
    "close": {"close_reply"},
    "tables": {"tables_reply"},
    "start": {"start_reply"},
    "sample": {"sample_reply"},
    "reset": {"reset_reply"},
    "step": {"step_reply"},
    "evaluate": {"observe", "result"},
    "act": {"observe", "result"},
}
"""The normal reply (or replies) of each request type of protocol v1."""

REQUEST_TYPES = tuple(NORMAL_REPLIES)


# ---- the raw server -----------------------------------------------------------------------


class ServerHung(AssertionError):
    """The server did not answer (or exit) within the hard timeout."""


class RawServer:
    """A `serve` subprocess spoken to in raw frames."""

    def __init__(self, problem: str, *options: str):
        self.problem = problem
        self.command = serve_command(problem, *options)
        self._stderr = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, bufsize=0
        )
        os.set_blocking(self.proc.stdin.fileno(), False)
        self._buffer = bytearray()
        self.checked = False
        """Set once a test has checked the exit code and stderr itself."""

    # -- sending --

    def send_bytes(self, data: bytes, timeout: float = REPLY_TIMEOUT) -> None:
        """Write all of `data` to the server's stdin, failing (not hanging) if it stops reading."""
        fd = self.proc.stdin.fileno()
        view = memoryview(data)
        deadline = time.monotonic() + timeout
        while view:
            try:
                written = os.write(fd, view)
            except BlockingIOError:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise ServerHung(f"the server stopped reading its stdin ({len(view)} bytes unsent)") from None
                select.select([], [fd], [], min(remaining, 0.5))
                continue
            view = view[written:]

    def send_frame(self, body: bytes) -> None:
        self.send_bytes(wire.frame(body))

    def send_message(self, message) -> None:
        """Encode any msgpack-able value (normally a dict) with the wire encoder and frame it."""
        self.send_frame(wire.encode(message))

    def close_stdin(self) -> None:
        if not self.proc.stdin.closed:
            self.proc.stdin.close()

    def close_stdout(self) -> None:
        if not self.proc.stdout.closed:
            self.proc.stdout.close()

    # -- receiving --

    def _fill(self, count: int, deadline: float) -> bool:
        """Buffer at least `count` bytes; False at end of stream."""
        fd = self.proc.stdout.fileno()
        while len(self._buffer) < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ServerHung(f"no complete reply within the timeout ({len(self._buffer)} bytes buffered)")
            ready, _, _ = select.select([fd], [], [], min(remaining, 0.5))
            if not ready:
                continue
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return False
            self._buffer += chunk
        return True

    def recv_frame(self, timeout: float = REPLY_TIMEOUT) -> bytes | None:
        """One frame body, or None when the server closed its stdout cleanly between frames."""
        deadline = time.monotonic() + timeout
        if not self._fill(4, deadline):
            if self._buffer:
                raise AssertionError(f"the server closed its stdout inside a frame header: {bytes(self._buffer)!r}")
            return None
        (length,) = wire.FRAME_HEADER.unpack(self._buffer[:4])
        assert length <= wire.MAX_FRAME_BYTES, f"the server sent a frame of {length} bytes"
        if not self._fill(4 + length, deadline):
            raise AssertionError("the server closed its stdout inside a frame body")
        body = bytes(self._buffer[4 : 4 + length])
        del self._buffer[: 4 + length]
        return body

    def recv_message(self, timeout: float = REPLY_TIMEOUT) -> dict | None:
        """One decoded reply (a map with a string `type`), or None at a clean end of stream."""
        body = self.recv_frame(timeout)
        if body is None:
            return None
        try:
            return wire.decode(body)
        except MalformedMessage as error:
            raise AssertionError(f"the server sent a malformed message: {error}: {body[:200]!r}") from None

    def call(self, message, timeout: float = REPLY_TIMEOUT) -> dict:
        self.send_message(message)
        reply = self.recv_message(timeout)
        assert reply is not None, f"the server closed the stream instead of answering {_short(message)}"
        return reply

    def expect_eof(self, timeout: float = REPLY_TIMEOUT) -> None:
        """The server closes its stdout without sending anything more."""
        reply = self.recv_message(timeout)
        assert reply is None, f"expected the server to close its stdout, got {reply}"

    # -- lifetime --

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_exit(self, timeout: float = EXIT_TIMEOUT) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise ServerHung(f"the server did not exit within {timeout} s") from None

    def kill(self) -> None:
        if self.alive():
            self.proc.kill()
            self.proc.wait(EXIT_TIMEOUT)

    def stderr(self) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read().decode("utf-8", "replace")

    def assert_no_traceback(self) -> None:
        self.checked = True
        text = self.stderr()
        assert "Traceback" not in text, f"the server logged a traceback:\n{text}"

    def finish(self, timeout: float = EXIT_TIMEOUT) -> None:
        """End the test: close stdin, expect exit code 0 and a stderr without traceback."""
        self.checked = True
        self.close_stdin()
        code = self.wait_exit(timeout)
        assert code == 0, f"the server exited with code {code}; stderr:\n{self.stderr()}"
        self.assert_no_traceback()

    def cleanup(self) -> None:
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            self.proc.wait(2.0)
        except subprocess.TimeoutExpired:
            pass
        self.kill()
        self._stderr.close()


def _short(value, limit: int = 300) -> str:
    try:
        text = repr(value)
    except RecursionError:
        return "<nested too deep to print>"
    return text if len(text) <= limit else text[:limit] + "..."


@pytest.fixture
def raw():
    """raw(problem, *server_options) -> a started RawServer, cleaned up after the test.

    A test that does not call `finish()` (or `assert_no_traceback()`) itself still gets its
    server's stderr checked for a traceback here.
    """
    servers: list[RawServer] = []

    def _start(problem: str = TWO_STATE, *options: str) -> RawServer:
        server = RawServer(problem, *options)
        servers.append(server)
        return server

    yield _start
    leftovers = []
    for server in servers:
        if not server.checked:
            server.close_stdin()
            try:
                server.proc.wait(EXIT_TIMEOUT)
            except subprocess.TimeoutExpired:
                pass
            leftovers.append(server.stderr())
        server.cleanup()
    for text in leftovers:
        assert "Traceback" not in text, f"a server logged a traceback:\n{text}"


# ---- protocol helpers -------------------------------------------------------------------------


def hello(access: str, **fields) -> dict:
    return {"type": "hello", "protocol": [1], "access": access, **fields}


def open_session(raw, problem: str, access: str, *options: str, **fields) -> RawServer:
    server = raw(problem, *options)
    reply = server.call(hello(access, **fields))
    assert reply["type"] == "welcome", reply
    assert reply["access"] == access
    return server


def assert_pong(server: RawServer, context="") -> None:
    reply = server.call({"type": "ping", "id": 424242})
    assert reply == {"type": "pong", "id": 424242}, f"{context}: ping got {reply}"


def assert_error(reply: dict, code: str, fatal: bool, context="") -> None:
    assert reply.get("type") == "error", f"{context}: expected a {code} error, got {_short(reply)}"
    assert reply.get("code") == code, f"{context}: expected {code}, got {reply.get('code')}: {reply.get('message')}"
    assert reply.get("fatal") is fatal, f"{context}: {code} should have fatal={fatal}: {reply}"
    assert isinstance(reply.get("message"), str) and reply["message"], f"{context}: error without a message"


def expect_nonfatal(server: RawServer, message, code: str) -> dict:
    """Send `message`, expect a non-fatal `code` error, then check the session goes on (ping -> pong)."""
    reply = server.call(message)
    assert_error(reply, code, False, context=_short(message))
    if isinstance(message, dict) and isinstance(message.get("type"), str):  # quoted up to 64 bytes
        assert reply.get("in_reply_to") == message["type"].encode()[:64].decode(errors="ignore"), reply
    assert_pong(server, context=f"after {_short(message)}")
    return reply


def expect_fatal(server: RawServer, message, code: str) -> dict:
    """Send `message`, expect a fatal `code` error, then the server closes its stdout and exits 0."""
    reply = server.call(message)
    assert_error(reply, code, True, context=_short(message))
    server.expect_eof()
    exit_code = server.wait_exit()
    assert exit_code == 0, f"exit code {exit_code}; stderr:\n{server.stderr()}"
    server.assert_no_traceback()
    return reply


def ndarray_ext(
    code: int, ndim: int, shape=(), data: bytes = b"", reserved: bytes = b"\0\0", pad: bool = True
) -> msgpack.ExtType:
    """A hand-built ndarray extension payload (possibly inconsistent, on purpose)."""
    header = bytes([code, ndim]) + reserved + b"".join(int(n).to_bytes(4, "little") for n in shape)
    if pad:
        header += b"\0" * (-len(header) % 8)
    return msgpack.ExtType(wire.NDARRAY_EXT, header + data)


def packb(value) -> bytes:
    return msgpack.packb(value, use_bin_type=True)


# ---- framing ------------------------------------------------------------------------------------


INVALID_VECTORS = json.loads(
    (Path(__file__).resolve().parents[1] / "protocol" / "vectors" / "invalid.json").read_text()
)["vectors"]
INVALID_BODIES = [v for v in INVALID_VECTORS if v["input"] == "body"]
INVALID_STREAMS = [v for v in INVALID_VECTORS if v["input"] == "stream"]


@pytest.mark.parametrize("vector", INVALID_STREAMS, ids=[v["name"] for v in INVALID_STREAMS])
def test_invalid_stream_vectors(raw, vector):
    """protocol/vectors/invalid.json streams, as raw bytes to a real server (SPEC.md 2.1)."""
    assert vector["error"] in {"frame_too_large", "truncated"}, vector
    server = raw(TWO_STATE)
    server.send_bytes(bytes.fromhex(vector["hex"]))
    if vector["error"] == "truncated":
        server.close_stdin()
    for body in vector["frames"]:  # the frames before the error are answered normally
        request = wire.decode(bytes.fromhex(body))
        reply = server.recv_message()
        assert reply is not None and reply["type"] in NORMAL_REPLIES[request["type"]], (request, reply)
    if vector["error"] == "frame_too_large":
        reply = server.recv_message()
        assert reply is not None, "the server closed the stream without an error"
        assert_error(reply, ErrorCode.FRAME_TOO_LARGE.value, True)
        assert reply.get("in_reply_to") is None and "id" not in reply, reply
    # Either way the server closes its side (for frame_too_large although our stdin is still open).
    server.expect_eof()
    assert server.wait_exit() == 0, server.stderr()
    server.assert_no_traceback()


TRUNCATED = {
    "empty": b"",
    "100-announced-10-sent": wire.FRAME_HEADER.pack(100) + b"0123456789",
    "5-announced-2-sent": wire.FRAME_HEADER.pack(5) + b"\x81\xa4",
    "3-byte-header": b"\x00\x00\x00",
}


@pytest.mark.parametrize(
    "after_hello, data",
    [
        (False, TRUNCATED["empty"]),
        (False, TRUNCATED["100-announced-10-sent"]),
        (True, TRUNCATED["5-announced-2-sent"]),
        (True, TRUNCATED["3-byte-header"]),
    ],
    ids=["fresh-empty", "fresh-100-announced-10-sent", "mid-session-5-announced-2-sent", "mid-session-3-byte-header"],
)
def test_truncated_frame_then_eof_exits_cleanly(raw, data, after_hello):
    server = open_session(raw, TWO_STATE, "reset") if after_hello else raw(TWO_STATE)
    server.send_bytes(data)
    server.close_stdin()
    server.expect_eof()
    server.finish()


def test_oversized_length_prefix_mid_session_is_fatal(raw):
    server = open_session(raw, MOUNTAIN_CAR, "generative")
    server.send_bytes(wire.FRAME_HEADER.pack(wire.MAX_FRAME_BYTES + 1))
    reply = server.recv_message()
    assert reply is not None, "the server closed the stream without an error"
    assert_error(reply, ErrorCode.FRAME_TOO_LARGE.value, True)
    assert reply.get("in_reply_to") is None
    server.expect_eof()  # the server closes its side although our stdin is still open
    assert server.wait_exit() == 0
    server.assert_no_traceback()


def test_length_prefix_at_the_limit_is_accepted(raw):
    """Exactly MAX_FRAME_BYTES is legal: the server waits for the body instead of refusing it."""
    server = raw(TWO_STATE)
    server.send_bytes(wire.FRAME_HEADER.pack(wire.MAX_FRAME_BYTES))
    with pytest.raises(ServerHung):
        server.recv_message(timeout=0.5)
    assert server.alive()
    server.close_stdin()
    server.expect_eof()
    server.finish()


def test_ascii_garbage_header_gets_frame_too_large(raw):
    """ "hell" read as a big-endian length is 1.75e9 bytes: a typed fatal error, then a clean close."""
    server = raw(TWO_STATE)
    server.send_bytes(b"hello world\n")
    reply = server.recv_message()
    assert_error(reply, ErrorCode.FRAME_TOO_LARGE.value, True)
    server.expect_eof()
    assert server.wait_exit() == 0
    server.assert_no_traceback()


@pytest.mark.parametrize(
    "garbage",
    [
        b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n",
        b'{"type": "hello", "protocol": [1], "access": "reset"}\n',
        b"\n",
        b"\x00\x00\x00\n0123456789",
        b"\x00\x00\x00\x05hello\x00\x00\x00\x02hi",
        b"\xff" * 64,
        b"\x00" * 64,
        bytes(range(256)),
    ],
    ids=["http", "json", "newline", "ascii-body", "ascii-bodies", "ff", "zeros", "all-bytes"],
)
def test_garbage_stream_gets_typed_errors_or_a_clean_close(raw, garbage):
    server = raw(TWO_STATE)
    server.send_bytes(garbage)
    server.close_stdin()
    replies = []
    for _ in range(100):  # bounded: the garbage holds at most a few dozen frames
        reply = server.recv_message()
        if reply is None:
            break
        replies.append(reply)
    else:
        pytest.fail(f"the server kept answering: {replies[:5]}")
    for reply in replies:
        assert reply["type"] == "error" and reply["code"] in ERROR_CODES, reply
        assert reply["fatal"] is (reply["code"] in FATAL), reply
    assert all(not r["fatal"] for r in replies[:-1]), f"replies after a fatal error: {replies}"
    server.finish()


# ---- malformed messages ---------------------------------------------------------------------------

MALFORMED_BODIES = {
    "empty-body": b"",
    "reserved-byte-c1": b"\xc1",
    "ascii-text": b"not msgpack at all",
    "truncated-msgpack": b"\x82\xa4type\xa4pi",
    "trailing-bytes": packb({"type": "ping"}) + b"\x00",
    "two-messages-in-one-frame": packb({"type": "ping"}) * 2,
    "array": packb(["ping"]),
    "array-of-maps": packb([{"type": "ping"}]),
    "int": packb(7),
    "nil": packb(None),
    "string": packb("ping"),
    "bin": packb(b"ping"),
    "map-without-type": packb({"protocol": [1], "access": "reset"}),
    "empty-map": packb({}),
    "type-int": packb({"type": 5}),
    "type-nil": packb({"type": None}),
    "type-bin": packb({"type": b"ping"}),
    "type-list": packb({"type": ["ping"]}),
    "type-map": packb({"type": {"ping": 1}}),
    "int-map-key": packb({"type": "ping", 1: 2}),
    "nested-int-map-key": packb({"type": "ping", "x": {1: 2}}),
    "invalid-utf8-str": b"\x81\xa4type\xa4\xff\xfe\xfd\xfc",
    "ext-empty": packb({"type": "ping", "x": msgpack.ExtType(1, b"")}),
    "ext-3-bytes": packb({"type": "ping", "x": msgpack.ExtType(1, b"\x0b\x00\x00")}),
    "ext-unknown-dtype": packb({"type": "ping", "x": ndarray_ext(99, 1, (1,), b"\0" * 8)}),
    "ext-dtype-zero": packb({"type": "ping", "x": ndarray_ext(0, 1, (1,), b"\0" * 8)}),
    "ext-ndim-33": packb({"type": "ping", "x": ndarray_ext(11, 33, (1,) * 33, b"\0" * 8)}),
    "ext-reserved-set": packb({"type": "ping", "x": ndarray_ext(11, 1, (1,), b"\0" * 8, reserved=b"\x01\x00")}),
    "ext-shape-cut": packb({"type": "ping", "x": ndarray_ext(11, 2, (1,), pad=False)}),
    "ext-too-little-data": packb({"type": "ping", "x": ndarray_ext(11, 1, (2,), b"\0" * 8)}),
    "ext-too-much-data": packb({"type": "ping", "x": ndarray_ext(11, 1, (1,), b"\0" * 16)}),
    "ext-unpadded-shape": packb({"type": "ping", "x": ndarray_ext(8, 2, (1, 1), b"\0" * 8, pad=False)}),
    "ext-huge-shape": packb({"type": "ping", "x": ndarray_ext(3, 2, (2**32 - 1, 2**32 - 1), b"")}),
    "ext-shape-wraps-to-zero": packb({"type": "ping", "x": ndarray_ext(3, 3, (2**31, 2**31, 4), b"")}),
    "ext-as-states": packb({"type": "sample", "states": ndarray_ext(11, 2, (1, 2), b"\0" * 8), "actions": [0]}),
    "duplicate-type-key": b"\x82\xa4type\xa4ping\xa4type\xa4ping",
    "duplicate-nested-key": packb({"type": "ping", "x": None})[:-1] + b"\x82\xa1a\x01\xa1a\x02",
    "bin-key": packb({"type": "ping", b"x": 1}),
    "ext-padding-2d-nonzero": packb(
        {
            "type": "ping",
            "x": msgpack.ExtType(
                1, bytes([3, 2, 0, 0]) + (1).to_bytes(4, "little") * 2 + b"\x00\x00\x00\x01" + b"\x05"
            ),
        }
    ),
    "ext-bool-byte-2": packb({"type": "ping", "x": ndarray_ext(1, 1, (2,), b"\x01\x02")}),
    "malformed-with-id": packb({"type": "ping", "id": 5, "x": ndarray_ext(99, 1, (1,), b"\0" * 8)}),
    "trailing-bytes-with-id": packb({"type": "ping", "id": 6}) + b"\xc0",
    "deep-nesting": b"\x91" * 5000 + b"\xc0",
    "huge-array-header": b"\xdd\xff\xff\xff\xff",
    "huge-str-header": b"\x81\xa4type\xdb\xff\xff\xff\xff",
}


def test_malformed_bodies_get_malformed_message_and_the_session_continues(raw):
    server = raw(TWO_STATE)
    for name, body in MALFORMED_BODIES.items():
        server.send_frame(body)
        reply = server.recv_message()
        assert reply is not None, f"{name}: the server closed the stream"
        assert_error(reply, ErrorCode.MALFORMED_MESSAGE.value, False, context=name)
        assert reply.get("in_reply_to") is None and "id" not in reply, reply
    # The session is still in its handshake: a valid hello then a ping work.
    assert server.call(hello("reset"))["type"] == "welcome"
    assert_pong(server)
    server.finish()


def test_malformed_bodies_mid_session(raw):
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    for name, body in MALFORMED_BODIES.items():
        server.send_frame(body)
        reply = server.recv_message()
        assert reply is not None, f"{name}: the server closed the stream"
        assert_error(reply, ErrorCode.MALFORMED_MESSAGE.value, False, context=name)
        assert_pong(server, context=name)
    reply = server.call({"type": "start", "seeds": [1, 2]})
    assert reply["type"] == "start_reply" and reply["states"].shape == (2, 2)
    server.finish()


def test_invalid_body_vectors(raw):
    """protocol/vectors/invalid.json bodies, each framed and sent to one real server (SPEC.md 2.1)."""
    server = open_session(raw, TWO_STATE, "explicit")
    for vector in INVALID_BODIES:
        assert vector["error"] == "malformed_message", vector
        server.send_frame(bytes.fromhex(vector["hex"]))
        reply = server.recv_message()
        assert reply is not None, f"{vector['name']}: the server closed the stream"
        assert_error(reply, ErrorCode.MALFORMED_MESSAGE.value, False, context=vector["name"])
        assert reply.get("in_reply_to") is None and "id" not in reply, (vector["name"], reply)
        assert_pong(server, context=vector["name"])
    server.finish()


def test_other_extension_types_are_opaque(raw):
    """Ext types other than 1 are accepted as opaque values; in an ndarray field they are invalid_argument."""
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    for code in (-128, -100, -2):  # msgpack.ExtType cannot build negative codes: ext 8 by hand
        server.send_frame(
            b"\x83\xa4type\xa4ping\xa2id\x01\xa1x\xc7\x03" + code.to_bytes(1, "big", signed=True) + b"abc"
        )
        assert server.recv_message() == {"type": "pong", "id": 1}, code
    for code in (0, 2, 5, 127):
        ext = msgpack.ExtType(code, b"abc")
        reply = server.call({"type": "ping", "id": 1, "x": ext, "y": [ext, {"z": ext}]})
        assert reply == {"type": "pong", "id": 1}, (code, reply)
        expect_nonfatal(server, {"type": "sample", "states": ext, "actions": [0]}, ErrorCode.INVALID_ARGUMENT.value)
        expect_nonfatal(
            server, {"type": "sample", "states": [[-0.5, 0.0]], "actions": ext}, ErrorCode.INVALID_ARGUMENT.value
        )
        expect_nonfatal(server, {"type": "start", "seeds": ext}, ErrorCode.INVALID_ARGUMENT.value)
        expect_nonfatal(server, {"type": "sample", "states": [ext], "actions": [0]}, ErrorCode.INVALID_ARGUMENT.value)
    server.finish()


def test_unknown_message_types(raw):
    server = raw(TWO_STATE)
    unknown = [
        "frobnicate",
        "",
        "HELLO",
        "Ping",
        "hello ",
        "welcome",
        "pong",
        "error",
        "sample_reply",
        "result",
        "observe",
        "\x00",
        "h\u00e9llo",
        "x" * 10_000,
    ]
    for kind in unknown:  # before hello
        expect_nonfatal(server, {"type": kind}, ErrorCode.UNKNOWN_MESSAGE.value)
    assert server.call(hello("explicit"))["type"] == "welcome"
    for kind in unknown:  # and after
        expect_nonfatal(server, {"type": kind, "states": [0], "actions": [0]}, ErrorCode.UNKNOWN_MESSAGE.value)
    server.finish()


# ---- sequence and handshake --------------------------------------------------------------------------


def test_calls_before_hello_are_out_of_sequence(raw):
    server = raw(TWO_STATE)
    calls = [
        {"type": "tables"},
        {"type": "start", "count": 1},
        {"type": "start", "seeds": [1]},
        {"type": "sample", "states": [0], "actions": [0]},
        {"type": "reset"},
        {"type": "step", "actions": [0]},
        {"type": "evaluate"},
        {"type": "act", "actions": [0]},
    ]
    for call in calls:
        expect_nonfatal(server, call, ErrorCode.OUT_OF_SEQUENCE.value)
        expect_nonfatal(server, {**call, "garbage": [None, {"x": b""}]}, ErrorCode.OUT_OF_SEQUENCE.value)
    assert server.call(hello("explicit"))["type"] == "welcome"
    assert server.call({"type": "tables"})["type"] == "tables_reply"
    server.finish()


def test_second_hello_is_out_of_sequence(raw):
    server = open_session(raw, TWO_STATE, "reset")
    for second in [
        hello("reset"),
        hello("explicit"),
        hello("trace", instances=4),
        {"type": "hello"},
        {"type": "hello", "protocol": "garbage"},
    ]:
        expect_nonfatal(server, second, ErrorCode.OUT_OF_SEQUENCE.value)
    # The session keeps its first access model: reset works, tables (explicit) is still denied.
    assert server.call({"type": "reset"})["type"] == "reset_reply"
    expect_nonfatal(server, {"type": "tables"}, ErrorCode.ACCESS_DENIED.value)
    server.finish()


@pytest.mark.parametrize("protocol", [[2], [], [0, 2, 99], [2**63]], ids=["2", "none", "0-2-99", "2**63"])
def test_no_common_protocol_version_is_fatal(raw, protocol):
    server = raw(TWO_STATE)
    expect_fatal(server, {"type": "hello", "protocol": protocol, "access": "reset"}, ErrorCode.PROTOCOL_MISMATCH.value)


@pytest.mark.parametrize(
    "problem, options, access",
    [
        (MOUNTAIN_CAR, (), "explicit"),
        (MOUNTAIN_CAR, (), "bogus"),
        (TWO_STATE, (), "Explicit"),
        (TWO_STATE, (), ""),
        (TWO_STATE, ("--access", "reset"), "generative"),
        (TWO_STATE, ("--access", "trace"), "explicit"),
        (MOUNTAIN_CAR, ("--access", "generative"), "seeded-generative"),
    ],
    ids=[
        "mc-explicit",
        "mc-bogus",
        "wrong-case",
        "empty",
        "reset-server-generative",
        "trace-server-explicit",
        "generative-server-seeded",
    ],
)
def test_unofferable_access_model_is_fatal(raw, problem, options, access):
    server = raw(problem, *options)
    expect_fatal(server, hello(access), ErrorCode.ACCESS_UNAVAILABLE.value)


def _check_hello_access_refused(raw, access):
    """SPEC.md 7.1: a `hello.access` that is not a str is a malformed field, not an unknown model."""
    server = raw(MOUNTAIN_CAR)
    expect_nonfatal(server, {"type": "hello", "protocol": [1], "access": access}, ErrorCode.INVALID_ARGUMENT.value)
    server.finish()


@pytest.mark.parametrize(
    "access",
    [None, 3, b"reset", ["reset"], {"access": "reset"}, np.array([3])],
    ids=["nil", "int", "bin", "list", "map", "ndarray-1"],
)
def test_hello_access_of_the_wrong_type_is_refused(raw, access):
    """Not a string: refused as invalid_argument, never internal_error."""
    _check_hello_access_refused(raw, access)


def _nested(depth: int, leaf=None):
    value = leaf
    for _ in range(depth):
        value = [value]
    return value


@pytest.mark.parametrize("access", [np.array([1, 2]), np.zeros((0,))], ids=["two-elements", "empty"])
def test_hello_access_ndarray_is_refused(raw, access):
    _check_hello_access_refused(raw, access)


def test_hello_access_deeply_nested_is_refused(raw):
    _check_hello_access_refused(raw, _nested(1000))


def test_hello_access_nested_moderately_is_refused(raw):
    _check_hello_access_refused(raw, _nested(500))


def test_hello_with_wrong_field_types_is_invalid_argument(raw):
    server = raw(TWO_STATE)
    bad_hellos = [
        {"type": "hello", "access": "reset"},  # protocol missing
        {"type": "hello", "protocol": "1", "access": "reset"},
        {"type": "hello", "protocol": 1, "access": "reset"},
        {"type": "hello", "protocol": None, "access": "reset"},
        {"type": "hello", "protocol": [1.0], "access": "reset"},
        {"type": "hello", "protocol": ["1"], "access": "reset"},
        {"type": "hello", "protocol": [True], "access": "reset"},
        {"type": "hello", "protocol": [1, "2"], "access": "reset"},
        {"type": "hello", "protocol": [[1]], "access": "reset"},
        {"type": "hello", "protocol": {"1": 1}, "access": "reset"},
        {"type": "hello", "protocol": np.array([1]), "access": "reset"},
        hello("reset", instances=0),
        hello("reset", instances=-1),
        hello("reset", instances="2"),
        hello("reset", instances=1.5),
        hello("reset", instances=True),
        hello("reset", instances=[1]),
        hello("reset", client=7),
        hello("reset", client=b"rlbench-c/1"),
        hello("reset", client=["rlbench", 1]),
    ]
    for message in bad_hellos:
        expect_nonfatal(server, message, ErrorCode.INVALID_ARGUMENT.value)
    expect_nonfatal(server, hello("reset", instances=10**6), ErrorCode.LIMIT_EXCEEDED.value)
    expect_nonfatal(server, hello("reset", instances=10**6, client=7), ErrorCode.INVALID_ARGUMENT.value)  # fields first
    assert server.call(hello("reset", instances=2))["instances"] == 2
    server.finish()


def test_a_nil_optional_field_is_an_absent_one(raw):
    """SPEC 3.1: nil stands for "not given" (serde's None, for one); a required field at nil is missing."""
    server = open_session(raw, TWO_STATE, "explicit", instances=None, client=None)
    assert server.call({"type": "start", "id": 1, "count": 2, "seeds": None})["type"] == "start_reply"
    expect_nonfatal(server, {"type": "start", "count": None, "seeds": None}, ErrorCode.INVALID_ARGUMENT.value)
    expect_nonfatal(server, {"type": "sample", "states": [0], "actions": None}, ErrorCode.INVALID_ARGUMENT.value)
    reply = server.call({"type": "reset", "instances": None, "id": None})
    assert reply["type"] == "reset_reply" and reply["instances"].tolist() == [0] and reply["id"] is None
    assert server.call({"type": "ping", "id": None}) == {"type": "pong", "id": None}  # id is copied, nil too
    server.finish()


# ---- arguments ---------------------------------------------------------------------------------


def test_two_state_invalid_arguments(raw):
    server = open_session(raw, TWO_STATE, "explicit")
    bad = [
        {"type": "sample", "actions": [0]},  # states missing
        {"type": "sample", "states": [0]},  # actions missing
        {"type": "sample", "states": [0], "actions": ["a"]},
        {"type": "sample", "states": [0], "actions": [0.5]},
        {"type": "sample", "states": [0], "actions": [1.0]},
        {"type": "sample", "states": [0], "actions": [True]},
        {"type": "sample", "states": [0], "actions": [None]},
        {"type": "sample", "states": [0], "actions": [[0]]},
        {"type": "sample", "states": [0], "actions": [[0, [1]]]},
        {"type": "sample", "states": [0], "actions": [{"x": 1}]},
        {"type": "sample", "states": [0], "actions": [b"\x00"]},
        {"type": "sample", "states": [0], "actions": "0"},
        {"type": "sample", "states": [0], "actions": 0},
        {"type": "sample", "states": [0], "actions": None},
        {"type": "sample", "states": [0], "actions": {"0": 0}},
        {"type": "sample", "states": [0], "actions": _nested(200, 0)},
        {"type": "sample", "states": [0], "actions": np.array([0.0])},
        {"type": "sample", "states": [0], "actions": np.array([True])},
        {"type": "sample", "states": [0], "actions": np.array(0)},
        {"type": "sample", "states": [0], "actions": np.array([[0]])},
        {"type": "sample", "states": [0], "actions": [0, 1]},  # one state, two actions
        {"type": "sample", "states": [0, 1], "actions": [0]},
        {"type": "sample", "states": [[0]], "actions": [0]},
        {"type": "sample", "states": 0, "actions": [0]},
        {"type": "sample", "states": ["0"], "actions": [0]},
        {"type": "sample", "states": [0.0], "actions": [0]},
        {"type": "sample", "states": np.zeros((1, 1), dtype=np.int64), "actions": [0]},
        {"type": "start", "count": -1},
        {"type": "start", "count": 1.5},
        {"type": "start", "count": "3"},
        {"type": "start", "count": True},
        {"type": "start", "count": [1]},
        {"type": "start"},  # neither count nor seeds
        {"type": "start", "seeds": [-1]},
        {"type": "start", "seeds": -1},
        {"type": "start", "seeds": 7},
        {"type": "start", "seeds": "7"},
        {"type": "start", "seeds": [[1]]},
        {"type": "start", "seeds": [None]},
        {"type": "start", "seeds": ["seven"]},
        {"type": "start", "seeds": {"a": 1}},
        {"type": "start", "seeds": np.array([1.5])},
        {"type": "start", "seeds": np.array([-1])},
        {"type": "start", "seeds": np.array([[1]])},
        {"type": "start", "seeds": np.array(1)},
        {"type": "sample", "states": [0], "actions": [0], "seeds": [1, 2]},  # seed count mismatch
        {"type": "sample", "states": [0], "actions": [0], "seeds": [-5]},
        {"type": "sample", "states": [0], "actions": [0], "seeds": "x"},
        {"type": "reset", "instances": ["0"]},
        {"type": "reset", "instances": [0, 0]},
        {"type": "reset", "instances": [0.0]},
        {"type": "reset", "instances": 0},
        {"type": "reset", "instances": [[0]]},
    ]
    for message in bad:
        expect_nonfatal(server, message, ErrorCode.INVALID_ARGUMENT.value)
    reply = server.call({"type": "sample", "states": [0, 1], "actions": [1, 0], "seeds": [3, 4]})
    assert reply["type"] == "sample_reply", reply
    server.finish()


def test_mountain_car_invalid_arguments(raw):
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    bad = [
        {"type": "sample", "states": [0.0, 0.0], "actions": [0]},  # one state, not a batch
        {"type": "sample", "states": [[0.0]], "actions": [0]},
        {"type": "sample", "states": [[0.0, 0.0, 0.0]], "actions": [0]},
        {"type": "sample", "states": [[[0.0, 0.0]]], "actions": [0]},
        {"type": "sample", "states": [[0.0, 0.0], [0.0]], "actions": [0, 0]},  # ragged
        {"type": "sample", "states": [["a", "b"]], "actions": [0]},
        {"type": "sample", "states": [[None, 0.0]], "actions": [0]},
        {"type": "sample", "states": [[True, False]], "actions": [0]},
        {"type": "sample", "states": "states", "actions": [0]},
        {"type": "sample", "states": np.zeros((1, 3)), "actions": [0]},
        {"type": "sample", "states": np.zeros((2,)), "actions": [0]},
        {"type": "sample", "states": np.zeros((1, 2), dtype=bool), "actions": [0]},
        {"type": "sample", "states": np.zeros((1, 2)), "actions": [0, 1]},
        {"type": "sample", "states": np.zeros((1, 2)), "actions": [0.0]},
        {"type": "sample", "states": np.zeros((1, 2)), "actions": np.zeros((1,), dtype=np.float32)},
        {"type": "sample", "states": np.zeros((1, 2)), "actions": [0], "seeds": [1, 2]},
        {"type": "start", "seeds": [-1]},
        {"type": "start", "seeds": np.array([-3, 4])},
        {"type": "start", "seeds": [1, None]},
    ]
    for message in bad:
        expect_nonfatal(server, message, ErrorCode.INVALID_ARGUMENT.value)
    reply = server.call({"type": "sample", "states": np.array([[-0.5, 0.0]]), "actions": [2], "seeds": [9]})
    assert reply["type"] == "sample_reply", reply
    server.finish()


def test_non_integer_seeds_are_invalid_argument(raw):
    """SPEC.md 4: seeds are integers in [0, 2**64); a list is not converted leniently."""
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    for seeds in (
        [1.5],
        [2.0],
        [True],
        [False],
        ["7"],
        [1, 2.0],
        [1, "2"],
        [b"\x01"],
        [float("nan")],
        np.array([True]),
        np.array([1.0]),
    ):
        expect_nonfatal(server, {"type": "start", "seeds": seeds}, ErrorCode.INVALID_ARGUMENT.value)
        expect_nonfatal(
            server,
            {"type": "sample", "states": [[-0.5, 0.0]] * len(seeds), "actions": [1] * len(seeds), "seeds": seeds},
            ErrorCode.INVALID_ARGUMENT.value,
        )
    reply = server.call({"type": "start", "seeds": [0, 2**64 - 1]})
    assert reply["type"] == "start_reply", reply
    server.finish()


@pytest.mark.parametrize("states", [[[False, 0.0]], [[-0.5, True]]], ids=["false-position", "true-velocity"])
def test_nested_booleans_in_a_box_batch_are_invalid_argument(raw, states):
    """SPEC.md 4: a list holding anything but numbers (true, nil, a str, a map) gets invalid_argument."""
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    expect_nonfatal(server, {"type": "sample", "states": states, "actions": [1]}, ErrorCode.INVALID_ARGUMENT.value)
    server.finish()


def test_trace_step_invalid_arguments(raw):
    server = open_session(raw, MOUNTAIN_CAR, "trace", instances=2)
    for actions in ([0], [0, 1, 2], ["0", "1"], [0.0, 1.0], None, [[0], [1]], np.array([[0, 1]])):
        expect_nonfatal(server, {"type": "step", "actions": actions}, ErrorCode.INVALID_ARGUMENT.value)
    expect_nonfatal(server, {"type": "step"}, ErrorCode.INVALID_ARGUMENT.value)
    assert server.call({"type": "step", "actions": [0, 2]})["type"] == "step_reply"
    server.finish()


# ---- ranges -------------------------------------------------------------------------------------


def test_two_state_out_of_range(raw):
    server = open_session(raw, TWO_STATE, "explicit")
    bad = [
        {"type": "sample", "states": [0], "actions": [2]},
        {"type": "sample", "states": [0], "actions": [3]},
        {"type": "sample", "states": [0], "actions": [-1]},
        {"type": "sample", "states": [0], "actions": [2**40]},
        {"type": "sample", "states": [0], "actions": [-(2**40)]},
        {"type": "sample", "states": [0], "actions": [2**63]},
        {"type": "sample", "states": [0], "actions": [-(2**63)]},
        {"type": "sample", "states": [0, 0], "actions": [0, 3]},
        {"type": "sample", "states": [0], "actions": np.array([2**64 - 1], dtype=np.uint64)},
        {"type": "sample", "states": [0], "actions": np.array([-128], dtype=np.int8)},
        {"type": "sample", "states": [5], "actions": [0]},
        {"type": "sample", "states": [2], "actions": [0]},
        {"type": "sample", "states": [-1], "actions": [0]},
        {"type": "sample", "states": [1, 5], "actions": [0, 0]},
        {"type": "sample", "states": [5], "actions": [0], "seeds": [1]},
        {"type": "reset", "instances": [1]},  # one instance: only instance 0 exists
        {"type": "reset", "instances": [-1]},
    ]
    for message in bad:
        expect_nonfatal(server, message, ErrorCode.OUT_OF_RANGE.value)
    assert server.call({"type": "sample", "states": [1], "actions": [1]})["type"] == "sample_reply"
    server.finish()


def test_mountain_car_out_of_range(raw):
    server = open_session(raw, MOUNTAIN_CAR, "seeded-generative")
    nan, inf = math.nan, math.inf
    states = [
        [2.0, 0.0],
        [-1.3, 0.0],
        [0.0, 1.0],
        [0.0, -0.08],
        [nan, 0.0],
        [0.0, nan],
        [inf, 0.0],
        [0.0, -inf],
        [0.5000001, 0.0],
    ]
    for state in states:
        expect_nonfatal(server, {"type": "sample", "states": [state], "actions": [1]}, ErrorCode.OUT_OF_RANGE.value)
        expect_nonfatal(
            server,
            {"type": "sample", "states": np.array([[-0.5, 0.0], state]), "actions": [1, 1]},
            ErrorCode.OUT_OF_RANGE.value,
        )
    expect_nonfatal(
        server,
        {"type": "sample", "states": np.array([[2, 0]], dtype=np.int64), "actions": [0]},
        ErrorCode.OUT_OF_RANGE.value,
    )
    expect_nonfatal(
        server,
        {"type": "sample", "states": np.array([[nan, 0.0]], dtype=np.float32), "actions": [0]},
        ErrorCode.OUT_OF_RANGE.value,
    )
    for action in (3, -1, 2**40):
        expect_nonfatal(
            server, {"type": "sample", "states": [[-0.5, 0.0]], "actions": [action]}, ErrorCode.OUT_OF_RANGE.value
        )
    # The bounds themselves are inside the space.
    reply = server.call({"type": "sample", "states": [[-1.2, -0.07], [0.5, 0.07]], "actions": [0, 2]})
    assert reply["type"] == "sample_reply", reply
    server.finish()


def test_out_of_range_actions_in_step_and_act(raw):
    server = open_session(raw, MOUNTAIN_CAR, "reset", "--episodes", "3")
    assert server.call({"type": "reset"})["type"] == "reset_reply"
    for action in (3, -1, 2**40):
        expect_nonfatal(server, {"type": "step", "actions": [action]}, ErrorCode.OUT_OF_RANGE.value)
    assert server.call({"type": "step", "actions": [1]})["type"] == "step_reply"
    expect_nonfatal(server, {"type": "act", "actions": [0, 0, 0]}, ErrorCode.OUT_OF_SEQUENCE.value)
    observe = server.call({"type": "evaluate"})
    assert observe["type"] == "observe" and len(observe["episodes"]) == 3, observe
    expect_nonfatal(server, {"type": "act", "actions": [0, 3, 0]}, ErrorCode.OUT_OF_RANGE.value)
    expect_nonfatal(server, {"type": "act", "actions": [0, 0]}, ErrorCode.INVALID_ARGUMENT.value)
    expect_nonfatal(server, {"type": "act"}, ErrorCode.INVALID_ARGUMENT.value)
    expect_nonfatal(server, {"type": "evaluate"}, ErrorCode.OUT_OF_SEQUENCE.value)
    assert server.call({"type": "act", "actions": [2, 2, 2]})["type"] in {"observe", "result"}
    server.finish()


# ---- access models ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "problem, access, denied, allowed",
    [
        (
            TWO_STATE,
            "reset",
            [
                {"type": "sample", "states": [0], "actions": [0]},
                {"type": "sample", "states": [0], "actions": [0], "seeds": [1]},
                {"type": "start", "count": 1},
                {"type": "start", "seeds": [1]},
                {"type": "tables"},
            ],
            {"type": "reset"},
        ),
        (
            MOUNTAIN_CAR,
            "reset",
            [
                {"type": "sample", "states": [[-0.5, 0.0]], "actions": [0]},
                {"type": "start", "count": 1},
                {"type": "start", "seeds": [1]},
                {"type": "tables"},
            ],
            {"type": "reset"},
        ),
        (
            TWO_STATE,
            "trace",
            [
                {"type": "reset"},
                {"type": "reset", "instances": [0]},
                {"type": "sample", "states": [0], "actions": [0]},
                {"type": "start", "count": 1},
                {"type": "tables"},
            ],
            {"type": "step", "actions": [0]},
        ),
        (
            MOUNTAIN_CAR,
            "generative",
            [
                {"type": "start", "seeds": [1]},
                {"type": "sample", "states": [[-0.5, 0.0]], "actions": [0], "seeds": [1]},
                {"type": "tables"},
            ],
            {"type": "start", "count": 2},
        ),
        (TWO_STATE, "seeded-generative", [{"type": "tables"}], {"type": "start", "seeds": [1]}),
    ],
    ids=["two-state-reset", "mountain-car-reset", "two-state-trace", "mountain-car-generative", "two-state-seeded"],
)
def test_calls_outside_the_access_model_are_denied(raw, problem, access, denied, allowed):
    server = open_session(raw, problem, access)
    for message in denied:
        expect_nonfatal(server, message, ErrorCode.ACCESS_DENIED.value)
        # Denied even with garbage arguments: access is checked, nothing leaks.
        expect_nonfatal(server, {**message, "states": "junk", "seeds": [[None]]}, ErrorCode.ACCESS_DENIED.value)
    reply = server.call(allowed)
    assert reply["type"] in NORMAL_REPLIES[allowed["type"]], reply
    assert_pong(server)
    server.finish()


# ---- the client disappears ------------------------------------------------------------------------


def test_client_closes_both_pipes_after_hello(raw):
    server = open_session(raw, TWO_STATE, "reset")
    server.close_stdout()
    server.close_stdin()
    server.finish()


def test_client_closes_stdout_then_sends_requests(raw):
    """The server's replies hit a closed pipe (EPIPE): it must give up quietly."""
    server = open_session(raw, TWO_STATE, "explicit")
    server.close_stdout()
    try:
        for _ in range(5):
            server.send_message({"type": "tables"})
            server.send_message({"type": "ping"})
    except BrokenPipeError:
        pass  # the server may already have left
    code = server.wait_exit()  # it leaves on the first failed write, stdin still open
    assert code == 0, server.stderr()
    server.assert_no_traceback()


def test_client_closes_stdout_before_a_fatal_error(raw):
    server = raw(TWO_STATE)
    server.close_stdout()
    server.send_bytes(wire.FRAME_HEADER.pack(2**32 - 1))
    assert server.wait_exit() == 0, server.stderr()
    server.assert_no_traceback()


_CLIENT = r"""
import os, sys
from rlbench.protocol import wire
to_server, from_server = int(sys.argv[1]), int(sys.argv[2])
os.write(to_server, wire.frame(wire.encode({"type": "hello", "protocol": [1], "access": "reset"})))
buffer = b""
while len(buffer) < 4 or len(buffer) < 4 + wire.FRAME_HEADER.unpack(buffer[:4])[0]:
    chunk = os.read(from_server, 65536)
    if not chunk:
        sys.exit(3)
    buffer += chunk
ping = wire.frame(wire.encode({"type": "ping", "id": 1}))
os.write(to_server, ping[: len(ping) // 2])  # half a frame, then wait to be killed
sys.stdout.write("ready\n")
sys.stdout.flush()
sys.stdin.read()
"""


def test_client_killed_mid_frame(tmp_path):
    """A real client process owns the pipe ends; SIGKILL it halfway through a frame."""
    stdin_read, stdin_write = os.pipe()
    stdout_read, stdout_write = os.pipe()
    stderr_path = tmp_path / "server.stderr"
    with open(stderr_path, "wb") as stderr:
        server = subprocess.Popen(serve_command(TWO_STATE), stdin=stdin_read, stdout=stdout_write, stderr=stderr)
    client = subprocess.Popen(
        [sys.executable, "-c", _CLIENT, str(stdin_write), str(stdout_read)],
        pass_fds=(stdin_write, stdout_read),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    for fd in (stdin_read, stdin_write, stdout_read, stdout_write):
        os.close(fd)  # only the client holds the client's ends now
    try:
        ready, _, _ = select.select([client.stdout], [], [], REPLY_TIMEOUT)
        assert ready and client.stdout.readline() == b"ready\n", "the client never got its welcome"
        assert server.poll() is None, "the server left before the client was killed"
        client.send_signal(signal.SIGKILL)
        client.wait(EXIT_TIMEOUT)
        try:
            code = server.wait(EXIT_TIMEOUT)
        except subprocess.TimeoutExpired:
            pytest.fail("the server did not exit after its client was killed")
        assert code == 0
        text = stderr_path.read_text(errors="replace")
        assert "Traceback" not in text, text
    finally:
        for process in (client, server):
            if process.poll() is None:
                process.kill()
                process.wait(EXIT_TIMEOUT)
        client.stdin.close()
        client.stdout.close()


# ---- fuzzing -------------------------------------------------------------------------------------

FUZZ_SETTINGS = settings(
    max_examples=250,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

FUZZ_TARGETS = {
    "handshake": (TWO_STATE, None),
    "two-state-explicit": (TWO_STATE, "explicit"),
    "mountain-car-seeded": (MOUNTAIN_CAR, "seeded-generative"),
    "mountain-car-reset": (MOUNTAIN_CAR, "reset"),
    "two-state-trace": (TWO_STATE, "trace"),
}
MAX_RESTARTS = 60


class FuzzPool:
    """One live server per target, restarted (boundedly) when a fatal error or `close` ends it."""

    def __init__(self, raw):
        self._raw = raw
        self._servers: dict[str, RawServer] = {}
        self.restarts = 0
        self.replies: dict[str, int] = {}

    def get(self, target: str) -> RawServer:
        server = self._servers.get(target)
        if server is None:
            self.restarts += 1
            assert self.restarts <= MAX_RESTARTS + len(FUZZ_TARGETS), "too many fatal errors to keep fuzzing"
            problem, access = FUZZ_TARGETS[target]
            server = self._raw(problem, "--episodes", "5", "--budget", "5000")
            if access is not None:
                assert server.call(hello(access))["type"] == "welcome"
            self._servers[target] = server
        return server

    def exchange(self, target: str, send, request=None) -> None:
        """Send one frame (via `send(server)`), check its one reply, and check the server lives on.

        `request` is what the frame decodes to (None if it does not), to check the reply against.
        """
        server = self.get(target)
        send(server)
        reply = server.recv_message()
        assert reply is not None, f"{target}: the server closed the stream instead of answering {_short(request)}"
        kind = reply["type"]
        request_type = request.get("type") if isinstance(request, dict) else None
        if kind == "error":
            code = reply.get("code")
            self.replies[code] = self.replies.get(code, 0) + 1
            assert code in ERROR_CODES, f"unknown error code in {reply}"
            assert code != ErrorCode.INTERNAL_ERROR.value, f"{_short(request)} -> {reply}"
            assert reply.get("fatal") is (code in FATAL), reply
            assert isinstance(reply.get("message"), str), reply
            malformed = code == ErrorCode.MALFORMED_MESSAGE.value
            expected_in_reply_to = request_type if isinstance(request_type, str) and not malformed else None
            assert reply.get("in_reply_to") == expected_in_reply_to, (request, reply)
            assert not malformed or "id" not in reply, reply
            ends = reply["fatal"]
        else:
            self.replies[kind] = self.replies.get(kind, 0) + 1
            malformed = False
            assert isinstance(request_type, str) and kind in NORMAL_REPLIES.get(request_type, ()), (
                f"{_short(request)} -> unexpected {_short(reply)}"
            )
            ends = kind == "close_reply"
        if isinstance(request_type, str) and "id" in request and not malformed:
            assert "id" in reply, f"the reply to {_short(request)} lost its id: {_short(reply)}"
        assert "Traceback" not in server.stderr(), f"after {_short(request)}:\n{server.stderr()}"
        if ends:
            server.expect_eof()
            assert server.wait_exit() == 0, server.stderr()
            server.assert_no_traceback()
            del self._servers[target]
        else:
            assert_pong(server, context=f"{target} after {_short(request)}")

    def finish(self) -> None:
        for target, server in list(self._servers.items()):
            assert_pong(server, context=f"{target}, final")
            server.finish()


VALID_BODIES = [
    wire.encode(message)
    for message in (
        hello("explicit"),
        {"type": "ping", "id": 7},
        {"type": "tables"},
        {"type": "start", "seeds": np.array([1, 2], dtype=np.uint64)},
        {"type": "sample", "states": np.array([0, 1]), "actions": np.array([1, 0]), "id": 3},
        {"type": "sample", "states": [0], "actions": [1], "seeds": [5]},
        {"type": "reset", "instances": [0]},
    )
]


def _mutate(body: bytes, edits: list[tuple[int, int, int]]) -> bytes:
    """Apply (kind, position, byte) edits: 0 overwrites a byte, 1 inserts one, 2 deletes one."""
    data = bytearray(body)
    for kind, position, value in edits:
        if not data:
            break
        position %= len(data)
        if kind == 0:
            data[position] = value
        elif kind == 1:
            data.insert(position, value)
        else:
            del data[position]
    return bytes(data)


EDITS = st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2**16), st.integers(0, 255)), min_size=1, max_size=4)
FRAME_BODIES = st.one_of(
    st.binary(max_size=300),
    st.binary(max_size=16).map(lambda b: b"\x81\xa4type" + b),
    st.builds(_mutate, st.sampled_from(VALID_BODIES), EDITS),
    st.builds(lambda body, cut: body[:cut], st.sampled_from(VALID_BODIES), st.integers(0, 100)),
)


def test_fuzz_random_frame_bodies(raw):
    pool = FuzzPool(raw)

    @FUZZ_SETTINGS
    @given(target=st.sampled_from(["handshake", "two-state-explicit"]), body=FRAME_BODIES)
    def run(target, body):
        try:
            request = wire.decode(body)  # the server's own decoder: it fails exactly when the server's does
        except MalformedMessage:
            request = None
        pool.exchange(target, lambda server: server.send_frame(body), request)

    run()
    pool.finish()
    assert pool.replies.get(ErrorCode.MALFORMED_MESSAGE.value, 0) > 0, pool.replies


MSGPACK_INTS = st.integers(min_value=-(2**63), max_value=2**64 - 1)
SMALL_INTS = st.integers(min_value=-3, max_value=5)
LEAVES = (
    st.none()
    | st.booleans()
    | MSGPACK_INTS
    | SMALL_INTS
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=12)
    | st.builds(wire.Extension, st.integers(0, 127), st.binary(max_size=8))
)
PLAIN_VALUES = st.recursive(
    LEAVES,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)
NDARRAYS = hnp.arrays(
    dtype=st.sampled_from([np.dtype(name) for name in sorted(wire.DTYPE_CODES)]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3),
)
FIELD_VALUES = (
    PLAIN_VALUES
    | NDARRAYS
    | st.lists(SMALL_INTS, min_size=0, max_size=3)
    | st.lists(st.lists(st.floats(-1.5, 1.5) | st.just(math.nan), min_size=1, max_size=3), min_size=1, max_size=2)
)
FIELD_NAMES = ("protocol", "access", "instances", "states", "actions", "seeds", "count", "id", "client")


def _fields():
    known = st.dictionaries(st.sampled_from([f for f in FIELD_NAMES if f != "access"]), FIELD_VALUES, max_size=4)
    # hello.access never carries a multi-element ndarray here: that is the known bug covered by
    # test_hello_access_ndarray_is_refused, and would make every hello-heavy run fail for one cause.
    access = st.one_of(st.sampled_from(ACCESS_MODELS), PLAIN_VALUES)
    random = st.dictionaries(st.text(max_size=8).filter(lambda k: k not in FIELD_NAMES), PLAIN_VALUES, max_size=3)
    return st.tuples(known, st.none() | access, random).map(
        lambda t: {**t[2], **t[0], **({} if t[1] is None else {"access": t[1]})}
    )


REAL_TYPED = st.builds(
    lambda kind, fields: {**fields, "type": kind},
    st.sampled_from(REQUEST_TYPES + ("sample", "step", "start", "reset")),
    _fields(),
)
MESSAGES = st.one_of(
    PLAIN_VALUES,  # anything at all: mostly malformed
    st.builds(lambda kind, fields: {**fields, "type": kind}, st.text(max_size=10) | MSGPACK_INTS, _fields()),
    REAL_TYPED,
    REAL_TYPED,
    REAL_TYPED,  # weighted towards the calls the server really handles
)


def test_fuzz_random_messages(raw):
    pool = FuzzPool(raw)

    @FUZZ_SETTINGS
    @given(target=st.sampled_from(sorted(FUZZ_TARGETS)), message=MESSAGES)
    def run(target, message):
        pool.exchange(target, lambda server: server.send_message(message), message)

    run()
    pool.finish()
    assert len(pool.replies) > 3, pool.replies

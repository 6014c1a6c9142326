"""The ZeroMQ transport (SPEC.md 2.3): one DEALER socket is one session; one frame is one message.

pyzmq is an optional dependency of the client: `pip install 'rlbench[zmq]'`.
"""

from __future__ import annotations

import os

from rlbench.protocol.errors import ConnectionClosed, TimedOut, Unauthorized

SERVER_KEY_VARIABLE = "RLBENCH_SERVER_KEY"  # the server's CURVE public key, Z85 (40 characters)
CLIENT_KEY_VARIABLE = "RLBENCH_CLIENT_KEY"  # this client's CURVE secret key, Z85 (40 characters)


CONNECT_TIMEOUT = 10.0
"""Seconds the first reply (the welcome) may take: no server at the address is the likely cause past it."""
REPLY_TIMEOUT = 300.0
"""Default deadline of every later reply, in seconds."""


def _refusal(zmq, event: int, keyless: bool) -> str:
    """Why a handshake failed, in the words a user can act on."""
    if keyless:
        return (
            f"the server refused the handshake, and no CURVE keys are set: {SERVER_KEY_VARIABLE} and "
            f"{CLIENT_KEY_VARIABLE} are unset (a tcp server needs them; `rlbench keygen` makes them)"
        )
    if event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
        return "the server refused this client's CURVE key (it is not among the server's authorized keys)"
    if event == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
        return (
            f"the handshake failed: client and server disagree on security (a tcp server needs CURVE "
            f"keys: set {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE})"
        )
    return f"the handshake failed: is {SERVER_KEY_VARIABLE} the public key of this server?"


def _earlier(first: float | None, second: float | None) -> float | None:
    """The shorter of two deadlines, None standing for none."""
    return second if first is None else first if second is None else min(first, second)


class ZmqTransport:
    """A DEALER socket connected to an rlbench server's ROUTER at `address` (ipc:// or tcp://).

    `timeout` (seconds, None for no limit) is the deadline of every reply; past it `recv`
    raises TimedOut and the transport closes, since a late reply could be taken for the next.
    The first reply has at most `connect_timeout`, so that an address where no server listens
    fails in seconds, saying so; an ipc address whose socket file is missing fails at once.
    With `server_key` (the server's CURVE public key) and `client_key` (this client's CURVE
    secret key), both Z85 text, the connection is encrypted and authenticated. A server that
    refuses the handshake makes `recv` raise Unauthorized.
    """

    def __init__(
        self,
        address: str,
        timeout: float | None = REPLY_TIMEOUT,
        *,
        server_key: str | None = None,
        client_key: str | None = None,
        connect_timeout: float | None = CONNECT_TIMEOUT,
    ):
        try:
            import zmq
            from zmq.utils.monitor import parse_monitor_message
        except ImportError:
            raise ConnectionClosed("ipc:// and tcp:// addresses need pyzmq: pip install 'rlbench[zmq]'") from None
        if bool(server_key) != bool(client_key):
            raise ValueError(f"CURVE needs both keys: {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE}")
        path = address.removeprefix("ipc://")
        if address.startswith("ipc://") and not os.path.exists(path):
            raise ConnectionClosed(
                f"no server listens at {address}: {path} does not exist "
                f"(start one with `rlbench serve PROBLEM --listen {address}`)"
            )
        self._zmq, self._parse = zmq, parse_monitor_message
        self._context = zmq.Context()
        self._socket: zmq.Socket | None = self._context.socket(zmq.DEALER)
        self._monitor: zmq.Socket | None = None
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            if server_key and client_key:
                self._socket.curve_serverkey = server_key.encode()
                self._socket.curve_secretkey = client_key.encode()
                self._socket.curve_publickey = zmq.curve_public(client_key.encode())
        except (zmq.ZMQError, ValueError):
            self.close()
            raise ValueError("a CURVE key must be 40 characters of Z85 text (rlbench keygen prints them)") from None
        failures = (
            zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        )
        self._monitor = self._socket.get_monitor_socket(failures)
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        self._poller.register(self._monitor, zmq.POLLIN)
        self._socket.connect(address)
        self.address, self.timeout, self._connect_timeout = address, timeout, connect_timeout
        self._answered = False
        self._keyless = address.startswith("tcp://") and not server_key

    def send(self, body: bytes) -> None:
        if self._socket is None:
            raise ConnectionClosed("the transport is closed")
        self._socket.send(body, copy=False)

    def recv(self) -> bytes:
        if self._socket is None:
            raise ConnectionClosed("the transport is closed")
        timeout = self.timeout if self._answered else _earlier(self.timeout, self._connect_timeout)
        ready = dict(self._poller.poll(None if timeout is None else int(timeout * 1000)))
        if self._socket in ready:
            self._answered = True
            return self._socket.recv()
        if self._monitor is not None and self._monitor in ready:
            event = self._parse(self._monitor.recv_multipart())["event"]
            self.close()
            raise Unauthorized(_refusal(self._zmq, event, self._keyless))
        self.close()
        if not self._answered:
            unset = f"; {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE} are unset" if self._keyless else ""
            raise TimedOut(
                f"no server answered at {self.address} within {timeout} s: is `rlbench serve "
                f"PROBLEM --listen {self.address}` running there{unset}?"
            )
        raise TimedOut(f"no reply within {timeout} s")

    def close(self) -> None:
        if self._socket is not None:
            if self._monitor is not None:
                self._socket.disable_monitor()
                self._monitor.close()
            self._socket.close()
            self._context.term()
            self._socket = None

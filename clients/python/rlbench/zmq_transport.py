"""The ZeroMQ transport (SPEC.md 2.3): one DEALER socket is one session; one frame is one message.

pyzmq is an optional dependency of the client: `pip install 'rlbench[zmq]'`.
"""

from __future__ import annotations

from rlbench.errors import ConnectionClosed, TimedOut, Unauthorized

SERVER_KEY_VARIABLE = "RLBENCH_SERVER_KEY"  # the server's CURVE public key, Z85 (40 characters)
CLIENT_KEY_VARIABLE = "RLBENCH_CLIENT_KEY"  # this client's CURVE secret key, Z85 (40 characters)


def _refusal(zmq, event: int) -> str:
    """Why a handshake failed, in the words a user can act on."""
    if event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
        return "the server refused this client's CURVE key (it is not among the server's authorized keys)"
    if event == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
        return (f"the handshake failed: client and server disagree on security (a tcp server needs CURVE "
                f"keys: set {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE})")
    return f"the handshake failed: is {SERVER_KEY_VARIABLE} the public key of this server?"


class ZmqTransport:
    """A DEALER socket connected to an rlbench server's ROUTER at `address` (ipc:// or tcp://).

    `timeout` (seconds, None for no limit) is the deadline of every reply; past it `recv`
    raises TimedOut and the transport closes, since a late reply could be taken for the next.
    With `server_key` (the server's CURVE public key) and `client_key` (this client's CURVE
    secret key), both Z85 text, the connection is encrypted and authenticated. A server that
    refuses the handshake makes `recv` raise Unauthorized.
    """

    def __init__(self, address: str, timeout: float | None = None, *, server_key: str | None = None,
                 client_key: str | None = None):
        try:
            import zmq
            from zmq.utils.monitor import parse_monitor_message
        except ImportError:
            raise ConnectionClosed("ipc:// and tcp:// addresses need pyzmq: pip install 'rlbench[zmq]'") from None
        if bool(server_key) != bool(client_key):
            raise ValueError(f"CURVE needs both keys: {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE}")
        self._zmq, self._parse = zmq, parse_monitor_message
        self._context = zmq.Context()
        self._socket = self._context.socket(zmq.DEALER)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            if server_key:
                self._socket.curve_serverkey = server_key.encode()
                self._socket.curve_secretkey = client_key.encode()
                self._socket.curve_publickey = zmq.curve_public(client_key.encode())
        except (zmq.ZMQError, ValueError):
            self.close()
            raise ValueError("a CURVE key must be 40 characters of Z85 text (rlbench keygen prints them)") from None
        failures = (zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
                    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)
        self._monitor = self._socket.get_monitor_socket(failures)
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        self._poller.register(self._monitor, zmq.POLLIN)
        self._socket.connect(address)
        self.timeout = timeout

    def send(self, body: bytes) -> None:
        if self._socket is None:
            raise ConnectionClosed("the transport is closed")
        self._socket.send(body, copy=False)

    def recv(self) -> bytes:
        if self._socket is None:
            raise ConnectionClosed("the transport is closed")
        milliseconds = None if self.timeout is None else int(self.timeout * 1000)
        ready = dict(self._poller.poll(milliseconds))
        if self._socket in ready:
            return self._socket.recv()
        if self._monitor in ready:
            event = self._parse(self._monitor.recv_multipart())["event"]
            self.close()
            raise Unauthorized(_refusal(self._zmq, event))
        self.close()
        raise TimedOut(f"no reply within {self.timeout} s")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.disable_monitor()
            self._monitor.close()
            self._socket.close()
            self._context.term()
            self._socket = None

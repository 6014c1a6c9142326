"""Serving many sessions from one process over ZeroMQ (SPEC.md 2.3): `rlbench serve P --listen ADDR`.

A ROUTER socket receives [identity, body]; each client connection (a DEALER, one identity) is
one session, with its own state, budget and evaluation. One loop serves them all in turn, so a
session's bad input or a problem's exception touches no other session: `Session.handle`
never raises.

A session ends with its connection. A monitor socket reports each closed connection by its file
descriptor, and every message tells which descriptor it came from (ZMQ_SRCFD), so a client that
is killed or closes its socket is forgotten at once. Sessions idle for longer than
`idle_timeout` seconds are dropped too. With CURVE keys, ZeroMQ's ZAP handshake admits only
the clients whose public keys are authorized; a refused client never reaches a session.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import signal
import time
from collections import OrderedDict, deque

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator
from zmq.utils.monitor import parse_monitor_message

from rlbench.protocol.errors import InvalidArgument, LimitExceeded, MalformedMessage, ServerClosing
from rlbench.protocol.wire import encode
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.replies import error_reply, refuse
from rlbench_server.serve import write_record
from rlbench_server.session import Session

log = logging.getLogger("rlbench.server")

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")
POLL_MILLISECONDS = 200
REMEMBERED_CLOSED_CONNECTIONS = 4096  # identities whose late messages are ignored, not served
SESSION_WAIT_SECONDS = 1.0
"""How long a message that would open a session past max_sessions waits for one to end before it is refused."""
MAX_WAITING = 64
"""Most messages waiting for a session at once; more are refused at once."""
MAX_WAITING_BYTES = 1 << 20
"""Most bytes of messages held waiting, so that waiting never holds a hostile client's large frames."""


@dataclasses.dataclass(frozen=True)
class CurveKeys:
    """The server's CURVE secret certificate and the folder of authorized client certificates.

    Both are certificate files as `rlbench keygen` (pyzmq's `zmq.auth.create_certificates`)
    writes them: `NAME.key_secret` for the server, one `NAME.key` per client in the folder.
    """

    server_secret_file: str
    authorized_keys_folder: str

    def load(self) -> tuple[bytes, bytes]:
        """(public, secret) of the server; ValueError if the file holds no secret key."""
        public, secret = zmq.auth.load_certificate(self.server_secret_file)
        if secret is None:
            raise ValueError(f"{self.server_secret_file} holds no secret key (use the .key_secret file)")
        if not os.path.isdir(self.authorized_keys_folder):
            raise ValueError(f"{self.authorized_keys_folder} is not a folder of client certificates")
        return public, secret


@dataclasses.dataclass(frozen=True)
class KeyPair:
    """A CURVE key pair: its certificate files and its keys as Z85 text."""

    public_file: str
    secret_file: str
    public: str
    secret: str


def create_key_pair(folder: str, name: str) -> KeyPair:
    """Write FOLDER/NAME.key (public) and FOLDER/NAME.key_secret (mode 0600), pyzmq's certificates."""
    os.makedirs(folder, exist_ok=True)
    public_file, secret_file = zmq.auth.create_certificates(folder, name)
    os.chmod(secret_file, 0o600)
    public, secret = zmq.auth.load_certificate(secret_file)
    assert secret is not None  # a secret certificate holds both keys
    return KeyPair(str(public_file), str(secret_file), public.decode(), secret.decode())


@dataclasses.dataclass(frozen=True)
class _Waiting:
    """A message that arrived while every session was taken, and how long it may wait for one."""

    deadline: float
    identity: bytes
    bodies: list[bytes]
    descriptor: int | None


@dataclasses.dataclass
class Held:
    """A live session, when it last spoke, and the descriptor of its connection."""

    session: Session
    last_seen: float
    descriptor: int | None


def check_address(address: str, allow_remote: bool) -> None:
    """ipc:// or tcp:// on loopback; any other tcp host needs `allow_remote`. Port * picks a free one."""
    if address.startswith("ipc://") and len(address) > len("ipc://"):
        return
    host, colon, port = address.removeprefix("tcp://").rpartition(":")
    if address.startswith("tcp://") and colon and (port == "*" or port.isdigit()):
        if host in LOOPBACK_HOSTS or allow_remote:
            return
        raise ValueError(f"{address} is not on loopback: pass --allow-remote to bind it")
    raise ValueError(f"unsupported address {address!r}; expected ipc:///PATH or tcp://HOST:PORT")


class ZmqServer:
    """The sessions of one ROUTER socket, keyed by the client's routing identity."""

    def __init__(
        self,
        hosted: Hosted,
        config: SessionConfig,
        address: str,
        *,
        idle_timeout: float = 300.0,
        max_sessions: int = 1000,
        result_directory: str | None = None,
        curve: CurveKeys | None = None,
    ):
        self.hosted, self.config = hosted, config
        self.idle_timeout, self.max_sessions = idle_timeout, max_sessions
        self.result_directory = result_directory
        self.sessions: dict[bytes, Held] = {}
        self._identity_on: dict[int, bytes] = {}  # descriptor -> the session's identity
        self._closed: OrderedDict[bytes, None] = OrderedDict()  # identities of closed connections
        self._waiting: deque[_Waiting] = deque()  # messages that wait for a free session, in order
        self._waiting_bytes = 0  # their total size, bounded by MAX_WAITING_BYTES
        self._opened = 0
        self._signals = 0
        self._grace = 5.0
        self._deadline = math.inf
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.MAXMSGSIZE, config.max_frame)  # larger messages drop the peer
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 0)  # a second connection never takes over a session
        self.socket.setsockopt(zmq.LINGER, 1000)
        self.authenticator = None
        if curve is not None:
            public, secret = curve.load()
            self.authenticator = ThreadAuthenticator(self.context)
            self.authenticator.start()
            self.authenticator.configure_curve(domain="*", location=curve.authorized_keys_folder)
            self.socket.curve_server = True
            self.socket.curve_publickey, self.socket.curve_secretkey = public, secret
        self.monitor = self.socket.get_monitor_socket(zmq.EVENT_DISCONNECTED)
        self.poller = zmq.Poller()
        self.poller.register(self.monitor, zmq.POLLIN)
        self.poller.register(self.socket, zmq.POLLIN)
        if address.startswith("ipc://"):
            previous = os.umask(0o177)  # the socket file is the client's credential: 0600
            try:
                self.socket.bind(address)
            finally:
                os.umask(previous)
        else:
            self.socket.bind(address)
        self.address = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def serve_forever(self, ready=lambda: None, grace: float = 5.0) -> None:
        """Serve until SIGTERM or SIGINT, then wind down (SPEC.md 2.3, "Shutdown").

        The call in flight is finished. For up to `grace` seconds, every session that sends
        anything more gets a fatal `server_closing` and is closed; the server exits as soon as
        no session is left. A second signal exits at once. `ready` is called once the signals
        are handled, so a caller that announces the address there never races a stop signal.
        """
        self._grace = grace
        for signum in (signal.SIGTERM, signal.SIGINT):
            signal.signal(signum, self._signal)
        ready()
        try:
            swept = time.monotonic()
            while self._signals == 0 or (self._signals == 1 and self.sessions and time.monotonic() < self._deadline):
                ready = dict(self.poller.poll(self._poll_milliseconds()))
                self.forget_disconnected()  # first: a closed descriptor may already be reused
                self.serve_waiting()
                if self.socket in ready:
                    self.handle_one()
                if time.monotonic() - swept > POLL_MILLISECONDS / 1000:  # not on every message
                    self.expire_idle()
                    swept = time.monotonic()
        finally:
            self.close()

    def _poll_milliseconds(self) -> int:
        if not self._waiting:
            return POLL_MILLISECONDS
        return max(0, min(POLL_MILLISECONDS, math.ceil(1000 * (self._waiting[0].deadline - time.monotonic()))))

    def _signal(self, signum, frame) -> None:
        self._signals += 1
        self._deadline = time.monotonic() + self._grace

    def handle_one(self) -> None:
        """Receive one message and answer it, or set it waiting for a free session."""
        frames = self.socket.recv_multipart(copy=False)
        identity, bodies = frames[0].bytes, [frame.bytes for frame in frames[1:]]
        if identity in self._closed:  # sent just before its connection closed: nobody to answer
            return
        if self._signals:  # winding down: whatever the request, its session is over
            reply = error_reply(ServerClosing("the server is shutting down; this session is closed"), None)
            self._drop(identity)
            self.socket.send_multipart([identity, encode(reply)])
            return
        descriptor = _descriptor(frames[-1])
        full = identity not in self.sessions and len(self.sessions) >= self.max_sessions
        queued = any(waiting.identity == identity for waiting in self._waiting)
        if full or queued:
            size = sum(map(len, bodies))
            if len(self._waiting) < MAX_WAITING and self._waiting_bytes + size <= MAX_WAITING_BYTES:
                self._waiting.append(_Waiting(time.monotonic() + SESSION_WAIT_SECONDS, identity, bodies, descriptor))
                self._waiting_bytes += size
                return
            self._answer_waiting(lambda waiting: waiting.identity == identity)  # its earlier messages first
        self._answer(identity, bodies, descriptor)

    def _answer(self, identity: bytes, bodies: list[bytes], descriptor: int | None) -> None:
        if len(bodies) != 1:
            reply = encode(error_reply(MalformedMessage("a message must be exactly one ZeroMQ frame"), None))
        elif not _generated(identity):
            reply = refuse(
                bodies[0],
                InvalidArgument(
                    "this server refuses routing identities set by the client (ZMQ_ROUTING_ID): leave it unset",
                    fatal=True,
                ),
            )
        else:
            session = self._session(identity, descriptor)
            if session is None:
                reply = refuse(bodies[0], LimitExceeded(f"this server holds at most {self.max_sessions} sessions"))
            else:
                evaluated = session.record is not None
                reply = session.respond(bodies[0])
                if session.record is not None and not evaluated and self.result_directory:
                    write_record(session.record, os.path.join(self.result_directory, f"{session.id.hex()}.json"))
                if session.closed:
                    self._drop(identity)
        self.socket.send_multipart([identity, reply])

    def _answer_waiting(self, chosen) -> None:
        """Answer, in order, the waiting messages `chosen` picks; the others keep waiting."""
        kept: deque[_Waiting] = deque()
        for waiting in self._waiting:
            if chosen(waiting):
                self._waiting_bytes -= sum(map(len, waiting.bodies))
                self._answer(waiting.identity, waiting.bodies, waiting.descriptor)
            else:
                kept.append(waiting)
        self._waiting = kept

    def serve_waiting(self) -> None:
        """Answer the messages that wait for a session, in order, as sessions end or their wait runs out.

        The server learns that a client has gone from libzmq's monitor, a little after the fact: a
        client that closes one connection and opens the next could otherwise be refused a session
        that is in truth free (SPEC.md 2.3, "Limits").
        """
        while self._waiting:
            waiting = self._waiting[0]
            room = waiting.identity in self.sessions or len(self.sessions) < self.max_sessions
            if waiting.identity in self._closed or room or time.monotonic() >= waiting.deadline:
                self._waiting.popleft()
                self._waiting_bytes -= sum(map(len, waiting.bodies))
                if waiting.identity not in self._closed:
                    self._answer(waiting.identity, waiting.bodies, waiting.descriptor)
            else:
                break

    def _session(self, identity: bytes, descriptor: int | None) -> Session | None:
        now = time.monotonic()
        held = self.sessions.get(identity)
        if held is None:
            if len(self.sessions) >= self.max_sessions:
                return None
            held = Held(Session(self.hosted, self.config, number=self._opened), now, descriptor)
            self._opened += 1
            self.sessions[identity] = held
            if descriptor is not None:
                self._identity_on[descriptor] = identity
        held.last_seen = now
        return held.session

    def _drop(self, identity: bytes) -> None:
        held = self.sessions.pop(identity, None)
        if held is not None and held.descriptor is not None and self._identity_on.get(held.descriptor) == identity:
            del self._identity_on[held.descriptor]

    def forget_disconnected(self) -> None:
        """Drop the session of every connection the monitor reports closed (killed clients too)."""
        while self.monitor.poll(0):
            event = parse_monitor_message(self.monitor.recv_multipart())
            identity = self._identity_on.pop(event["value"], None)
            if identity is None:
                continue
            held = self.sessions.pop(identity, None)
            if held is not None:
                log.info("session %s ended: its client disconnected", held.session.id.hex())
            self._closed[identity] = None
            if len(self._closed) > REMEMBERED_CLOSED_CONNECTIONS:
                self._closed.popitem(last=False)

    def expire_idle(self) -> None:
        """Forget sessions that sent nothing for `idle_timeout` seconds (their clients may be gone)."""
        deadline = time.monotonic() - self.idle_timeout
        for identity in [i for i, held in self.sessions.items() if held.last_seen < deadline]:
            log.info(
                "session %s expired after %.0f s idle", self.sessions[identity].session.id.hex(), self.idle_timeout
            )
            self._drop(identity)

    def close(self) -> None:
        self.sessions.clear()
        self.socket.disable_monitor()
        self.monitor.close()
        self.socket.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()


def _generated(identity: bytes) -> bool:
    """Whether libzmq made this routing identity (5 bytes, the first 0), not the client (SPEC.md 2.3)."""
    return len(identity) == 5 and identity[0] == 0


def _descriptor(frame: zmq.Frame) -> int | None:
    """The file descriptor of the connection a message came in on (ZMQ_SRCFD), if libzmq says."""
    try:
        return frame.get(zmq.SRCFD)
    except (zmq.ZMQError, AttributeError):
        return None

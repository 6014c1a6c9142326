"""One server, many sessions over ZeroMQ (`rlbench serve P --listen ADDR`). Loopback and ipc only."""

import hashlib
import os
import signal
import socket as socket_module
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
import zmq.auth
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rlbench
import rlbench.zmq_transport
from rlbench.protocol import wire
from rlbench.protocol.wire import decode, encode
from rlbench_server import registry
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session
from rlbench_server.testing import TEST_SECRET, serve_command

TIGER = Path(__file__).resolve().parents[1] / "problems/rlbench_problems/pomdp_files/tiger.pomdp"

STEPS, CLIENTS = 1000, 50


def start_listening(problem: str, address: str, *options: str) -> tuple[subprocess.Popen, str]:
    """A `--listen` server process, once it has announced the address it bound."""
    process = subprocess.Popen(
        serve_command(problem, "--listen", address, *options), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    bound = process.stdout.readline().strip()
    assert bound, process.stderr.read()
    return process, bound


def stop(process: subprocess.Popen) -> None:
    """SIGTERM, a clean exit, and no traceback."""
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=10) == 0
    assert "Traceback" not in process.stderr.read()


@pytest.fixture
def listen(tmp_path):
    """listen(problem, *options) -> the address of a live `--listen` server, stopped at teardown."""
    servers = []

    def _listen(problem: str, *options: str, address: str | None = None) -> str:
        address = address or f"ipc://{tmp_path}/server-{len(servers)}.sock"
        process, bound = start_listening(problem, address, "--eval-secret", TEST_SECRET, "--seed", "3", *options)
        servers.append(process)
        return bound

    yield _listen
    for process in servers:
        stop(process)


def actions_of(client: int) -> list[int]:
    return [(t * (client + 1) // 7) % 3 for t in range(STEPS)]


def trajectory(session: rlbench.Session, actions: list[int]) -> list[list[float]]:
    observations = [session.reset().tolist()]
    for action in actions:
        step = session.step(action)
        observations.append(step.observation.tolist())
        if step.terminated or step.truncated:
            observations.append(session.reset().tolist())
    return observations


def lone_trajectory(session_id: str, actions: list[int]) -> list[list[float]]:
    """The observations of a session with this id alone on a server of the listen fixture's settings."""
    secret = bytes.fromhex(TEST_SECRET)
    number = next(
        n for n in range(10 * CLIENTS) if hashlib.sha256(secret + n.to_bytes(8, "big")).digest()[:8].hex() == session_id
    )
    session = Session(
        Hosted(registry.make("mountain-car-v1")),
        SessionConfig(budget=100_000, seed=3, eval_secret=secret),
        number=number,
    )
    session.handle({"type": "hello", "protocol": [1], "access": "reset"})
    observations = [session.handle({"type": "reset"})["observations"][0].tolist()]
    for action in actions:
        step = session.handle({"type": "step", "actions": np.array([action])})
        observations.append(step["observations"][0].tolist())
        if step["terminated"][0] or step["truncated"][0]:
            observations.append(session.handle({"type": "reset"})["observations"][0].tolist())
    return observations


def test_fifty_parallel_clients_each_get_the_trajectory_their_session_gives_alone(listen):
    address = listen("mountain-car-v1", "--budget", "100000")
    results, sessions, errors = {}, {}, []

    def run(client: int) -> None:
        try:
            with rlbench.connect(address, access="reset", timeout=30) as session:
                sessions[client] = session.welcome["session"]
                results[client] = trajectory(session, actions_of(client))
        except Exception as error:  # collected: a thread's exception would vanish otherwise
            errors.append(error)

    threads = [threading.Thread(target=run, args=(client,)) for client in range(CLIENTS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors and len(results) == CLIENTS and len(set(sessions.values())) == CLIENTS
    for client in (0, 1, 2, CLIENTS - 1):  # interleaved with 49 others, as if alone
        assert results[client] == lone_trajectory(sessions[client], actions_of(client))
    assert len({str(results[c]) for c in range(CLIENTS)}) == CLIENTS


def test_two_sessions_of_one_server_never_share_a_draw(listen):
    """No rehearsal: a second session cannot replay the first one's life or starts (SPEC.md 6)."""
    address = listen(f"file:{TIGER}", "--budget", "400")
    lives = []
    for _ in range(2):
        with rlbench.connect(address, access="trace", timeout=10) as session:
            lives.append(
                [(int(step.observation), float(step.reward)) for step in (session.step(0) for _ in range(200))]
            )
    assert lives[0] != lives[1]  # listening: the same actions, heard differently
    starts = []
    address = listen("mountain-car-v1", "--budget", "100")
    for _ in range(2):
        with rlbench.connect(address, access="generative", timeout=10) as session:
            starts.append(session.start_batch(count=20)[0].tolist())
    assert starts[0] != starts[1] and not set(map(tuple, starts[0])) & set(map(tuple, starts[1]))


def test_sessions_have_their_own_budgets_and_evaluations(listen):
    address = listen("kakade-two-state-v1", "--budget", "3", "--episodes", "2")
    first = rlbench.connect(address, access="reset", timeout=10)
    second = rlbench.connect(address, access="explicit", timeout=10)
    first.reset(), first.step(0), first.step(0)
    with pytest.raises(rlbench.BudgetExhausted):
        first.step(0)
    assert second.tables().num_states == 2 and second.reset() == 0
    assert first.welcome["session"] != second.welcome["session"]
    records = [s.evaluate(lambda o: 0) for s in (first, second)]
    assert [r["samples_used"] for r in records] == [3, 1]
    first.close(), second.close()


def test_bad_messages_get_typed_errors_and_the_session_goes_on(listen):
    address = listen("kakade-two-state-v1")
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(address)

    def call(*frames: bytes) -> dict:
        socket.send_multipart(list(frames))
        assert socket.poll(5000), "the server did not answer"
        return decode(socket.recv())

    assert call(b"\xc1")["code"] == "malformed_message"
    assert call(encode({"type": "hello", "protocol": [1], "access": "reset"})[:-4])["code"] == "malformed_message"
    assert call(encode({"type": "ping"}), encode({"type": "ping"}))["code"] == "malformed_message"
    assert call(encode({"type": "teleport"}))["code"] == "unknown_message"
    assert call(encode({"type": "hello", "protocol": [1], "access": "reset"}))["type"] == "welcome"
    assert call(encode({"type": "step", "actions": [7]}))["code"] == "out_of_range"
    assert call(encode({"type": "ping"}))["type"] == "pong"
    socket.close()
    context.term()


def test_an_oversized_message_drops_only_its_sender(listen):
    address = listen("kakade-two-state-v1", "--max-frame", "4096")
    bystander = rlbench.connect(address, access="reset", timeout=10)
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(address)
    socket.send(b"\0" * 100_000)
    assert not socket.poll(1000)  # dropped, never answered
    socket.close()
    context.term()
    assert bystander.reset() == 0  # the other session is untouched
    bystander.close()


@pytest.mark.parametrize("family", ["ipc", "tcp"])
def test_bytes_that_are_not_zeromq_close_only_their_own_connection(listen, keys, family):
    """Garbage below the ZeroMQ layer (not ZMTP at all, or a greeting cut short) on the raw socket."""
    if family == "ipc":
        address = listen("kakade-two-state-v1")
        target, kind = address.removeprefix("ipc://"), socket_module.AF_UNIX
    else:
        address = listen("kakade-two-state-v1", *keys["options"], address="tcp://127.0.0.1:*")
        host, port = address.removeprefix("tcp://").rsplit(":", 1)
        target, kind = (host, int(port)), socket_module.AF_INET
    credentials = (
        {} if family == "ipc" else dict(server_key=keys["server"]["public"], client_key=keys["client"]["secret"])
    )
    bystander = rlbench.connect(address, access="reset", timeout=10, **credentials)
    for garbage in (b"GET / HTTP/1.1\r\n\r\n", b"\xff" + b"\0" * 8 + b"\x7f\x03", os.urandom(4096)):
        with socket_module.socket(kind, socket_module.SOCK_STREAM) as raw:
            raw.settimeout(5)
            raw.connect(target)
            raw.sendall(garbage)
    assert bystander.reset() == 0 and bystander.step(0).observation in (0, 1)
    bystander.close()


def test_an_idle_session_expires_and_its_client_must_start_again(listen):
    address = listen("kakade-two-state-v1", "--idle-timeout", "0.5")
    session = rlbench.connect(address, access="reset", timeout=10)
    session.reset()
    time.sleep(1.5)
    with pytest.raises(rlbench.OutOfSequence, match="hello"):
        session.step(0)
    session.close()


def test_a_client_that_vanishes_leaves_the_server_serving(listen):
    address = listen("kakade-two-state-v1")
    script = f"import rlbench, os\ns = rlbench.connect({address!r}, access='reset')\ns.reset()\nos._exit(0)\n"
    subprocess.run([sys.executable, "-c", script], timeout=30, check=True)
    with rlbench.connect(address, access="reset", timeout=10) as session:
        assert session.reset() == 0


def test_a_reply_past_the_deadline_is_a_timeout(tmp_path):
    context = zmq.Context()
    silent = context.socket(zmq.ROUTER)  # accepts the connection, never answers
    address = f"ipc://{tmp_path}/silent.sock"
    silent.bind(address)
    with pytest.raises(rlbench.protocol.errors.TimedOut):
        rlbench.connect(address, access="reset", timeout=0.3)
    silent.close(linger=0)
    context.term()


def test_the_ipc_socket_is_private_to_its_owner(listen, tmp_path):
    address = listen("kakade-two-state-v1")
    assert stat.S_IMODE(os.stat(address.removeprefix("ipc://")).st_mode) == 0o600  # SPEC 2.3


@pytest.mark.parametrize("address", ["tcp://0.0.0.0:*", "tcp://192.0.2.1:5555", "udp://x", "ipc://"])
def test_addresses_off_loopback_need_to_be_asked_for(address):
    result = subprocess.run(
        serve_command("kakade-two-state-v1", "--listen", address), capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 2 and "--listen" in result.stderr


@pytest.fixture
def keys(tmp_path):
    """CURVE keys made by `rlbench keygen`: the server's, an authorized client's, and a stranger's."""

    def keygen(folder, name):
        subprocess.run(
            [sys.executable, "-m", "rlbench_server", "keygen", str(folder), name],
            check=True,
            capture_output=True,
            timeout=30,
        )
        return {
            key: value.decode()
            for key, value in zip(("public", "secret"), zmq.auth.load_certificate(folder / f"{name}.key_secret"))
        }

    server = keygen(tmp_path / "server", "server")
    client = keygen(tmp_path / "authorized", "alice")
    stranger = keygen(tmp_path / "strangers", "mallory")
    options = (
        "--curve-secret",
        str(tmp_path / "server" / "server.key_secret"),
        "--authorized-keys",
        str(tmp_path / "authorized"),
    )
    return dict(server=server, client=client, stranger=stranger, options=options)


def test_tcp_on_loopback_with_an_authorized_key(listen, keys):
    address = listen("mountain-car-v1", *keys["options"], address="tcp://127.0.0.1:*")
    assert address.startswith("tcp://127.0.0.1:")
    with rlbench.connect(
        address,
        access="seeded-generative",
        timeout=10,
        server_key=keys["server"]["public"],
        client_key=keys["client"]["secret"],
    ) as session:
        assert session.start(seed=7)[0].tolist() == [-0.4749809066790666, 0.0]


def test_keys_come_from_the_environment_too(listen, keys, monkeypatch):
    address = listen("kakade-two-state-v1", *keys["options"], address="tcp://127.0.0.1:*")
    monkeypatch.setenv("RLBENCH_SERVER_KEY", keys["server"]["public"])
    monkeypatch.setenv("RLBENCH_CLIENT_KEY", keys["client"]["secret"])
    with rlbench.connect(address, access="reset", timeout=10) as session:
        assert session.reset() == 0


@pytest.mark.parametrize("who", ["no keys", "a stranger's key", "the wrong server key"])
def test_tcp_refuses_clients_without_the_right_credentials(listen, keys, who):
    address = listen("kakade-two-state-v1", *keys["options"], address="tcp://127.0.0.1:*")
    credentials = {
        "no keys": {},
        "a stranger's key": dict(server_key=keys["server"]["public"], client_key=keys["stranger"]["secret"]),
        "the wrong server key": dict(server_key=keys["stranger"]["public"], client_key=keys["client"]["secret"]),
    }[who]
    started = time.monotonic()
    with pytest.raises(rlbench.Unauthorized) as refused:
        rlbench.connect(address, access="reset", timeout=10, **credentials)
    assert refused.value.code == rlbench.ErrorCode.UNAUTHORIZED and refused.value.fatal
    assert time.monotonic() - started < 5  # refused by the handshake, not by the deadline
    with rlbench.connect(
        address, access="reset", timeout=10, server_key=keys["server"]["public"], client_key=keys["client"]["secret"]
    ) as session:
        assert session.reset() == 0  # and the server goes on serving


def test_a_tcp_server_will_not_start_without_keys():
    result = subprocess.run(
        serve_command("kakade-two-state-v1", "--listen", "tcp://127.0.0.1:*"),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2 and "--curve-secret" in result.stderr


def test_a_client_killed_mid_call_leaves_no_session_behind(listen):
    address = listen("mountain-car-v1", "--max-sessions", "1", "--budget", "1000000", "--max-batch", "200000")
    # A seeded batch of 200,000 samples keeps the server busy for a while; the client dies meanwhile.
    script = (
        "import sys, numpy as np, rlbench\n"
        "from rlbench.protocol.wire import encode\n"
        f"s = rlbench.connect({address!r}, access='seeded-generative')\n"
        "n = 200_000\n"
        "s._transport.send(encode({'type': 'sample', 'id': 9, 'states': np.zeros((n, 2)),\n"
        "    'actions': np.zeros(n, dtype=np.int64), 'seeds': np.arange(n, dtype=np.uint64)}))\n"
        "print('sent', flush=True)\n"
        "sys.stdin.read()\n"
    )
    client = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert client.stdout.readline() == "sent\n"
    client.kill()
    client.wait(timeout=10)
    # With room for one session only, a leaked session would make this hello a limit_exceeded.
    with rlbench.connect(address, access="reset", timeout=60) as session:
        assert session.reset().shape == (2,)


def resident_kibibytes(pid: int, field: str = "VmRSS") -> int:
    """The process's resident memory now (VmRSS), or at its peak (VmHWM)."""
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith(f"{field}:"))


MEMORY_BOUND_KIB = 2 * 1024  # 2 KiB a session; measured: about 0.2 MiB in all


def test_a_thousand_sessions_opened_and_closed_leave_the_memory_bounded(tmp_path):
    process, address = start_listening("mountain-car-v1", f"ipc://{tmp_path}/cycles.sock", "--max-sessions", "5")

    def cycle(number: int) -> None:
        session = rlbench.connect(address, access="reset", timeout=10)
        session.reset(), session.step(number % 3)
        if number % 2:
            session.close()  # polite
        else:
            session._transport.close()  # vanishes without a word; the server must notice

    for number in range(100):  # warm-up: allocator pools, imports, caches
        cycle(number)
    before = resident_kibibytes(process.pid)
    for number in range(1000):
        cycle(number)
    growth = resident_kibibytes(process.pid) - before
    print(f"server RSS grew by {growth} KiB over 1000 sessions")
    assert growth < MEMORY_BOUND_KIB
    stop(process)


def test_a_stopping_server_tells_its_sessions_and_then_exits(tmp_path):
    process, address = start_listening("kakade-two-state-v1", f"ipc://{tmp_path}/stopping.sock")
    session = rlbench.connect(address, access="reset", timeout=10)
    session.reset()
    process.send_signal(signal.SIGTERM)
    time.sleep(0.5)
    assert process.poll() is None  # still waiting for its open session
    with pytest.raises(rlbench.ServerClosing) as closing:
        session.step(0)
    assert closing.value.fatal and session.closed
    assert process.wait(timeout=10) == 0
    assert "Traceback" not in process.stderr.read()


def test_a_second_signal_stops_the_server_at_once(tmp_path):
    process, address = start_listening("kakade-two-state-v1", f"ipc://{tmp_path}/impatient.sock")
    session = rlbench.connect(address, access="reset", timeout=0.5)
    session.reset()
    process.send_signal(signal.SIGTERM)
    time.sleep(0.3)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=3) == 0
    session.close()  # the server is gone: close gives up after the deadline


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    bodies=st.lists(
        st.one_of(
            st.binary(max_size=64),
            st.builds(
                lambda kind, fields: encode({"type": kind, **fields}),
                st.sampled_from(["hello", "sample", "step", "reset", "evaluate", "act", "start", "tables", "x"]),
                st.dictionaries(
                    st.text(max_size=8),
                    st.one_of(
                        st.none(),
                        st.integers(-(2**63), 2**63 - 1),
                        st.floats(),
                        st.text(max_size=8),
                        st.lists(st.integers(-5, 5), max_size=4),
                    ),
                    max_size=4,
                ),
            ),
        ),
        min_size=1,
        max_size=5,
    )
)
def test_fuzzed_messages_get_typed_answers_and_spare_other_sessions(listen_once, bodies):
    address, bystander = listen_once
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(address)
    for body in bodies:
        socket.send(body)
        assert socket.poll(5000), "the server did not answer"
        reply = decode(socket.recv())
        assert reply["type"] != "error" or reply["code"] in {code.value for code in rlbench.ErrorCode}
        assert reply.get("code") != "internal_error"
    socket.close()
    context.term()
    bystander.ping()


@pytest.fixture(scope="module")
def listen_once(tmp_path_factory):
    """One server for every fuzz example, and a bystander session that must survive them all."""
    process, address = start_listening("mountain-car-v1", f"ipc://{tmp_path_factory.mktemp('fuzz')}/fuzz.sock")
    bystander = rlbench.connect(address, access="reset", timeout=10)
    bystander.reset()
    yield address, bystander
    bystander.close()
    stop(process)


# ---- one client must not hurt the others (issue: protocol conformance) -------------------------


def test_an_ipc_address_without_a_server_fails_at_once_and_says_so(tmp_path):
    with pytest.raises(rlbench.protocol.errors.ConnectionClosed, match="no server listens at .* does not exist"):
        rlbench.connect(f"ipc://{tmp_path}/nobody.sock", access="reset")


def test_a_silent_socket_fails_the_handshake_within_the_connect_deadline(tmp_path, monkeypatch):
    context = zmq.Context()
    silent = context.socket(zmq.ROUTER)
    silent.bind(f"ipc://{tmp_path}/silent.sock")
    monkeypatch.setattr(rlbench.zmq_transport, "CONNECT_TIMEOUT", 0.5)
    transport = rlbench.zmq_transport.ZmqTransport(f"ipc://{tmp_path}/silent.sock", None, connect_timeout=0.5)
    transport.send(b"\x81\xa4type\xa4ping")
    with pytest.raises(rlbench.protocol.errors.TimedOut, match="no server answered at .* within 0.5 s"):
        transport.recv()
    silent.close(linger=0)
    context.term()


def test_a_tcp_client_without_keys_is_told_the_variables_are_unset(listen, keys, monkeypatch):
    monkeypatch.delenv("RLBENCH_SERVER_KEY", raising=False)
    monkeypatch.delenv("RLBENCH_CLIENT_KEY", raising=False)
    address = listen("kakade-two-state-v1", *keys["options"], address="tcp://127.0.0.1:*")
    with pytest.raises((rlbench.protocol.errors.Unauthorized, rlbench.protocol.errors.TimedOut), match="are unset"):
        rlbench.connect(address, access="reset", timeout=5)


@pytest.mark.parametrize("identity", [b"mine", b"\x01\x00\x00\x00\x01"])
def test_a_client_set_routing_identity_never_reaches_a_session(listen, identity):
    """With ROUTER_HANDOVER off and client-set identities refused, a client cannot take over a session."""
    address = listen("kakade-two-state-v1")
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.setsockopt(zmq.ROUTING_ID, identity)
    socket.connect(address)
    socket.send(encode({"type": "hello", "id": 1, "protocol": [1], "access": "reset"}))
    assert socket.poll(10_000)
    reply = decode(socket.recv())
    assert reply["code"] == "invalid_argument" and reply["fatal"] is True and reply["id"] == 1
    assert "ROUTING_ID" in reply["message"]
    socket.close(linger=0)
    context.term()


def test_sessions_of_clients_that_close_are_free_for_the_next_at_once(listen):
    """SPEC 2.3: 300 hello-and-close cycles against --max-sessions 5 are never refused."""
    address = listen("kakade-two-state-v1", "--max-sessions", "5")
    for _ in range(300):
        with rlbench.connect(address, access="reset", timeout=10) as session:
            assert session.access == "reset"


def test_a_refusal_at_max_sessions_carries_the_id_and_the_type(listen):
    address = listen("kakade-two-state-v1", "--max-sessions", "1")
    holder = rlbench.connect(address, access="reset", timeout=10)
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.connect(address)
    started = time.monotonic()
    socket.send(encode({"type": "hello", "id": 1, "protocol": [1], "access": "reset"}))
    assert socket.poll(10_000)
    reply = decode(socket.recv())
    assert reply["code"] == "limit_exceeded" and reply["id"] == 1 and reply["in_reply_to"] == "hello"
    assert time.monotonic() - started >= 0.9  # it waited its second for the session to end
    socket.close(linger=0)
    context.term()
    holder.close()


def hostile_bodies() -> dict[str, bytes]:
    """The largest and costliest messages a hostile client may send a default server."""
    return {
        "map of 1.5M distinct keys": msgpack.packb({"type": "ping", **{f"{i:x}": 0 for i in range(1_500_000)}}),
        "200,000 nested lists": msgpack.packb({"type": "ping", "x": [[1]] * 200_000}),
        "the most short strings allowed": msgpack.packb(
            {"type": "ping", "x": [f"{i % 100:02d}" for i in range(wire.MAX_REQUEST_VALUES - 5)]}
        ),
        "64 MiB of bytes": msgpack.packb({"type": "ping", "x": b"x" * (wire.MAX_FRAME_BYTES - 100)}),
    }


def test_a_hostile_client_costs_bounded_memory_and_spares_a_bystander(tmp_path, capsys):
    """Decoding is bounded (SPEC 3.1): measured, the bystander's worst ping and the server's peak memory."""
    server, address = start_listening("mountain-car-v1", f"ipc://{tmp_path}/hostile.sock")
    bystander = rlbench.connect(address, access="reset", timeout=30)
    bystander.reset()
    latencies, stop_pinging = [], threading.Event()

    def ping_forever():
        while not stop_pinging.is_set():
            started = time.monotonic()
            bystander.ping()
            latencies.append(time.monotonic() - started)
            time.sleep(0.005)

    pinger = threading.Thread(target=ping_forever)
    pinger.start()
    context = zmq.Context()
    hostile = context.socket(zmq.DEALER)
    hostile.connect(address)
    answers = {}
    for name, body in hostile_bodies().items():
        for _ in range(3):
            hostile.send(body)
            assert hostile.poll(60_000), name
            answers[name] = decode(hostile.recv())
    stop_pinging.set()
    pinger.join()
    peak_mb = resident_kibibytes(server.pid, "VmHWM") / 1024
    with capsys.disabled():
        print(
            f"\nhostile client: bystander's worst ping {max(latencies) * 1000:.0f} ms over {len(latencies)} "
            f"pings; server peak resident {peak_mb:.0f} MB"
        )
    assert answers["map of 1.5M distinct keys"]["code"] == "malformed_message"
    assert answers["200,000 nested lists"]["code"] == "malformed_message"
    assert answers["the most short strings allowed"]["type"] == "pong"
    assert answers["64 MiB of bytes"]["type"] == "pong"
    assert max(latencies) < 5.0 and peak_mb < 1024  # generous: measured about 0.3 s and 280 MB
    bystander.step(0)
    hostile.close(linger=0)
    context.term()
    bystander.close()
    stop(server)


def test_a_malformed_curve_key_is_a_value_error_that_names_the_format(tmp_path):
    with pytest.raises(ValueError, match="40 characters of Z85"):
        rlbench.zmq_transport.ZmqTransport("tcp://127.0.0.1:1", server_key="short", client_key="short")


def test_a_large_message_past_max_sessions_is_refused_at_once_not_held(listen):
    """Waiting for a free session holds at most 1 MiB of messages: a hostile client's large frames are
    answered at once instead of being kept in memory for a second."""
    address = listen("kakade-two-state-v1", "--max-sessions", "1")
    holder = rlbench.connect(address, access="reset", timeout=10)
    context = zmq.Context()
    socket = context.socket(zmq.DEALER)
    socket.connect(address)
    started = time.monotonic()
    socket.send(encode({"type": "hello", "id": 2, "protocol": [1], "access": "reset", "x": b"\0" * (2 << 20)}))
    assert socket.poll(10_000)
    reply = decode(socket.recv())
    assert reply["code"] == "limit_exceeded" and reply["id"] == 2 and time.monotonic() - started < 0.8
    socket.close(linger=0)
    context.term()
    holder.close()

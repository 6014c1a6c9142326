"""Replies are bounded too: `max_reply` (SPEC.md 2.1, 8), and a refused call changes nothing.

A call whose reply would exceed `max_reply` gets `limit_exceeded` with its `id` and type, spends no
sample, moves no hidden state and draws nothing from the session's training stream; no reply the
server sends is larger, over a pipe or over ZeroMQ.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import zmq
from test_bad_input import RawServer, hello
from test_zmq import start_listening, stop

from rlbench.protocol.wire import decode, encode
from rlbench_server.testing import in_process, serve_command


def answer(session, message: dict) -> tuple[dict, int]:
    """The reply to `message` and its size on the wire."""
    body = session.respond(encode(message))
    return decode(body), len(body)


def opened(problem: str, access: str, instances: int = 1, **config):
    session = in_process(problem, **config)
    welcome, _ = answer(session, hello(access, instances=instances))
    assert welcome["type"] == "welcome", welcome
    return session


def test_a_start_too_large_to_send_spends_nothing_and_draws_nothing():
    refused = opened("mountain-car-v1", "generative", max_reply=4096)
    reply, size = answer(refused, {"type": "start", "id": 7, "count": 1000})
    assert reply["code"] == "limit_exceeded" and reply["id"] == 7 and reply["in_reply_to"] == "start"
    assert size <= 4096 and refused.budget.used == 0 and refused.budget.counts["start"] == 0
    after, _ = answer(refused, {"type": "start", "count": 3})
    untouched = opened("mountain-car-v1", "generative", max_reply=4096)
    alone, _ = answer(untouched, {"type": "start", "count": 3})
    assert after["states"].tolist() == alone["states"].tolist()  # the refused draw was rewound
    assert refused.budget.used == 3


def test_a_sample_too_large_to_send_spends_nothing():
    session = opened("mountain-car-v1", "seeded-generative", max_reply=4096)
    states = np.tile([-0.5, 0.0], (500, 1))
    reply, _ = answer(
        session,
        {
            "type": "sample",
            "id": "s",
            "states": states,
            "actions": np.zeros(500, np.int64),
            "seeds": np.arange(500, dtype=np.uint64),
        },
    )
    assert reply["code"] == "limit_exceeded" and reply["id"] == "s" and reply["in_reply_to"] == "sample"
    assert session.budget.used == 0


def test_a_reset_too_large_to_send_starts_no_episode():
    session = opened("mountain-car-v1", "reset", instances=1000, max_reply=4096)
    reply, _ = answer(session, {"type": "reset"})
    assert reply["code"] == "limit_exceeded" and session.budget.used == 0
    reply, _ = answer(session, {"type": "step", "actions": np.zeros(1000, np.int64)})
    assert reply["code"] == "out_of_sequence"  # no episode was started


def test_a_trace_welcome_too_large_refuses_the_hello_and_the_client_may_retry():
    session = in_process("mountain-car-v1", max_reply=4096)
    reply, _ = answer(session, hello("trace", instances=1000, id=1))
    assert reply["code"] == "limit_exceeded" and reply["fatal"] is False and reply["id"] == 1
    welcome, _ = answer(session, hello("trace", instances=10))
    assert welcome["type"] == "welcome" and len(welcome["observations"]) == 10


def test_tables_larger_than_max_reply_are_refused():
    session = opened("mccallum-maze-v1", "explicit", max_reply=1024)
    reply, size = answer(session, {"type": "tables", "id": 2})
    assert reply["code"] == "limit_exceeded" and reply["id"] == 2 and size <= 1024
    assert answer(session, {"type": "ping"})[0] == {"type": "pong"}


def test_an_id_too_large_to_echo_is_refused_without_it():
    session = opened("kakade-two-state-v1", "reset")
    reply, _ = answer(session, {"type": "ping", "id": "x" * 300})
    assert reply["code"] == "invalid_argument" and "id" not in reply and reply["in_reply_to"] == "ping"
    assert answer(session, {"type": "ping", "id": "x" * 200})[0]["id"] == "x" * 200


def test_error_messages_quoting_the_client_stay_short():
    session = in_process("kakade-two-state-v1", max_reply=1024)
    reply, size = answer(session, {"type": "é" * 10_000})
    assert reply["code"] == "unknown_message" and reply["in_reply_to"] == "é" * 32 and size <= 1024


def test_a_server_whose_evaluation_replies_cannot_fit_refuses_to_start():
    result = subprocess.run(
        serve_command("mountain-car-v1", "--max-reply", "4096", "--episodes", "1000"),
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert result.returncode != 0 and "max_reply" in result.stderr and "observe" in result.stderr


@pytest.mark.parametrize("transport", ["pipe", "ipc"])
def test_no_reply_exceeds_max_reply_on_any_transport(transport, tmp_path):
    """The issue's case: helicopter-hover with a batch limit above what a frame can carry."""
    options = ("--max-batch", "300000", "--max-reply", "1048576", "--budget", "400000")
    messages = [
        hello("generative", id=1),
        {"type": "start", "id": 2, "count": 200_000},
        {"type": "start", "id": 3, "count": 10},
        {"type": "evaluate", "id": 4},
    ]
    if transport == "pipe":
        server = RawServer("helicopter-hover-v1", *options)
        bodies = []
        for message in messages:
            server.send_message(message)
            bodies.append(server.recv_frame())
        server.kill()
    else:
        process, address = start_listening("helicopter-hover-v1", f"ipc://{tmp_path}/h.sock", *options)
        context = zmq.Context()
        socket = context.socket(zmq.DEALER)
        socket.connect(address)
        bodies = []
        for message in messages:
            socket.send(encode(message))
            assert socket.poll(30_000), "no reply"
            bodies.append(socket.recv())
        socket.close(linger=0)
        context.term()
        stop(process)
    replies = [decode(body) for body in bodies]
    assert replies[1]["code"] == "limit_exceeded" and replies[1]["id"] == 2 and replies[1]["in_reply_to"] == "start"
    assert replies[2]["type"] == "start_reply" and replies[3]["type"] == "observe"
    assert max(len(body) for body in bodies) <= 1048576

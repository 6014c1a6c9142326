"""The shared protocol test vectors (protocol/vectors/*.json, see its README.md).

For every vector: decoding its hex gives its logical value, and encoding the logical value
gives exactly its hex; every invalid vector is refused with the error it names. Then the
vectors are held against the real peers: the Python client must send the request vectors
byte for byte, and the server's replies must have the same shape (keys in the same order,
the same kinds of values, ndarrays of the same dtype and rank) as the reply vectors.

This file reads the JSON conventions on its own, as the C and Rust clients do; it does not
import generate.py except to check that the files are what it generates.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
from pathlib import Path

import msgpack
import numpy as np
import pytest

import rlbench
from rlbench.protocol import spaces, wire
from rlbench.protocol.errors import FrameTooLarge, MalformedMessage, TruncatedFrame
from rlbench_server import registry
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import GenerativeProblem, Transition
from rlbench_server.replies import error_reply
from rlbench_server.session import Session

VECTORS = Path(__file__).resolve().parents[1] / "protocol" / "vectors"
FILES = ("values.json", "messages.json", "frames.json", "invalid.json")
ERRORS = {"malformed_message": MalformedMessage, "frame_too_large": FrameTooLarge, "truncated": TruncatedFrame}


def load(name: str) -> list[dict]:
    return json.loads((VECTORS / name).read_text(encoding="utf-8"))["vectors"]


VALUES, MESSAGES, FRAMES, INVALID = (load(name) for name in FILES)
BY_NAME = {v["name"]: v for v in MESSAGES}


def names(vectors: list[dict]) -> list[str]:
    return [v["name"] for v in vectors]


# ---- the JSON conventions ------------------------------------------------------------------


def from_json(obj):
    """A logical JSON value as the Python value rlbench.protocol.wire encodes (README.md, "JSON conventions")."""
    if isinstance(obj, dict):
        if len(obj) == 1:
            ((key, inner),) = obj.items()
            if key == "$ndarray":
                assert inner["dtype"] in wire.DTYPE_CODES, inner["dtype"]
                data = [float(x) if isinstance(x, str) else x for x in inner["data"]]
                return np.array(data, dtype=inner["dtype"]).reshape(inner["shape"])
            if key == "$bin":
                return bytes.fromhex(inner)
            if key == "$ext":
                return wire.Extension(inner["code"], bytes.fromhex(inner["hex"]))
            if key == "$float":
                assert inner in ("inf", "-inf", "nan"), inner
                return float(inner)
            assert not key.startswith("$"), f"unknown wrapper {key}"
        return {key: from_json(value) for key, value in obj.items()}
    if isinstance(obj, list):
        return [from_json(value) for value in obj]
    return obj


def assert_same(actual, expected, path: str = "$") -> None:
    """Equal in type, value and order: ndarrays by dtype, shape and values (NaN and -0.0 aware)."""
    if isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray), f"{path}: expected an ndarray, got {type(actual).__name__}"
        assert actual.dtype.name == expected.dtype.name, f"{path}: dtype {actual.dtype} != {expected.dtype}"
        assert actual.shape == expected.shape, f"{path}: shape {actual.shape} != {expected.shape}"
        if expected.dtype.kind == "f":
            assert np.array_equal(actual, expected, equal_nan=True), f"{path}: {actual!r} != {expected!r}"
            assert np.array_equal(np.signbit(actual), np.signbit(expected)), f"{path}: signs differ"
        else:
            assert np.array_equal(actual, expected), f"{path}: {actual!r} != {expected!r}"
    elif isinstance(expected, dict):
        assert isinstance(actual, dict), f"{path}: expected a map, got {type(actual).__name__}"
        assert list(actual) == list(expected), f"{path}: keys {list(actual)} != {list(expected)} (order matters)"
        for key in expected:
            assert_same(actual[key], expected[key], f"{path}.{key}")
    elif isinstance(expected, list):
        assert isinstance(actual, list), f"{path}: expected an array, got {type(actual).__name__}"
        assert len(actual) == len(expected), f"{path}: length {len(actual)} != {len(expected)}"
        for index, (a, e) in enumerate(zip(actual, expected)):
            assert_same(a, e, f"{path}[{index}]")
    elif isinstance(expected, float):
        assert type(actual) is float, f"{path}: expected a float, got {type(actual).__name__}"
        if math.isnan(expected):
            assert math.isnan(actual), f"{path}: {actual!r} is not NaN"
        else:
            assert actual == expected and math.copysign(1, actual) == math.copysign(1, expected), (
                f"{path}: {actual!r} != {expected!r}"
            )
    elif isinstance(expected, wire.Extension):
        assert isinstance(actual, wire.Extension), f"{path}: expected an extension, got {type(actual).__name__}"
        assert (actual.code, actual.data) == (expected.code, expected.data), f"{path}: {actual} != {expected}"
    else:  # nil, bool, int, str, bytes: bool is not int here
        assert type(actual) is type(expected) and actual == expected, f"{path}: {actual!r} != {expected!r}"


VALUE_PREFIX = bytes.fromhex("82") + msgpack.packb("type") + msgpack.packb("value") + msgpack.packb("value")


def decode_value(body: bytes):
    """A bare value decoded exactly as rlbench.protocol.wire decodes a field: as `value` of a message."""
    return wire.decode(VALUE_PREFIX + body)["value"]


def read_stream(data: bytes, error: type[Exception] | None = None) -> list[bytes]:
    """The frame bodies a StreamTransport over a pipe reads from `data`; with `error`, the stream must end in it."""
    read_fd, write_fd = os.pipe()
    os.write(write_fd, data)
    os.close(write_fd)
    transport = wire.StreamTransport(read_fd, os.open(os.devnull, os.O_WRONLY))
    frames: list[bytes] = []
    try:
        if error is None:
            while (body := transport.recv()) is not None:
                frames.append(body)
        else:
            with pytest.raises(error):
                while (body := transport.recv()) is not None:
                    frames.append(body)
    finally:
        transport.close()
    return frames


def sent_through_pipe(body: bytes) -> bytes:
    """The bytes StreamTransport.send puts on a pipe for one body."""
    read_fd, write_fd = os.pipe()
    transport = wire.StreamTransport(os.open(os.devnull, os.O_RDONLY), write_fd)
    transport.send(body)
    transport.close()
    with os.fdopen(read_fd, "rb") as reader:
        return reader.read()


# ---- the files themselves -------------------------------------------------------------------


@pytest.mark.parametrize("name", FILES)
def test_file_is_well_formed(name):
    document = json.loads((VECTORS / name).read_text(encoding="utf-8"))
    assert document["format"] == "rlbench-protocol-vectors/1"
    assert document["protocol"] == 1
    vectors = document["vectors"]
    assert len(names(vectors)) == len(set(names(vectors))), "names must be unique"
    for vector in vectors:
        assert vector["name"] and vector["description"]
        for hex_text in [vector["hex"], *vector.get("also_decodes_from", []), *vector.get("frames", [])]:
            assert hex_text == hex_text.lower() and len(hex_text) % 2 == 0
            bytes.fromhex(hex_text)


def test_generator_reproduces_the_files():
    """generate.py and the committed files agree: nobody edited a file by hand, and the generator runs."""
    spec = importlib.util.spec_from_file_location("rlbench_vectors_generate", VECTORS / "generate.py")
    generate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generate)
    for name, text in generate.render().items():
        assert (VECTORS / name).read_text(encoding="utf-8") == text, f"{name} differs from generate.py's output"


# ---- values.json -------------------------------------------------------------------------------


@pytest.mark.parametrize("vector", VALUES, ids=names(VALUES))
def test_value_decodes(vector):
    assert_same(decode_value(bytes.fromhex(vector["hex"])), from_json(vector["value"]))


@pytest.mark.parametrize("vector", VALUES, ids=names(VALUES))
def test_value_encodes(vector):
    assert wire.encode(from_json(vector["value"])).hex() == vector["hex"]


ALTERNATIVES = [(v, alt) for v in VALUES for alt in v.get("also_decodes_from", [])]


@pytest.mark.parametrize("vector,alternative", ALTERNATIVES, ids=[f"{v['name']}-{alt}"[:60] for v, alt in ALTERNATIVES])
def test_value_alternative_encoding_decodes(vector, alternative):
    assert alternative != vector["hex"]
    assert_same(decode_value(bytes.fromhex(alternative)), from_json(vector["value"]))


# ---- messages.json -----------------------------------------------------------------------------


@pytest.mark.parametrize("vector", MESSAGES, ids=names(MESSAGES))
def test_message_decodes(vector):
    assert_same(wire.decode(bytes.fromhex(vector["hex"])), from_json(vector["message"]))


@pytest.mark.parametrize("vector", MESSAGES, ids=names(MESSAGES))
def test_message_encodes(vector):
    message = from_json(vector["message"])
    assert list(message)[0] == "type"
    if "id" in message:
        assert list(message)[1] == "id", "the id comes right after type"
    assert wire.encode(message).hex() == vector["hex"]


# ---- frames.json -------------------------------------------------------------------------------


@pytest.mark.parametrize("vector", FRAMES, ids=names(FRAMES))
def test_frame(vector):
    data = bytes.fromhex(vector["hex"])
    body = data[4:]
    assert int.from_bytes(data[:4], "big") == len(body)
    assert read_stream(data) == [body], "one frame, then a clean end of stream"
    assert sent_through_pipe(body) == data
    assert wire.frame(body) == data
    if vector["message"] is None:
        with pytest.raises(ERRORS[vector["body_error"]]):
            wire.decode(body)
    else:
        assert_same(wire.decode(body), from_json(vector["message"]))
        assert wire.frame(wire.encode(from_json(vector["message"]))) == data


# ---- invalid.json ------------------------------------------------------------------------------


@pytest.mark.parametrize("vector", INVALID, ids=names(INVALID))
def test_invalid(vector):
    data = bytes.fromhex(vector["hex"])
    error = ERRORS[vector["error"]]
    if vector["input"] == "body":
        assert vector["error"] == "malformed_message"
        with pytest.raises(error):
            wire.decode(data)
    else:
        assert vector["input"] == "stream"
        assert read_stream(data, error) == [bytes.fromhex(f) for f in vector["frames"]]


# ---- the request vectors are what the Python client sends --------------------------------------


class ScriptedTransport:
    """Answers each request with the next scripted reply and records what the client sent."""

    def __init__(self, replies: list[str]):
        self.replies = [bytes.fromhex(BY_NAME[name]["hex"]) for name in replies]
        self.sent: list[bytes] = []

    def send(self, body: bytes) -> None:
        self.sent.append(body)

    def recv(self) -> bytes | None:
        return self.replies.pop(0) if self.replies else None

    def close(self) -> None:
        pass


def message(name: str):
    return from_json(BY_NAME[name]["message"])


def _explicit_conversation(transport):
    session = rlbench.Session(transport, "explicit", instances=1)
    session.ping()
    session.tables()
    session.start_batch(seeds=message("start_seeds")["seeds"].tolist())
    sample = message("sample_seeded")
    session.sample_batch(sample["states"], sample["actions"], seeds=sample["seeds"].tolist())
    session.reset_batch()
    session.step_batch(message("step")["actions"])
    actions = iter([message("act")["actions"], message("act_last")["actions"]])
    session.evaluate_batch(lambda observations, episodes, step: next(actions))
    session.close()


def _factored_conversation(transport):
    session = rlbench.Session(transport, "explicit")
    session.factored()


def _composite_conversation(transport):
    session = rlbench.Session(transport, "reset")
    session.reset()
    session.step((3, np.array([1, 0], dtype=np.int8)))


def _generative_conversation(transport):
    session = rlbench.Session(transport, "generative", instances=3)
    session.start_batch(count=2)
    sample = message("sample")
    session.sample_batch(sample["states"].tolist(), sample["actions"].tolist())
    session.reset_batch([0, 2])


def _trace_conversation(transport):
    session = rlbench.Session(transport, "trace", instances=2, protocol=[1, 2])
    session.step_batch([2, 0])
    session.evaluate_batch(lambda *args: pytest.fail("under trace the policy is never called"))


CONVERSATIONS = {
    # (requests the client must send, replies the scripted server gives, the script)
    "explicit": (
        [
            "hello",
            "ping",
            "tables",
            "start_seeds",
            "sample_seeded",
            "reset",
            "step",
            "evaluate",
            "act",
            "act_last",
            "close",
        ],
        [
            "welcome_discrete",
            "pong",
            "tables_reply",
            "start_reply_discrete",
            "sample_reply_discrete",
            "reset_reply_discrete",
            "step_reply_discrete",
            "observe",
            "observe_after_act",
            "result",
            "close_reply",
        ],
        _explicit_conversation,
    ),
    "factored": (["hello", "factored"], ["welcome_factored_spaces", "factored_reply"], _factored_conversation),
    "composite": (
        ["hello_reset", "reset_composite", "step_tuple"],
        ["welcome_composite", "reset_reply_dict", "step_reply_dict"],
        _composite_conversation,
    ),
    "generative": (
        ["hello_generative", "start_count", "sample", "reset_instances"],
        ["welcome_box", "start_reply_box", "sample_reply_box", "reset_reply_box"],
        _generative_conversation,
    ),
    "trace": (
        ["hello_trace", "step_trace", "evaluate_trace"],
        ["welcome_trace", "step_reply_box", "result_trace"],
        _trace_conversation,
    ),
}
CLIENT_REQUESTS = [
    (conversation, name) for conversation, (requests, _, _) in CONVERSATIONS.items() for name in requests
]
NOT_SENT_BY_THE_CLIENT = {"ping_without_id"}


@pytest.fixture(scope="module")
def client_requests() -> dict[str, bytes]:
    sent = {}
    for requests, replies, script in CONVERSATIONS.values():
        transport = ScriptedTransport(replies)
        script(transport)
        assert len(transport.sent) == len(requests), [wire.decode(b)["type"] for b in transport.sent]
        sent.update(zip(requests, transport.sent))
    return sent


def test_every_request_vector_is_scripted():
    requests = {v["name"] for v in MESSAGES if v["direction"] == "request"}
    assert requests - NOT_SENT_BY_THE_CLIENT == {name for _, name in CLIENT_REQUESTS}


@pytest.mark.parametrize("conversation,name", CLIENT_REQUESTS, ids=[name for _, name in CLIENT_REQUESTS])
def test_python_client_sends_the_request_vector(client_requests, conversation, name):
    assert client_requests[name].hex() == BY_NAME[name]["hex"]


# ---- the reply vectors have the shape of what the server sends ---------------------------------


def shape(value):
    """What a peer's decoder relies on: map keys in order, kinds of values, ndarray dtype and rank."""
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.name, value.ndim)
    if isinstance(value, dict):
        return ("map", tuple((key, shape(item)) for key, item in value.items()))
    if isinstance(value, list):
        return ("array", tuple(sorted({repr(shape(item)) for item in value})))
    return type(value).__name__


class CompositeSpaces(GenerativeProblem):
    """A Dict observation and a Tuple action, so composite batches have a server conversation."""

    id, version = "composite-spaces", 1
    observation_space = state_space = spaces.Dict(
        {
            "position": spaces.Box(np.full(2, -1.0, dtype=np.float32), np.full(2, 1.0, dtype=np.float32)),
            "mode": spaces.Discrete(3, start=-1),
        }
    )
    action_space = spaces.Tuple((spaces.Discrete(4), spaces.MultiBinary(2)))
    discount, horizon, reward_range = 1.0, 5, (0.0, 4.0)

    def start(self, rng):
        state = {"position": np.array([0.5, -0.25], dtype=np.float32), "mode": -1}
        return state, state

    def sample(self, state, action, rng):
        choice, bits = action
        state = {"position": state["position"], "mode": int(bits[0])}
        return Transition(state, state, float(choice + bits[1]), False)


def _session(problem: str, kwargs: dict | None = None, **config) -> Session:
    config.setdefault("eval_secret", bytes(32))
    return Session(Hosted(registry.make(problem, **(kwargs or {}))), SessionConfig(**config))


def _request(name: str) -> dict:
    """A request vector as the server receives it (decoded from its bytes)."""
    return wire.decode(bytes.fromhex(BY_NAME[name]["hex"]))


def _server_replies() -> dict[str, dict]:
    replies = {}
    kakade = _session("kakade-two-state-v1", evaluation_episodes=4, seed=1)
    for request, reply in [
        ("hello", "welcome_discrete"),
        ("ping", "pong"),
        ("ping_without_id", "pong_without_id"),
        ("tables", "tables_reply"),
        ("start_seeds", "start_reply_discrete"),
        ("sample_seeded", "sample_reply_discrete"),
        ("reset", "reset_reply_discrete"),
        ("step", "step_reply_discrete"),
        ("evaluate", "observe"),
        ("act", "observe_after_act"),
    ]:
        replies[reply] = kakade.handle(_request(request))
    observe = replies["observe_after_act"]
    while observe["step"] < kakade.problem.horizon - 1:
        observe = kakade.handle({"type": "act", "actions": np.zeros(len(observe["episodes"]), dtype=np.int64)})
    replies["result"] = kakade.handle(_request("act_last"))
    replies["close_reply"] = kakade.handle(_request("close"))

    composite = Session(Hosted(CompositeSpaces()), SessionConfig(eval_secret=bytes(32), evaluation_episodes=4))
    for request, reply in [
        ("hello_reset", "welcome_composite"),
        ("reset_composite", "reset_reply_dict"),
        ("step_tuple", "step_reply_dict"),
    ]:
        replies[reply] = composite.handle(_request(request))

    ring = _session("sysadmin-ring-v1", {"n": 2}, evaluation_episodes=4)
    replies["welcome_factored_spaces"] = ring.handle(_request("hello"))
    replies["factored_reply"] = ring.handle(_request("factored"))

    car = _session("mountain-car-v1", seed=1, budget=100000)
    for request, reply in [
        ("hello_generative", "welcome_box"),
        ("start_count", "start_reply_box"),
        ("sample", "sample_reply_box"),
        ("reset_instances", "reset_reply_box"),
    ]:
        replies[reply] = car.handle(_request(request))

    trace = _session("mountain-car-v1", budget=2)
    for request, reply in [
        ("hello_trace", "welcome_trace"),
        ("step_trace", "step_reply_box"),
        ("evaluate_trace", "result_trace"),
    ]:
        replies[reply] = trace.handle(_request(request))

    def hello(session: Session, access: str) -> Session:
        assert session.handle({"type": "hello", "protocol": [1], "access": access})["type"] == "welcome"
        return session

    replies["error_out_of_sequence"] = hello(_session("kakade-two-state-v1"), "reset").handle(
        {"type": "step", "id": 7, "actions": np.array([0])}
    )
    replies["error_protocol_mismatch"] = _session("kakade-two-state-v1").handle(
        {"type": "hello", "id": 1, "protocol": [2], "access": "explicit"}
    )
    replies["error_access_denied"] = hello(_session("kakade-two-state-v1"), "generative").handle(
        {"type": "tables", "id": 3}
    )
    replies["error_budget_exhausted"] = hello(_session("kakade-two-state-v1", budget=1), "generative").handle(
        {"type": "sample", "id": 12, "states": np.array([0, 1]), "actions": np.array([0, 0])}
    )
    replies["error_unknown_message"] = _session("kakade-two-state-v1").handle({"type": "teleport", "id": 5})
    replies["error_malformed_message"] = error_reply(MalformedMessage("frame is not valid msgpack"), None)
    replies["error_frame_too_large"] = error_reply(FrameTooLarge("frame too large"), None)

    class Broken:
        def sample_batch(self, states, actions, generators):
            raise ValueError("\u00e9tat inconnu")

    broken = hello(_session("kakade-two-state-v1"), "generative")
    broken.hosted.simulator = Broken()
    replies["error_internal_error"] = broken.handle(
        {"type": "sample", "id": 6, "states": np.array([0]), "actions": np.array([0])}
    )
    return replies


@pytest.fixture(scope="module")
def server_replies() -> dict[str, dict]:
    return _server_replies()


REPLIES = [v for v in MESSAGES if v["direction"] == "reply"]


@pytest.mark.parametrize("vector", REPLIES, ids=names(REPLIES))
def test_server_reply_has_the_shape_of_the_vector(server_replies, vector):
    assert vector["name"] in server_replies, "every reply vector needs a server conversation producing it"
    reply, expected = server_replies[vector["name"]], from_json(vector["message"])
    assert (reply["type"], reply.get("id")) == (expected["type"], expected.get("id"))
    assert shape(reply) == shape(expected)
    if reply["type"] == "error":
        assert (reply["code"], reply["fatal"], reply["in_reply_to"]) == (
            expected["code"],
            expected["fatal"],
            expected["in_reply_to"],
        )

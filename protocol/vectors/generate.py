"""Regenerate the shared protocol test vectors (values.json, messages.json, frames.json, invalid.json).

The JSON files beside this script are the contract every client (Python, C, Rust) checks its
codec against; see README.md for their format. This script holds their logical definitions
and computes the bytes with `rlbench.protocol.wire`, so it is run ONLY when the wire spec changes:
regenerate, then review the diff of the JSON files byte by byte before committing. A change
in the bytes that nobody meant is a wire-format break, not a vector update.

    .venv/bin/python protocol/vectors/generate.py          # rewrite the four JSON files
    .venv/bin/python protocol/vectors/generate.py --check  # exit 1 if a file would change

Every vector is checked before it is written: a valid vector must decode back to its logical
value, and an invalid one must be refused by `rlbench.protocol.wire` with the error it names.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
from pathlib import Path

import msgpack
import numpy as np

from rlbench.protocol import wire
from rlbench.protocol.errors import FrameTooLarge, MalformedMessage, TruncatedFrame

HERE = Path(__file__).resolve().parent
FORMAT = "rlbench-protocol-vectors/1"
WIDTH = 100
"""Containers whose one-line form fits in this many columns are written on one line."""


# ---- logical values <-> JSON ------------------------------------------------------------


def _special(x: float):
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return None


def to_json(value):
    """The JSON form of a Python/numpy value, by the conventions of README.md."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            data = [_special(x) or x for x in value.reshape(-1).tolist()]
        else:
            data = value.reshape(-1).tolist()
        return {"$ndarray": {"dtype": value.dtype.name, "shape": list(value.shape), "data": data}}
    if isinstance(value, (msgpack.ExtType, wire.Extension)):
        return {"$ext": {"code": value.code, "hex": value.data.hex()}}
    if isinstance(value, bytes):
        return {"$bin": value.hex()}
    if isinstance(value, float):
        special = _special(value)
        return {"$float": special} if special else value
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        assert all(isinstance(k, str) for k in value), "vectors use string map keys only"
        assert not (len(value) == 1 and next(iter(value)).startswith("$")), "reserved key"
        return {k: to_json(v) for k, v in value.items()}
    raise TypeError(f"no JSON form for {type(value).__name__}")


def canonical(value) -> str:
    """A text that tells values apart exactly (dtype, shape, -0.0, NaN), for self-checks."""
    return json.dumps(to_json(value), sort_keys=False)


# ---- building values -------------------------------------------------------------------


def nd(data, dtype, shape=None) -> np.ndarray:
    array = np.array(data, dtype=dtype)
    return array.reshape(shape) if shape is not None else array


def i64(*data):
    return nd(list(data), np.int64)


def f64(data, shape=None):
    return nd(data, np.float64, shape)


def ext(code: int, hex_payload: str) -> wire.Extension:
    return wire.Extension(code, bytes.fromhex(hex_payload))


def _ext_as(marker: str, length_bytes: int, payload: bytes) -> str:
    """An ndarray extension in a wider msgpack ext format than the shortest (ext8 c7, ext16 c8, ext32 c9)."""
    return marker + len(payload).to_bytes(length_bytes, "big").hex() + "01" + payload.hex()


ND_0D_HALF = bytes([11, 0, 0, 0, 0, 0, 0, 0]) + struct.pack("<d", 0.5)


NAN, INF = float("nan"), float("inf")

VALUE_PREFIX = msgpack.packb({"type": "value"}, use_bin_type=True)[1:]
"""`"type": "value"` as msgpack: a bare value is decoded by wrapping it into a message."""


def decode_value(body: bytes):
    """Decode a bare msgpack value exactly as rlbench.protocol.wire decodes a field of a message."""
    return wire.decode(b"\x82" + VALUE_PREFIX + msgpack.packb("value") + body)["value"]


# ---- values.json --------------------------------------------------------------------------


def value_vectors() -> list[dict]:
    vectors: list[dict] = []

    def add(name, description, value, also=()):
        vectors.append({"name": name, "description": description, "value": value, "also": list(also)})

    # nil and booleans
    add("nil", "nil", None)
    add("false", "false", False)
    add("true", "true", True)

    # integers: every boundary between msgpack formats
    ints = [
        ("int_0", "zero: positive fixint", 0, ["cc00", "cd0000", "d000", "d30000000000000000"]),
        ("int_1", "positive fixint", 1, ["cf0000000000000001", "d10001"]),
        ("int_127", "largest positive fixint", 127, []),
        ("int_128", "smallest uint8", 128, ["cd0080"]),
        ("int_255", "largest uint8", 255, []),
        ("int_256", "smallest uint16", 256, []),
        ("int_65535", "largest uint16", 65535, []),
        ("int_65536", "smallest uint32", 65536, []),
        ("int_2p32m1", "2**32-1, largest uint32", 2**32 - 1, []),
        ("int_2p32", "2**32, smallest uint64", 2**32, []),
        ("int_2p63m1", "2**63-1, largest int64 (still encoded as uint64: it is non-negative)", 2**63 - 1, []),
        ("int_2p63", "2**63, does not fit int64", 2**63, []),
        ("int_2p64m1", "2**64-1, largest uint64", 2**64 - 1, []),
        ("int_m1", "-1: negative fixint", -1, ["d0ff", "d3ffffffffffffffff"]),
        ("int_m32", "smallest negative fixint", -32, []),
        ("int_m33", "largest int8 outside fixint", -33, []),
        ("int_m128", "smallest int8", -128, []),
        ("int_m129", "largest int16 outside int8", -129, []),
        ("int_m32768", "smallest int16", -32768, []),
        ("int_m32769", "largest int32 outside int16", -32769, []),
        ("int_m2p31", "-2**31, smallest int32", -(2**31), []),
        ("int_m2p31m1", "-2**31-1, largest int64 outside int32", -(2**31) - 1, []),
        ("int_m2p63", "-2**63, smallest int64", -(2**63), []),
    ]
    for name, description, value, also in ints:
        add(name, description, value, also)

    # floats: always float64 on the wire
    add("float_0", "0.0 is a float64, never an integer", 0.0, ["ca00000000"])
    add("float_m0", "-0.0 keeps its sign bit", -0.0)
    add("float_0p5", "0.5, exact in binary", 0.5, ["ca3f000000"])
    add("float_0p1", "0.1, not exact: the float64 nearest 0.1", 0.1)
    add("float_1e300", "1e300, beyond float32 range", 1e300)
    add("float_m2p5", "a negative float", -2.5, ["cac0200000"])
    add("float_inf", 'positive infinity (JSON {"$float": "inf"})', INF, ["ca7f800000"])
    add("float_minf", "negative infinity", -INF)
    add(
        "float_nan",
        "quiet NaN; encoders write 7ff8000000000000, decoders accept any NaN",
        NAN,
        ["cb7ff8000000000001", "cbfff8000000000000", "ca7fc00000"],
    )

    # strings
    add("str_empty", "empty string: fixstr of length 0", "")
    add("str_ascii", "ASCII fixstr", "mountain-car-v1")
    add(
        "str_utf8_2byte",
        "UTF-8 with 2-byte sequences: the length counts bytes, not characters",
        "h\u00e9llo w\u00f6rld",
    )
    add("str_utf8_3byte", "UTF-8 with 3-byte sequences", "\u65e5\u672c\u8a9e")
    add("str_utf8_4byte", "UTF-8 with a 4-byte sequence (outside the BMP)", "dice \U0001f3b2")
    add("str_31", "31 bytes: largest fixstr", "a" * 31)
    add("str_32", "32 bytes: smallest str8", "b" * 32, ["da0020" + "62" * 32])
    add("str_255", "255 bytes: largest str8", "c" * 255)
    add("str_256", "256 bytes: smallest str16", "0123456789abcdef" * 16)

    # binary
    add("bin_empty", "empty binary: bin8 of length 0", b"")
    add("bin_3", "three bytes, bin8", bytes([0x00, 0x7F, 0xFF]))
    add("bin_256", "256 bytes: smallest bin16", bytes(range(256)))

    # arrays and maps
    add("array_empty", "empty array", [])
    add("array_mixed", "fixarray of mixed scalars", [1, -1, 0.5, "a", None, True, b"\x01"])
    add("array_15", "15 elements: largest fixarray", list(range(15)))
    add("array_16", "16 elements: smallest array16", list(range(16)))
    add("map_empty", "empty map", {})
    add(
        "map_order",
        "key order is significant: keys are written in the listed order, not sorted",
        {"z": 1, "a": 2, "m": 3},
    )
    add("map_15", "15 entries: largest fixmap", {f"k{i:02d}": i for i in range(15)})
    add("map_16", "16 entries: smallest map16", {f"k{i:02d}": i for i in range(16)})
    add(
        "nested",
        "maps and arrays nested three deep",
        {"a": [1, [2, {"b": []}]], "c": {"d": {"e": None}}, "f": [[], {}]},
    )

    # unknown extensions pass through undecoded
    add("ext_fixext1", "unknown extension type 2, fixext 1 (decoders keep it as an opaque extension)", ext(2, "ab"))
    add("ext_fixext16", "unknown extension type 127, fixext 16", ext(127, "00112233445566778899aabbccddeeff"))
    add("ext_ext8_3", "unknown extension type 5, ext8 with 3 bytes", ext(5, "010203"))
    add("ext_ext8_empty", "unknown extension type 0, ext8 with no payload", ext(0, ""))

    # ndarrays: every dtype, little-endian, C order
    add("nd_bool", "bool: one byte per element, 0 or 1", nd([True, False, True], np.bool_))
    add("nd_int8", "int8 extremes", nd([-128, -1, 0, 127], np.int8))
    add("nd_uint8", "uint8 extremes", nd([0, 1, 255], np.uint8))
    add("nd_int16", "int16 extremes and a little-endian check (258 = 02 01)", nd([-32768, -2, 258, 32767], np.int16))
    add("nd_uint16", "uint16", nd([0, 258, 65535], np.uint16))
    add("nd_int32", "int32 extremes", nd([-(2**31), -1, 2**31 - 1], np.int32))
    add("nd_uint32", "uint32", nd([0, 0x01020304, 2**32 - 1], np.uint32))
    add("nd_int64", "int64 extremes", nd([-(2**63), -1, 2**63 - 1], np.int64))
    add("nd_uint64", "uint64 extremes (seeds travel as uint64)", nd([0, 7, 2**64 - 1], np.uint64))
    add(
        "nd_float32",
        "float32 with special values; data are exact float32 values",
        nd([0.5, -0.0, -1.25, INF, -INF, NAN], np.float32),
    )
    add("nd_float64", "float64 with special values", nd([0.5, -0.0, 0.1, INF, -INF, NAN], np.float64))
    add(
        "nd_0d_float64",
        "0-d float64: header 4 bytes padded to 8, one element; fixext 16",
        nd(0.5, np.float64),
        [_ext_as("c7", 1, ND_0D_HALF), _ext_as("c9", 4, ND_0D_HALF)],
    )
    add("nd_0d_int8", "0-d int8: 8-byte header, one data byte", nd(-5, np.int8))
    add("nd_empty_1d", "shape (0,): header only, no data; fixext 8", nd([], np.float64))
    add("nd_empty_0x3", "shape (0, 3): 12-byte header padded to 16, no data", nd(np.zeros((0, 3)), np.float32))
    add(
        "nd_empty_large",
        "float64 shape (0, 2**30, 2**29): no elements; 8 bytes times the non-zero dimensions "
        "is 2**62, within the bound of 2**63 - 1",
        nd(np.zeros((0, 2**30, 2**29)), np.float64),
    )
    add("nd_2d_float64", "2-d float64 shape (2, 3), row-major", f64([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    add(
        "nd_2d_int32_padding",
        "2-d int32 shape (2, 1): shape ends at byte 12, 4 zero padding bytes",
        nd([[7], [-7]], np.int32),
    )
    add(
        "nd_3d_int16",
        "3-d int16 shape (2, 2, 3): 16-byte header, no padding",
        nd(np.arange(-6, 6).reshape(2, 2, 3), np.int16),
    )
    add("nd_2d_bool", "2-d bool shape (2, 2)", nd([[True, False], [False, True]], np.bool_))
    add("nd_32_float64", "32 float64 elements: 264-byte payload needs ext16", nd(np.arange(32) / 4, np.float64))
    add(
        "nd_in_array",
        "ndarrays inside an array and a map",
        [nd([1, 2], np.uint8), {"low": f64([-1.2, -0.07]), "high": f64([0.5, 0.07])}],
    )
    return vectors


# ---- messages.json ---------------------------------------------------------------------

SESSION = "2c34ce1df23b838c"
KAKADE = {"id": "kakade-two-state", "version": 1, "name": "kakade-two-state-v1", "kwargs": {}}
MOUNTAIN_CAR = {"id": "mountain-car", "version": 1, "name": "mountain-car-v1", "kwargs": {}}
SYSADMIN_CPD = np.array(
    [
        [[[1 - 0.0238, 0.0238], [0.0, 1.0]], [[1 - 0.0475, 0.0475], [0.0, 1.0]]],
        [[[1 - 0.475, 0.475], [0.0, 1.0]], [[1 - 0.95, 0.95], [0.0, 1.0]]],
    ]
)
"""SysAdmin's transition factor, axes (own, parent, reboot, next)."""

LIMITS = {
    "max_frame": wire.MAX_FRAME_BYTES,
    "max_reply": wire.MAX_FRAME_BYTES,
    "max_batch": 65536,
    "max_instances": 1024,
    "max_checkpoints": 20,
}
PROVENANCE = {
    "server_version": "0.1.0",
    "rlbench_version": "0.1.0",
    "numpy_version": "2.4.6",
    "python_version": "3.11.7",
    "git_commit": "431a0fc70ec99a18edf105b82b229cf35f3d3efc",
}
MC_BOX = {"kind": "box", "low": f64([-1.2, -0.07]), "high": f64([0.5, 0.07])}
OPTIMAL = 17.999468772022254
STAY = 9.999734386011127


def message_vectors() -> list[dict]:
    vectors: list[dict] = []

    def request(name, description, message):
        vectors.append({"name": name, "description": description, "direction": "request", "message": message})

    def reply(name, description, message):
        vectors.append({"name": name, "description": description, "direction": "reply", "message": message})

    # ---- a session with kakade-two-state-v1 at the explicit model, ids in client order
    request(
        "hello",
        "the Python client's hello (id 1): explicit access, one instance",
        {"type": "hello", "id": 1, "protocol": [1], "access": "explicit", "instances": 1, "client": "rlbench-python/1"},
    )
    reply(
        "welcome_discrete",
        "welcome for kakade-two-state-v1 at explicit: Discrete spaces, state space included",
        {
            "type": "welcome",
            "id": 1,
            "protocol": 1,
            "session": SESSION,
            "problem": KAKADE,
            "access": "explicit",
            "offered": ["explicit", "seeded-generative", "generative", "reset", "trace"],
            "spaces": {
                "observation": {"kind": "discrete", "n": 2},
                "action": {"kind": "discrete", "n": 2},
                "state": {"kind": "discrete", "n": 2},
            },
            "reward_range": [0.0, 2.0],
            "discount": 0.9,
            "horizon": 100,
            "budget": 1000000,
            "evaluation_episodes": 4,
            "instances": 1,
            "limits": LIMITS,
            "checkpoint_episodes": 10,
            "explicit_form": "tables",
        },
    )
    request("ping", "ping", {"type": "ping", "id": 2})
    reply("pong", "pong echoes the id right after type", {"type": "pong", "id": 2})
    request("tables", "ask for the explicit description", {"type": "tables", "id": 3})
    reply(
        "tables_reply",
        "the tables of the 2-state MDP: coordinate lists (int64, float64), dense reward, bool terminal",
        {
            "type": "tables_reply",
            "id": 3,
            "num_states": 2,
            "num_actions": 2,
            "num_observations": 2,
            "transition": {
                "state": i64(0, 0, 1, 1),
                "action": i64(0, 1, 0, 1),
                "next_state": i64(0, 1, 1, 0),
                "probability": f64([1.0, 1.0, 1.0, 1.0]),
            },
            "observation": {"state": i64(0, 1), "observation": i64(0, 1), "probability": f64([1.0, 1.0])},
            "reward": f64([[1.0, 0.0], [2.0, 0.0]]),
            "start": {"state": i64(0), "probability": f64([1.0])},
            "terminal": nd([False, False], np.bool_),
        },
    )
    request(
        "factored",
        "ask for the factored description (answered here only by factored problems)",
        {"type": "factored", "id": 2},
    )
    reply(
        "factored_reply",
        "the DBN of sysadmin-ring-v1 with n = 2: transition factors over (own, parent, "
        "reboot, next), reward factors over (own, reboot), start marginals",
        {
            "type": "factored_reply",
            "id": 2,
            "state_values": i64(2, 2),
            "action_values": i64(2, 2),
            "transition": [
                {"state_parents": i64(i, 1 - i), "action_parents": i64(i), "table": SYSADMIN_CPD} for i in (0, 1)
            ],
            "reward": [
                {"state_parents": i64(i), "action_parents": i64(i), "table": f64([[0.0, 0.0], [1.0, 0.0]])}
                for i in (0, 1)
            ],
            "start": [f64([0.0, 1.0]), f64([0.0, 1.0])],
        },
    )
    reply(
        "welcome_factored_spaces",
        "multi_discrete state, observation and action spaces (sysadmin-ring-v1, n = 2)",
        {
            "type": "welcome",
            "id": 1,
            "protocol": 1,
            "session": SESSION,
            "problem": {"id": "sysadmin-ring", "version": 1, "name": "sysadmin-ring-v1", "kwargs": {"n": 2}},
            "access": "explicit",
            "offered": ["explicit", "seeded-generative", "generative", "reset", "trace"],
            "spaces": {
                "observation": {"kind": "multi_discrete", "nvec": i64(2, 2)},
                "action": {"kind": "multi_discrete", "nvec": i64(2, 2)},
                "state": {"kind": "multi_discrete", "nvec": i64(2, 2)},
            },
            "reward_range": [0.0, 2.0],
            "discount": 0.95,
            "horizon": 100,
            "budget": 1000000,
            "evaluation_episodes": 4,
            "instances": 1,
            "limits": LIMITS,
            "checkpoint_episodes": 10,
            "explicit_form": "factored",
        },
    )
    request(
        "start_seeds",
        "two seeded starts; seeds are uint64, here including 2**64-1",
        {"type": "start", "id": 4, "seeds": nd([7, 2**64 - 1], np.uint64)},
    )
    reply(
        "start_reply_discrete",
        "start states and observations of a Discrete problem: int64 of shape (N,)",
        {"type": "start_reply", "id": 4, "states": i64(0, 0), "observations": i64(0, 0)},
    )
    request(
        "sample_seeded",
        "three seeded transitions from (state, action) pairs",
        {"type": "sample", "id": 5, "states": i64(0, 1, 1), "actions": i64(1, 0, 1), "seeds": nd([1, 2, 3], np.uint64)},
    )
    reply(
        "sample_reply_discrete",
        "next states, observations, float64 rewards, bool terminal",
        {
            "type": "sample_reply",
            "id": 5,
            "states": i64(1, 1, 0),
            "observations": i64(1, 1, 0),
            "rewards": f64([0.0, 2.0, 0.0]),
            "terminal": nd([False, False, False], np.bool_),
        },
    )
    request("reset", "reset every instance (no instances field)", {"type": "reset", "id": 6})
    reply(
        "reset_reply_discrete",
        "the reset instances and their first observations",
        {"type": "reset_reply", "id": 6, "instances": i64(0), "observations": i64(0)},
    )
    request("step", "one action per instance", {"type": "step", "id": 7, "actions": i64(1)})
    reply(
        "step_reply_discrete",
        "observations, rewards, terminated, truncated, one per instance",
        {
            "type": "step_reply",
            "id": 7,
            "observations": i64(1),
            "rewards": f64([0.0]),
            "terminated": nd([False], np.bool_),
            "truncated": nd([False], np.bool_),
        },
    )
    request("evaluate", "ask the server to evaluate", {"type": "evaluate", "id": 8})
    reply(
        "observe",
        "first observe of the evaluation: every episode running, step 0",
        {"type": "observe", "id": 8, "episodes": i64(0, 1, 2, 3), "step": 0, "observations": i64(0, 0, 0, 0)},
    )
    request(
        "act",
        "one action per running episode, answering an observe",
        {"type": "act", "id": 9, "actions": i64(1, 0, 1, 1)},
    )
    reply(
        "observe_after_act",
        "an observe answering an act",
        {"type": "observe", "id": 9, "episodes": i64(0, 1, 2, 3), "step": 1, "observations": i64(1, 0, 1, 1)},
    )
    request(
        "act_last", "the act that ends the last running episodes", {"type": "act", "id": 10, "actions": i64(0, 0, 0, 0)}
    )
    reply(
        "result",
        "the result record of an episodic evaluation (nested map, list of floats)",
        {
            "type": "result",
            "id": 10,
            "record": {
                "status": "complete",
                "problem": "kakade-two-state-v1",
                "problem_id": "kakade-two-state",
                "problem_version": 1,
                "problem_kwargs": {},
                "access": "explicit",
                "protocol_version": 1,
                "criterion": "discounted_return",
                "score": 15.999535175519473,
                "ci95": [9.634853890516439, 22.364216460522506],
                "returns": [OPTIMAL, STAY, OPTIMAL, OPTIMAL],
                "episodes": 4,
                "episode_lengths": [100, 100, 100, 100],
                "mean_episode_length": 100.0,
                "terminated": 0,
                "truncated": 4,
                "failures": None,
                "samples_used": 7,
                "budget": 1000000,
                "counts": {"start": 2, "sample": 3, "reset": 1, "step": 1, "checkpoint": 0},
                "budget_refusals": 0,
                "checkpoints": [],
                "instances": 1,
                "training_seed": 1,
                "eval_seed_commitment": "sha256:43b49a2c3e0ff35075185aee16824380a6c26eb6e6e0f764f8acda42b22ce28e",
                "session": SESSION,
                "wall_time_s": 0.25,
                **PROVENANCE,
            },
        },
    )
    request("close", "end the session", {"type": "close", "id": 11})
    reply("close_reply", "acknowledges close", {"type": "close_reply", "id": 11})

    # ---- a session with mountain-car-v1 at the generative model, three instances
    # ---- composite spaces (a test problem): a Dict observation and a Tuple action, at reset
    request(
        "hello_reset",
        "reset access, one instance",
        {"type": "hello", "id": 1, "protocol": [1], "access": "reset", "instances": 1, "client": "rlbench-python/1"},
    )
    reply(
        "welcome_composite",
        "dict and tuple spaces, a discrete space with a start, float32 and int bounds",
        {
            "type": "welcome",
            "id": 1,
            "protocol": 1,
            "session": SESSION,
            "problem": {"id": "composite-spaces", "version": 1, "name": "composite-spaces-v1", "kwargs": {}},
            "access": "reset",
            "offered": ["seeded-generative", "generative", "reset", "trace"],
            "spaces": {
                "observation": {
                    "kind": "dict",
                    "spaces": {
                        "position": {
                            "kind": "box",
                            "low": nd([-1.0, -1.0], np.float32),
                            "high": nd([1.0, 1.0], np.float32),
                        },
                        "mode": {"kind": "discrete", "n": 3, "start": -1},
                    },
                },
                "action": {"kind": "tuple", "spaces": [{"kind": "discrete", "n": 4}, {"kind": "multi_binary", "n": 2}]},
            },
            "reward_range": [0.0, 4.0],
            "discount": 1.0,
            "horizon": 5,
            "budget": 1000000,
            "evaluation_episodes": 4,
            "instances": 1,
            "limits": LIMITS,
            "checkpoint_episodes": 10,
        },
    )
    request("reset_composite", "reset the single instance", {"type": "reset", "id": 2})
    reply(
        "reset_reply_dict",
        "a batch of a dict space is a map of batches, keys in the declared order",
        {
            "type": "reset_reply",
            "id": 2,
            "instances": i64(0),
            "observations": {"position": nd([[0.5, -0.25]], np.float32), "mode": i64(-1)},
        },
    )
    request(
        "step_tuple",
        "a batch of a tuple space is a list of batches, one per sub-space",
        {"type": "step", "id": 3, "actions": [i64(3), nd([[1, 0]], np.int8)]},
    )
    reply(
        "step_reply_dict",
        "the observation after the step, and its reward",
        {
            "type": "step_reply",
            "id": 3,
            "observations": {"position": nd([[0.5, -0.25]], np.float32), "mode": i64(0)},
            "rewards": f64([4.0]),
            "terminated": nd([False], np.bool_),
            "truncated": nd([False], np.bool_),
        },
    )

    request(
        "hello_generative",
        "generative access with three instances",
        {
            "type": "hello",
            "id": 1,
            "protocol": [1],
            "access": "generative",
            "instances": 3,
            "client": "rlbench-python/1",
        },
    )
    reply(
        "welcome_box",
        "welcome for mountain-car-v1: Box observation and state spaces (float64 bounds), Discrete action",
        {
            "type": "welcome",
            "id": 1,
            "protocol": 1,
            "session": SESSION,
            "problem": MOUNTAIN_CAR,
            "access": "generative",
            "offered": ["seeded-generative", "generative", "reset", "trace"],
            "spaces": {"observation": MC_BOX, "action": {"kind": "discrete", "n": 3}, "state": MC_BOX},
            "reward_range": [-1.0, -1.0],
            "discount": 1.0,
            "horizon": 200,
            "budget": 100000,
            "evaluation_episodes": 100,
            "instances": 3,
            "limits": LIMITS,
            "checkpoint_episodes": 10,
        },
    )
    request("start_count", "two unseeded starts", {"type": "start", "id": 2, "count": 2})
    reply(
        "start_reply_box",
        "start states of a Box problem: float64 of shape (N, 2)",
        {
            "type": "start_reply",
            "id": 2,
            "states": f64([[-0.4645606286049796, 0.0], [-0.5514026502914358, 0.0]]),
            "observations": f64([[-0.4645606286049796, 0.0], [-0.5514026502914358, 0.0]]),
        },
    )
    request(
        "sample",
        "two unseeded transitions from Box states",
        {"type": "sample", "id": 3, "states": f64([[-0.5, 0.0], [0.45, 0.05]]), "actions": i64(2, 2)},
    )
    reply(
        "sample_reply_box",
        "the second transition reaches the goal: terminal true",
        {
            "type": "sample_reply",
            "id": 3,
            "states": f64([[-0.49917684300416926, 0.0008231569958307428], [0.5, 0.0504524832822674]]),
            "observations": f64([[-0.49917684300416926, 0.0008231569958307428], [0.5, 0.0504524832822674]]),
            "rewards": f64([-1.0, -1.0]),
            "terminal": nd([False, True], np.bool_),
        },
    )
    request("reset_instances", "reset instances 0 and 2 only", {"type": "reset", "id": 4, "instances": i64(0, 2)})
    reply(
        "reset_reply_box",
        "the reset instances and their first Box observations",
        {
            "type": "reset_reply",
            "id": 4,
            "instances": i64(0, 2),
            "observations": f64([[-0.47764724073563763, 0.0], [-0.515380034035773, 0.0]]),
        },
    )

    # ---- a session with mountain-car-v1 under trace, two instances, a budget of two steps
    request(
        "hello_trace",
        "trace access, two instances, a client that also speaks a future protocol 2",
        {"type": "hello", "id": 1, "protocol": [1, 2], "access": "trace", "instances": 2, "client": "rlbench-python/1"},
    )
    reply(
        "welcome_trace",
        "welcome under trace: no state space, and the first observation of every instance",
        {
            "type": "welcome",
            "id": 1,
            "protocol": 1,
            "session": SESSION,
            "problem": MOUNTAIN_CAR,
            "access": "trace",
            "offered": ["seeded-generative", "generative", "reset", "trace"],
            "spaces": {"observation": MC_BOX, "action": {"kind": "discrete", "n": 3}},
            "reward_range": [-1.0, -1.0],
            "discount": 1.0,
            "horizon": 200,
            "budget": 2,
            "evaluation_episodes": 100,
            "instances": 2,
            "limits": LIMITS,
            "checkpoint_episodes": 10,
            "observations": f64([[-0.4645606286049796, 0.0], [-0.5514026502914358, 0.0]]),
        },
    )
    request("step_trace", "a step of both instances", {"type": "step", "id": 2, "actions": i64(2, 0)})
    reply(
        "step_reply_box",
        "Box observations (2, 2) and per-instance flags",
        {
            "type": "step_reply",
            "id": 2,
            "observations": f64(
                [[-0.46400110333743844, 0.000559525267541137], [-0.5521943629539217, -0.0007917126624859456]]
            ),
            "rewards": f64([-1.0, -1.0]),
            "terminated": nd([False, False], np.bool_),
            "truncated": nd([False, False], np.bool_),
        },
    )
    request("evaluate_trace", "evaluate under trace, once the budget is spent", {"type": "evaluate", "id": 3})
    reply(
        "result_trace",
        "under trace evaluate answers with the result at once; nil training seed",
        {
            "type": "result",
            "id": 3,
            "record": {
                "status": "complete",
                "problem": "mountain-car-v1",
                "problem_id": "mountain-car",
                "problem_version": 1,
                "problem_kwargs": {},
                "access": "trace",
                "protocol_version": 1,
                "criterion": "average_reward",
                "score": -1.0,
                "ci95": [-1.0, -1.0],
                "returns": [-1.0, -1.0],
                "episodes": 2,
                "episode_lengths": None,
                "mean_episode_length": None,
                "terminated": 0,
                "truncated": 0,
                "failures": None,
                "samples_used": 2,
                "budget": 2,
                "counts": {"start": 0, "sample": 0, "reset": 0, "step": 2, "checkpoint": 0},
                "budget_refusals": 0,
                "checkpoints": [],
                "instances": 2,
                "training_seed": None,
                "eval_seed_commitment": "sha256:43b49a2c3e0ff35075185aee16824380a6c26eb6e6e0f764f8acda42b22ce28e",
                "session": SESSION,
                "wall_time_s": 0.0625,
                **PROVENANCE,
            },
        },
    )

    # ---- messages without an id: the id is optional and only echoed when present
    request("ping_without_id", "a request without id", {"type": "ping"})
    reply("pong_without_id", "the reply to a request without id has no id", {"type": "pong"})

    # ---- errors
    def error(name, description, code, message, fatal, in_reply_to, id=None):
        body = {"type": "error"}
        if id is not None:
            body["id"] = id
        body.update({"code": code, "message": message, "fatal": fatal, "in_reply_to": in_reply_to})
        reply(name, description, body)

    error(
        "error_out_of_sequence",
        "a non-fatal error answering a step",
        "out_of_sequence",
        "instance 0 has no running episode: call reset first",
        False,
        "step",
        id=7,
    )
    error(
        "error_protocol_mismatch",
        "a fatal error answering hello",
        "protocol_mismatch",
        "this server speaks protocol [1]; the client offered [2]",
        True,
        "hello",
        id=1,
    )
    error(
        "error_access_denied",
        "tables at a model below explicit",
        "access_denied",
        "'tables' needs the explicit access model or a richer one; this session was opened at generative",
        False,
        "tables",
        id=3,
    )
    error(
        "error_budget_exhausted",
        "a sample that would overrun the budget",
        "budget_exhausted",
        "sample of 2 would exceed the budget: 99999 of 100000 samples used",
        False,
        "sample",
        id=12,
    )
    error(
        "error_unknown_message",
        "an unknown type is named in in_reply_to",
        "unknown_message",
        "unknown message type 'teleport'; see SPEC.md 'Messages'",
        False,
        "teleport",
        id=5,
    )
    error(
        "error_malformed_message",
        "a body that did not decode: no id to echo, in_reply_to nil",
        "malformed_message",
        "frame is not valid msgpack: unpack(b) received extra data.",
        False,
        None,
    )
    error(
        "error_frame_too_large",
        "an oversized length prefix: fatal, no id",
        "frame_too_large",
        "frame of 4294967295 bytes exceeds the 67108864-byte limit",
        True,
        None,
    )
    error(
        "error_internal_error",
        "the problem raised; UTF-8 in the message",
        "internal_error",
        "the problem raised ValueError: \u00e9tat inconnu",
        False,
        "sample",
        id=6,
    )
    return vectors


# ---- frames.json ------------------------------------------------------------------------


def frame_vectors(messages: list[dict]) -> list[dict]:
    by_name = {v["name"]: v["message"] for v in messages}
    picks = [
        ("frame_ping", "a 15-byte body: prefix 0000000f", "ping"),
        ("frame_step", "a request carrying an ndarray", "step"),
        ("frame_error", "an error reply", "error_out_of_sequence"),
        ("frame_tables_reply", "a body over 255 bytes: the prefix uses two bytes, big-endian", "tables_reply"),
        ("frame_welcome_trace", "a welcome carrying Box bounds and observations", "welcome_trace"),
    ]
    vectors = [
        {"name": name, "description": description, "message": by_name[source]} for name, description, source in picks
    ]
    vectors.append(
        {
            "name": "frame_empty_body",
            "message": None,
            "description": "a zero-length frame: framing accepts it, but the empty body is not a message (body_error)",
            "body_error": "malformed_message",
        }
    )
    return vectors


# ---- invalid.json ----------------------------------------------------------------------


def _ndarray_payload(code: int, shape, data: bytes = b"", ndim=None, reserved=b"\0\0", pad=True) -> bytes:
    ndim = len(shape) if ndim is None else ndim
    header = bytes([code, ndim]) + reserved + struct.pack(f"<{len(shape)}I", *shape)
    if pad:
        header += bytes(-len(header) % 8)
    return header + data


def _step_with(payload: bytes) -> str:
    """A step request whose `actions` is the given ndarray extension payload."""
    return msgpack.packb({"type": "step", "id": 7, "actions": msgpack.ExtType(1, payload)}, use_bin_type=True).hex()


PING = msgpack.packb({"type": "ping", "id": 2}).hex()


def invalid_vectors() -> list[dict]:
    vectors: list[dict] = []

    def body(name, description, hex_body):
        vectors.append(
            {"name": name, "description": description, "input": "body", "hex": hex_body, "error": "malformed_message"}
        )

    def stream(name, description, hex_stream, error, frames=()):
        vectors.append(
            {
                "name": name,
                "description": description,
                "input": "stream",
                "hex": hex_stream,
                "error": error,
                "frames": list(frames),
            }
        )

    # not msgpack, or not one complete msgpack value
    body("empty_body", "an empty body holds no value", "")
    body("reserved_byte", "0xc1 is never used by msgpack", "c1")
    body(
        "json_text",
        "JSON text instead of msgpack ('{' is fixint 123 followed by extra bytes)",
        b'{"type":"ping"}'.hex(),
    )
    body("trailing_bytes", "a valid ping followed by an extra nil: a body holds exactly one value", PING + "c0")
    body("truncated_map", "a map announcing two entries holding one", PING[:22])
    body("truncated_str", "a string cut short", "81a4747970")
    body("truncated_float", "a float64 cut short", "82a474797065a470696e67a178cb3ff0")
    body("truncated_ext", "an ndarray extension cut short", _step_with(_ndarray_payload(11, [1], bytes(8)))[:-4])

    # msgpack, but not a message
    body("top_array", "an array, not a map", msgpack.packb(["type", "ping"]).hex())
    body("top_int", "an integer, not a map", "01")
    body("top_str", "a string, not a map", msgpack.packb("ping").hex())
    body("top_nil", "nil, not a map", "c0")
    body("map_empty", "an empty map has no type", "80")
    body("map_without_type", "a map without a type field", msgpack.packb({"id": 1}).hex())
    body("type_int", "type must be a string", msgpack.packb({"type": 1}).hex())
    body("type_nil", "type must be a string, not nil", msgpack.packb({"type": None}).hex())
    body(
        "type_bin",
        "type must be a str, not bin: encoders must write strings as str",
        msgpack.packb({"type": b"ping"}, use_bin_type=True).hex(),
    )
    body("type_array", "type must be a string, not an array", msgpack.packb({"type": ["ping"]}).hex())
    body("key_int", "map keys must be strings (top level)", "82a474797065a470696e670102")
    body("key_int_nested", "map keys must be strings (nested map)", "82a474797065a470696e67a178810102")
    body("key_nil", "map keys must be strings, not nil", "82c001a474797065a470696e67")
    body("key_bin", "map keys must be str, not bin", "82c4016b01a474797065a178")
    body("key_duplicate", "a key may appear only once in a map", "82a474797065a178a474797065a179")

    # broken ndarray extensions (inside an otherwise valid step request)
    body("nd_dtype_0", "dtype code 0 is not assigned", _step_with(_ndarray_payload(0, [1], bytes(8))))
    body(
        "nd_dtype_12",
        "dtype code 12 is not assigned (one past float64)",
        _step_with(_ndarray_payload(12, [1], bytes(8))),
    )
    body("nd_dtype_255", "dtype code 255 is not assigned", _step_with(_ndarray_payload(255, [1], bytes(8))))
    body("nd_data_short", "int64 shape (2,) with 8 data bytes", _step_with(_ndarray_payload(8, [2], bytes(8))))
    body("nd_data_long", "int64 shape (1,) with 9 data bytes", _step_with(_ndarray_payload(8, [1], bytes(9))))
    body("nd_data_for_empty", "shape (0,) with data", _step_with(_ndarray_payload(8, [0], bytes(8))))
    body("nd_0d_no_data", "0-d int64 without its element", _step_with(_ndarray_payload(8, [])))
    body(
        "nd_reserved_byte2",
        "reserved byte 2 is not zero",
        _step_with(_ndarray_payload(8, [1], bytes(8), reserved=b"\x01\x00")),
    )
    body(
        "nd_reserved_byte3",
        "reserved byte 3 is not zero",
        _step_with(_ndarray_payload(8, [1], bytes(8), reserved=b"\x00\x80")),
    )
    body(
        "nd_ndim_33",
        "ndim 33 exceeds the maximum of 32 (shape all ones, one int8 element)",
        _step_with(_ndarray_payload(2, [1] * 33, b"\x00")),
    )
    body("nd_ndim_255", "ndim 255", _step_with(_ndarray_payload(2, [1] * 4, b"\x00", ndim=255)))
    body("nd_payload_empty", "payload of 0 bytes: shorter than the 4-byte header", _step_with(b""))
    body("nd_payload_3", "payload of 3 bytes: shorter than the 4-byte header", _step_with(b"\x08\x01\x00"))
    body(
        "nd_payload_short_of_shape",
        "ndim 2 but the payload ends after one dimension",
        _step_with(bytes([8, 2, 0, 0]) + struct.pack("<I", 1)),
    )
    body(
        "nd_padding_nonzero",
        "the 4 padding bytes after a 2-d uint8 header are not zero",
        _step_with(bytes([3, 2, 0, 0]) + struct.pack("<2I", 1, 1) + b"\xff\xff\xff\xff" + b"\x05"),
    )
    body(
        "nd_bool_not_0_or_1",
        "a bool element must be the byte 0 or 1",
        _step_with(_ndarray_payload(1, [2], b"\x01\x02")),
    )
    body(
        "nd_unpadded_header",
        "ndim 0 without its 4 padding bytes (data starts at byte 8, not 4)",
        _step_with(_ndarray_payload(8, [], bytes(8), pad=False)),
    )
    body(
        "nd_count_overflow",
        "shape (65536, 65536, 65536, 65536): 2**64 elements, which wraps to 0 in uint64 arithmetic; no data",
        _step_with(_ndarray_payload(11, [65536] * 4)),
    )
    body(
        "nd_bytes_overflow",
        "float64 shape (2**31, 2**30): 2**61 elements of 8 bytes, 2**64 bytes, which wraps to 0; no data",
        _step_with(_ndarray_payload(11, [2**31, 2**30])),
    )
    body(
        "nd_empty_too_large",
        "float64 shape (0, 2**30, 2**30): no elements, but 8 bytes times the non-zero "
        "dimensions is 2**63, past the bound of 2**63 - 1",
        _step_with(_ndarray_payload(11, [0, 2**30, 2**30])),
    )

    # framing: a byte stream read frame by frame
    too_big = struct.pack(">I", wire.MAX_FRAME_BYTES + 1).hex()
    stream(
        "frame_limit_plus_1",
        "a prefix of MAX_FRAME_BYTES + 1 (64 MiB + 1) is refused before any body byte is read",
        too_big,
        "frame_too_large",
    )
    stream("frame_ffffffff", "the largest prefix", "ffffffff" + "00" * 4, "frame_too_large")
    stream(
        "frame_too_large_after_valid",
        "a valid ping frame, then an oversized prefix",
        "0000000f" + PING + too_big,
        "frame_too_large",
        [PING],
    )
    stream(
        "frame_limit_exact_truncated",
        "a prefix of exactly MAX_FRAME_BYTES is allowed, so a stream ending after it is truncated, not too large",
        struct.pack(">I", wire.MAX_FRAME_BYTES).hex(),
        "truncated",
    )
    stream("header_1_byte", "the stream ends after 1 byte of a header", "00", "truncated")
    stream("header_3_bytes", "the stream ends after 3 bytes of a header", "000000", "truncated")
    stream("body_missing", "a header announcing 1 byte, then the end", "00000001", "truncated")
    stream("body_short", "a header announcing 15 bytes, then 14", "0000000f" + PING[:-2], "truncated")
    stream(
        "header_after_valid",
        "a valid ping frame, then 2 bytes of a header",
        "0000000f" + PING + "0000",
        "truncated",
        [PING],
    )
    return vectors


# ---- checking -------------------------------------------------------------------------


ERRORS = {"malformed_message": MalformedMessage, "frame_too_large": FrameTooLarge, "truncated": TruncatedFrame}


def read_stream(data: bytes) -> tuple[list[bytes], str | None]:
    """The frame bodies a StreamTransport reads from `data`, and the error name that ended it (None: clean end)."""
    read_fd, write_fd = os.pipe()
    os.write(write_fd, data)
    os.close(write_fd)
    transport = wire.StreamTransport(read_fd, os.open(os.devnull, os.O_WRONLY))
    frames: list[bytes] = []
    try:
        while (body := transport.recv()) is not None:
            frames.append(body)
        return frames, None
    except tuple(ERRORS.values()) as error:
        return frames, next(name for name, cls in ERRORS.items() if isinstance(error, cls))
    finally:
        transport.close()


def build() -> dict[str, dict]:
    """Every file's content, checked."""
    values = []
    for v in value_vectors():
        encoded = wire.encode(v["value"])
        assert canonical(decode_value(encoded)) == canonical(v["value"]), v["name"]
        for alternative in v["also"]:
            assert canonical(decode_value(bytes.fromhex(alternative))) == canonical(v["value"]), (
                v["name"],
                alternative,
            )
            assert alternative != encoded.hex()
        entry = {"name": v["name"], "description": v["description"], "value": to_json(v["value"]), "hex": encoded.hex()}
        if v["also"]:
            entry["also_decodes_from"] = v["also"]
        values.append(entry)

    raw_messages = message_vectors()
    messages = []
    for v in raw_messages:
        encoded = wire.encode(v["message"])
        assert canonical(wire.decode(encoded)) == canonical(v["message"]), v["name"]
        messages.append({**v, "message": to_json(v["message"]), "hex": encoded.hex()})

    frames = []
    for v in frame_vectors(raw_messages):
        body = b"" if v["message"] is None else wire.encode(v["message"])
        framed = wire.frame(body)
        assert read_stream(framed) == ([body], None), v["name"]
        entry = {
            "name": v["name"],
            "description": v["description"],
            "message": to_json(v["message"]),
            "hex": framed.hex(),
        }
        if "body_error" in v:
            try:
                wire.decode(body)
                raise AssertionError(f"{v['name']}: body decoded")
            except ERRORS[v["body_error"]]:
                entry["body_error"] = v["body_error"]
        else:
            assert canonical(wire.decode(body)) == canonical(v["message"]), v["name"]
        frames.append(entry)

    invalid = invalid_vectors()
    for v in invalid:
        data = bytes.fromhex(v["hex"])
        if v["input"] == "body":
            try:
                wire.decode(data)
                raise AssertionError(f"{v['name']} decoded")
            except MalformedMessage:
                pass
        else:
            assert read_stream(data) == ([bytes.fromhex(f) for f in v["frames"]], v["error"]), v["name"]

    for group in (values, messages, frames, invalid):
        names = [v["name"] for v in group]
        assert len(names) == len(set(names)), "vector names must be unique within a file"

    def document(description, vectors):
        return {"format": FORMAT, "protocol": 1, "description": description, "vectors": vectors}

    return {
        "values.json": document(
            "Single msgpack values: hex is the value alone (no frame, no message around it). "
            "also_decodes_from lists other encodings of the same value that a decoder must accept "
            "and an encoder must not produce.",
            values,
        ),
        "messages.json": document(
            "Whole messages (frame bodies) as the server and the Python client send them. "
            "direction says who sends it: request (client to server) or reply.",
            messages,
        ),
        "frames.json": document(
            "Framed messages: hex is the 4-byte big-endian length prefix followed by the body.", frames
        ),
        "invalid.json": document(
            "Bytes a peer must refuse. input 'body': hex is one frame body, to decode; input 'stream': "
            "hex is a whole byte stream, to read frame by frame, where frames lists the bodies read "
            "before the error. error is malformed_message, frame_too_large or truncated.",
            invalid,
        ),
    }


# ---- writing --------------------------------------------------------------------------


def dumps(obj, indent: int = 0, used: int = 0, expand: int = 3) -> str:
    """JSON with 2-space indents; a container fits on one line when short, except the top `expand` levels."""
    flat = json.dumps(obj, ensure_ascii=False)
    if not isinstance(obj, (dict, list)) or not obj or (expand <= 0 and indent + used + len(flat) <= WIDTH):
        return flat
    inner = " " * (indent + 2)
    if isinstance(obj, list) and not any(isinstance(item, (dict, list)) for item in obj):
        lines, line = [], ""
        for item in (json.dumps(item, ensure_ascii=False) for item in obj):
            if line and len(inner) + len(line) + len(item) + 2 > WIDTH:
                lines.append(line)
                line = ""
            line = f"{line} {item}," if line else f"{item},"
        lines.append(line[:-1])
        return "[\n" + "\n".join(inner + line for line in lines) + "\n" + " " * indent + "]"
    if isinstance(obj, list):
        items = [inner + dumps(item, indent + 2, 0, expand - 1) for item in obj]
        return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"
    items = []
    for key, value in obj.items():
        prefix = json.dumps(key, ensure_ascii=False) + ": "
        items.append(inner + prefix + dumps(value, indent + 2, len(prefix), expand - 1))
    return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"


def render() -> dict[str, str]:
    return {name: dumps(content) + "\n" for name, content in build().items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report files that would change")
    args = parser.parse_args(argv)
    stale = []
    for name, text in render().items():
        path = HERE / name
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current == text:
            continue
        stale.append(name)
        if not args.check:
            path.write_text(text, encoding="utf-8")
    verb = "would change" if args.check else "rewritten"
    print(f"{verb}: {', '.join(stale)}" if stale else "all vector files are up to date")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())

"""The floor a Python protocol server can reach: a bare msgpack server for cart-pole (issue 22's baseline).

It reads a frame (4-byte big-endian length, then a msgpack body: {"action": int}) from stdin,
steps CartPole's equations in plain floats (`rlbench_problems.cart_pole.dynamics`, the problem's
own arithmetic, with math's cos and sin), and writes {"observation": [4 floats], "reward",
"terminated"} as a frame to stdout. No sessions, no checks, no budget, no numpy in the loop: what
`overhead.py` compares `rlbench serve cart-pole-v1` with, driven from Python and from C.

    python benchmarks/bare_server.py        # speaks on stdin/stdout until end of stream
"""

from __future__ import annotations

import math
import struct
import sys

import msgpack

from rlbench_problems.cart_pole import FORCE, THETA_THRESHOLD, X_THRESHOLD, dynamics

HEADER = struct.Struct(">I")
START = (0.01, 0.0, 0.01, 0.0)


def serve(source, sink) -> None:
    state = START
    while header := source.read(HEADER.size):
        request = msgpack.unpackb(source.read(HEADER.unpack(header)[0]))
        force = FORCE if request["action"] == 1 else -FORCE
        state = dynamics(*state, force, math.cos, math.sin)
        terminated = abs(state[0]) > X_THRESHOLD or abs(state[2]) > THETA_THRESHOLD
        body = msgpack.packb({"observation": state, "reward": 1.0, "terminated": terminated})
        sink.write(HEADER.pack(len(body)) + body)
        sink.flush()
        if terminated:
            state = START


if __name__ == "__main__":
    serve(sys.stdin.buffer, sys.stdout.buffer)

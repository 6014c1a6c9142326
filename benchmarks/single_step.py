"""One step at a time over a pipe (`make bench`; issue 22): rlbench against a bare msgpack server.

Side by side in one run, interleaved in blocks so that the machine's noise falls on both:
- **bare**: `bare_server.py` (read a frame, unpack, CartPole's equations in floats, pack,
  write) driven by a bare client (pack, write, read, unpack): the floor of the protocol's work
  in Python;
- **rlbench**: `session.step(1)` of the Python client against `rlbench serve cart-pole-v1`
  under reset, resetting when an episode ends.
It prints the median round trip of each and their ratio (issue 22's target: at most 1.5).

    python benchmarks/single_step.py             # the comparison
    python benchmarks/single_step.py --profile   # and where an rlbench step's time goes, client and server (cProfile)
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack

import rlbench

BLOCKS = 20
STEPS_PER_BLOCK = 500
PROFILED_STEPS = 5000
HEADER = struct.Struct(">I")
BARE_SERVER = [sys.executable, str(Path(__file__).with_name("bare_server.py"))]
SERVER = ["-m", "rlbench_server", "serve", "cart-pole-v1", "--budget", str(10**12)]


class BareClient:
    """Frames to and from the bare server over its pipes: no checks, no sessions."""

    def __init__(self):
        self.process = subprocess.Popen(BARE_SERVER, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.request = msgpack.packb({"action": 1})
        self.frame = HEADER.pack(len(self.request)) + self.request

    def step(self) -> dict:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(self.frame)
        self.process.stdin.flush()
        (length,) = HEADER.unpack(self.process.stdout.read(HEADER.size))
        return msgpack.unpackb(self.process.stdout.read(length))

    def close(self) -> None:
        assert self.process.stdin is not None
        self.process.stdin.close()
        self.process.wait()


def bare_times(client: BareClient, steps: int) -> list[float]:
    times = []
    for _ in range(steps):
        started = time.perf_counter()
        client.step()
        times.append(time.perf_counter() - started)
    return times


def rlbench_times(session: rlbench.Session, steps: int) -> list[float]:
    times = []
    for _ in range(steps):
        started = time.perf_counter()
        step = session.step(1)
        times.append(time.perf_counter() - started)
        if step.terminated or step.truncated:
            session.reset()
    return times


def compare() -> dict[str, float]:
    bare = BareClient()
    session = rlbench.spawn([sys.executable, *SERVER], access="reset")
    session.reset()
    measured: dict[str, list[float]] = {"bare": [], "rlbench": []}
    try:
        for _ in range(BLOCKS):
            measured["bare"] += bare_times(bare, STEPS_PER_BLOCK)
            measured["rlbench"] += rlbench_times(session, STEPS_PER_BLOCK)
    finally:
        bare.close()
        session.close()
    medians = {name: statistics.median(times) * 1e6 for name, times in measured.items()}
    return {**medians, "ratio": medians["rlbench"] / medians["bare"]}


def top(profile: pstats.Stats, count: int = 15) -> str:
    text = io.StringIO()
    profile.stream = text  # type: ignore[attr-defined]
    profile.sort_stats("tottime").print_stats(count)
    return text.getvalue()


def profiles() -> tuple[str, str]:
    """The top functions by own time of PROFILED_STEPS steps, in the client and in the server."""
    with tempfile.TemporaryDirectory(prefix="rlbench-profile-") as scratch:
        server_profile = os.path.join(scratch, "server.prof")
        session = rlbench.spawn([sys.executable, "-m", "cProfile", "-o", server_profile, *SERVER], access="reset")
        session.reset()
        client = cProfile.Profile()
        client.runcall(rlbench_times, session, PROFILED_STEPS)
        session.close()  # the server exits and writes its profile
        return top(pstats.Stats(client)), top(pstats.Stats(server_profile))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", action="store_true", help="also profile the client and the server")
    options = parser.parse_args()
    results = compare()
    print(f"single step over a pipe, median of {BLOCKS * STEPS_PER_BLOCK} interleaved round trips each")
    print(f"  bare msgpack server (cart-pole in floats)  {results['bare']:8.1f} us")
    print(f"  rlbench serve cart-pole-v1, session.step   {results['rlbench']:8.1f} us")
    print(f"  ratio                                      {results['ratio']:8.2f}   (target: at most 1.5)")
    if options.profile:
        client, server = profiles()
        print(f"\nclient, {PROFILED_STEPS} steps, by own time:\n{client}\nserver, by own time:\n{server}")


if __name__ == "__main__":
    main()

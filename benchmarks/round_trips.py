"""Round trips (`make bench`): single-step latency over pipe, ipc and tcp; steps per second with
1, 8 and 32 concurrent clients on one `--listen` server; batched sample throughput.

The Python client drives `rlbench serve mountain-car-v1` over two pipes, and over ZeroMQ
(`--listen`) on ipc and on CURVE-authenticated tcp loopback. Latencies are the median and the
99th percentile of every single step of REPEATS runs; throughputs are the median of REPEATS
runs. Concurrent clients are separate processes, so the client side is not held by one GIL.
The machine is noisy: compare figures from the same run only.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import rlbench
from rlbench_server.zmq_server import create_key_pair

REPEATS = 5
STEPS = 2000
CONCURRENT_CLIENTS = (1, 8, 32)
STEPS_PER_CLIENT = 1000
BATCHES = (1, 64, 1024)
SERVER = [sys.executable, "-m", "rlbench_server", "serve", "mountain-car-v1", "--budget", str(10**9)]


def step_times(session: rlbench.Session, steps: int = STEPS) -> list[float]:
    """Seconds taken by each of `steps` single `step` round trips."""
    session.reset()
    times = []
    for _ in range(steps):
        started = time.perf_counter()
        truncated = session.step(1).truncated
        times.append(time.perf_counter() - started)
        if truncated:
            session.reset()
    return times


def sample_throughput(session: rlbench.Session, batch: int) -> float:
    """Transitions per second of seeded `sample` calls of `batch` transitions each."""
    states = np.tile([-0.5, 0.0], (batch, 1))
    actions = np.ones(batch, dtype=np.int64)
    seeds = np.arange(batch, dtype=np.uint64)
    calls = max(1, 20_000 // batch)
    started = time.perf_counter()
    for _ in range(calls):
        session.sample_batch(states, actions, seeds)
    return calls * batch / (time.perf_counter() - started)


def keygen(folder: Path) -> dict[str, str]:
    """A server key pair and one authorized client."""
    server = create_key_pair(str(folder / "server"), "server")
    client = create_key_pair(str(folder / "clients"), "bench")
    return {
        "server_key": server.public,
        "client_key": client.secret,
        "options": ["--curve-secret", server.secret_file, "--authorized-keys", str(folder / "clients")],
    }


@contextmanager
def listening(address: str, *options: str):
    """A `--listen` server at `address`; yields the bound address."""
    process = subprocess.Popen([*SERVER, "--listen", address, *options], stdout=subprocess.PIPE, text=True)
    try:
        yield process.stdout.readline().strip()
    finally:
        process.terminate()
        process.wait()


def _client_run(address: str, start_at: float) -> tuple[float, float]:
    """One concurrent client: STEPS_PER_CLIENT steps; returns when it started and ended."""
    with rlbench.connect(address, access="reset", timeout=120) as session:
        session.reset()
        time.sleep(max(0.0, start_at - time.time()))  # all clients start together
        started = time.time()
        for _ in range(STEPS_PER_CLIENT):
            if session.step(1).truncated:
                session.reset()
        return started, time.time()


def concurrent_throughput(address: str, clients: int) -> float:
    """Steps per second of `clients` client processes stepping at once on one server."""
    start_at = time.time() + 1.0 + 0.05 * clients  # time for every process to connect first
    with multiprocessing.get_context("spawn").Pool(clients) as pool:
        spans = pool.starmap(_client_run, [(address, start_at)] * clients)
    return clients * STEPS_PER_CLIENT / (max(end for _, end in spans) - min(start for start, _ in spans))


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> None:
    scratch = Path(tempfile.mkdtemp(prefix="rlbench-bench-"))
    keys = keygen(scratch / "keys")
    latencies = {"pipe": [], "ipc": [], "tcp": []}
    throughputs = {
        **{f"steps_per_s_{n}_clients": [] for n in CONCURRENT_CLIENTS},
        **{f"sample_per_s_batch_{b}": [] for b in BATCHES},
    }
    for _ in range(REPEATS):
        with rlbench.spawn(SERVER, access="seeded-generative") as session:
            latencies["pipe"] += step_times(session)
            for batch in BATCHES:
                throughputs[f"sample_per_s_batch_{batch}"].append(sample_throughput(session, batch))
        with listening(f"ipc://{scratch}/bench.sock") as bound:
            with rlbench.connect(bound, access="seeded-generative") as session:
                latencies["ipc"] += step_times(session)
            for clients in CONCURRENT_CLIENTS:
                throughputs[f"steps_per_s_{clients}_clients"].append(concurrent_throughput(bound, clients))
        with listening("tcp://127.0.0.1:*", *keys["options"]) as bound:
            with rlbench.connect(
                bound, access="seeded-generative", server_key=keys["server_key"], client_key=keys["client_key"]
            ) as session:
                latencies["tcp"] += step_times(session)
    results = {}
    for transport, times in latencies.items():
        results[f"step_latency_us_{transport}_median"] = percentile(times, 50) * 1e6
        results[f"step_latency_us_{transport}_p99"] = percentile(times, 99) * 1e6
    results.update({name: statistics.median(values) for name, values in throughputs.items()})
    print(f"{'measure (' + str(REPEATS) + ' runs; ipc for the concurrent clients)':<48} value")
    for name, value in results.items():
        print(f"{name:<48} {value:,.1f}")
    out = Path(__file__).with_name("round_trips.json")
    out.write_text(
        json.dumps({"results": results, "throughput_runs": throughputs, "cpus": os.cpu_count()}, indent=2) + "\n"
    )
    print(f"written to {out}")


if __name__ == "__main__":
    main()

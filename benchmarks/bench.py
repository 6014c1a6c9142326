"""`make bench`: rlbench next to in-process Gymnasium, Gymnasium's vector envs and EnvPool, on
the same dynamics (CartPole-v1; ours is cart-pole-v1), in one run.

Measured, each REPEATS times, and reported as the median of the runs:

- the floor: a 4-byte ping-pong between two C processes over pipes (clients/c/tools/bench.c);
- an in-process Gymnasium `CartPole-v1` step;
- our single-step round trip (reset model, one instance) over a pipe, ipc and tcp (CURVE) from
  the Python client, and over a pipe from the C and Rust clients;
- Gymnasium `SyncVectorEnv` and `AsyncVectorEnv` with 8 and 64 environments, and EnvPool with
  64 and 1024 (its threads = the machine's cores), in env-steps per second;
- our batched step with 64, 1024 and 4096 instances over a pipe and ipc, in env-steps per
  second. The protocol does not reset on its own: an iteration is one `step` of every
  instance plus, when some episodes ended, one `reset` of those (Gymnasium and EnvPool
  reset inside their step, so both sides pay for their resets);
- the server's resident memory over a 10-million-step batched run (VmRSS after each
  million steps, and the peak VmHWM).

Ratios are taken within the run: latency over the C floor, throughput over EnvPool's at the
same width. The machine is noisy (2 cores): compare figures of one run, not across runs.
The results go to benchmarks/results.json.
"""

from __future__ import annotations

import json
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

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 5
PROBLEM, GYM_ID = "cart-pole-v1", "CartPole-v1"
SINGLE_STEPS = 3000
"""Timed single steps per run (after a warm-up of 200)."""
BATCH_ENV_STEPS = 400_000
"""Env-steps per throughput run, at least 20 iterations."""
MEMORY_STEPS, MEMORY_WIDTH = 10_000_000, 4096
SERVER = [sys.executable, "-m", "rlbench_server", "serve", PROBLEM, "--budget", str(10**12), "--max-instances", "4096"]
C_BENCH = ROOT / "clients/c/build/rlb-bench"
RUST_BENCH = ROOT / "clients/rust/target/release/rlbench-bench"


# ---- our server --------------------------------------------------------------------------------


def single_step_latency(session: rlbench.Session) -> float:
    """Median seconds of one `step` round trip; ended episodes are reset outside the timing."""
    session.reset()
    times = []
    for index in range(200 + SINGLE_STEPS):
        started = time.perf_counter()
        step = session.step(index % 2)
        elapsed = time.perf_counter() - started
        if index >= 200:
            times.append(elapsed)
        if step.terminated or step.truncated:
            session.reset()
    return statistics.median(times)


def batched_throughput(session: rlbench.Session) -> float:
    """Env-steps per second of lockstep `step` calls on every instance, resetting ended ones."""
    width = session.instances
    iterations = max(20, BATCH_ENV_STEPS // width)
    rng = np.random.default_rng(0)
    actions = rng.integers(2, size=(iterations, width))
    session.reset_batch()
    started = time.perf_counter()
    for index in range(iterations):
        step = session.step_batch(actions[index])
        ended = np.flatnonzero(step.terminated | step.truncated)
        if ended.size:
            session.reset_batch(ended)
    return iterations * width / (time.perf_counter() - started)


@contextmanager
def listening(address: str, *options: str):
    """A `--listen` server at `address`; yields the bound address and the server's pid."""
    process = subprocess.Popen([*SERVER, "--listen", address, *options], stdout=subprocess.PIPE, text=True)
    try:
        yield process.stdout.readline().strip(), process.pid
    finally:
        process.terminate()
        process.wait()


def ours(scratch: Path) -> dict[str, float]:
    """One run of every measurement of our server and clients."""
    server = create_key_pair(str(scratch / "server"), "server")
    client = create_key_pair(str(scratch / "clients"), "bench")
    curve = ["--curve-secret", server.secret_file, "--authorized-keys", str(scratch / "clients")]
    figures = {}
    with rlbench.spawn(SERVER, access="reset") as session:
        figures["single_step_us_pipe_python"] = single_step_latency(session) * 1e6
    with listening(f"ipc://{scratch}/bench.sock") as (bound, _):
        with rlbench.connect(bound, access="reset") as session:
            figures["single_step_us_ipc_python"] = single_step_latency(session) * 1e6
        for width in (64, 1024, 4096):
            with rlbench.connect(bound, access="reset", instances=width) as session:
                figures[f"batched_steps_per_s_ipc_{width}"] = batched_throughput(session)
    with listening("tcp://127.0.0.1:*", *curve) as (bound, _):
        with rlbench.connect(bound, access="reset", server_key=server.public, client_key=client.secret) as session:
            figures["single_step_us_tcp_python"] = single_step_latency(session) * 1e6
    for width in (64, 1024, 4096):
        with rlbench.spawn(SERVER, access="reset", instances=width) as session:
            figures[f"batched_steps_per_s_pipe_{width}"] = batched_throughput(session)
    native = json.loads(
        subprocess.run(
            [str(C_BENCH), "--steps", str(SINGLE_STEPS), *SERVER],
            capture_output=True,
            text=True,
            check=True,
            timeout=600,
        ).stdout
    )
    figures["c_pipe_pingpong_us"] = native["pipe_pingpong_us_median"]
    figures["single_step_us_pipe_c"] = native["c_client_step_us_median"]
    rust = json.loads(
        subprocess.run([str(RUST_BENCH), *SERVER], capture_output=True, text=True, check=True, timeout=600).stdout
    )
    figures["single_step_us_pipe_rust"] = rust["step_latency"]["median_us"]
    return figures


# ---- the baselines -----------------------------------------------------------------------------


def gymnasium_step_us() -> float:
    import gymnasium

    env = gymnasium.make(GYM_ID)
    env.reset(seed=0)
    times = []
    for index in range(200 + SINGLE_STEPS * 5):
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(index % 2)
        elapsed = time.perf_counter() - started
        if index >= 200:
            times.append(elapsed)
        if terminated or truncated:
            env.reset()
    env.close()
    return statistics.median(times) * 1e6


def vector_throughput(env, width: int, actions_dtype=np.int64) -> float:
    """Env-steps per second of a Gymnasium-style vector env that resets inside `step`."""
    iterations = max(20, BATCH_ENV_STEPS // width)
    actions = np.random.default_rng(0).integers(2, size=(iterations, width)).astype(actions_dtype)
    env.reset(seed=0)
    started = time.perf_counter()
    for index in range(iterations):
        env.step(actions[index])
    elapsed = time.perf_counter() - started
    env.close()
    return iterations * width / elapsed


def baselines() -> dict[str, float]:
    import envpool
    import gymnasium

    figures = {"gymnasium_step_us": gymnasium_step_us()}
    for width in (8, 64):
        make = [lambda: gymnasium.make(GYM_ID)] * width
        figures[f"sync_vector_steps_per_s_{width}"] = vector_throughput(gymnasium.vector.SyncVectorEnv(make), width)
        figures[f"async_vector_steps_per_s_{width}"] = vector_throughput(gymnasium.vector.AsyncVectorEnv(make), width)
    for width in (64, 1024):
        env = envpool.make(GYM_ID, env_type="gymnasium", num_envs=width, num_threads=os.cpu_count(), seed=0)
        figures[f"envpool_steps_per_s_{width}"] = vector_throughput(env, width, np.int32)
    return figures


# ---- memory ------------------------------------------------------------------------------------


def memory_kib(pid: int) -> dict[str, int]:
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return {key: int(fields[key].split()[0]) for key in ("VmRSS", "VmHWM")}


def memory_run(scratch: Path) -> dict:
    """The server's memory over MEMORY_STEPS env-steps of MEMORY_WIDTH instances over ipc."""
    with listening(f"ipc://{scratch}/memory.sock") as (bound, pid):
        rss = []
        with rlbench.connect(bound, access="reset", instances=MEMORY_WIDTH) as session:
            actions = np.random.default_rng(0).integers(2, size=MEMORY_WIDTH)
            session.reset_batch()
            for index in range(MEMORY_STEPS // MEMORY_WIDTH):
                step = session.step_batch(actions)
                ended = np.flatnonzero(step.terminated | step.truncated)
                if ended.size:
                    session.reset_batch(ended)
                if (index + 1) * MEMORY_WIDTH // 1_000_000 > index * MEMORY_WIDTH // 1_000_000:
                    rss.append(memory_kib(pid)["VmRSS"])
            peak = memory_kib(pid)["VmHWM"]
    return {
        "steps": MEMORY_STEPS // MEMORY_WIDTH * MEMORY_WIDTH,
        "rss_kib_per_million": rss,
        "peak_rss_kib": peak,
        "growth_after_first_million_kib": rss[-1] - rss[0],
    }


# ---- the report --------------------------------------------------------------------------------


def main() -> None:
    scratch = Path(tempfile.mkdtemp(prefix="rlbench-bench-"))
    runs: dict[str, list[float]] = {}
    for repeat in range(REPEATS):
        for name, value in {**ours(scratch / str(repeat)), **baselines()}.items():
            runs.setdefault(name, []).append(value)
        print(f"run {repeat + 1} of {REPEATS} done", file=sys.stderr, flush=True)
    median = {name: statistics.median(values) for name, values in runs.items()}
    floor = median["c_pipe_pingpong_us"]
    ratios = {f"{name}_over_c_floor": median[name] / floor for name in median if name.startswith("single_step_us")}
    ratios.update(
        {
            f"{name}_over_envpool": median[name] / median[f"envpool_steps_per_s_{width}"]
            for name in median
            if name.startswith("batched")
            for width in (64, 1024)
            if name.endswith(f"_{width}")
        }
    )
    ratios["batched_pipe_4096_over_envpool_1024"] = (
        median["batched_steps_per_s_pipe_4096"] / median["envpool_steps_per_s_1024"]
    )
    memory = memory_run(scratch)
    print(f"| measure ({PROBLEM} / {GYM_ID}; median of {REPEATS} runs) | value |\n|---|---|")
    for name, value in median.items():
        unit = "µs" if name.endswith("_us") or "_us_" in name else "env-steps/s"
        print(f"| {name} | {value:,.1f} {unit} |")
    for name, value in ratios.items():
        print(f"| {name} | {value:.2f} |")
    print(f"| server peak RSS over {memory['steps']:,} steps | {memory['peak_rss_kib'] / 1024:.1f} MiB |")
    print(f"| server RSS growth after the first million steps | {memory['growth_after_first_million_kib']} KiB |")
    out = Path(__file__).with_name("results.json")
    out.write_text(
        json.dumps(
            {
                "problem": PROBLEM,
                "gymnasium_id": GYM_ID,
                "repeats": REPEATS,
                "cpus": os.cpu_count(),
                "median": median,
                "ratios": ratios,
                "runs": runs,
                "memory": memory,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"written to {out}")


if __name__ == "__main__":
    main()

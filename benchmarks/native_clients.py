"""The C and Rust clients against the same Python server (`make bench`).

- C: single-step round trip over pipes next to a C pipe ping-pong between two processes (the
  floor on this machine), and their ratio (clients/c/tools/bench.c).
- Rust: single-step round trip, and seeded `sample` throughput at batch 1, 64 and 1024
  (clients/rust/src/bin/rlbench-bench.rs).

Both measure in the same run; the figures go into benchmarks/native_results.json.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SERVER = [sys.executable, "-m", "rlbench_server", "serve", "mountain-car-v1", "--budget", str(10**9)]
BENCHES = {
    "c": ROOT / "clients/c/build/rlb-bench",
    "rust": ROOT / "clients/rust/target/release/rlbench-bench",
}


def main() -> None:
    results = {}
    for client, binary in BENCHES.items():
        if not binary.exists():
            raise SystemExit(f"{binary} is not built: run `make test` (or `make c rust`) first")
        output = subprocess.run([str(binary), *SERVER], capture_output=True, text=True, check=True, timeout=600)
        results[client] = json.loads(output.stdout)
    c, rust = results["c"], results["rust"]
    print(f"{'measure':<52} value")
    for name, value in c.items():
        if isinstance(value, float):
            print(f"{'c: ' + name:<52} {value:,.2f}")
    print(f"{'rust: step latency median (us)':<52} {rust['step_latency']['median_us']:,.1f}")
    print(f"{'rust: step latency p99 (us)':<52} {rust['step_latency']['p99_us']:,.1f}")
    for row in rust["sample_throughput"]:
        print(f"{'rust: seeded sample transitions/s, batch ' + str(row['batch']):<52} {row['transitions_per_s']:,.0f}")
    out = Path(__file__).with_name("native_results.json")
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written to {out}")


if __name__ == "__main__":
    main()

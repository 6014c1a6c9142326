//! Benchmarks a problem server through this crate: `step` round-trip latency under the reset
//! model and seeded batched `sample` throughput, printed as JSON.
//!
//!     rlbench-bench ../../.venv/bin/python -m rlbench_server serve mountain-car-v1 --budget 1000000000
//!     rlbench-bench --latency-only SERVER-COMMAND...   # step latency alone (a server without seeded-generative)

use std::time::{Duration, Instant};

use rlbench::{Array, Batch, Error, Session, Space};

const LATENCY_STEPS: usize = 5000;
const BATCH_SIZES: [usize; 3] = [1, 64, 1024];
const THROUGHPUT_TIME: Duration = Duration::from_secs(2);
const MAX_CALLS: usize = 20_000;

fn discrete_actions(session: &Session) -> Result<i64, Error> {
    match session.action_space() {
        Space::Discrete { n, .. } => Ok(*n),
        other => Err(Error::Usage(format!(
            "the bench needs a discrete action space, not {other:?}"
        ))),
    }
}

fn action_batch(count: usize, actions: i64, start: usize) -> Batch {
    Array::vector((0..count).map(|i| ((start + i) as i64) % actions).collect()).into()
}

fn percentile(sorted: &[Duration], fraction: f64) -> f64 {
    let index = ((sorted.len() - 1) as f64 * fraction).round() as usize;
    sorted[index].as_secs_f64() * 1e6
}

fn latency(command: &[String]) -> Result<serde_json::Value, Error> {
    let mut session = rlbench::spawn(command, "reset")?;
    let actions = discrete_actions(&session)?;
    session.reset(None)?;
    let mut times = Vec::with_capacity(LATENCY_STEPS);
    for index in 0..LATENCY_STEPS {
        let batch = action_batch(1, actions, index);
        let began = Instant::now();
        let steps = session.step(&batch)?;
        times.push(began.elapsed());
        if steps.terminated.data()[0] || steps.truncated.data()[0] {
            session.reset(None)?;
        }
    }
    session.close()?;
    times.sort();
    Ok(serde_json::json!({
        "steps": times.len(),
        "median_us": percentile(&times, 0.5),
        "p99_us": percentile(&times, 0.99),
    }))
}

fn throughput(command: &[String]) -> Result<serde_json::Value, Error> {
    let mut session = rlbench::spawn(command, "seeded-generative")?;
    let actions = discrete_actions(&session)?;
    let mut results = Vec::new();
    for size in BATCH_SIZES {
        let seeds: Vec<u64> = (0..size as u64).collect();
        let states = session.start_seeded(&seeds)?.states;
        let batch = action_batch(size, actions, 0);
        let began = Instant::now();
        let mut calls = 0;
        while calls < MAX_CALLS && (calls < 5 || began.elapsed() < THROUGHPUT_TIME) {
            let seeds: Vec<u64> = (0..size as u64)
                .map(|i| i + (calls * size) as u64)
                .collect();
            session.sample(&states, &batch, Some(&seeds))?;
            calls += 1;
        }
        let seconds = began.elapsed().as_secs_f64();
        results.push(serde_json::json!({
            "batch": size,
            "calls": calls,
            "transitions_per_s": (calls * size) as f64 / seconds,
            "calls_per_s": calls as f64 / seconds,
        }));
    }
    session.close()?;
    Ok(serde_json::Value::Array(results))
}

fn main() {
    let mut command: Vec<String> = std::env::args().skip(1).collect();
    let latency_only = command
        .first()
        .is_some_and(|first| first == "--latency-only");
    if latency_only {
        command.remove(0);
    }
    if command.is_empty() {
        eprintln!(
            "usage: rlbench-bench [--latency-only] SERVER-COMMAND... (a server speaking on stdin/stdout)"
        );
        std::process::exit(2);
    }
    let outcome = latency(&command).and_then(|step| {
        let mut report = serde_json::json!({ "server": command.join(" "), "step_latency": step });
        if !latency_only {
            report["sample_throughput"] = throughput(&command)?;
        }
        Ok(report)
    });
    match outcome {
        Ok(report) => println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("JSON values serialize")
        ),
        Err(error) => {
            eprintln!("rlbench-bench: {error}");
            std::process::exit(1);
        }
    }
}

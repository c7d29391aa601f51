//! Closed-loop speed: the paper's ten-repetition assisted session (scenarios/paper-assisted.toml)
//! against the built-in simulator, firmware core and plant in lock-step, every message
//! through the real encoder and decoder, the trace written. Reported as simulated seconds per
//! wall-clock second (criterion's throughput: one element = one simulated second).
//!
//! `cargo bench -p kneexo-harness --bench closed_loop`

use std::path::PathBuf;

use criterion::{Criterion, Throughput};
use kneexo_harness::runner::{RunOptions, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;

fn main() {
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-assisted.toml");
    let trace = std::env::temp_dir().join(format!("kneexo-bench-{}.jsonl", std::process::id()));
    let options = RunOptions {
        target: TargetSpec::Sim,
        trace: Some(trace.clone()),
        interrupt: Interrupt::new(),
    };
    let probe = run_scenario(&scenario, &options).expect("the paper scenario runs");
    let simulated_s = probe.recording.end_s;
    let started = std::time::Instant::now();
    let runs = 5;
    for _ in 0..runs {
        run_scenario(&scenario, &options).expect("runs");
    }
    let wall = started.elapsed().as_secs_f64() / runs as f64;
    println!(
        "paper session: {simulated_s:.1} s simulated in {:.1} ms wall = {:.0}x real time (mean of {runs})",
        wall * 1e3,
        simulated_s / wall
    );

    let mut c = Criterion::default().configure_from_args().sample_size(10);
    let mut g = c.benchmark_group("closed_loop");
    g.throughput(Throughput::Elements(simulated_s.round() as u64));
    g.bench_function("paper_assisted_session", |b| {
        b.iter(|| run_scenario(&scenario, &options).expect("runs"))
    });
    g.finish();
    c.final_summary();
    let _ = std::fs::remove_file(trace);
}

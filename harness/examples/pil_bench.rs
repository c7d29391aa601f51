//! Processor-in-the-loop speed and the board's own timing: runs a scenario (default: the
//! paper's ten-repetition session) on `--target avr` and prints how fast the emulated board
//! ran against the wall clock, and the control-step figures the board reported in its
//! telemetry over the whole session (its worst step since boot and its overrun count; the
//! telemetry carries no mean).
//!
//! `cargo run --release -p kneexo-harness --features avr --example pil_bench [SCENARIO [ELF]]`

use std::path::PathBuf;
use std::time::Instant;

use kneexo_harness::runner::{RunOptions, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args_os().skip(1);
    let scenario = args.next().map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-assisted.toml"),
        PathBuf::from,
    );
    let elf = args.next().map(PathBuf::from);
    let trace = std::env::temp_dir().join("kneexo-pil-bench.jsonl");
    let started = Instant::now();
    let result = run_scenario(
        &scenario,
        &RunOptions {
            target: TargetSpec::Avr { elf },
            trace: Some(trace),
            interrupt: Interrupt::new(),
        },
    )?;
    let wall_s = started.elapsed().as_secs_f64();
    let telemetry = result.recording.telemetry_values();
    let device_s = telemetry.last().map_or(0.0, |t| t.time_us as f64 * 1e-6);
    let worst_us = telemetry.iter().map(|t| t.worst_step_us).max().unwrap_or(0);
    let overruns = telemetry.last().map_or(0, |t| t.overruns);
    println!(
        "scenario        {} on {}",
        result.scenario.name, result.target
    );
    println!(
        "verdict         {}",
        if result.passed() { "PASS" } else { "FAIL" }
    );
    println!("AVR time        {device_s:.1} s in {wall_s:.1} s of wall time");
    println!("speed           {:.2}x real time", device_s / wall_s);
    println!("worst step      {worst_us} µs (telemetry worst_step_us, max over the session)");
    println!(
        "overruns        {overruns} of {} periods (telemetry overruns at the end)",
        (device_s * 1e3).round()
    );
    Ok(())
}

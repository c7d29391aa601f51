//! Real-time factor of the paper's ten-repetition assisted session on one core: simulated
//! seconds per wall-clock second, over several runs (the best run and the mean).
//!
//! `cargo run -p kneexo-plant-sim --example realtime --release [-- RUNS]` (default 20).

use std::time::Instant;

use kneexo_plant_sim::{Params, SessionPlan, session};

fn main() {
    let runs: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse().expect("RUNS is a number"))
        .unwrap_or(20);
    let plan = SessionPlan::default();
    let mut best = 0.0f64;
    let (mut simulated, mut wall) = (0.0, 0.0);
    for seed in 0..runs as u64 {
        let start = Instant::now();
        let record = session::run(Params::default(), &plan, seed).expect("session runs");
        let elapsed = start.elapsed().as_secs_f64();
        best = best.max(record.simulated_s / elapsed);
        simulated += record.simulated_s;
        wall += elapsed;
    }
    println!(
        "ten-repetition assisted session, {runs} runs: {:.1} s simulated each, {:.1} ms wall each; {:.0}x real time mean, {:.0}x best",
        simulated / runs as f64,
        wall / runs as f64 * 1e3,
        simulated / wall,
        best
    );
}

//! Simulated seconds per wall-clock second for the paper's ten-repetition assisted session
//! (plant stepped at its default 1 ms step, scripted valve sequence, one core).
//!
//! `cargo bench -p kneexo-plant-sim --bench session`. Throughput is reported in elements of
//! one simulated millisecond, so criterion's "Kelem/s" is the real-time factor.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use kneexo_plant_sim::{Params, SessionPlan, session};

fn ten_repetitions(c: &mut Criterion) {
    let plan = SessionPlan::default();
    let start = Instant::now();
    let record = session::run(Params::default(), &plan, 1).expect("session runs");
    let wall = start.elapsed().as_secs_f64();
    println!(
        "ten-repetition session: {:.1} s simulated in {:.1} ms wall = {:.0}x real time (first run)",
        record.simulated_s,
        wall * 1e3,
        record.simulated_s / wall
    );
    let mut group = c.benchmark_group("session");
    group.sample_size(10);
    group.throughput(Throughput::Elements(
        (record.simulated_s * 1000.0).round() as u64
    ));
    group.bench_function("ten_repetitions_assisted", |b| {
        b.iter(|| {
            session::run(black_box(Params::default()), black_box(&plan), 1).expect("session runs")
        })
    });
    group.finish();
}

criterion_group!(benches, ten_repetitions);
criterion_main!(benches);

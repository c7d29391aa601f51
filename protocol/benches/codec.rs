//! Encode and decode speed of the two-leg telemetry frame, and the link budget it implies.
//!
//! `cargo bench -p kneexo-protocol` prints the frame size and the telemetry rates 115 200 and
//! 1 000 000 baud (8N1: 10 bits per byte) allow, then criterion's timings.

use std::hint::black_box;

use criterion::{Criterion, Throughput};
use kneexo_protocol::*;

fn telemetry() -> DeviceToHost {
    let leg = |a, v, f| LegTelemetry {
        knee_angle_mrad: a,
        knee_velocity_mrad_s: v,
        cylinder_force_dn: f,
        phase: Phase::Torque,
    };
    DeviceToHost {
        seq: 15_234,
        message: DeviceMessage::Telemetry(Telemetry {
            time_us: 152_345_000,
            legs: [leg(1867, -1520, 1890), leg(1859, -1498, 1874)],
            manifold_pressure_pa: 286_325,
            actuators: Actuators::SAFE
                .with_leg(Leg::Left, LegValves::TORQUE)
                .with_leg(Leg::Right, LegValves::TORQUE),
            mode: Mode::Assisted,
            armed: true,
            faults: FaultFlags::NONE,
            worst_step_us: 212,
            mean_step_us: 87,
            overruns: 0,
            link: LinkCounters {
                rx_frames: 1523,
                rx_errors: RxErrors::default(),
                tx_dropped: 0,
            },
        }),
    }
}

fn link_budget(frame_len: usize) {
    println!(
        "two-leg telemetry frame: {frame_len} bytes on the wire (payload + CRC-32C + COBS + delimiter)"
    );
    for baud in [115_200u32, 1_000_000] {
        let bytes_per_s = baud as f64 / 10.0;
        println!(
            "  {baud:>9} baud 8N1: {:>7.0} telemetry frames/s at full link use; 100 Hz stream uses {:.1} %",
            bytes_per_s / frame_len as f64,
            100.0 * 100.0 * frame_len as f64 / bytes_per_s
        );
    }
}

fn main() {
    let msg = telemetry();
    let mut wire = [0u8; frame::MAX_FRAME_LEN];
    let n = frame::encode(&msg, &mut wire).unwrap();
    link_budget(n);

    // A stream of 1 000 frames, decoded in 64-byte reads as a UART driver would hand them.
    let stream: Vec<u8> = std::iter::repeat_n(&wire[..n], 1000)
        .flatten()
        .copied()
        .collect();

    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("telemetry");
    g.throughput(Throughput::Elements(1));
    g.bench_function("encode", |b| {
        let mut out = [0u8; frame::MAX_FRAME_LEN];
        b.iter(|| frame::encode(black_box(&msg), &mut out).unwrap())
    });
    g.throughput(Throughput::Elements(1000));
    g.bench_function("decode_1000_frames", |b| {
        b.iter(|| {
            let mut decoder = Decoder::<DeviceToHost>::new();
            let mut count = 0u32;
            for chunk in black_box(&stream).chunks(64) {
                let mut input = chunk;
                loop {
                    match decoder.feed(input) {
                        Feed::Consumed => break,
                        Feed::Message { message, rest } => {
                            black_box(message);
                            count += 1;
                            input = rest;
                        }
                        Feed::Error { rest, .. } => input = rest,
                    }
                }
            }
            assert_eq!(count, 1000);
        })
    });
    g.finish();
    c.final_summary();
}

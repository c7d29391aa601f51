//! The integrator at the default 1 ms step against a 20× finer reference, for every one of
//! the 64 actuator words, from a charged exo while the subject stands up (valves switching at
//! t = 0, PAM air rushing into the cylinders, knee moving): stable and accurate.
//!
//! Figures at the default step (see README): the sensed chambers (PAMs, manifold,
//! cylinders) stay within 0.05 bar and the torques within 0.15 N·m of the reference at
//! every 10 ms sample; the pump line, a 0.2 cm³ volume whose own time constant behind the
//! pump is ~5 ms, lags by up to 0.3 bar in the 10 ms after the pump starts and agrees within
//! 0.01 bar from 50 ms on.

use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::pneumatics::ALL_CHAMBERS;
use kneexo_plant_sim::{DEFAULT_STEP_S, Plant};
use kneexo_protocol::sim::{Chamber, Cue, Legs, Motion};
use kneexo_protocol::types::{Actuators, Leg};
use kneexo_protocol::units::pa_from_bar_gauge;

const SAMPLES: usize = 25;

fn run(actuators: Actuators, max_step_s: f64) -> Vec<[f64; 8]> {
    let mut params = Params::default();
    params.integration.max_step_s = max_step_s;
    let mut plant = Plant::new(params, 0).unwrap();
    for c in [Chamber::PamLeft, Chamber::PamRight, Chamber::Manifold] {
        plant.set_pressure_pa(c, pa_from_bar_gauge(3.2)).unwrap();
    }
    plant
        .cue(Cue {
            legs: Legs::Both,
            motion: Motion::StandUp,
            duration_ms: 400,
        })
        .unwrap();
    let mut trace = Vec::new();
    for _ in 0..SAMPLES {
        // One 10 ms period at a time, so both runs are sampled at the same instants.
        plant.step(0.01, actuators).unwrap();
        let mut row = [0.0; 8];
        for (i, c) in ALL_CHAMBERS.into_iter().enumerate() {
            row[i] = plant.pressure_pa(c);
        }
        row[6] = plant.exo_torque_nm(Leg::Left);
        row[7] = plant.exo_torque_nm(Leg::Right);
        trace.push(row);
    }
    trace
}

#[test]
fn default_step_tracks_a_20x_finer_step_for_every_valve_combination() {
    let mut sensed_pa: f64 = 0.0;
    let mut torque_nm: f64 = 0.0;
    let mut line_early_pa: f64 = 0.0;
    let mut line_late_pa: f64 = 0.0;
    for bits in 0u8..64 {
        let a = Actuators::from_bits(bits).unwrap();
        let coarse = run(a, DEFAULT_STEP_S);
        let fine = run(a, DEFAULT_STEP_S / 20.0);
        for (k, (c, f)) in coarse.iter().zip(&fine).enumerate() {
            assert!(c[..6].iter().all(|p| p.is_finite() && *p > 0.0), "{a:?}");
            for i in 0..5 {
                sensed_pa = sensed_pa.max((c[i] - f[i]).abs());
            }
            let line = (c[5] - f[5]).abs();
            if k < 5 {
                line_early_pa = line_early_pa.max(line);
            } else {
                line_late_pa = line_late_pa.max(line);
            }
            torque_nm = torque_nm.max((c[6] - f[6]).abs()).max((c[7] - f[7]).abs());
        }
    }
    assert!(
        sensed_pa < 5_000.0,
        "sensed chambers: worst deviation {sensed_pa} Pa"
    );
    assert!(torque_nm < 0.15, "torque: worst deviation {torque_nm} N·m");
    assert!(
        line_early_pa < 30_000.0,
        "pump line, first 50 ms: {line_early_pa} Pa"
    );
    assert!(
        line_late_pa < 1_000.0,
        "pump line, after 50 ms: {line_late_pa} Pa"
    );
    eprintln!(
        "worst: sensed {sensed_pa:.0} Pa, torque {torque_nm:.3} N·m, pump line {line_early_pa:.0} / {line_late_pa:.0} Pa"
    );
}

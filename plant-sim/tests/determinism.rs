//! Same seed, same output, bit for bit; a clone is a snapshot that replays identically.

use kneexo_plant_sim::Plant;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::session::{self, SessionPlan};
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sim::{Cue, Legs, Motion};
use kneexo_protocol::types::{Actuators, Leg, LegValves};

fn noisy() -> Params {
    let mut p = Params::default();
    p.human.tremor_rad = 0.5f64.to_radians();
    p.human.right_leg_delay_s = 0.1;
    p.human.right_seated_offset_rad = -3f64.to_radians();
    p
}

fn samples(plant: &mut Plant, n: usize) -> Vec<SensorSample> {
    let a = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::TORQUE)
        .with_leg(Leg::Right, LegValves::DAMPER);
    (0..n)
        .map(|_| {
            plant.step(0.001, a).unwrap();
            plant.sensors()
        })
        .collect()
}

#[test]
fn same_seed_gives_identical_sensor_samples_and_another_seed_does_not() {
    let cue = Cue {
        legs: Legs::Both,
        motion: Motion::StandUp,
        duration_ms: 1500,
    };
    let run = |seed| {
        let mut plant = Plant::new(noisy(), seed).unwrap();
        plant.cue(cue).unwrap();
        samples(&mut plant, 2000)
    };
    assert_eq!(run(42), run(42));
    assert_ne!(run(42), run(43));
}

#[test]
fn a_clone_replays_bit_identically() {
    let mut plant = Plant::new(noisy(), 9).unwrap();
    plant
        .cue(Cue {
            legs: Legs::Both,
            motion: Motion::StandUp,
            duration_ms: 1500,
        })
        .unwrap();
    samples(&mut plant, 700);
    let mut copy = plant.clone();
    assert_eq!(samples(&mut plant, 700), samples(&mut copy, 700));
    assert_eq!(plant, copy);
}

#[test]
fn sessions_with_the_same_seed_are_identical() {
    let plan = SessionPlan::single();
    let a = session::run(noisy(), &plan, 5).unwrap();
    let b = session::run(noisy(), &plan, 5).unwrap();
    assert_eq!(a, b);
}

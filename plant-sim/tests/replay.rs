//! `Plant::step_following`: the knees follow a prescribed path instead of the subject. Fed the
//! angles and valve words of a plant's own session, a second plant predicts the same
//! pressures and forces: the basis of the harness's model-conformance check.

use kneexo_plant_sim::session::{SessionPlan, run_observed};
use kneexo_plant_sim::{Params, Plant};
use kneexo_protocol::sim::Chamber;
use kneexo_protocol::{Actuators, Leg};

/// One control step of a session as the replay needs it.
struct Sample {
    time_s: f64,
    knee_rad: [f64; 2],
    actuators: Actuators,
    manifold_pa: f64,
    force_n: [f64; 2],
}

#[test]
fn replaying_a_sessions_angles_and_valves_reproduces_its_pressures_and_forces() {
    // Record the scripted single repetition at every control step, so that the replay
    // switches the valves when the session did (sampling coarser than that is the harness's
    // concern: it skips the fast flows after a switch).
    let mut recorded: Vec<Sample> = Vec::new();
    run_observed(
        Params::default(),
        &SessionPlan::single(),
        1,
        |plant: &Plant, actuators| {
            recorded.push(Sample {
                time_s: plant.time_s(),
                knee_rad: Leg::BOTH.map(|l| plant.knee_angle_rad(l)),
                actuators,
                manifold_pa: plant.pressure_pa(Chamber::Manifold),
                force_n: Leg::BOTH.map(|l| plant.cylinder_force_n(l)),
            });
        },
    )
    .unwrap();
    assert!(
        recorded.len() > 1000,
        "a whole repetition: {} samples",
        recorded.len()
    );

    let mut replay = Plant::new(Params::default(), 0).unwrap();
    replay.set_knee_rad(recorded[0].knee_rad).unwrap();
    let mut worst_pa: f64 = 0.0;
    let mut worst_n: f64 = 0.0;
    for pair in recorded.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        // The word a sample records is the one its step ran with.
        replay
            .step_following(b.time_s - a.time_s, b.actuators, b.knee_rad)
            .unwrap();
        worst_pa = worst_pa.max((replay.pressure_pa(Chamber::Manifold) - b.manifold_pa).abs());
        for leg in Leg::BOTH {
            worst_n = worst_n.max((replay.cylinder_force_n(leg) - b.force_n[leg.index()]).abs());
        }
    }
    assert!(
        worst_pa < 2_000.0,
        "manifold pressure off by {worst_pa:.0} Pa"
    );
    assert!(worst_n < 10.0, "cylinder force off by {worst_n:.1} N");
}

#[test]
fn step_following_with_dt_zero_changes_nothing_and_refuses_nan() {
    let mut p = Plant::new(Params::default(), 0).unwrap();
    let before = p.clone();
    p.step_following(0.0, Actuators::SAFE, [0.5, 0.5]).unwrap();
    assert_eq!(p, before);
    assert!(
        p.step_following(0.001, Actuators::SAFE, [f64::NAN, 0.0])
            .is_err()
    );
    assert!(p.set_knee_rad([f64::INFINITY, 0.0]).is_err());
}

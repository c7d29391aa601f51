//! Regression: the scripted session cleared its "charged" flag while handling the left leg's
//! rise, so the right leg never left hold and gave no torque. Both legs must assist.

use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::session::{self, SessionPlan};
use kneexo_protocol::types::{Leg, LegValves};

#[test]
fn both_legs_enter_torque_and_assist_in_the_scripted_session() {
    let mut torque = [0.0f64; 2];
    let mut torque_mode = [false; 2];
    session::run_observed(
        Params::default(),
        &SessionPlan::single(),
        0,
        |plant, act| {
            for leg in Leg::BOTH {
                torque[leg.index()] = torque[leg.index()].max(plant.exo_torque_nm(leg));
                torque_mode[leg.index()] |= act.leg(leg) == LegValves::TORQUE;
            }
        },
    )
    .unwrap();
    assert_eq!(torque_mode, [true, true]);
    assert!(
        torque[0] > 5.0 && (torque[0] - torque[1]).abs() < 1e-9,
        "{torque:?}"
    );
}

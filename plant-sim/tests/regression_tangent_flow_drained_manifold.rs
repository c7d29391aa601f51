//! Regression: with each orifice linearised by its tangent ∂ṁ/∂p, the implicit step predicted
//! flow through the check valve past equal pressures (and so backwards), and a pump filling
//! the PAMs drove the 0.3 cm³ manifold below atmosphere while the PAMs rose. The integrator
//! now uses the secant conductance; pressures along the fill path stay ordered.

use kneexo_plant_sim::Plant;
use kneexo_plant_sim::params::Params;
use kneexo_protocol::sim::Chamber;
use kneexo_protocol::types::{Actuators, Leg, LegValves, Valve, ValvePosition};
use kneexo_protocol::units::ATMOSPHERE_PA;

#[test]
fn pump_fill_keeps_pump_line_above_manifold_above_pams_above_atmosphere() {
    let mut plant = Plant::new(Params::default(), 0).unwrap();
    let hold = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::HOLD_AIR)
        .with_leg(Leg::Right, LegValves::HOLD_AIR);
    plant.step(0.02, hold).unwrap();
    let pumping = hold
        .with_pump(true)
        .with_valve(Valve::Pump, ValvePosition::Two);
    for _ in 0..2000 {
        plant.step(0.001, pumping).unwrap();
        let line = plant.pressure_pa(Chamber::PumpLine);
        let manifold = plant.pressure_pa(Chamber::Manifold);
        let pam = plant.pressure_pa(Chamber::PamLeft);
        assert!(
            manifold >= ATMOSPHERE_PA - 1e-6,
            "manifold {manifold} at {}",
            plant.time_s()
        );
        assert!(
            line >= manifold - 1.0 && manifold >= pam - 1.0,
            "{line} {manifold} {pam} at {}",
            plant.time_s()
        );
    }
}

//! The simulated pump fills one PAM along the paper's Eq. 1, and two PAMs in twice the time
//! (Table I), within 1 %, for both pumps.

use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::pump::PAPER_PUMPS;
use kneexo_plant_sim::report::simulated_refill_s;
use kneexo_protocol::sim::Legs;

#[test]
fn simulated_fill_matches_eq1_within_one_percent_one_pam_and_both() {
    let base = Params::default();
    for pump in PAPER_PUMPS {
        for from in [0.0, 1.85, 2.46] {
            let expected = pump.eq1_fill_time_s(from, 3.2);
            let one = simulated_refill_s(&base, pump, Legs::Left, from, 3.2).unwrap();
            let both = simulated_refill_s(&base, pump, Legs::Both, from, 3.2).unwrap();
            assert!(
                (one / expected - 1.0).abs() < 0.01,
                "{} from {from}: one PAM {one:.4} s vs Eq. 1 {expected:.4} s",
                pump.name
            );
            assert!(
                (both / (2.0 * expected) - 1.0).abs() < 0.01,
                "{} from {from}: both PAMs {both:.4} s vs 2 × Eq. 1 {:.4} s",
                pump.name,
                2.0 * expected
            );
        }
    }
}

#[test]
fn pumping_never_exceeds_the_eq1_maximum() {
    use kneexo_plant_sim::Plant;
    use kneexo_protocol::sim::Chamber;
    use kneexo_protocol::types::{Actuators, Leg, LegValves, Valve, ValvePosition};
    use kneexo_protocol::units::pa_from_bar_gauge;
    for pump in PAPER_PUMPS {
        let mut plant = Plant::new(Params::with_pump(pump), 0).unwrap();
        let hold = Actuators::SAFE
            .with_leg(Leg::Left, LegValves::HOLD_AIR)
            .with_leg(Leg::Right, LegValves::HOLD_AIR);
        let pumping = hold
            .with_pump(true)
            .with_valve(Valve::Pump, ValvePosition::Two);
        let ceiling = pa_from_bar_gauge(pump.max_pressure_bar_gauge);
        for c in [Chamber::PamLeft, Chamber::PamRight, Chamber::Manifold] {
            plant.set_pressure_pa(c, ceiling - 2_000.0).unwrap();
        }
        for _ in 0..600 {
            plant.step(0.05, pumping).unwrap();
            for c in [Chamber::PumpLine, Chamber::Manifold, Chamber::PamLeft] {
                assert!(
                    plant.pressure_pa(c) <= ceiling + 1.0,
                    "{}: {c:?} {}",
                    pump.name,
                    plant.pressure_pa(c)
                );
            }
        }
        let end = plant.pressure_pa(Chamber::Manifold);
        // Two PAMs: time constant ≈2k, so 30 s leave a few pascals.
        assert!(end > ceiling - 500.0, "{}: {end} vs {ceiling}", pump.name);
    }
}

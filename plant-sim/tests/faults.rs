//! Fault injection through the plant's API: leaks, stuck valves, weak and dead pumps,
//! sensor faults, at the given time.

use kneexo_plant_sim::Plant;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::report::simulated_refill_s;
use kneexo_protocol::plant::READ_FAILED;
use kneexo_protocol::sim::{Chamber, Legs, PlantFault};
use kneexo_protocol::types::{Actuators, Leg, LegValves, Sensor, Valve, ValvePosition};
use kneexo_protocol::units::{ATMOSPHERE_PA, pa_from_bar_gauge};

fn holding() -> (Plant, Actuators) {
    let mut plant = Plant::new(Params::default(), 1).unwrap();
    let hold = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::HOLD_AIR)
        .with_leg(Leg::Right, LegValves::HOLD_AIR);
    plant.step(0.01, hold).unwrap();
    for c in [Chamber::PamLeft, Chamber::PamRight, Chamber::Manifold] {
        plant.set_pressure_pa(c, pa_from_bar_gauge(3.2)).unwrap();
    }
    (plant, hold)
}

#[test]
fn a_scheduled_leak_on_a_pam_starts_on_time_and_drains_the_manifold() {
    let (mut plant, hold) = holding();
    let leak = PlantFault::Leak {
        chamber: Chamber::PamLeft,
        diameter_um: 200,
    };
    plant.schedule(1.0, leak).unwrap();
    plant.step(0.999 - plant.time_s(), hold).unwrap();
    let before = plant.pressure_pa(Chamber::Manifold);
    assert!(
        (before - pa_from_bar_gauge(3.2)).abs() < 100.0,
        "no leak before its time: {before}"
    );
    plant.step(5.0, hold).unwrap();
    let after = plant.pressure_pa(Chamber::Manifold);
    assert!(after < before - 0.2e5, "{before} -> {after}");
    plant.clear_faults();
    plant.step(1.0, hold).unwrap();
    assert!(
        (plant.pressure_pa(Chamber::Manifold) - after).abs() < 100.0,
        "leak gone after clear"
    );
}

#[test]
fn a_clutch_stuck_closed_holds_the_cylinder_and_one_stuck_open_vents_it() {
    let (mut plant, _) = holding();
    let torque = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::TORQUE)
        .with_leg(Leg::Right, LegValves::TORQUE);
    plant.step(0.2, torque).unwrap();
    plant
        .inject(PlantFault::ValveStuck {
            valve: Valve::Left1,
            position: ValvePosition::Two,
        })
        .unwrap();
    plant
        .inject(PlantFault::ValveStuck {
            valve: Valve::Right2,
            position: ValvePosition::Two,
        })
        .unwrap();
    plant.step(0.5, Actuators::SAFE).unwrap();
    // Left: clutch stuck closed, valve 2 open: PAM and cylinder keep their air.
    assert!(plant.pressure_pa(Chamber::CylinderLeft) > pa_from_bar_gauge(2.0));
    // Right: valve 2 stuck closed isolates the PAM, the clutch vents the cylinder.
    assert!(plant.pressure_pa(Chamber::CylinderRight) < ATMOSPHERE_PA + 1_000.0);
    assert!(plant.pressure_pa(Chamber::PamRight) > pa_from_bar_gauge(2.0));
    assert_eq!(plant.spool_position(Valve::Left1), 1.0);
}

#[test]
fn a_weak_pump_takes_proportionally_longer_and_a_dead_one_never_fills() {
    let base = Params::default();
    let healthy = simulated_refill_s(&base, base.pump, Legs::Both, 2.46, 3.2).unwrap();
    let mut plant = Plant::new(base.clone(), 0).unwrap();
    let hold = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::HOLD_AIR)
        .with_leg(Leg::Right, LegValves::HOLD_AIR);
    let pumping = hold
        .with_pump(true)
        .with_valve(Valve::Pump, ValvePosition::Two);
    plant.step(0.01, hold).unwrap();
    plant
        .inject(PlantFault::PumpWeak { flow_percent: 50 })
        .unwrap();
    let start = pa_from_bar_gauge(2.46);
    for c in [Chamber::PamLeft, Chamber::PamRight, Chamber::Manifold] {
        plant.set_pressure_pa(c, start).unwrap();
    }
    let t0 = plant.time_s();
    while plant.pressure_pa(Chamber::Manifold) < pa_from_bar_gauge(3.2) {
        plant.step(0.001, pumping).unwrap();
    }
    let weak = plant.time_s() - t0;
    assert!(
        (weak / (2.0 * healthy) - 1.0).abs() < 0.02,
        "weak {weak} vs healthy {healthy}"
    );
    plant
        .inject(PlantFault::PumpWeak { flow_percent: 0 })
        .unwrap();
    plant.set_pressure_pa(Chamber::Manifold, start).unwrap();
    plant.step(0.1, pumping).unwrap();
    let p = plant.pressure_pa(Chamber::Manifold);
    plant.step(2.0, pumping).unwrap();
    assert!(
        (plant.pressure_pa(Chamber::Manifold) - p).abs() < 1.0,
        "a dead pump adds no air"
    );
    assert!(
        plant
            .inject(PlantFault::PumpWeak { flow_percent: 101 })
            .is_err()
    );
}

#[test]
fn sensor_faults_show_in_the_samples() {
    let (mut plant, hold) = holding();
    let clean = plant.sensors();
    plant
        .inject(PlantFault::SensorStuck {
            sensor: Sensor::Pressure,
        })
        .unwrap();
    plant
        .inject(PlantFault::SensorOffset {
            sensor: Sensor::ForceLeft,
            offset_counts: 100,
        })
        .unwrap();
    plant
        .inject(PlantFault::SensorDisconnected {
            sensor: Sensor::AngleRight,
        })
        .unwrap();
    plant
        .inject(PlantFault::SensorNoisy {
            sensor: Sensor::AngleLeft,
            sigma_counts: 50,
        })
        .unwrap();
    plant.step(0.001, hold).unwrap();
    plant
        .set_pressure_pa(Chamber::Manifold, pa_from_bar_gauge(1.0))
        .unwrap();
    let s = plant.sensors();
    assert_eq!(s.pressure_adc, clean.pressure_adc, "stuck");
    assert!(
        (s.force_adc[0] as i32 - clean.force_adc[0] as i32 - 100).abs() <= 3,
        "offset"
    );
    assert_eq!(s.angle_counts[1], READ_FAILED);
    let spread = (0..50)
        .map(|_| plant.sensors().angle_counts[0])
        .collect::<Vec<_>>();
    assert!(
        spread.iter().max().unwrap() - spread.iter().min().unwrap() > 50,
        "noisy"
    );
}

//! Property tests over random valve, pump, step and motion sequences: air mass is conserved
//! when nothing vents and the pump is off; every chamber's energy budget closes (the PAM's
//! isothermal and with a wall time constant); a PAM is
//! never in compression (it carries a tension ≥ 0 and is never shorter than its free length
//! at its pressure); the seal friction never drives the piston; absolute pressures stay in
//! (0, physical bound]; nothing becomes NaN or infinite; `dt = 0` changes nothing.

use kneexo_plant_sim::Plant;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::pneumatics::ALL_CHAMBERS;
use kneexo_protocol::sim::{Chamber, Cue, Legs, Motion};
use kneexo_protocol::types::{Actuators, Leg, Valve, ValvePosition};
use kneexo_protocol::units::{ATMOSPHERE_PA, pa_from_bar_gauge};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    Step {
        actuators: u8,
        dt_us: u32,
        times: u8,
    },
    Cue {
        legs: u8,
        motion: u8,
        duration_ms: u32,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (0u8..64, prop_oneof![Just(0u32), 1u32..5_000, Just(1_000)], 1u8..60)
            .prop_map(|(actuators, dt_us, times)| Op::Step { actuators, dt_us, times }),
        1 => (0u8..3, 0u8..4, 200u32..3_000).prop_map(|(legs, motion, duration_ms)| Op::Cue { legs, motion, duration_ms }),
    ]
}

fn cue(legs: u8, motion: u8, duration_ms: u32) -> Cue {
    Cue {
        legs: [Legs::Left, Legs::Right, Legs::Both][legs as usize],
        motion: [Motion::Sit, Motion::StandUp, Motion::Stand, Motion::SitDown][motion as usize],
        duration_ms,
    }
}

/// The highest pressure the network can reach: the pump's maximum, let into a cylinder
/// (filling a chamber from low pressure heats its gas by at most γ) and compressed there
/// adiabatically from its largest to its smallest volume.
fn pressure_bound_pa(p: &Params) -> f64 {
    let pump_max = pa_from_bar_gauge(p.pump.max_pressure_bar_gauge);
    let v_min = p.cylinder_min_volume_m3();
    let v_max = v_min + p.piston_area_m2() * p.cylinder.stroke_m;
    let gamma = p.gas.heat_capacity_ratio;
    gamma * pump_max * (v_max / v_min).powf(gamma)
}

fn step_ops(
    plant: &mut Plant,
    ops: Vec<Op>,
    mut each: impl FnMut(&Plant) -> Result<(), TestCaseError>,
) -> Result<(), TestCaseError> {
    for op in ops {
        match op {
            Op::Step {
                actuators,
                dt_us,
                times,
            } => {
                for _ in 0..times {
                    plant
                        .step(
                            f64::from(dt_us) * 1e-6,
                            Actuators::from_bits(actuators).unwrap(),
                        )
                        .unwrap();
                    each(plant)?;
                }
            }
            Op::Cue {
                legs,
                motion,
                duration_ms,
            } => plant.cue(cue(legs, motion, duration_ms)).unwrap(),
        }
    }
    Ok(())
}

fn charged_plant() -> Plant {
    charged_plant_with(Params::default())
}

fn charged_plant_with(params: Params) -> Plant {
    let mut plant = Plant::new(params, 3).unwrap();
    for c in [Chamber::PamLeft, Chamber::PamRight, Chamber::Manifold] {
        plant.set_pressure_pa(c, pa_from_bar_gauge(3.2)).unwrap();
    }
    plant
}

fn sealed(bits: u8) -> Actuators {
    Actuators::from_bits(bits & 0b1010)
        .unwrap()
        .with_valve(Valve::Left1, ValvePosition::Two)
        .with_valve(Valve::Right1, ValvePosition::Two)
        .with_valve(Valve::Pump, ValvePosition::Two)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn pressures_stay_positive_bounded_and_finite(ops in prop::collection::vec(op(), 1..25)) {
        let mut plant = charged_plant();
        let bound = pressure_bound_pa(plant.params());
        for op in ops {
            match op {
                Op::Step { actuators, dt_us, times } => {
                    for _ in 0..times {
                        plant.step(f64::from(dt_us) * 1e-6, Actuators::from_bits(actuators).unwrap()).unwrap();
                    }
                }
                Op::Cue { legs, motion, duration_ms } => plant.cue(cue(legs, motion, duration_ms)).unwrap(),
            }
            for c in ALL_CHAMBERS {
                let p = plant.pressure_pa(c);
                prop_assert!(p.is_finite() && p > 0.0 && p <= bound, "{c:?}: {p} Pa (bound {bound})");
                prop_assert!(plant.mass_kg(c).is_finite() && plant.mass_kg(c) > 0.0);
            }
            for leg in kneexo_protocol::types::Leg::BOTH {
                prop_assert!(plant.exo_torque_nm(leg).is_finite());
                prop_assert!(plant.subject_moment_nm(leg).is_finite());
            }
        }
    }

    #[test]
    fn air_mass_is_conserved_when_nothing_vents_and_the_pump_is_off(ops in prop::collection::vec(op(), 1..25)) {
        let mut plant = charged_plant();
        // Close the vents first (the spools need their 2 ms; nothing moves, nothing flows out).
        plant.step(0.01, sealed(0)).unwrap();
        let before = plant.total_mass_kg();
        for op in ops {
            match op {
                Op::Step { actuators, dt_us, times } => {
                    for _ in 0..times {
                        plant.step(f64::from(dt_us) * 1e-6, sealed(actuators)).unwrap();
                    }
                }
                Op::Cue { legs, motion, duration_ms } => plant.cue(cue(legs, motion, duration_ms)).unwrap(),
            }
        }
        let after = plant.total_mass_kg();
        prop_assert!((after / before - 1.0).abs() < 1e-12, "{before} -> {after}");
        prop_assert!(plant.pressure_pa(Chamber::Manifold) > ATMOSPHERE_PA);
    }

    /// With the PAM isothermal (its default) and with a wall time constant of its own in
    /// and beyond the plausible range, so that its energy equation is the one checked.
    #[test]
    fn every_chambers_energy_budget_closes(
        ops in prop::collection::vec(op(), 1..25),
        pam_tau_s in prop_oneof![Just(0.0), 0.05f64..8.0],
    ) {
        let mut params = Params::default();
        params.gas.pam_heat_time_constant_s = pam_tau_s;
        let mut plant = charged_plant_with(params);
        let chambers = [Chamber::PamLeft, Chamber::PamRight, Chamber::CylinderLeft, Chamber::CylinderRight];
        let start = chambers.map(|c| (plant.internal_energy_j(c), plant.energy_budget(c)));
        step_ops(&mut plant, ops, |_| Ok(()))?;
        for (c, (u0, b0)) in chambers.into_iter().zip(start) {
            let b = plant.energy_budget(c);
            let (h_in, h_out) = (b.enthalpy_in_j - b0.enthalpy_in_j, b.enthalpy_out_j - b0.enthalpy_out_j);
            let (work, heat) = (b.work_j - b0.work_j, b.heat_j - b0.heat_j);
            let du = plant.internal_energy_j(c) - u0;
            let scale = u0 + h_in.abs() + h_out.abs() + work.abs() + heat.abs();
            prop_assert!(
                (du - (h_in - h_out - work + heat)).abs() <= 1e-9 * scale,
                "{c:?}: ΔU {du} J vs H_in {h_in} − H_out {h_out} − W {work} + Q {heat}"
            );
        }
    }

    #[test]
    fn a_pam_is_never_in_compression_and_friction_never_drives_the_piston(ops in prop::collection::vec(op(), 1..25)) {
        let mut plant = charged_plant();
        step_ops(&mut plant, ops, |plant| {
            let pam = plant.network().pam.clone();
            for leg in Leg::BOTH {
                let tension = plant.pam_tension_n(leg);
                prop_assert!(tension >= 0.0, "{leg:?}: tension {tension} N");
                let pressure = plant.pam_pressure_pa(leg);
                let free = pam.free_length_m(pressure);
                prop_assert!(
                    plant.pam_length_m(leg) >= free.min(pam.rest_length_m()) - 1e-9,
                    "{leg:?}: {} m shorter than its free length {free} m at {pressure} Pa",
                    plant.pam_length_m(leg)
                );
                let friction = plant.cylinder_force_n(leg) - plant.cylinder_pressure_force_n(leg);
                let piston_velocity = -plant.lever_arm_m(leg) * plant.knee_velocity_rad_per_s(leg);
                prop_assert!(
                    friction * piston_velocity <= 1e-12,
                    "{leg:?}: friction {friction} N with the piston at {piston_velocity} m/s"
                );
            }
            Ok(())
        })?;
    }

    #[test]
    fn zero_dt_changes_nothing(ops in prop::collection::vec(op(), 0..10), actuators in 0u8..64) {
        let mut plant = charged_plant();
        for op in ops {
            match op {
                Op::Step { actuators, dt_us, times } => {
                    for _ in 0..times {
                        plant.step(f64::from(dt_us) * 1e-6, Actuators::from_bits(actuators).unwrap()).unwrap();
                    }
                }
                Op::Cue { legs, motion, duration_ms } => plant.cue(cue(legs, motion, duration_ms)).unwrap(),
            }
        }
        let snapshot = plant.clone();
        plant.step(0.0, Actuators::from_bits(actuators).unwrap()).unwrap();
        prop_assert_eq!(plant, snapshot);
    }
}

#[test]
fn negative_or_non_finite_steps_are_refused() {
    let mut plant = Plant::new(Params::default(), 0).unwrap();
    for dt in [-1e-3, f64::NAN, f64::INFINITY] {
        assert!(plant.step(dt, Actuators::SAFE).is_err());
    }
    assert_eq!(plant.time_s(), 0.0);
}

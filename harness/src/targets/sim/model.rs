//! The plant model as the analysis uses it: lever arms for torque, and the replay of
//! recorded knee angles and valve states that model conformance compares measurements with.

use kneexo_plant_sim::{Params, Plant, PlantError};
use kneexo_protocol::sim::Chamber;
use kneexo_protocol::units::ATMOSPHERE_PA;
use kneexo_protocol::{Leg, Telemetry, Valve};

use crate::analysis::Model;

/// The calibrated plant model.
pub struct PlantModel {
    params: Params,
    plant: Plant,
}

impl PlantModel {
    /// The model with the given parameters.
    pub fn new(params: Params) -> Result<PlantModel, PlantError> {
        Ok(PlantModel {
            plant: Plant::new(params.clone(), 0)?,
            params,
        })
    }

    fn replay_plant(&self, telemetry: &[Telemetry]) -> Result<Vec<(f64, [f64; 2])>, PlantError> {
        let Some(first) = telemetry.first() else {
            return Ok(Vec::new());
        };
        let knee =
            |s: &Telemetry| Leg::BOTH.map(|l| s.legs[l.index()].knee_angle_mrad as f64 * 1e-3);
        let mut plant = Plant::new(self.params.clone(), 0)?;
        plant.set_knee_rad(knee(first))?;
        // Initial conditions from the first sample: the PAMs and the manifold share the
        // sensor's pressure when valve P is closed; a sealed cylinder holds the pressure its
        // load cell reports; everything vented reads atmospheric.
        let manifold = (first.manifold_pressure_pa as f64).max(ATMOSPHERE_PA);
        for c in [Chamber::Manifold, Chamber::PamLeft, Chamber::PamRight] {
            plant.set_pressure_pa(c, manifold)?;
        }
        let area = self.params.piston_area_m2();
        for leg in Leg::BOTH {
            let sealed = first.actuators.energised(Valve::clutch(leg));
            let p = if sealed {
                (ATMOSPHERE_PA + first.legs[leg.index()].cylinder_force_dn as f64 * 0.1 / area)
                    .max(ATMOSPHERE_PA)
            } else {
                ATMOSPHERE_PA
            };
            let chamber = match leg {
                Leg::Left => Chamber::CylinderLeft,
                Leg::Right => Chamber::CylinderRight,
            };
            plant.set_pressure_pa(chamber, p)?;
        }
        let predict = |p: &Plant| {
            (
                p.pressure_pa(Chamber::Manifold),
                [
                    p.cylinder_force_n(Leg::Left),
                    p.cylinder_force_n(Leg::Right),
                ],
            )
        };
        let mut out = Vec::with_capacity(telemetry.len());
        out.push(predict(&plant));
        for pair in telemetry.windows(2) {
            let dt = pair[1].time_us.saturating_sub(pair[0].time_us) as f64 * 1e-6;
            // The actuator word of a sample holds until the next sample.
            plant.step_following(dt, pair[0].actuators, knee(&pair[1]))?;
            out.push(predict(&plant));
        }
        Ok(out)
    }
}

impl Model for PlantModel {
    fn torque_nm(&self, knee_rad: f64, force_n: f64) -> f64 {
        force_n * self.plant.network().joint.lever_arm_m(knee_rad)
    }

    fn replay(&self, telemetry: &[Telemetry]) -> Result<Vec<(f64, [f64; 2])>, String> {
        self.replay_plant(telemetry).map_err(|e| e.to_string())
    }
}

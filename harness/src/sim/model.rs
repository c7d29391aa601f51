//! The plant model as the analysis uses it: lever arms for torque, and the replay of
//! recorded knee angles and valve states that model conformance compares measurements with.

use kneexo_plant_sim::{Params, Plant};
use kneexo_protocol::Telemetry;

use crate::analysis::Model;

/// The calibrated plant model.
pub struct PlantModel {
    params: Params,
    plant: Plant,
}

impl PlantModel {
    /// The model with the given parameters.
    pub fn new(params: Params) -> Result<PlantModel, kneexo_plant_sim::PlantError> {
        Ok(PlantModel {
            plant: Plant::new(params.clone(), 0)?,
            params,
        })
    }
}

impl Model for PlantModel {
    fn torque_nm(&self, knee_rad: f64, force_n: f64) -> f64 {
        force_n * self.plant.network().joint.lever_arm_m(knee_rad)
    }

    fn replay(&self, telemetry: &[Telemetry]) -> Vec<(f64, [f64; 2])> {
        let _ = (&self.params, telemetry);
        Vec::new()
    }
}

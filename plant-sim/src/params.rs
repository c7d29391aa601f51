//! The plant's parameters: one plain struct, [`Params`], grouped by physics, every field with
//! its unit and provenance tag — **paper** (printed in the JSI-KneExo paper), **datasheet**
//! (manufacturer figure), **derived** (computed from the former), **fitted** (found by the
//! re-runnable fit in [`crate::fit`], `cargo run -p kneexo-plant-sim --example fit --release`),
//! **assumed** (a plausible choice, stated as such), **measured** (identified on a rig by
//! `kneexo identify` and named by the parameter set's [`Params::measured`]).
//! `Params::default()` is the calibrated paper device; the crate's README gives the sources
//! and the derivations.
//!
//! Units are SI unless a field name says otherwise; pressures are absolute Pa unless the name
//! ends in `_gauge`.

use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::sim::Legs;

use crate::error::PlantError;
use crate::pump::{BD_04A_20L, PumpModel};

/// Where a parameter's value comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Provenance {
    /// Printed in the paper.
    Paper,
    /// A manufacturer's datasheet figure.
    Datasheet,
    /// Computed from paper or datasheet figures.
    Derived,
    /// Found by the documented fit to the paper's cycle figures.
    Fitted,
    /// A plausible choice, stated as such.
    Assumed,
    /// Identified on a rig (`kneexo identify pump|volume`), overriding the row's own tag.
    Measured,
}

/// Gas and its thermodynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct GasParams {
    /// Temperature of the air around the exo and of every chamber wall, K (293.15, assumed;
    /// also the ISO 6358 reference temperature).
    pub temperature_k: f64,
    /// Specific gas constant of dry air, J/(kg·K) (287.05, derived).
    pub gas_constant_j_per_kg_k: f64,
    /// Heat capacity ratio γ = cp/cv of air (1.4, derived).
    pub heat_capacity_ratio: f64,
    /// Wall heat-transfer time constant of a PAM chamber, s: a sealed chamber's gas relaxes
    /// to the wall temperature as e^(−t/τ). 0 (the default, assumed) keeps the PAM at the
    /// wall temperature, as the paper's model does; a plausible τ is 0.5–5 s, and with 1.5 s
    /// the cycle's standing and after-return pressures move by −0.09 and +0.08 bar (the
    /// plant-sim README, "Where model and paper disagree").
    pub pam_heat_time_constant_s: f64,
    /// Wall heat-transfer time constant of a cylinder chamber, s (1.0, assumed; plausible
    /// range 0.3–3 s).
    pub cylinder_heat_time_constant_s: f64,
}

/// The five identical solenoid valves (Festo MHE2-MS1H-3/2O-QS-4-K) by ISO 6358.
#[derive(Debug, Clone, PartialEq)]
pub struct ValveParams {
    /// Sonic conductance C, m³/(s·Pa) (4.0e-9 = 0.4 l/(s·bar): ~100 l/min nominal flow,
    /// derived, treated as assumed).
    pub conductance_m3_per_s_pa: f64,
    /// Critical pressure ratio b (0.3, assumed).
    pub critical_ratio: f64,
    /// Time for the spool to travel between positions, s (0.002, paper: "≈2 ms").
    pub switch_time_s: f64,
}

/// Tubes, manifold, check valve: the passive parts of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkParams {
    /// Inner diameter of the QS-4 / PUN-4 tubes, m (0.0026, assumed).
    pub tube_inner_diameter_m: f64,
    /// Tube length from the manifold to each PAM, m (0.5, assumed: control unit to knee).
    /// Its volume is part of the PAM chamber (the paper's A_tm·l_tm).
    pub pam_tube_length_m: f64,
    /// Sonic conductance of that tube, m³/(s·Pa) (5.0e-9, assumed).
    pub pam_tube_conductance_m3_per_s_pa: f64,
    /// Critical pressure ratio of that tube (0.3, assumed).
    pub pam_tube_critical_ratio: f64,
    /// Volume of the manifold with the pressure sensor, m³ (0.3e-6, assumed).
    pub manifold_volume_m3: f64,
    /// Volume of the pump line between pump, check valve and valve P, m³ (0.2e-6, assumed).
    pub pump_line_volume_m3: f64,
    /// Sonic conductance of the check valve pump line → manifold, m³/(s·Pa) (1.0e-8,
    /// assumed; zero cracking pressure, assumed).
    pub check_valve_conductance_m3_per_s_pa: f64,
    /// Critical pressure ratio of the check valve (0.3, assumed).
    pub check_valve_critical_ratio: f64,
    /// Pressure ratio above which every orifice's flow is linear in Δp (ISO 6358's laminar
    /// branch; 0.999, assumed). Keeps the flow smooth as the ratio approaches 1.
    pub laminar_ratio: f64,
}

/// The PAM, Festo DMSP-20-100N-RM-RM.
#[derive(Debug, Clone, PartialEq)]
pub struct PamParams {
    /// Rest length L0, m (0.100, paper).
    pub rest_length_m: f64,
    /// Rest diameter D0, m (0.020, paper).
    pub rest_diameter_m: f64,
    /// Braid angle θ0 at rest, rad (fitted; not published for the DMSP-20).
    pub braid_angle_rad: f64,
    /// Largest contraction, percent of L0 (25, paper).
    pub max_contraction_percent: f64,
    /// Eq. 2 coefficients c1..c5: ε(p) in percent, p in bar gauge (paper).
    pub contraction_coefficients: [f64; 5],
}

/// The cylinder, Festo DNSU-25-100-PPV-A.
#[derive(Debug, Clone, PartialEq)]
pub struct CylinderParams {
    /// Bore, m (0.025, paper).
    pub bore_m: f64,
    /// Stroke, m (0.100, paper).
    pub stroke_m: f64,
    /// Chamber volume left with the piston at its end stop (cushioning, ports, fittings), m³
    /// (fitted).
    pub dead_volume_m3: f64,
    /// Tube length from valve 2 to the cylinder, m (0.1, assumed; the paper's l_tc).
    pub tube_length_m: f64,
    /// Coulomb part of the seal friction, N (10, assumed; plausible 5–20 N for a 25 mm bore:
    /// a breakaway pressure of 0.1–0.4 bar on 4.9 cm²).
    pub coulomb_friction_n: f64,
    /// Viscous part of the seal friction, N·s/m (30, assumed; plausible 0–100).
    pub viscous_friction_n_s_per_m: f64,
    /// Velocity over which the Coulomb part changes sign, m/s (0.002, assumed).
    pub friction_velocity_m_per_s: f64,
}

/// The cylinder mount: a triangle of the knee axis, a thigh point at distance `thigh_mount_m`
/// and a shank point at `shank_mount_m`; the cylinder, in series with the PAM's sliding end,
/// spans the two points.
#[derive(Debug, Clone, PartialEq)]
pub struct JointParams {
    /// Knee axis to the thigh-side mount, m (fitted).
    pub thigh_mount_m: f64,
    /// Knee axis to the shank-side mount, m (fitted).
    pub shank_mount_m: f64,
    /// Angle between the two mount directions with the knee straight (θ = 0), rad (fitted).
    /// Flexion θ closes it: the included angle is this minus θ.
    pub included_angle_at_extension_rad: f64,
    /// Knee angle at which the piston reaches its end stop, rad (107°, paper)…
    pub end_stop_angle_rad: f64,
    /// …for the PAM contraction at this pressure, bar gauge (3.32, paper: BD-04A-20L maximum).
    pub end_stop_pressure_bar_gauge: f64,
    /// Largest knee flexion of the mechanism, rad (135°, paper).
    pub max_angle_rad: f64,
}

/// The simulated subject (the paper's pilot subject where known).
#[derive(Debug, Clone, PartialEq)]
pub struct HumanParams {
    /// Body mass, kg (90, paper).
    pub body_mass_kg: f64,
    /// Body height, m (1.93, paper).
    pub body_height_m: f64,
    /// Shank length (knee to ankle) over body height (0.246, assumed: Winter's segment table).
    pub shank_length_fraction: f64,
    /// Knee angle when seated, rad (fitted within 90–107°: a chair seat, up to the paper's
    /// 107° reference).
    pub seated_angle_rad: f64,
    /// Right knee's seated angle minus the left's, rad (0, assumed; asymmetry).
    pub right_seated_offset_rad: f64,
    /// The right leg starts every cued motion this much later, s (0, assumed; asymmetry).
    pub right_leg_delay_s: f64,
    /// Standard deviation of the knee-angle tremor, rad (0, assumed; an Ornstein–Uhlenbeck
    /// process drawn from the plant's seeded RNG).
    pub tremor_rad: f64,
    /// Correlation time of the tremor, s (0.1, assumed).
    pub tremor_time_constant_s: f64,
}

/// The sensors as the board reads them.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorParams {
    /// Counts ↔ SI scaling shared with the firmware (`kneexo_protocol::sensor`).
    pub calibration: SensorCalibration,
    /// AS5600 angle noise (standard deviation), rad (0.5 count = 7.7e-4, assumed).
    pub angle_noise_rad: f64,
    /// Pressure transducer noise, Pa (400 ≈ 0.3 ADC count, assumed).
    pub pressure_noise_pa: f64,
    /// Load cell noise, N (1.0, assumed).
    pub force_noise_n: f64,
}

/// Numerical integration.
#[derive(Debug, Clone, PartialEq)]
pub struct IntegrationParams {
    /// Longest internal step, s (0.001: one step per 1 kHz control tick, derived). A longer
    /// `Plant::step` is split into equal substeps no longer than this.
    pub max_step_s: f64,
}

/// Every parameter of the plant. `Params::default()` is the calibrated paper device.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Which legs wear an actuator (both, assumed; one for Table I's one-leg figures). A
    /// missing leg's manifold port is plugged.
    pub legs: Legs,
    /// Gas law.
    pub gas: GasParams,
    /// Solenoid valves.
    pub valves: ValveParams,
    /// Tubes, manifold, check valve.
    pub network: NetworkParams,
    /// The pump (BD-04A-20L, paper).
    pub pump: PumpModel,
    /// The PAM.
    pub pam: PamParams,
    /// The cylinder.
    pub cylinder: CylinderParams,
    /// The cylinder mount.
    pub joint: JointParams,
    /// The subject.
    pub human: HumanParams,
    /// The sensors.
    pub sensors: SensorParams,
    /// Integration.
    pub integration: IntegrationParams,
    /// Rows of [`Params::table`] whose values were measured on a rig (their names, e.g.
    /// `cylinder.dead_volume`): the table tags them [`Provenance::Measured`]. Empty by
    /// default.
    pub measured: Vec<&'static str>,
}

/// One line of the provenance table of [`Params::table`].
#[derive(Debug, Clone, PartialEq)]
pub struct ParamRow {
    /// Field path.
    pub name: &'static str,
    /// Value in `unit`.
    pub value: f64,
    /// Unit of `value`.
    pub unit: &'static str,
    /// Where the value comes from.
    pub provenance: Provenance,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            legs: Legs::Both,
            gas: GasParams {
                temperature_k: 293.15,
                gas_constant_j_per_kg_k: 287.05,
                heat_capacity_ratio: 1.4,
                pam_heat_time_constant_s: 0.0,
                cylinder_heat_time_constant_s: 1.0,
            },
            valves: ValveParams {
                conductance_m3_per_s_pa: 4.0e-9,
                critical_ratio: 0.3,
                switch_time_s: 0.002,
            },
            network: NetworkParams {
                tube_inner_diameter_m: 0.0026,
                pam_tube_length_m: 0.5,
                pam_tube_conductance_m3_per_s_pa: 5.0e-9,
                pam_tube_critical_ratio: 0.3,
                manifold_volume_m3: 0.3e-6,
                pump_line_volume_m3: 0.2e-6,
                check_valve_conductance_m3_per_s_pa: 1.0e-8,
                check_valve_critical_ratio: 0.3,
                laminar_ratio: 0.999,
            },
            pump: BD_04A_20L,
            pam: PamParams {
                rest_length_m: 0.100,
                rest_diameter_m: 0.020,
                braid_angle_rad: FITTED.braid_angle_rad,
                max_contraction_percent: 25.0,
                contraction_coefficients: [0.1022, -1.3370, 5.1426, -0.8131, 0.4189],
            },
            cylinder: CylinderParams {
                bore_m: 0.025,
                stroke_m: 0.100,
                dead_volume_m3: FITTED.dead_volume_m3,
                tube_length_m: 0.1,
                coulomb_friction_n: 10.0,
                viscous_friction_n_s_per_m: 30.0,
                friction_velocity_m_per_s: 0.002,
            },
            joint: JointParams {
                thigh_mount_m: FITTED.thigh_mount_m,
                shank_mount_m: FITTED.shank_mount_m,
                included_angle_at_extension_rad: FITTED.included_angle_at_extension_rad,
                end_stop_angle_rad: 107f64.to_radians(),
                end_stop_pressure_bar_gauge: 3.32,
                max_angle_rad: 135f64.to_radians(),
            },
            human: HumanParams {
                body_mass_kg: 90.0,
                body_height_m: 1.93,
                shank_length_fraction: 0.246,
                seated_angle_rad: FITTED.seated_angle_rad,
                right_seated_offset_rad: 0.0,
                right_leg_delay_s: 0.0,
                tremor_rad: 0.0,
                tremor_time_constant_s: 0.1,
            },
            sensors: SensorParams {
                calibration: SensorCalibration::DEFAULT,
                angle_noise_rad: 0.5 * core::f64::consts::TAU / 4096.0,
                pressure_noise_pa: 400.0,
                force_noise_n: 1.0,
            },
            integration: IntegrationParams { max_step_s: 0.001 },
            measured: Vec::new(),
        }
    }
}

/// The fitted parameters, as one value the fit starts from and writes back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fitted {
    /// [`PamParams::braid_angle_rad`].
    pub braid_angle_rad: f64,
    /// [`CylinderParams::dead_volume_m3`].
    pub dead_volume_m3: f64,
    /// [`JointParams::thigh_mount_m`].
    pub thigh_mount_m: f64,
    /// [`JointParams::shank_mount_m`].
    pub shank_mount_m: f64,
    /// [`JointParams::included_angle_at_extension_rad`].
    pub included_angle_at_extension_rad: f64,
    /// [`HumanParams::seated_angle_rad`].
    pub seated_angle_rad: f64,
}

/// Result of `cargo run -p kneexo-plant-sim --example fit --release` (see [`crate::fit`]):
/// braid 20.98°, dead volume 33.24 cm³, a 53.3 mm, b 63.1 mm, ψ0 135.79°, seated 107.00°.
pub const FITTED: Fitted = Fitted {
    braid_angle_rad: 0.3662045244115062,
    dead_volume_m3: 3.324051927114639e-5,
    thigh_mount_m: 0.053276314285657295,
    shank_mount_m: 0.06313117967951373,
    included_angle_at_extension_rad: 2.3700000007875746,
    seated_angle_rad: 1.8675019042597438,
};

impl Fitted {
    /// These values written into a parameter set.
    pub fn apply(&self, params: &mut Params) {
        params.pam.braid_angle_rad = self.braid_angle_rad;
        params.cylinder.dead_volume_m3 = self.dead_volume_m3;
        params.joint.thigh_mount_m = self.thigh_mount_m;
        params.joint.shank_mount_m = self.shank_mount_m;
        params.joint.included_angle_at_extension_rad = self.included_angle_at_extension_rad;
        params.human.seated_angle_rad = self.seated_angle_rad;
    }
}

impl Params {
    /// The default device with another pump.
    pub fn with_pump(pump: PumpModel) -> Params {
        Params {
            pump,
            ..Params::default()
        }
    }

    /// Tags a row of [`Params::table`] as measured (once).
    pub fn mark_measured(&mut self, name: &'static str) {
        if !self.measured.contains(&name) {
            self.measured.push(name);
        }
    }

    /// Gives `into` this set's measured values (the rows [`Params::measured`] names that a
    /// rig identifies: the pump's p_max and k, the cylinder's dead volume), tagged measured
    /// there too: what a power cycle of a simulated rig keeps.
    pub fn carry_measured(&self, into: &mut Params) {
        for &name in &self.measured {
            match name {
                "pump.max_pressure" => {
                    into.pump.name = self.pump.name;
                    into.pump.max_pressure_bar_gauge = self.pump.max_pressure_bar_gauge;
                }
                "pump.time_constant" => {
                    into.pump.name = self.pump.name;
                    into.pump.time_constant_s = self.pump.time_constant_s;
                }
                "cylinder.dead_volume" => {
                    into.cylinder.dead_volume_m3 = self.cylinder.dead_volume_m3;
                }
                _ => continue,
            }
            into.mark_measured(name);
        }
    }

    /// Cross-sectional area of the tubes, m² (derived).
    pub fn tube_area_m2(&self) -> f64 {
        core::f64::consts::PI * self.network.tube_inner_diameter_m.powi(2) / 4.0
    }

    /// Piston area A_c, m² (derived: π bore²/4 = 490.9 mm²).
    pub fn piston_area_m2(&self) -> f64 {
        core::f64::consts::PI * self.cylinder.bore_m.powi(2) / 4.0
    }

    /// Volume of one PAM's tube, m³ (derived).
    pub fn pam_tube_volume_m3(&self) -> f64 {
        self.tube_area_m2() * self.network.pam_tube_length_m
    }

    /// Cylinder volume at the end stop: dead volume plus tube, m³ (derived).
    pub fn cylinder_min_volume_m3(&self) -> f64 {
        self.cylinder.dead_volume_m3 + self.tube_area_m2() * self.cylinder.tube_length_m
    }

    /// Checks every field's range (the PAM's invertibility is checked by `Plant::new`).
    pub fn validate(&self) -> Result<(), PlantError> {
        let positive: [(&'static str, f64); 23] = [
            ("gas.temperature_k", self.gas.temperature_k),
            (
                "cylinder.friction_velocity_m_per_s",
                self.cylinder.friction_velocity_m_per_s,
            ),
            (
                "gas.gas_constant_j_per_kg_k",
                self.gas.gas_constant_j_per_kg_k,
            ),
            (
                "valves.conductance_m3_per_s_pa",
                self.valves.conductance_m3_per_s_pa,
            ),
            ("valves.switch_time_s", self.valves.switch_time_s),
            (
                "network.tube_inner_diameter_m",
                self.network.tube_inner_diameter_m,
            ),
            (
                "network.pam_tube_conductance_m3_per_s_pa",
                self.network.pam_tube_conductance_m3_per_s_pa,
            ),
            (
                "network.manifold_volume_m3",
                self.network.manifold_volume_m3,
            ),
            (
                "network.pump_line_volume_m3",
                self.network.pump_line_volume_m3,
            ),
            (
                "network.check_valve_conductance_m3_per_s_pa",
                self.network.check_valve_conductance_m3_per_s_pa,
            ),
            (
                "pump.max_pressure_bar_gauge",
                self.pump.max_pressure_bar_gauge,
            ),
            ("pump.time_constant_s", self.pump.time_constant_s),
            ("pam.rest_length_m", self.pam.rest_length_m),
            ("pam.rest_diameter_m", self.pam.rest_diameter_m),
            ("cylinder.bore_m", self.cylinder.bore_m),
            ("cylinder.stroke_m", self.cylinder.stroke_m),
            ("cylinder.dead_volume_m3", self.cylinder.dead_volume_m3),
            ("joint.thigh_mount_m", self.joint.thigh_mount_m),
            ("joint.shank_mount_m", self.joint.shank_mount_m),
            ("human.body_mass_kg", self.human.body_mass_kg),
            ("human.body_height_m", self.human.body_height_m),
            (
                "human.tremor_time_constant_s",
                self.human.tremor_time_constant_s,
            ),
            ("integration.max_step_s", self.integration.max_step_s),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(PlantError::InvalidParameter {
                    name,
                    reason: "must be finite and > 0",
                });
            }
        }
        let non_negative: [(&'static str, f64); 12] = [
            (
                "cylinder.coulomb_friction_n",
                self.cylinder.coulomb_friction_n,
            ),
            (
                "cylinder.viscous_friction_n_s_per_m",
                self.cylinder.viscous_friction_n_s_per_m,
            ),
            (
                "gas.pam_heat_time_constant_s",
                self.gas.pam_heat_time_constant_s,
            ),
            (
                "gas.cylinder_heat_time_constant_s",
                self.gas.cylinder_heat_time_constant_s,
            ),
            ("network.pam_tube_length_m", self.network.pam_tube_length_m),
            ("cylinder.tube_length_m", self.cylinder.tube_length_m),
            ("human.right_leg_delay_s", self.human.right_leg_delay_s),
            ("human.tremor_rad", self.human.tremor_rad),
            ("sensors.angle_noise_rad", self.sensors.angle_noise_rad),
            ("sensors.pressure_noise_pa", self.sensors.pressure_noise_pa),
            ("sensors.force_noise_n", self.sensors.force_noise_n),
            (
                "human.shank_length_fraction",
                self.human.shank_length_fraction,
            ),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PlantError::InvalidParameter {
                    name,
                    reason: "must be finite and >= 0",
                });
            }
        }
        let ratios = [
            ("valves.critical_ratio", self.valves.critical_ratio),
            (
                "network.pam_tube_critical_ratio",
                self.network.pam_tube_critical_ratio,
            ),
            (
                "network.check_valve_critical_ratio",
                self.network.check_valve_critical_ratio,
            ),
        ];
        for (name, b) in ratios {
            if !(b.is_finite() && (0.0..self.network.laminar_ratio).contains(&b)) {
                return Err(PlantError::InvalidParameter {
                    name,
                    reason: "must be in [0, network.laminar_ratio)",
                });
            }
        }
        if !(self.network.laminar_ratio > 0.9 && self.network.laminar_ratio < 1.0) {
            return Err(PlantError::InvalidParameter {
                name: "network.laminar_ratio",
                reason: "must be in (0.9, 1)",
            });
        }
        if !(self.gas.heat_capacity_ratio > 1.0 && self.gas.heat_capacity_ratio <= 5.0 / 3.0) {
            return Err(PlantError::InvalidParameter {
                name: "gas.heat_capacity_ratio",
                reason: "must be in (1, 5/3]",
            });
        }
        let braid = self.pam.braid_angle_rad;
        if !(braid.is_finite() && braid > 0.05 && braid < 1.5) {
            return Err(PlantError::InvalidParameter {
                name: "pam.braid_angle_rad",
                reason: "must be in (0.05, 1.5) rad",
            });
        }
        if !(self.pam.max_contraction_percent > 0.0 && self.pam.max_contraction_percent < 50.0) {
            return Err(PlantError::InvalidParameter {
                name: "pam.max_contraction_percent",
                reason: "must be in (0, 50)",
            });
        }
        let j = &self.joint;
        if !(j.max_angle_rad.is_finite()
            && j.end_stop_angle_rad > 0.0
            && j.end_stop_angle_rad <= j.max_angle_rad)
        {
            return Err(PlantError::InvalidParameter {
                name: "joint.end_stop_angle_rad",
                reason: "must be in (0, joint.max_angle_rad]",
            });
        }
        if !(j.included_angle_at_extension_rad > j.max_angle_rad
            && j.included_angle_at_extension_rad < core::f64::consts::PI)
        {
            return Err(PlantError::InvalidParameter {
                name: "joint.included_angle_at_extension_rad",
                reason: "must be in (joint.max_angle_rad, π): the mount may not pass over centre",
            });
        }
        let seated = self.human.seated_angle_rad;
        let right = seated + self.human.right_seated_offset_rad;
        if !(seated > 0.0 && seated <= j.max_angle_rad && right > 0.0 && right <= j.max_angle_rad) {
            return Err(PlantError::InvalidParameter {
                name: "human.seated_angle_rad",
                reason: "seated angles must be in (0, joint.max_angle_rad]",
            });
        }
        if !(self.pump.time_constant_s.is_finite() && self.pump.max_pressure_bar_gauge < 10.0) {
            return Err(PlantError::InvalidParameter {
                name: "pump.max_pressure_bar_gauge",
                reason: "must be below 10 bar",
            });
        }
        Ok(())
    }

    /// Every numeric parameter with unit and provenance, for reports.
    pub fn table(&self) -> Vec<ParamRow> {
        use Provenance::*;
        let row =
            |name: &'static str, value: f64, unit: &'static str, provenance: Provenance| ParamRow {
                name,
                value,
                unit,
                provenance: if self.measured.contains(&name) {
                    Measured
                } else {
                    provenance
                },
            };
        let c = self.pam.contraction_coefficients;
        vec![
            row("gas.temperature_k", self.gas.temperature_k, "K", Assumed),
            row(
                "gas.gas_constant_j_per_kg_k",
                self.gas.gas_constant_j_per_kg_k,
                "J/(kg K)",
                Derived,
            ),
            row(
                "gas.heat_capacity_ratio",
                self.gas.heat_capacity_ratio,
                "1",
                Derived,
            ),
            row(
                "gas.pam_heat_time_constant",
                self.gas.pam_heat_time_constant_s,
                "s",
                Assumed,
            ),
            row(
                "gas.cylinder_heat_time_constant",
                self.gas.cylinder_heat_time_constant_s,
                "s",
                Assumed,
            ),
            row(
                "valves.conductance",
                self.valves.conductance_m3_per_s_pa * 1e8,
                "l/(s bar)",
                Assumed,
            ),
            row(
                "valves.critical_ratio",
                self.valves.critical_ratio,
                "1",
                Assumed,
            ),
            row(
                "valves.switch_time",
                self.valves.switch_time_s * 1e3,
                "ms",
                Paper,
            ),
            row(
                "network.tube_inner_diameter",
                self.network.tube_inner_diameter_m * 1e3,
                "mm",
                Assumed,
            ),
            row(
                "network.pam_tube_length",
                self.network.pam_tube_length_m,
                "m",
                Assumed,
            ),
            row(
                "network.pam_tube_conductance",
                self.network.pam_tube_conductance_m3_per_s_pa * 1e8,
                "l/(s bar)",
                Assumed,
            ),
            row(
                "network.manifold_volume",
                self.network.manifold_volume_m3 * 1e6,
                "cm³",
                Assumed,
            ),
            row(
                "network.pump_line_volume",
                self.network.pump_line_volume_m3 * 1e6,
                "cm³",
                Assumed,
            ),
            row(
                "network.check_valve_conductance",
                self.network.check_valve_conductance_m3_per_s_pa * 1e8,
                "l/(s bar)",
                Assumed,
            ),
            row(
                "network.laminar_ratio",
                self.network.laminar_ratio,
                "1",
                Assumed,
            ),
            row(
                "pump.max_pressure",
                self.pump.max_pressure_bar_gauge,
                "bar gauge",
                Paper,
            ),
            row("pump.time_constant", self.pump.time_constant_s, "s", Paper),
            row(
                "pump.free_flow",
                self.pump.free_flow_l_per_min,
                "l/min",
                Paper,
            ),
            row("pam.rest_length", self.pam.rest_length_m * 1e3, "mm", Paper),
            row(
                "pam.rest_diameter",
                self.pam.rest_diameter_m * 1e3,
                "mm",
                Paper,
            ),
            row(
                "pam.braid_angle",
                self.pam.braid_angle_rad.to_degrees(),
                "deg",
                Fitted,
            ),
            row(
                "pam.max_contraction",
                self.pam.max_contraction_percent,
                "%",
                Paper,
            ),
            row("pam.c1", c[0], "%/bar⁴", Paper),
            row("pam.c2", c[1], "%/bar³", Paper),
            row("pam.c3", c[2], "%/bar²", Paper),
            row("pam.c4", c[3], "%/bar", Paper),
            row("pam.c5", c[4], "%", Paper),
            row("cylinder.bore", self.cylinder.bore_m * 1e3, "mm", Paper),
            row("cylinder.stroke", self.cylinder.stroke_m * 1e3, "mm", Paper),
            row(
                "cylinder.dead_volume",
                self.cylinder.dead_volume_m3 * 1e6,
                "cm³",
                Fitted,
            ),
            row(
                "cylinder.tube_length",
                self.cylinder.tube_length_m,
                "m",
                Assumed,
            ),
            row(
                "cylinder.coulomb_friction",
                self.cylinder.coulomb_friction_n,
                "N",
                Assumed,
            ),
            row(
                "cylinder.viscous_friction",
                self.cylinder.viscous_friction_n_s_per_m,
                "N s/m",
                Assumed,
            ),
            row(
                "cylinder.friction_velocity",
                self.cylinder.friction_velocity_m_per_s * 1e3,
                "mm/s",
                Assumed,
            ),
            row(
                "joint.thigh_mount",
                self.joint.thigh_mount_m * 1e3,
                "mm",
                Fitted,
            ),
            row(
                "joint.shank_mount",
                self.joint.shank_mount_m * 1e3,
                "mm",
                Fitted,
            ),
            row(
                "joint.included_angle_at_extension",
                self.joint.included_angle_at_extension_rad.to_degrees(),
                "deg",
                Fitted,
            ),
            row(
                "joint.end_stop_angle",
                self.joint.end_stop_angle_rad.to_degrees(),
                "deg",
                Paper,
            ),
            row(
                "joint.end_stop_pressure",
                self.joint.end_stop_pressure_bar_gauge,
                "bar gauge",
                Paper,
            ),
            row(
                "joint.max_angle",
                self.joint.max_angle_rad.to_degrees(),
                "deg",
                Paper,
            ),
            row("human.body_mass", self.human.body_mass_kg, "kg", Paper),
            row("human.body_height", self.human.body_height_m, "m", Paper),
            row(
                "human.shank_length_fraction",
                self.human.shank_length_fraction,
                "1",
                Assumed,
            ),
            row(
                "human.seated_angle",
                self.human.seated_angle_rad.to_degrees(),
                "deg",
                Fitted,
            ),
            row(
                "human.right_seated_offset",
                self.human.right_seated_offset_rad.to_degrees(),
                "deg",
                Assumed,
            ),
            row(
                "human.right_leg_delay",
                self.human.right_leg_delay_s,
                "s",
                Assumed,
            ),
            row(
                "human.tremor",
                self.human.tremor_rad.to_degrees(),
                "deg",
                Assumed,
            ),
            row(
                "human.tremor_time_constant",
                self.human.tremor_time_constant_s,
                "s",
                Assumed,
            ),
            row(
                "sensors.angle_noise",
                self.sensors.angle_noise_rad.to_degrees(),
                "deg",
                Assumed,
            ),
            row(
                "sensors.pressure_noise",
                self.sensors.pressure_noise_pa,
                "Pa",
                Assumed,
            ),
            row(
                "sensors.force_noise",
                self.sensors.force_noise_n,
                "N",
                Assumed,
            ),
            row(
                "integration.max_step",
                self.integration.max_step_s * 1e3,
                "ms",
                Derived,
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_parameters_validate() {
        Params::default().validate().unwrap();
    }

    #[test]
    fn a_measured_row_is_tagged_measured_and_the_others_keep_their_own() {
        let mut p = Params::default();
        let tag = |p: &Params, name| p.table().into_iter().find(|r| r.name == name).unwrap();
        assert_eq!(
            tag(&p, "cylinder.dead_volume").provenance,
            Provenance::Fitted
        );
        p.mark_measured("cylinder.dead_volume");
        p.mark_measured("cylinder.dead_volume");
        assert_eq!(p.measured, ["cylinder.dead_volume"]);
        assert_eq!(
            tag(&p, "cylinder.dead_volume").provenance,
            Provenance::Measured
        );
        assert_eq!(tag(&p, "pump.max_pressure").provenance, Provenance::Paper);
    }

    #[test]
    fn measured_values_carry_over_and_nothing_else() {
        let mut rig = Params::default();
        rig.cylinder.dead_volume_m3 = 25e-6;
        rig.mark_measured("cylinder.dead_volume");
        rig.human.seated_angle_rad = 1.5;
        let mut fresh = Params::default();
        rig.carry_measured(&mut fresh);
        assert_eq!(fresh.cylinder.dead_volume_m3, 25e-6);
        assert_eq!(fresh.measured, ["cylinder.dead_volume"]);
        assert_eq!(fresh.human.seated_angle_rad, FITTED.seated_angle_rad);
        assert_eq!(fresh.pump, BD_04A_20L);
    }

    #[test]
    fn piston_area_is_490_9_mm2() {
        let a = Params::default().piston_area_m2() * 1e6;
        assert!((a - 490.87).abs() < 0.01, "{a}");
    }
}

//! The model report behind `kneexo model`: Table I of the paper (refill times, highest
//! actuation frequency and battery endurance gain with and without air recovery, both pumps)
//! and the calibrated sit-stand cycle, every number computed here.
//!
//! `paper_inputs` applies Eq. 1 to the paper's measured pressures (2.46 and 1.85 bar up to
//! 3.2 bar); `simulated` runs the plant: the pump refills the PAMs from the pressures the
//! simulated cycle ends at (after air return: with recovery; after standing up: without).
//! Both legs' refill is the two-PAM plant's own; frequency = 60 s / both-leg refill, endurance
//! ratio = refill without / with recovery (as Table I's notes). The JSON shape
//! ([`ModelReport`]'s serde form): issue 3's `table1` and `cycle`, plus every cycle figure
//! beside the paper's marked fitted or predicted, the sensitivity table and the named model
//! choices (issue 14); pressures bar gauge, times s, frequencies per minute, torques N·m.

use core::fmt;

use kneexo_protocol::sim::{Chamber, Legs};
use kneexo_protocol::types::{Actuators, Leg, LegValves, Valve, ValvePosition};
use kneexo_protocol::units::{PA_PER_BAR, pa_from_bar_gauge};
use serde::Serialize;

use crate::error::PlantError;
use crate::params::{ParamRow, Params};
use crate::plant::Plant;
use crate::pump::{BD_04A_20L, BD_07A_35L, PumpModel};
use crate::session::{self, Repetition, SessionPlan};

/// How a figure enters the calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The fit minimises its error.
    Fitted,
    /// Held out of the fit: the calibrated model predicts it.
    Predicted,
    /// A control setpoint the script stops at, not a model output.
    Setpoint,
}

/// A figure the paper reports, the tolerance allowed the calibrated model, and its role.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Name, as in [`CycleFigures`].
    pub name: &'static str,
    /// The paper's value.
    pub paper: f64,
    /// Tolerance (±).
    pub tolerance: f64,
    /// Unit.
    pub unit: &'static str,
    /// Fitted, predicted or a setpoint.
    pub role: Role,
}

/// Number of cycle figures.
pub const FIGURES: usize = 8;

/// The paper's cycle figures with their tolerances, in [`CycleFigures::values`] order. The
/// tolerances: ±0.05 bar on pressures the paper gives as "≈"; ±0.7 / ±0.3 N·m on the rise
/// and standing torques; ±0.7 N·m on the quasi-passive peak at full seating; ±1 N·m on the
/// 20 N·m rating.
pub const CYCLE_TARGETS: [Target; FIGURES] = [
    Target {
        name: "charged",
        paper: 3.2,
        tolerance: 0.05,
        unit: "bar",
        role: Role::Setpoint,
    },
    Target {
        name: "standing pressure",
        paper: 1.85,
        tolerance: 0.05,
        unit: "bar",
        role: Role::Fitted,
    },
    Target {
        name: "after return",
        paper: 2.5,
        tolerance: 0.05,
        unit: "bar",
        role: Role::Fitted,
    },
    Target {
        name: "transparent sitting",
        paper: 2.46,
        tolerance: 0.05,
        unit: "bar",
        role: Role::Predicted,
    },
    Target {
        name: "rise start torque",
        paper: 6.7,
        tolerance: 0.7,
        unit: "Nm",
        role: Role::Fitted,
    },
    Target {
        name: "standing torque",
        paper: 2.0,
        tolerance: 0.3,
        unit: "Nm",
        role: Role::Fitted,
    },
    Target {
        name: "sit peak torque",
        paper: 14.88,
        tolerance: 0.7,
        unit: "Nm",
        role: Role::Fitted,
    },
    Target {
        name: "max torque at 8 bar",
        paper: 20.0,
        tolerance: 1.0,
        unit: "Nm",
        role: Role::Fitted,
    },
];

/// Table I as printed (for the human-readable comparison only; the JSON never copies it):
/// per pump, refill s (with: one, both; without: one, both), frequency /min (with, without),
/// endurance ratio.
pub const PAPER_TABLE_1: [(&str, [f64; 4], [f64; 2], f64); 2] = [
    ("BD-04A-20L", [3.61, 7.21, 4.58, 9.16], [8.32, 6.55], 1.27),
    ("BD-07A-35L", [0.42, 0.84, 0.71, 1.42], [71.53, 43.31], 1.69),
];

/// The paper's measured PAM pressures that Table I starts from, bar gauge: after air return,
/// after standing up, and the setpoint.
pub const PAPER_PRESSURES_BAR_GAUGE: (f64, f64, f64) = (2.46, 1.85, 3.2);

/// One-leg and both-leg figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PerLegs {
    /// One leg (one PAM).
    pub one_leg: f64,
    /// Both legs.
    pub both_legs: f64,
}

/// Refill times, s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Refill {
    /// From the pressure after air return.
    pub with_recovery: PerLegs,
    /// From the pressure after standing up.
    pub without_recovery: PerLegs,
}

/// With and without air recovery.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ByRecovery {
    /// With air recovery.
    pub with_recovery: f64,
    /// Without.
    pub without_recovery: f64,
}

/// Table I's figures for one pump.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PumpFigures {
    /// Refill times, s.
    pub refill_s: Refill,
    /// Highest actuation frequency, per minute (60 s / both-leg refill).
    pub max_frequency_per_min: ByRecovery,
    /// Battery endurance gain of air recovery (refill without / with).
    pub endurance_ratio: f64,
}

impl PumpFigures {
    /// From the four refill times.
    pub fn from_refill(refill_s: Refill) -> PumpFigures {
        PumpFigures {
            refill_s,
            max_frequency_per_min: ByRecovery {
                with_recovery: 60.0 / refill_s.with_recovery.both_legs,
                without_recovery: 60.0 / refill_s.without_recovery.both_legs,
            },
            endurance_ratio: refill_s.without_recovery.both_legs / refill_s.with_recovery.both_legs,
        }
    }
}

/// Both pumps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PumpPair {
    /// The device's pump.
    #[serde(rename = "BD-04A-20L")]
    pub bd_04a_20l: PumpFigures,
    /// The larger pump.
    #[serde(rename = "BD-07A-35L")]
    pub bd_07a_35l: PumpFigures,
}

/// Table I.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Table1 {
    /// Eq. 1 applied to the paper's pressures.
    pub paper_inputs: PumpPair,
    /// The plant refilling from its own cycle's pressures.
    pub simulated: PumpPair,
}

/// Cycle pressures, bar gauge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CyclePressures {
    /// Charged (③).
    pub charged: f64,
    /// At full standing (④ → ⑤).
    pub standing: f64,
    /// At the end of the air return (⑥).
    pub after_return: f64,
    /// Transparent sitting (⑦), before the pump restarts.
    pub transparent: f64,
}

/// Cycle torques, N·m (right leg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleTorques {
    /// Largest torque while standing up (④).
    pub rise_start: f64,
    /// At standing (④ → ⑤).
    pub standing: f64,
    /// Quasi-passive peak while sitting down (⑤, to full seating).
    pub sit_peak: f64,
}

/// The simulated assisted cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleFigures {
    /// Pressures.
    pub pressure_bar: CyclePressures,
    /// Torques.
    pub torque_nm: CycleTorques,
}

impl CycleFigures {
    /// From a session repetition.
    pub fn from_repetition(r: &Repetition) -> CycleFigures {
        CycleFigures {
            pressure_bar: CyclePressures {
                charged: r.charged_bar_gauge,
                standing: r.standing_bar_gauge,
                after_return: r.after_return_bar_gauge,
                transparent: r.transparent_bar_gauge,
            },
            torque_nm: CycleTorques {
                rise_start: r.rise_start_nm,
                standing: r.standing_nm,
                sit_peak: r.sit_peak_nm,
            },
        }
    }

    /// The seven figures and the given 8-bar torque, in [`CYCLE_TARGETS`] order.
    pub fn values(&self, max_torque_at_8_bar_nm: f64) -> [f64; FIGURES] {
        [
            self.pressure_bar.charged,
            self.pressure_bar.standing,
            self.pressure_bar.after_return,
            self.pressure_bar.transparent,
            self.torque_nm.rise_start,
            self.torque_nm.standing,
            self.torque_nm.sit_peak,
            max_torque_at_8_bar_nm,
        ]
    }
}

/// What the human-readable report adds to the JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct Details {
    /// Largest torque over 0–107° at 8 bar gauge, N·m (the paper's 20 N·m).
    pub max_torque_at_8_bar_nm: f64,
    /// The cycle's repetition, with the subject's knee moments (model).
    pub repetition: Repetition,
    /// The same repetition unassisted (model knee moments).
    pub unassisted: Repetition,
    /// The parameter table.
    pub params: Vec<ParamRow>,
}

/// One cycle figure of the paper beside the model's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FigureRow {
    /// Name, as in [`CYCLE_TARGETS`].
    pub name: &'static str,
    /// Unit (bar gauge or N·m).
    pub unit: &'static str,
    /// The paper's value.
    pub paper: f64,
    /// The model's value.
    pub model: f64,
    /// model − paper.
    pub error: f64,
    /// The tolerance (±).
    pub tolerance: f64,
    /// Fitted, predicted (held out) or a setpoint.
    pub role: Role,
    /// Whether |error| ≤ tolerance.
    pub within: bool,
}

/// One assumed parameter moved by ±10 %, and what each cycle figure does.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensitivityRow {
    /// Parameter (field path; `session.*` are the script's assumed motion times).
    pub parameter: &'static str,
    /// Its value in the calibration, SI.
    pub value: f64,
    /// Change of each figure (in [`CYCLE_TARGETS`] order) with the parameter at −10 %.
    pub minus_10_percent: [f64; FIGURES],
    /// Change of each figure with the parameter at +10 %.
    pub plus_10_percent: [f64; FIGURES],
}

/// What the pumps' rated free flow says about the paper's fill experiment (Eq. 1).
///
/// A pump whose free-air flow falls linearly with back pressure, Q = Q0 (1 − p/p_max), into
/// a rigid volume V at ambient temperature gives dp/dt = (p_atm Q0 / V)(1 − p/p_max):
/// exactly Eq. 1, with k = V p_max / (p_atm Q0). The BD-04A-20L's k, p_max and rated 20 l/min
/// give the volume its fill charged (fitted); the same volume and the BD-07A-35L's 6.5 bar
/// and 35 l/min predict that pump's k (held out, paper 2.0713 s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PumpFill {
    /// The volume the fill experiment charged, from the BD-04A-20L, cm³ (fitted).
    pub charged_volume_cm3: f64,
    /// The BD-07A-35L's k predicted from that volume, s.
    pub predicted_k_bd_07a_35l_s: f64,
    /// The paper's k for the BD-07A-35L, s.
    pub paper_k_bd_07a_35l_s: f64,
    /// The model's PAM chamber (muscle and tube) at 3.2 bar unloaded, cm³.
    pub pam_chamber_cm3: f64,
    /// Both legs' fill time over one leg's if the experiment charged one PAM chamber and
    /// the rest of that volume is shared (tubing, rig): (V + V_pam)/V. Table I takes 2.
    pub both_legs_ratio: f64,
    /// The air the model's one-PAM system (unloaded PAM chamber, manifold, pump line) takes
    /// per pascal, as a volume V = R T M'(p) at 0 and at 3.2 bar gauge, cm³: a PAM's volume
    /// grows as it contracts, so the system is far from rigid.
    pub model_system_cm3: [f64; 2],
    /// The free flow of the linear pump curve that fills the model's system closest to Eq. 1
    /// (least squares over Eq. 1's time to 3.2 bar), l/min.
    pub linear_free_flow_l_per_min: f64,
    /// That fill's largest departure from Eq. 1 over the same time, bar: what a linear curve
    /// cannot follow on the model's volume (the paper's fit of Eq. 1 has R² = 0.9969).
    pub linear_max_deviation_bar: f64,
}

impl PumpFill {
    /// From the pumps' Eq. 1 constants and rated flows and the model's PAM chamber.
    pub fn compute(params: &Params) -> Result<PumpFill, PlantError> {
        let p_atm = kneexo_protocol::units::ATMOSPHERE_PA;
        let q0 = |p: &PumpModel| p.free_flow_l_per_min * 1e-3 / 60.0;
        let p_max = |p: &PumpModel| p.max_pressure_bar_gauge * PA_PER_BAR;
        let volume = BD_04A_20L.time_constant_s * p_atm * q0(&BD_04A_20L) / p_max(&BD_04A_20L);
        let net = crate::pneumatics::Network::new(params)?;
        let pam = net
            .pam
            .point(net.gas.r * net.gas.ambient_k, pa_from_bar_gauge(3.2), 0.0)
            .volume_m3;
        let rt = net.gas.r * net.gas.ambient_k;
        let compliance = |p_gauge: f64| net.reference_compliance(p_atm + p_gauge);
        let (linear_q0, linear_max_deviation_pa) =
            closest_linear_pump(&BD_04A_20L, p_atm / rt, &compliance);
        Ok(PumpFill {
            charged_volume_cm3: volume * 1e6,
            predicted_k_bd_07a_35l_s: volume * p_max(&BD_07A_35L) / (p_atm * q0(&BD_07A_35L)),
            paper_k_bd_07a_35l_s: BD_07A_35L.time_constant_s,
            pam_chamber_cm3: pam * 1e6,
            both_legs_ratio: (volume + pam) / volume,
            model_system_cm3: [0.0, 3.2].map(|bar| rt * compliance(bar * PA_PER_BAR) * 1e6),
            linear_free_flow_l_per_min: linear_q0 * 60e3,
            linear_max_deviation_bar: linear_max_deviation_pa / PA_PER_BAR,
        })
    }
}

/// The free flow (m³/s) of the linear pump curve with `pump`'s p_max whose fill of a
/// system of `compliance` (kg/Pa at a gauge pressure in Pa) is closest to `pump`'s Eq. 1 in
/// least squares over Eq. 1's time to 3.2 bar, and that fill's largest departure from Eq. 1
/// there, Pa. Golden-section search on the free flow between 0.1 and 100 l/min.
fn closest_linear_pump(
    pump: &PumpModel,
    air_density: f64,
    compliance: &impl Fn(f64) -> f64,
) -> (f64, f64) {
    const STEP_S: f64 = 0.005;
    let p_max = pump.max_pressure_bar_gauge * PA_PER_BAR;
    let end_s = pump.eq1_fill_time_s(0.0, 3.2);
    let eq1: Vec<f64> = (1..=(end_s / STEP_S).round() as usize)
        .map(|i| pump.eq1_pressure_bar_gauge(i as f64 * STEP_S) * PA_PER_BAR)
        .collect();
    let departures = |q0: f64| {
        let fill = crate::pump::linear_pump_fill(q0, p_max, air_density, compliance, STEP_S, end_s);
        fill.iter()
            .zip(&eq1)
            .map(|(p, e)| p - e)
            .collect::<Vec<f64>>()
    };
    let cost = |q0: f64| departures(q0).iter().map(|d| d * d).sum::<f64>();
    let (mut lo, mut hi) = (0.1e-3 / 60.0, 100e-3 / 60.0);
    let golden = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..80 {
        let (a, b) = (hi - golden * (hi - lo), lo + golden * (hi - lo));
        if cost(a) < cost(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    let q0 = 0.5 * (lo + hi);
    let worst = departures(q0).iter().fold(0.0f64, |w, d| w.max(d.abs()));
    (q0, worst)
}

/// The model's physical choices, named.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Choices {
    /// How the PAM and the cylinder are coupled.
    pub coupling: &'static str,
    /// The PAM's force law.
    pub pam_force: &'static str,
    /// The gas's energy equation, with the wall time constants.
    pub thermal: String,
    /// The cylinder's seal friction.
    pub friction: String,
    /// The pump.
    pub pump: &'static str,
}

/// The whole report; its serde form is the `kneexo model --json` shape: issue 3's `table1`
/// and `cycle`, and every cycle figure beside the paper's (`figures`, fitted or predicted),
/// the sensitivity table, the named choices and the integrator's refused steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelReport {
    /// Table I.
    pub table1: Table1,
    /// The calibrated cycle.
    pub cycle: CycleFigures,
    /// Every cycle figure beside the paper's.
    pub figures: Vec<FigureRow>,
    /// Each figure's change for ±10 % of each assumed parameter.
    pub sensitivity: Vec<SensitivityRow>,
    /// The coupling, force, thermal, friction and pump choices.
    pub choices: Choices,
    /// What the rated free flows say about Eq. 1's fill experiment.
    pub pump_fill: PumpFill,
    /// Step pieces the integrator refused in the cycle (0 expected).
    pub refused_steps: u64,
    /// Extra figures for the human-readable form (not in the JSON).
    #[serde(skip)]
    pub details: Details,
}

/// An assumed parameter of the sensitivity table: name, read and write.
type Knob = (&'static str, fn(&Params) -> f64, fn(&mut Params, f64));

/// The assumed parameters the sensitivity table moves (the paper, datasheets and the fit
/// give the others).
const KNOBS: [Knob; 10] = [
    (
        "valves.conductance_m3_per_s_pa",
        |p| p.valves.conductance_m3_per_s_pa,
        |p, v| p.valves.conductance_m3_per_s_pa = v,
    ),
    (
        "network.tube_inner_diameter_m",
        |p| p.network.tube_inner_diameter_m,
        |p, v| p.network.tube_inner_diameter_m = v,
    ),
    (
        "network.pam_tube_length_m",
        |p| p.network.pam_tube_length_m,
        |p, v| p.network.pam_tube_length_m = v,
    ),
    (
        "network.manifold_volume_m3",
        |p| p.network.manifold_volume_m3,
        |p, v| p.network.manifold_volume_m3 = v,
    ),
    (
        "cylinder.tube_length_m",
        |p| p.cylinder.tube_length_m,
        |p, v| p.cylinder.tube_length_m = v,
    ),
    (
        "cylinder.coulomb_friction_n",
        |p| p.cylinder.coulomb_friction_n,
        |p, v| p.cylinder.coulomb_friction_n = v,
    ),
    (
        "cylinder.viscous_friction_n_s_per_m",
        |p| p.cylinder.viscous_friction_n_s_per_m,
        |p, v| p.cylinder.viscous_friction_n_s_per_m = v,
    ),
    (
        "gas.cylinder_heat_time_constant_s",
        |p| p.gas.cylinder_heat_time_constant_s,
        |p, v| p.gas.cylinder_heat_time_constant_s = v,
    ),
    (
        "gas.temperature_k",
        |p| p.gas.temperature_k,
        |p, v| p.gas.temperature_k = v,
    ),
    (
        "pam.max_contraction_percent",
        |p| p.pam.max_contraction_percent,
        |p, v| p.pam.max_contraction_percent = v,
    ),
];

/// An assumed time of the script: name, read and write.
type PlanKnob = (
    &'static str,
    fn(&SessionPlan) -> f64,
    fn(&mut SessionPlan, f64),
);

/// The script's assumed motion times the sensitivity table moves too.
const PLAN_KNOBS: [PlanKnob; 2] = [
    (
        "session.stand_up_s",
        |p| p.stand_up_s,
        |p, v| p.stand_up_s = v,
    ),
    (
        "session.sit_down_s",
        |p| p.sit_down_s,
        |p, v| p.sit_down_s = v,
    ),
];

/// Each cycle figure's change for ±10 % of each assumed parameter and motion time.
pub fn sensitivity(params: &Params) -> Result<Vec<SensitivityRow>, PlantError> {
    let plan = SessionPlan::single();
    let base = crate::fit::figures_for(params, &plan)?;
    let delta = |f: [f64; FIGURES]| core::array::from_fn(|i| f[i] - base[i]);
    let mut rows = Vec::with_capacity(KNOBS.len() + PLAN_KNOBS.len());
    for (parameter, get, set) in KNOBS {
        let value = get(params);
        let mut moved = [[0.0; FIGURES]; 2];
        for (k, factor) in [0.9, 1.1].into_iter().enumerate() {
            let mut p = params.clone();
            set(&mut p, value * factor);
            moved[k] = delta(crate::fit::figures_for(&p, &plan)?);
        }
        rows.push(SensitivityRow {
            parameter,
            value,
            minus_10_percent: moved[0],
            plus_10_percent: moved[1],
        });
    }
    for (parameter, get, set) in PLAN_KNOBS {
        let value = get(&plan);
        let mut moved = [[0.0; FIGURES]; 2];
        for (k, factor) in [0.9, 1.1].into_iter().enumerate() {
            let mut q = plan.clone();
            set(&mut q, value * factor);
            moved[k] = delta(crate::fit::figures_for(params, &q)?);
        }
        rows.push(SensitivityRow {
            parameter,
            value,
            minus_10_percent: moved[0],
            plus_10_percent: moved[1],
        });
    }
    Ok(rows)
}

impl Choices {
    fn of(params: &Params) -> Choices {
        let tau = |t: f64| {
            if t == 0.0 {
                "isothermal".to_string()
            } else {
                format!("wall time constant {t} s")
            }
        };
        Choices {
            coupling: "folded series: span = cylinder length − PAM length; the cylinder's push \
                       is PAM tension; a longer PAM gives the cylinder more room",
            pam_force: "Tondu–Lopez with its correction from Eq. 2 (free contraction exact), \
                        fitted braid angle; tension ≥ 0",
            thermal: format!(
                "energy equation per chamber: PAM {}{}, cylinder {}; manifold and pump line \
                 isothermal",
                tau(params.gas.pam_heat_time_constant_s),
                if params.gas.pam_heat_time_constant_s == 0.0 {
                    " (the paper's assumption: no calibration at a plausible 0.8–3 s \
                     reaches the paper's figures, plant-sim/README.md 4a)"
                } else {
                    ""
                },
                tau(params.gas.cylinder_heat_time_constant_s)
            ),
            friction: format!(
                "Coulomb {} N (smooth sign over {} mm/s) + viscous {} N·s/m; the load cell \
                 reads the rod force",
                params.cylinder.coulomb_friction_n,
                params.cylinder.friction_velocity_m_per_s * 1e3,
                params.cylinder.viscous_friction_n_s_per_m
            ),
            pump: "Q(p) from Eq. 1 for the one-PAM system (Eq. 1 reproduced)",
        }
    }
}

/// Eq. 1 figures for one pump from the given pressures (bar gauge).
pub fn eq1_figures(
    pump: &PumpModel,
    after_return: f64,
    standing: f64,
    setpoint: f64,
) -> PumpFigures {
    let one = |from| pump.eq1_fill_time_s(from, setpoint);
    PumpFigures::from_refill(Refill {
        with_recovery: PerLegs {
            one_leg: one(after_return),
            both_legs: 2.0 * one(after_return),
        },
        without_recovery: PerLegs {
            one_leg: one(standing),
            both_legs: 2.0 * one(standing),
        },
    })
}

/// Time (s) the plant's pump takes to fill the attached PAMs from `from_bar_gauge` to
/// `to_bar_gauge` at the manifold, legs in hold (1,2), subject seated; infinite if it does not
/// get there within 120 s. The crossing is interpolated between steps.
pub fn simulated_refill_s(
    base: &Params,
    pump: PumpModel,
    legs: Legs,
    from_bar_gauge: f64,
    to_bar_gauge: f64,
) -> Result<f64, PlantError> {
    let params = Params {
        pump,
        legs,
        ..base.clone()
    };
    let mut plant = Plant::new(params, 0)?;
    let hold = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::HOLD_AIR)
        .with_leg(Leg::Right, LegValves::HOLD_AIR);
    plant.step(0.02, hold)?;
    let start = pa_from_bar_gauge(from_bar_gauge);
    plant.set_pressure_pa(Chamber::Manifold, start)?;
    for leg in Leg::BOTH {
        if plant.network().attached(leg) {
            plant.set_pressure_pa(crate::pneumatics::pam_of(leg), start)?;
        }
    }
    let pumping = hold
        .with_pump(true)
        .with_valve(Valve::Pump, ValvePosition::Two);
    let target = pa_from_bar_gauge(to_bar_gauge);
    let dt = 0.001;
    let t0 = plant.time_s();
    let mut before = plant.pressure_pa(Chamber::Manifold);
    while plant.time_s() - t0 < 120.0 {
        plant.step(dt, pumping)?;
        let now = plant.pressure_pa(Chamber::Manifold);
        if now >= target {
            let fraction = if now > before {
                (target - before) / (now - before)
            } else {
                1.0
            };
            return Ok(plant.time_s() - t0 - dt * (1.0 - fraction));
        }
        before = now;
    }
    Ok(f64::INFINITY)
}

/// Table I figures for one pump from the plant.
pub fn simulated_figures(
    base: &Params,
    pump: PumpModel,
    after_return: f64,
    standing: f64,
    setpoint: f64,
) -> Result<PumpFigures, PlantError> {
    let one_leg = Legs::Right;
    Ok(PumpFigures::from_refill(Refill {
        with_recovery: PerLegs {
            one_leg: simulated_refill_s(base, pump, one_leg, after_return, setpoint)?,
            both_legs: simulated_refill_s(base, pump, Legs::Both, after_return, setpoint)?,
        },
        without_recovery: PerLegs {
            one_leg: simulated_refill_s(base, pump, one_leg, standing, setpoint)?,
            both_legs: simulated_refill_s(base, pump, Legs::Both, standing, setpoint)?,
        },
    }))
}

/// Largest torque over 0 … the end-stop angle at 8 bar gauge, N·m.
pub fn max_torque_at_8_bar_nm(params: &Params) -> Result<f64, PlantError> {
    let net = crate::pneumatics::Network::new(params)?;
    let arm = net
        .joint
        .max_lever_arm_m(0.0, params.joint.end_stop_angle_rad);
    Ok(net.joint.force_n(8.0e5) * arm)
}

/// The report for a parameter set (the default device: `ModelReport::compute(&Params::default())`).
impl ModelReport {
    /// Runs the cycle and the refills.
    pub fn compute(params: &Params) -> Result<ModelReport, PlantError> {
        let plan = SessionPlan::single();
        let record = session::run(params.clone(), &plan, 0)?;
        let repetition = record.repetitions.first().copied().unwrap_or_default();
        let unassisted_plan = SessionPlan {
            assisted: false,
            ..SessionPlan::single()
        };
        let unassisted = session::run(params.clone(), &unassisted_plan, 0)?
            .repetitions
            .first()
            .copied()
            .unwrap_or_default();
        let cycle = CycleFigures::from_repetition(&repetition);
        let max_8_bar = max_torque_at_8_bar_nm(params)?;
        let figures = CYCLE_TARGETS
            .iter()
            .zip(cycle.values(max_8_bar))
            .map(|(t, model)| FigureRow {
                name: t.name,
                unit: t.unit,
                paper: t.paper,
                model,
                error: model - t.paper,
                tolerance: t.tolerance,
                role: t.role,
                within: (model - t.paper).abs() <= t.tolerance,
            })
            .collect();
        let (paper_return, paper_standing, setpoint) = PAPER_PRESSURES_BAR_GAUGE;
        let paper_inputs = PumpPair {
            bd_04a_20l: eq1_figures(&BD_04A_20L, paper_return, paper_standing, setpoint),
            bd_07a_35l: eq1_figures(&BD_07A_35L, paper_return, paper_standing, setpoint),
        };
        let (ret, stand) = (cycle.pressure_bar.after_return, cycle.pressure_bar.standing);
        let simulated = PumpPair {
            bd_04a_20l: simulated_figures(params, BD_04A_20L, ret, stand, plan.setpoint_bar_gauge)?,
            bd_07a_35l: simulated_figures(params, BD_07A_35L, ret, stand, plan.setpoint_bar_gauge)?,
        };
        Ok(ModelReport {
            table1: Table1 {
                paper_inputs,
                simulated,
            },
            cycle,
            figures,
            sensitivity: sensitivity(params)?,
            choices: Choices::of(params),
            pump_fill: PumpFill::compute(params)?,
            refused_steps: record.refused_steps.count,
            details: Details {
                max_torque_at_8_bar_nm: max_8_bar,
                repetition,
                unassisted,
                params: params.table(),
            },
        })
    }
}

/// A short column heading for a figure.
fn abbreviation(name: &str) -> &'static str {
    match name {
        "charged" => "charged",
        "standing pressure" => "p standing",
        "after return" => "p return",
        "transparent sitting" => "p transparent",
        "rise start torque" => "T rise",
        "standing torque" => "T standing",
        "sit peak torque" => "T sit peak",
        _ => "T 8 bar",
    }
}

impl fmt::Display for ModelReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "JSI-KneExo plant model (kneexo-plant-sim)")?;
        writeln!(f)?;
        writeln!(
            f,
            "Sit-stand cycle (right leg)             model    paper  error  tolerance  role"
        )?;
        for r in &self.figures {
            let flag = if r.within { "" } else { "  OUTSIDE" };
            writeln!(
                f,
                "  {:<22} {:>4} {:>7.2} {:>8.2} {:>+6.2}   ±{:<5}   {:?}{}",
                r.name, r.unit, r.model, r.paper, r.error, r.tolerance, r.role, flag
            )?;
        }
        writeln!(
            f,
            "  integrator: {} refused step pieces in the cycle",
            self.refused_steps
        )?;
        writeln!(f)?;
        writeln!(f, "Choices")?;
        let c = &self.choices;
        writeln!(f, "  coupling   {}", c.coupling)?;
        writeln!(f, "  PAM force  {}", c.pam_force)?;
        writeln!(f, "  thermal    {}", c.thermal)?;
        writeln!(f, "  friction   {}", c.friction)?;
        writeln!(f, "  pump       {}", c.pump)?;
        let pf = &self.pump_fill;
        writeln!(
            f,
            "  Eq. 1 fill with a linear pump curve at the rated free flow: the BD-04A-20L charged \
             {:.0} cm³ (fitted);\n  that volume predicts the BD-07A-35L's k = {:.3} s (paper \
             {:.4} s); one PAM chamber is {:.1} cm³,\n  so both legs would take {:.2}× one \
             leg, not Table I's 2×",
            pf.charged_volume_cm3,
            pf.predicted_k_bd_07a_35l_s,
            pf.paper_k_bd_07a_35l_s,
            pf.pam_chamber_cm3,
            pf.both_legs_ratio
        )?;
        writeln!(
            f,
            "  the model's one-PAM system takes air as {:.0} cm³ at 0 bar, {:.0} cm³ at 3.2 bar: \
             the closest linear curve ({:.1} l/min)\n  fills it up to {:.2} bar off Eq. 1, so \
             the plant's pump follows Eq. 1 (Q = M'(p)(p_max − p)/k), the measured fill",
            pf.model_system_cm3[0],
            pf.model_system_cm3[1],
            pf.linear_free_flow_l_per_min,
            pf.linear_max_deviation_bar
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "Sensitivity: change of each figure for −10 % / +10 % of an assumed parameter"
        )?;
        write!(f, "  {:<36}", "parameter")?;
        for t in &CYCLE_TARGETS {
            write!(f, " {:>13}", abbreviation(t.name))?;
        }
        writeln!(f)?;
        for row in &self.sensitivity {
            write!(f, "  {:<36}", row.parameter)?;
            for (m, p) in row.minus_10_percent.iter().zip(&row.plus_10_percent) {
                write!(f, " {:>+6.3}/{:<+6.3}", m, p)?;
            }
            writeln!(f)?;
        }
        writeln!(f)?;
        writeln!(
            f,
            "Table I (refill s: with one/both, without one/both; frequency /min; endurance)"
        )?;
        let pairs = [
            ("Eq. 1, paper pressures", &self.table1.paper_inputs),
            ("plant, own cycle pressures", &self.table1.simulated),
        ];
        for (i, (name, printed_refill, printed_freq, printed_ratio)) in
            PAPER_TABLE_1.iter().enumerate()
        {
            writeln!(f, "  {name}")?;
            for (label, pair) in pairs {
                let p = if i == 0 {
                    &pair.bd_04a_20l
                } else {
                    &pair.bd_07a_35l
                };
                writeln!(
                    f,
                    "    {:<27} {:>5.2} {:>5.2} {:>5.2} {:>5.2}   {:>6.2} {:>6.2}   {:.2}",
                    label,
                    p.refill_s.with_recovery.one_leg,
                    p.refill_s.with_recovery.both_legs,
                    p.refill_s.without_recovery.one_leg,
                    p.refill_s.without_recovery.both_legs,
                    p.max_frequency_per_min.with_recovery,
                    p.max_frequency_per_min.without_recovery,
                    p.endurance_ratio
                )?;
            }
            writeln!(
                f,
                "    {:<27} {:>5.2} {:>5.2} {:>5.2} {:>5.2}   {:>6.2} {:>6.2}   {:.2}",
                "printed in the paper",
                printed_refill[0],
                printed_refill[1],
                printed_refill[2],
                printed_refill[3],
                printed_freq[0],
                printed_freq[1],
                printed_ratio
            )?;
        }
        writeln!(f)?;
        let (a, u) = (&self.details.repetition, &self.details.unassisted);
        writeln!(
            f,
            "Subject knee moment, mean, right leg (model quantity, N·m)   assisted  unassisted"
        )?;
        writeln!(
            f,
            "  standing up                                              {:>8.1}  {:>10.1}",
            a.stand_up_subject_nm, u.stand_up_subject_nm
        )?;
        writeln!(
            f,
            "  sitting down                                             {:>8.1}  {:>10.1}",
            a.sit_down_subject_nm, u.sit_down_subject_nm
        )?;
        writeln!(f)?;
        writeln!(f, "Parameters")?;
        for row in &self.details.params {
            writeln!(
                f,
                "  {:<36} {:>12.6} {:<10} {:?}",
                row.name, row.value, row.unit, row.provenance
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Into a rigid volume a linear pump is Eq. 1: the closest curve is the one with
    /// k = V p_max / (p_atm Q0), and it follows Eq. 1 to the integrator's accuracy.
    #[test]
    fn the_closest_linear_pump_to_eq1_into_a_rigid_volume_is_exact() {
        let (v, rt) = (150e-6, 287.05 * 293.15);
        let p_atm = kneexo_protocol::units::ATMOSPHERE_PA;
        let (q0, worst_pa) = closest_linear_pump(&BD_04A_20L, p_atm / rt, &|_| v / rt);
        let expected = v * 3.32 * PA_PER_BAR / (p_atm * BD_04A_20L.time_constant_s);
        assert!(
            (q0 - expected).abs() < 1e-6 * expected,
            "{q0} vs {expected} m³/s"
        );
        assert!(worst_pa < 1.0, "{worst_pa} Pa off Eq. 1");
    }
}

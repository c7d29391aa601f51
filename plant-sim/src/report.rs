//! The model report behind `kneexo model`: Table I of the paper (refill times, highest
//! actuation frequency and battery endurance gain with and without air recovery, both pumps)
//! and the calibrated sit-stand cycle, every number computed here.
//!
//! `paper_inputs` applies Eq. 1 to the paper's measured pressures (2.46 and 1.85 bar up to
//! 3.2 bar); `simulated` runs the plant: the pump refills the PAMs from the pressures the
//! simulated cycle ends at (after air return: with recovery; after standing up: without).
//! Both legs' refill is the two-PAM plant's own; frequency = 60 s / both-leg refill, endurance
//! ratio = refill without / with recovery (as Table I's notes). The JSON shape
//! ([`ModelReport`]'s serde form) is fixed by issue 3; pressures bar gauge, times s,
//! frequencies per minute, torques N·m.

use core::fmt;

use kneexo_protocol::sim::{Chamber, Legs};
use kneexo_protocol::types::{Actuators, Leg, LegValves, Valve, ValvePosition};
use kneexo_protocol::units::pa_from_bar_gauge;
use serde::Serialize;

use crate::error::PlantError;
use crate::params::{ParamRow, Params};
use crate::plant::Plant;
use crate::pump::{BD_04A_20L, BD_07A_35L, PumpModel};
use crate::session::{self, Repetition, SessionPlan};

/// A figure the paper reports and the tolerance MODEL.md allows the calibrated model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Name, as in [`CycleFigures`].
    pub name: &'static str,
    /// The paper's value.
    pub paper: f64,
    /// MODEL.md's tolerance (±).
    pub tolerance: f64,
    /// Unit.
    pub unit: &'static str,
}

/// The paper's cycle figures with MODEL.md's tolerances, in [`CycleFigures::values`] order.
pub const CYCLE_TARGETS: [Target; 7] = [
    Target {
        name: "charged",
        paper: 3.2,
        tolerance: 0.05,
        unit: "bar",
    },
    Target {
        name: "standing pressure",
        paper: 1.85,
        tolerance: 0.05,
        unit: "bar",
    },
    Target {
        name: "after return",
        paper: 2.46,
        tolerance: 0.05,
        unit: "bar",
    },
    Target {
        name: "rise start torque",
        paper: 6.7,
        tolerance: 0.7,
        unit: "Nm",
    },
    Target {
        name: "standing torque",
        paper: 2.0,
        tolerance: 0.3,
        unit: "Nm",
    },
    Target {
        name: "sit peak torque",
        paper: 14.88,
        tolerance: 1.5,
        unit: "Nm",
    },
    Target {
        name: "max torque at 8 bar",
        paper: 20.0,
        tolerance: 1.0,
        unit: "Nm",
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
    /// After standing up (⑤).
    pub standing: f64,
    /// After the air return (⑦).
    pub after_return: f64,
}

/// Cycle torques, N·m (right leg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleTorques {
    /// Largest torque while standing up (④).
    pub rise_start: f64,
    /// At standing (④ → ⑤).
    pub standing: f64,
    /// Quasi-passive peak while sitting down (⑤).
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
            },
            torque_nm: CycleTorques {
                rise_start: r.rise_start_nm,
                standing: r.standing_nm,
                sit_peak: r.sit_peak_nm,
            },
        }
    }

    /// The six figures and the given 8-bar torque, in [`CYCLE_TARGETS`] order.
    pub fn values(&self, max_torque_at_8_bar_nm: f64) -> [f64; 7] {
        [
            self.pressure_bar.charged,
            self.pressure_bar.standing,
            self.pressure_bar.after_return,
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

/// The whole report; its serde form is the `kneexo model --json` shape.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelReport {
    /// Table I.
    pub table1: Table1,
    /// The calibrated cycle.
    pub cycle: CycleFigures,
    /// Extra figures for the human-readable form (not in the JSON).
    #[serde(skip)]
    pub details: Details,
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
            details: Details {
                max_torque_at_8_bar_nm: max_torque_at_8_bar_nm(params)?,
                repetition,
                unassisted,
                params: params.table(),
            },
        })
    }
}

impl fmt::Display for ModelReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "JSI-KneExo plant model (kneexo-plant-sim)")?;
        writeln!(f)?;
        writeln!(
            f,
            "Calibrated sit-stand cycle (right leg)      model   paper   tolerance"
        )?;
        let values = self.cycle.values(self.details.max_torque_at_8_bar_nm);
        for (t, v) in CYCLE_TARGETS.iter().zip(values) {
            let flag = if (v - t.paper).abs() <= t.tolerance {
                ""
            } else {
                "  OUTSIDE"
            };
            writeln!(
                f,
                "  {:<24} {:>4}  {:>8.2} {:>7.2}   ±{:<5}{}",
                t.name, t.unit, v, t.paper, t.tolerance, flag
            )?;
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

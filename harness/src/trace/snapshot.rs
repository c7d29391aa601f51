//! The discrete outcome of a run, as the snapshot tests hold it: per leg and repetition the
//! phase transitions with their causes and times (relative to the rise, quantised to
//! [`TIME_STEP_S`]), the key figures rounded to [`PRESSURE_STEP_BAR`] and [`TORQUE_STEP_NM`],
//! the faults raised and the verdicts. A behaviour change shows up as a reviewable diff of
//! this, while the float noise below those steps does not.

use serde::Serialize;

use kneexo_protocol::Leg;
use kneexo_protocol::units::bar_gauge_from_pa;

use crate::runner::RunResult;
use crate::scenario::{fault_name, phase_name};

/// Time quantum, s.
pub const TIME_STEP_S: f64 = 0.1;
/// Pressure quantum, bar.
pub const PRESSURE_STEP_BAR: f64 = 0.05;
/// Torque quantum, N·m.
pub const TORQUE_STEP_NM: f64 = 0.25;

fn q(v: f64, step: f64) -> f64 {
    let r = (v / step).round() * step;
    // Print 0.30000000000000004 as 0.3.
    (r * 1e6).round() / 1e6
}

/// One repetition of one leg.
#[derive(Debug, Serialize)]
pub struct RepetitionSnapshot {
    /// Rise time from the timeline's start, s.
    pub rise_s: f64,
    /// `phase (cause) +t` for each transition after the rise.
    pub transitions: Vec<String>,
    /// Pressures at ③ ④ ⑤ ⑦, bar gauge.
    pub pressure_bar: [Option<f64>; 4],
    /// Torques at the rise, standing and the sitting peak, N·m.
    pub torque_nm: [Option<f64>; 3],
    /// Top-up after this repetition, s.
    pub refill_s: Option<f64>,
}

/// A run's discrete outcome.
#[derive(Debug, Serialize)]
pub struct RunSnapshot {
    /// Scenario name.
    pub scenario: String,
    /// First charge, s.
    pub initial_charge_s: Option<f64>,
    /// Per leg.
    pub left: Vec<RepetitionSnapshot>,
    /// Per leg.
    pub right: Vec<RepetitionSnapshot>,
    /// Faults raised, with their time from the timeline's start.
    pub faults: Vec<String>,
    /// `PASS label` / `FAIL label`.
    pub verdicts: Vec<String>,
}

/// The snapshot of a run.
pub fn of(result: &RunResult) -> RunSnapshot {
    let rec = &result.recording;
    let start = rec.start_s;
    let changes = crate::analysis::phase_changes(rec);
    let legs = Leg::BOTH.map(|leg| {
        let events: Vec<_> = changes
            .iter()
            .filter(|t| t.leg == leg)
            .map(|t| (t.t, t.to, t.cause))
            .collect();
        result.analysis.legs[leg.index()]
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let next_rise = result.analysis.legs[leg.index()]
                    .get(i + 1)
                    .map(|n| n.rise_s)
                    .unwrap_or(f64::INFINITY);
                let transitions = events
                    .iter()
                    .filter(|(t, _, _)| *t >= r.rise_s && *t < next_rise)
                    .map(|(t, p, c)| {
                        let cause = match c {
                            Some(c) => format!("{c:?}"),
                            None => "telemetry only".to_string(),
                        };
                        format!(
                            "{} ({cause}) +{}",
                            phase_name(*p),
                            q(t - r.rise_s, TIME_STEP_S)
                        )
                    })
                    .collect();
                let p = |v: Option<f64>| v.map(|x| q(bar_gauge_from_pa(x), PRESSURE_STEP_BAR));
                let t = |v: Option<f64>| v.map(|x| q(x, TORQUE_STEP_NM));
                RepetitionSnapshot {
                    rise_s: q(r.rise_s - start, TIME_STEP_S),
                    transitions,
                    pressure_bar: [
                        p(r.charged_pa),
                        p(r.rise_pa),
                        p(r.standing_pa),
                        p(r.after_return_pa),
                    ],
                    torque_nm: [
                        t(r.rise_torque_nm),
                        t(r.standing_torque_nm),
                        t(r.sit_peak_torque_nm),
                    ],
                    refill_s: r.refill_s.map(|x| q(x, TIME_STEP_S)),
                }
            })
            .collect::<Vec<_>>()
    });
    let [left, right] = legs;
    RunSnapshot {
        scenario: result.scenario.name.clone(),
        initial_charge_s: result.analysis.initial_charge_s.map(|x| q(x, TIME_STEP_S)),
        left,
        right,
        faults: result
            .analysis
            .faults
            .iter()
            .map(|(t, f)| format!("{} at {}", fault_name(*f), q(t - start, TIME_STEP_S)))
            .collect(),
        verdicts: result
            .outcomes
            .iter()
            .map(|o| format!("{} {}", if o.passed { "PASS" } else { "FAIL" }, o.label))
            .collect(),
    }
}

//! What a run prints: the per-repetition table (phases reached, pressures, torques, refill
//! time) and the verdict, and the JSON of `run --json` and `model --json`. Pressures in bar
//! gauge here, at the edge.

use std::fmt::Write as _;

use kneexo_protocol::Leg;
use kneexo_protocol::units::bar_gauge_from_pa;

use kneexo_plant_sim::ModelReport;
use kneexo_plant_sim::report::PAPER_TABLE_1;
use serde_json::json;

use crate::analysis::{Analysis, Outcome};
use crate::runner::{Ending, NOT_DETECTED, RunResult};
use crate::scenario::{Scenario, fault_name, phase_name};
use crate::targets::transport::EmulatedFirmware;
use crate::trace::derived::paper_state;
use crate::trace::export::snake;

/// Width of the phase column: the paper's whole repetition,
/// "torque damper air_return holding charging charged", fits.
const PHASES_W: usize = 52;

fn bar(v: Option<f64>) -> String {
    v.map(|p| format!("{:.2}", bar_gauge_from_pa(p)))
        .unwrap_or_else(|| "–".into())
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "–".into())
}

/// The per-repetition table of one leg.
pub fn repetition_table(analysis: &Analysis, leg: Leg) -> String {
    let reps = &analysis.legs[leg.index()];
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>4}  {:<PHASES_W$} {:>7} {:>7} {:>7} {:>7}  {:>7} {:>7} {:>7}  {:>7}",
        "rep",
        "phases from the rise",
        "p3 bar",
        "p4 bar",
        "p5 bar",
        "p7 bar",
        "T4 N·m",
        "T5 N·m",
        "Tsit",
        "refill s"
    );
    for (i, r) in reps.iter().enumerate() {
        let phases: Vec<&str> = r.phases.iter().map(|(p, _)| phase_name(*p)).collect();
        let mut phases = phases.join(" ");
        if phases.len() > PHASES_W {
            phases.truncate(PHASES_W - 3);
            phases.push_str("...");
        }
        let _ = writeln!(
            out,
            "{:>4}  {:<PHASES_W$} {:>7} {:>7} {:>7} {:>7}  {:>7} {:>7} {:>7}  {:>7}",
            i + 1,
            phases,
            bar(r.charged_pa),
            bar(r.rise_pa),
            bar(r.standing_pa),
            bar(r.after_return_pa),
            num(r.rise_torque_nm, 2),
            num(r.standing_torque_nm, 2),
            num(r.sit_peak_torque_nm, 2),
            num(r.refill_s, 2),
        );
    }
    out
}

/// The whole run report: header, table per leg, pump time, verdicts.
pub fn run_report(
    scenario: &Scenario,
    target: &str,
    firmware: Option<&EmulatedFirmware>,
    analysis: &Analysis,
    outcomes: &[Outcome],
) -> String {
    let mut out = measured(scenario, target, firmware, analysis);
    for o in outcomes {
        let _ = writeln!(
            out,
            "{} {} ({}): {}",
            if o.passed { "PASS" } else { "FAIL" },
            o.label,
            o.location,
            o.detail
        );
    }
    let failed = outcomes.iter().filter(|o| !o.passed).count();
    let _ = writeln!(
        out,
        "\nverdict: {} ({} of {} expectations held)",
        if failed == 0 { "PASS" } else { "FAIL" },
        outcomes.len() - failed,
        outcomes.len()
    );
    out
}

/// The report of a run, however it ended: [`run_report`] for a session that ran to its end;
/// for one stopped early, what was measured up to then, why it ended and that its
/// expectations were not checked.
pub fn ending_report(r: &RunResult) -> String {
    let why = match &r.ending {
        Ending::Completed => {
            return run_report(
                &r.scenario,
                &r.target,
                r.firmware.as_ref(),
                &r.analysis,
                &r.outcomes,
            );
        }
        Ending::NotDetected(what) => format!("{NOT_DETECTED}: {what}"),
        Ending::Interrupted(how) => how.clone(),
    };
    let mut out = measured(&r.scenario, &r.target, r.firmware.as_ref(), &r.analysis);
    let _ = writeln!(
        out,
        "partial report: the session ended after {:.1} s of the timeline; the device was made safe; expectations not checked",
        (r.recording.end_s - r.recording.start_s).max(0.0)
    );
    let _ = writeln!(out, "\nverdict: {why}");
    out
}

/// Header, the table per leg and the pump time: what was measured.
fn measured(
    scenario: &Scenario,
    target: &str,
    firmware: Option<&EmulatedFirmware>,
    analysis: &Analysis,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "scenario {} on {target}", scenario.name);
    if let Some(f) = firmware {
        let _ = writeln!(out, "firmware sha256 {} in {}", f.sha256, f.emulator);
        let _ = writeln!(out, "unlike sim: {}", f.differences.join("; "));
    }
    if !scenario.description.is_empty() {
        let _ = writeln!(out, "  {}", scenario.description);
    }
    for i in &scenario.sim.identified {
        let _ = writeln!(
            out,
            "model with measured {} from {} ({} on {})",
            measured_values(&i.values),
            i.file,
            i.provenance.date,
            i.provenance.target
        );
    }
    let _ = writeln!(
        out,
        "first charge {} s, pump on {:.2} s in all, faults raised: {}",
        num(analysis.initial_charge_s, 2),
        analysis.pump_on_s,
        if analysis.faults.is_empty() {
            "none".to_string()
        } else {
            analysis
                .faults
                .iter()
                .map(|(_, f)| crate::scenario::fault_name(*f))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    for leg in Leg::BOTH {
        if analysis.legs[leg.index()].is_empty() {
            continue;
        }
        let _ = writeln!(
            out,
            "\n{} leg (p3 charged, p4 rise, p5 standing, p7 after air return; T4 start of rise, T5 standing, Tsit quasi-passive peak)",
            match leg {
                Leg::Left => "left",
                Leg::Right => "right",
            }
        );
        out.push_str(&repetition_table(analysis, leg));
    }
    let _ = writeln!(out);
    out
}

/// `kneexo model --json`: everything the text report shows, in one place. `table1` and
/// `cycle` are the report's own serde form; beside them the paper's values as printed with
/// the model's tolerances (`figures`, each fitted or predicted, and `table1_printed`), the sensitivity table, the model's named choices, the pump fill and the integrator's refused steps, the largest torque at 8 bar,
/// the subject's knee moments, and the parameters with their provenance. Pressures bar
/// gauge, times s, frequencies per minute, torques and moments N·m.
pub fn model_json(report: &ModelReport) -> serde_json::Value {
    let d = &report.details;
    let mut printed = serde_json::Map::new();
    for (pump, refill, frequency, ratio) in PAPER_TABLE_1 {
        printed.insert(
            pump.to_string(),
            json!({
                "refill_s": {
                    "with_recovery": {"one_leg": refill[0], "both_legs": refill[1]},
                    "without_recovery": {"one_leg": refill[2], "both_legs": refill[3]},
                },
                "max_frequency_per_min": {
                    "with_recovery": frequency[0],
                    "without_recovery": frequency[1],
                },
                "endurance_ratio": ratio,
            }),
        );
    }
    let moments = |r: &kneexo_plant_sim::session::Repetition| {
        json!({
            "stand_up_required_nm": r.stand_up_required_nm,
            "stand_up_subject_nm": r.stand_up_subject_nm,
            "sit_down_required_nm": r.sit_down_required_nm,
            "sit_down_subject_nm": r.sit_down_subject_nm,
        })
    };
    let parameters: Vec<serde_json::Value> = d
        .params
        .iter()
        .map(|p| {
            json!({
                "name": p.name,
                "value": p.value,
                "unit": p.unit,
                "provenance": snake(format!("{:?}", p.provenance)),
            })
        })
        .collect();
    json!({
        "table1": report.table1,
        "cycle": report.cycle,
        "figures": report.figures,
        "sensitivity": report.sensitivity,
        "choices": report.choices,
        "pump_fill": report.pump_fill,
        "refused_steps": report.refused_steps,
        "table1_printed": printed,
        "max_torque_at_8_bar_nm": d.max_torque_at_8_bar_nm,
        "subject_moments_right_leg": {
            "assisted": moments(&d.repetition),
            "unassisted": moments(&d.unassisted),
        },
        "parameters": parameters,
    })
}

fn gauge(v: Option<f64>) -> Option<f64> {
    v.map(bar_gauge_from_pa)
}

/// `kneexo run --json`: the run in the units and names of the rest of the command line —
/// pressures bar gauge, host times s from the timeline's start, phases and causes and faults
/// by their scenario names (`air_return`, `rise_detected`, `emergency_stop`) with the
/// paper's state number ①–⑦ of each phase.
pub fn run_json(result: &RunResult) -> serde_json::Value {
    let start = result.recording.start_s;
    let a = &result.analysis;
    let leg = |leg: Leg| -> Vec<serde_json::Value> {
        a.legs[leg.index()]
            .iter()
            .map(|r| {
                let phases: Vec<serde_json::Value> = r
                    .phases
                    .iter()
                    .map(|(p, c)| {
                        json!({
                            "phase": phase_name(*p),
                            "paper_state": paper_state(*p),
                            "cause": c.map(|c| snake(format!("{c:?}"))),
                        })
                    })
                    .collect();
                json!({
                    "rise_s": r.rise_s - start,
                    "phases": phases,
                    "charged_bar_gauge": gauge(r.charged_pa),
                    "rise_bar_gauge": gauge(r.rise_pa),
                    "standing_bar_gauge": gauge(r.standing_pa),
                    "after_return_bar_gauge": gauge(r.after_return_pa),
                    "rise_torque_nm": r.rise_torque_nm,
                    "standing_torque_nm": r.standing_torque_nm,
                    "sit_peak_torque_nm": r.sit_peak_torque_nm,
                    "refill_s": r.refill_s,
                })
            })
            .collect()
    };
    let faults: Vec<serde_json::Value> = a
        .faults
        .iter()
        .map(|(t, f)| json!({"t_s": t - start, "fault": fault_name(*f)}))
        .collect();
    let mut report = json!({
        "scenario": result.scenario.name,
        "target": result.target,
        "firmware": result.firmware.as_ref().map(|f| json!({
            "sha256": f.sha256,
            "emulator": f.emulator,
            "unlike_sim": f.differences,
        })),
        "trace": result.trace,
        "passed": result.passed(),
        "ending": match &result.ending {
            Ending::Completed => "completed".to_string(),
            Ending::NotDetected(what) => format!("{NOT_DETECTED}: {what}"),
            Ending::Interrupted(how) => how.clone(),
        },
        "initial_charge_s": a.initial_charge_s,
        "pump_on_s": a.pump_on_s,
        "repetitions": {"left": leg(Leg::Left), "right": leg(Leg::Right)},
        "faults": faults,
        "outcomes": result.outcomes,
    });
    if !result.scenario.sim.identified.is_empty() {
        report["identified"] = json!(result.scenario.sim.identified);
    }
    report
}

/// An identification result's values as the run report names them.
fn measured_values(v: &crate::identify::result::Values) -> String {
    match *v {
        crate::identify::result::Values::Pump {
            pams,
            p_max_bar_gauge,
            k_s,
            ..
        } => format!(
            "pump p_max {p_max_bar_gauge:.3} bar, k {k_s:.4} s (fill of {pams} PAM{})",
            if pams == 1 { "" } else { "s" }
        ),
        crate::identify::result::Values::Volume { dead_volume_m3 } => {
            format!("dead volume {:.2} cm³", dead_volume_m3 * 1e6)
        }
    }
}

//! What a run prints: the per-repetition table (phases reached, pressures, torques, refill
//! time) and the verdict. Pressures in bar gauge here, at the edge.

use std::fmt::Write as _;

use kneexo_protocol::Leg;
use kneexo_protocol::units::bar_gauge_from_pa;

use crate::analysis::{Analysis, Outcome};
use crate::runner::{Ending, NOT_DETECTED, RunResult};
use crate::scenario::{Scenario, phase_name};
use crate::targets::transport::EmulatedFirmware;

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

//! `kneexo trace summary` and `kneexo trace diff`: a readable account of one trace, and the
//! comparison of two as "what changed in behaviour".
//!
//! Both rebuild the session's [`Recording`] from the trace ([`recording`]) and read it with
//! the analysis' own reconstruction ([`phase_changes`], [`faults_raised`]): a phase change or
//! a fault whose event the link lost, but whose phase or flag the telemetry shows, counts here
//! exactly as it counts in the verdicts.
//!
//! The diff reports, in this order: what differs in the set-up (scenario, target, seed, the
//! board firmware's build; not itself a difference of behaviour), verdicts that changed, a
//! trace that ends early, phase transitions and faults paired by time (per leg, each with
//! its nearest counterpart of the same kind within the time tolerance, so two legs' events
//! of the same millisecond in either order are equal), then the signals sample by sample up
//! to the shorter trace's end.
//! Default tolerances are derived from the sensor calibration: one and a half counts of the
//! pressure transducer and of the load cell, so that a difference of one count (rounding on
//! either side of a step) passes and two counts do not.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::sim::{LinkSetup, SimReply};
use kneexo_protocol::types::{Fault, Leg, Valve};
use kneexo_protocol::units::bar_gauge_from_pa;
use kneexo_protocol::{Command, DeviceMessage, EventKind, Telemetry};

use crate::analysis::{Transition, faults_raised, phase_changes};
use crate::scenario::{Scenario, fault_name, phase_name};
use crate::session::{Recording, SETTLE_S, Timed};
use crate::trace::{Direction, Record, Trace};

/// What the session saw, rebuilt from its trace: hello, telemetry and events with their host
/// times, lost and rejected frames, the simulated link's settings, and the timeline's start
/// (the answer to the set-up's `arm`) and end (start + the scenario's motion + the settling
/// time, when the header's scenario parses; otherwise open-ended).
pub fn recording(trace: &Trace) -> Recording {
    let mut rec = Recording::default();
    let mut last_seq: Option<u16> = None;
    let mut arm_request: Option<u16> = None;
    for r in &trace.records {
        match r {
            Record::Sent { message, .. }
                if arm_request.is_none() && matches!(message.command, Command::Arm) =>
            {
                arm_request = Some(message.request_id);
            }
            Record::RxError { .. } => rec.rejected_frames += 1,
            Record::Sim {
                reply: SimReply::Link { setup, .. },
                ..
            } => rec.link = Some(*setup),
            Record::Sim {
                reply:
                    SimReply::LinkCounters {
                        to_device, to_host, ..
                    },
                ..
            } => rec.link_damage = Some([*to_device, *to_host]),
            _ => {}
        }
        let Some((t, message)) = r.device_message() else {
            continue;
        };
        let hello = matches!(message.message, DeviceMessage::HelloReply(_));
        if let (Some(last), false) = (last_seq, hello) {
            rec.lost_frames += u64::from(message.seq.wrapping_sub(last).wrapping_sub(1));
        }
        last_seq = Some(message.seq);
        match message.message {
            DeviceMessage::Telemetry(value) => rec.telemetry.push(Timed { t, value }),
            DeviceMessage::Event(value) => rec.events.push(Timed { t, value }),
            DeviceMessage::HelloReply(h) => {
                rec.hello.get_or_insert(h);
            }
            answer => {
                if rec.start_s == 0.0 && arm_request.is_some() && answer.request_id() == arm_request
                {
                    rec.start_s = t;
                }
            }
        }
    }
    let h = &trace.header;
    if rec.start_s > 0.0
        && let Ok(s) = Scenario::parse(
            &h.scenario_source,
            &h.scenario_file,
            kneexo_firmware::DEFAULT_CONFIG,
        )
    {
        rec.end_s = rec.start_s + s.motion_end_s() + SETTLE_S;
    }
    rec
}

fn timeline_end(rec: &Recording) -> f64 {
    if rec.end_s > 0.0 {
        rec.end_s
    } else {
        f64::INFINITY
    }
}

/// A simulated link's settings in words: `115200 baud 8N1, bit flips 1e-4, …` or `ideal`.
pub fn describe_link(setup: &LinkSetup) -> String {
    let mut parts = Vec::new();
    if setup.baud > 0 {
        parts.push(format!("{} baud 8N1", setup.baud));
    }
    for (name, ppb) in [
        ("bit flips", setup.flip_ppb),
        ("byte drops", setup.drop_ppb),
        ("byte duplicates", setup.dup_ppb),
    ] {
        if ppb > 0 {
            parts.push(format!("{name} {:.1e}", f64::from(ppb) * 1e-9));
        }
    }
    if setup.delay_us > 0 {
        parts.push(format!("delay {} ms", f64::from(setup.delay_us) * 1e-3));
    }
    if parts.is_empty() {
        return "ideal (no line rate, no damage)".into();
    }
    if setup.flip_ppb + setup.drop_ppb + setup.dup_ppb > 0 {
        parts.push(format!("damage seed {}", setup.seed));
    }
    parts.join(", ")
}

/// [`describe_link`] for a trace's link: on an emulated board (`emulated`) a link without a
/// line rate of its own still carries the bytes at the emulated UART's rate, so it is not
/// called ideal there.
fn describe_link_of(setup: &LinkSetup, emulated: bool) -> String {
    if !emulated || setup.baud > 0 {
        return describe_link(setup);
    }
    let damage = if [
        setup.flip_ppb,
        setup.drop_ppb,
        setup.dup_ppb,
        setup.delay_us,
    ]
    .iter()
    .all(|&v| v == 0)
    {
        "no damage".to_string()
    } else {
        describe_link(setup)
    };
    format!("{damage}; the bytes cross the emulated board's UART0 at its own rate")
}

fn leg_name(leg: Leg) -> &'static str {
    match leg {
        Leg::Left => "left",
        Leg::Right => "right",
    }
}

/// Whether a fault raise at host time `t` has its event in the recording (the raise is
/// dated at the earlier of the event and the first telemetry frame with the flag).
fn has_event(rec: &Recording, t: f64, fault: Fault) -> bool {
    rec.events.iter().any(|e| {
        matches!(e.value.kind, EventKind::FaultRaised { fault: f } if f == fault)
            && (e.t - t).abs() < 0.5
    })
}

/// The readable summary of a trace.
pub fn summary(trace: &Trace) -> String {
    let h = &trace.header;
    let rec = recording(trace);
    let mut out = String::new();
    let _ = writeln!(out, "scenario   {} ({})", h.scenario, h.scenario_file);
    let _ = writeln!(out, "target     {} (seed {})", h.target, h.seed);
    if let (Some(sha256), Some(emulator)) = (&h.firmware_sha256, &h.emulator) {
        let _ = writeln!(out, "firmware   ELF sha256 {sha256} in {emulator}");
    }
    for difference in &h.unlike_sim {
        let _ = writeln!(out, "unlike sim {difference}");
    }
    let _ = writeln!(
        out,
        "host       kneexo-harness {}, protocol v{}, schema 0x{:08x}",
        h.harness_version, h.protocol_version, h.schema_id
    );
    if let Some(hr) = rec.hello {
        let v = hr.firmware_version;
        let _ = writeln!(
            out,
            "device     {:?} firmware {}.{}.{}, protocol v{}, schema 0x{:08x}, {} Hz, reset {:?}{}",
            hr.board,
            v.major,
            v.minor,
            v.patch,
            hr.protocol_version,
            hr.schema_id,
            hr.control_rate_hz,
            hr.reset_cause,
            if hr.accepted {
                ""
            } else {
                " (refused the session)"
            }
        );
    }
    let _ = writeln!(
        out,
        "calibration {}",
        match trace.calibration() {
            Some(stored) => crate::calibrate::describe(&stored),
            None =>
                "not recorded (a trace written before the device stored its calibration)".into(),
        }
    );
    let (mut tx, mut rx) = (0usize, 0usize);
    let mut last_t: f64 = 0.0;
    for r in &trace.records {
        match r {
            Record::Frame {
                dir: Direction::Tx,
                t,
                ..
            } => {
                tx += 1;
                last_t = last_t.max(*t)
            }
            Record::Frame {
                dir: Direction::Rx,
                t,
                ..
            } => {
                rx += 1;
                last_t = last_t.max(*t)
            }
            Record::Telemetry(f) => {
                rx += 1;
                last_t = last_t.max(f.t)
            }
            _ => {}
        }
    }
    let _ = writeln!(out, "duration   {last_t:.3} s of host time");
    if rec.start_s > 0.0 {
        let _ = writeln!(
            out,
            "timeline   from {:.3} s{}",
            rec.start_s,
            if rec.end_s > 0.0 {
                format!(" to {:.3} s", rec.end_s)
            } else {
                String::new()
            }
        );
    }
    let _ = writeln!(
        out,
        "frames     {tx} sent, {rx} received, {} rejected, {} lost (sequence gaps)",
        rec.rejected_frames, rec.lost_frames
    );
    let _ = writeln!(
        out,
        "messages   {} telemetry, {} events",
        rec.telemetry.len(),
        rec.events.len()
    );
    if let (Some(first), Some(last)) = (rec.telemetry.first(), rec.telemetry.last()) {
        let p = rec
            .telemetry
            .iter()
            .map(|s| f64::from(s.value.manifold_pressure_pa));
        let (mn, mx) = p.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let _ = writeln!(
            out,
            "pressure   {:.2} … {:.2} bar gauge",
            bar_gauge_from_pa(mn),
            bar_gauge_from_pa(mx)
        );
        let worst = rec
            .telemetry
            .iter()
            .map(|t| t.value.worst_step_us)
            .max()
            .unwrap_or(0);
        let l = last.value.link;
        let _ = writeln!(
            out,
            "device     worst control step {worst} µs, {} overruns; link rx {} ok / {} rejected, tx {} dropped; device time {:.3} … {:.3} s",
            last.value.overruns,
            l.rx_frames,
            l.rx_errors,
            l.tx_dropped,
            first.value.time_us as f64 * 1e-6,
            last.value.time_us as f64 * 1e-6
        );
    }
    if let Some(setup) = &rec.link {
        let _ = writeln!(
            out,
            "link       {}",
            describe_link_of(setup, h.emulator.is_some())
        );
    }
    if let Some(damage) = &rec.link_damage {
        for (dir, d) in [("to device", damage[0]), ("to host  ", damage[1])] {
            let _ = writeln!(
                out,
                "link {dir} {} bytes: {} bits flipped, {} dropped, {} duplicated, {} cut",
                d.bytes, d.flipped_bits, d.dropped, d.duplicated, d.cut
            );
        }
    }
    let transitions = phase_changes(&rec);
    let mut counts: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for t in &transitions {
        let c = counts
            .entry(format!("{} → {}", phase_name(t.from), phase_name(t.to)))
            .or_default();
        c.0 += 1;
        if t.cause.is_none() {
            c.1 += 1;
        }
    }
    let _ = writeln!(out, "transitions (both legs):");
    for (k, (n, rebuilt)) in &counts {
        let _ = writeln!(
            out,
            "  {n:>4} × {k}{}",
            if *rebuilt > 0 {
                format!(" ({rebuilt} seen in telemetry only, the event lost)")
            } else {
                String::new()
            }
        );
    }
    let faults: Vec<String> = faults_raised(&rec, timeline_end(&rec))
        .into_iter()
        .map(|(t, f)| {
            format!(
                "{} at {t:.3} s{}",
                fault_name(f),
                if has_event(&rec, t, f) {
                    ""
                } else {
                    " (flag in telemetry, the event lost)"
                }
            )
        })
        .collect();
    let _ = writeln!(
        out,
        "faults     {}",
        if faults.is_empty() {
            "none".into()
        } else {
            faults.join("; ")
        }
    );
    for r in &trace.records {
        if let Record::Verdict {
            label,
            passed,
            detail,
            ..
        } = r
        {
            let _ = writeln!(
                out,
                "{} {label}: {detail}",
                if *passed { "PASS" } else { "FAIL" }
            );
        }
    }
    let end = trace.records.iter().rev().find_map(|r| match r {
        Record::End { reason, .. } => Some(reason.clone()),
        _ => None,
    });
    let _ = writeln!(
        out,
        "end        {}{}",
        end.unwrap_or_else(|| {
            "no end record: the session did not close this trace (crash or kill)".into()
        }),
        if trace.truncated {
            "; last line cut short and dropped"
        } else {
            ""
        }
    );
    out
}

/// Pressure of one transducer ADC count, bar (the calibration's slope).
pub fn pressure_count_bar(cal: &SensorCalibration) -> f64 {
    f64::from(cal.pressure_pa_from_adc(513) - cal.pressure_pa_from_adc(512)) / 1e5
}

/// Force of one load-cell ADC count, N (the calibration's slope).
pub fn force_count_n(cal: &SensorCalibration) -> f64 {
    f64::from(cal.force_n_from_adc(513) - cal.force_n_from_adc(512))
}

/// Sensor counts in the default pressure and force tolerances.
pub const TOLERANCE_COUNTS: f64 = 1.5;

/// How far two traces may differ and still count as the same.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Manifold pressure, bar.
    pub pressure_bar: f64,
    /// Knee angle, degrees.
    pub angle_deg: f64,
    /// Cylinder force, N.
    pub force_n: f64,
    /// Transition, fault and sample times, s.
    pub time_s: f64,
}

impl Default for Tolerances {
    /// [`TOLERANCE_COUNTS`] counts of the default calibration's pressure transducer and
    /// load cell; half a degree of knee angle (about 6 encoder counts); 20 ms, two telemetry
    /// periods (a transition rebuilt from telemetry is dated up to one period late).
    fn default() -> Self {
        let cal = SensorCalibration::DEFAULT;
        Tolerances {
            pressure_bar: TOLERANCE_COUNTS * pressure_count_bar(&cal),
            angle_deg: 0.5,
            force_n: TOLERANCE_COUNTS * force_count_n(&cal),
            time_s: 0.02,
        }
    }
}

/// The outcome of a comparison.
#[derive(Debug, Clone, Default)]
pub struct Diff {
    /// What differs in the set-up (scenario, its text, target, seed): said first, not itself
    /// a difference of behaviour.
    pub setup: Vec<String>,
    /// The differences of behaviour beyond tolerance, in order: verdicts, a trace ending
    /// early, transitions and faults, signals.
    pub differences: Vec<String>,
    /// Largest deviation per quantity among what was paired.
    pub worst: BTreeMap<&'static str, f64>,
}

impl Diff {
    /// Whether the traces behave the same within the tolerances.
    pub fn same(&self) -> bool {
        self.differences.is_empty()
    }
}

/// Most differences reported per kind.
const MAX_REPORTED: usize = 5;

fn worst(d: &mut Diff, key: &'static str, v: f64) {
    let w = d.worst.entry(key).or_insert(0.0);
    *w = w.max(v);
}

fn capped(out: &mut Vec<String>, lines: Vec<String>, what: &str) {
    let n = lines.len();
    out.extend(lines.into_iter().take(MAX_REPORTED));
    if n > MAX_REPORTED {
        out.push(format!("… {} more {what}", n - MAX_REPORTED));
    }
}

fn verdicts(trace: &Trace) -> Vec<(String, bool, String)> {
    trace
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Verdict {
                label,
                passed,
                detail,
                ..
            } => Some((label.clone(), *passed, detail.clone())),
            _ => None,
        })
        .collect()
}

fn end_reason(trace: &Trace) -> String {
    trace
        .records
        .iter()
        .rev()
        .find_map(|r| match r {
            Record::End { reason, .. } => Some(reason.clone()),
            _ => None,
        })
        .unwrap_or_else(|| "no end record".into())
}

fn pass(p: bool) -> &'static str {
    if p { "PASS" } else { "FAIL" }
}

fn compare_verdicts(a: &Trace, b: &Trace, out: &mut Vec<String>) {
    let (va, vb) = (verdicts(a), verdicts(b));
    if va.is_empty() != vb.is_empty() {
        let (has, hasnt, t) = if va.is_empty() {
            ("B", "A", a)
        } else {
            ("A", "B", b)
        };
        out.push(format!(
            "verdicts: {has} has them, {hasnt} none (its run ended: {})",
            end_reason(t)
        ));
        return;
    }
    let mut used = vec![false; vb.len()];
    for (label, passed, detail) in &va {
        match vb
            .iter()
            .enumerate()
            .position(|(j, v)| !used[j] && v.0 == *label)
        {
            Some(j) => {
                used[j] = true;
                let (_, bp, bd) = &vb[j];
                if bp != passed {
                    out.push(format!(
                        "verdict \"{label}\": A {} ({detail}), B {} ({bd})",
                        pass(*passed),
                        pass(*bp)
                    ));
                }
            }
            None => out.push(format!(
                "verdict \"{label}\": only in A ({}: {detail})",
                pass(*passed)
            )),
        }
    }
    for (j, (label, passed, detail)) in vb.iter().enumerate() {
        if !used[j] {
            out.push(format!(
                "verdict \"{label}\": only in B ({}: {detail})",
                pass(*passed)
            ));
        }
    }
}

fn describe_transition(t: &Transition) -> String {
    format!(
        "{} {} → {} at device time {:.3} s",
        leg_name(t.leg),
        phase_name(t.from),
        phase_name(t.to),
        t.time_us as f64 * 1e-6
    )
}

/// Pairs `a[i]` with the unused `b[j]` of the same kind nearest in time within `tol`;
/// returns, per element of `a`, its partner's index.
fn pair_by_time<T>(
    a: &[T],
    b: &[T],
    tol: f64,
    same_kind: impl Fn(&T, &T) -> bool,
    time: impl Fn(&T) -> f64,
) -> Vec<Option<usize>> {
    let mut used = vec![false; b.len()];
    a.iter()
        .map(|x| {
            let j = b
                .iter()
                .enumerate()
                .filter(|(j, y)| !used[*j] && same_kind(x, y) && (time(x) - time(y)).abs() <= tol)
                .min_by(|(_, y1), (_, y2)| {
                    (time(x) - time(y1))
                        .abs()
                        .total_cmp(&(time(x) - time(y2)).abs())
                })
                .map(|(j, _)| j)?;
            used[j] = true;
            Some(j)
        })
        .collect()
}

fn compare_transitions(ra: &Recording, rb: &Recording, end_us: u64, tol: Tolerances, d: &mut Diff) {
    let limit = end_us.saturating_add((tol.time_s * 1e6) as u64);
    let mut lines = Vec::new();
    let mut dated: Vec<(u64, String)> = Vec::new();
    for leg in Leg::BOTH {
        let of = |r: &Recording| -> Vec<Transition> {
            phase_changes(r)
                .into_iter()
                .filter(|t| t.leg == leg && t.time_us <= limit)
                .collect()
        };
        let (ta, tb) = (of(ra), of(rb));
        let time = |t: &Transition| t.time_us as f64 * 1e-6;
        let kind = |x: &Transition, y: &Transition| x.from == y.from && x.to == y.to;
        let pa = pair_by_time(&ta, &tb, tol.time_s, kind, time);
        let mut matched_b = vec![false; tb.len()];
        for (x, p) in ta.iter().zip(&pa) {
            match p {
                Some(j) => {
                    matched_b[*j] = true;
                    let y = &tb[*j];
                    worst(d, "transition_time_s", (time(x) - time(y)).abs());
                    if let (Some(cx), Some(cy)) = (x.cause, y.cause)
                        && cx != cy
                    {
                        dated.push((
                            x.time_us,
                            format!(
                                "transition {}: cause {cx:?} in A, {cy:?} in B",
                                describe_transition(x)
                            ),
                        ));
                    }
                }
                None => dated.push((
                    x.time_us,
                    format!(
                        "transition {}: in A, none in B within {:.0} ms{}",
                        describe_transition(x),
                        tol.time_s * 1e3,
                        nearest(x, &tb)
                    ),
                )),
            }
        }
        for (y, m) in tb.iter().zip(&matched_b) {
            if !m {
                dated.push((
                    y.time_us,
                    format!(
                        "transition {}: in B, none in A within {:.0} ms{}",
                        describe_transition(y),
                        tol.time_s * 1e3,
                        nearest(y, &ta)
                    ),
                ));
            }
        }
    }
    dated.sort_by_key(|(t, _)| *t);
    lines.extend(dated.into_iter().map(|(_, l)| l));
    capped(&mut d.differences, lines, "transition differences");
}

fn nearest(x: &Transition, others: &[Transition]) -> String {
    others
        .iter()
        .filter(|y| y.from == x.from && y.to == x.to)
        .min_by_key(|y| y.time_us.abs_diff(x.time_us))
        .map(|y| format!(" (the nearest such is at {:.3} s)", y.time_us as f64 * 1e-6))
        .unwrap_or_default()
}

fn compare_faults(ra: &Recording, rb: &Recording, end_s: f64, tol: Tolerances, d: &mut Diff) {
    let of = |r: &Recording| -> Vec<(f64, Fault)> {
        faults_raised(r, timeline_end(r))
            .into_iter()
            .filter(|(t, _)| *t <= end_s + tol.time_s)
            .collect()
    };
    let (fa, fb) = (of(ra), of(rb));
    let kind = |x: &(f64, Fault), y: &(f64, Fault)| x.1 == y.1;
    let time = |x: &(f64, Fault)| x.0;
    let pa = pair_by_time(&fa, &fb, tol.time_s, kind, time);
    let mut matched_b = vec![false; fb.len()];
    let mut dated = Vec::new();
    for (x, p) in fa.iter().zip(&pa) {
        match p {
            Some(j) => {
                matched_b[*j] = true;
                worst(d, "fault_time_s", (x.0 - fb[*j].0).abs());
            }
            None => dated.push((
                x.0,
                format!(
                    "fault {} at host time {:.3} s: in A, none in B within {:.0} ms",
                    fault_name(x.1),
                    x.0,
                    tol.time_s * 1e3
                ),
            )),
        }
    }
    for (y, m) in fb.iter().zip(&matched_b) {
        if !m {
            dated.push((
                y.0,
                format!(
                    "fault {} at host time {:.3} s: in B, none in A within {:.0} ms",
                    fault_name(y.1),
                    y.0,
                    tol.time_s * 1e3
                ),
            ));
        }
    }
    dated.sort_by(|x, y| x.0.total_cmp(&y.0));
    capped(
        &mut d.differences,
        dated.into_iter().map(|(_, l)| l).collect(),
        "fault differences",
    );
}

/// A numeric signal of a telemetry sample: name, unit, worst-map key, value.
type Numeric = (
    &'static str,
    &'static str,
    &'static str,
    fn(&Telemetry) -> f64,
);

const NUMERIC: [Numeric; 5] = [
    ("manifold pressure", "bar gauge", "pressure_bar", |t| {
        bar_gauge_from_pa(f64::from(t.manifold_pressure_pa))
    }),
    ("left knee angle", "°", "knee_angle_deg", |t| {
        (f64::from(t.legs[0].knee_angle_mrad) * 1e-3).to_degrees()
    }),
    ("right knee angle", "°", "knee_angle_deg", |t| {
        (f64::from(t.legs[1].knee_angle_mrad) * 1e-3).to_degrees()
    }),
    ("left cylinder force", "N", "cylinder_force_n", |t| {
        f64::from(t.legs[0].cylinder_force_dn) * 0.1
    }),
    ("right cylinder force", "N", "cylinder_force_n", |t| {
        f64::from(t.legs[1].cylinder_force_dn) * 0.1
    }),
];

/// An on/off output of a telemetry sample: name, its two states, value.
type Switch = (&'static str, [&'static str; 2], fn(&Telemetry) -> bool);

const SWITCHES: [Switch; 6] = [
    (
        "left valve 1 (clutch)",
        ["de-energised (position 1)", "energised (position 2)"],
        |t| t.actuators.energised(Valve::Left1),
    ),
    (
        "left valve 2 (transfer)",
        ["de-energised (position 1)", "energised (position 2)"],
        |t| t.actuators.energised(Valve::Left2),
    ),
    (
        "right valve 1 (clutch)",
        ["de-energised (position 1)", "energised (position 2)"],
        |t| t.actuators.energised(Valve::Right1),
    ),
    (
        "right valve 2 (transfer)",
        ["de-energised (position 1)", "energised (position 2)"],
        |t| t.actuators.energised(Valve::Right2),
    ),
    (
        "valve P (pump vent)",
        ["de-energised (position 1)", "energised (position 2)"],
        |t| t.actuators.energised(Valve::Pump),
    ),
    ("pump", ["off", "on"], |t| t.actuators.pump()),
];

/// How often an on/off output differed, and where first: device time, A's and B's state.
#[derive(Debug, Clone, Copy, Default)]
struct Switched {
    samples: usize,
    first: Option<(u64, bool, bool)>,
}

fn tolerance_of(tol: Tolerances, key: &str) -> f64 {
    match key {
        "pressure_bar" => tol.pressure_bar,
        "knee_angle_deg" => tol.angle_deg,
        _ => tol.force_n,
    }
}

fn compare_signals(ra: &Recording, rb: &Recording, end_us: u64, tol: Tolerances, d: &mut Diff) {
    let b = &rb.telemetry;
    let mut numeric: Vec<Vec<String>> = vec![Vec::new(); NUMERIC.len()];
    let mut switched: Vec<Switched> = vec![Switched::default(); SWITCHES.len()];
    for x in ra.telemetry.iter().filter(|s| s.value.time_us <= end_us) {
        let x = &x.value;
        let i = b.partition_point(|y| y.value.time_us < x.time_us);
        let Some(y) = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| b.get(j))
            .map(|y| &y.value)
            .min_by_key(|y| y.time_us.abs_diff(x.time_us))
        else {
            continue;
        };
        let dt = y.time_us.abs_diff(x.time_us) as f64 * 1e-6;
        worst(d, "sample_time_s", dt);
        if dt > tol.time_s {
            continue;
        }
        for (k, (name, unit, key, f)) in NUMERIC.iter().enumerate() {
            let (va, vb) = (f(x), f(y));
            let dv = (va - vb).abs();
            worst(d, key, dv);
            let limit = tolerance_of(tol, key);
            if dv > limit {
                numeric[k].push(format!(
                    "{name} at device time {:.3} s: A {va:.3}, B {vb:.3} {unit} (differs by {dv:.3}; tolerance {limit:.3})",
                    x.time_us as f64 * 1e-6
                ));
            }
        }
        for (k, (_, _, f)) in SWITCHES.iter().enumerate() {
            let (sa, sb) = (f(x), f(y));
            if sa != sb {
                let entry = &mut switched[k];
                entry.samples += 1;
                entry.first.get_or_insert((x.time_us, sa, sb));
            }
        }
    }
    for (k, lines) in numeric.into_iter().enumerate() {
        let what = format!("{} samples beyond tolerance", NUMERIC[k].0);
        capped(&mut d.differences, lines, &what);
    }
    for (k, Switched { samples: n, first }) in switched.into_iter().enumerate() {
        let (name, states, _) = SWITCHES[k];
        if let Some((t_us, sa, sb)) = first {
            d.differences.push(format!(
                "{name} differs in {n} sample{}, first at device time {:.3} s: A {}, B {}",
                if n == 1 { "" } else { "s" },
                t_us as f64 * 1e-6,
                states[usize::from(sa)],
                states[usize::from(sb)]
            ));
        }
    }
}

/// Compares two traces as described in the module documentation.
pub fn diff(a: &Trace, b: &Trace, tol: Tolerances) -> Diff {
    let mut d = Diff::default();
    let (ha, hb) = (&a.header, &b.header);
    if ha.scenario != hb.scenario {
        d.setup.push(format!(
            "scenario: A {} ({}), B {} ({})",
            ha.scenario, ha.scenario_file, hb.scenario, hb.scenario_file
        ));
    } else if ha.scenario_source != hb.scenario_source {
        d.setup.push(format!(
            "scenario {}: its text differs (A {}, B {})",
            ha.scenario, ha.scenario_file, hb.scenario_file
        ));
    }
    if ha.target != hb.target {
        d.setup
            .push(format!("target: A {}, B {}", ha.target, hb.target));
    }
    if ha.seed != hb.seed {
        d.setup.push(format!("seed: A {}, B {}", ha.seed, hb.seed));
    }
    if ha.firmware_sha256 != hb.firmware_sha256 {
        // Another build of the board firmware (or an emulated board against none).
        let name = |sha256: &Option<String>| match sha256 {
            Some(sha256) => format!("ELF sha256 {sha256}"),
            None => "no emulated firmware".to_string(),
        };
        d.setup.push(format!(
            "firmware: A {}, B {}",
            name(&ha.firmware_sha256),
            name(&hb.firmware_sha256)
        ));
    }
    compare_verdicts(a, b, &mut d.differences);
    let (ra, rb) = (recording(a), recording(b));
    let (Some(last_a), Some(last_b)) = (ra.telemetry.last(), rb.telemetry.last()) else {
        if ra.telemetry.is_empty() != rb.telemetry.is_empty() {
            d.differences.push(format!(
                "telemetry: {} has none, the other {} samples",
                if ra.telemetry.is_empty() { "A" } else { "B" },
                ra.telemetry.len().max(rb.telemetry.len())
            ));
        }
        return d;
    };
    let (ea, eb) = (last_a.value.time_us, last_b.value.time_us);
    let end_us = ea.min(eb);
    let end_s = last_a.t.min(last_b.t);
    if ea.abs_diff(eb) as f64 * 1e-6 > tol.time_s {
        let (short, long) = if ea < eb { ("A", "B") } else { ("B", "A") };
        d.differences.push(format!(
            "{short} ends early: its last sample at device time {:.3} s, {long}'s at {:.3} s (ended: A {}, B {}); compared up to {:.3} s",
            end_us as f64 * 1e-6,
            ea.max(eb) as f64 * 1e-6,
            end_reason(a),
            end_reason(b),
            end_us as f64 * 1e-6
        ));
    }
    compare_transitions(&ra, &rb, end_us, tol, &mut d);
    compare_faults(&ra, &rb, end_s, tol, &mut d);
    compare_signals(&ra, &rb, end_us, tol, &mut d);
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_tolerances_are_one_and_a_half_sensor_counts() {
        let t = Tolerances::default();
        // 10 bar gauge over 80 % of 1023 counts: 1222 Pa a count; 2 × 981 N over the same
        // span: 2.397 N a count.
        assert!((pressure_count_bar(&SensorCalibration::DEFAULT) - 0.012_22).abs() < 1e-4);
        assert!((force_count_n(&SensorCalibration::DEFAULT) - 2.397).abs() < 1e-3);
        assert!((t.pressure_bar - 0.018_33).abs() < 1e-4, "{t:?}");
        assert!((t.force_n - 3.595).abs() < 1e-2, "{t:?}");
    }

    #[test]
    fn pairing_by_time_takes_the_nearest_of_the_same_kind_whatever_the_order() {
        let a = [(1.000, 'L'), (1.000, 'R'), (2.0, 'L')];
        let b = [(1.000, 'R'), (1.001, 'L'), (2.5, 'L')];
        let p = pair_by_time(&a, &b, 0.02, |x, y| x.1 == y.1, |x| x.0);
        assert_eq!(p, vec![Some(1), Some(0), None]);
    }
}

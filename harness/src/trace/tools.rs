//! `kneexo trace summary` and `kneexo trace diff`: a readable account of one trace, and the
//! comparison of two, signal by signal with per-signal tolerances.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use kneexo_protocol::sim::{LinkSetup, SimReply};
use kneexo_protocol::units::bar_gauge_from_pa;
use kneexo_protocol::{DeviceMessage, Event, EventKind, Telemetry};

use crate::scenario::{fault_name, phase_name};
use crate::trace::{Direction, Record, Trace};

/// Device messages of a trace, split by kind.
struct Decoded {
    telemetry: Vec<Telemetry>,
    events: Vec<Event>,
    lost: u64,
}

fn decoded(trace: &Trace) -> Decoded {
    let mut d = Decoded {
        telemetry: Vec::new(),
        events: Vec::new(),
        lost: 0,
    };
    let mut last_seq: Option<u16> = None;
    for r in &trace.records {
        if let Some((_, message)) = r.device_message() {
            if let (Some(last), false) = (
                last_seq,
                matches!(message.message, DeviceMessage::HelloReply(_)),
            ) {
                d.lost += message.seq.wrapping_sub(last).wrapping_sub(1) as u64;
            }
            last_seq = Some(message.seq);
            match message.message {
                DeviceMessage::Telemetry(t) => d.telemetry.push(t),
                DeviceMessage::Event(e) => d.events.push(e),
                _ => {}
            }
        }
    }
    d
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

/// The readable summary of a trace.
pub fn summary(trace: &Trace) -> String {
    let h = &trace.header;
    let d = decoded(trace);
    let mut out = String::new();
    let _ = writeln!(out, "scenario   {} ({})", h.scenario, h.scenario_file);
    let _ = writeln!(out, "target     {} (seed {})", h.target, h.seed);
    let _ = writeln!(
        out,
        "host       kneexo-harness {}, protocol v{}, schema 0x{:08x}",
        h.harness_version, h.protocol_version, h.schema_id
    );
    for r in &trace.records {
        if let Some((_, message)) = r.device_message()
            && let DeviceMessage::HelloReply(hr) = message.message
        {
            {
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
                break;
            }
        }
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
    let (mut tx, mut rx, mut rx_err) = (0usize, 0usize, 0usize);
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
            Record::RxError { .. } => rx_err += 1,
            _ => {}
        }
    }
    let _ = writeln!(out, "duration   {last_t:.3} s of host time");
    let _ = writeln!(
        out,
        "frames     {tx} sent, {rx} received, {rx_err} rejected, {} lost (sequence gaps)",
        d.lost
    );
    let _ = writeln!(
        out,
        "messages   {} telemetry, {} events",
        d.telemetry.len(),
        d.events.len()
    );
    if !d.telemetry.is_empty() {
        let p: Vec<f64> = d
            .telemetry
            .iter()
            .map(|t| t.manifold_pressure_pa as f64)
            .collect();
        let mn = p.iter().copied().fold(f64::INFINITY, f64::min);
        let mx = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let last = d.telemetry.last().map(|t| t.link).unwrap_or_default();
        let _ = writeln!(
            out,
            "pressure   {:.2} … {:.2} bar gauge",
            bar_gauge_from_pa(mn),
            bar_gauge_from_pa(mx)
        );
        let worst = d
            .telemetry
            .iter()
            .map(|t| t.worst_step_us)
            .max()
            .unwrap_or(0);
        let overruns = d.telemetry.last().map(|t| t.overruns).unwrap_or(0);
        let _ = writeln!(
            out,
            "device     worst control step {worst} µs, {overruns} overruns; link rx {} ok / {} rejected, tx {} dropped",
            last.rx_frames, last.rx_errors, last.tx_dropped
        );
    }
    for r in &trace.records {
        let Record::Sim { reply, .. } = r else {
            continue;
        };
        match *reply {
            SimReply::Link { setup, .. } => {
                let _ = writeln!(out, "link       {}", describe_link(&setup));
            }
            SimReply::LinkCounters {
                to_device, to_host, ..
            } => {
                for (dir, d) in [("to device", to_device), ("to host  ", to_host)] {
                    let _ = writeln!(
                        out,
                        "link {dir} {} bytes: {} bits flipped, {} dropped, {} duplicated, {} cut",
                        d.bytes, d.flipped_bits, d.dropped, d.duplicated, d.cut
                    );
                }
            }
            _ => {}
        }
    }
    let mut transitions: BTreeMap<String, usize> = BTreeMap::new();
    let mut faults = Vec::new();
    for e in &d.events {
        match e.kind {
            EventKind::PhaseChanged { from, to, .. } => {
                *transitions
                    .entry(format!("{} → {}", phase_name(from), phase_name(to)))
                    .or_default() += 1;
            }
            EventKind::FaultRaised { fault } => faults.push(format!(
                "{} at {:.3} s",
                fault_name(fault),
                e.time_us as f64 * 1e-6
            )),
            EventKind::WatchdogExpired { silent_ms } => faults.push(format!(
                "watchdog after {silent_ms} ms at {:.3} s",
                e.time_us as f64 * 1e-6
            )),
            _ => {}
        }
    }
    let _ = writeln!(out, "transitions (both legs):");
    for (k, n) in &transitions {
        let _ = writeln!(out, "  {n:>4} × {k}");
    }
    let _ = writeln!(
        out,
        "faults     {}",
        if faults.is_empty() {
            "none".into()
        } else {
            faults.join("; ")
        }
    );
    let verdicts: Vec<&Record> = trace
        .records
        .iter()
        .filter(|r| matches!(r, Record::Verdict { .. }))
        .collect();
    for v in &verdicts {
        if let Record::Verdict {
            label,
            passed,
            detail,
            ..
        } = v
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

/// How far two traces may differ and still count as the same.
#[derive(Debug, Clone, Copy)]
pub struct Tolerances {
    /// Manifold pressure, bar.
    pub pressure_bar: f64,
    /// Knee angle, degrees.
    pub angle_deg: f64,
    /// Cylinder force, N.
    pub force_n: f64,
    /// Event and sample times, s.
    pub time_s: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            pressure_bar: 0.02,
            angle_deg: 0.5,
            force_n: 2.0,
            time_s: 0.02,
        }
    }
}

/// The outcome of a comparison.
#[derive(Debug, Clone, Default)]
pub struct Diff {
    /// One line per difference beyond tolerance (at most a few per signal).
    pub differences: Vec<String>,
    /// Largest deviation per signal.
    pub worst: BTreeMap<&'static str, f64>,
}

impl Diff {
    /// Whether the traces agree within the tolerances.
    pub fn same(&self) -> bool {
        self.differences.is_empty()
    }
}

/// Most differences reported per signal.
const MAX_REPORTED: usize = 5;

/// Compares two traces: the events in order (kind, leg, phases, cause, time), then every
/// telemetry sample of A against B's sample nearest in device time.
pub fn diff(a: &Trace, b: &Trace, tol: Tolerances) -> Diff {
    let (da, db) = (decoded(a), decoded(b));
    let mut out = Diff::default();
    let key = |e: &Event| -> String {
        match e.kind {
            EventKind::PhaseChanged {
                leg,
                from,
                to,
                cause,
            } => {
                format!(
                    "{leg:?} {} → {} ({cause:?})",
                    phase_name(from),
                    phase_name(to)
                )
            }
            other => format!("{other:?}")
                .split('{')
                .next()
                .unwrap_or("")
                .trim()
                .to_string(),
        }
    };
    let n = da.events.len().max(db.events.len());
    let mut reported = 0;
    let mut worst_dt: f64 = 0.0;
    for i in 0..n {
        match (da.events.get(i), db.events.get(i)) {
            (Some(x), Some(y)) => {
                let dt = (x.time_us as f64 - y.time_us as f64).abs() * 1e-6;
                worst_dt = worst_dt.max(dt);
                if key(x) != key(y) || dt > tol.time_s {
                    if reported < MAX_REPORTED {
                        out.differences.push(format!(
                            "event {}: A {} at {:.3} s, B {} at {:.3} s",
                            i + 1,
                            key(x),
                            x.time_us as f64 * 1e-6,
                            key(y),
                            y.time_us as f64 * 1e-6
                        ));
                    }
                    reported += 1;
                }
            }
            (Some(x), None) => {
                out.differences.push(format!(
                    "event {}: A {} at {:.3} s, B has no more events",
                    i + 1,
                    key(x),
                    x.time_us as f64 * 1e-6
                ));
                break;
            }
            (None, Some(y)) => {
                out.differences.push(format!(
                    "event {}: B {} at {:.3} s, A has no more events",
                    i + 1,
                    key(y),
                    y.time_us as f64 * 1e-6
                ));
                break;
            }
            (None, None) => break,
        }
    }
    out.worst.insert("event_time_s", worst_dt);
    if reported > MAX_REPORTED {
        out.differences.push(format!(
            "… {} more event differences",
            reported - MAX_REPORTED
        ));
    }
    if db.telemetry.is_empty() || da.telemetry.is_empty() {
        if da.telemetry.len() != db.telemetry.len() {
            out.differences
                .push("one trace has telemetry, the other none".into());
        }
        return out;
    }
    type Signal = (
        &'static str,
        f64,
        fn(&Telemetry, &Telemetry) -> f64,
        &'static str,
    );
    let signals: [Signal; 4] = [
        (
            "pressure_bar",
            tol.pressure_bar,
            |x, y| (x.manifold_pressure_pa as f64 - y.manifold_pressure_pa as f64).abs() / 1e5,
            "bar",
        ),
        (
            "knee_angle_deg",
            tol.angle_deg,
            |x, y| {
                (0..2)
                    .map(|l| {
                        (x.legs[l].knee_angle_mrad as f64 - y.legs[l].knee_angle_mrad as f64).abs()
                            * 1e-3
                    })
                    .fold(0.0, f64::max)
                    .to_degrees()
            },
            "°",
        ),
        (
            "cylinder_force_n",
            tol.force_n,
            |x, y| {
                (0..2)
                    .map(|l| {
                        (x.legs[l].cylinder_force_dn as f64 - y.legs[l].cylinder_force_dn as f64)
                            .abs()
                            * 0.1
                    })
                    .fold(0.0, f64::max)
            },
            "N",
        ),
        (
            "actuators",
            0.0,
            |x, y| if x.actuators == y.actuators { 0.0 } else { 1.0 },
            "(differ)",
        ),
    ];
    let mut counts = [0usize; 4];
    let mut worst_sample_dt: f64 = 0.0;
    for x in &da.telemetry {
        let i = db.telemetry.partition_point(|y| y.time_us < x.time_us);
        let candidates = [i.checked_sub(1), Some(i)];
        let Some(y) = candidates
            .iter()
            .flatten()
            .filter_map(|&j| db.telemetry.get(j))
            .min_by_key(|y| y.time_us.abs_diff(x.time_us))
        else {
            continue;
        };
        let dt = y.time_us.abs_diff(x.time_us) as f64 * 1e-6;
        worst_sample_dt = worst_sample_dt.max(dt);
        if dt > tol.time_s {
            continue;
        }
        for (k, (name, limit, f, unit)) in signals.iter().enumerate() {
            let d = f(x, y);
            let w = out.worst.entry(name).or_insert(0.0);
            *w = w.max(d);
            if d > *limit {
                if counts[k] < MAX_REPORTED {
                    out.differences.push(format!(
                        "{name} at device time {:.3} s: differs by {d:.3} {unit} (tolerance {limit})",
                        x.time_us as f64 * 1e-6
                    ));
                }
                counts[k] += 1;
            }
        }
    }
    for (k, (name, ..)) in signals.iter().enumerate() {
        if counts[k] > MAX_REPORTED {
            out.differences.push(format!(
                "… {name}: {} more samples beyond tolerance",
                counts[k] - MAX_REPORTED
            ));
        }
    }
    out
}

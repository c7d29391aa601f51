//! From a [`Recording`] to figures and verdicts: the session cut into repetitions at each
//! rise, the paper's key figures per repetition and leg (pressures at the named points,
//! torques, refill times), and each expectation of the scenario checked against them.
//!
//! Definitions (also in `docs/SCENARIOS.md`): in an assisted session a repetition of a leg
//! starts when the leg enters `torque`; in an unassisted or bench session, where the device
//! has no cycle, it starts when the knee leaves the seated zone and counts once the knee
//! reaches the standing zone (the device's own seated and standing angles). Its phases are
//! those it enters until its next rise or the end of the timeline. Values at a transition are read from the first telemetry sample at or after the
//! transition's device time. Torque is the measured cylinder force times the lever arm of the
//! plant model at the measured knee angle.

use kneexo_protocol::types::{Cause, Fault, FaultFlags, Leg, Phase};
use kneexo_protocol::{Actuators, EventKind, Mode, Telemetry, Thresholds, units};

use crate::scenario::{Check, LegSelection, Point, Scenario, fault_name, nack_name, phase_name};
use crate::session::Recording;

/// How long after the rise the start-of-rise torque is searched for its largest value, s:
/// the cylinder fills through valve 2 within a few tens of ms.
pub const RISE_TORQUE_WINDOW_S: f64 = 0.25;

/// Model conformance skips this long after every change of the actuator word, s.
pub const CONFORMANCE_SETTLE_S: f64 = 0.1;

/// The model quantities the analysis needs from the plant model.
pub trait Model {
    /// Joint torque, N·m, of a cylinder force (N) at a knee angle (rad).
    fn torque_nm(&self, knee_rad: f64, force_n: f64) -> f64;
    /// Predicted manifold pressure (Pa) and cylinder forces (N, per leg) for the recorded
    /// knee angles and actuator states, one prediction per telemetry sample.
    fn replay(&self, telemetry: &[Telemetry]) -> Result<Vec<(f64, [f64; 2])>, String>;
}

/// One leg's repetition.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LegRepetition {
    /// Host time of the rise, s.
    pub rise_s: f64,
    /// Phases entered, with their causes, from the rise on (no cause: the phase change was
    /// seen only in the telemetry, its event lost on the link).
    pub phases: Vec<(Phase, Option<Cause>)>,
    /// Manifold pressure when the setpoint was reached before this rise, Pa.
    pub charged_pa: Option<f64>,
    /// Manifold pressure at the rise, Pa.
    pub rise_pa: Option<f64>,
    /// Manifold pressure when standing was detected, Pa.
    pub standing_pa: Option<f64>,
    /// Manifold pressure at the end of the air return, Pa.
    pub after_return_pa: Option<f64>,
    /// Largest torque within [`RISE_TORQUE_WINDOW_S`] of the rise, N·m.
    pub rise_torque_nm: Option<f64>,
    /// Torque when standing was detected, N·m.
    pub standing_torque_nm: Option<f64>,
    /// Largest torque of the quasi-passive phase, N·m.
    pub sit_peak_torque_nm: Option<f64>,
    /// Duration of the top-up after this repetition, s.
    pub refill_s: Option<f64>,
}

/// Whether the timeline ran the assisted cycle: some telemetry sample of it says so.
fn assisted(rec: &Recording, end: f64) -> bool {
    rec.telemetry
        .iter()
        .filter(|s| s.t >= rec.start_s && s.t <= end)
        .any(|s| s.value.mode == Mode::Assisted)
}

/// Where a knee is, by the device's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Zone {
    Seated,
    Between,
    Standing,
}

fn zone(knee_mrad: i16, th: &Thresholds) -> Zone {
    if knee_mrad > th.seated_angle_mrad {
        Zone::Seated
    } else if knee_mrad < th.standing_angle_mrad {
        Zone::Standing
    } else {
        Zone::Between
    }
}

/// One leg's repetitions from the knee's movements (no assisted cycle): each starts at the
/// first sample out of the seated zone after the knee was seated, and counts once the knee
/// reaches the standing zone; its sit peak is the largest torque from standing until the
/// knee is seated again. Its phases are filled in by the caller.
fn movement_repetitions(
    rec: &Recording,
    model: &dyn Model,
    leg: Leg,
    th: &Thresholds,
    end: f64,
) -> Vec<LegRepetition> {
    let mut reps: Vec<LegRepetition> = Vec::new();
    let mut seated = false;
    let mut left_seat: Option<&crate::session::Timed<Telemetry>> = None;
    let mut standing_since_us: Option<u64> = None;
    let timeline = rec
        .telemetry
        .iter()
        .filter(|s| s.t >= rec.start_s && s.t <= end);
    for s in timeline {
        let z = zone(s.value.legs[leg.index()].knee_angle_mrad, th);
        if let Some(from_us) = standing_since_us
            && z == Zone::Seated
        {
            if let Some(r) = reps.last_mut() {
                r.sit_peak_torque_nm = max_torque(rec, model, leg, from_us, s.value.time_us);
            }
            standing_since_us = None;
        }
        match z {
            Zone::Seated => {
                seated = true;
                left_seat = None;
            }
            Zone::Between if seated && left_seat.is_none() => left_seat = Some(s),
            Zone::Standing if seated => {
                let rise = left_seat.unwrap_or(s);
                let window_end = rise.value.time_us + (RISE_TORQUE_WINDOW_S * 1e6) as u64;
                reps.push(LegRepetition {
                    rise_s: rise.t,
                    rise_pa: Some(rise.value.manifold_pressure_pa as f64),
                    rise_torque_nm: max_torque(rec, model, leg, rise.value.time_us, window_end),
                    standing_pa: Some(s.value.manifold_pressure_pa as f64),
                    standing_torque_nm: Some(leg_torque(model, s.value, leg)),
                    ..LegRepetition::default()
                });
                seated = false;
                left_seat = None;
                standing_since_us = Some(s.value.time_us);
            }
            _ => {}
        }
    }
    // Sat down after the last stand, but not seated before the end: the peak so far.
    if let (Some(from_us), Some(r)) = (standing_since_us, reps.last_mut()) {
        r.sit_peak_torque_nm = max_torque(rec, model, leg, from_us, u64::MAX);
    }
    reps
}

/// A session cut into repetitions.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Analysis {
    /// Duration of the first charge, s.
    pub initial_charge_s: Option<f64>,
    /// Per leg (left, right), the repetitions.
    pub legs: [Vec<LegRepetition>; 2],
    /// Pump-on time of the timeline, s.
    pub pump_on_s: f64,
    /// Faults raised during the timeline, in time order: host time, fault. From the fault
    /// events, and from the telemetry's fault flags where the event did not arrive (a
    /// damaged or cut link loses it; the latched flag shows in the next telemetry frame).
    pub faults: Vec<(f64, Fault)>,
}

/// One expectation's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Outcome {
    /// The expectation's label.
    pub label: String,
    /// Where the scenario states it.
    pub location: String,
    /// Whether it held.
    pub passed: bool,
    /// Measured against expected, readable.
    pub detail: String,
}

/// A phase change of one leg: from its event, or, when the link lost the event, rebuilt from
/// the telemetry that followed ([`phase_changes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Host time of arrival, s.
    pub t: f64,
    /// Device time, µs (for a rebuilt one: of the first telemetry frame showing it).
    pub time_us: u64,
    /// The leg.
    pub leg: Leg,
    /// Phase left.
    pub from: Phase,
    /// Phase entered.
    pub to: Phase,
    /// Why; `None`: seen in the telemetry only.
    pub cause: Option<Cause>,
}

/// Every phase change of the recording up to its end, in device-time order: the
/// `PhaseChanged` events, and the changes the telemetry shows whose events were lost.
pub fn phase_changes(rec: &Recording) -> Vec<Transition> {
    let end = if rec.end_s > 0.0 {
        rec.end_s
    } else {
        f64::INFINITY
    };
    let transitions: Vec<Transition> = rec
        .events
        .iter()
        .filter(|e| e.t <= end)
        .filter_map(|e| match e.value.kind {
            EventKind::PhaseChanged {
                leg,
                from,
                to,
                cause,
            } => Some(Transition {
                t: e.t,
                time_us: e.value.time_us,
                leg,
                from,
                to,
                cause: Some(cause),
            }),
            _ => None,
        })
        .collect();
    with_lost_transitions(transitions, rec, end)
}

impl Analysis {
    /// Cuts the recording into repetitions and computes the figures.
    pub fn of(rec: &Recording, model: &dyn Model) -> Analysis {
        let end = if rec.end_s > 0.0 {
            rec.end_s
        } else {
            f64::INFINITY
        };
        let transitions = phase_changes(rec);
        let telemetry = rec.telemetry_values();
        let at = |time_us: u64| sample_at(&telemetry, time_us);
        let mut out = Analysis {
            pump_on_s: pump_on_s(rec, end),
            faults: faults_raised(rec, end),
            ..Analysis::default()
        };
        if !assisted(rec, end) {
            let th = rec
                .config
                .unwrap_or(kneexo_firmware::DEFAULT_CONFIG)
                .thresholds;
            for leg in Leg::BOTH {
                let mut reps = movement_repetitions(rec, model, leg, &th, end);
                for i in 0..reps.len() {
                    let until = reps.get(i + 1).map_or(f64::INFINITY, |n| n.rise_s);
                    let from = reps[i].rise_s;
                    reps[i].phases = transitions
                        .iter()
                        .filter(|t| t.leg == leg && t.t >= from && t.t < until)
                        .map(|t| (t.to, t.cause))
                        .collect();
                }
                out.legs[leg.index()] = reps;
            }
            return out;
        }
        for leg in Leg::BOTH {
            let tr: Vec<&Transition> = transitions.iter().filter(|t| t.leg == leg).collect();
            let mut reps: Vec<LegRepetition> = Vec::new();
            let mut last_charged_pa = None;
            let mut charging_since: Option<u64> = None;
            for (i, t) in tr.iter().enumerate() {
                if t.to == Phase::Charging {
                    charging_since = Some(t.time_us);
                }
                if t.from == Phase::Charging && t.to == Phase::Charged {
                    last_charged_pa = at(t.time_us).map(|s| s.manifold_pressure_pa as f64);
                    if let Some(since) = charging_since.take() {
                        let d = t.time_us.saturating_sub(since) as f64 * 1e-6;
                        match reps.last_mut() {
                            Some(r) if r.refill_s.is_none() => r.refill_s = Some(d),
                            Some(_) => {}
                            // Both legs charge together; the first to report it counts.
                            None => {
                                out.initial_charge_s.get_or_insert(d);
                            }
                        }
                    }
                }
                if t.to == Phase::Torque {
                    let mut r = LegRepetition {
                        rise_s: t.t,
                        charged_pa: last_charged_pa,
                        rise_pa: at(t.time_us).map(|s| s.manifold_pressure_pa as f64),
                        ..LegRepetition::default()
                    };
                    let window_end = t.time_us + (RISE_TORQUE_WINDOW_S * 1e6) as u64;
                    r.rise_torque_nm = max_torque(rec, model, leg, t.time_us, window_end);
                    reps.push(r);
                }
                let Some(r) = reps.last_mut() else { continue };
                r.phases.push((t.to, t.cause));
                match (t.from, t.to) {
                    (Phase::Torque, Phase::Damper) => {
                        let s = at(t.time_us);
                        r.standing_pa = s.map(|s| s.manifold_pressure_pa as f64);
                        r.standing_torque_nm = s.map(|s| leg_torque(model, s, leg));
                        let next = tr[i + 1..]
                            .iter()
                            .find(|n| n.from == Phase::Damper)
                            .map(|n| n.time_us)
                            .unwrap_or(u64::MAX);
                        r.sit_peak_torque_nm = max_torque(rec, model, leg, t.time_us, next);
                    }
                    (Phase::AirReturn, Phase::Holding) => {
                        r.after_return_pa = at(t.time_us).map(|s| s.manifold_pressure_pa as f64);
                    }
                    _ => {}
                }
            }
            out.legs[leg.index()] = reps;
        }
        out
    }

    /// Checks every expectation of the scenario, each with the wall time its check took
    /// (a JUnit test case's own duration).
    pub fn timed_verdicts(
        &self,
        scenario: &Scenario,
        rec: &Recording,
        model: &dyn Model,
    ) -> Vec<(Outcome, std::time::Duration)> {
        scenario
            .expectations
            .iter()
            .map(|e| {
                let started = std::time::Instant::now();
                let (passed, detail) = self.check(&e.check, scenario, rec, model);
                let outcome = Outcome {
                    label: e.label.clone(),
                    location: e.location.to_string(),
                    passed,
                    detail,
                };
                (outcome, started.elapsed())
            })
            .collect()
    }

    fn check(
        &self,
        check: &Check,
        scenario: &Scenario,
        rec: &Recording,
        model: &dyn Model,
    ) -> (bool, String) {
        match check {
            Check::PhaseSequence {
                legs,
                sequence,
                repetitions,
            } => {
                let want = repetitions.unwrap_or_else(|| scenario.repetitions());
                let expected: Vec<&str> = sequence.iter().map(|p| phase_name(*p)).collect();
                for leg in selected(*legs) {
                    let reps = &self.legs[leg.index()];
                    if reps.len() != want as usize {
                        return (
                            false,
                            format!(
                                "{}: {} repetition{}, expected {want}",
                                leg_name(leg),
                                reps.len(),
                                if reps.len() == 1 { "" } else { "s" }
                            ),
                        );
                    }
                    for (i, r) in reps.iter().enumerate() {
                        let got: Vec<&str> = r.phases.iter().map(|(p, _)| phase_name(*p)).collect();
                        if got != expected {
                            return (
                                false,
                                format!(
                                    "{} repetition {}: {} (expected {})",
                                    leg_name(leg),
                                    i + 1,
                                    describe_phases(&r.phases),
                                    expected.join(" → ")
                                ),
                            );
                        }
                    }
                }
                let each = if expected.is_empty() {
                    "no phase change".to_string()
                } else {
                    expected.join(" → ")
                };
                (true, format!("{want} repetitions of {each}"))
            }
            Check::PressureAt {
                point,
                repetition,
                pa,
                tolerance_pa,
            } => {
                let values = self.per_rep(LegSelection::Left, *repetition, |r| match point {
                    Point::Charged => r.charged_pa,
                    Point::RiseStart => r.rise_pa,
                    Point::Standing => r.standing_pa,
                    Point::AfterReturn => r.after_return_pa,
                    Point::SitPeak => None,
                });
                band(
                    values,
                    *pa,
                    *tolerance_pa,
                    |v| format!("{:.3} bar", units::bar_gauge_from_pa(v)),
                    |v| format!("{:.3}", v / units::PA_PER_BAR),
                )
            }
            Check::PressureWindow {
                from_s,
                to_s,
                min_pa,
                max_pa,
            } => {
                let (lo, hi) = (rec.start_s + from_s, rec.start_s + to_s);
                let inside: Vec<f64> = rec
                    .telemetry
                    .iter()
                    .filter(|s| (lo..=hi).contains(&s.t))
                    .map(|s| s.value.manifold_pressure_pa as f64)
                    .collect();
                if inside.is_empty() {
                    return (false, format!("no telemetry between {from_s} and {to_s} s"));
                }
                let (mn, mx) = min_max(&inside);
                let ok = mn >= *min_pa && mx <= *max_pa;
                (
                    ok,
                    format!(
                        "{:.3} … {:.3} bar over {from_s}–{to_s} s (allowed {:.3} … {:.3})",
                        units::bar_gauge_from_pa(mn),
                        units::bar_gauge_from_pa(mx),
                        units::bar_gauge_from_pa(*min_pa),
                        units::bar_gauge_from_pa(*max_pa)
                    ),
                )
            }
            Check::TorqueAt {
                point,
                legs,
                repetition,
                nm,
                tolerance_nm,
            } => {
                let values = self.per_rep(*legs, *repetition, |r| match point {
                    Point::RiseStart => r.rise_torque_nm,
                    Point::Standing => r.standing_torque_nm,
                    Point::SitPeak => r.sit_peak_torque_nm,
                    // The resolver offers no torque at these points.
                    Point::Charged | Point::AfterReturn => None,
                });
                band(
                    values,
                    *nm,
                    *tolerance_nm,
                    |v| format!("{v:.2} N·m"),
                    |v| format!("{v:.2}"),
                )
            }
            Check::RefillTime {
                repetition,
                s,
                tolerance_s,
            } => {
                let reps = &self.legs[0];
                let values: Vec<Option<f64>> = match repetition {
                    Some(0) => vec![self.initial_charge_s],
                    Some(n) => vec![reps.get(*n as usize - 1).and_then(|r| r.refill_s)],
                    // Every repetition's top-up; the last one's only if it completed before
                    // the timeline ended.
                    None => reps
                        .iter()
                        .enumerate()
                        .filter(|(i, r)| *i + 1 < reps.len() || r.refill_s.is_some())
                        .map(|(_, r)| r.refill_s)
                        .collect(),
                };
                band(
                    values,
                    *s,
                    *tolerance_s,
                    |v| format!("{v:.2} s"),
                    |v| format!("{v:.2}"),
                )
            }
            Check::PumpOnTime { max_s } => {
                let d = decimals_to_tell(self.pump_on_s, *max_s, 2);
                (
                    self.pump_on_s <= *max_s,
                    format!("pump on {:.d$} s (at most {max_s:.d$} s)", self.pump_on_s),
                )
            }
            Check::AirRecovered { min_pa } => {
                let reps = &self.legs[0];
                if reps.is_empty() {
                    return (false, "no repetition".into());
                }
                let gains: Vec<Option<f64>> = reps
                    .iter()
                    .map(|r| Some(r.after_return_pa? - r.standing_pa?))
                    .collect();
                if gains.iter().any(Option::is_none) {
                    return (false, "a repetition has no air return".into());
                }
                let gains: Vec<f64> = gains.into_iter().flatten().collect();
                let (mn, mx) = min_max(&gains);
                let d = decimals_to_tell(mn / units::PA_PER_BAR, min_pa / units::PA_PER_BAR, 3);
                (
                    mn >= *min_pa,
                    format!(
                        "air return raised the PAM pressure by {:.d$} … {:.d$} bar (at least {:.d$})",
                        mn / units::PA_PER_BAR,
                        mx / units::PA_PER_BAR,
                        min_pa / units::PA_PER_BAR
                    ),
                )
            }
            Check::NoLinkErrors => {
                let device_rx_errors = rec
                    .telemetry
                    .last()
                    .map(|s| s.value.link.rx_errors.total())
                    .unwrap_or(0);
                let dropped = rec
                    .telemetry
                    .last()
                    .map(|s| s.value.link.tx_dropped)
                    .unwrap_or(0);
                let ok = rec.lost_frames == 0
                    && rec.rejected_frames == 0
                    && device_rx_errors == 0
                    && dropped == 0;
                (
                    ok,
                    format!(
                        "device frames lost {}, rejected by the host {}; host frames rejected by the device {}, not sent by the device {}; requests resent {}",
                        rec.lost_frames,
                        rec.rejected_frames,
                        device_rx_errors,
                        dropped,
                        rec.retries
                    ),
                )
            }
            Check::LinkDamage {
                rejected,
                lost,
                device_rejected,
            } => {
                let last_link = rec.telemetry.last().map(|s| s.value.link);
                let device_rx_errors = last_link.map_or(0, |l| l.rx_errors.total());
                let within =
                    |n: u64, (lo, hi): (u32, u32)| (u64::from(lo)..=u64::from(hi)).contains(&n);
                let ok = within(rec.rejected_frames, *rejected)
                    && within(rec.lost_frames, *lost)
                    && within(u64::from(device_rx_errors), *device_rejected);
                let bounds = |(lo, hi): (u32, u32)| {
                    if hi == u32::MAX {
                        format!("≥ {lo}")
                    } else {
                        format!("{lo} … {hi}")
                    }
                };
                let damage = match rec.link_damage {
                    Some([to_device, to_host]) => format!(
                        "; the link flipped {} bits, dropped {}, duplicated {}, cut {} of {} bytes to the device and flipped {} bits, dropped {}, duplicated {}, cut {} of {} bytes to the host",
                        to_device.flipped_bits,
                        to_device.dropped,
                        to_device.duplicated,
                        to_device.cut,
                        to_device.bytes,
                        to_host.flipped_bits,
                        to_host.dropped,
                        to_host.duplicated,
                        to_host.cut,
                        to_host.bytes
                    ),
                    None => String::new(),
                };
                (
                    ok,
                    format!(
                        "host rejected {} frames ({}), lost {} ({}); device rejected {} ({}), could not send {}{damage}",
                        rec.rejected_frames,
                        bounds(*rejected),
                        rec.lost_frames,
                        bounds(*lost),
                        device_rx_errors,
                        bounds(*device_rejected),
                        last_link.map_or(0, |l| l.tx_dropped),
                    ),
                )
            }
            Check::NoFault => match self.faults.first() {
                None => (true, "no fault raised".into()),
                Some((t, f)) => (
                    false,
                    format!("{} raised at {:.3} s", fault_name(*f), t - rec.start_s),
                ),
            },
            Check::FaultRaised {
                fault,
                within_s,
                after_s,
            } => {
                let from = match after_s {
                    Some(a) => rec.start_s + a,
                    None => rec.action_times.first().copied().unwrap_or(rec.start_s),
                };
                let raised = self.faults.iter().find(|(t, f)| f == fault && *t >= from);
                let safe = rec.telemetry.iter().find(|s| {
                    s.t >= from
                        && s.value.actuators == Actuators::SAFE
                        && s.value.faults.contains(*fault)
                });
                match (raised, safe) {
                    (Some((tf, _)), Some(s)) => {
                        let latency = tf.max(s.t) - from;
                        let d = decimals_to_tell(latency * 1e3, within_s * 1e3, 0);
                        (
                            latency <= *within_s,
                            format!(
                                "{} raised after {:.d$} ms, safe state seen after {:.d$} ms (within {:.d$} ms)",
                                fault_name(*fault),
                                (tf - from) * 1e3,
                                (s.t - from) * 1e3,
                                within_s * 1e3
                            ),
                        )
                    }
                    (None, _) => (false, format!("{} was never raised", fault_name(*fault))),
                    (Some(_), None) => (
                        false,
                        format!(
                            "{} raised but the safe state never seen",
                            fault_name(*fault)
                        ),
                    ),
                }
            }
            Check::Nack { reason } => match rec.refusals.iter().find(|r| r.reason == *reason) {
                Some(r) => (
                    true,
                    format!(
                        "{} refused: {}",
                        command_name(&r.command),
                        nack_name(r.reason)
                    ),
                ),
                None => (
                    false,
                    if rec.refusals.is_empty() {
                        format!("no request was refused (expected {})", nack_name(*reason))
                    } else {
                        format!(
                            "refusals were {} (expected {})",
                            rec.refusals
                                .iter()
                                .map(|r| nack_name(r.reason))
                                .collect::<Vec<_>>()
                                .join(", "),
                            nack_name(*reason)
                        )
                    },
                ),
            },
            Check::ModelConformance {
                pressure_band_pa,
                torque_band_nm,
            } => conformance(rec, model, *pressure_band_pa, *torque_band_nm),
        }
    }

    fn per_rep(
        &self,
        legs: LegSelection,
        repetition: Option<u32>,
        f: impl Fn(&LegRepetition) -> Option<f64>,
    ) -> Vec<Option<f64>> {
        let mut v = Vec::new();
        for leg in selected(legs) {
            let reps = &self.legs[leg.index()];
            match repetition {
                Some(n) => v.push(reps.get(n as usize - 1).and_then(&f)),
                None => v.extend(reps.iter().map(&f)),
            }
        }
        v
    }
}

/// A command's name, without its parameters.
fn command_name(c: &kneexo_protocol::Command) -> String {
    let debug = format!("{c:?}");
    debug
        .split(|ch: char| !ch.is_alphanumeric())
        .next()
        .unwrap_or("")
        .to_string()
}

fn selected(legs: LegSelection) -> Vec<Leg> {
    match legs {
        LegSelection::Left => vec![Leg::Left],
        LegSelection::Right => vec![Leg::Right],
        LegSelection::Both => vec![Leg::Left, Leg::Right],
    }
}

fn leg_name(leg: Leg) -> &'static str {
    match leg {
        Leg::Left => "left",
        Leg::Right => "right",
    }
}

fn describe_phases(p: &[(Phase, Option<Cause>)]) -> String {
    p.iter()
        .map(|(p, c)| match c {
            Some(c) => format!("{} ({c:?})", phase_name(*p)),
            None => format!("{} (seen in telemetry only)", phase_name(*p)),
        })
        .collect::<Vec<_>>()
        .join(" → ")
}

fn sample_at(telemetry: &[Telemetry], time_us: u64) -> Option<Telemetry> {
    let i = telemetry.partition_point(|s| s.time_us < time_us);
    telemetry.get(i).copied()
}

/// Torque of one leg in a telemetry sample, N·m.
pub fn leg_torque(model: &dyn Model, s: Telemetry, leg: Leg) -> f64 {
    let l = s.legs[leg.index()];
    model.torque_nm(
        l.knee_angle_mrad as f64 * 1e-3,
        l.cylinder_force_dn as f64 * 0.1,
    )
}

fn max_torque(
    rec: &Recording,
    model: &dyn Model,
    leg: Leg,
    from_us: u64,
    to_us: u64,
) -> Option<f64> {
    rec.telemetry
        .iter()
        .filter(|s| (from_us..=to_us).contains(&s.value.time_us))
        .map(|s| leg_torque(model, s.value, leg))
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
}

fn pump_on_s(rec: &Recording, end: f64) -> f64 {
    let mut on_since: Option<f64> = None;
    let mut total = 0.0;
    for s in rec
        .telemetry
        .iter()
        .filter(|s| s.t >= rec.start_s && s.t <= end)
    {
        match (s.value.actuators.pump(), on_since) {
            (true, None) => on_since = Some(s.value.time_us as f64 * 1e-6),
            (false, Some(t)) => {
                total += s.value.time_us as f64 * 1e-6 - t;
                on_since = None;
            }
            _ => {}
        }
    }
    if let (Some(t), Some(last)) = (on_since, rec.telemetry.iter().rev().find(|s| s.t <= end)) {
        total += last.value.time_us as f64 * 1e-6 - t;
    }
    total
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

fn band(
    values: Vec<Option<f64>>,
    expected: f64,
    tolerance: f64,
    show: impl Fn(f64) -> String,
    show_delta: impl Fn(f64) -> String,
) -> (bool, String) {
    if values.is_empty() {
        return (false, "no repetition to measure".into());
    }
    if let Some(i) = values.iter().position(Option::is_none) {
        return (false, format!("repetition {} has no such point", i + 1));
    }
    let v: Vec<f64> = values.into_iter().flatten().collect();
    let worst = v
        .iter()
        .copied()
        .max_by(|a, b| (a - expected).abs().total_cmp(&(b - expected).abs()))
        .unwrap_or(expected);
    let (mn, mx) = min_max(&v);
    let ok = v.iter().all(|x| (x - expected).abs() <= tolerance);
    let range = if v.len() == 1 {
        show(mn)
    } else {
        format!("{} … {} over {} values", show(mn), show(mx), v.len())
    };
    (
        ok,
        format!(
            "{range}; expected {} ± {}, worst deviation {}",
            show(expected),
            show_delta(tolerance),
            show_delta((worst - expected).abs())
        ),
    )
}

fn conformance(
    rec: &Recording,
    model: &dyn Model,
    pressure_band_pa: f64,
    torque_band_nm: f64,
) -> (bool, String) {
    let samples: Vec<Telemetry> = rec
        .telemetry
        .iter()
        .filter(|s| s.t >= rec.start_s && (rec.end_s <= 0.0 || s.t <= rec.end_s))
        .map(|s| s.value)
        .collect();
    if samples.is_empty() {
        return (false, "no telemetry".into());
    }
    let predicted = match model.replay(&samples) {
        Ok(p) => p,
        Err(e) => {
            return (
                false,
                format!("the model could not replay the session: {e}"),
            );
        }
    };
    let mut worst_p: (f64, f64) = (0.0, 0.0);
    let mut worst_t: (f64, f64) = (0.0, 0.0);
    let mut last_change_us = 0u64;
    let mut compared = 0usize;
    for (i, (s, (p, forces))) in samples.iter().zip(&predicted).enumerate() {
        if i > 0 && samples[i - 1].actuators != s.actuators {
            last_change_us = s.time_us;
        }
        // Telemetry holds the actuator word only at its own rate, so the replay switches the
        // valves up to one period late; right after a switch the flows are fast and the
        // comparison would measure the sampling, not the device.
        if i == 0 || s.time_us.saturating_sub(last_change_us) < (CONFORMANCE_SETTLE_S * 1e6) as u64
        {
            continue;
        }
        compared += 1;
        let dp = (s.manifold_pressure_pa as f64 - p).abs();
        if dp > worst_p.0 {
            worst_p = (dp, s.time_us as f64 * 1e-6);
        }
        for leg in Leg::BOTH {
            let l = s.legs[leg.index()];
            let knee = l.knee_angle_mrad as f64 * 1e-3;
            let measured = model.torque_nm(knee, l.cylinder_force_dn as f64 * 0.1);
            let predicted = model.torque_nm(knee, forces[leg.index()]);
            let dt = (measured - predicted).abs();
            if dt > worst_t.0 {
                worst_t = (dt, s.time_us as f64 * 1e-6);
            }
        }
    }
    if compared == 0 {
        return (
            false,
            "no settled telemetry sample to compare with the model".into(),
        );
    }
    let ok = worst_p.0 <= pressure_band_pa && worst_t.0 <= torque_band_nm;
    let dp = decimals_to_tell(
        worst_p.0 / units::PA_PER_BAR,
        pressure_band_pa / units::PA_PER_BAR,
        3,
    );
    let dt = decimals_to_tell(worst_t.0, torque_band_nm, 2);
    (
        ok,
        format!(
            "largest deviation from the model: pressure {:.dp$} bar at device time {:.2} s (band {:.dp$}), torque {:.dt$} N·m at {:.2} s (band {:.dt$}) over {} settled samples",
            worst_p.0 / units::PA_PER_BAR,
            worst_p.1,
            pressure_band_pa / units::PA_PER_BAR,
            worst_t.0,
            worst_t.1,
            torque_band_nm,
            compared
        ),
    )
}

/// The phase changes whose events the link lost, rebuilt from the telemetry's phases: a
/// change between two telemetry frames with no event of that leg entering that phase in
/// between becomes a transition at the later frame (its time an upper bound, one telemetry
/// period at most late). Several changes between two frames show as one.
fn with_lost_transitions(
    mut from_events: Vec<Transition>,
    rec: &Recording,
    end: f64,
) -> Vec<Transition> {
    let mut rebuilt = Vec::new();
    for leg in Leg::BOTH {
        let mut prev: Option<(u64, Phase)> = None;
        for s in rec.telemetry.iter().filter(|s| s.t <= end) {
            let phase = s.value.legs[leg.index()].phase;
            if let Some((prev_us, prev_phase)) = prev
                && phase != prev_phase
                && !from_events.iter().any(|t| {
                    t.leg == leg
                        && t.to == phase
                        && t.time_us > prev_us
                        && t.time_us <= s.value.time_us
                })
            {
                rebuilt.push(Transition {
                    t: s.t,
                    time_us: s.value.time_us,
                    leg,
                    from: prev_phase,
                    to: phase,
                    cause: None,
                });
            }
            prev = Some((s.value.time_us, phase));
        }
    }
    if !rebuilt.is_empty() {
        from_events.extend(rebuilt);
        from_events.sort_by_key(|t| t.time_us);
    }
    from_events
}

/// Fault raises up to `end`, each at the host time it was first seen: every fault event (or
/// the first telemetry frame showing its flag, if that came first), and every rise of a
/// telemetry fault flag during the timeline without an event of that fault between the frame
/// before and the one showing it (device time). A flag latched before the timeline began (a fault left from an
/// earlier session, shown until set-up clears it) is not a raise.
pub fn faults_raised(rec: &Recording, end: f64) -> Vec<(f64, Fault)> {
    let events: Vec<(f64, u64, Fault)> = rec
        .events
        .iter()
        .filter(|e| e.t <= end)
        .filter_map(|e| match e.value.kind {
            EventKind::FaultRaised { fault } => Some((e.t, e.value.time_us, fault)),
            _ => None,
        })
        .collect();
    let mut out: Vec<(f64, Fault)> = events.iter().map(|&(t, _, f)| (t, f)).collect();
    let mut before: Option<(u64, FaultFlags)> = None;
    for s in rec.telemetry.iter().filter(|s| s.t <= end) {
        let now = (s.value.time_us, s.value.faults);
        let Some((prev_us, prev_flags)) = before.replace(now) else {
            continue;
        };
        if s.t < rec.start_s {
            continue;
        }
        for fault in Fault::ALL {
            if !s.value.faults.contains(fault) || prev_flags.contains(fault) {
                continue;
            }
            // The raise is seen at the earlier of its event and its first telemetry frame.
            match events
                .iter()
                .position(|&(_, us, f)| f == fault && us > prev_us && us <= s.value.time_us)
            {
                Some(i) => out[i].0 = out[i].0.min(s.t),
                None => out.push((s.t, fault)),
            }
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// The decimals to print a measured `value` and its `bound` with: at least `min`, and more
/// (up to 6) until the two print differently when they differ, so that a verdict is never
/// shown as "620 ms (within 620 ms)" for 620.275 ms.
fn decimals_to_tell(value: f64, bound: f64, min: usize) -> usize {
    (min..=6)
        .find(|&d| value == bound || format!("{value:.d$}") != format!("{bound:.d$}"))
        .unwrap_or(6)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Timed;

    #[test]
    fn a_value_is_printed_with_enough_decimals_to_tell_it_from_its_bound() {
        assert_eq!(
            decimals_to_tell(620.275, 620.0, 0),
            1,
            "620.3 against 620.0"
        );
        assert_eq!(decimals_to_tell(14.2, 22.0, 0), 0);
        assert_eq!(decimals_to_tell(0.5104, 0.51, 3), 4);
        assert_eq!(decimals_to_tell(0.51, 0.51, 3), 3, "equal: the minimum");
        assert_eq!(decimals_to_tell(1.0 + 1e-9, 1.0, 2), 6, "at most six");
    }
    use kneexo_protocol::{LegTelemetry, LinkCounters, Mode};

    fn model() -> crate::targets::sim::PlantModel {
        crate::targets::sim::PlantModel::new(kneexo_plant_sim::Params::default()).unwrap()
    }

    fn sample(time_us: u64, phase: Phase, faults: FaultFlags) -> Timed<Telemetry> {
        let leg = LegTelemetry {
            knee_angle_mrad: 1_600,
            knee_velocity_mrad_s: 0,
            cylinder_force_dn: 0,
            phase,
        };
        Timed {
            t: time_us as f64 * 1e-6,
            value: Telemetry {
                time_us,
                legs: [leg, leg],
                manifold_pressure_pa: 421_325,
                actuators: Actuators::SAFE,
                mode: Mode::Assisted,
                armed: true,
                faults,
                worst_step_us: 0,
                mean_step_us: 0,
                overruns: 0,
                link: LinkCounters::default(),
            },
        }
    }

    /// An unassisted session: the device stays in `safe`; the knee's movements make the
    /// repetitions. A dip out of the seat that does not reach standing (a shuffle) and a
    /// wobble around the standing threshold are not repetitions of their own.
    #[test]
    fn unassisted_repetitions_come_from_the_knee_crossing_the_seated_and_standing_zones() {
        let th = kneexo_firmware::DEFAULT_CONFIG.thresholds;
        let (seat, stand) = (th.seated_angle_mrad, th.standing_angle_mrad);
        // Knee angles every 10 ms: seated, a shuffle to just below the seat and back, a
        // rise to standing with a wobble across the standing threshold, a sit-down, a
        // second rise, and the end while still standing.
        let path: Vec<i16> = [
            vec![seat + 300; 5],
            vec![seat - 50; 3],
            vec![seat + 300; 3],
            vec![
                seat - 200,
                600,
                stand - 10,
                stand + 10,
                stand - 10,
                stand - 50,
            ],
            vec![600, seat + 200, seat + 300],
            vec![seat - 100, stand - 40, stand - 40],
        ]
        .concat();
        let telemetry: Vec<Timed<Telemetry>> = path
            .iter()
            .enumerate()
            .map(|(i, &knee)| {
                let mut s = sample(10_000 * (i as u64 + 1), Phase::Safe, FaultFlags::NONE);
                s.value.mode = Mode::Unassisted;
                for l in &mut s.value.legs {
                    l.knee_angle_mrad = knee;
                }
                s
            })
            .collect();
        let rise_1 = telemetry[11].t;
        let rise_2 = telemetry[20].t;
        let rec = Recording {
            telemetry,
            end_s: 1.0,
            ..Recording::default()
        };
        let a = Analysis::of(&rec, &model());
        for leg in &a.legs {
            let rises: Vec<f64> = leg.iter().map(|r| r.rise_s).collect();
            assert_eq!(rises, [rise_1, rise_2], "two repetitions");
            assert!(
                leg[0].sit_peak_torque_nm.is_some(),
                "sat down after the first"
            );
            assert!(
                leg.iter()
                    .all(|r| r.phases.is_empty() && r.charged_pa.is_none())
            );
            assert!(
                leg.iter()
                    .all(|r| r.standing_pa.is_some() && r.rise_torque_nm.is_some())
            );
        }
    }

    /// The events of a rise and of a latched fault were lost on the link; the telemetry
    /// that followed shows both, so the analysis still sees the repetition and the fault.
    #[test]
    fn a_phase_change_and_a_fault_whose_events_were_lost_come_from_the_telemetry() {
        let none = FaultFlags::NONE;
        let lost = none.with(Fault::HeartbeatLost);
        let rec = Recording {
            telemetry: vec![
                sample(10_000, Phase::Charged, none),
                sample(20_000, Phase::Torque, none),
                sample(30_000, Phase::Torque, none),
                sample(40_000, Phase::Safe, lost),
                sample(50_000, Phase::Safe, lost),
            ],
            end_s: 1.0,
            ..Recording::default()
        };
        let a = Analysis::of(&rec, &model());
        assert_eq!(a.faults, vec![(0.04, Fault::HeartbeatLost)]);
        for leg in &a.legs {
            assert_eq!(leg.len(), 1, "one repetition per leg");
            assert!((leg[0].rise_s - 0.02).abs() < 1e-12);
            assert_eq!(
                leg[0].phases,
                vec![(Phase::Torque, None), (Phase::Safe, None)]
            );
        }
    }

    /// When the events did arrive, the telemetry adds nothing.
    #[test]
    fn telemetry_does_not_duplicate_transitions_and_faults_whose_events_arrived() {
        let none = FaultFlags::NONE;
        let lost = none.with(Fault::HeartbeatLost);
        let event = |time_us: u64, kind: EventKind| Timed {
            t: time_us as f64 * 1e-6,
            value: kneexo_protocol::Event { time_us, kind },
        };
        let mut events = Vec::new();
        for leg in Leg::BOTH {
            events.push(event(
                20_000,
                EventKind::PhaseChanged {
                    leg,
                    from: Phase::Charged,
                    to: Phase::Torque,
                    cause: Cause::RiseDetected,
                },
            ));
        }
        events.push(event(
            40_000,
            EventKind::FaultRaised {
                fault: Fault::HeartbeatLost,
            },
        ));
        let rec = Recording {
            telemetry: vec![
                sample(10_000, Phase::Charged, none),
                sample(20_000, Phase::Torque, none),
                sample(40_000, Phase::Torque, lost),
            ],
            events,
            end_s: 1.0,
            ..Recording::default()
        };
        let a = Analysis::of(&rec, &model());
        assert_eq!(a.faults, vec![(0.04, Fault::HeartbeatLost)]);
        for leg in &a.legs {
            assert_eq!(
                leg[0].phases,
                vec![(Phase::Torque, Some(Cause::RiseDetected))]
            );
        }
    }

    /// A fault left latched by an earlier session shows in the first frames after the hello
    /// until set-up clears it: that is not a raise of this session. A raise during the
    /// timeline whose event arrived late (a slow line) pairs with its event by device time.
    #[test]
    fn a_flag_latched_before_the_timeline_is_not_a_raise_and_a_late_event_is_not_a_second() {
        let none = FaultFlags::NONE;
        let lost = none.with(Fault::HeartbeatLost);
        let rec = Recording {
            telemetry: vec![
                sample(10_000, Phase::Safe, lost),
                sample(20_000, Phase::Safe, none),
                sample(30_000, Phase::Safe, none),
            ],
            start_s: 0.025,
            end_s: 1.0,
            ..Recording::default()
        };
        assert!(Analysis::of(&rec, &model()).faults.is_empty());

        let mut rec = rec;
        rec.telemetry.push(sample(40_000, Phase::Safe, lost));
        // The event of that raise (device time 40 ms) arrived 0.5 s later.
        rec.events.push(Timed {
            t: 0.54,
            value: kneexo_protocol::Event {
                time_us: 40_000,
                kind: EventKind::FaultRaised {
                    fault: Fault::HeartbeatLost,
                },
            },
        });
        assert_eq!(
            Analysis::of(&rec, &model()).faults,
            vec![(0.04, Fault::HeartbeatLost)],
            "one raise, seen first in the telemetry"
        );
    }
}

//! `kneexo identify pump`: the paper's pump characterisation on the rig or against the
//! plant. The PAM(s) are vented, then filled by the pump in bench mode, and the gauge
//! pressure over the time since the pump started is fitted with the paper's Eq. 1,
//! p(t) = p_max (1 − e^(−t/k)), reported as the paper's pump figure reports it: p_max (bar),
//! k (s) and R².
//!
//! The fill, in bench mode (supervised as always: the pump is cut at the setpoint ceiling and
//! after 30 s): every leg in "hold air" (valve 1 at '1': the cylinder vented; valve 2 at '2':
//! the PAM on the manifold only), valve P closed, pump on, for `duration_s`; then the safe
//! state, which vents everything. Time zero is the device time of the first telemetry frame
//! that shows the pump running; the samples are every telemetry frame from there on while
//! it runs, device time against the pressure reading.
//!
//! The fit is least squares in bar: for a given k the best p_max is linear,
//! p_max = Σ y f / Σ f² with f = 1 − e^(−t/k), so the sum of squares is a function of k alone,
//! minimised over log k by a golden-section search on 0.05 … 200 s (one minimum for data of
//! this shape). R² = 1 − SS_res / SS_tot.
//!
//! [`volume`] owns `kneexo identify volume`, [`result`] the result files (`--out`) and how a
//! scenario's plant takes them.

pub mod result;
pub mod volume;

use kneexo_protocol::units::ATMOSPHERE_PA;
use kneexo_protocol::{
    Actuators, Command, DeviceMessage, Leg, LegValves, Mode, NO_READING_PA, NackReason, Valve,
    ValvePosition,
};
use serde::Serialize;

use std::path::PathBuf;

use kneexo_plant_sim::{Params, PumpModel};
use kneexo_protocol::sim::Legs;

use crate::session::{Interrupt, Session, SessionError};
use crate::targets::transport::TargetSpec;
use crate::trace::Record;

/// Default fill time, s: five time constants of the paper's larger pump.
pub const DEFAULT_FILL_S: f64 = 10.0;
/// Venting before the fill, s.
pub const VENT_S: f64 = 1.5;
/// Fewest samples a fit takes.
pub const MIN_SAMPLES: usize = 20;

/// Why the identification failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The session failed.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The device refused a step of the fill.
    #[error("the device refused {what}: {reason:?}")]
    Refused {
        /// The step.
        what: &'static str,
        /// Why.
        reason: NackReason,
    },
    /// Too few samples with the pump running.
    #[error(
        "{samples} telemetry samples with the pump running (at least {MIN_SAMPLES} needed): did the pump start? A latched fault stops it"
    )]
    TooFewSamples {
        /// How many there were.
        samples: usize,
    },
    /// The pressure sensor gave no reading during the fill.
    #[error("the pressure sensor gave no reading during the fill")]
    NoReading,
    /// An encoder gave no reading during a share.
    #[error("a knee encoder gave no reading during the share: the angle must be known")]
    NoAngle,
    /// The charge did not reach its pressure.
    #[error(
        "the charge did not reach {charge_bar:.2} bar gauge within {timeout_s:.0} s (a weak pump, a leak, or a latched fault that stopped the pump?)"
    )]
    ChargeTimeout {
        /// The charge pressure, bar gauge.
        charge_bar: f64,
        /// How long it had, s.
        timeout_s: f64,
    },
    /// A share did not lower the pressure as air sharing into a cylinder must.
    #[error(
        "sharing into the {leg:?} cylinder went from {charged_bar:.3} to {shared_bar:.3} bar gauge: no drop to fit (is valve 2 or its cylinder disconnected?)"
    )]
    NoShareDrop {
        /// The leg.
        leg: Leg,
        /// Before, bar gauge.
        charged_bar: f64,
        /// After, bar gauge.
        shared_bar: f64,
    },
    /// No share to fit.
    #[error("no pressure share to fit (no leg attached)")]
    NoShare,
    /// The plant model could not be built.
    #[error("the plant model: {0}")]
    Model(kneexo_plant_sim::PlantError),
    /// The subject could not take a pose.
    #[error(transparent)]
    Pose(Box<crate::calibrate::CalibrateError>),
}

/// The paper's pump figure: Eq. 1 fitted to one fill.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PumpFit {
    /// p_max, bar gauge.
    pub p_max_bar: f64,
    /// k, s.
    pub k_s: f64,
    /// Coefficient of determination.
    pub r2: f64,
    /// Samples fitted.
    pub samples: usize,
    /// From the pump's start to the last sample, s.
    pub duration_s: f64,
    /// The pressure at the last sample, bar gauge.
    pub last_bar: f64,
    /// The pump stopped before the fill time was up: the firmware cuts a bench pump at the
    /// setpoint ceiling (5.5 bar gauge), so a pump with a higher p_max is fitted on the
    /// part of its curve below it, and its p_max is extrapolated.
    pub stopped_early: bool,
}

/// Fits Eq. 1 to `(t_s, p_bar_gauge)` samples.
pub fn fit_eq1(samples: &[(f64, f64)]) -> PumpFit {
    let sse_and_pmax = |k: f64| {
        let (mut yf, mut ff) = (0.0, 0.0);
        for &(t, y) in samples {
            let f = 1.0 - (-t / k).exp();
            yf += y * f;
            ff += f * f;
        }
        let p_max = if ff > 0.0 { yf / ff } else { 0.0 };
        let sse: f64 = samples
            .iter()
            .map(|&(t, y)| {
                let r = y - p_max * (1.0 - (-t / k).exp());
                r * r
            })
            .sum();
        (sse, p_max)
    };
    let (mut lo, mut hi) = (0.05f64.ln(), 200.0f64.ln());
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let mut a = hi - phi * (hi - lo);
    let mut b = lo + phi * (hi - lo);
    let (mut fa, mut fb) = (sse_and_pmax(a.exp()).0, sse_and_pmax(b.exp()).0);
    for _ in 0..100 {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - phi * (hi - lo);
            fa = sse_and_pmax(a.exp()).0;
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + phi * (hi - lo);
            fb = sse_and_pmax(b.exp()).0;
        }
    }
    let k = ((lo + hi) / 2.0).exp();
    let (sse, p_max) = sse_and_pmax(k);
    let n = samples.len().max(1) as f64;
    let mean = samples.iter().map(|s| s.1).sum::<f64>() / n;
    let sst: f64 = samples.iter().map(|s| (s.1 - mean).powi(2)).sum();
    PumpFit {
        p_max_bar: p_max,
        k_s: k,
        r2: if sst > 0.0 { 1.0 - sse / sst } else { 0.0 },
        samples: samples.len(),
        duration_s: samples.last().map_or(0.0, |s| s.0),
        last_bar: samples.last().map_or(0.0, |s| s.1),
        stopped_early: false,
    }
}

/// The bench word of the fill: every leg in "hold air", valve P closed, the pump on.
pub fn fill_word() -> Actuators {
    Leg::BOTH
        .iter()
        .fold(Actuators::SAFE, |a, &leg| {
            a.with_leg(leg, LegValves::HOLD_AIR)
        })
        .with_valve(Valve::Pump, ValvePosition::Two)
        .with_pump(true)
}

pub(crate) fn ok(
    session: &mut Session<'_>,
    command: Command,
    what: &'static str,
) -> Result<(), IdentifyError> {
    match session.request(command, what)? {
        DeviceMessage::Nack { reason, .. } => Err(IdentifyError::Refused { what, reason }),
        _ => Ok(()),
    }
}

pub(crate) fn run_for(session: &mut Session<'_>, s: f64) -> Result<(), SessionError> {
    let end = session.now_s() + s;
    while session.now_s() < end {
        let now = session.now_s();
        session.pump(end.min(now + 0.05))?;
        session.heartbeat_if_due()?;
    }
    Ok(())
}

/// Vents, fills for `fill_s` in bench mode, fits; the device is left safe whatever happens.
pub fn pump(session: &mut Session<'_>, fill_s: f64) -> Result<PumpFit, IdentifyError> {
    let result = fill(session, fill_s);
    let safe = session.make_safe();
    let samples = result?;
    safe?;
    if samples.iter().any(|&(_, p)| p.is_nan()) {
        return Err(IdentifyError::NoReading);
    }
    if samples.len() < MIN_SAMPLES {
        return Err(IdentifyError::TooFewSamples {
            samples: samples.len(),
        });
    }
    let fit = fit_eq1(&samples);
    // A frame every 10 ms: a pump that ran the whole fill has samples to its last period.
    Ok(PumpFit {
        stopped_early: fit.duration_s < fill_s - 0.1,
        ..fit
    })
}

/// The fill's samples: (s since the pump started, bar gauge; NaN without a reading).
fn fill(session: &mut Session<'_>, fill_s: f64) -> Result<Vec<(f64, f64)>, IdentifyError> {
    session.make_safe()?;
    run_for(session, VENT_S)?;
    ok(session, Command::ClearFault, "clearing the faults")?;
    ok(session, Command::SetMode(Mode::Bench), "bench mode")?;
    ok(session, Command::Arm, "arming")?;
    let first = session.recording.telemetry.len();
    ok(
        session,
        Command::Bench {
            actuators: fill_word(),
        },
        "the fill's valves and pump",
    )?;
    run_for(session, fill_s)?;
    ok(
        session,
        Command::Bench {
            actuators: Actuators::SAFE,
        },
        "the pump off",
    )?;
    ok(session, Command::Disarm, "disarming")?;
    let running: Vec<_> = session.recording.telemetry[first..]
        .iter()
        .map(|t| t.value)
        .skip_while(|t| !t.actuators.pump())
        .take_while(|t| t.actuators.pump())
        .collect();
    let Some(start) = running.first().map(|t| t.time_us) else {
        return Ok(Vec::new());
    };
    Ok(running
        .iter()
        .map(|t| {
            let bar = if t.manifold_pressure_pa == NO_READING_PA {
                f64::NAN
            } else {
                (f64::from(t.manifold_pressure_pa) - ATMOSPHERE_PA) / 1e5
            };
            ((t.time_us - start) as f64 * 1e-6, bar)
        })
        .collect())
}

/// How `kneexo identify pump` runs.
pub struct PumpOptions {
    /// Where (`sim` by default: the plant).
    pub target: TargetSpec,
    /// A served virtual exo's control channel.
    pub sim_control: Option<TargetSpec>,
    /// The trace.
    pub trace: PathBuf,
    /// Fill time, s.
    pub fill_s: f64,
    /// A simulated plant's pump.
    pub pump: PumpModel,
    /// A simulated plant with one PAM on the manifold (the paper's pump figure), else both
    /// (the exo as built).
    pub one_pam: bool,
    /// Ctrl-C.
    pub interrupt: Interrupt,
}

/// Why `kneexo identify pump` could not run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The target or the trace could not be opened.
    #[error(transparent)]
    Open(#[from] crate::calibrate::RunError),
    /// The trace could not be written.
    #[error(transparent)]
    Trace(#[from] crate::trace::TraceError),
    /// The identification failed.
    #[error(transparent)]
    Identify(#[from] IdentifyError),
}

/// A result with where and when it was measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured<T> {
    /// The result.
    pub fit: T,
    /// The target, the date, the firmware.
    pub provenance: result::Provenance,
}

/// Opens the target (a simulated one against `plant`), runs the hello, the calibration
/// check and `body`, traces everything.
fn run_bench<T>(
    target: &TargetSpec,
    sim_control: Option<&TargetSpec>,
    plant: Params,
    trace_path: &std::path::Path,
    name: &str,
    interrupt: &Interrupt,
    body: impl FnOnce(&mut Session<'_>) -> Result<T, IdentifyError>,
) -> Result<Measured<T>, RunError> {
    let (mut transport, mut trace) =
        crate::calibrate::open_bench(target, sim_control, plant, trace_path, name)?;
    let emulated = transport.firmware().map(|f| f.sha256);
    let mut firmware = None;
    let result = {
        let mut session = Session::new(transport.as_mut(), &mut trace, interrupt.clone());
        session
            .handshake()
            .map(|hello| {
                let v = hello.firmware_version;
                firmware = Some(match &emulated {
                    Some(sha) => format!(
                        "{:?} firmware {}.{}.{} (sha256 {sha})",
                        hello.board, v.major, v.minor, v.patch
                    ),
                    None => format!(
                        "{:?} firmware {}.{}.{}",
                        hello.board, v.major, v.minor, v.patch
                    ),
                });
            })
            .and_then(|()| crate::calibrate::ensure_calibrated(&mut session))
            .map_err(IdentifyError::from)
            .and_then(|()| body(&mut session))
    };
    let reason = match &result {
        Ok(_) => "completed".to_string(),
        Err(IdentifyError::Session(SessionError::Interrupted)) => "interrupted".to_string(),
        Err(e) => format!("failed: {e}"),
    };
    trace.write(&Record::End {
        t: transport.now_s(),
        reason,
    })?;
    trace.flush()?;
    let fit = result?;
    Ok(Measured {
        fit,
        provenance: result::Provenance::now(
            target.to_string(),
            firmware.filter(|_| !matches!(target, TargetSpec::Sim)),
        ),
    })
}

/// Opens the target (a simulated one with the options' pump and PAMs), runs the hello, the
/// calibration check and [`pump`], traces everything.
pub fn run_pump(options: &PumpOptions) -> Result<Measured<PumpFit>, RunError> {
    let mut plant = Params::with_pump(options.pump);
    if options.one_pam {
        plant.legs = Legs::Left;
    }
    let fill_s = options.fill_s;
    run_bench(
        &options.target,
        options.sim_control.as_ref(),
        plant,
        &options.trace,
        "identify-pump",
        &options.interrupt,
        |session| pump(session, fill_s),
    )
}

/// How `kneexo identify volume` runs.
pub struct VolumeOptions {
    /// Where (`sim` by default: the plant).
    pub target: TargetSpec,
    /// A served virtual exo's control channel.
    pub sim_control: Option<TargetSpec>,
    /// The trace.
    pub trace: PathBuf,
    /// Charge pressure, bar gauge.
    pub charge_bar: f64,
    /// The plant: a simulated target's, and on every target the model the shares are
    /// fitted with (its dead volume only the reference of the linear fit).
    pub plant: Params,
    /// Take the poses without confirming (hardware).
    pub yes: bool,
    /// Ctrl-C.
    pub interrupt: Interrupt,
}

/// Opens the target, runs the hello, the calibration check and [`volume::volume`] (the
/// simulated subject on the plant, the operator on hardware), traces everything.
pub fn run_volume(options: &VolumeOptions) -> Result<Measured<volume::VolumeFit>, RunError> {
    let model = options.plant.clone();
    let (charge_bar, yes) = (options.charge_bar, options.yes);
    run_bench(
        &options.target,
        options.sim_control.as_ref(),
        options.plant.clone(),
        &options.trace,
        "identify-volume",
        &options.interrupt,
        |session| {
            let mut subject: Box<dyn crate::calibrate::Subject> = if session.simulated() {
                Box::new(crate::calibrate::SimulatedSubject)
            } else if yes {
                Box::new(crate::calibrate::Operator::unattended())
            } else {
                Box::new(crate::calibrate::Operator::stdin())
            };
            volume::volume(session, subject.as_mut(), &model, charge_bar)
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_eq1_from_its_own_curve_and_from_noisy_samples() {
        let curve: Vec<(f64, f64)> = (0..1000)
            .map(|i| {
                let t = i as f64 * 0.01;
                (t, 3.32 * (1.0 - (-t / 1.8302).exp()))
            })
            .collect();
        let f = fit_eq1(&curve);
        assert!((f.p_max_bar - 3.32).abs() < 1e-6, "{f:?}");
        assert!((f.k_s - 1.8302).abs() < 1e-5, "{f:?}");
        assert!(f.r2 > 1.0 - 1e-12);
        // ± 0.012 bar (one pressure count) of alternating error: R² drops, p_max and k stay.
        let noisy: Vec<(f64, f64)> = curve
            .iter()
            .enumerate()
            .map(|(i, &(t, p))| (t, p + if i % 2 == 0 { 0.012 } else { -0.012 }))
            .collect();
        let f = fit_eq1(&noisy);
        assert!(
            (f.p_max_bar - 3.32).abs() < 0.005 && (f.k_s - 1.8302).abs() < 0.01,
            "{f:?}"
        );
        assert!(f.r2 < 1.0 - 1e-5 && f.r2 > 0.999, "{f:?}");
    }

    #[test]
    fn the_fill_word_holds_air_in_both_legs_with_valve_p_closed_and_the_pump_on() {
        let w = fill_word();
        for leg in Leg::BOTH {
            assert_eq!(w.leg(leg), LegValves::HOLD_AIR);
        }
        assert!(w.energised(Valve::Pump) && w.pump());
        assert_eq!(w.bits(), 0b11_1010);
    }
}

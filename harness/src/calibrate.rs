//! `kneexo calibrate`: the device's sensor zeros measured on the rig and stored on the device
//! (WIRE.md §5 "Calibration"), and the calibration check every session makes.
//!
//! The procedure, with the device disarmed in unassisted mode (every valve de-energised,
//! so PAMs, cylinders and the manifold vent to the atmosphere):
//! 1. *Vented and unloaded*: after [`VENT_S`] of venting, the mean of `samples` telemetry
//!    frames gives the pressure sensor's and both load cells' zero readings.
//! 2. *Stand straight*: the mean knee angles give each encoder's zero.
//! 3. *Sit*: each knee must bend at least [`MIN_SIT_DEG`] from the standing pose (a reversed
//!    or slipping encoder fails here, before anything is written).
//!
//! Telemetry carries SI values, corrected by the record in force (or by none when the device
//! has no valid one, which is the nominal record's correction: none). A mean reading is
//! turned back into ADC or encoder counts through the transfer function
//! (`SensorCalibration::DEFAULT`, affine), so the new zero is the old zero plus the mean's
//! distance from the nominal zero, in counts, rounded to the nearest count. The record is
//! written, read back and compared, and the device put back in its safe state.
//!
//! On a simulated target the poses are cued to the simulated subject over the simulator
//! channel; on hardware the operator is prompted and confirms with Enter, or with `--yes`
//! gets [`PROMPT_WAIT_S`] to take the pose. Every session also reads the calibration after
//! its hello ([`read`]) and, before arming, [`ensure_calibrated`] refuses a device without
//! a valid one — except a simulated one, which a power cycle of the emulated board leaves
//! with an erased EEPROM: the session writes it the nominal record, the zeros of its plant.

use std::io::BufRead;
use std::sync::mpsc;

use kneexo_protocol::calibration::{CalibrationRecord, StoredCalibration};
use kneexo_protocol::sensor::{AS5600_COUNTS_PER_REV, SensorCalibration};
use kneexo_protocol::sim::{Cue, Legs, Motion, SimCommand, SimReply};
use kneexo_protocol::units::ATMOSPHERE_PA_F32;
use kneexo_protocol::{Command, DeviceMessage, NO_READING, NO_READING_PA, NackReason, Telemetry};
use serde::Serialize;

use std::path::PathBuf;

use kneexo_protocol::sim::{PlantFault, SimPump};
use kneexo_protocol::{PROTOCOL_VERSION, SCHEMA_ID, Sensor};

use crate::scenario::SimSettings;
use crate::session::{Interrupt, Session, SessionError};
use crate::targets::remote::{RemoteSimulator, TcpTransport, WithSimulator};
use crate::targets::sim::{SimTarget, VirtualExo, plant_params, plant_setup};
use crate::targets::transport::{SerialTransport, TargetSpec, Transport, TransportError};
use crate::trace::{FORMAT, FORMAT_VERSION, Header, Record, TraceError, TraceWriter};

/// Telemetry frames averaged per pose by default (1 s at the default 100 Hz).
pub const DEFAULT_SAMPLES: usize = 100;
/// Venting time before the zero of pressure and force is taken, s.
pub const VENT_S: f64 = 1.5;
/// Least knee flexion between the standing and the sitting pose, degrees.
pub const MIN_SIT_DEG: f64 = 45.0;
/// Time given to take a pose without a confirmation (`--yes`), s.
pub const PROMPT_WAIT_S: f64 = 5.0;
/// A simulated subject's movement to a pose, s, and the time it then holds still before
/// the samples, s.
const SIM_MOVE_S: f64 = 2.0;
const SIM_SETTLE_S: f64 = 0.5;

/// Why calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The session failed.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// A sensor gave no reading while the zeros were taken.
    #[error(
        "the {sensor} gave no reading (disconnected or outside its electrical window): nothing was written"
    )]
    NoReading {
        /// Which.
        sensor: &'static str,
    },
    /// A zero lies beyond the range the device accepts.
    #[error(
        "the {sensor} reads {reading} {when}, {counts} counts from its nominal zero (at most {max} accepted): check it, nothing was written"
    )]
    OutOfRange {
        /// Which sensor.
        sensor: &'static str,
        /// The mean reading, with its unit.
        reading: String,
        /// In which pose.
        when: &'static str,
        /// Its distance from the nominal zero, counts.
        counts: i64,
        /// The device's limit, counts.
        max: u16,
    },
    /// A knee did not bend enough between standing and sitting.
    #[error(
        "the {leg} knee read {deg:.1}° between standing straight and sitting (at least {MIN_SIT_DEG}° expected): is its encoder reversed or loose? Nothing was written"
    )]
    Pose {
        /// Which leg.
        leg: &'static str,
        /// The flexion read, degrees.
        deg: f64,
    },
    /// The device refused the record.
    #[error("the device refused the calibration: {reason:?}")]
    Refused {
        /// Why.
        reason: NackReason,
    },
    /// What the device reads back is not what was written.
    #[error("the device reads back {read:?} after {written:?} was written")]
    ReadBack {
        /// Written.
        written: CalibrationRecord,
        /// Read back.
        read: StoredCalibration,
    },
    /// The operator's confirmation could not be read.
    #[error("no confirmation from the terminal: {0}")]
    Prompt(String),
}

/// Mean readings of one pose, SI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseReadings {
    /// Manifold pressure, absolute Pa.
    pub pressure_pa: f64,
    /// Cylinder forces (left, right), N.
    pub force_n: [f64; 2],
    /// Knee angles (left, right), rad.
    pub angle_rad: [f64; 2],
}

/// What a calibration found and wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Calibrated {
    /// The device's calibration before.
    pub before: StoredCalibration,
    /// The record written (and read back).
    pub after: CalibrationRecord,
    /// Vented and unloaded, before the new zeros.
    pub vented: PoseReadings,
    /// Standing straight, before the new zeros.
    pub standing: PoseReadings,
    /// Sitting, before the new zeros.
    pub sitting: PoseReadings,
}

/// A pose to take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pose {
    /// The exo vented and unloaded.
    VentedUnloaded,
    /// Standing straight, knees extended.
    StandStraight,
    /// Sitting, knees bent.
    Sit,
}

impl Pose {
    /// The instruction to the wearer.
    pub fn instruction(self) -> &'static str {
        match self {
            Pose::VentedUnloaded => {
                "leave the exo vented and unloaded: nobody leans on it, the cylinders move freely"
            }
            Pose::StandStraight => "stand straight, knees fully extended, and hold still",
            Pose::Sit => "sit down on the chair, knees bent, and hold still",
        }
    }
}

/// Who takes the poses.
pub trait Subject {
    /// Gets `pose` taken; returns once it is held. Keeps the session's heartbeats going.
    fn take(&mut self, session: &mut Session<'_>, pose: Pose) -> Result<(), CalibrateError>;
}

/// The simulated subject, cued over the simulator channel.
pub struct SimulatedSubject;

impl Subject for SimulatedSubject {
    fn take(&mut self, session: &mut Session<'_>, pose: Pose) -> Result<(), CalibrateError> {
        let motion = match pose {
            Pose::VentedUnloaded => return Ok(()),
            Pose::StandStraight => Motion::StandUp,
            Pose::Sit => Motion::SitDown,
        };
        let reply = session.sim(SimCommand::Cue(Cue {
            legs: Legs::Both,
            motion,
            duration_ms: (SIM_MOVE_S * 1e3) as u32,
        }))?;
        if let SimReply::Nack { reason, .. } = reply {
            return Err(SessionError::Transport(TransportError::Simulator(format!(
                "cue refused: {reason:?}"
            )))
            .into());
        }
        wait(session, SIM_MOVE_S + SIM_SETTLE_S)?;
        Ok(())
    }
}

/// A person, prompted on the terminal: Enter confirms (`lines`: the terminal's lines, read
/// on their own thread so that heartbeats go on), or with `lines` `None` a fixed wait.
pub struct Operator {
    lines: Option<mpsc::Receiver<std::io::Result<String>>>,
}

impl Operator {
    /// Confirmations from standard input.
    pub fn stdin() -> Operator {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Operator { lines: Some(rx) }
    }

    /// No confirmation: [`PROMPT_WAIT_S`] to take each pose (`--yes`).
    pub fn unattended() -> Operator {
        Operator { lines: None }
    }
}

impl Subject for Operator {
    fn take(&mut self, session: &mut Session<'_>, pose: Pose) -> Result<(), CalibrateError> {
        match &self.lines {
            None => {
                eprintln!(">>> {}: {PROMPT_WAIT_S:.0} s", pose.instruction());
                wait(session, PROMPT_WAIT_S)?;
            }
            Some(lines) => {
                eprintln!(">>> {}; then press Enter", pose.instruction());
                loop {
                    match lines.try_recv() {
                        Ok(Ok(_)) => break,
                        Ok(Err(e)) => return Err(CalibrateError::Prompt(e.to_string())),
                        Err(mpsc::TryRecvError::Disconnected) => {
                            return Err(CalibrateError::Prompt(
                                "standard input closed (use --yes to run without confirmations)"
                                    .into(),
                            ));
                        }
                        Err(mpsc::TryRecvError::Empty) => {
                            let now = session.now_s();
                            session.pump(now + 0.05)?;
                            session.heartbeat_if_due()?;
                        }
                    }
                }
                wait(session, 0.5)?;
            }
        }
        Ok(())
    }
}

/// Runs the session for `s` seconds with heartbeats.
fn wait(session: &mut Session<'_>, s: f64) -> Result<(), SessionError> {
    let end = session.now_s() + s;
    while session.now_s() < end {
        let now = session.now_s();
        session.pump(end.min(now + 0.05))?;
        session.heartbeat_if_due()?;
    }
    Ok(())
}

/// Reads the device's calibration.
pub fn read(session: &mut Session<'_>) -> Result<StoredCalibration, SessionError> {
    match session.request(Command::ReadCalibration, "the calibration")? {
        DeviceMessage::Calibration { stored, .. } => Ok(stored),
        DeviceMessage::Nack { reason, .. } => Err(SessionError::Refused {
            what: "the calibration".into(),
            reason,
        }),
        other => Err(SessionError::Unexpected {
            what: "the calibration read".into(),
            answer: format!("{other:?}"),
        }),
    }
}

/// Words for what a device holds.
pub fn describe(stored: &StoredCalibration) -> String {
    match stored {
        StoredCalibration::Valid(r) => format!(
            "valid: encoders {} / {} counts, pressure {} counts, load cells {} / {} counts",
            r.angle_zero_counts[0],
            r.angle_zero_counts[1],
            r.pressure_zero_adc,
            r.force_zero_adc[0],
            r.force_zero_adc[1]
        ),
        StoredCalibration::Missing => "missing: nothing stored".into(),
        StoredCalibration::Corrupt => "corrupt: the stored record fails its CRC or range".into(),
        StoredCalibration::OtherVersion { version } => {
            format!("of another layout (version {version})")
        }
    }
}

/// Before arming: a device without a valid calibration is refused, unless it is simulated,
/// which gets the nominal record (its plant's zeros) written.
pub fn ensure_calibrated(session: &mut Session<'_>) -> Result<(), SessionError> {
    let stored = match session.recording.calibration {
        Some(stored) => stored,
        None => read(session)?,
    };
    if stored.record().is_some() {
        return Ok(());
    }
    if !session.simulated() {
        return Err(SessionError::NotCalibrated {
            state: describe(&stored),
            target: session.target(),
        });
    }
    tracing::debug!("the simulated device has no calibration: writing its plant's zeros");
    let record = CalibrationRecord::NOMINAL;
    if let DeviceMessage::Nack { reason, .. } =
        session.request(Command::WriteCalibration(record), "the calibration")?
    {
        return Err(SessionError::Refused {
            what: "the calibration".into(),
            reason,
        });
    }
    session.recording.calibration = Some(StoredCalibration::Valid(record));
    Ok(())
}

/// The mean readings of the next `samples` telemetry frames.
fn sample(session: &mut Session<'_>, samples: usize) -> Result<PoseReadings, CalibrateError> {
    let first = session.recording.telemetry.len();
    let deadline = session.now_s() + samples as f64 * 0.05 + 2.0;
    while session.recording.telemetry.len() < first + samples {
        if session.now_s() > deadline {
            return Err(SessionError::NoAnswer {
                what: format!("{samples} telemetry frames"),
                attempts: 1,
                timeout_s: deadline,
            }
            .into());
        }
        let now = session.now_s();
        session.pump(now + 0.05)?;
        session.heartbeat_if_due()?;
    }
    let frames: Vec<Telemetry> = session.recording.telemetry[first..first + samples]
        .iter()
        .map(|t| t.value)
        .collect();
    let mean = |f: &dyn Fn(&Telemetry) -> f64| frames.iter().map(f).sum::<f64>() / samples as f64;
    let unread = |f: &dyn Fn(&Telemetry) -> bool| frames.iter().any(f);
    if unread(&|t| t.manifold_pressure_pa == NO_READING_PA) {
        return Err(CalibrateError::NoReading {
            sensor: "pressure sensor",
        });
    }
    for (i, leg) in ["left", "right"].into_iter().enumerate() {
        if unread(&|t| t.legs[i].cylinder_force_dn == NO_READING) {
            return Err(CalibrateError::NoReading {
                sensor: if leg == "left" {
                    "left load cell"
                } else {
                    "right load cell"
                },
            });
        }
        if unread(&|t| t.legs[i].knee_angle_mrad == NO_READING) {
            return Err(CalibrateError::NoReading {
                sensor: if leg == "left" {
                    "left knee encoder"
                } else {
                    "right knee encoder"
                },
            });
        }
    }
    Ok(PoseReadings {
        pressure_pa: mean(&|t| f64::from(t.manifold_pressure_pa)),
        force_n: [0, 1].map(|i| mean(&|t| f64::from(t.legs[i].cylinder_force_dn) / 10.0)),
        angle_rad: [0, 1].map(|i| mean(&|t| f64::from(t.legs[i].knee_angle_mrad) / 1e3)),
    })
}

/// Counts of the ADC (real-valued) at which the transfer function gives `value`, and the
/// same at its nominal zero `zero_value`: their difference is the reading's distance from
/// the zero, in counts.
fn counts_from(convert: impl Fn(u16) -> f32, value: f64, zero_value: f64) -> f64 {
    let at_0 = f64::from(convert(0));
    let per_count = f64::from(convert(1)) - at_0;
    (value - zero_value) / per_count
}

/// The record that makes these readings read zero, from the one in force.
pub fn zeros(
    old: &CalibrationRecord,
    vented: &PoseReadings,
    standing: &PoseReadings,
) -> Result<CalibrationRecord, CalibrateError> {
    let cal = SensorCalibration::DEFAULT;
    let nominal = CalibrationRecord::NOMINAL;
    let max = kneexo_protocol::calibration::MAX_ZERO_OFFSET_COUNTS;
    // The nominal zero readings' own values (the nominal record's counts are rounded).
    let pressure_at_nominal = f64::from(cal.pressure_pa_from_adc(nominal.pressure_zero_adc));
    let force_at_nominal = f64::from(cal.force_n_from_adc(nominal.force_zero_adc[0]));
    let shifted = |old: u16, by: f64| i64::from(old) + by.round() as i64;
    let check = |sensor: &'static str, zero: i64, nominal: u16, reading: String| {
        let counts = zero - i64::from(nominal);
        if counts.unsigned_abs() > u64::from(max) {
            Err(CalibrateError::OutOfRange {
                sensor,
                reading,
                when: "vented and unloaded",
                counts,
                max,
            })
        } else {
            Ok(zero as u16)
        }
    };
    let pressure = shifted(
        old.pressure_zero_adc,
        counts_from(
            |c| cal.pressure_pa_from_adc(c),
            vented.pressure_pa,
            pressure_at_nominal,
        ),
    );
    let pressure_zero_adc = check(
        "pressure sensor",
        pressure,
        nominal.pressure_zero_adc,
        format!(
            "{:.3} bar gauge",
            (vented.pressure_pa - f64::from(ATMOSPHERE_PA_F32)) / 1e5
        ),
    )?;
    let mut force_zero_adc = [0u16; 2];
    for (i, name) in ["left load cell", "right load cell"]
        .into_iter()
        .enumerate()
    {
        let zero = shifted(
            old.force_zero_adc[i],
            counts_from(
                |c| cal.force_n_from_adc(c),
                vented.force_n[i],
                force_at_nominal,
            ),
        );
        force_zero_adc[i] = check(
            name,
            zero,
            nominal.force_zero_adc[i],
            format!("{:.1} N", vented.force_n[i]),
        )?;
    }
    let rad_per_count = std::f64::consts::TAU / f64::from(AS5600_COUNTS_PER_REV);
    let direction = if cal.angle_direction < 0 { -1.0 } else { 1.0 };
    let angle_zero_counts = [0, 1].map(|i| {
        let by = (direction * standing.angle_rad[i] / rad_per_count).round() as i64;
        (i64::from(old.angle_zero_counts[i]) + by).rem_euclid(i64::from(AS5600_COUNTS_PER_REV))
            as u16
    });
    Ok(CalibrationRecord {
        angle_zero_counts,
        pressure_zero_adc,
        force_zero_adc,
    })
}

/// The whole procedure on an open session (hello done): disarm, the three poses, the
/// record written and read back, the device left safe.
pub fn calibrate(
    session: &mut Session<'_>,
    subject: &mut dyn Subject,
    samples: usize,
) -> Result<Calibrated, CalibrateError> {
    let result = calibrate_inner(session, subject, samples.max(1));
    let safe = session.make_safe();
    let calibrated = result?;
    safe?;
    Ok(calibrated)
}

fn calibrate_inner(
    session: &mut Session<'_>,
    subject: &mut dyn Subject,
    samples: usize,
) -> Result<Calibrated, CalibrateError> {
    session.make_safe()?;
    let before = read(session)?;
    let old = before
        .record()
        .copied()
        .unwrap_or(CalibrationRecord::NOMINAL);
    subject.take(session, Pose::VentedUnloaded)?;
    wait(session, VENT_S)?;
    let vented = sample(session, samples)?;
    subject.take(session, Pose::StandStraight)?;
    let standing = sample(session, samples)?;
    subject.take(session, Pose::Sit)?;
    let sitting = sample(session, samples)?;
    for (i, leg) in ["left", "right"].into_iter().enumerate() {
        let deg = (sitting.angle_rad[i] - standing.angle_rad[i]).to_degrees();
        if deg < MIN_SIT_DEG {
            return Err(CalibrateError::Pose { leg, deg });
        }
    }
    let after = zeros(&old, &vented, &standing)?;
    if let DeviceMessage::Nack { reason, .. } =
        session.request(Command::WriteCalibration(after), "the calibration")?
    {
        return Err(CalibrateError::Refused { reason });
    }
    let read_back = read(session)?;
    if read_back != StoredCalibration::Valid(after) {
        return Err(CalibrateError::ReadBack {
            written: after,
            read: read_back,
        });
    }
    session.recording.calibration = Some(read_back);
    Ok(Calibrated {
        before,
        after,
        vented,
        standing,
        sitting,
    })
}

/// How `kneexo calibrate` runs.
pub struct CalibrateOptions {
    /// Where (`sim` by default).
    pub target: TargetSpec,
    /// A served virtual exo's control channel.
    pub sim_control: Option<TargetSpec>,
    /// The trace.
    pub trace: PathBuf,
    /// Telemetry frames averaged per pose.
    pub samples: usize,
    /// No confirmations on the terminal (hardware): [`PROMPT_WAIT_S`] per pose.
    pub yes: bool,
    /// Offsets given to a simulated plant's sensors first (`SensorOffset` faults), counts.
    pub sim_offsets: Vec<(Sensor, i16)>,
    /// Ctrl-C.
    pub interrupt: Interrupt,
}

/// Why `kneexo calibrate` could not run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The target could not be opened.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The simulator could not be built.
    #[error("simulator: {0}")]
    Plant(#[from] kneexo_plant_sim::PlantError),
    /// The emulated board could not be started.
    #[error(transparent)]
    Target(#[from] crate::targets::TargetError),
    /// The trace could not be written.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// Sensor offsets asked of a target without a simulator.
    #[error(
        "--sim-offset needs a simulated target; {target} is not one (a served virtual exo needs --sim-control); nothing was sent"
    )]
    OffsetsNeedSimulator {
        /// The target.
        target: String,
    },
    /// The calibration failed.
    #[error(transparent)]
    Calibrate(#[from] CalibrateError),
}

/// The plant seed of a bench procedure against a simulated target.
pub const BENCH_SEED: u64 = 1;

/// A simulated plant's settings for a bench procedure: the device's pump, the subject as
/// calibrated, no tremor.
pub fn default_sim() -> SimSettings {
    SimSettings {
        pump: SimPump::Bd04a20l,
        seated_angle_rad: None,
        right_leg_delay_s: 0.0,
        right_seated_offset_rad: 0.0,
        tremor_rad: 0.0,
        identified: Vec::new(),
    }
}

/// Opens a bench procedure's target (a simulated one against `plant`) and its trace, named
/// `name` in the header.
pub fn open_bench(
    target: &TargetSpec,
    sim_control: Option<&TargetSpec>,
    plant: kneexo_plant_sim::Params,
    trace: &std::path::Path,
    name: &str,
) -> Result<(Box<dyn Transport>, TraceWriter), RunError> {
    let simulated =
        matches!(target, TargetSpec::Sim | TargetSpec::Avr { .. }) || sim_control.is_some();
    let mut transport: Box<dyn Transport> =
        match target {
            TargetSpec::Sim => Box::new(SimTarget::with_exo(VirtualExo::new(plant, BENCH_SEED)?)),
            TargetSpec::Avr { elf } => Box::new(SimTarget::with_exo(
                crate::targets::emulated_board(elf.as_deref(), plant, BENCH_SEED)?,
            )),
            TargetSpec::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud)?),
            TargetSpec::Tcp { addr } => Box::new(TcpTransport::connect(addr)?),
        };
    if let Some(spec) = sim_control {
        transport = Box::new(WithSimulator::new(transport, RemoteSimulator::open(spec)?));
    }
    if let Some(dir) = trace.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| TraceError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let firmware = transport.firmware();
    let header = Header {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        scenario: name.into(),
        scenario_file: String::new(),
        scenario_source: String::new(),
        target: transport.describe(),
        seed: BENCH_SEED,
        harness_version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: PROTOCOL_VERSION,
        schema_id: SCHEMA_ID,
        started_unix_s: (!simulated).then(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0)
        }),
        firmware_sha256: firmware.as_ref().map(|f| f.sha256.clone()),
        emulator: firmware.as_ref().map(|f| f.emulator.clone()),
        unlike_sim: firmware
            .as_ref()
            .map(|f| f.differences.clone())
            .unwrap_or_default(),
        identified: Vec::new(),
    };
    let writer = TraceWriter::create(trace, header)?;
    Ok((transport, writer))
}

/// Opens the target, runs the hello and [`calibrate`], traces everything.
pub fn run(options: &CalibrateOptions) -> Result<Calibrated, RunError> {
    let simulated = matches!(options.target, TargetSpec::Sim | TargetSpec::Avr { .. })
        || options.sim_control.is_some();
    if !simulated && !options.sim_offsets.is_empty() {
        return Err(RunError::OffsetsNeedSimulator {
            target: options.target.to_string(),
        });
    }
    let plant = plant_params(&plant_setup(&default_sim(), BENCH_SEED));
    let (mut transport, mut trace) = open_bench(
        &options.target,
        options.sim_control.as_ref(),
        plant,
        &options.trace,
        "calibrate",
    )?;
    let result = {
        let mut session = Session::new(transport.as_mut(), &mut trace, options.interrupt.clone());
        let mut subject: Box<dyn Subject> = if session.simulated() {
            Box::new(SimulatedSubject)
        } else if options.yes {
            Box::new(Operator::unattended())
        } else {
            Box::new(Operator::stdin())
        };
        inject_offsets(&mut session, &options.sim_offsets)
            .and_then(|()| session.handshake().map(|_| ()))
            .map_err(CalibrateError::from)
            .and_then(|()| calibrate(&mut session, subject.as_mut(), options.samples))
    };
    let reason = match &result {
        Ok(_) => "completed".to_string(),
        Err(CalibrateError::Session(SessionError::Interrupted)) => "interrupted".to_string(),
        Err(e) => format!("failed: {e}"),
    };
    trace.write(&Record::End {
        t: transport.now_s(),
        reason,
    })?;
    trace.flush()?;
    Ok(result?)
}

fn inject_offsets(
    session: &mut Session<'_>,
    offsets: &[(Sensor, i16)],
) -> Result<(), SessionError> {
    for &(sensor, offset_counts) in offsets {
        let reply = session.sim(SimCommand::InjectFault(PlantFault::SensorOffset {
            sensor,
            offset_counts,
        }))?;
        if let SimReply::Nack { reason, .. } = reply {
            return Err(SessionError::Transport(TransportError::Simulator(format!(
                "the simulator refused the sensor offset: {reason:?}"
            ))));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_rest() -> PoseReadings {
        PoseReadings {
            pressure_pa: f64::from(ATMOSPHERE_PA_F32),
            force_n: [0.0; 2],
            angle_rad: [0.0; 2],
        }
    }

    #[test]
    fn readings_at_the_nominal_zeros_keep_the_record() {
        let cal = SensorCalibration::DEFAULT;
        let n = CalibrationRecord::NOMINAL;
        // What a nominal device's telemetry shows at its zero readings.
        let vented = PoseReadings {
            pressure_pa: f64::from(cal.pressure_pa_from_adc(n.pressure_zero_adc)),
            force_n: [f64::from(cal.force_n_from_adc(n.force_zero_adc[0])); 2],
            angle_rad: [0.0; 2],
        };
        assert_eq!(zeros(&n, &vented, &at_rest()).unwrap(), n);
        // The atmosphere is 0.3 of a count below the nominal pressure zero: the same zero;
        // 0 N is half a count below the nominal force zero (511.5 of 512): either count.
        let r = zeros(&n, &at_rest(), &at_rest()).unwrap();
        assert_eq!(r.pressure_zero_adc, n.pressure_zero_adc);
        assert!(
            r.force_zero_adc.iter().all(|z| (511..=512).contains(z)),
            "{r:?}"
        );
    }

    #[test]
    fn offsets_move_the_zeros_by_their_counts() {
        let cal = SensorCalibration::DEFAULT;
        let n = CalibrationRecord::NOMINAL;
        let pa_per_count = f64::from(cal.pressure_pa_from_adc(1) - cal.pressure_pa_from_adc(0));
        let n_per_count = f64::from(cal.force_n_from_adc(1) - cal.force_n_from_adc(0));
        let count_rad = std::f64::consts::TAU / 4096.0;
        let vented = PoseReadings {
            pressure_pa: f64::from(cal.pressure_pa_from_adc(102)) + 6.0 * pa_per_count,
            force_n: [
                f64::from(cal.force_n_from_adc(512)) - 9.0 * n_per_count,
                f64::from(cal.force_n_from_adc(512)) + 3.0 * n_per_count,
            ],
            angle_rad: [0.0; 2],
        };
        let standing = PoseReadings {
            angle_rad: [40.0 * count_rad, -1030.0 * count_rad],
            ..at_rest()
        };
        let r = zeros(&n, &vented, &standing).unwrap();
        assert_eq!(r.pressure_zero_adc, 108);
        assert_eq!(r.force_zero_adc, [503, 515]);
        assert_eq!(r.angle_zero_counts, [1064, 4090]);
        // From a record already in force the same readings move it again.
        let again = zeros(&r, &vented, &standing).unwrap();
        assert_eq!(again.pressure_zero_adc, 114);
    }

    #[test]
    fn a_zero_beyond_the_devices_range_is_refused_naming_the_sensor() {
        let vented = PoseReadings {
            pressure_pa: f64::from(ATMOSPHERE_PA_F32) + 0.6e5,
            ..at_rest()
        };
        let e = zeros(&CalibrationRecord::NOMINAL, &vented, &at_rest()).unwrap_err();
        let text = e.to_string();
        assert!(
            text.starts_with("the pressure sensor reads 0.600 bar gauge vented and unloaded"),
            "{text}"
        );
    }
}

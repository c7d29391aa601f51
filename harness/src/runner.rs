//! One scenario file, start to verdict: load, open the target, run the session with a trace,
//! analyse, check. The CLI's `run` and `suite` and the end-to-end tests all go through
//! [`run_scenario`].
//!
//! On hardware (a target without a simulator's control channel) a person wears the exo: the
//! operator confirms before anything is sent, and a session stopped early (Ctrl-C, the stop
//! key, a movement not seen in time) still gives the figures of what was measured so far.

use std::path::{Path, PathBuf};

use kneexo_protocol::{PROTOCOL_VERSION, SCHEMA_ID};

use crate::analysis::{Analysis, Outcome};
use crate::live::{LiveItem, LiveTap};
use crate::operator::{Confirmation, Operator, Terminal};
use crate::scenario::{CueDriver, LoadError, Scenario};
use crate::session::{Interrupt, Recording, Session, SessionError};
use crate::targets::remote::{RemoteSimulator, TcpTransport, WithSimulator};
use crate::targets::sim::{PlantModel, SimTarget, scenario_plant};
use crate::targets::transport::{
    EmulatedFirmware, SerialTransport, TargetSpec, Transport, TransportError,
};
use crate::targets::{TargetError, emulated_board};
use crate::trace::{FORMAT, FORMAT_VERSION, Header, Record, TraceError, TraceWriter};

/// Errors that keep a scenario from running (exit code 2), as opposed to a failed
/// expectation (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario file is bad.
    #[error(transparent)]
    Scenario(#[from] LoadError),
    /// The target could not be opened.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The simulator could not be built.
    #[error("simulator: {0}")]
    Plant(#[from] kneexo_plant_sim::PlantError),
    /// The emulated board could not be started.
    #[error(transparent)]
    Target(#[from] TargetError),
    /// The trace could not be written.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// The scenario's line is slower than the emulated board's UART, which runs at its own
    /// fixed rate: the line cannot be emulated on that target.
    #[error(
        "{location}: [link] baud = {baud}: on --target avr the board's USART0 runs at {uart_baud} baud (its firmware's fixed rate), so a slower line cannot be emulated; run this scenario on --target sim"
    )]
    LineSlowerThanBoard {
        /// Where the scenario sets the baud rate.
        location: String,
        /// The scenario's line rate.
        baud: u32,
        /// The board's UART rate.
        uart_baud: u32,
    },
    /// The scenario needs a simulated plant and the target is not one: refused before the
    /// target is opened, so nothing is sent and no trace is written.
    #[error(
        "{location}: {action} needs the simulator; target {target} is not simulated (a served virtual exo needs --sim-control); nothing was sent"
    )]
    NeedsSimulator {
        /// Where the scenario asks for it.
        location: String,
        /// What it asks for, as the scenario says it.
        action: String,
        /// The target.
        target: String,
    },
    /// The scenario asks for cues on the clock, and on hardware a person follows them: they
    /// must wait for the device's state.
    #[error(
        "{location}: cues.driven_by = \"clock\" needs the simulated subject; on target {target} a person follows the cues, which wait for the device's state (leave driven_by out); nothing was sent"
    )]
    ClockOnHardware {
        /// Where the scenario says so.
        location: String,
        /// The target.
        target: String,
    },
    /// The operator did not confirm arming.
    #[error("{target}: the operator did not confirm; nothing was sent")]
    NotConfirmed {
        /// The target.
        target: String,
    },
    /// Nobody can confirm arming: stdin is not a terminal.
    #[error(
        "{target}: a person wears the exo and stdin is not a terminal, so nobody can confirm arming; on an unattended rig confirm in advance with --yes; nothing was sent"
    )]
    NoOneToConfirm {
        /// The target.
        target: String,
    },
    /// Ctrl-C or the stop key ended the session early; the device was made safe. The
    /// figures of what was measured up to then are in `partial` (its expectations are not
    /// checked), its trace kept.
    #[error("{}: {how} at {:.1} s of the timeline; the device was made safe; partial trace: {}", partial.scenario.name, partial.recording.end_s - partial.recording.start_s, partial.trace.display())]
    Interrupted {
        /// Ctrl-C or the stop key.
        how: String,
        /// What was measured.
        partial: Box<RunResult>,
    },
    /// The session failed.
    #[error("{scenario}: {source}")]
    Session {
        /// Scenario name.
        scenario: String,
        /// Why.
        source: SessionError,
    },
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where.
    pub target: TargetSpec,
    /// The trace file; `None`: [`default_trace_path`].
    pub trace: Option<PathBuf>,
    /// Ctrl-C.
    pub interrupt: Interrupt,
}

/// How a session ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Ending {
    /// The whole script ran.
    Completed,
    /// A movement the cues expected was not seen in time: the session was stopped safely,
    /// and the expectations were not checked.
    NotDetected(String),
    /// Ctrl-C or the stop key: the expectations were not checked.
    Interrupted(String),
}

/// Label of the verdict of a session stopped for a movement not seen.
pub const NOT_DETECTED: &str = "stopped: expected movement not detected";

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// The scenario.
    pub scenario: Scenario,
    /// The target's name.
    pub target: String,
    /// What the session saw.
    pub recording: Recording,
    /// Figures.
    pub analysis: Analysis,
    /// Verdicts.
    pub outcomes: Vec<Outcome>,
    /// The trace written.
    pub trace: PathBuf,
    /// The firmware under test, when it ran in an emulator.
    pub firmware: Option<EmulatedFirmware>,
    /// Wall time each expectation's check took, in [`RunResult::outcomes`] order.
    pub check_durations: Vec<std::time::Duration>,
    /// How the session ended.
    pub ending: Ending,
}

impl RunResult {
    /// Whether the session ran to its end and every expectation held.
    pub fn passed(&self) -> bool {
        self.ending == Ending::Completed && self.outcomes.iter().all(|o| o.passed)
    }
}

/// `kneexo-traces/NAME.sim.jsonl` for the simulator, `NAME.avr.jsonl` for the emulated
/// board (both replay bit for bit), `kneexo-traces/NAME.UNIXTIME.jsonl` otherwise (a bench
/// run must not overwrite the previous one).
pub fn default_trace_path(scenario: &Scenario, target: &TargetSpec) -> PathBuf {
    let stem: String = scenario
        .name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from(format!(
        "kneexo-traces/{stem}.{}.jsonl",
        trace_suffix(target)
    ))
}

/// What a trace's name carries before `.jsonl` after the scenario's: `sim`, `avr`, or the
/// Unix time of the run on hardware and served targets.
pub fn trace_suffix(target: &TargetSpec) -> String {
    match target {
        TargetSpec::Sim => "sim".into(),
        TargetSpec::Avr { .. } => "avr".into(),
        _ => unix_now().to_string(),
    }
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Runs one scenario file.
pub fn run_scenario(path: &Path, options: &RunOptions) -> Result<RunResult, RunError> {
    run_scenario_with(path, options, None)
}

/// Runs one scenario file against a served virtual exo: the target's device link, and the
/// simulator's control channel at `sim_control` (`serial:PATH` or `tcp:ADDR:PORT`) for the
/// scenario's cues and fault injections. `None`: as [`run_scenario`].
pub fn run_scenario_with(
    path: &Path,
    options: &RunOptions,
    sim_control: Option<&TargetSpec>,
) -> Result<RunResult, RunError> {
    run_scenario_operated(path, options, sim_control, None, &mut Terminal::new(false))
}

/// As [`run_scenario_with`], with `operator` at the bench (on hardware it confirms arming
/// before the target is opened, sees the cues and may stop the session) and the session
/// handed to a live view as it goes, when there is one: its header when it begins,
/// everything the session sees, and the verdicts at the end.
pub fn run_scenario_operated(
    path: &Path,
    options: &RunOptions,
    sim_control: Option<&TargetSpec>,
    live: Option<&LiveTap>,
    operator: &mut dyn Operator,
) -> Result<RunResult, RunError> {
    let scenario = Scenario::load(path, kneexo_firmware::DEFAULT_CONFIG)?;
    let source = std::fs::read_to_string(path).unwrap_or_default();
    if let (TargetSpec::Avr { .. }, Some(link)) = (&options.target, &scenario.link) {
        // The board's nominal rate; its USART really runs 2.1 % faster (ACTUAL_BAUD), within
        // what an 8N1 receiver takes, as every Arduino at 115 200 baud does.
        let uart_baud = kneexo_mega2560_map::BAUD;
        if link.setup.baud != 0 && link.setup.baud < uart_baud {
            return Err(RunError::LineSlowerThanBoard {
                location: link.location.to_string(),
                baud: link.setup.baud,
                uart_baud,
            });
        }
    }
    // Everything the target cannot do is refused before it is opened: on hardware not one
    // byte goes out for a scenario that cannot run there.
    let simulated = matches!(options.target, TargetSpec::Sim | TargetSpec::Avr { .. });
    if !simulated
        && sim_control.is_none()
        && let Some((location, action)) = scenario.needs_simulator()
    {
        return Err(RunError::NeedsSimulator {
            location: location.to_string(),
            action,
            target: options.target.to_string(),
        });
    }
    let person = !simulated && sim_control.is_none();
    if person {
        if let (Some(CueDriver::Clock), Some(location)) =
            (scenario.cues.driven_by, &scenario.cues.location)
        {
            return Err(RunError::ClockOnHardware {
                location: location.to_string(),
                target: options.target.to_string(),
            });
        }
        let question = format!(
            "{}: arm the exo for `{}` ({:?} mode, {} movements, at least {:.0} s) with the person in it ready and seated?",
            options.target,
            scenario.name,
            scenario.mode,
            scenario.motion.len(),
            scenario.motion_end_s()
        );
        match operator.confirm(&question) {
            Confirmation::Yes => {}
            Confirmation::No => {
                return Err(RunError::NotConfirmed {
                    target: options.target.to_string(),
                });
            }
            Confirmation::NoOneToAsk => {
                return Err(RunError::NoOneToConfirm {
                    target: options.target.to_string(),
                });
            }
        }
    }
    let mut transport: Box<dyn Transport> = match &options.target {
        TargetSpec::Sim => Box::new(SimTarget::new(&scenario.sim, scenario.seed)?),
        TargetSpec::Avr { elf } => Box::new(SimTarget::with_exo(emulated_board(
            elf.as_deref(),
            scenario_plant(&scenario.sim, scenario.seed),
            scenario.seed,
        )?)),
        TargetSpec::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud)?),
        TargetSpec::Tcp { addr } => Box::new(TcpTransport::connect(addr)?),
    };
    if let Some(spec) = sim_control {
        transport = Box::new(WithSimulator::new(transport, RemoteSimulator::open(spec)?));
    }
    let trace_path = options
        .trace
        .clone()
        .unwrap_or_else(|| default_trace_path(&scenario, &options.target));
    if let Some(dir) = trace_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| TraceError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let firmware = transport.firmware();
    let header = Header {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        scenario: scenario.name.clone(),
        scenario_file: path.display().to_string(),
        scenario_source: source,
        target: transport.describe(),
        seed: scenario.seed,
        harness_version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: PROTOCOL_VERSION,
        schema_id: SCHEMA_ID,
        started_unix_s: (!simulated).then(unix_now),
        firmware_sha256: firmware.as_ref().map(|f| f.sha256.clone()),
        emulator: firmware.as_ref().map(|f| f.emulator.clone()),
        unlike_sim: firmware
            .as_ref()
            .map(|f| f.differences.clone())
            .unwrap_or_default(),
        identified: scenario.sim.identified.clone(),
    };
    if let Some(tap) = live {
        tap.send(LiveItem::Begin(Box::new(header.clone())));
    }
    let mut trace = TraceWriter::create(&trace_path, header)?;
    tracing::debug!(
        scenario = %scenario.name,
        target = %options.target,
        trace = %trace_path.display(),
        "session starts"
    );
    let (recording, result) = {
        let mut session = Session::new(transport.as_mut(), &mut trace, options.interrupt.clone());
        session.set_live(live.cloned());
        if person {
            session.set_operator(operator);
        }
        let result = session.run(&scenario);
        (session.recording.clone(), result)
    };
    let end_t = transport.now_s();
    let ending = match result {
        Ok(()) => Ending::Completed,
        Err(SessionError::MovementNotSeen(what)) => Ending::NotDetected(what),
        Err(SessionError::Interrupted) => Ending::Interrupted("interrupted (Ctrl-C)".into()),
        Err(SessionError::Stopped) => Ending::Interrupted("stopped by the operator".into()),
        Err(source) => {
            trace.write(&Record::End {
                t: end_t,
                reason: format!("failed: {source}"),
            })?;
            return Err(RunError::Session {
                scenario: scenario.name.clone(),
                source,
            });
        }
    };
    let model = PlantModel::new(scenario_plant(&scenario.sim, scenario.seed))?;
    let analysis = Analysis::of(&recording, &model);
    let (outcomes, check_durations): (Vec<Outcome>, Vec<_>) = match &ending {
        Ending::Completed => analysis
            .timed_verdicts(&scenario, &recording, &model)
            .into_iter()
            .unzip(),
        Ending::NotDetected(what) => (
            vec![Outcome {
                label: NOT_DETECTED.into(),
                location: scenario
                    .cues
                    .location
                    .as_ref()
                    .map_or_else(|| path.display().to_string(), ToString::to_string),
                passed: false,
                detail: what.clone(),
            }],
            vec![std::time::Duration::ZERO],
        ),
        Ending::Interrupted(_) => (Vec::new(), Vec::new()),
    };
    for o in &outcomes {
        if let Some(tap) = live {
            tap.send(LiveItem::Verdict {
                label: o.label.clone(),
                location: o.location.clone(),
                passed: o.passed,
                detail: o.detail.clone(),
            });
        }
        trace.write(&Record::Verdict {
            label: o.label.clone(),
            location: o.location.clone(),
            passed: o.passed,
            detail: o.detail.clone(),
        })?;
    }
    trace.write(&Record::End {
        t: end_t,
        reason: match &ending {
            Ending::Completed => "completed".into(),
            Ending::NotDetected(what) => format!("{NOT_DETECTED}: {what}"),
            Ending::Interrupted(how) => how.clone(),
        },
    })?;
    trace.flush()?;
    let result = RunResult {
        scenario,
        target: transport.describe(),
        recording,
        analysis,
        outcomes,
        trace: trace_path,
        firmware,
        check_durations,
        ending: ending.clone(),
    };
    match ending {
        Ending::Interrupted(how) => Err(RunError::Interrupted {
            how,
            partial: Box::new(result),
        }),
        _ => Ok(result),
    }
}

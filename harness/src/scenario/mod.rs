//! Scenarios: one scripted sit-stand session, as a TOML file (reference: `docs/SCENARIOS.md`).
//!
//! Loading is two steps, as ripgrep does with its flags: [`raw`] mirrors the file and rejects
//! unknown keys and wrong types, then [`resolve`] checks values and turns them into the
//! [`Scenario`] that runs: SI units, absolute pressure, a timeline of movement cues with start
//! times, timed actions and expectations. Every error names `file:line:col` and what was
//! expected there.

mod raw;

use std::fmt;
use std::ops::Range;
use std::path::Path;

use crate::identify::result::Identified;
use kneexo_protocol::sim::{Chamber, LinkSetup, Motion, PlantFault, SimPump};
use kneexo_protocol::types::{Fault, Mode, Phase, Sensor, Valve, ValvePosition};
use kneexo_protocol::{Config, NackReason, units};
use toml::Spanned;

/// A position in a scenario file, 1-based.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file as the user named it.
    pub file: String,
    /// Line, from 1.
    pub line: usize,
    /// Column (characters), from 1.
    pub col: usize,
}

impl Location {
    /// The line and column of byte `offset` of `text`, the contents of `file`.
    pub fn in_text(text: &str, file: &str, offset: usize) -> Location {
        let offset = offset.min(text.len());
        let before = &text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
        let col = text[line_start..offset].chars().count() + 1;
        Location {
            file: file.to_string(),
            line,
            col,
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file, self.line, self.col)
    }
}

/// A scenario file that cannot be used, and where.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{location}: {message}")]
pub struct ScenarioError {
    /// Where.
    pub location: Location,
    /// What is wrong and what was expected.
    pub message: String,
}

/// Every problem of a scenario file, in file order (at least one). A file that is not
/// valid TOML or has a key the format does not know stops at that first problem; past
/// that, each section, movement, action and expectation is checked on its own, so one
/// reading reports them all.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioErrors(pub Vec<ScenarioError>);

impl ScenarioErrors {
    /// The first problem in file order.
    pub fn first(&self) -> &ScenarioError {
        &self.0[0]
    }
}

impl fmt::Display for ScenarioErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("\n")?;
            }
            write!(f, "{e}")?;
        }
        if self.0.len() > 1 {
            write!(f, "\n({} problems)", self.0.len())?;
        }
        Ok(())
    }
}

impl std::error::Error for ScenarioErrors {}

impl From<ScenarioError> for ScenarioErrors {
    fn from(e: ScenarioError) -> ScenarioErrors {
        ScenarioErrors(vec![e])
    }
}

/// Errors of [`Scenario::load`].
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("{path}: cannot read the scenario: {source}")]
    Io {
        /// The path.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid scenario.
    #[error(transparent)]
    Invalid(#[from] ScenarioErrors),
}

/// Settings that only the simulated plant uses; a hardware run ignores them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SimSettings {
    /// Pump model (paper, Fig. 4).
    pub pump: SimPump,
    /// Seated knee angle of the simulated subject, rad; `None`: the calibration's.
    pub seated_angle_rad: Option<f64>,
    /// The right leg starts each movement this much later, s.
    pub right_leg_delay_s: f64,
    /// The right knee's seated angle minus the left's, rad.
    pub right_seated_offset_rad: f64,
    /// Standard deviation of the subject's knee-angle tremor, rad.
    pub tremor_rad: f64,
    /// Identification results (`[sim] identified`, read when the scenario is): their values
    /// replace the plant's, with provenance "Measured", for the simulated plant and for the
    /// model the checks use on every target.
    pub identified: Vec<Identified>,
}

/// A scenario's `[link]` section: the virtual serial link's impairments.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LinkImpairments {
    /// As the simulator channel carries them.
    pub setup: LinkSetup,
    /// Where the file states them.
    #[serde(skip)]
    pub location: Location,
}

/// What drives the cues of the motion script.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CueDriver {
    /// Each movement at its scripted time (the simulated subject follows it).
    Clock,
    /// Each movement when the device's state allows it and the previous one was seen done.
    Device,
}

/// A scenario's `[cues]` section: what the cues wait for on the device, and how long.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CueSettings {
    /// What drives the cues; `None`: the target's default (the device on hardware, the
    /// clock on a simulated target).
    pub driven_by: Option<CueDriver>,
    /// Past a movement's scripted end, how long the harness waits for its posture before it
    /// warns, s.
    pub movement_warn_s: f64,
    /// Past a movement's scripted end, how long before it stops the session safely, s.
    pub movement_stop_s: f64,
    /// Past the scripted time of a rise, how long it waits for both legs to be charged before
    /// it warns, s.
    pub charge_warn_s: f64,
    /// … and before it stops the session safely, s.
    pub charge_stop_s: f64,
    /// Where the file sets `driven_by`.
    #[serde(skip)]
    pub location: Option<Location>,
}

impl Default for CueSettings {
    fn default() -> CueSettings {
        CueSettings {
            driven_by: None,
            movement_warn_s: DEFAULT_MOVEMENT_WARN_S,
            movement_stop_s: DEFAULT_MOVEMENT_STOP_S,
            charge_warn_s: DEFAULT_CHARGE_WARN_S,
            charge_stop_s: DEFAULT_CHARGE_STOP_S,
            location: None,
        }
    }
}

/// Default of `[cues] movement_warn_s`, s.
pub const DEFAULT_MOVEMENT_WARN_S: f64 = 2.0;
/// Default of `[cues] movement_stop_s`, s.
pub const DEFAULT_MOVEMENT_STOP_S: f64 = 6.0;
/// Default of `[cues] charge_warn_s`, s.
pub const DEFAULT_CHARGE_WARN_S: f64 = 30.0;
/// Default of `[cues] charge_stop_s`, s.
pub const DEFAULT_CHARGE_STOP_S: f64 = 60.0;

/// One movement of the subject, at its place in the timeline.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Movement {
    /// Start, s from the session's start.
    pub start_s: f64,
    /// What.
    pub motion: Motion,
    /// How long, s.
    pub duration_s: f64,
}

/// Something the harness does at a time.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Action {
    /// Injects a fault into the simulated plant (simulator only).
    InjectFault(PlantFault),
    /// Removes every injected plant fault (simulator only).
    ClearPlantFaults,
    /// The host sends nothing (no heartbeat either) for this long, s.
    SilenceHost {
        /// Duration, s.
        duration_s: f64,
    },
    /// Emergency stop.
    EmergencyStop,
    /// Clears latched faults.
    ClearFault,
    /// Disarms.
    Disarm,
    /// Arms.
    Arm,
    /// Cuts the virtual serial link both ways for this long, s (simulator only).
    CutLink {
        /// Duration, s.
        duration_s: f64,
    },
    /// Sends a new pressure setpoint (absolute Pa), the rest of the configuration unchanged;
    /// the harness disarms before and re-arms after.
    SetSetpoint {
        /// Absolute Pa; may be beyond the ceiling on purpose.
        setpoint_pa: u32,
    },
}

impl Action {
    /// Whether only a simulated plant can carry this out.
    pub fn simulator_only(&self) -> bool {
        matches!(
            self,
            Action::InjectFault(_) | Action::ClearPlantFaults | Action::CutLink { .. }
        )
    }
}

/// An [`Action`] with its time and place in the file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TimedAction {
    /// When, s from the session's start.
    pub at_s: f64,
    /// What.
    pub action: Action,
    /// The action as the file names it (`do = "pump_weak"`), for messages.
    #[serde(skip)]
    pub said: String,
    /// Where the file says so.
    #[serde(skip)]
    pub location: Location,
}

/// Which legs an expectation looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LegSelection {
    /// Left.
    Left,
    /// Right.
    Right,
    /// Each leg on its own.
    Both,
}

/// A named instant of a repetition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Point {
    /// End of pumping: the setpoint was reached (② → ③).
    Charged,
    /// The rise was detected and the torque phase began (③ → ④).
    RiseStart,
    /// Standing was detected (④ → ⑤).
    Standing,
    /// The largest torque of the quasi-passive phase (⑤ → ⑥).
    SitPeak,
    /// The air return ended (⑥ → ⑦).
    AfterReturn,
}

/// What an expectation checks.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Check {
    /// Every repetition takes this phase sequence on the selected legs.
    PhaseSequence {
        /// Legs.
        legs: LegSelection,
        /// Phases from the rise on, in order.
        sequence: Vec<Phase>,
        /// How many repetitions must be seen; default: the stand-ups in the motion script.
        repetitions: Option<u32>,
    },
    /// Manifold pressure at a named point.
    PressureAt {
        /// Point.
        point: Point,
        /// Repetition (from 1); `None`: every repetition.
        repetition: Option<u32>,
        /// Expected absolute pressure, Pa.
        pa: f64,
        /// Tolerance, Pa.
        tolerance_pa: f64,
    },
    /// Manifold pressure stays inside a band over a window.
    PressureWindow {
        /// Window start, s.
        from_s: f64,
        /// Window end, s.
        to_s: f64,
        /// Lowest absolute pressure, Pa.
        min_pa: f64,
        /// Highest absolute pressure, Pa.
        max_pa: f64,
    },
    /// Joint torque at a named point.
    TorqueAt {
        /// Point.
        point: Point,
        /// Legs.
        legs: LegSelection,
        /// Repetition (from 1); `None`: every repetition.
        repetition: Option<u32>,
        /// Expected torque, N·m.
        nm: f64,
        /// Tolerance, N·m.
        tolerance_nm: f64,
    },
    /// How long a pumping interval takes.
    RefillTime {
        /// Repetition (from 1) whose top-up is meant; `None`: every top-up after the first
        /// charge; 0: the first charge.
        repetition: Option<u32>,
        /// Expected duration, s.
        s: f64,
        /// Tolerance, s.
        tolerance_s: f64,
    },
    /// Total pump-on time of the session stays under a bound.
    PumpOnTime {
        /// Bound, s.
        max_s: f64,
    },
    /// Every repetition's air return raises the PAM pressure by at least this much.
    AirRecovered {
        /// Least rise, Pa.
        min_pa: f64,
    },
    /// No frame lost or rejected in either direction.
    NoLinkErrors,
    /// The link's damage is seen and counted on both sides, within bounds: frames the host's
    /// decoder rejected, device frames lost (gaps in `seq`), host frames the device rejected.
    LinkDamage {
        /// Rejected by the host, least and most.
        rejected: (u32, u32),
        /// Lost, least and most.
        lost: (u32, u32),
        /// Rejected by the device, least and most.
        device_rejected: (u32, u32),
    },
    /// The fault is raised, and the device in its safe state, within a time of a moment of
    /// the timeline (by default the session's first action).
    FaultRaised {
        /// Which fault.
        fault: Fault,
        /// Deadline after that moment, s.
        within_s: f64,
        /// The moment, s from the timeline's start; `None`: the first action.
        after_s: Option<f64>,
    },
    /// No fault is raised at all.
    NoFault,
    /// A command of an action is refused with this reason.
    Nack {
        /// The reason.
        reason: NackReason,
    },
    /// Measured pressure and torque stay within a band around the plant model's prediction
    /// from the recorded knee angles and valve states.
    ModelConformance {
        /// Pressure band, Pa.
        pressure_band_pa: f64,
        /// Torque band, N·m.
        torque_band_nm: f64,
    },
}

/// An expectation with its label and place in the file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Expectation {
    /// Readable name (the file's `label`, or one made from the kind).
    pub label: String,
    /// The check.
    pub check: Check,
    /// Where the file states it.
    #[serde(skip)]
    pub location: Location,
}

/// A scenario, resolved and checked: what the harness runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Simulator seed.
    pub seed: u64,
    /// Device mode.
    pub mode: Mode,
    /// Device configuration, sent before arming.
    pub config: Config,
    /// Simulator-only settings.
    pub sim: SimSettings,
    /// Impairments of the virtual serial link (simulator only); `None`: the target's own.
    pub link: Option<LinkImpairments>,
    /// What the cues wait for.
    pub cues: CueSettings,
    /// The subject's movements, in time order, back to back.
    pub motion: Vec<Movement>,
    /// Timed actions, in time order.
    pub actions: Vec<TimedAction>,
    /// Expectations.
    pub expectations: Vec<Expectation>,
}

impl Scenario {
    /// Reads and resolves a scenario file against the device's default configuration.
    pub fn load(path: &Path, defaults: Config) -> Result<Scenario, LoadError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
            path: name.clone(),
            source,
        })?;
        Ok(Scenario::parse(&text, &name, defaults)?)
    }

    /// Resolves scenario text; `file` names it in errors.
    pub fn parse(text: &str, file: &str, defaults: Config) -> Result<Scenario, ScenarioErrors> {
        Scenario::parse_in(
            Resolver {
                text,
                file,
                recorded: None,
            },
            defaults,
        )
    }

    /// Resolves a trace's scenario text with the identification results the trace recorded
    /// (the files its `[sim] identified` names may be gone or changed since).
    pub fn parse_recorded(
        text: &str,
        file: &str,
        defaults: Config,
        identified: &[Identified],
    ) -> Result<Scenario, ScenarioErrors> {
        Scenario::parse_in(
            Resolver {
                text,
                file,
                recorded: Some(identified),
            },
            defaults,
        )
    }

    fn parse_in(r: Resolver<'_>, defaults: Config) -> Result<Scenario, ScenarioErrors> {
        let text = r.text;
        let raw: raw::File = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            ScenarioErrors::from(r.error(span, e.message().trim_end().to_string()))
        })?;
        r.resolve(raw, defaults)
    }

    /// End of the motion script, s.
    pub fn motion_end_s(&self) -> f64 {
        self.motion
            .last()
            .map(|m| m.start_s + m.duration_s)
            .unwrap_or(0.0)
    }

    /// Number of stand-ups in the motion script: the repetitions.
    pub fn repetitions(&self) -> u32 {
        self.motion
            .iter()
            .filter(|m| m.motion == Motion::StandUp)
            .count() as u32
    }

    /// Whether any action needs a simulated plant.
    pub fn needs_simulator(&self) -> Option<(&Location, String)> {
        if let Some(link) = &self.link {
            return Some((&link.location, "[link] impairments".to_string()));
        }
        self.actions
            .iter()
            .find(|a| a.action.simulator_only())
            .map(|a| (&a.location, format!("`{}`", a.said)))
    }
}

/// The value of one part, or its problem noted in `problems`.
fn keep<T>(problems: &mut Vec<ScenarioError>, r: Result<T, ScenarioError>) -> Option<T> {
    r.map_err(|e| problems.push(e)).ok()
}

struct Resolver<'a> {
    text: &'a str,
    file: &'a str,
    /// The identification results a trace recorded, taken instead of reading the files.
    recorded: Option<&'a [Identified]>,
}

use crate::targets::line::{MAX_BAUD, MAX_DELAY_MS, MAX_LINK_RATE, MIN_BAUD};

/// Deepest nesting of repeat blocks.
const MAX_REPEAT_DEPTH: usize = 4;
/// Longest session a scenario may script, s (a day).
const MAX_SESSION_S: f64 = 86_400.0;

impl Resolver<'_> {
    fn location(&self, offset: usize) -> Location {
        Location::in_text(self.text, self.file, offset)
    }

    fn error(&self, span: Range<usize>, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            location: self.location(span.start),
            message: message.into(),
        }
    }

    /// Resolves each part on its own and gathers every part's problem, in file order.
    fn resolve(&self, raw: raw::File, defaults: Config) -> Result<Scenario, ScenarioErrors> {
        let mut problems = Vec::new();
        let p = &mut problems;
        let name = raw.scenario.name.get_ref().trim().to_string();
        if name.is_empty() {
            keep(
                p,
                Err::<(), _>(
                    self.error(raw.scenario.name.span(), "scenario.name must not be empty"),
                ),
            );
        }
        let device = keep(p, self.device(&raw.device, defaults));
        let sim = keep(p, self.sim(&raw.sim));
        let link = raw
            .link
            .as_ref()
            .map(|l| keep(p, self.link(l, raw.scenario.seed)));
        let cues = match &raw.cues {
            Some(c) => keep(p, self.cues(c)),
            None => Some(CueSettings::default()),
        };
        let mut motion = Vec::new();
        let mut t = 0.0;
        for item in &raw.motion {
            keep(p, self.motion_item(item, &mut t, &mut motion, 0));
        }
        let mut actions: Vec<_> = raw
            .action
            .iter()
            .filter_map(|a| keep(p, self.action(a)))
            .collect();
        actions.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let expectations: Vec<_> = raw
            .expect
            .iter()
            .filter_map(|e| keep(p, self.expect(e)))
            .collect();
        let (Some((mode, config)), Some(sim), Some(cues), true) =
            (device, sim, cues, problems.is_empty())
        else {
            problems.sort_by_key(|e| (e.location.line, e.location.col));
            return Err(ScenarioErrors(problems));
        };
        let link = link.flatten();
        Ok(Scenario {
            name,
            description: raw.scenario.description,
            seed: raw.scenario.seed,
            mode,
            config,
            sim,
            link,
            cues,
            motion,
            actions,
            expectations,
        })
    }

    fn cues(&self, c: &Spanned<raw::Cues>) -> Result<CueSettings, ScenarioError> {
        let r = c.get_ref();
        let mut out = CueSettings::default();
        if let Some(d) = &r.driven_by {
            out.driven_by = Some(match d.get_ref().as_str() {
                "clock" => CueDriver::Clock,
                "device" => CueDriver::Device,
                other => {
                    return Err(self.error(
                        d.span(),
                        format!("unknown cues.driven_by `{other}`, expected `clock` or `device`"),
                    ));
                }
            });
            out.location = Some(self.location(d.span().start));
        }
        let bound = |v: &Option<Spanned<f64>>, key: &str, default: f64| match v {
            None => Ok(default),
            Some(v) => self.finite_in(v, 0.1, 3_600.0, key, "seconds"),
        };
        out.movement_warn_s = bound(
            &r.movement_warn_s,
            "cues.movement_warn_s",
            out.movement_warn_s,
        )?;
        out.movement_stop_s = bound(
            &r.movement_stop_s,
            "cues.movement_stop_s",
            out.movement_stop_s,
        )?;
        out.charge_warn_s = bound(&r.charge_warn_s, "cues.charge_warn_s", out.charge_warn_s)?;
        out.charge_stop_s = bound(&r.charge_stop_s, "cues.charge_stop_s", out.charge_stop_s)?;
        for (warn, stop, key) in [
            (out.movement_warn_s, out.movement_stop_s, "movement"),
            (out.charge_warn_s, out.charge_stop_s, "charge"),
        ] {
            if warn > stop {
                return Err(self.error(
                    c.span(),
                    format!("cues.{key}_warn_s ({warn} s) must not be above cues.{key}_stop_s ({stop} s)"),
                ));
            }
        }
        Ok(out)
    }

    fn link(&self, l: &Spanned<raw::Link>, seed: u64) -> Result<LinkImpairments, ScenarioError> {
        let r = l.get_ref();
        let baud = match &r.baud {
            None => crate::targets::transport::DEFAULT_BAUD,
            Some(b) => {
                let v = *b.get_ref();
                if v != 0 && !(MIN_BAUD..=MAX_BAUD).contains(&v) {
                    return Err(self.error(
                        b.span(),
                        format!(
                            "link.baud must be 0 (unlimited) or {MIN_BAUD} … {MAX_BAUD}, got {v}"
                        ),
                    ));
                }
                v
            }
        };
        let rate = |v: &Option<Spanned<f64>>, key: &str| -> Result<f64, ScenarioError> {
            match v {
                None => Ok(0.0),
                Some(v) => self.finite_in(v, 0.0, MAX_LINK_RATE, key, "(a probability)"),
            }
        };
        let delay_s = match &r.delay_ms {
            None => 0.0,
            Some(v) => {
                self.finite_in(v, 0.0, MAX_DELAY_MS, "link.delay_ms", "milliseconds")? * 1e-3
            }
        };
        let impairments = crate::targets::line::Impairments {
            baud: (baud > 0).then_some(baud),
            flip_rate: rate(&r.flip_rate, "link.flip_rate")?,
            drop_rate: rate(&r.drop_rate, "link.drop_rate")?,
            dup_rate: rate(&r.dup_rate, "link.dup_rate")?,
            delay_s,
        };
        let seed = r.seed.as_ref().map_or(seed, |s| *s.get_ref());
        Ok(LinkImpairments {
            setup: impairments.to_setup(seed),
            location: self.location(l.span().start),
        })
    }

    fn device(&self, d: &raw::Device, defaults: Config) -> Result<(Mode, Config), ScenarioError> {
        let mode = match &d.mode {
            None => Mode::Assisted,
            Some(m) => match m.get_ref().as_str() {
                "assisted" => Mode::Assisted,
                "unassisted" => Mode::Unassisted,
                "bench" => Mode::Bench,
                other => {
                    return Err(self.error(
                        m.span(),
                        format!("unknown device.mode `{other}`, expected `assisted`, `unassisted` or `bench`"),
                    ));
                }
            },
        };
        let mut c = defaults;
        if let Some(v) = &d.setpoint_bar_gauge {
            let bar = self.finite_in(v, 0.1, 20.0, "device.setpoint_bar_gauge", "bar gauge")?;
            c.pressure_setpoint_pa = units::wire_pa_from_bar_gauge(bar);
        }
        if let Some(v) = &d.hysteresis_bar {
            let bar = self.finite_in(v, 0.0, 5.0, "device.hysteresis_bar", "bar")?;
            c.pressure_hysteresis_pa = (bar * units::PA_PER_BAR).round() as u32;
        }
        if let Some(v) = &d.heartbeat_timeout_ms {
            c.heartbeat_timeout_ms = self.u16_of(v, "device.heartbeat_timeout_ms")?;
        }
        if let Some(v) = &d.telemetry_period_ms {
            c.telemetry_period_ms = self.u16_of(v, "device.telemetry_period_ms")?;
        }
        let t = &d.thresholds;
        let th = &mut c.thresholds;
        if let Some(v) = &t.seated_angle_deg {
            th.seated_angle_mrad =
                self.mrad(v, -30.0, 180.0, "device.thresholds.seated_angle_deg")?;
        }
        if let Some(v) = &t.standing_angle_deg {
            th.standing_angle_mrad =
                self.mrad(v, -30.0, 180.0, "device.thresholds.standing_angle_deg")?;
        }
        if let Some(v) = &t.rise_velocity_deg_s {
            th.rise_velocity_mrad_s =
                self.mrad(v, 0.0, 1000.0, "device.thresholds.rise_velocity_deg_s")?;
        }
        if let Some(v) = &t.dwell_ms {
            th.dwell_ms = self.u16_of(v, "device.thresholds.dwell_ms")?;
        }
        if let Some(v) = &t.air_return_ms {
            th.air_return_ms = self.u16_of(v, "device.thresholds.air_return_ms")?;
        }
        if let Some(v) = &t.velocity_filter_ms {
            th.velocity_filter_ms = self.u16_of(v, "device.thresholds.velocity_filter_ms")?;
        }
        Ok((mode, c))
    }

    /// `[sim] identified`: each file read relative to the scenario's folder, at most one of
    /// each kind.
    fn identified(&self, s: &raw::Sim) -> Result<Vec<Identified>, ScenarioError> {
        if let Some(recorded) = self.recorded {
            return Ok(recorded.to_vec());
        }
        let mut out: Vec<Identified> = Vec::new();
        let folder = Path::new(self.file).parent().unwrap_or(Path::new(""));
        for entry in s.identified.iter().flatten() {
            let path = folder.join(entry.get_ref());
            let shown = path.display().to_string();
            let text = std::fs::read_to_string(&path).map_err(|e| {
                self.error(
                    entry.span(),
                    format!(
                        "sim.identified `{}`: cannot read {shown}: {e}",
                        entry.get_ref()
                    ),
                )
            })?;
            let identified = Identified::parse(&text, &shown)?;
            if let Some(before) = out
                .iter()
                .find(|o| o.values.kind() == identified.values.kind())
            {
                return Err(self.error(
                    entry.span(),
                    format!(
                        "sim.identified `{}`: a second {} result (the first is {})",
                        entry.get_ref(),
                        identified.values.kind(),
                        before.file
                    ),
                ));
            }
            out.push(identified);
        }
        Ok(out)
    }

    fn sim(&self, s: &raw::Sim) -> Result<SimSettings, ScenarioError> {
        let pump = match &s.pump {
            None => SimPump::Bd04a20l,
            Some(p) => match p.get_ref().as_str() {
                "BD-04A-20L" => SimPump::Bd04a20l,
                "BD-07A-35L" => SimPump::Bd07a35l,
                other => {
                    return Err(self.error(
                        p.span(),
                        format!(
                            "unknown sim.pump `{other}`, expected `BD-04A-20L` or `BD-07A-35L`"
                        ),
                    ));
                }
            },
        };
        let seated = match &s.seated_angle_deg {
            Some(v) => Some(units::rad_from_deg(self.finite_in(
                v,
                60.0,
                107.0,
                "sim.seated_angle_deg",
                "degrees",
            )?)),
            None => None,
        };
        let delay = match &s.right_leg_delay_s {
            Some(v) => self.finite_in(v, 0.0, 2.0, "sim.right_leg_delay_s", "seconds")?,
            None => 0.0,
        };
        let offset = match &s.right_seated_offset_deg {
            Some(v) => self.finite_in(v, -15.0, 15.0, "sim.right_seated_offset_deg", "degrees")?,
            None => 0.0,
        };
        let tremor = match &s.tremor_deg {
            Some(v) => self.finite_in(v, 0.0, 5.0, "sim.tremor_deg", "degrees")?,
            None => 0.0,
        };
        Ok(SimSettings {
            pump,
            seated_angle_rad: seated,
            right_leg_delay_s: delay,
            right_seated_offset_rad: units::rad_from_deg(offset),
            tremor_rad: units::rad_from_deg(tremor),
            identified: self.identified(s)?,
        })
    }

    fn motion_item(
        &self,
        item: &Spanned<raw::MotionItem>,
        t: &mut f64,
        out: &mut Vec<Movement>,
        depth: usize,
    ) -> Result<(), ScenarioError> {
        let m = item.get_ref();
        let singles = [
            (&m.sit_s, Motion::Sit, "sit_s"),
            (&m.stand_up_s, Motion::StandUp, "stand_up_s"),
            (&m.stand_s, Motion::Stand, "stand_s"),
            (&m.sit_down_s, Motion::SitDown, "sit_down_s"),
        ];
        let given: Vec<_> = singles.iter().filter(|(v, _, _)| v.is_some()).collect();
        let block = m.repeat.is_some() || m.steps.is_some();
        const EXPECTED: &str = "a motion entry takes exactly one of `sit_s`, `stand_up_s`, \
                                `stand_s`, `sit_down_s`, or `repeat` with `steps`";
        match (given.as_slice(), block) {
            ([(Some(v), motion, key)], false) => {
                let d = self.finite_in(v, 0.001, MAX_SESSION_S, key, "seconds")?;
                out.push(Movement {
                    start_s: *t,
                    motion: *motion,
                    duration_s: d,
                });
                *t += d;
            }
            ([], true) => {
                let (Some(repeat), Some(steps)) = (&m.repeat, &m.steps) else {
                    return Err(self.error(
                        item.span(),
                        "a repeat block needs both `repeat` and `steps`",
                    ));
                };
                if depth >= MAX_REPEAT_DEPTH {
                    return Err(self.error(
                        item.span(),
                        format!("repeat blocks nest at most {MAX_REPEAT_DEPTH} deep"),
                    ));
                }
                let n = *repeat.get_ref();
                if n == 0 || n > 10_000 {
                    return Err(
                        self.error(repeat.span(), format!("repeat must be 1 … 10000, got {n}"))
                    );
                }
                if steps.is_empty() {
                    return Err(self.error(item.span(), "`steps` must not be empty"));
                }
                for _ in 0..n {
                    for s in steps {
                        self.motion_item(s, t, out, depth + 1)?;
                    }
                }
            }
            _ => return Err(self.error(item.span(), EXPECTED)),
        }
        if *t > MAX_SESSION_S {
            return Err(self.error(item.span(), "the motion script is longer than a day"));
        }
        Ok(())
    }

    fn action(&self, a: &Spanned<raw::Action>) -> Result<TimedAction, ScenarioError> {
        let r = a.get_ref();
        let at_s = self.finite_in(&r.at_s, 0.0, MAX_SESSION_S, "at_s", "seconds")?;
        let what = r.what.get_ref().as_str();
        let params = ParamSet::action(r);
        let (action, allowed): (Action, &[&str]) = match what {
            "leak" => {
                let chamber = self.required(&r.chamber, a, "chamber")?;
                let d = self.required(&r.diameter_um, a, "diameter_um")?;
                let diameter_um = self.u16_of(d, "diameter_um")?;
                (
                    Action::InjectFault(PlantFault::Leak {
                        chamber: self.named(chamber, CHAMBERS, "chamber")?,
                        diameter_um,
                    }),
                    &["chamber", "diameter_um"],
                )
            }
            "valve_stuck" => {
                let valve = self.named(self.required(&r.valve, a, "valve")?, VALVES, "valve")?;
                let p = self.required(&r.position, a, "position")?;
                let position = match p.get_ref() {
                    1 => ValvePosition::One,
                    2 => ValvePosition::Two,
                    other => {
                        return Err(
                            self.error(p.span(), format!("position must be 1 or 2, got {other}"))
                        );
                    }
                };
                (
                    Action::InjectFault(PlantFault::ValveStuck { valve, position }),
                    &["valve", "position"],
                )
            }
            "pump_weak" => {
                let f = self.required(&r.flow_percent, a, "flow_percent")?;
                if *f.get_ref() > 100 {
                    return Err(self.error(f.span(), "flow_percent must be 0 … 100"));
                }
                (
                    Action::InjectFault(PlantFault::PumpWeak {
                        flow_percent: *f.get_ref() as u8,
                    }),
                    &["flow_percent"],
                )
            }
            "sensor_stuck" | "sensor_disconnected" => {
                let sensor =
                    self.named(self.required(&r.sensor, a, "sensor")?, SENSORS, "sensor")?;
                let fault = if what == "sensor_stuck" {
                    PlantFault::SensorStuck { sensor }
                } else {
                    PlantFault::SensorDisconnected { sensor }
                };
                (Action::InjectFault(fault), &["sensor"])
            }
            "sensor_offset" => {
                let sensor =
                    self.named(self.required(&r.sensor, a, "sensor")?, SENSORS, "sensor")?;
                let o = self.required(&r.offset_counts, a, "offset_counts")?;
                let offset_counts = i16::try_from(*o.get_ref())
                    .map_err(|_| self.error(o.span(), "offset_counts must fit −32768 … 32767"))?;
                (
                    Action::InjectFault(PlantFault::SensorOffset {
                        sensor,
                        offset_counts,
                    }),
                    &["sensor", "offset_counts"],
                )
            }
            "sensor_noisy" => {
                let sensor =
                    self.named(self.required(&r.sensor, a, "sensor")?, SENSORS, "sensor")?;
                let s = self.required(&r.sigma_counts, a, "sigma_counts")?;
                let sigma_counts = self.u16_of(s, "sigma_counts")?;
                (
                    Action::InjectFault(PlantFault::SensorNoisy {
                        sensor,
                        sigma_counts,
                    }),
                    &["sensor", "sigma_counts"],
                )
            }
            "clear_plant_faults" => (Action::ClearPlantFaults, &[]),
            "silence_host" => {
                let d = self.required(&r.duration_s, a, "duration_s")?;
                let duration_s = self.finite_in(d, 0.001, 3_600.0, "duration_s", "seconds")?;
                (Action::SilenceHost { duration_s }, &["duration_s"])
            }
            "cut_link" => {
                let d = self.required(&r.duration_s, a, "duration_s")?;
                let duration_s = self.finite_in(d, 0.001, 3_600.0, "duration_s", "seconds")?;
                (Action::CutLink { duration_s }, &["duration_s"])
            }
            "emergency_stop" => (Action::EmergencyStop, &[]),
            "clear_fault" => (Action::ClearFault, &[]),
            "disarm" => (Action::Disarm, &[]),
            "arm" => (Action::Arm, &[]),
            "set_setpoint" => {
                let v = self.required(&r.setpoint_bar_gauge, a, "setpoint_bar_gauge")?;
                let bar = self.finite_in(v, 0.0, 50.0, "setpoint_bar_gauge", "bar gauge")?;
                (
                    Action::SetSetpoint {
                        setpoint_pa: units::wire_pa_from_bar_gauge(bar),
                    },
                    &["setpoint_bar_gauge"],
                )
            }
            other => {
                return Err(self.error(
                    r.what.span(),
                    format!(
                        "unknown action `{other}`, expected one of {}",
                        ACTIONS
                            .iter()
                            .map(|a| format!("`{a}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        };
        params.only(self, allowed, &format!("action `{what}`"))?;
        Ok(TimedAction {
            at_s,
            action,
            said: format!("do = \"{what}\""),
            location: self.location(a.span().start),
        })
    }

    fn expect(&self, e: &Spanned<raw::Expect>) -> Result<Expectation, ScenarioError> {
        let r = e.get_ref();
        let kind = r.kind.get_ref().as_str();
        let params = ParamSet::expect(r);
        let bar_tol = |v: &Option<Spanned<f64>>, key| -> Result<f64, ScenarioError> {
            let v = self.required(v, e, key)?;
            Ok(self.finite_in(v, 0.0, 20.0, key, "bar")? * units::PA_PER_BAR)
        };
        let (check, allowed): (Check, &[&str]) = match kind {
            "phase_sequence" => {
                let seq = self.required(&r.sequence, e, "sequence")?;
                let sequence = seq
                    .get_ref()
                    .iter()
                    .map(|p| {
                        named(PHASES, p.get_ref()).ok_or_else(|| {
                            self.error(
                                p.span(),
                                format!(
                                    "unknown phase `{}` in sequence, expected {}",
                                    p.get_ref(),
                                    choices(PHASES)
                                ),
                            )
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                (
                    Check::PhaseSequence {
                        legs: self.legs(&r.leg)?,
                        sequence,
                        repetitions: r.repetitions.as_ref().map(|v| *v.get_ref()),
                    },
                    &["leg", "sequence", "repetitions"],
                )
            }
            "pressure" => {
                if r.at.is_some() {
                    let at = self.required(&r.at, e, "at")?;
                    let bar = self.required(&r.bar_gauge, e, "bar_gauge")?;
                    let bar = self.finite_in(bar, -1.0, 20.0, "bar_gauge", "bar gauge")?;
                    (
                        Check::PressureAt {
                            point: self.point(at, false)?,
                            repetition: r.repetition.as_ref().map(|v| *v.get_ref()),
                            pa: units::pa_from_bar_gauge(bar),
                            tolerance_pa: bar_tol(&r.tolerance_bar, "tolerance_bar")?,
                        },
                        &["at", "repetition", "bar_gauge", "tolerance_bar"],
                    )
                } else {
                    let from = self.required(&r.from_s, e, "from_s (or `at`)")?;
                    let to = self.required(&r.to_s, e, "to_s")?;
                    let from_s = self.finite_in(from, 0.0, MAX_SESSION_S, "from_s", "seconds")?;
                    let to_s =
                        self.finite_in(to, from_s, MAX_SESSION_S, "to_s", "seconds after from_s")?;
                    let min = self.required(&r.min_bar_gauge, e, "min_bar_gauge")?;
                    let max = self.required(&r.max_bar_gauge, e, "max_bar_gauge")?;
                    let min_bar = self.finite_in(min, -1.0, 20.0, "min_bar_gauge", "bar gauge")?;
                    let max_bar = self.finite_in(
                        max,
                        min_bar,
                        20.0,
                        "max_bar_gauge",
                        "bar gauge above min_bar_gauge",
                    )?;
                    (
                        Check::PressureWindow {
                            from_s,
                            to_s,
                            min_pa: units::pa_from_bar_gauge(min_bar),
                            max_pa: units::pa_from_bar_gauge(max_bar),
                        },
                        &["from_s", "to_s", "min_bar_gauge", "max_bar_gauge"],
                    )
                }
            }
            "torque" => {
                let at = self.required(&r.at, e, "at")?;
                let nm = self.required(&r.nm, e, "nm")?;
                let tol = self.required(&r.tolerance_nm, e, "tolerance_nm")?;
                (
                    Check::TorqueAt {
                        point: self.point(at, true)?,
                        legs: self.legs(&r.leg)?,
                        repetition: r.repetition.as_ref().map(|v| *v.get_ref()),
                        nm: self.finite_in(nm, -50.0, 50.0, "nm", "N·m")?,
                        tolerance_nm: self.finite_in(tol, 0.0, 50.0, "tolerance_nm", "N·m")?,
                    },
                    &["at", "leg", "repetition", "nm", "tolerance_nm"],
                )
            }
            "refill_time" => {
                let s = self.required(&r.s, e, "s")?;
                let tol = self.required(&r.tolerance_s, e, "tolerance_s")?;
                (
                    Check::RefillTime {
                        repetition: r.repetition.as_ref().map(|v| *v.get_ref()),
                        s: self.finite_in(s, 0.0, 3_600.0, "s", "seconds")?,
                        tolerance_s: self.finite_in(tol, 0.0, 3_600.0, "tolerance_s", "seconds")?,
                    },
                    &["repetition", "s", "tolerance_s"],
                )
            }
            "pump_on_time" => {
                let m = self.required(&r.max_s, e, "max_s")?;
                (
                    Check::PumpOnTime {
                        max_s: self.finite_in(m, 0.0, MAX_SESSION_S, "max_s", "seconds")?,
                    },
                    &["max_s"],
                )
            }
            "air_recovered" => (
                Check::AirRecovered {
                    min_pa: bar_tol(&r.min_bar, "min_bar")?,
                },
                &["min_bar"],
            ),
            "no_link_errors" => (Check::NoLinkErrors, &[]),
            "link_damage" => {
                let range = |lo: &Option<Spanned<u32>>,
                             hi: &Option<Spanned<u32>>,
                             key: &str|
                 -> Result<(u32, u32), ScenarioError> {
                    let lo_v = lo.as_ref().map_or(0, |v| *v.get_ref());
                    let hi_v = hi.as_ref().map_or(u32::MAX, |v| *v.get_ref());
                    if lo_v > hi_v {
                        let span = hi.as_ref().map_or(e.span(), |v| v.span());
                        return Err(self.error(
                            span,
                            format!("max_{key} ({hi_v}) must not be below min_{key} ({lo_v})"),
                        ));
                    }
                    Ok((lo_v, hi_v))
                };
                let given = [
                    &r.min_rejected,
                    &r.max_rejected,
                    &r.min_lost,
                    &r.max_lost,
                    &r.min_device_rejected,
                    &r.max_device_rejected,
                ];
                if given.iter().all(|v| v.is_none()) {
                    return Err(self.error(
                        e.span(),
                        "expectation `link_damage` needs at least one bound (min_rejected, max_rejected, min_lost, max_lost, min_device_rejected, max_device_rejected)",
                    ));
                }
                (
                    Check::LinkDamage {
                        rejected: range(&r.min_rejected, &r.max_rejected, "rejected")?,
                        lost: range(&r.min_lost, &r.max_lost, "lost")?,
                        device_rejected: range(
                            &r.min_device_rejected,
                            &r.max_device_rejected,
                            "device_rejected",
                        )?,
                    },
                    &[
                        "min_rejected",
                        "max_rejected",
                        "min_lost",
                        "max_lost",
                        "min_device_rejected",
                        "max_device_rejected",
                    ],
                )
            }
            "no_fault" => (Check::NoFault, &[]),
            "fault" => {
                let f = self.required(&r.fault, e, "fault")?;
                let fault = self.named(f, FAULTS, "fault")?;
                let w = self.required(&r.within_ms, e, "within_ms")?;
                let after_s = match &r.after_s {
                    Some(a) => Some(self.finite_in(a, 0.0, MAX_SESSION_S, "after_s", "seconds")?),
                    None => None,
                };
                (
                    Check::FaultRaised {
                        fault,
                        within_s: self.finite_in(w, 0.0, 600_000.0, "within_ms", "milliseconds")?
                            / 1e3,
                        after_s,
                    },
                    &["fault", "within_ms", "after_s"],
                )
            }
            "nack" => {
                let n = self.required(&r.reason, e, "reason")?;
                let reason = self.named(n, NACKS, "nack reason")?;
                (Check::Nack { reason }, &["reason"])
            }
            "model_conformance" => (
                Check::ModelConformance {
                    pressure_band_pa: bar_tol(&r.pressure_band_bar, "pressure_band_bar")?,
                    torque_band_nm: {
                        let v = self.required(&r.torque_band_nm, e, "torque_band_nm")?;
                        self.finite_in(v, 0.0, 50.0, "torque_band_nm", "N·m")?
                    },
                },
                &["pressure_band_bar", "torque_band_nm"],
            ),
            other => {
                return Err(self.error(
                    r.kind.span(),
                    format!(
                        "unknown expectation kind `{other}`, expected one of {}",
                        EXPECTS
                            .iter()
                            .map(|a| format!("`{a}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        };
        params.only(self, allowed, &format!("expectation `{kind}`"))?;
        if let Some(rep) = &r.repetition
            && *rep.get_ref() == 0
            && !matches!(check, Check::RefillTime { .. })
        {
            return Err(self.error(rep.span(), "repetitions count from 1"));
        }
        Ok(Expectation {
            label: r.label.clone().unwrap_or_else(|| kind.replace('_', " ")),
            check,
            location: self.location(e.span().start),
        })
    }

    fn required<'v, T, U>(
        &self,
        v: &'v Option<Spanned<T>>,
        table: &Spanned<U>,
        key: &str,
    ) -> Result<&'v Spanned<T>, ScenarioError> {
        v.as_ref()
            .ok_or_else(|| self.error(table.span(), format!("missing key `{key}`")))
    }

    fn finite_in(
        &self,
        v: &Spanned<f64>,
        lo: f64,
        hi: f64,
        key: &str,
        what: &str,
    ) -> Result<f64, ScenarioError> {
        let x = *v.get_ref();
        if x.is_finite() && (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(self.error(
                v.span(),
                format!("{key} must be {lo} … {hi} {what}, got {x}"),
            ))
        }
    }

    fn u16_of(&self, v: &Spanned<u32>, key: &str) -> Result<u16, ScenarioError> {
        u16::try_from(*v.get_ref()).map_err(|_| {
            self.error(
                v.span(),
                format!("{key} must be 0 … 65535, got {}", v.get_ref()),
            )
        })
    }

    fn mrad(&self, v: &Spanned<f64>, lo: f64, hi: f64, key: &str) -> Result<i16, ScenarioError> {
        let deg = self.finite_in(v, lo, hi, key, "degrees")?;
        Ok((units::rad_from_deg(deg) * 1e3).round() as i16)
    }

    fn legs(&self, v: &Option<Spanned<String>>) -> Result<LegSelection, ScenarioError> {
        match v {
            None => Ok(LegSelection::Both),
            Some(s) => match s.get_ref().as_str() {
                "left" => Ok(LegSelection::Left),
                "right" => Ok(LegSelection::Right),
                "both" => Ok(LegSelection::Both),
                other => Err(self.error(
                    s.span(),
                    format!("unknown leg `{other}`, expected `left`, `right` or `both`"),
                )),
            },
        }
    }

    fn point(&self, v: &Spanned<String>, torque: bool) -> Result<Point, ScenarioError> {
        if torque {
            self.named(v, TORQUE_POINTS, "torque point")
        } else {
            self.named(v, PRESSURE_POINTS, "pressure point")
        }
    }

    /// The value `v` names in `table`, or an error listing the choices.
    fn named<T: Copy>(
        &self,
        v: &Spanned<String>,
        table: &[(&str, T)],
        what: &str,
    ) -> Result<T, ScenarioError> {
        named(table, v.get_ref()).ok_or_else(|| {
            self.error(
                v.span(),
                format!(
                    "unknown {what} `{}`, expected {}",
                    v.get_ref(),
                    choices(table)
                ),
            )
        })
    }
}

/// The keys given in one `[[action]]` or `[[expect]]` table, so that a key the kind does not
/// take is an error rather than silently ignored.
struct ParamSet(Vec<(&'static str, Range<usize>)>);

macro_rules! present {
    ($r:expr; $($field:ident),* $(,)?) => {{
        let mut v = Vec::new();
        $( if let Some(x) = &$r.$field { v.push((stringify!($field), x.span())); } )*
        ParamSet(v)
    }};
}

impl ParamSet {
    fn action(r: &raw::Action) -> ParamSet {
        present!(r; chamber, diameter_um, valve, position, flow_percent, sensor, offset_counts,
                 sigma_counts, duration_s, setpoint_bar_gauge)
    }

    fn expect(r: &raw::Expect) -> ParamSet {
        present!(r; leg, sequence, repetitions, at, repetition, bar_gauge, tolerance_bar,
                 min_bar_gauge, max_bar_gauge, from_s, to_s, nm, tolerance_nm, s, tolerance_s,
                 max_s, min_bar, fault, within_ms, after_s, reason, pressure_band_bar,
                 torque_band_nm, min_rejected, max_rejected, min_lost, max_lost,
                 min_device_rejected, max_device_rejected)
    }

    fn only(&self, r: &Resolver<'_>, allowed: &[&str], what: &str) -> Result<(), ScenarioError> {
        match self.0.iter().find(|(k, _)| !allowed.contains(k)) {
            None => Ok(()),
            Some((k, span)) => Err(r.error(
                span.clone(),
                if allowed.is_empty() {
                    format!("{what} takes no `{k}`")
                } else {
                    format!(
                        "{what} takes no `{k}`; it takes {}",
                        allowed
                            .iter()
                            .map(|a| format!("`{a}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                },
            )),
        }
    }
}

const ACTIONS: &[&str] = &[
    "leak",
    "valve_stuck",
    "pump_weak",
    "sensor_stuck",
    "sensor_offset",
    "sensor_noisy",
    "sensor_disconnected",
    "clear_plant_faults",
    "silence_host",
    "cut_link",
    "emergency_stop",
    "clear_fault",
    "disarm",
    "arm",
    "set_setpoint",
];

const EXPECTS: &[&str] = &[
    "phase_sequence",
    "pressure",
    "torque",
    "refill_time",
    "pump_on_time",
    "air_recovered",
    "no_link_errors",
    "link_damage",
    "no_fault",
    "fault",
    "nack",
    "model_conformance",
];

/// Phase names in scenario files and reports.
pub const PHASES: &[(&str, Phase)] = &[
    ("safe", Phase::Safe),
    ("release_all", Phase::ReleaseAll),
    ("charging", Phase::Charging),
    ("charged", Phase::Charged),
    ("torque", Phase::Torque),
    ("damper", Phase::Damper),
    ("air_return", Phase::AirReturn),
    ("holding", Phase::Holding),
    ("bench", Phase::Bench),
];

/// Fault names in scenario files and reports.
pub const FAULTS: &[(&str, Fault)] = &[
    ("manifold_over_pressure", Fault::ManifoldOverPressure),
    ("cylinder_over_pressure", Fault::CylinderOverPressure),
    ("pressure_sensor", Fault::PressureSensor),
    ("angle_sensor_left", Fault::AngleSensorLeft),
    ("angle_sensor_right", Fault::AngleSensorRight),
    ("force_sensor_left", Fault::ForceSensorLeft),
    ("force_sensor_right", Fault::ForceSensorRight),
    ("heartbeat_lost", Fault::HeartbeatLost),
    ("emergency_stop", Fault::EmergencyStop),
    ("pump_timeout", Fault::PumpTimeout),
    ("pump_no_rise", Fault::PumpNoRise),
    ("air_leak", Fault::AirLeak),
];

/// Nack reasons in scenario files and reports.
pub const NACKS: &[(&str, NackReason)] = &[
    ("not_connected", NackReason::NotConnected),
    ("version_mismatch", NackReason::VersionMismatch),
    ("wrong_mode", NackReason::WrongMode),
    ("not_disarmed", NackReason::NotDisarmed),
    ("not_armed", NackReason::NotArmed),
    ("above_ceiling", NackReason::AboveCeiling),
    ("invalid_value", NackReason::InvalidValue),
    ("fault_latched", NackReason::FaultLatched),
    ("fault_persists", NackReason::FaultPersists),
];

/// The named points a pressure expectation takes.
pub const PRESSURE_POINTS: &[(&str, Point)] = &[
    ("charged", Point::Charged),
    ("rise_start", Point::RiseStart),
    ("standing", Point::Standing),
    ("after_return", Point::AfterReturn),
];

/// The named points a torque expectation takes (the cylinder is vented at the others).
pub const TORQUE_POINTS: &[(&str, Point)] = &[
    ("rise_start", Point::RiseStart),
    ("standing", Point::Standing),
    ("sit_peak", Point::SitPeak),
];

/// Chamber names in scenario files.
pub const CHAMBERS: &[(&str, Chamber)] = &[
    ("pam_left", Chamber::PamLeft),
    ("pam_right", Chamber::PamRight),
    ("cylinder_left", Chamber::CylinderLeft),
    ("cylinder_right", Chamber::CylinderRight),
    ("manifold", Chamber::Manifold),
    ("pump_line", Chamber::PumpLine),
];

/// Valve names in scenario files.
pub const VALVES: &[(&str, Valve)] = &[
    ("left1", Valve::Left1),
    ("left2", Valve::Left2),
    ("right1", Valve::Right1),
    ("right2", Valve::Right2),
    ("pump", Valve::Pump),
];

/// Sensor names in scenario files.
pub const SENSORS: &[(&str, Sensor)] = &[
    ("angle_left", Sensor::AngleLeft),
    ("angle_right", Sensor::AngleRight),
    ("pressure", Sensor::Pressure),
    ("force_left", Sensor::ForceLeft),
    ("force_right", Sensor::ForceRight),
];

/// The value a name stands for in one of the name tables.
pub fn named<T: Copy>(table: &[(&str, T)], name: &str) -> Option<T> {
    table.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
}

/// The name of a value in one of the name tables (`?` for a value the table lacks).
pub fn name_of<T: PartialEq>(table: &[(&'static str, T)], value: T) -> &'static str {
    table
        .iter()
        .find(|(_, v)| *v == value)
        .map(|(n, _)| *n)
        .unwrap_or("?")
}

/// The names of a table as `` `a`, `b` or `c` ``.
pub fn choices<T>(table: &[(&str, T)]) -> String {
    let names: Vec<String> = table.iter().map(|(n, _)| format!("`{n}`")).collect();
    match names.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// The scenario name of a phase.
pub fn phase_name(phase: Phase) -> &'static str {
    name_of(PHASES, phase)
}

/// The scenario name of a fault.
pub fn fault_name(fault: Fault) -> &'static str {
    name_of(FAULTS, fault)
}

/// The scenario name of a nack reason.
pub fn nack_name(reason: NackReason) -> &'static str {
    name_of(NACKS, reason)
}

#[cfg(test)]
mod tests;

//! A session: one scenario run against one transport. Handshake, configuration, the timeline
//! of cues and actions with heartbeats in between, and the safe ending — every frame traced.
//!
//! The session records what it saw in a [`Recording`], which [`crate::analysis`] turns into
//! per-repetition figures and verdicts. It ends by putting the device in its safe state
//! (disarm, mode unassisted) whatever happened, including Ctrl-C and the stop key.
//!
//! The motion script's cues run on one of two drivers (`docs/SCENARIOS.md`, `[cues]`): the
//! clock (each movement at its scripted time: the simulated subject follows it), or the
//! device's state, for a person in the exo: a movement is cued only once the previous one
//! was seen done (both knees standing or seated, by the scenario's thresholds) and, before a
//! rise in assisted mode, both legs are charged, after a countdown; a movement not seen in
//! time is warned about and then stops the session safely.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use kneexo_protocol::handshake::{self, HEARTBEAT_PERIOD_MS, Identity};
use kneexo_protocol::sim::{Cue, Legs, LinkDamage, LinkSetup, Motion, SimCommand, SimReply};
use kneexo_protocol::types::Phase;
use kneexo_protocol::{
    Command, Config, Decoder, DeviceMessage, DeviceToHost, Event, Feed, HelloReply, HostToDevice,
    Mode, NackReason, StoredCalibration, Telemetry, Thresholds, frame, units,
};

use crate::live::{LiveItem, LiveTap};
use crate::operator::Operator;
use crate::scenario::{Action, CueDriver, Movement, Scenario, TimedAction, fault_name, phase_name};
use crate::targets::sim::plant_setup;
use crate::targets::transport::{Transport, TransportError};
use crate::trace::{self, Direction, Record, TelemetryFrame, TraceError, TraceWriter};

/// How long the harness waits for an answer before it sends the request again, s.
pub const REPLY_TIMEOUT_S: f64 = 0.2;
/// How often a request is sent before the harness gives up.
pub const REQUEST_ATTEMPTS: u32 = 5;
/// Longest the session sleeps between looks at its clock, s: with the trace's flush interval
/// this bounds what a crash loses to 100 ms.
pub const WAKE_S: f64 = 0.05;
/// Seconds of countdown the operator gets before each movement on a real device.
pub const COUNTDOWN_S: u32 = 3;
/// How long the session runs on after the motion script ends, s.
pub const SETTLE_S: f64 = 1.0;

/// Why a session could not run.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The link failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The trace could not be written.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// The device did not answer.
    #[error("the device did not answer {what} after {attempts} attempts ({timeout_s} s each)")]
    NoAnswer {
        /// The request.
        what: String,
        /// Attempts made.
        attempts: u32,
        /// Wait per attempt, s.
        timeout_s: f64,
    },
    /// Host and device speak different protocols.
    #[error("version mismatch: {0}")]
    Version(#[from] handshake::HandshakeError),
    /// The device refused a request of the set-up.
    #[error("the device refused {what}: {reason:?}")]
    Refused {
        /// The request.
        what: String,
        /// Its reason.
        reason: NackReason,
    },
    /// The scenario needs a simulator and the target is not one.
    #[error(
        "{location}: {action} needs the simulator; target {target} is not simulated (a served virtual exo needs --sim-control)"
    )]
    NeedsSimulator {
        /// Where the scenario asks for it.
        location: String,
        /// The action.
        action: String,
        /// The target.
        target: String,
    },
    /// The device answered a request with a message of another kind.
    #[error("the device answered {what} with {answer}")]
    Unexpected {
        /// The request.
        what: String,
        /// The answer, in debug form.
        answer: String,
    },
    /// The device holds no valid sensor calibration, so it would refuse to arm.
    #[error(
        "the device has no valid sensor calibration ({state}) and refuses to arm: with the exo vented and unloaded, run `kneexo calibrate --target {target}` first"
    )]
    NotCalibrated {
        /// What the device reported, in words.
        state: String,
        /// The target.
        target: String,
    },
    /// The user interrupted the run (Ctrl-C).
    #[error("interrupted")]
    Interrupted,
    /// The operator pressed the stop key.
    #[error("stopped by the operator")]
    Stopped,
    /// A movement the cues expected was not seen in time: the session stopped safely.
    #[error("stopped: expected movement not detected: {0}")]
    MovementNotSeen(String),
}

/// A device message with the host time it arrived.
#[derive(Debug, Clone, Copy)]
pub struct Timed<T> {
    /// Host time, s.
    pub t: f64,
    /// The message.
    pub value: T,
}

/// A request the device refused during the timeline.
#[derive(Debug, Clone, Copy)]
pub struct Refusal {
    /// Host time, s.
    pub t: f64,
    /// The command.
    pub command: Command,
    /// Why.
    pub reason: NackReason,
}

/// Everything a session saw, for the analysis.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The device's hello reply.
    pub hello: Option<HelloReply>,
    /// The device's sensor calibration, read right after the hello; for a simulated
    /// device that had none, the nominal record the session wrote
    /// ([`crate::calibrate::ensure_calibrated`]).
    pub calibration: Option<StoredCalibration>,
    /// Host time at which the timeline began (after arming), s.
    pub start_s: f64,
    /// Host time at which the timeline ended, s.
    pub end_s: f64,
    /// Telemetry, in arrival order.
    pub telemetry: Vec<Timed<Telemetry>>,
    /// Events, in arrival order.
    pub events: Vec<Timed<Event>>,
    /// Requests refused during the timeline.
    pub refusals: Vec<Refusal>,
    /// Host time of each timeline action, in order, s.
    pub action_times: Vec<f64>,
    /// Device frames lost (gaps in `seq`).
    pub lost_frames: u64,
    /// Device frames rejected by the host's decoder.
    pub rejected_frames: u64,
    /// Requests sent again for want of an answer.
    pub retries: u64,
    /// The simulated link's settings, when the target is simulated.
    pub link: Option<LinkSetup>,
    /// What the simulated link did, host → device and device → host, read at the end.
    pub link_damage: Option<[LinkDamage; 2]>,
    /// The configuration the device was armed with (its thresholds cut an unassisted session
    /// into repetitions).
    pub config: Option<Config>,
}

impl Recording {
    /// The telemetry values, without their host times.
    pub fn telemetry_values(&self) -> Vec<Telemetry> {
        self.telemetry.iter().map(|s| s.value).collect()
    }
}

/// A flag that Ctrl-C sets; the session checks it between waits.
#[derive(Debug, Clone, Default)]
pub struct Interrupt(Arc<AtomicBool>);

impl Interrupt {
    /// A flag that is not set.
    pub fn new() -> Interrupt {
        Interrupt::default()
    }

    /// Sets it (from a signal handler).
    pub fn raise(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether it was set.
    pub fn raised(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// A running session.
pub struct Session<'a> {
    transport: &'a mut dyn Transport,
    trace: &'a mut TraceWriter,
    interrupt: Interrupt,
    decoder: Decoder<DeviceToHost>,
    raw: Vec<u8>,
    rx: Vec<u8>,
    next_request_id: u16,
    last_sent_s: f64,
    silent_until_s: f64,
    last_seq: Option<u16>,
    last_config: Config,
    /// What the session saw.
    pub recording: Recording,
    answers: Vec<(u16, DeviceMessage)>,
    live: Option<LiveTap>,
    operator: Option<&'a mut dyn Operator>,
    ending: bool,
}

impl<'a> Session<'a> {
    /// A session over `transport`, tracing into `trace`.
    pub fn new(
        transport: &'a mut dyn Transport,
        trace: &'a mut TraceWriter,
        interrupt: Interrupt,
    ) -> Session<'a> {
        Session {
            transport,
            trace,
            interrupt,
            decoder: Decoder::new(),
            raw: Vec::with_capacity(frame::MAX_FRAME_LEN),
            rx: Vec::with_capacity(4096),
            next_request_id: 1,
            last_sent_s: f64::NEG_INFINITY,
            silent_until_s: f64::NEG_INFINITY,
            last_seq: None,
            last_config: kneexo_firmware::DEFAULT_CONFIG,
            recording: Recording::default(),
            answers: Vec::new(),
            live: None,
            operator: None,
            ending: false,
        }
    }

    /// Hands what the session sees to a live view as it goes (telemetry, events, cues,
    /// actions).
    pub fn set_live(&mut self, tap: Option<LiveTap>) {
        self.live = tap;
    }

    fn to_live(&self, item: impl FnOnce() -> LiveItem) {
        if let Some(tap) = &self.live {
            tap.send(item());
        }
    }

    /// Shows the cues and countdowns to `operator`, and stops when it asks (without one they
    /// are only logged).
    pub fn set_operator(&mut self, operator: &'a mut dyn Operator) {
        self.operator = Some(operator);
    }

    /// A line for the operator (without one, for the log only: nobody follows the cues).
    fn say(&mut self, text: &str) {
        match self.operator.as_deref_mut() {
            Some(o) => o.say(text),
            None => tracing::debug!(target: "operator", "{text}"),
        }
    }

    /// Runs the whole scenario: set-up, timeline, and the safe ending, which is attempted
    /// whatever happened before it.
    pub fn run(&mut self, scenario: &Scenario) -> Result<(), SessionError> {
        if let Some(o) = self.operator.as_deref_mut() {
            o.begin();
        }
        let result = self.run_inner(scenario);
        self.recording.end_s = self.transport.now_s();
        let safe = self.make_safe();
        let damage = self.read_link_damage();
        if let Some(o) = self.operator.as_deref_mut() {
            o.end();
        }
        result.and(safe).and(damage)
    }

    /// Whether the cues wait for the device's state: always on hardware (a person is in the
    /// exo), on a simulated target when the scenario asks.
    pub fn device_driven(&mut self, scenario: &Scenario) -> bool {
        self.transport.simulator().is_none() || scenario.cues.driven_by == Some(CueDriver::Device)
    }

    fn run_inner(&mut self, scenario: &Scenario) -> Result<(), SessionError> {
        if let Some((location, what)) = scenario.needs_simulator()
            && self.transport.simulator().is_none()
        {
            return Err(SessionError::NeedsSimulator {
                location: location.to_string(),
                action: what,
                target: self.transport.describe(),
            });
        }
        if self.transport.simulator().is_some() {
            self.prepare_simulator(scenario)?;
        }
        self.handshake()?;
        crate::calibrate::ensure_calibrated(self)?;
        self.setup(scenario.mode, scenario.config)?;
        self.recording.start_s = self.transport.now_s();
        if self.device_driven(scenario) {
            self.timeline_by_device(scenario)
        } else {
            self.timeline_by_clock(scenario)
        }
    }

    /// Makes a simulated target the scenario's: power-cycles it into the scenario's plant
    /// and seed, impairs its link as the scenario says, reads the link's settings back for
    /// the trace, and throws away what the old firmware had on the line.
    fn prepare_simulator(&mut self, scenario: &Scenario) -> Result<(), SessionError> {
        self.sim_ok(
            SimCommand::Reset(plant_setup(&scenario.sim, scenario.seed)),
            "reset",
        )?;
        if let Some(link) = &scenario.link {
            self.sim_ok(SimCommand::SetLink(link.setup), "the link's impairments")?;
        }
        if let SimReply::Link { setup, .. } = self.sim(SimCommand::GetLink)? {
            self.recording.link = Some(setup);
        }
        let stale = self.transport.discard_stale_input()?;
        if stale > 0 {
            tracing::debug!(bytes = stale, "discarded what the old firmware had sent");
        }
        // The reboot is a frame boundary: a frame the old firmware left unfinished is
        // dropped here, not merged with the new firmware's first (which its boot
        // delimiter ends anyway, WIRE.md §2).
        self.decoder.reset();
        Ok(())
    }

    /// Reads the simulated link's counters into the recording and the trace.
    fn read_link_damage(&mut self) -> Result<(), SessionError> {
        if self.transport.simulator().is_none() {
            return Ok(());
        }
        if let SimReply::LinkCounters {
            to_device, to_host, ..
        } = self.sim(SimCommand::GetLinkCounters)?
        {
            self.recording.link_damage = Some([to_device, to_host]);
        }
        Ok(())
    }

    /// A simulator request that must be acknowledged.
    fn sim_ok(&mut self, command: SimCommand, what: &str) -> Result<(), SessionError> {
        match self.sim(command)? {
            SimReply::Ack { .. } => Ok(()),
            reply => Err(SessionError::Transport(TransportError::Simulator(format!(
                "the simulator refused {what}: {reply:?}"
            )))),
        }
    }

    /// Sends the hello and checks the reply.
    pub fn handshake(&mut self) -> Result<HelloReply, SessionError> {
        let local = Identity::LOCAL;
        let reply = self.request(
            Command::Hello {
                protocol_version: local.protocol_version,
                schema_id: local.schema_id,
            },
            "hello",
        )?;
        let DeviceMessage::HelloReply(hello) = reply else {
            return Err(SessionError::NoAnswer {
                what: "hello".into(),
                attempts: REQUEST_ATTEMPTS,
                timeout_s: REPLY_TIMEOUT_S,
            });
        };
        self.recording.hello = Some(hello);
        handshake::check(
            local,
            Identity {
                protocol_version: hello.protocol_version,
                schema_id: hello.schema_id,
            },
        )?;
        self.recording.calibration = Some(crate::calibrate::read(self)?);
        Ok(hello)
    }

    /// Whether the target has a simulator (its plant and subject can be commanded).
    pub fn simulated(&mut self) -> bool {
        self.transport.simulator().is_some()
    }

    /// The target's name.
    pub fn target(&self) -> String {
        self.transport.describe()
    }

    /// Seconds since the transport opened, on its clock.
    pub fn now_s(&self) -> f64 {
        self.transport.now_s()
    }

    fn setup(&mut self, mode: Mode, config: Config) -> Result<(), SessionError> {
        self.command_ok(Command::Disarm, "disarm")?;
        self.command_ok(Command::ClearFault, "clear fault")
            .or_else(|e| match e {
                // A fault whose condition persists is the scenario's business, not set-up's.
                SessionError::Refused {
                    reason: NackReason::FaultPersists,
                    ..
                } => Ok(()),
                e => Err(e),
            })?;
        self.command_ok(Command::SetMode(mode), "the mode")?;
        self.command_ok(Command::Configure(config), "the configuration")?;
        self.recording.config = Some(config);
        self.command_ok(Command::Arm, "arming")?;
        Ok(())
    }

    fn command_ok(&mut self, command: Command, what: &str) -> Result<(), SessionError> {
        match self.request(command, what)? {
            DeviceMessage::Nack { reason, .. } => Err(SessionError::Refused {
                what: what.to_string(),
                reason,
            }),
            _ => Ok(()),
        }
    }

    fn timeline_by_clock(&mut self, scenario: &Scenario) -> Result<(), SessionError> {
        let t0 = self.recording.start_s;
        let end = t0 + scenario.motion_end_s() + SETTLE_S;
        let mut cues = scenario.motion.iter().peekable();
        let mut actions = scenario.actions.iter().peekable();
        loop {
            let now = self.transport.now_s();
            while let Some(m) = cues.next_if(|m| t0 + m.start_s <= now) {
                self.cue(m.motion, m.duration_s)?;
            }
            self.actions_due(&mut actions, t0, now)?;
            if now >= end {
                return Ok(());
            }
            let next_event = [
                cues.peek().map(|m| t0 + m.start_s),
                actions.peek().map(|a| t0 + a.at_s),
                Some(end),
                Some(self.next_heartbeat_s()),
            ]
            .into_iter()
            .flatten()
            .fold(f64::INFINITY, f64::min);
            // Wake at least every WAKE_S: the trace's flush bound holds even while the host
            // is silent and the link quiet.
            self.pump(next_event.min(now + WAKE_S).max(now))?;
            self.heartbeat_if_due()?;
        }
    }

    /// Runs the actions whose time has come.
    fn actions_due(
        &mut self,
        actions: &mut std::iter::Peekable<std::slice::Iter<'_, TimedAction>>,
        t0: f64,
        now: f64,
    ) -> Result<(), SessionError> {
        while let Some(a) = actions.next_if(|a| t0 + a.at_s <= now) {
            self.recording.action_times.push(now);
            self.act(a.action)?;
        }
        Ok(())
    }

    /// The timeline driven by the device's state: each movement waits until the one before
    /// it was seen done (its posture, both legs) and its own scripted start has come; a rise
    /// in assisted mode also waits for both legs to be charged; a movement of the subject
    /// (rise, sit-down) gets a countdown of [`COUNTDOWN_S`] with the device ready all along.
    /// Actions stay on the clock. After the last movement's posture the session runs on
    /// [`SETTLE_S`].
    fn timeline_by_device(&mut self, scenario: &Scenario) -> Result<(), SessionError> {
        let t0 = self.recording.start_s;
        let mut actions = scenario.actions.iter().peekable();
        let assisted = scenario.mode == Mode::Assisted;
        // The subject starts seated.
        let mut previous = Expected {
            posture: Posture::Seated,
            after: "the start".into(),
            due_s: t0,
        };
        for m in &scenario.motion {
            let charge = assisted && m.motion == Motion::StandUp;
            let lead = if matches!(m.motion, Motion::StandUp | Motion::SitDown) {
                f64::from(COUNTDOWN_S)
            } else {
                0.0
            };
            let at = self.await_ready(scenario, &mut actions, &previous, charge, lead, Some(m))?;
            self.cue(m.motion, m.duration_s)?;
            previous = Expected {
                posture: Posture::after(m.motion),
                after: format!("{} cued at {:.1} s", motion_name(m.motion), at - t0),
                due_s: at + m.duration_s,
            };
        }
        let seen = self.await_ready(scenario, &mut actions, &previous, false, 0.0, None)?;
        let end = seen + SETTLE_S;
        loop {
            let now = self.transport.now_s();
            self.actions_due(&mut actions, t0, now)?;
            if now >= end {
                return Ok(());
            }
            let next = actions.peek().map_or(end, |a| (t0 + a.at_s).min(end));
            self.pump(next.min(self.next_heartbeat_s()).min(now + WAKE_S).max(now))?;
            self.heartbeat_if_due()?;
        }
    }

    /// Waits until `previous`'s posture is seen (and both legs charged, with `charge`), then
    /// `lead` seconds more of the same with a countdown, and at least until `previous` is
    /// due; returns the time. Warns, then fails with [`SessionError::MovementNotSeen`], when
    /// the posture or the charge is not seen within the scenario's bounds past `previous`'s
    /// due time.
    fn await_ready(
        &mut self,
        scenario: &Scenario,
        actions: &mut std::iter::Peekable<std::slice::Iter<'_, TimedAction>>,
        previous: &Expected,
        charge: bool,
        lead: f64,
        next: Option<&Movement>,
    ) -> Result<f64, SessionError> {
        let t0 = self.recording.start_s;
        let bounds = &scenario.cues;
        let th = scenario.config.thresholds;
        let mut ready_since: Option<f64> = None;
        let mut said: Option<u32> = None;
        let mut warned = (false, false);
        loop {
            let now = self.transport.now_s();
            self.actions_due(actions, t0, now)?;
            let state = self.recording.telemetry.last().map(|s| s.value);
            let posture = state.is_some_and(|s| previous.posture.holds(&s, th));
            let charged =
                !charge || state.is_some_and(|s| s.legs.iter().all(|l| l.phase == Phase::Charged));
            let late = now - previous.due_s;
            if !posture {
                let what = format!(
                    "{} after {}: {}",
                    previous.posture.describe(th),
                    previous.after,
                    describe_knees(state)
                );
                if late >= bounds.movement_stop_s {
                    return Err(SessionError::MovementNotSeen(format!(
                        "{what}, {:.1} s past its scripted end (cues.movement_stop_s = {})",
                        late, bounds.movement_stop_s
                    )));
                }
                if late >= bounds.movement_warn_s && !warned.0 {
                    warned.0 = true;
                    tracing::warn!(target: "operator", "{what}");
                    self.say(&format!(
                        "!!! not seen yet: {what}; stopping in {:.0} s",
                        bounds.movement_stop_s - late
                    ));
                }
            } else if !charged {
                let what = format!("both legs charged: {}", describe_device(state));
                if late >= bounds.charge_stop_s {
                    return Err(SessionError::MovementNotSeen(format!(
                        "{what}, {:.1} s past the rise's scripted time (cues.charge_stop_s = {})",
                        late, bounds.charge_stop_s
                    )));
                }
                if late >= bounds.charge_warn_s && !warned.1 {
                    warned.1 = true;
                    tracing::warn!(target: "operator", "waiting for {what}");
                    self.say(&format!(
                        "!!! still waiting for {what}; stopping in {:.0} s",
                        bounds.charge_stop_s - late
                    ));
                }
            }
            let mut wake = now + WAKE_S;
            if posture && charged {
                let since = *ready_since.get_or_insert(now);
                let at = previous.due_s.max(since + lead);
                if now >= at {
                    return Ok(now);
                }
                if let Some(m) = next
                    && lead > 0.0
                {
                    let whole = (at - now).ceil() as u32;
                    if (1..=COUNTDOWN_S).contains(&whole) && said != Some(whole) {
                        said = Some(whole);
                        self.say(&format!("    {} in {whole} s", motion_name(m.motion)));
                    }
                }
                wake = wake.min(at);
            } else if ready_since.take().is_some() && said.is_some() {
                said = None;
                self.say("    wait: the device is not ready any more");
            }
            self.pump(wake.min(self.next_heartbeat_s()).max(now))?;
            self.heartbeat_if_due()?;
        }
    }

    fn next_heartbeat_s(&self) -> f64 {
        let due = self.last_sent_s + HEARTBEAT_PERIOD_MS as f64 * 1e-3 / 2.0;
        due.max(self.silent_until_s)
    }

    /// Sends a heartbeat when one is due (half the heartbeat period after the last frame).
    pub fn heartbeat_if_due(&mut self) -> Result<(), SessionError> {
        let now = self.transport.now_s();
        if now >= self.next_heartbeat_s() {
            self.send(Command::Heartbeat)?;
        }
        Ok(())
    }

    fn cue(&mut self, motion: Motion, duration_s: f64) -> Result<(), SessionError> {
        let t = self.transport.now_s();
        self.trace.write(&Record::Cue {
            t,
            motion: motion_name(motion).to_string(),
            duration_s,
        })?;
        self.to_live(|| LiveItem::Host {
            t_s: t,
            kind: "cue",
            detail: format!("{} over {duration_s} s", motion_name(motion)),
        });
        if let Some(sim) = self.transport.simulator() {
            let command = SimCommand::Cue(Cue {
                legs: Legs::Both,
                motion,
                duration_ms: (duration_s * 1e3).round() as u32,
            });
            let reply = sim.request(command)?;
            self.trace.write(&Record::Sim { t, command, reply })?;
            if let SimReply::Nack { reason, .. } = reply {
                return Err(SessionError::Transport(TransportError::Simulator(format!(
                    "cue refused: {reason:?}"
                ))));
            }
        } else {
            tracing::info!(target: "operator", "{} now, for {duration_s:.1} s", motion_name(motion));
            if let Some(o) = self.operator.as_deref_mut() {
                o.cue(motion, duration_s);
            }
        }
        Ok(())
    }

    fn act(&mut self, action: Action) -> Result<(), SessionError> {
        let t = self.transport.now_s();
        self.trace.write(&Record::Action {
            t,
            action: format!("{action:?}"),
        })?;
        self.to_live(|| LiveItem::Host {
            t_s: t,
            kind: "action",
            detail: format!("{action:?}"),
        });
        match action {
            Action::InjectFault(fault) => self.sim(SimCommand::InjectFault(fault)).map(|_| ())?,
            Action::ClearPlantFaults => self.sim(SimCommand::ClearFaults).map(|_| ())?,
            Action::CutLink { duration_s } => self
                .sim(SimCommand::CutLink {
                    duration_ms: (duration_s * 1e3).round() as u32,
                })
                .map(|_| ())?,
            Action::SilenceHost { duration_s } => self.silent_until_s = t + duration_s,
            Action::EmergencyStop => self.timeline_command(Command::EmergencyStop)?,
            Action::ClearFault => self.timeline_command(Command::ClearFault)?,
            Action::Disarm => self.timeline_command(Command::Disarm)?,
            Action::Arm => self.timeline_command(Command::Arm)?,
            Action::SetSetpoint { setpoint_pa } => {
                let mut config = self.current_config();
                config.pressure_setpoint_pa = setpoint_pa;
                self.timeline_command(Command::Disarm)?;
                self.timeline_command(Command::Configure(config))?;
                self.timeline_command(Command::Arm)?;
            }
        }
        Ok(())
    }

    fn current_config(&self) -> Config {
        self.last_config
    }

    /// A request on the simulator's control channel, traced; an error on a target without.
    pub fn sim(&mut self, command: SimCommand) -> Result<SimReply, SessionError> {
        let t = self.transport.now_s();
        let sim = self
            .transport
            .simulator()
            .ok_or_else(|| TransportError::Simulator("this target has no simulator".into()))?;
        let reply = sim.request(command)?;
        self.trace.write(&Record::Sim { t, command, reply })?;
        Ok(reply)
    }

    /// A command during the timeline: a refusal is recorded for the expectations, not fatal.
    fn timeline_command(&mut self, command: Command) -> Result<(), SessionError> {
        let answer = self.request(command, "a scenario action")?;
        if let DeviceMessage::Nack { reason, .. } = answer {
            self.recording.refusals.push(Refusal {
                t: self.transport.now_s(),
                command,
                reason,
            });
        }
        Ok(())
    }

    /// Disarms and selects unassisted mode: every valve de-energised, pump off.
    pub fn make_safe(&mut self) -> Result<(), SessionError> {
        self.silent_until_s = f64::NEG_INFINITY;
        let was = std::mem::take(&mut self.interrupt);
        self.ending = true;
        let r = self
            .request(Command::Disarm, "disarm")
            .and_then(|_| self.request(Command::SetMode(Mode::Unassisted), "unassisted mode"))
            .map(|_| ());
        self.ending = false;
        self.interrupt = was;
        r
    }

    /// Sends a request and waits for its answer, resending on timeout.
    pub fn request(&mut self, command: Command, what: &str) -> Result<DeviceMessage, SessionError> {
        for attempt in 0..REQUEST_ATTEMPTS {
            if attempt > 0 {
                self.recording.retries += 1;
            }
            let id = self.send(command)?;
            let deadline = self.transport.now_s() + REPLY_TIMEOUT_S;
            loop {
                if let Some(pos) = self.answers.iter().position(|(rid, _)| *rid == id) {
                    return Ok(self.answers.swap_remove(pos).1);
                }
                let now = self.transport.now_s();
                if now >= deadline {
                    break;
                }
                // Waiting for an answer that a damaged link may have lost must not starve
                // the device's watchdog, a hello's reply included: the hello may have opened
                // the session and only its reply been lost (a heartbeat is never answered,
                // and ignored before a session, WIRE.md §5).
                self.heartbeat_if_due()?;
                self.pump(deadline.min(now + 0.005))?;
            }
        }
        Err(SessionError::NoAnswer {
            what: what.to_string(),
            attempts: REQUEST_ATTEMPTS,
            timeout_s: REPLY_TIMEOUT_S,
        })
    }

    /// Sends one command; returns its request id.
    pub fn send(&mut self, command: Command) -> Result<u16, SessionError> {
        let request_id = self.next_request_id;
        self.next_request_id = self.next_request_id.wrapping_add(1).max(1);
        if let Command::Configure(c) = command {
            self.last_config = c;
        }
        let message = HostToDevice {
            request_id,
            command,
        };
        let wire = frame::Frame::new(&message).expect("host messages fit a frame");
        let t = self.transport.now_s();
        self.transport.send(wire.as_bytes())?;
        self.last_sent_s = t;
        self.trace.write(&Record::Frame {
            t,
            dir: Direction::Tx,
            hex: trace::hex(wire.as_bytes()),
        })?;
        self.trace.write(&Record::Sent { t, message })?;
        Ok(request_id)
    }

    /// Waits until `until_s` on the transport's clock, decoding and recording what arrives.
    pub fn pump(&mut self, until_s: f64) -> Result<(), SessionError> {
        if self.interrupt.raised() {
            return Err(SessionError::Interrupted);
        }
        if !self.ending
            && let Some(o) = self.operator.as_deref_mut()
            && o.stop_requested()
        {
            return Err(SessionError::Stopped);
        }
        loop {
            self.rx.clear();
            let mut rx = std::mem::take(&mut self.rx);
            self.transport.wait(until_s, &mut rx)?;
            let t = self.transport.now_s();
            for &byte in &rx {
                self.raw.push(byte);
                if byte == frame::DELIMITER {
                    self.frame_ended(t)?;
                }
            }
            self.rx = rx;
            self.trace.flush_due()?;
            if t >= until_s || self.interrupt.raised() {
                return Ok(());
            }
        }
    }

    fn frame_ended(&mut self, t: f64) -> Result<(), SessionError> {
        let raw = std::mem::take(&mut self.raw);
        let mut input = raw.as_slice();
        let mut decoded = Vec::new();
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Error { error, rest } => {
                    decoded.push(Err(error));
                    input = rest;
                }
                Feed::Message { message, rest } => {
                    decoded.push(Ok(message));
                    input = rest;
                }
            }
        }
        // A frame that is one telemetry message, the bulk of a trace, is one compact line.
        if let [Ok(message)] = decoded.as_slice()
            && matches!(message.message, DeviceMessage::Telemetry(_))
        {
            let message = *message;
            self.trace.write(&Record::Telemetry(TelemetryFrame {
                t,
                hex: trace::hex(&raw),
                message,
            }))?;
            self.received(t, message, false)?;
        } else {
            if raw.len() > 1 {
                self.trace.write(&Record::Frame {
                    t,
                    dir: Direction::Rx,
                    hex: trace::hex(&raw),
                })?;
            }
            for d in decoded {
                match d {
                    Err(error) => {
                        self.recording.rejected_frames += 1;
                        self.trace.write(&Record::RxError {
                            t,
                            error: trace::decode_error_name(error).to_string(),
                        })?;
                    }
                    Ok(message) => self.received(t, message, true)?,
                }
            }
        }
        self.raw = raw;
        self.raw.clear();
        Ok(())
    }

    /// Records a device message; `traced`: write its `received` line (a compact telemetry
    /// line already holds it).
    fn received(
        &mut self,
        t: f64,
        message: DeviceToHost,
        traced: bool,
    ) -> Result<(), SessionError> {
        if let Some(last) = self.last_seq {
            let gap = message.seq.wrapping_sub(last).wrapping_sub(1);
            // A hello restarts the device's numbering; do not count that as loss.
            if !matches!(message.message, DeviceMessage::HelloReply(_)) {
                self.recording.lost_frames += gap as u64;
            }
        }
        self.last_seq = Some(message.seq);
        if traced {
            self.trace.write(&Record::Received { t, message })?;
        }
        match message.message {
            DeviceMessage::Telemetry(value) => {
                self.to_live(|| LiveItem::Telemetry {
                    t_s: t,
                    seq: message.seq,
                    telemetry: value,
                });
                self.recording.telemetry.push(Timed { t, value });
            }
            DeviceMessage::Event(value) => {
                self.to_live(|| LiveItem::Event {
                    t_s: t,
                    event: value,
                });
                self.recording.events.push(Timed { t, value });
            }
            answer => {
                if let Some(request_id) = answer.request_id() {
                    self.answers.push((request_id, answer));
                }
            }
        }
        Ok(())
    }
}

/// A posture of both legs, by the scenario's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Posture {
    /// Both knees above the seated angle.
    Seated,
    /// Both knees below the standing angle.
    Standing,
}

impl Posture {
    /// Where a movement leaves the subject.
    fn after(m: Motion) -> Posture {
        match m {
            Motion::Sit | Motion::SitDown => Posture::Seated,
            Motion::Stand | Motion::StandUp => Posture::Standing,
        }
    }

    fn holds(self, s: &Telemetry, th: Thresholds) -> bool {
        s.legs.iter().all(|l| match self {
            Posture::Seated => l.knee_angle_mrad > th.seated_angle_mrad,
            Posture::Standing => l.knee_angle_mrad < th.standing_angle_mrad,
        })
    }

    fn describe(self, th: Thresholds) -> String {
        let deg = |mrad: i16| units::deg_from_rad(f64::from(mrad) * 1e-3);
        match self {
            Posture::Seated => format!(
                "seated (both knees above {:.1}°)",
                deg(th.seated_angle_mrad)
            ),
            Posture::Standing => format!(
                "standing (both knees below {:.1}°)",
                deg(th.standing_angle_mrad)
            ),
        }
    }
}

/// The posture the cues wait for, after which movement, due when.
struct Expected {
    posture: Posture,
    after: String,
    due_s: f64,
}

fn describe_knees(state: Option<Telemetry>) -> String {
    match state {
        None => "no telemetry".into(),
        Some(s) => format!(
            "knees left {:.0}°, right {:.0}°",
            units::deg_from_rad(f64::from(s.legs[0].knee_angle_mrad) * 1e-3),
            units::deg_from_rad(f64::from(s.legs[1].knee_angle_mrad) * 1e-3)
        ),
    }
}

fn describe_device(state: Option<Telemetry>) -> String {
    match state {
        None => "no telemetry".into(),
        Some(s) => {
            let faults: Vec<&str> = kneexo_protocol::types::Fault::ALL
                .into_iter()
                .filter(|f| s.faults.contains(*f))
                .map(fault_name)
                .collect();
            format!(
                "phases left {}, right {}, faults {}",
                phase_name(s.legs[0].phase),
                phase_name(s.legs[1].phase),
                if faults.is_empty() {
                    "none".into()
                } else {
                    faults.join(", ")
                }
            )
        }
    }
}

/// Scenario name of a movement.
pub fn motion_name(m: Motion) -> &'static str {
    match m {
        Motion::Sit => "sit",
        Motion::StandUp => "stand_up",
        Motion::Stand => "stand",
        Motion::SitDown => "sit_down",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::targets::sim::SimTarget;
    use crate::targets::transport::SimulatorChannel;
    use crate::trace::{Header, Trace};

    /// The simulator, with Ctrl-C pressed once its clock passes `at_s`.
    struct InterruptAt {
        inner: SimTarget,
        at_s: f64,
        flag: Interrupt,
    }

    impl Transport for InterruptAt {
        fn describe(&self) -> String {
            self.inner.describe()
        }
        fn now_s(&self) -> f64 {
            self.inner.now_s()
        }
        fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
            self.inner.send(bytes)
        }
        fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
            self.inner.wait(until_s, rx)?;
            if self.inner.now_s() >= self.at_s {
                self.flag.raise();
            }
            Ok(())
        }
        fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
            self.inner.simulator()
        }
    }

    const SCENARIO: &str = r#"
[scenario]
name = "interrupted"
[[motion]]
sit_s = 30.0
[[motion]]
stand_up_s = 2.0
"#;

    #[test]
    fn ctrl_c_mid_session_leaves_the_device_disarmed_unassisted_and_safe() {
        let scenario =
            Scenario::parse(SCENARIO, "i.toml", kneexo_firmware::DEFAULT_CONFIG).unwrap();
        let flag = Interrupt::new();
        let mut transport = InterruptAt {
            inner: SimTarget::new(&scenario.sim, 1).unwrap(),
            at_s: 5.0,
            flag: flag.clone(),
        };
        let path =
            std::env::temp_dir().join(format!("kneexo-interrupt-{}.jsonl", std::process::id()));
        let header = Header {
            format: crate::trace::FORMAT.into(),
            format_version: crate::trace::FORMAT_VERSION,
            scenario: scenario.name.clone(),
            scenario_file: "i.toml".into(),
            scenario_source: SCENARIO.into(),
            target: "sim".into(),
            seed: 1,
            harness_version: "test".into(),
            protocol_version: kneexo_protocol::PROTOCOL_VERSION,
            schema_id: kneexo_protocol::SCHEMA_ID,
            started_unix_s: None,
            firmware_sha256: None,
            emulator: None,
            unlike_sim: Vec::new(),
            identified: Vec::new(),
        };
        let mut trace = TraceWriter::create(&path, header).unwrap();
        let result = Session::new(&mut transport, &mut trace, flag).run(&scenario);
        assert!(
            matches!(result, Err(SessionError::Interrupted)),
            "{result:?}"
        );
        drop(trace);
        let exo = transport.inner.exo();
        // The pump was running at 5 s (first charge); now everything is off and vented.
        assert!(!exo.controller().armed());
        assert_eq!(exo.controller().mode(), Mode::Unassisted);
        assert!(exo.controller().actuators().is_safe());
        let t = Trace::read(&path).unwrap();
        let disarm_sent = t.records.iter().any(|r| {
            matches!(r, Record::Sent { t, message } if *t >= 5.0 && message.command == Command::Disarm)
        });
        assert!(
            disarm_sent,
            "the harness disarmed after Ctrl-C, and the trace shows it"
        );
        let _ = std::fs::remove_file(path);
    }
}

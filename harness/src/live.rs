//! The live view of a session as it goes: telemetry with its derived signals, the phase of
//! each leg, events, cues and actions, and the verdicts, published to Foxglove over its
//! WebSocket protocol (the Foxglove SDK's server on its own tokio runtime), and a one-line
//! status on the terminal for a person at the bench.
//!
//! The lock-step session and the paced serve loop stay synchronous: they hand what they see
//! to [`LiveTap::send`], which puts it on a bounded channel and never blocks (when the
//! channel is full the item is dropped and counted). A thread of this module takes the
//! items, derives the signals, encodes them as JSON and logs them to the Foxglove channels,
//! and redraws the status line. Every channel carries a JSON schema, so Foxglove's panels
//! show the fields without configuration.
//!
//! Topics: `/telemetry` (the columns of [`crate::trace::derived`], as the MCAP export),
//! `/phase` (per sample: each leg's phase and the paper's state number, mode, armed),
//! `/events` (the event rows of the exports), `/verdicts`, `/session` (scenario, target,
//! the torque's provenance and, on an emulated board, the firmware's SHA-256, the emulator
//! and how the run differs from the simulator's, when a run begins).

use std::io::{IsTerminal as _, Write as _};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::{Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use kneexo_plant_sim::Params;
use kneexo_protocol::{Decoder, DeviceMessage, DeviceToHost, Event, Feed, Leg, Mode, Telemetry};

use crate::scenario::phase_name;
use crate::trace::Header;
use crate::trace::derived::{self, Deriver, Kind, Sample, Value, circled, paper_state};
use crate::trace::export::{self, EventRow, event_row};

/// The Foxglove app's default WebSocket address.
pub const DEFAULT_ADDR: SocketAddr = SocketAddr::V4(std::net::SocketAddrV4::new(
    std::net::Ipv4Addr::LOCALHOST,
    8765,
));
/// Items the channel holds before it drops new ones (about 20 s of telemetry at 100 Hz).
pub const QUEUE: usize = 2048;
/// Longest the status line waits between redraws.
const STATUS_EVERY: Duration = Duration::from_millis(100);

/// Errors of the live view.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// A non-loopback address without the flag that allows it.
    #[error(
        "{0}: the live view listens on a loopback address unless --live-allow-remote says otherwise (anyone who reaches {0} could watch the session)"
    )]
    NotLoopback(SocketAddr),
    /// The Foxglove server did not start.
    #[error("live view on {addr}: {message}")]
    Server {
        /// Where it was to listen.
        addr: SocketAddr,
        /// Why.
        message: String,
    },
    /// The derived signals' plant model could not be built.
    #[error(transparent)]
    Derive(#[from] derived::DeriveError),
}

/// What a session or a server hands the live view.
#[derive(Debug, Clone)]
pub enum LiveItem {
    /// A run begins: its trace header (scenario, target, and the plant for the torque).
    Begin(Box<Header>),
    /// A telemetry message, with host time (s) and sequence number.
    Telemetry {
        /// Host time, s.
        t_s: f64,
        /// Frame sequence number.
        seq: u16,
        /// The message.
        telemetry: Telemetry,
    },
    /// A device event, with host time (s).
    Event {
        /// Host time, s.
        t_s: f64,
        /// The event.
        event: Event,
    },
    /// Bytes from the device as a host receives them (the serve loop's view); decoded here.
    Bytes {
        /// Host time, s.
        t_s: f64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// A cue to the subject or a scenario action.
    Host {
        /// Host time, s.
        t_s: f64,
        /// `cue` or `action`.
        kind: &'static str,
        /// What, readable.
        detail: String,
    },
    /// A line for the operator, printed above the status line.
    Say(String),
    /// One expectation's outcome.
    Verdict {
        /// The expectation's label.
        label: String,
        /// Where the scenario states it.
        location: String,
        /// Whether it held.
        passed: bool,
        /// Measured against expected.
        detail: String,
    },
}

/// The session's end of the live view: cheap to clone, never blocks.
#[derive(Debug, Clone)]
pub struct LiveTap {
    tx: SyncSender<Msg>,
    dropped: Arc<AtomicU64>,
}

#[derive(Debug)]
enum Msg {
    Item(LiveItem),
    End,
}

impl LiveTap {
    /// Hands an item to the live view; drops it (and counts it) when the queue is full.
    pub fn send(&self, item: LiveItem) {
        if let Err(TrySendError::Full(_)) = self.tx.try_send(Msg::Item(item)) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// How to run the live view.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Publish to Foxglove on this address (`None`: the status line only).
    pub publish: Option<SocketAddr>,
    /// Whether a non-loopback `publish` address is allowed.
    pub allow_remote: bool,
    /// Draw the one-line status on stderr (only when stderr is a terminal).
    pub status_line: bool,
    /// The plant whose geometry gives the torque until a [`LiveItem::Begin`] names the
    /// scenario's.
    pub params: Params,
}

/// A running live view.
pub struct Live {
    tap: LiveTap,
    thread: Option<JoinHandle<()>>,
    server: Option<WebSocketServerHandle>,
    addr: Option<SocketAddr>,
}

impl Live {
    /// Starts the Foxglove server (if asked) and the thread that feeds it.
    pub fn start(options: LiveOptions) -> Result<Live, LiveError> {
        let deriver = Deriver::for_params(options.params.clone())?;
        let (server, addr, channels) = match options.publish {
            Some(addr) => {
                if !addr.ip().is_loopback() && !options.allow_remote {
                    return Err(LiveError::NotLoopback(addr));
                }
                let context = Context::new();
                let channels = Channels::new(&context).map_err(|e| LiveError::Server {
                    addr,
                    message: e.to_string(),
                })?;
                let server = WebSocketServer::new()
                    .name("kneexo")
                    .message_backlog_size(4 * QUEUE)
                    .bind(addr.ip().to_string(), addr.port())
                    .context(&context)
                    .start_blocking()
                    .map_err(|e| LiveError::Server {
                        addr,
                        message: e.to_string(),
                    })?;
                let bound = SocketAddr::new(addr.ip(), server.port());
                (Some(server), Some(bound), Some(channels))
            }
            None => (None, None, None),
        };
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let status = options.status_line && std::io::stderr().is_terminal();
        let mut worker = Worker {
            deriver,
            channels,
            status: status.then(Status::default),
            decoder: Decoder::new(),
            json: String::new(),
            dropped: dropped.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("kneexo-live".into())
            .spawn(move || worker.run(rx))
            .map_err(|e| LiveError::Server {
                addr: options.publish.unwrap_or(DEFAULT_ADDR),
                message: format!("cannot start the live view's thread: {e}"),
            })?;
        Ok(Live {
            tap: LiveTap { tx, dropped },
            thread: Some(thread),
            server,
            addr,
        })
    }

    /// The tap to hand to a session or a server.
    pub fn tap(&self) -> LiveTap {
        self.tap.clone()
    }

    /// Where Foxglove connects (`ws://ADDR`), with the port the server really bound.
    pub fn addr(&self) -> Option<SocketAddr> {
        self.addr
    }

    /// Publishes what is queued, clears the status line and stops the server.
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        // Blocking send: the end marker waits behind what is queued.
        let _ = self.tap.tx.send(Msg::End);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The Foxglove channels.
struct Channels {
    /// Held for the server's and the channels' sake: they refer to it weakly.
    _context: Arc<Context>,
    telemetry: Arc<RawChannel>,
    phase: Arc<RawChannel>,
    events: Arc<RawChannel>,
    verdicts: Arc<RawChannel>,
    session: Arc<RawChannel>,
}

/// The `/phase` fields: name, type, meaning.
const PHASE_FIELDS: [(&str, Kind, &str); 8] = [
    ("t_s", Kind::Number, "host time, s"),
    ("device_time_s", Kind::Number, "device time, s since boot"),
    ("left_phase", Kind::Text, "left leg's controller phase"),
    (
        "left_state",
        Kind::OptionalInteger,
        "left leg's state 1-7 as the paper numbers them",
    ),
    ("right_phase", Kind::Text, "right leg's controller phase"),
    (
        "right_state",
        Kind::OptionalInteger,
        "right leg's state 1-7 as the paper numbers them",
    ),
    ("mode", Kind::Text, "assisted, unassisted or bench"),
    ("armed", Kind::Flag, "armed"),
];

const VERDICT_FIELDS: [(&str, Kind, &str); 4] = [
    ("label", Kind::Text, "the expectation"),
    ("location", Kind::Text, "FILE:LINE:COL of the expectation"),
    ("passed", Kind::Flag, "whether it held"),
    ("detail", Kind::Text, "measured against expected"),
];

/// With [`export::FIRMWARE_FIELDS`] after them.
const SESSION_FIELDS: [(&str, Kind, &str); 4] = [
    ("scenario", Kind::Text, "scenario name"),
    ("scenario_file", Kind::Text, "scenario file as given"),
    ("target", Kind::Text, "where the session runs"),
    (
        "torque_provenance",
        Kind::Text,
        "how the torque is computed",
    ),
];

impl Channels {
    fn new(context: &Arc<Context>) -> Result<Channels, foxglove::FoxgloveError> {
        let channel = |topic: &str, name: &str, about: &str, fields: Vec<(&str, Kind, &str)>| {
            let schema = export::object_schema(name, about, fields.into_iter());
            context
                .channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", schema))
                .build_raw()
        };
        Ok(Channels {
            _context: context.clone(),
            telemetry: channel(
                "/telemetry",
                "kneexo.Telemetry",
                "one telemetry sample with its derived signals",
                derived::columns()
                    .map(|c| (c.name, c.kind, c.description))
                    .collect(),
            )?,
            phase: channel(
                "/phase",
                "kneexo.Phase",
                "each leg's phase and the paper's state number",
                PHASE_FIELDS.to_vec(),
            )?,
            events: channel(
                "/events",
                "kneexo.Event",
                "a device event, a cue to the subject or a scenario action",
                export::event_fields().collect(),
            )?,
            verdicts: channel(
                "/verdicts",
                "kneexo.Verdict",
                "one expectation's outcome",
                VERDICT_FIELDS.to_vec(),
            )?,
            session: channel(
                "/session",
                "kneexo.Session",
                "what runs, where, and how the torque is computed",
                SESSION_FIELDS
                    .iter()
                    .chain(&export::FIRMWARE_FIELDS)
                    .copied()
                    .collect(),
            )?,
        })
    }
}

/// What the status line shows.
#[derive(Debug, Default)]
struct Status {
    last: Option<Sample>,
    last_event: Option<String>,
    shown: bool,
    drawn_at: Option<Instant>,
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Assisted => "assisted",
        Mode::Unassisted => "unassisted",
        Mode::Bench => "bench",
    }
}

impl Status {
    fn line(&self) -> Option<String> {
        let s = self.last.as_ref()?;
        let leg = |leg: Leg| {
            let p = s.phase(leg);
            match paper_state(p) {
                Some(n) => format!("{} {}", circled(n), phase_name(p)),
                None => phase_name(p).to_string(),
            }
        };
        Some(format!(
            "{:>7.1} s  {}{}  L {}  R {}  {:.2} bar  pump {}  last: {}",
            s.t_s,
            mode_name(s.telemetry.mode),
            if s.telemetry.armed { " armed" } else { "" },
            leg(Leg::Left),
            leg(Leg::Right),
            s.manifold_bar_gauge(),
            if s.pump_on() { "on" } else { "off" },
            self.last_event.as_deref().unwrap_or("–")
        ))
    }

    fn draw(&mut self, force: bool) {
        if !force && self.drawn_at.is_some_and(|t| t.elapsed() < STATUS_EVERY) {
            return;
        }
        if let Some(line) = self.line() {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K{line}");
            let _ = err.flush();
            self.shown = true;
            self.drawn_at = Some(Instant::now());
        }
    }

    fn clear(&mut self) {
        if self.shown {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K");
            let _ = err.flush();
            self.shown = false;
        }
    }
}

/// Describes an event for the status line.
fn short(row: &EventRow) -> String {
    match (row.kind, row.leg, &row.from, &row.to) {
        ("phase_changed", Some(leg), Some(from), Some(to)) => format!("{leg} {from} → {to}"),
        (kind, _, _, _) if row.detail.is_empty() => kind.to_string(),
        (kind, _, _, _) => format!("{kind} {}", row.detail),
    }
}

struct Worker {
    deriver: Deriver,
    channels: Option<Channels>,
    status: Option<Status>,
    decoder: Decoder<DeviceToHost>,
    json: String,
    dropped: Arc<AtomicU64>,
}

impl Worker {
    fn run(&mut self, rx: Receiver<Msg>) {
        loop {
            match rx.recv_timeout(STATUS_EVERY) {
                Ok(Msg::Item(item)) => self.take(item),
                Ok(Msg::End) | Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if let Some(s) = &mut self.status {
                s.draw(false);
            }
        }
        if let Some(s) = &mut self.status {
            s.clear();
        }
        let dropped = self.dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!(dropped, "the live view fell behind and dropped items");
        }
    }

    fn take(&mut self, item: LiveItem) {
        match item {
            LiveItem::Begin(header) => {
                match Deriver::for_header(&header) {
                    Ok(d) => self.deriver = d,
                    Err(e) => tracing::warn!("live view: {e}; the torque keeps the defaults"),
                }
                let fields = [
                    ("scenario", Value::Text(header.scenario.clone())),
                    ("scenario_file", Value::Text(header.scenario_file.clone())),
                    ("target", Value::Text(header.target.clone())),
                    ("torque_provenance", Value::Text(self.deriver.provenance())),
                ];
                self.publish(
                    |c| &c.session,
                    fields.into_iter().chain(export::firmware_values(&header)),
                );
            }
            LiveItem::Telemetry {
                t_s,
                seq,
                telemetry,
            } => self.telemetry(t_s, seq, telemetry),
            LiveItem::Event { t_s, event } => self.event(event_row(t_s, &event)),
            LiveItem::Bytes { t_s, bytes } => self.bytes(t_s, &bytes),
            LiveItem::Host { t_s, kind, detail } => self.event(EventRow {
                t_s,
                source: "host",
                kind,
                detail,
                ..EventRow::default()
            }),
            LiveItem::Say(text) => {
                if let Some(s) = &mut self.status {
                    s.clear();
                }
                eprintln!("{text}");
                if let Some(s) = &mut self.status {
                    s.draw(true);
                }
            }
            LiveItem::Verdict {
                label,
                location,
                passed,
                detail,
            } => {
                let fields = [
                    ("label", Value::Text(label)),
                    ("location", Value::Text(location)),
                    ("passed", Value::Flag(passed)),
                    ("detail", Value::Text(detail)),
                ];
                self.publish(|c| &c.verdicts, fields.into_iter());
            }
        }
    }

    fn publish<'a>(
        &mut self,
        channel: impl Fn(&Channels) -> &Arc<RawChannel>,
        fields: impl Iterator<Item = (&'a str, Value)>,
    ) {
        if let Some(c) = &self.channels {
            let ch = channel(c);
            if ch.has_sinks() {
                export::json_object(fields, &mut self.json);
                ch.log(self.json.as_bytes());
            }
        }
    }

    fn telemetry(&mut self, t_s: f64, seq: u16, telemetry: Telemetry) {
        let s = self.deriver.sample(t_s, seq, telemetry);
        self.publish(
            |c| &c.telemetry,
            derived::columns().map(|c| (c.name, (c.get)(&s))),
        );
        let state = |leg: Leg| {
            paper_state(s.phase(leg)).map_or(Value::Missing, |n| Value::Integer(n.into()))
        };
        let fields = [
            ("t_s", Value::Number(t_s)),
            ("device_time_s", Value::Number(s.device_time_s())),
            (
                "left_phase",
                Value::Text(phase_name(s.phase(Leg::Left)).into()),
            ),
            ("left_state", state(Leg::Left)),
            (
                "right_phase",
                Value::Text(phase_name(s.phase(Leg::Right)).into()),
            ),
            ("right_state", state(Leg::Right)),
            ("mode", Value::Text(mode_name(telemetry.mode).into())),
            ("armed", Value::Flag(telemetry.armed)),
        ];
        self.publish(|c| &c.phase, fields.into_iter());
        if let Some(st) = &mut self.status {
            st.last = Some(s);
        }
    }

    fn event(&mut self, row: EventRow) {
        if let Some(st) = &mut self.status {
            st.last_event = Some(format!("{} at {:.1} s", short(&row), row.t_s));
        }
        let fields: Vec<(&str, Value)> = export::event_values(&row).collect();
        self.publish(|c| &c.events, fields.into_iter());
    }

    fn bytes(&mut self, t_s: f64, bytes: &[u8]) {
        let mut input = bytes;
        let mut messages = Vec::new();
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Error { rest, .. } => input = rest,
                Feed::Message { message, rest } => {
                    messages.push(message);
                    input = rest;
                }
            }
        }
        for m in messages {
            match m.message {
                DeviceMessage::Telemetry(t) => self.telemetry(t_s, m.seq, t),
                DeviceMessage::Event(e) => self.event(event_row(t_s, &e)),
                _ => {}
            }
        }
    }
}

/// An operator whose lines are printed by the live view, above its status line, so that
/// the line being redrawn does not overwrite them; the confirmation, the stop key and the
/// terminal stay the inner operator's.
pub struct AboveStatus<'a> {
    inner: &'a mut dyn crate::operator::Operator,
    tap: LiveTap,
}

impl<'a> AboveStatus<'a> {
    /// `inner`'s lines through `tap`.
    pub fn new(inner: &'a mut dyn crate::operator::Operator, tap: LiveTap) -> AboveStatus<'a> {
        AboveStatus { inner, tap }
    }
}

impl crate::operator::Operator for AboveStatus<'_> {
    fn say(&mut self, line: &str) {
        self.tap.send(LiveItem::Say(line.to_string()));
    }

    fn confirm(&mut self, question: &str) -> crate::operator::Confirmation {
        self.inner.confirm(question)
    }

    fn begin(&mut self) {
        self.inner.begin();
    }

    fn end(&mut self) {
        self.inner.end();
    }

    fn stop_requested(&mut self) -> bool {
        self.inner.stop_requested()
    }
}

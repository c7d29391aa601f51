//! Session traces: every frame in both directions with host time, the decoded messages, the
//! scenario, the identities of both ends and the device's sensor calibration
//! ([`Trace::calibration`]), and the verdicts, as JSON Lines (format: `docs/TRACE.md`).
//!
//! Each line is one [`Record`] in a `{"type": …, "data": …}` envelope. A telemetry frame,
//! the bulk of a trace, is one compact [`Record::Telemetry`] line holding only its bytes and
//! host time (decoded when read), which keeps an hour at 100 Hz below 100 MB. The writer hands
//! records to the operating system after the ones that matter most (device answers and
//! events, simulator requests, verdicts) and otherwise once they are [`FLUSH_INTERVAL`] old,
//! checked on every write and every time the session wakes (at least every 50 ms), so a crash
//! or SIGKILL loses at most the last 100 ms; the reader accepts a trace whose last line was
//! cut short and says so.

pub mod derived;
pub mod export;
pub mod plot;

pub mod snapshot;
pub mod tools;

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use kneexo_protocol::sim::{SimCommand, SimReply};
use kneexo_protocol::{
    CalibrationRecord, Command, DecodeError, DeviceMessage, DeviceToHost, HostToDevice,
    StoredCalibration,
};
use serde::{Deserialize, Serialize};

/// Trace format name, in the header.
pub const FORMAT: &str = "kneexo-trace";
/// Trace format version, in the header. Version 2 writes each telemetry frame as one compact
/// [`Record::Telemetry`] line instead of a `frame` and a `received` line; the reader takes
/// both versions.
pub const FORMAT_VERSION: u32 = 2;
/// The format versions the reader takes.
pub const READABLE_VERSIONS: [u32; 2] = [1, 2];
/// Longest wall time a written record waits for its flush while the session is awake; the
/// session wakes at least every 50 ms, so a crash loses at most the last 100 ms.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(50);

/// Which way a frame went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Host to device.
    Tx,
    /// Device to host.
    Rx,
}

/// The first record: what ran, where, with which software.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The scenario's name.
    pub scenario: String,
    /// The scenario file as given.
    pub scenario_file: String,
    /// The scenario file's full text.
    pub scenario_source: String,
    /// The target, as given on the command line (`sim`, `serial:/dev/ttyACM0@115200`, …).
    pub target: String,
    /// The simulator seed (ignored by hardware targets).
    pub seed: u64,
    /// kneexo-harness version.
    pub harness_version: String,
    /// The host's protocol version.
    pub protocol_version: u16,
    /// The host's schema id.
    pub schema_id: u32,
    /// Wall-clock start, Unix seconds; `None` on the simulator, whose traces are
    /// bit-identical for the same scenario and seed.
    pub started_unix_s: Option<u64>,
    /// SHA-256 of the firmware ELF, when the target runs it in an emulator (`avr:PATH`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub firmware_sha256: Option<String>,
    /// The emulator and the chip it emulates, on such a target.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub emulator: Option<String>,
    /// On such a target, how its run differs from one on the host simulator
    /// (`--target sim`): quantisation, step time, byte timing, a sentence each, as the
    /// report's "unlike sim" line says them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unlike_sim: Vec<String>,
    /// The identification results the scenario's `[sim] identified` named, as they were
    /// read: the plant's and the model's measured values.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub identified: Vec<crate::identify::result::Identified>,
}

/// One line of a trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", content = "data", rename_all = "snake_case")]
pub enum Record {
    /// Always first.
    Header(Header),
    /// A frame on the device link, as bytes (hex), with host time.
    Frame {
        /// Host time since the session opened, s.
        t: f64,
        /// Direction.
        dir: Direction,
        /// The bytes, delimiter included, in hex.
        hex: String,
    },
    /// Bytes from the device that did not form a frame.
    RxError {
        /// Host time, s.
        t: f64,
        /// What was wrong.
        error: String,
    },
    /// A decoded host message.
    Sent {
        /// Host time, s.
        t: f64,
        /// The message.
        message: HostToDevice,
    },
    /// A device frame that decoded into exactly one telemetry message: its bytes and host
    /// time on the line, the message decoded from them when read.
    Telemetry(TelemetryFrame),
    /// A decoded device message.
    Received {
        /// Host time, s.
        t: f64,
        /// The message.
        message: DeviceToHost,
    },
    /// A request on the simulator's control channel and its reply.
    Sim {
        /// Host time, s.
        t: f64,
        /// The request.
        command: SimCommand,
        /// The reply.
        reply: SimReply,
    },
    /// A cue to the subject (the simulator or the operator).
    Cue {
        /// Host time, s.
        t: f64,
        /// Movement, as in the scenario.
        motion: String,
        /// Duration, s.
        duration_s: f64,
    },
    /// A scenario action carried out.
    Action {
        /// Host time, s.
        t: f64,
        /// What, as debug text.
        action: String,
    },
    /// One expectation's outcome.
    Verdict {
        /// The expectation's label.
        label: String,
        /// Where the scenario states it.
        location: String,
        /// Whether it held.
        passed: bool,
        /// What was measured against what was expected.
        detail: String,
    },
    /// Always last in a trace that was closed.
    End {
        /// Host time, s.
        t: f64,
        /// `completed`, `interrupted`, `failed: …`.
        reason: String,
    },
}

impl Record {
    /// Whether the writer flushes right after this record.
    fn urgent(&self) -> bool {
        match self {
            Record::Header(_)
            | Record::Verdict { .. }
            | Record::End { .. }
            | Record::Sim { .. } => true,
            Record::Received { message, .. } => !matches!(
                message.message,
                kneexo_protocol::DeviceMessage::Telemetry(_)
            ),
            _ => false,
        }
    }
}

/// A telemetry frame as a trace line holds it: host time and the frame's bytes (hex); the
/// decoded message is rebuilt from the bytes when the line is read, so the line cannot
/// disagree with the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryFrame {
    /// Host time of arrival, s.
    pub t: f64,
    /// The frame's bytes, COBS-encoded, delimiter included, in hex.
    pub hex: String,
    /// The message decoded from [`TelemetryFrame::hex`].
    pub message: DeviceToHost,
}

#[derive(Serialize)]
struct TelemetryLineOut<'a> {
    t: f64,
    hex: &'a str,
}

#[derive(Deserialize)]
struct TelemetryLineIn {
    t: f64,
    hex: String,
}

impl Serialize for TelemetryFrame {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        TelemetryLineOut {
            t: self.t,
            hex: &self.hex,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for TelemetryFrame {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let line = TelemetryLineIn::deserialize(d)?;
        let bytes = unhex(&line.hex).ok_or_else(|| serde::de::Error::custom("bad hex"))?;
        let message = decode_frame(&bytes)
            .ok_or_else(|| serde::de::Error::custom("the bytes are not one device message"))?;
        Ok(TelemetryFrame {
            t: line.t,
            hex: line.hex,
            message,
        })
    }
}

/// The one device message a frame's bytes hold, if they hold exactly one.
pub fn decode_frame(bytes: &[u8]) -> Option<DeviceToHost> {
    let mut decoder = kneexo_protocol::Decoder::<DeviceToHost>::new();
    match decoder.feed(bytes) {
        kneexo_protocol::Feed::Message { message, rest: [] } => Some(message),
        _ => None,
    }
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

impl Record {
    /// The device message of a `received` or `telemetry` line, with its host time.
    pub fn device_message(&self) -> Option<(f64, &DeviceToHost)> {
        match self {
            Record::Received { t, message } => Some((*t, message)),
            Record::Telemetry(f) => Some((f.t, &f.message)),
            _ => None,
        }
    }
}

/// Errors of trace files.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line is not a record.
    #[error("{path}:{line}: not a trace record: {message}")]
    Malformed {
        /// The path.
        path: PathBuf,
        /// Line, from 1.
        line: usize,
        /// Why.
        message: String,
    },
    /// The file does not start with a header of a known format.
    #[error("{path}: not a kneexo trace (no `{FORMAT}` header of version 1 or {FORMAT_VERSION})")]
    NotATrace {
        /// The path.
        path: PathBuf,
    },
}

/// Appends records to a trace file as the session goes.
pub struct TraceWriter {
    out: BufWriter<File>,
    path: PathBuf,
    last_flush: Instant,
    dirty: bool,
}

impl TraceWriter {
    /// Creates (truncates) the trace file and writes the header.
    pub fn create(path: &Path, header: Header) -> Result<TraceWriter, TraceError> {
        let file = File::create(path).map_err(|source| TraceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut w = TraceWriter {
            out: BufWriter::with_capacity(64 * 1024, file),
            path: path.to_path_buf(),
            last_flush: Instant::now(),
            dirty: false,
        };
        w.write(&Record::Header(header))?;
        Ok(w)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one record.
    pub fn write(&mut self, record: &Record) -> Result<(), TraceError> {
        // Serializing these types cannot fail (no maps, no non-string keys); IO can.
        serde_json::to_writer(&mut self.out, record).map_err(|e| self.io(e.into()))?;
        self.out
            .write_all(b"\n")
            .map_err(|source| self.io(source))?;
        self.dirty = true;
        if record.urgent() {
            self.flush()?;
        }
        self.flush_due()
    }

    /// Flushes when something written is older than [`FLUSH_INTERVAL`]; the session calls it
    /// whenever it wakes, so records also reach the file while nothing new is written.
    pub fn flush_due(&mut self) -> Result<(), TraceError> {
        if self.dirty && self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands everything written so far to the operating system.
    pub fn flush(&mut self) -> Result<(), TraceError> {
        self.last_flush = Instant::now();
        self.dirty = false;
        self.out.flush().map_err(|source| self.io(source))
    }

    fn io(&self, source: std::io::Error) -> TraceError {
        TraceError::Io {
            path: self.path.clone(),
            source,
        }
    }
}

impl Drop for TraceWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// A trace read back.
#[derive(Debug, Clone)]
pub struct Trace {
    /// The header.
    pub header: Header,
    /// Every record after the header.
    pub records: Vec<Record>,
    /// Whether the last line was cut short (the writer died mid-line) and was dropped.
    pub truncated: bool,
    /// Whether the trace has its `end` record.
    pub closed: bool,
}

impl Trace {
    /// Reads a trace; a last line cut short is dropped and reported in [`Trace::truncated`].
    pub fn read(path: &Path) -> Result<Trace, TraceError> {
        let mut reader = TraceReader::open(path)?;
        let records = reader
            .by_ref()
            .collect::<Result<Vec<Record>, TraceError>>()?;
        let closed = matches!(records.last(), Some(Record::End { .. }));
        Ok(Trace {
            header: reader.header.clone(),
            records,
            truncated: reader.truncated,
            closed,
        })
    }

    /// The device's sensor calibration when the session began: what the device answered to
    /// the `ReadCalibration` after its hello, or the record of an acknowledged
    /// `WriteCalibration` after that, up to the first `Arm` sent. `None` for a trace of a
    /// harness that did not ask (before calibration was stored on the device).
    pub fn calibration(&self) -> Option<StoredCalibration> {
        let mut state = None;
        let mut writing: Option<(u16, CalibrationRecord)> = None;
        for r in &self.records {
            match r {
                Record::Sent { message, .. } => match message.command {
                    Command::Arm => break,
                    Command::WriteCalibration(record) => {
                        writing = Some((message.request_id, record));
                    }
                    _ => {}
                },
                Record::Received { message, .. } => match message.message {
                    DeviceMessage::Calibration { stored, .. } => state = Some(stored),
                    DeviceMessage::Ack { request_id } => {
                        if let Some((id, record)) = writing
                            && id == request_id
                        {
                            state = Some(StoredCalibration::Valid(record));
                            writing = None;
                        }
                    }
                    _ => {}
                },
                _ => {}
            }
        }
        state
    }
}

/// Reads a trace one record at a time, in bounded memory (the exports stream through it);
/// a last line cut short ends the iteration and sets [`TraceReader::truncated`].
pub struct TraceReader {
    /// The header.
    pub header: Header,
    /// Whether the last line was cut short and dropped (known once the iteration ended).
    pub truncated: bool,
    reader: BufReader<File>,
    path: PathBuf,
    line: String,
    line_no: usize,
    done: bool,
}

impl TraceReader {
    /// Opens a trace and reads its header.
    pub fn open(path: &Path) -> Result<TraceReader, TraceError> {
        let file = File::open(path).map_err(|source| TraceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let not_a_trace = || TraceError::NotATrace {
            path: path.to_path_buf(),
        };
        let mut reader = BufReader::with_capacity(256 * 1024, file);
        let mut line = String::new();
        reader
            .read_line(&mut line)
            .map_err(|source| TraceError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        let header = match serde_json::from_str::<Record>(&line) {
            Ok(Record::Header(h))
                if h.format == FORMAT && READABLE_VERSIONS.contains(&h.format_version) =>
            {
                h
            }
            _ => return Err(not_a_trace()),
        };
        Ok(TraceReader {
            header,
            truncated: false,
            reader,
            path: path.to_path_buf(),
            line,
            line_no: 1,
            done: false,
        })
    }
}

impl Iterator for TraceReader {
    type Item = Result<Record, TraceError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        self.line.clear();
        let n = match self.reader.read_line(&mut self.line) {
            Ok(n) => n,
            Err(source) => {
                self.done = true;
                return Some(Err(TraceError::Io {
                    path: self.path.clone(),
                    source,
                }));
            }
        };
        if n == 0 {
            self.done = true;
            return None;
        }
        self.line_no += 1;
        match serde_json::from_str::<Record>(&self.line) {
            Ok(r) => Some(Ok(r)),
            // Only the last line can lack its newline: the writer died in the middle of it.
            Err(_) if !self.line.ends_with('\n') => {
                self.truncated = true;
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(TraceError::Malformed {
                    path: self.path.clone(),
                    line: self.line_no,
                    message: e.to_string(),
                }))
            }
        }
    }
}

/// Hex of bytes, as frames are written.
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// The name of a decode error in traces.
pub fn decode_error_name(e: DecodeError) -> &'static str {
    match e {
        DecodeError::Cobs => "cobs",
        DecodeError::TooShort => "too_short",
        DecodeError::Crc => "crc",
        DecodeError::Payload => "payload",
        DecodeError::FrameTooLong => "frame_too_long",
        _ => "other",
    }
}

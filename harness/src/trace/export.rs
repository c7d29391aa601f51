//! Exports of a trace for the tools people already use: CSV (one flat row per telemetry
//! sample with units in the column names, and an events file) for pandas, Matlab or a
//! spreadsheet, and MCAP (topics `/telemetry`, `/events`, `/verdicts`, `/scenario`, each
//! with a JSON schema) for Foxglove. Both stream the trace record by record through
//! [`TraceReader`], so a one-hour trace exports in bounded memory.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use kneexo_protocol::{DeviceMessage, Event, EventKind, Leg};

use crate::scenario::{fault_name, phase_name};
use crate::trace::derived::{self, DeriveError, Deriver, Kind, Sample, Value, paper_state};
use crate::trace::{Header, Record, TraceError, TraceReader};

/// Errors of an export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The trace could not be read.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// The plant model for the derived signals could not be built.
    #[error(transparent)]
    Derive(#[from] DeriveError),
    /// An output file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: MCAP: {message}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Exported {
    /// Telemetry samples (rows, messages).
    pub telemetry: u64,
    /// Events (device events, cues, actions).
    pub events: u64,
    /// Verdicts.
    pub verdicts: u64,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// A number as the exports print it: integers without a point, others to 6 decimals with
/// trailing zeros dropped (below the resolution of every sensor).
pub fn number(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        return format!("{v:.0}");
    }
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

fn csv_cell(v: &Value, out: &mut String) {
    match v {
        Value::Number(x) => out.push_str(&number(*x)),
        Value::Integer(i) => {
            let _ = write!(out, "{i}");
        }
        Value::Flag(b) => out.push(if *b { '1' } else { '0' }),
        Value::Text(s) => csv_text(s, out),
        Value::Missing => {}
    }
}

fn csv_text(s: &str, out: &mut String) {
    if s.contains([',', '"', '\n']) {
        out.push('"');
        out.push_str(&s.replace('"', "\"\""));
        out.push('"');
    } else {
        out.push_str(s);
    }
}

fn json_cell(v: &Value, out: &mut String) {
    match v {
        Value::Number(x) => out.push_str(&number(*x)),
        Value::Integer(i) => {
            let _ = write!(out, "{i}");
        }
        Value::Flag(b) => out.push_str(if *b { "true" } else { "false" }),
        Value::Text(s) => out.push_str(&serde_json::Value::from(s.as_str()).to_string()),
        Value::Missing => out.push_str("null"),
    }
}

/// One event row: a device event, a cue or an action.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EventRow {
    /// Host time, s.
    pub t_s: f64,
    /// Device time, s (device events only).
    pub device_time_s: Option<f64>,
    /// `device` or `host`.
    pub source: &'static str,
    /// `phase_changed`, `fault_raised`, …, `cue`, `action`.
    pub kind: &'static str,
    /// `left` / `right` for a phase change.
    pub leg: Option<&'static str>,
    /// Phase (or mode) left.
    pub from: Option<String>,
    /// Phase (or mode) entered.
    pub to: Option<String>,
    /// The paper's state number left.
    pub from_state: Option<u8>,
    /// The paper's state number entered.
    pub to_state: Option<u8>,
    /// Why.
    pub cause: Option<String>,
    /// Anything else, readable.
    pub detail: String,
}

fn leg_name(leg: Leg) -> &'static str {
    match leg {
        Leg::Left => "left",
        Leg::Right => "right",
    }
}

/// `RiseDetected` → `rise_detected`: an enum variant's debug name as the exports spell it.
pub(crate) fn snake(debug: String) -> String {
    let mut out = String::new();
    for (i, c) in debug.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

/// The event row of a device event.
pub fn event_row(t_s: f64, e: &Event) -> EventRow {
    let mut row = EventRow {
        t_s,
        device_time_s: Some(e.time_us as f64 / 1e6),
        source: "device",
        ..EventRow::default()
    };
    match e.kind {
        EventKind::PhaseChanged {
            leg,
            from,
            to,
            cause,
        } => {
            row.kind = "phase_changed";
            row.leg = Some(leg_name(leg));
            row.from = Some(phase_name(from).into());
            row.to = Some(phase_name(to).into());
            row.from_state = paper_state(from);
            row.to_state = paper_state(to);
            row.cause = Some(snake(format!("{cause:?}")));
        }
        EventKind::ModeChanged { from, to } => {
            row.kind = "mode_changed";
            row.from = Some(snake(format!("{from:?}")));
            row.to = Some(snake(format!("{to:?}")));
        }
        EventKind::ArmChanged { armed } => {
            row.kind = "arm_changed";
            row.detail = if armed { "armed" } else { "disarmed" }.into();
        }
        EventKind::FaultRaised { fault } => {
            row.kind = "fault_raised";
            row.detail = fault_name(fault).into();
        }
        EventKind::FaultCleared { fault } => {
            row.kind = "fault_cleared";
            row.detail = fault_name(fault).into();
        }
        EventKind::WatchdogExpired { silent_ms } => {
            row.kind = "watchdog_expired";
            row.detail = format!("host silent {silent_ms} ms");
        }
        EventKind::PumpChanged {
            on,
            pump_on_total_ms,
        } => {
            row.kind = "pump_changed";
            row.detail = format!(
                "pump {}, {pump_on_total_ms} ms on since boot",
                if on { "on" } else { "off" }
            );
        }
    }
    row
}

/// The event columns: name, type, meaning, value.
type EventColumn = (&'static str, Kind, &'static str, fn(&EventRow) -> Value);

const EVENT_COLUMNS: [EventColumn; 11] = [
    ("t_s", Kind::Number, "host time, s", |r| {
        Value::Number(r.t_s)
    }),
    (
        "device_time_s",
        Kind::Number,
        "device time, s since boot (device events)",
        |r| r.device_time_s.map_or(Value::Missing, Value::Number),
    ),
    ("source", Kind::Text, "device or host", |r| {
        Value::Text(r.source.into())
    }),
    ("kind", Kind::Text, "what happened", |r| {
        Value::Text(r.kind.into())
    }),
    ("leg", Kind::Text, "left or right (phase changes)", |r| {
        r.leg.map_or(Value::Missing, |l| Value::Text(l.into()))
    }),
    ("from", Kind::Text, "phase or mode left", |r| {
        r.from.clone().map_or(Value::Missing, Value::Text)
    }),
    ("to", Kind::Text, "phase or mode entered", |r| {
        r.to.clone().map_or(Value::Missing, Value::Text)
    }),
    (
        "from_state",
        Kind::OptionalInteger,
        "the paper's state number 1-7 left",
        |r| {
            r.from_state
                .map_or(Value::Missing, |s| Value::Integer(s.into()))
        },
    ),
    (
        "to_state",
        Kind::OptionalInteger,
        "the paper's state number 1-7 entered",
        |r| {
            r.to_state
                .map_or(Value::Missing, |s| Value::Integer(s.into()))
        },
    ),
    ("cause", Kind::Text, "why the phase changed", |r| {
        r.cause.clone().map_or(Value::Missing, Value::Text)
    }),
    ("detail", Kind::Text, "anything else, readable", |r| {
        Value::Text(r.detail.clone())
    }),
];

/// The event columns' names, types and meanings (a JSON schema's fields).
pub(crate) fn event_fields() -> impl Iterator<Item = (&'static str, Kind, &'static str)> {
    EVENT_COLUMNS.iter().map(|c| (c.0, c.1, c.2))
}

/// An event row's values, by column.
pub(crate) fn event_values(row: &EventRow) -> impl Iterator<Item = (&'static str, Value)> + '_ {
    EVENT_COLUMNS.iter().map(move |c| (c.0, (c.3)(row)))
}

/// What a record of the trace contributes to an export.
enum Item {
    Sample(Sample),
    Event(EventRow),
    Verdict {
        t_s: f64,
        label: String,
        location: String,
        passed: bool,
        detail: String,
    },
}

/// Streams a trace's records as export items, in trace order.
struct Items {
    reader: TraceReader,
    deriver: Deriver,
    last_t: f64,
}

impl Items {
    fn open(path: &Path) -> Result<Items, ExportError> {
        let reader = TraceReader::open(path)?;
        let deriver = Deriver::for_header(&reader.header)?;
        Ok(Items {
            reader,
            deriver,
            last_t: 0.0,
        })
    }

    fn header(&self) -> &Header {
        &self.reader.header
    }

    fn next_item(&mut self) -> Result<Option<Item>, ExportError> {
        for record in self.reader.by_ref() {
            let record = record?;
            if let Some((t, m)) = record.device_message() {
                self.last_t = t;
                match m.message {
                    DeviceMessage::Telemetry(tel) => {
                        return Ok(Some(Item::Sample(self.deriver.sample(t, m.seq, tel))));
                    }
                    DeviceMessage::Event(e) => return Ok(Some(Item::Event(event_row(t, &e)))),
                    _ => continue,
                }
            }
            match record {
                Record::Cue {
                    t,
                    motion,
                    duration_s,
                } => {
                    self.last_t = t;
                    return Ok(Some(Item::Event(EventRow {
                        t_s: t,
                        source: "host",
                        kind: "cue",
                        detail: format!("{motion} over {} s", number(duration_s)),
                        ..EventRow::default()
                    })));
                }
                Record::Action { t, action } => {
                    self.last_t = t;
                    return Ok(Some(Item::Event(EventRow {
                        t_s: t,
                        source: "host",
                        kind: "action",
                        detail: action,
                        ..EventRow::default()
                    })));
                }
                Record::Verdict {
                    label,
                    location,
                    passed,
                    detail,
                } => {
                    return Ok(Some(Item::Verdict {
                        t_s: self.last_t,
                        label,
                        location,
                        passed,
                        detail,
                    }));
                }
                Record::End { t, .. } => self.last_t = t,
                _ => {}
            }
        }
        Ok(None)
    }
}

fn create(path: &Path) -> Result<BufWriter<File>, ExportError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ExportError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    File::create(path)
        .map(|f| BufWriter::with_capacity(256 * 1024, f))
        .map_err(|source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// The events file beside a telemetry CSV: `run.csv` → `run.events.csv`.
pub fn events_csv_path(csv: &Path) -> PathBuf {
    let stem = csv
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    csv.with_file_name(format!("{stem}.events.csv"))
}

/// Writes the telemetry CSV at `out` and the events CSV beside it ([`events_csv_path`]).
pub fn csv(trace: &Path, out: &Path) -> Result<Exported, ExportError> {
    let mut items = Items::open(trace)?;
    let events_path = events_csv_path(out);
    let (mut tel, mut ev) = (create(out)?, create(&events_path)?);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ExportError::Io { path, source }
    };
    let header: Vec<&str> = derived::columns().map(|c| c.name).collect();
    writeln!(tel, "{}", header.join(",")).map_err(io(out))?;
    let ev_header: Vec<&str> = EVENT_COLUMNS.iter().map(|c| c.0).collect();
    writeln!(ev, "{}", ev_header.join(",")).map_err(io(&events_path))?;
    let mut done = Exported::default();
    let mut line = String::new();
    while let Some(item) = items.next_item()? {
        line.clear();
        match item {
            Item::Sample(s) => {
                for (i, c) in derived::columns().enumerate() {
                    if i > 0 {
                        line.push(',');
                    }
                    csv_cell(&(c.get)(&s), &mut line);
                }
                line.push('\n');
                tel.write_all(line.as_bytes()).map_err(io(out))?;
                done.telemetry += 1;
            }
            Item::Event(row) => {
                for (i, c) in EVENT_COLUMNS.iter().enumerate() {
                    if i > 0 {
                        line.push(',');
                    }
                    csv_cell(&(c.3)(&row), &mut line);
                }
                line.push('\n');
                ev.write_all(line.as_bytes()).map_err(io(&events_path))?;
                done.events += 1;
            }
            Item::Verdict { .. } => done.verdicts += 1,
        }
    }
    tel.flush().map_err(io(out))?;
    ev.flush().map_err(io(&events_path))?;
    done.files = vec![out.to_path_buf(), events_path];
    Ok(done)
}

/// The emulated board's firmware, as the MCAP's `/scenario` message and the live view's
/// `/session` message carry it: each `null` off an emulated board.
pub(crate) const FIRMWARE_FIELDS: [(&str, Kind, &str); 3] = [
    (
        "firmware_sha256",
        Kind::OptionalText,
        "SHA-256 of the board firmware's ELF, on an emulated board (null elsewhere)",
    ),
    (
        "emulator",
        Kind::OptionalText,
        "the emulator and the chip it emulates (null off an emulated board)",
    ),
    (
        "unlike_sim",
        Kind::OptionalText,
        "how a run on the emulated board differs from one on the simulator, sentences joined by '; ' (null elsewhere)",
    ),
];

/// [`FIRMWARE_FIELDS`]' values of a trace's header.
pub(crate) fn firmware_values(h: &Header) -> [(&'static str, Value); 3] {
    let text = |t: Option<String>| t.map_or(Value::Missing, Value::Text);
    [
        ("firmware_sha256", text(h.firmware_sha256.clone())),
        ("emulator", text(h.emulator.clone())),
        (
            "unlike_sim",
            text((!h.unlike_sim.is_empty()).then(|| h.unlike_sim.join("; "))),
        ),
    ]
}

fn schema_type(kind: Kind) -> serde_json::Value {
    match kind {
        Kind::Number => "number".into(),
        Kind::Integer => "integer".into(),
        Kind::Flag => "boolean".into(),
        Kind::Text => "string".into(),
        Kind::OptionalInteger => serde_json::json!(["integer", "null"]),
        Kind::OptionalText => serde_json::json!(["string", "null"]),
    }
}

pub(crate) fn object_schema<'a>(
    title: &str,
    description: &str,
    fields: impl Iterator<Item = (&'a str, Kind, &'a str)>,
) -> Vec<u8> {
    let mut properties = serde_json::Map::new();
    for (name, kind, about) in fields {
        properties.insert(
            name.into(),
            serde_json::json!({"type": schema_type(kind), "description": about}),
        );
    }
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
    })
    .to_string()
    .into_bytes()
}

pub(crate) fn json_object<'a>(fields: impl Iterator<Item = (&'a str, Value)>, out: &mut String) {
    out.clear();
    out.push('{');
    for (i, (name, v)) in fields.enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push('"');
        out.push_str(name);
        out.push_str("\":");
        json_cell(&v, out);
    }
    out.push('}');
}

/// MCAP topics.
pub const TOPICS: [&str; 4] = ["/telemetry", "/events", "/verdicts", "/scenario"];

fn ns(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

/// Writes the MCAP file: `/scenario` (one message at time 0: the header and the torque's
/// provenance), `/telemetry` (one per sample, every derived signal), `/events` (device
/// events, cues, actions), `/verdicts` (at the time of the last message before them). Log
/// and publish times are host times in ns since the session opened.
pub fn mcap(trace: &Path, out: &Path) -> Result<Exported, ExportError> {
    let mut items = Items::open(trace)?;
    let file = create(out)?;
    let err = |e: mcap::McapError| ExportError::Mcap {
        path: out.to_path_buf(),
        message: e.to_string(),
    };
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(format!("kneexo-harness {}", env!("CARGO_PKG_VERSION")))
        .create(file)
        .map_err(err)?;
    let text = |name: &'static str, about: &'static str| (name, Kind::Text, about);
    let scenario_fields = [
        text("scenario", "scenario name"),
        text("scenario_file", "scenario file as given"),
        text("scenario_source", "the scenario file's text"),
        text("target", "where the session ran"),
        ("seed", Kind::Integer, "simulator seed"),
        text("harness_version", "kneexo-harness version"),
        ("protocol_version", Kind::Integer, "host protocol version"),
        (
            "trace_format_version",
            Kind::Integer,
            "trace format version",
        ),
        text("torque_provenance", "how the torque is computed"),
    ];
    let schemas = [
        object_schema(
            "kneexo.Telemetry",
            "one telemetry sample with its derived signals",
            derived::columns().map(|c| (c.name, c.kind, c.description)),
        ),
        object_schema(
            "kneexo.Event",
            "a device event, a cue to the subject or a scenario action",
            EVENT_COLUMNS.iter().map(|c| (c.0, c.1, c.2)),
        ),
        object_schema(
            "kneexo.Verdict",
            "one expectation's outcome",
            [
                text("label", "the expectation"),
                text("location", "FILE:LINE:COL of the expectation"),
                ("passed", Kind::Flag, "whether it held"),
                text("detail", "measured against expected"),
            ]
            .into_iter(),
        ),
        object_schema(
            "kneexo.Scenario",
            "what ran, where, with which software",
            scenario_fields.into_iter().chain(FIRMWARE_FIELDS),
        ),
    ];
    let mut channels = [0u16; 4];
    for (i, schema) in schemas.iter().enumerate() {
        let name = [
            "kneexo.Telemetry",
            "kneexo.Event",
            "kneexo.Verdict",
            "kneexo.Scenario",
        ][i];
        let id = w.add_schema(name, "jsonschema", schema).map_err(err)?;
        channels[i] = w
            .add_channel(id, TOPICS[i], "json", &BTreeMap::new())
            .map_err(err)?;
    }
    let mut sequence = [0u32; 4];
    let mut buf = String::new();
    let mut put = |w: &mut mcap::Writer<BufWriter<File>>,
                   topic: usize,
                   t_s: f64,
                   data: &str|
     -> Result<(), ExportError> {
        sequence[topic] += 1;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channels[topic],
                sequence: sequence[topic],
                log_time: ns(t_s),
                publish_time: ns(t_s),
            },
            data.as_bytes(),
        )
        .map_err(err)
    };
    let h = items.header().clone();
    let provenance = items.deriver.provenance();
    json_object(
        [
            ("scenario", Value::Text(h.scenario.clone())),
            ("scenario_file", Value::Text(h.scenario_file.clone())),
            ("scenario_source", Value::Text(h.scenario_source.clone())),
            ("target", Value::Text(h.target.clone())),
            ("seed", Value::Integer(h.seed as i64)),
            ("harness_version", Value::Text(h.harness_version.clone())),
            (
                "protocol_version",
                Value::Integer(h.protocol_version.into()),
            ),
            (
                "trace_format_version",
                Value::Integer(h.format_version.into()),
            ),
            ("torque_provenance", Value::Text(provenance.clone())),
        ]
        .into_iter()
        .chain(firmware_values(&h)),
        &mut buf,
    );
    put(&mut w, 3, 0.0, &buf)?;
    let mut metadata = BTreeMap::new();
    metadata.insert("scenario".to_string(), h.scenario.clone());
    metadata.insert("target".to_string(), h.target.clone());
    metadata.insert("torque_provenance".to_string(), provenance);
    if let (Some(sha256), Some(emulator)) = (&h.firmware_sha256, &h.emulator) {
        metadata.insert("firmware_sha256".to_string(), sha256.clone());
        metadata.insert("emulator".to_string(), emulator.clone());
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "kneexo".into(),
        metadata,
    })
    .map_err(err)?;
    let mut done = Exported::default();
    while let Some(item) = items.next_item()? {
        match item {
            Item::Sample(s) => {
                json_object(derived::columns().map(|c| (c.name, (c.get)(&s))), &mut buf);
                put(&mut w, 0, s.t_s, &buf)?;
                done.telemetry += 1;
            }
            Item::Event(row) => {
                json_object(EVENT_COLUMNS.iter().map(|c| (c.0, (c.3)(&row))), &mut buf);
                put(&mut w, 1, row.t_s, &buf)?;
                done.events += 1;
            }
            Item::Verdict {
                t_s,
                label,
                location,
                passed,
                detail,
            } => {
                json_object(
                    [
                        ("label", Value::Text(label)),
                        ("location", Value::Text(location)),
                        ("passed", Value::Flag(passed)),
                        ("detail", Value::Text(detail)),
                    ]
                    .into_iter(),
                    &mut buf,
                );
                put(&mut w, 2, t_s, &buf)?;
                done.verdicts += 1;
            }
        }
    }
    w.finish().map_err(err)?;
    w.into_inner().flush().map_err(|source| ExportError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    done.files = vec![out.to_path_buf()];
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_short_and_exact_enough() {
        assert_eq!(number(1618.0 / 1e3), "1.618");
        assert_eq!(number(-12.0 / 10.0), "-1.2");
        assert_eq!(number(100958.0), "100958");
        assert_eq!(number(-0.0000001), "0");
        assert_eq!(number(92.704_223_227), "92.704223");
    }

    #[test]
    fn csv_text_is_quoted_only_when_it_must_be() {
        let mut s = String::new();
        csv_text("CutLink { duration_s: 0.6 }", &mut s);
        assert_eq!(s, "CutLink { duration_s: 0.6 }");
        s.clear();
        csv_text("a, \"b\"", &mut s);
        assert_eq!(s, "\"a, \"\"b\"\"\"");
    }

    #[test]
    fn the_events_file_sits_beside_the_csv() {
        assert_eq!(
            events_csv_path(Path::new("out/run.csv")),
            PathBuf::from("out/run.events.csv")
        );
    }
}

//! The exports against the trace they come from: the CSV (header names with units, one row
//! per telemetry sample, values and the torque of the analysis), the events CSV, and the
//! MCAP file read back by an independent reader, the Python `mcap` package (message counts
//! per topic, time range, schemas, the metadata, a few values). Python with `mcap` is found as
//! `$KNEEXO_PYTHON` (default `python3`); without it the MCAP test says so and passes, unless
//! `KNEEXO_REQUIRE_PYTHON_MCAP=1` (CI sets it) makes that a failure.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use kneexo_harness::runner::{RunOptions, RunResult, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_harness::trace::{Record, Trace, export};
use kneexo_protocol::DeviceMessage;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kneexo-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn run(name: &str) -> RunResult {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/refill-bd07a.toml");
    run_scenario(
        &scenario,
        &RunOptions {
            target: TargetSpec::Sim,
            trace: Some(scratch(name)),
            interrupt: Interrupt::new(),
        },
    )
    .expect("the scenario runs")
}

/// The telemetry of a trace as the JSONL holds it: host time and message.
fn telemetry(trace: &Trace) -> Vec<(f64, kneexo_protocol::Telemetry)> {
    trace
        .records
        .iter()
        .filter_map(|r| match r.device_message() {
            Some((t, m)) => match m.message {
                DeviceMessage::Telemetry(tel) => Some((t, tel)),
                _ => None,
            },
            None => None,
        })
        .collect()
}

/// Device events, cues and actions of a trace.
fn event_count(trace: &Trace) -> usize {
    trace
        .records
        .iter()
        .filter(|r| {
            matches!(r, Record::Cue { .. } | Record::Action { .. })
                || matches!(r.device_message(), Some((_, m)) if matches!(m.message, DeviceMessage::Event(_)))
        })
        .count()
}

fn parse_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    // No field of these files holds a comma except quoted actions, which this scenario has
    // none of.
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[test]
fn the_csv_has_one_row_per_sample_units_in_its_names_and_the_analysis_torque() {
    let result = run("csv.jsonl");
    let trace = Trace::read(&result.trace).unwrap();
    let samples = telemetry(&trace);
    let out = scratch("run.csv");
    let done = export::csv(&result.trace, &out).unwrap();
    assert_eq!(done.telemetry as usize, samples.len());
    let (header, rows) = parse_csv(&out);
    for name in [
        "t_s",
        "p_manifold_pa",
        "p_manifold_bar_gauge",
        "left_angle_deg",
        "left_force_n",
        "left_torque_nm",
        "left_phase",
        "left_state",
        "right_torque_nm",
        "pump_on",
        "faults",
    ] {
        assert!(header.iter().any(|h| h == name), "{name} in {header:?}");
    }
    assert_eq!(rows.len(), samples.len(), "one row per telemetry sample");
    assert!(rows.iter().all(|r| r.len() == header.len()), "flat rows");
    let col: HashMap<&str, usize> = header
        .iter()
        .enumerate()
        .map(|(i, h)| (h.as_str(), i))
        .collect();
    let num = |row: &Vec<String>, name: &str| -> f64 { row[col[name]].parse().unwrap() };
    for (row, (t, tel)) in rows.iter().zip(&samples).step_by(97) {
        assert!((num(row, "t_s") - t).abs() < 1e-9);
        let pa = f64::from(tel.manifold_pressure_pa);
        assert_eq!(num(row, "p_manifold_pa"), pa);
        assert!((num(row, "p_manifold_bar_gauge") - (pa - 101_325.0) / 1e5).abs() < 1e-6);
        let mrad = f64::from(tel.legs[0].knee_angle_mrad);
        assert!((num(row, "left_angle_deg") - (mrad / 1e3).to_degrees()).abs() < 1e-6);
        assert_eq!(
            num(row, "right_force_n"),
            f64::from(tel.legs[1].cylinder_force_dn) / 10.0
        );
        assert_eq!(num(row, "pump_on") == 1.0, tel.actuators.pump());
    }
    // The torque column is the analysis' torque: its largest value per leg is the largest
    // quasi-passive peak the run's report gives.
    for (leg, name) in [(0, "left_torque_nm"), (1, "right_torque_nm")] {
        let csv_peak = rows
            .iter()
            .map(|r| num(r, name))
            .fold(f64::NEG_INFINITY, f64::max);
        let analysis_peak = result.analysis.legs[leg]
            .iter()
            .filter_map(|r| r.sit_peak_torque_nm)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            analysis_peak > 10.0 && (csv_peak - analysis_peak).abs() < 1e-5,
            "{name}: CSV peak {csv_peak}, analysis {analysis_peak}"
        );
    }
    // Torque (④) and air return (⑥) rows carry the paper's numbers.
    let states: Vec<(&str, &str)> = rows
        .iter()
        .map(|r| (r[col["left_phase"]].as_str(), r[col["left_state"]].as_str()))
        .collect();
    assert!(states.contains(&("torque", "4")) && states.contains(&("air_return", "6")));
    assert!(
        states.contains(&("safe", "")),
        "no number in the safe state"
    );

    let (ev_header, ev_rows) = parse_csv(&export::events_csv_path(&out));
    assert_eq!(ev_header[..4], ["t_s", "device_time_s", "source", "kind"]);
    assert_eq!(ev_rows.len(), event_count(&trace));
    assert_eq!(done.events as usize, ev_rows.len());
    let rises = ev_rows
        .iter()
        .filter(|r| r[3] == "phase_changed" && r[6] == "torque" && r[8] == "4")
        .count();
    assert_eq!(rises, 6, "three rises per leg, entering ④");
}

/// What the Python reader reports of an MCAP file.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
out = {"topics": {}, "channels": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        t = out["topics"].setdefault(channel.topic, {"count": 0, "first_ns": message.log_time, "last_ns": message.log_time, "first": None, "last": None})
        t["count"] += 1
        t["first_ns"] = min(t["first_ns"], message.log_time)
        t["last_ns"] = max(t["last_ns"], message.log_time)
        data = json.loads(message.data)
        if t["first"] is None:
            t["first"] = data
        t["last"] = data
        out["channels"][channel.topic] = {"message_encoding": channel.message_encoding, "schema_encoding": schema.encoding, "schema_name": schema.name, "schema": json.loads(schema.data)}
    out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
print(json.dumps(out))
"#;

fn python() -> String {
    std::env::var("KNEEXO_PYTHON").unwrap_or_else(|_| "python3".into())
}

#[test]
fn the_mcap_reads_back_in_pythons_mcap_with_the_traces_counts_times_and_values() {
    let has_mcap = Command::new(python())
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_mcap {
        let required = std::env::var("KNEEXO_REQUIRE_PYTHON_MCAP").is_ok_and(|v| v == "1");
        assert!(
            !required,
            "KNEEXO_REQUIRE_PYTHON_MCAP=1 but `{} -c 'import mcap.reader'` failed",
            python()
        );
        eprintln!(
            "SKIPPED: the Python `mcap` package is not importable by `{}` (pip install mcap, or set KNEEXO_PYTHON)",
            python()
        );
        return;
    }
    let result = run("mcap.jsonl");
    let trace = Trace::read(&result.trace).unwrap();
    let samples = telemetry(&trace);
    let out = scratch("run.mcap");
    export::mcap(&result.trace, &out).unwrap();
    let o = Command::new(python())
        .args(["-c", READER])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "the Python reader failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let topic = |name: &str| &got["topics"][name];
    let verdicts = trace
        .records
        .iter()
        .filter(|r| matches!(r, Record::Verdict { .. }))
        .count();
    assert_eq!(topic("/telemetry")["count"], samples.len());
    assert_eq!(topic("/events")["count"], event_count(&trace));
    assert_eq!(topic("/verdicts")["count"], verdicts);
    assert_eq!(topic("/scenario")["count"], 1);
    let ns = |t: f64| (t * 1e9).round() as u64;
    let (first, last) = (samples[0], samples[samples.len() - 1]);
    assert_eq!(topic("/telemetry")["first_ns"], ns(first.0));
    assert_eq!(topic("/telemetry")["last_ns"], ns(last.0));
    let tel_first = &topic("/telemetry")["first"];
    assert_eq!(
        tel_first["p_manifold_pa"],
        f64::from(first.1.manifold_pressure_pa)
    );
    assert_eq!(tel_first["seq"], 0);
    let tel_last = &topic("/telemetry")["last"];
    assert_eq!(
        tel_last["left_angle_rad"].as_f64().unwrap(),
        f64::from(last.1.legs[0].knee_angle_mrad) / 1e3
    );
    // The session ends in the safe state, which has no number in the paper.
    assert_eq!(tel_last["left_phase"], "safe");
    assert_eq!(tel_last["left_state"], serde_json::Value::Null);
    assert_eq!(
        topic("/scenario")["first"]["scenario"],
        trace.header.scenario
    );
    assert!(
        topic("/scenario")["first"]["torque_provenance"]
            .as_str()
            .unwrap()
            .contains("lever arm")
    );
    assert_eq!(topic("/verdicts")["last"]["passed"], true);
    for name in ["/telemetry", "/events", "/verdicts", "/scenario"] {
        let c = &got["channels"][name];
        assert_eq!(c["message_encoding"], "json", "{name}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{name}");
    }
    // Off an emulated board the firmware's identity is null, and its schema says it may be.
    assert_eq!(
        topic("/scenario")["first"].get("firmware_sha256"),
        Some(&serde_json::Value::Null)
    );
    assert_eq!(
        got["channels"]["/scenario"]["schema"]["properties"]["emulator"]["type"],
        serde_json::json!(["string", "null"])
    );
    assert!(got["metadata"]["kneexo"].get("firmware_sha256").is_none());
    // The same trace as an emulated board's would be: the export names the firmware.
    let text = std::fs::read_to_string(&result.trace).unwrap();
    let (head, rest) = text.split_once('\n').unwrap();
    let mut header: serde_json::Value = serde_json::from_str(head).unwrap();
    let sha256 = "ab".repeat(32);
    header["data"]["firmware_sha256"] = sha256.clone().into();
    header["data"]["emulator"] = "simavr, ATmega2560 @ 16 MHz".into();
    header["data"]["unlike_sim"] = serde_json::json!(["step time", "byte timing"]);
    let board = scratch("board.jsonl");
    std::fs::write(&board, format!("{header}\n{rest}")).unwrap();
    let board_mcap = scratch("board.mcap");
    export::mcap(&board, &board_mcap).unwrap();
    let o = Command::new(python())
        .args(["-c", READER])
        .arg(&board_mcap)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let board_got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let scenario = &board_got["topics"]["/scenario"]["first"];
    assert_eq!(scenario["firmware_sha256"], sha256.as_str());
    assert_eq!(scenario["emulator"], "simavr, ATmega2560 @ 16 MHz");
    assert_eq!(scenario["unlike_sim"], "step time; byte timing");
    assert_eq!(
        board_got["metadata"]["kneexo"]["firmware_sha256"],
        sha256.as_str()
    );
    let props = &got["channels"]["/telemetry"]["schema"]["properties"];
    assert_eq!(props["left_torque_nm"]["type"], "number");
    assert_eq!(
        props["left_state"]["type"],
        serde_json::json!(["integer", "null"])
    );
}

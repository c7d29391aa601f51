//! The live view as Foxglove sees it: a WebSocket client (tokio-tungstenite) connects with
//! the Foxglove SDK subprotocol, reads the advertised channels and their JSON schemas,
//! subscribes per the Foxglove WebSocket protocol and receives a simulated session's
//! telemetry (with the derived signals), phases, events and verdict; bytes a served exo
//! sends are decoded into the same channels; a non-loopback address needs the flag.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use kneexo_harness::live::{Live, LiveError, LiveItem, LiveOptions};
use kneexo_harness::operator::Terminal;
use kneexo_harness::runner::{RunOptions, run_scenario_operated};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_harness::trace::{Record, Trace};
use kneexo_plant_sim::Params;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const ONE_REP: &str = r#"
[scenario]
name = "live-one-rep"
seed = 1

[device]
setpoint_bar_gauge = 3.2

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 5.0

[[motion]]
stand_up_s = 2.0

[[motion]]
stand_s = 1.0

[[expect]]
kind = "no_fault"
"#;

fn loopback_live() -> Live {
    Live::start(LiveOptions {
        publish: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        allow_remote: false,
        status_line: false,
        params: Params::default(),
    })
    .expect("the live view starts on a free loopback port")
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connects, reads the advertisement, subscribes to every channel; returns the socket and
/// the topic of each subscription id.
async fn subscribe_all(addr: SocketAddr) -> (Ws, HashMap<u32, String>, serde_json::Value) {
    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(request)
        .await
        .expect("the WebSocket handshake");
    let advertise = loop {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("the server speaks")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                break v;
            }
        }
    };
    let mut topics = HashMap::new();
    let mut subscriptions = Vec::new();
    for (i, c) in advertise["channels"].as_array().unwrap().iter().enumerate() {
        let id = i as u32 + 1;
        topics.insert(id, c["topic"].as_str().unwrap().to_string());
        subscriptions.push(serde_json::json!({"id": id, "channelId": c["id"]}));
    }
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
    ws.send(Message::Text(subscribe.to_string().into()))
        .await
        .unwrap();
    (ws, topics, advertise)
}

/// The next message data frame: (topic, JSON payload).
async fn next_message(
    ws: &mut Ws,
    topics: &HashMap<u32, String>,
) -> Option<(String, serde_json::Value)> {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .ok()??
            .ok()?;
        if let Message::Binary(b) = m {
            // Opcode 1 (message data), subscription id u32 LE, log time u64 LE, payload.
            assert_eq!(b[0], 1, "a message data frame");
            let id = u32::from_le_bytes(b[1..5].try_into().unwrap());
            let payload: serde_json::Value = serde_json::from_slice(&b[13..]).unwrap();
            return Some((topics[&id].clone(), payload));
        }
    }
}

/// Sends host events until one comes back: the subscriptions are in place.
async fn wait_subscribed(live: &Live, ws: &mut Ws, topics: &HashMap<u32, String>) {
    for _ in 0..50 {
        live.tap().send(LiveItem::Host {
            t_s: 0.0,
            kind: "action",
            detail: "probe".into(),
        });
        if let Ok(Some((topic, _))) =
            tokio::time::timeout(Duration::from_millis(100), next_message(ws, topics)).await
        {
            assert_eq!(topic, "/events");
            return;
        }
    }
    panic!("the subscription never took effect");
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn a_foxglove_client_receives_a_sessions_telemetry_phases_events_and_verdict() {
    let live = loopback_live();
    let addr = live.addr().unwrap();
    assert_ne!(addr.port(), 0, "the port really bound");
    let dir = std::env::temp_dir().join(format!("kneexo-live-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("one.toml");
    std::fs::write(&scenario, ONE_REP).unwrap();
    let rt = runtime();
    let (mut ws, topics, advertise) = rt.block_on(subscribe_all(addr));
    let mut advertised: Vec<&str> = topics.values().map(String::as_str).collect();
    advertised.sort();
    assert_eq!(
        advertised,
        ["/events", "/phase", "/session", "/telemetry", "/verdicts"]
    );
    for c in advertise["channels"].as_array().unwrap() {
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        let schema: serde_json::Value =
            serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert!(
            schema["properties"]
                .as_object()
                .is_some_and(|p| !p.is_empty()),
            "{c}"
        );
    }
    rt.block_on(wait_subscribed(&live, &mut ws, &topics));

    let tap = live.tap();
    let trace = dir.join("one.sim.jsonl");
    let run = std::thread::spawn(move || {
        let r = run_scenario_operated(
            &scenario,
            &RunOptions {
                target: TargetSpec::Sim,
                trace: Some(trace),
                interrupt: Interrupt::new(),
            },
            None,
            Some(&tap),
            &mut Terminal::new(false),
        )
        .expect("the scenario runs");
        (r.recording.telemetry.len(), r.passed())
    });
    let mut got: HashMap<String, Vec<serde_json::Value>> = HashMap::new();
    rt.block_on(async {
        while let Some((topic, v)) = next_message(&mut ws, &topics).await {
            let done = topic == "/verdicts";
            got.entry(topic).or_default().push(v);
            if done {
                break;
            }
        }
    });
    let (samples, passed) = run.join().unwrap();
    assert!(passed);
    let telemetry = &got["/telemetry"];
    assert_eq!(telemetry.len(), samples, "every sample of the session");
    let top = telemetry
        .iter()
        .map(|t| t["p_manifold_bar_gauge"].as_f64().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((top - 3.2).abs() < 0.1, "charged to 3.2 bar gauge: {top}");
    assert!(
        telemetry
            .iter()
            .any(|t| t["left_torque_nm"].as_f64().unwrap() > 3.0),
        "the derived torque rises with the rise"
    );
    let phases = &got["/phase"];
    assert_eq!(phases.len(), samples);
    assert!(
        phases
            .iter()
            .any(|p| p["left_phase"] == "torque" && p["left_state"] == 4)
    );
    assert!(
        got["/events"]
            .iter()
            .any(|e| e["kind"] == "phase_changed" && e["leg"] == "right" && e["to"] == "damper")
    );
    assert!(got["/events"].iter().any(|e| e["kind"] == "cue"));
    assert_eq!(got["/session"][0]["scenario"], "live-one-rep");
    // A simulator run names no firmware.
    assert_eq!(
        got["/session"][0].get("firmware_sha256"),
        Some(&serde_json::Value::Null)
    );
    assert_eq!(got["/verdicts"][0]["passed"], true);
    live.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn bytes_a_served_exo_sends_are_decoded_into_the_channels() {
    // Frames from a real session's trace, fed as the serve loop feeds them: in pieces.
    let dir = std::env::temp_dir().join(format!("kneexo-live-bytes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("one.toml");
    std::fs::write(&scenario, ONE_REP).unwrap();
    let trace = dir.join("one.sim.jsonl");
    run_scenario_operated(
        &scenario,
        &RunOptions {
            target: TargetSpec::Sim,
            trace: Some(trace.clone()),
            interrupt: Interrupt::new(),
        },
        None,
        None,
        &mut Terminal::new(false),
    )
    .unwrap();
    let frames: Vec<Vec<u8>> = Trace::read(&trace)
        .unwrap()
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Telemetry(f) => Some(unhex(&f.hex)),
            _ => None,
        })
        .take(20)
        .collect();
    let _ = std::fs::remove_dir_all(&dir);
    let live = loopback_live();
    let rt = runtime();
    let (mut ws, topics, _) = rt.block_on(subscribe_all(live.addr().unwrap()));
    rt.block_on(wait_subscribed(&live, &mut ws, &topics));
    let stream: Vec<u8> = frames.concat();
    for piece in stream.chunks(7) {
        live.tap().send(LiveItem::Bytes {
            t_s: 1.0,
            bytes: piece.to_vec(),
        });
    }
    let mut telemetry = 0;
    rt.block_on(async {
        while telemetry < frames.len() {
            let (topic, v) = next_message(&mut ws, &topics).await.expect("a message");
            if topic == "/telemetry" {
                assert!(v["p_manifold_pa"].as_f64().unwrap() > 90_000.0, "{v}");
                telemetry += 1;
            }
        }
    });
    assert_eq!(telemetry, frames.len());
    live.finish();
}

#[test]
fn a_non_loopback_address_needs_the_flag() {
    let e = Live::start(LiveOptions {
        publish: Some(SocketAddr::from(([0, 0, 0, 0], 0))),
        allow_remote: false,
        status_line: false,
        params: Params::default(),
    })
    .err()
    .expect("refused");
    assert!(matches!(e, LiveError::NotLoopback(_)), "{e}");
    assert!(e.to_string().contains("--live-allow-remote"), "{e}");
}

//! The served virtual exo (`kneexo sim serve`) end to end, in process: a server on a real
//! pseudo-terminal pair or loopback TCP, paced to wall-clock time, and the harness reaching it
//! as it reaches the bench hardware. A short scenario gives the in-process target's verdicts;
//! each link impairment is survived with every lost or rejected frame counted and traced; a
//! link dead for longer than the watchdog timeout leaves the device safe, and a new client's
//! hello opens a new session. The server starts with the default plant: the harness
//! power-cycles it into each scenario's plant and link through the control channel, so a
//! suite of scenarios runs against one server. No timing is asserted: the machine may be
//! loaded.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kneexo_harness::runner::{RunOptions, RunResult, run_scenario, run_scenario_with};
use kneexo_harness::serve::{Listen, ServeHandle, ServeOptions, ServeReport, Server};
use kneexo_harness::session::{Interrupt, Session};
use kneexo_harness::suite::{SuiteOptions, run_suite};
use kneexo_harness::targets::line::Impairments;
use kneexo_harness::targets::transport::{SerialTransport, TargetSpec};
use kneexo_harness::trace::{self, Header, Record, Trace, TraceWriter};
use kneexo_plant_sim::Params;
use kneexo_protocol::{Command, DeviceMessage, Fault, Mode};

/// One repetition with the BD-07A-35L (first charge 2.81 s): 11 s of session.
const SHORT: &str = r#"
[scenario]
name = "serve-short"
description = "One repetition with the BD-07A-35L pump, so that the charge is short"
seed = 3

[device]
mode = "assisted"
setpoint_bar_gauge = 3.2

[device.thresholds]
seated_angle_deg = 88.0

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 3.5

[[motion]]
repeat = 1
steps = [{ stand_up_s = 2.0 }, { stand_s = 1.5 }, { sit_down_s = 2.5 }, { sit_s = 2.0 }]

[[expect]]
kind = "refill_time"
label = "first charge 2.81 s (Eq. 1)"
repetition = 0
s = 2.81
tolerance_s = 0.05

[[expect]]
kind = "refill_time"
label = "top-up 0.90 s (Eq. 1, from the plant model's 2.40 bar)"
s = 0.90
tolerance_s = 0.07

[[expect]]
kind = "phase_sequence"
sequence = ["torque", "damper", "air_return", "holding", "charging", "charged"]

[[expect]]
kind = "no_fault"
"#;

/// Seated while the pump charges: a few seconds of telemetry, heartbeats and answers.
const SEATED: &str = r#"
[scenario]
name = "serve-seated"
description = "Seated for 4 s while the BD-07A-35L charges"
seed = 5

[device]
mode = "assisted"
setpoint_bar_gauge = 3.2

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 4.0

[[expect]]
kind = "no_fault"
"#;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kneexo-serve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn write_scenario(name: &str, source: &str) -> PathBuf {
    let path = scratch(&format!("{name}.toml"));
    std::fs::write(&path, source).unwrap();
    path
}

/// A server on its own thread, stopped when dropped.
struct Served {
    handle: ServeHandle,
    thread: Option<JoinHandle<ServeReport>>,
    device: String,
    control: String,
}

impl Served {
    /// A server with the default plant (BD-04A-20L pump, seed 1), not the scenario's: the
    /// harness's reset must make it the scenario's.
    fn start(listen: Listen, impairments: Impairments) -> Served {
        let control = match listen {
            Listen::Pty => Listen::Pty,
            Listen::Tcp(_) => Listen::Tcp(loopback()),
        };
        let server = Server::bind(&ServeOptions {
            params: Params::default(),
            seed: 1,
            device: listen,
            control,
            impairments,
            link_seed: 11,
            spin: Duration::from_micros(200),
            report_every: None,
            realtime: false,
            allow_remote: false,
        })
        .unwrap();
        let (device, control) = (server.device_target(), server.control_target());
        let handle = server.handle();
        let thread = std::thread::spawn(move || server.run().unwrap());
        Served {
            handle,
            thread: Some(thread),
            device,
            control,
        }
    }

    fn run(&self, scenario: &Path, trace: &str) -> RunResult {
        run_scenario_with(
            scenario,
            &RunOptions {
                target: TargetSpec::parse(&self.device).unwrap(),
                trace: Some(scratch(trace)),
                interrupt: Interrupt::new(),
            },
            Some(&TargetSpec::parse(&self.control).unwrap()),
        )
        .unwrap_or_else(|e| panic!("{}: {e}", self.device))
    }

    fn stop(mut self) -> ServeReport {
        self.handle.stop();
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        self.handle.stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

fn verdicts(r: &RunResult) -> Vec<(String, bool)> {
    r.outcomes
        .iter()
        .map(|o| (o.label.clone(), o.passed))
        .collect()
}

/// Runs `path` in process and on `served`; asserts that the in-process run passed and that
/// the served run gave the same verdicts; returns the served run.
fn same_verdicts(served: &Served, path: &Path, name: &str) -> RunResult {
    let in_process = run_scenario(
        path,
        &RunOptions {
            target: TargetSpec::Sim,
            trace: Some(scratch(&format!("{name}.sim.jsonl"))),
            interrupt: Interrupt::new(),
        },
    )
    .unwrap();
    let remote = served.run(path, &format!("{name}.served.jsonl"));
    assert!(in_process.passed(), "{name}: {:?}", verdicts(&in_process));
    assert_eq!(
        verdicts(&remote),
        verdicts(&in_process),
        "{name}: {}",
        remote
            .outcomes
            .iter()
            .map(|o| format!("{}: {}", o.label, o.detail))
            .collect::<Vec<_>>()
            .join("\n")
    );
    remote
}

fn same_verdicts_as_in_process(listen: Listen, name: &str) {
    let path = write_scenario(name, SHORT);
    let served = Served::start(listen, Impairments::default());
    let remote = same_verdicts(&served, &path, name);
    let report = served.stop();
    assert_eq!(remote.recording.lost_frames, 0);
    assert_eq!(remote.recording.rejected_frames, 0);
    assert!(report.control_requests >= 5, "cues reached the plant");
    assert!(report.clients >= 1);
}

#[test]
fn a_short_scenario_over_a_pty_gives_the_in_process_verdicts() {
    same_verdicts_as_in_process(Listen::Pty, "pty");
}

#[test]
fn a_short_scenario_over_loopback_tcp_gives_the_in_process_verdicts() {
    same_verdicts_as_in_process(Listen::Tcp(loopback()), "tcp");
}

/// Sequence gaps among the frames a trace received, hello replies restarting the count, as
/// the session counts them.
fn gaps_in_trace(t: &Trace) -> u64 {
    let mut last: Option<u16> = None;
    let mut lost = 0;
    for r in &t.records {
        if let Some((_, message)) = r.device_message() {
            if let Some(l) = last
                && !matches!(message.message, DeviceMessage::HelloReply(_))
            {
                lost += u64::from(message.seq.wrapping_sub(l).wrapping_sub(1));
            }
            last = Some(message.seq);
        }
    }
    lost
}

/// Runs the seated scenario with a `[link]` section over a pty link (the server impaired by
/// `impairments` to begin with, the scenario's `[link]` through the control channel); checks
/// that it completed and passed and that the harness's lost and rejected counts match its
/// trace; returns the run and the server's report.
fn survive(name: &str, link: &str, impairments: Impairments) -> (RunResult, ServeReport) {
    let path = write_scenario(name, &format!("{SEATED}\n{link}"));
    let served = Served::start(Listen::Pty, impairments);
    let result = served.run(&path, &format!("{name}.jsonl"));
    let report = served.stop();
    assert!(
        result.passed(),
        "{name}: {:?}",
        result
            .outcomes
            .iter()
            .map(|o| &o.detail)
            .collect::<Vec<_>>()
    );
    let t = Trace::read(&result.trace).unwrap();
    let rx_errors = t
        .records
        .iter()
        .filter(|r| matches!(r, Record::RxError { .. }))
        .count() as u64;
    assert_eq!(rx_errors, result.recording.rejected_frames, "{name}");
    assert_eq!(gaps_in_trace(&t), result.recording.lost_frames, "{name}");
    (result, report)
}

fn device_link(r: &RunResult) -> kneexo_protocol::LinkCounters {
    r.recording.telemetry.last().expect("telemetry").value.link
}

#[test]
fn flipped_bits_are_rejected_and_counted_on_both_sides() {
    let (r, report) = survive(
        "flips",
        "[link]\nflip_rate = 1e-3\n",
        Impairments::default(),
    );
    assert!(report.to_host.flipped_bits > 0 && report.to_device.flipped_bits > 0);
    assert!(
        r.recording.rejected_frames > 0,
        "the harness rejected frames"
    );
    assert!(r.recording.lost_frames > 0, "and saw their gaps");
    assert!(
        device_link(&r).rx_errors.total() > 0,
        "the device rejected frames"
    );
}

#[test]
fn dropped_bytes_lose_frames_that_are_counted() {
    let (r, report) = survive(
        "drops",
        "[link]\ndrop_rate = 1e-3\n",
        Impairments::default(),
    );
    assert!(report.to_host.dropped > 0 && report.to_device.dropped > 0);
    assert!(r.recording.lost_frames > 0);
    assert!(r.recording.rejected_frames > 0);
    assert!(device_link(&r).rx_errors.total() > 0);
}

#[test]
fn duplicated_bytes_are_rejected_and_counted() {
    let (r, report) = survive("dups", "[link]\ndup_rate = 1e-3\n", Impairments::default());
    assert!(report.to_host.duplicated > 0 && report.to_device.duplicated > 0);
    assert!(r.recording.rejected_frames > 0);
    assert!(device_link(&r).rx_errors.total() > 0);
}

#[test]
fn delayed_bytes_lose_nothing() {
    let (r, _) = survive("delay", "[link]\ndelay_ms = 30\n", Impairments::default());
    assert_eq!(r.recording.lost_frames, 0);
    assert_eq!(r.recording.rejected_frames, 0);
    assert_eq!(device_link(&r).rx_errors.total(), 0);
    assert_eq!(device_link(&r).tx_dropped, 0);
}

#[test]
fn the_servers_own_impairments_apply_when_the_scenario_names_none() {
    let (r, report) = survive(
        "server-flips",
        "",
        Impairments {
            flip_rate: 1e-3,
            ..Impairments::default()
        },
    );
    assert!(report.to_host.flipped_bits > 0 && report.to_device.flipped_bits > 0);
    assert!(r.recording.rejected_frames > 0 && device_link(&r).rx_errors.total() > 0);
    let link = r
        .recording
        .link
        .expect("the link's settings were read back");
    assert_eq!(link.flip_ppb, 1_000_000, "{link:?}");
    let damage = r.recording.link_damage.expect("and its counters");
    assert!(damage[1].flipped_bits > 0, "{damage:?}");
}

/// A pump killed by one scenario over a damaged link, then a scenario that needs a working
/// pump and a fresh plant at atmospheric pressure, with another pump than the server's, and
/// a clean link: the second passes only if the harness power-cycled the served exo into its
/// plant and the reset gave the line back the server's settings.
#[test]
fn a_suite_against_one_served_exo_power_cycles_it_into_each_scenarios_plant() {
    let dir = scratch("suite");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("1-pump-dead.toml"),
        r#"
[scenario]
name = "suite-pump-dead"
seed = 8
[device]
mode = "assisted"
setpoint_bar_gauge = 3.2
[[motion]]
sit_s = 2.0
[[action]]
at_s = 0.0
do = "pump_weak"
flow_percent = 0
[link]
flip_rate = 1e-3
[[expect]]
kind = "pressure"
label = "nothing rises with a dead pump"
from_s = 0.5
to_s = 2.0
min_bar_gauge = -0.1
max_bar_gauge = 0.1
[[expect]]
kind = "link_damage"
label = "this scenario's link flips bits"
min_rejected = 1
"#,
    )
    .unwrap();
    // The next scenario names no link: the server's own, undamaged, must be back.
    let short =
        SHORT.replace("serve-short", "suite-short") + "\n[[expect]]\nkind = \"no_link_errors\"\n";
    std::fs::write(dir.join("2-short.toml"), short).unwrap();
    let served = Served::start(Listen::Pty, Impairments::default());
    let (device, control) = (
        TargetSpec::parse(&served.device).unwrap(),
        TargetSpec::parse(&served.control).unwrap(),
    );
    let entries = run_suite(
        &dir,
        &SuiteOptions {
            target: &device,
            sim_control: Some(&control),
            traces: &dir.join("traces"),
            jobs: 1,
            interrupt: &Interrupt::new(),
        },
        &mut |_| {},
    )
    .unwrap();
    served.stop();
    assert_eq!(entries.len(), 2);
    for e in &entries {
        let r = e.result.as_ref().unwrap_or_else(|err| panic!("{err}"));
        assert!(
            r.passed(),
            "{}: {:?}",
            e.path.display(),
            r.outcomes
                .iter()
                .map(|o| format!("{}: {}", o.label, o.detail))
                .collect::<Vec<_>>()
        );
        let t = Trace::read(&r.trace).unwrap();
        assert!(
            t.records.iter().any(|rec| matches!(
                rec,
                Record::Sim {
                    command: kneexo_protocol::sim::SimCommand::Reset(_),
                    ..
                }
            )),
            "the trace records the reset"
        );
    }
}

/// Shipped link scenarios over a real pty give the in-process verdicts: seeded damage and a
/// slow line, both set through the control channel. (`cut.toml` bounds a reaction time on
/// the host's clock, which a stall of this shared machine can stretch; the cut link over a
/// pty is `a_link_dead_beyond_the_watchdog_timeout_…` below, without timing.)
#[test]
fn shipped_link_scenarios_over_a_pty_give_the_in_process_verdicts() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/link");
    let served = Served::start(Listen::Pty, Impairments::default());
    for name in ["bit-flips", "slow-line"] {
        same_verdicts(
            &served,
            &dir.join(format!("{name}.toml")),
            &format!("shipped-{name}"),
        );
    }
}

/// A session by hand over a served pty: the session's requests, with heartbeats from here.
struct Client {
    transport: SerialTransport,
    trace: TraceWriter,
    /// Taken just before the transport opened: its clock reads a little less than this one.
    opened: Instant,
}

impl Client {
    fn open(device: &str, name: &str) -> Client {
        let TargetSpec::Serial { path, baud } = TargetSpec::parse(device).unwrap() else {
            panic!("{device} is not a serial target");
        };
        let header = Header {
            format: trace::FORMAT.into(),
            format_version: trace::FORMAT_VERSION,
            scenario: name.into(),
            scenario_file: String::new(),
            scenario_source: String::new(),
            target: device.into(),
            seed: 0,
            harness_version: "test".into(),
            protocol_version: kneexo_protocol::PROTOCOL_VERSION,
            schema_id: kneexo_protocol::SCHEMA_ID,
            started_unix_s: None,
            firmware_sha256: None,
            emulator: None,
            unlike_sim: Vec::new(),
            identified: Vec::new(),
        };
        let trace = TraceWriter::create(&scratch(&format!("{name}.jsonl")), header).unwrap();
        let opened = Instant::now();
        Client {
            transport: SerialTransport::open(&path, baud).unwrap(),
            trace,
            opened,
        }
    }

    fn session(&mut self) -> (Session<'_>, Instant) {
        (
            Session::new(&mut self.transport, &mut self.trace, Interrupt::new()),
            self.opened,
        )
    }
}

/// Sends a heartbeat every 50 ms for `s` seconds, reading what arrives.
fn keep_alive(session: &mut Session<'_>, opened: Instant, s: f64) {
    let end = opened.elapsed().as_secs_f64() + s;
    while opened.elapsed().as_secs_f64() < end {
        session.send(Command::Heartbeat).unwrap();
        session.pump(opened.elapsed().as_secs_f64() + 0.05).unwrap();
    }
}

#[test]
fn a_link_dead_beyond_the_watchdog_timeout_leaves_the_device_safe_and_a_new_hello_restarts() {
    let served = Served::start(Listen::Pty, Impairments::default());
    {
        let mut client = Client::open(&served.device, "dead-link-1");
        let (mut session, opened) = client.session();
        assert!(session.handshake().unwrap().accepted);
        for c in [
            Command::Disarm,
            Command::SetMode(Mode::Assisted),
            Command::Arm,
        ] {
            let answer = session.request(c, "set-up").unwrap();
            assert!(
                matches!(answer, DeviceMessage::Ack { .. }),
                "{c:?}: {answer:?}"
            );
        }
        keep_alive(&mut session, opened, 0.3);
        let armed = session.recording.telemetry.last().unwrap().value;
        assert!(armed.armed && armed.faults.is_empty(), "{armed:?}");

        served.handle.cut_link(true);
        // Heartbeats go on, into a dead link, for 0.6 s (watchdog: 250 ms).
        let before = session.recording.telemetry.len();
        keep_alive(&mut session, opened, 0.6);
        served.handle.cut_link(false);
        keep_alive(&mut session, opened, 0.3);
        let after = session.recording.telemetry.last().unwrap().value;
        assert!(session.recording.telemetry.len() > before);
        assert!(!after.armed, "{after:?}");
        assert!(after.faults.contains(Fault::HeartbeatLost), "{after:?}");
        assert!(after.actuators.is_safe(), "{after:?}");
        assert!(
            session.recording.lost_frames > 0,
            "the dead link's frames are counted"
        );
    }
    // The first client left (long enough for the server to see the hang-up); a second one
    // connects, says hello, clears the watchdog's fault and finds the device disarmed and safe.
    std::thread::sleep(Duration::from_millis(100));
    let mut client = Client::open(&served.device, "dead-link-2");
    let (mut session, opened) = client.session();
    assert!(session.handshake().unwrap().accepted);
    let answer = session.request(Command::ClearFault, "clear").unwrap();
    assert!(matches!(answer, DeviceMessage::Ack { .. }), "{answer:?}");
    keep_alive(&mut session, opened, 0.2);
    let t = session.recording.telemetry.last().unwrap().value;
    assert!(
        !t.armed && t.faults.is_empty() && t.actuators.is_safe(),
        "{t:?}"
    );
    drop(session);
    let report = served.stop();
    assert!(report.clients >= 2, "{report}");
    assert!(
        report.to_host.cut > 0 && report.to_device.cut > 0,
        "{report}"
    );
}

//! The hardware path with a person in the exo (issue 12), against the served virtual exo
//! reached without its simulator channel, as the harness reaches the bench exo: the cues wait
//! for the device's state (a rise only after both legs are charged), a movement that is not
//! seen is warned about and then stops the session safely with a partial report and the
//! trace kept, arming needs a confirmation (refused on a non-terminal stdin without `--yes`),
//! and the stop key ends a session run through a pseudo-terminal. A test operator plays the
//! person: it records what it was shown and, when it follows the cues, moves the simulated
//! subject through the served exo's control channel. No timing is asserted beyond order: the
//! machine may be loaded.

#![cfg(unix)]

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kneexo_harness::operator::{Confirmation, Operator};
use kneexo_harness::runner::{Ending, NOT_DETECTED, RunOptions, run_scenario_operated};
use kneexo_harness::scenario::Scenario;
use kneexo_harness::serve::{Listen, ServeHandle, ServeOptions, ServeReport, Server};
use kneexo_harness::session::{Interrupt, motion_name};
use kneexo_harness::targets::line::Impairments;
use kneexo_harness::targets::remote::RemoteSimulator;
use kneexo_harness::targets::sim::{plant_params, plant_setup};
use kneexo_harness::targets::transport::{SimulatorChannel, TargetSpec};
use kneexo_harness::trace::{Record, Trace};
use kneexo_protocol::sim::{Cue, Legs, Motion, SimCommand};
use kneexo_protocol::{Command as DeviceCommand, Phase};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kneexo-operator-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A served exo on loopback TCP with `scenario`'s plant, stopped when dropped.
struct Served {
    handle: ServeHandle,
    thread: Option<JoinHandle<ServeReport>>,
    device: String,
    control: String,
}

impl Served {
    fn start(scenario: &Scenario) -> Served {
        let loopback = || Listen::Tcp(std::net::SocketAddr::from(([127, 0, 0, 1], 0)));
        let server = Server::bind(&ServeOptions {
            params: plant_params(&plant_setup(&scenario.sim, scenario.seed)),
            seed: scenario.seed,
            device: loopback(),
            control: loopback(),
            impairments: Impairments::default(),
            link_seed: 1,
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
}

impl Drop for Served {
    fn drop(&mut self) {
        self.handle.stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The person at the bench: confirms, records every line and cue, and when it has a body
/// (the served exo's control channel) moves it as each cue says.
struct Person {
    body: Option<RemoteSimulator>,
    lines: Vec<String>,
    cues: Vec<Motion>,
}

impl Operator for Person {
    fn say(&mut self, line: &str) {
        self.lines.push(line.to_string());
    }

    fn cue(&mut self, motion: Motion, duration_s: f64) {
        self.cues.push(motion);
        self.lines.push(format!(">>> {}", motion_name(motion)));
        if let Some(body) = &mut self.body {
            body.request(SimCommand::Cue(Cue {
                legs: Legs::Both,
                motion,
                duration_ms: (duration_s * 1e3).round() as u32,
            }))
            .expect("the subject moves");
        }
    }

    fn confirm(&mut self, _question: &str) -> Confirmation {
        Confirmation::Yes
    }

    fn stop_requested(&mut self) -> bool {
        false
    }
}

fn write(name: &str, text: &str) -> PathBuf {
    let p = scratch(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn run_served(path: &Path, served: &Served, trace: &str, person: &mut Person) -> PathBuf {
    let trace = scratch(trace);
    let result = run_scenario_operated(
        path,
        &RunOptions {
            target: TargetSpec::parse(&served.device).unwrap(),
            trace: Some(trace.clone()),
            interrupt: Interrupt::new(),
        },
        None,
        None,
        person,
    );
    let r = result.unwrap_or_else(|e| panic!("{e}"));
    assert!(
        r.target.starts_with("tcp:") && !r.target.contains("sim control"),
        "the hardware path: {}",
        r.target
    );
    trace
}

const NEVER_STANDS: &str = r#"
[scenario]
name = "never-stands"

[device]
mode = "unassisted"

[cues]
movement_warn_s = 0.5
movement_stop_s = 1.5

[[motion]]
sit_s = 0.5

[[motion]]
stand_up_s = 1.0

[[motion]]
stand_s = 1.0

[[expect]]
kind = "no_fault"
"#;

/// Nobody moves the subject: the rise is cued, standing is not seen, the operator is warned,
/// then the session stops with the verdict "stopped: expected movement not detected"; the
/// device was disarmed and put in unassisted mode after the cue, and the trace holds it all.
#[test]
fn a_subject_who_never_stands_is_warned_about_then_stopped_safely() {
    let path = write("never-stands.toml", NEVER_STANDS);
    let scenario = Scenario::load(&path, kneexo_firmware::DEFAULT_CONFIG).unwrap();
    let served = Served::start(&scenario);
    let mut person = Person {
        body: None,
        lines: Vec::new(),
        cues: Vec::new(),
    };
    let trace_path = scratch("never-stands.jsonl");
    let r = run_scenario_operated(
        &path,
        &RunOptions {
            target: TargetSpec::parse(&served.device).unwrap(),
            trace: Some(trace_path.clone()),
            interrupt: Interrupt::new(),
        },
        None,
        None,
        &mut person,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let Ending::NotDetected(what) = &r.ending else {
        panic!("ended {:?}", r.ending)
    };
    assert!(what.starts_with("standing"), "{what}");
    assert!(!r.passed());
    assert_eq!(r.outcomes.len(), 1, "the expectations were not checked");
    assert_eq!(r.outcomes[0].label, NOT_DETECTED);
    assert_eq!(
        person.cues,
        [Motion::Sit, Motion::StandUp],
        "no cue after it"
    );
    let warned = person
        .lines
        .iter()
        .position(|l| l.starts_with("!!! not seen yet: standing"))
        .expect("a warning before the stop");
    let cued = person
        .lines
        .iter()
        .position(|l| l == ">>> stand_up")
        .unwrap();
    assert!(warned > cued, "{:?}", person.lines);
    let report = kneexo_harness::report::ending_report(&r);
    assert!(report.contains("partial report"), "{report}");
    assert!(
        report.contains(&format!("verdict: {NOT_DETECTED}: standing")),
        "{report}"
    );

    let t = Trace::read(&trace_path).unwrap();
    assert!(t.closed);
    let cue_t = t
        .records
        .iter()
        .find_map(|r| match r {
            Record::Cue { t, motion, .. } if motion == "stand_up" => Some(*t),
            _ => None,
        })
        .unwrap();
    let sent_after = |c: DeviceCommand| {
        t.records
            .iter()
            .any(|r| matches!(r, Record::Sent { t, message } if *t > cue_t && message.command == c))
    };
    assert!(sent_after(DeviceCommand::Disarm));
    assert!(sent_after(DeviceCommand::SetMode(
        kneexo_protocol::Mode::Unassisted
    )));
    assert!(matches!(
        t.records.last(),
        Some(Record::End { reason, .. }) if reason.starts_with(NOT_DETECTED)
    ));
    let last = t
        .records
        .iter()
        .rev()
        .find_map(|r| match r {
            Record::Telemetry(f) => match f.message.message {
                kneexo_protocol::DeviceMessage::Telemetry(s) => Some(s),
                _ => None,
            },
            _ => None,
        })
        .unwrap();
    assert!(!last.armed, "the device is disarmed at the end");
}

/// The BD-07A-35L charges both PAMs in ≈ 2.8 s; the script sits only 0.5 s before the
/// rise. On the clock the rise would be cued at 0.5 s; driven by the device it is cued only
/// after telemetry shows both legs charged, and the subject who follows it makes one
/// repetition per leg.
const CHARGE_FIRST: &str = r#"
[scenario]
name = "charge-first"
seed = 2

[device]
mode = "assisted"
setpoint_bar_gauge = 3.2

[device.thresholds]
seated_angle_deg = 88.0

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 0.5

[[motion]]
stand_up_s = 2.0

[[motion]]
stand_s = 1.0

[[expect]]
kind = "no_fault"

[[expect]]
kind = "phase_sequence"
sequence = ["torque", "damper"]
"#;

#[test]
fn the_rise_is_cued_only_after_both_legs_are_charged() {
    let path = write("charge-first.toml", CHARGE_FIRST);
    let scenario = Scenario::load(&path, kneexo_firmware::DEFAULT_CONFIG).unwrap();
    let served = Served::start(&scenario);
    let body = RemoteSimulator::open(&TargetSpec::parse(&served.control).unwrap()).unwrap();
    let mut person = Person {
        body: Some(body),
        lines: Vec::new(),
        cues: Vec::new(),
    };
    let trace_path = run_served(&path, &served, "charge-first.jsonl", &mut person);
    let t = Trace::read(&trace_path).unwrap();
    assert!(
        matches!(t.records.last(), Some(Record::End { reason, .. }) if reason == "completed"),
        "{:?}",
        t.records.last()
    );
    let cue_t = |name: &str| {
        t.records.iter().find_map(|r| match r {
            Record::Cue { t, motion, .. } if motion == name => Some(*t),
            _ => None,
        })
    };
    let (sit_t, rise_t) = (cue_t("sit").unwrap(), cue_t("stand_up").unwrap());
    let charged_t = t
        .records
        .iter()
        .find_map(|r| match r {
            Record::Telemetry(f) => match f.message.message {
                kneexo_protocol::DeviceMessage::Telemetry(s)
                    if s.legs.iter().all(|l| l.phase == Phase::Charged) =>
                {
                    Some(f.t)
                }
                _ => None,
            },
            _ => None,
        })
        .expect("both legs charged");
    assert!(
        charged_t > sit_t + 0.5,
        "the charge outlasts the scripted sit: charged at {charged_t}, sit cued at {sit_t}"
    );
    assert!(
        rise_t > charged_t,
        "rise cued at {rise_t}, before both legs were charged at {charged_t}"
    );
    let countdown: Vec<&String> = person
        .lines
        .iter()
        .filter(|l| l.starts_with("    stand_up in"))
        .collect();
    assert_eq!(
        countdown,
        [
            "    stand_up in 3 s",
            "    stand_up in 2 s",
            "    stand_up in 1 s"
        ],
        "{:?}",
        person.lines
    );
    assert_eq!(person.cues, [Motion::Sit, Motion::StandUp, Motion::Stand]);
}

const SEATED: &str = r#"
[scenario]
name = "seated"

[device]
mode = "unassisted"

[[motion]]
sit_s = 60.0
"#;

/// Without `--yes` and with stdin not a terminal nobody can confirm arming: exit 2, saying
/// how to confirm, before a byte is written to the port or a trace file is made.
#[test]
fn arming_is_refused_without_a_confirmation_on_a_non_terminal() {
    let dir = scratch("no-confirm");
    std::fs::create_dir_all(&dir).unwrap();
    let s = dir.join("seated.toml");
    std::fs::write(&s, SEATED).unwrap();
    let pty = nix::pty::openpty(None, None).unwrap();
    let port = nix::unistd::ttyname(&pty.slave).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .arg("run")
        .arg(&s)
        .arg("--target")
        .arg(format!("serial:{}", port.display()))
        .current_dir(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("nobody can confirm arming") && err.contains("--yes"),
        "{err}"
    );
    use nix::fcntl::{FcntlArg, OFlag, fcntl};
    fcntl(&pty.master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).unwrap();
    let mut buf = [0u8; 64];
    assert!(
        matches!(nix::unistd::read(&pty.master, &mut buf), Err(_) | Ok(0)),
        "nothing was sent"
    );
    assert!(!dir.join("kneexo-traces").exists(), "no trace");
}

/// `kneexo run` with its stdin on a pseudo-terminal, as at the bench: it asks, `y` arms; in
/// the session `q` stops it; it prints the partial report, exits 2, keeps the trace, and
/// leaves the terminal as it found it (line editing and echo on).
#[test]
fn the_stop_key_ends_the_session_with_a_partial_report_and_restores_the_terminal() {
    use nix::sys::termios::{LocalFlags, tcgetattr};
    let dir = scratch("stop-key");
    std::fs::create_dir_all(&dir).unwrap();
    let s = dir.join("seated.toml");
    std::fs::write(&s, SEATED).unwrap();
    let scenario = Scenario::load(&s, kneexo_firmware::DEFAULT_CONFIG).unwrap();
    let served = Served::start(&scenario);
    let pty = nix::pty::openpty(None, None).unwrap();
    let before = tcgetattr(&pty.slave).unwrap().local_flags;
    let trace_path = dir.join("stop.jsonl");
    let mut child = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .arg("run")
        .arg(&s)
        .arg("--target")
        .arg(&served.device)
        .arg("--trace")
        .arg(&trace_path)
        .current_dir(&dir)
        .stdin(Stdio::from(pty.slave.try_clone().unwrap()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    nix::unistd::write(&pty.master, b"y\n").unwrap();
    // Wait for the session's telemetry in the trace, then press q.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < deadline, "the session never started");
        if let Ok(t) = Trace::read(&trace_path)
            && t.records
                .iter()
                .filter(|r| matches!(r, Record::Cue { .. }))
                .count()
                >= 1
            && t.records
                .iter()
                .filter(|r| matches!(r, Record::Telemetry(_)))
                .count()
                > 20
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    nix::unistd::write(&pty.master, b"q").unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "q did not stop the session");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(status.code(), Some(2), "{out}\n{err}");
    assert!(err.contains("arm the exo"), "it asked: {err}");
    assert!(err.contains("press q or space to stop"), "{err}");
    assert!(out.contains("partial report"), "{out}");
    assert!(out.contains("verdict: stopped by the operator"), "{out}");
    assert!(err.contains("stopped by the operator at"), "{err}");
    let t = Trace::read(&trace_path).unwrap();
    assert!(matches!(
        t.records.last(),
        Some(Record::End { reason, .. }) if reason == "stopped by the operator"
    ));
    let after = tcgetattr(&pty.slave).unwrap().local_flags;
    assert_eq!(after, before, "the terminal is restored");
    assert!(after.contains(LocalFlags::ICANON | LocalFlags::ECHO));
}

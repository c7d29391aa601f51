//! The `kneexo` binary end to end: exit codes (0 every expectation held, 1 one failed, 2 the
//! harness could not run), `model --json`'s shape, `trace summary` / `trace diff`, and
//! `suite --junit`. Every run writes its trace into a fresh temporary folder (std only).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A fresh temporary folder, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("kneexo-cli-{}-{n}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("create a temporary folder");
        TempDir(dir)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).expect("create a subfolder");
        }
        std::fs::write(&p, text).expect("write a temporary file");
        p
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `kneexo ARGS` in `dir` (so that a default `kneexo-traces/` lands there).
fn kneexo(dir: &Path, args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .output()
        .expect("run the kneexo binary")
}

fn code(o: &Output) -> i32 {
    o.status.code().expect("an exit code, not a signal")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Prints what the command said, for a failing assertion.
fn said(o: &Output) -> String {
    format!(
        "exit {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        text(&o.stdout),
        text(&o.stderr)
    )
}

macro_rules! args {
    ($($a:expr),* $(,)?) => { &[$(std::ffi::OsStr::new(&$a)),*] };
}

/// Twelve seconds, two repetitions' worth of nothing: unassisted, seated, nothing happens.
const QUIET: &str = r#"
[scenario]
name = "quiet"
seed = 1

[device]
mode = "unassisted"

[[motion]]
sit_s = 3.0

[[expect]]
kind = "no_fault"

[[expect]]
kind = "pump_on_time"
max_s = 0.0
"#;

/// A short assisted session: charged with the large pump, one rise.
const ONE_REP: &str = r#"
[scenario]
name = "one-rep"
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

#[test]
fn a_scenario_whose_expectations_hold_exits_0_and_prints_the_verdict() {
    let d = TempDir::new("pass");
    let s = d.write("quiet.toml", QUIET);
    let trace = d.path("quiet.jsonl");
    let o = kneexo(&d.0, args!["run", s, "--trace", trace]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let out = text(&o.stdout);
    assert!(out.contains("verdict: PASS"), "{}", said(&o));
    assert!(trace.exists(), "the trace is where --trace says");
}

#[test]
fn a_scenario_with_a_failing_expectation_exits_1_and_names_it_with_its_line() {
    let d = TempDir::new("fail");
    let failing = format!(
        "{QUIET}\n[[expect]]\nkind = \"fault\"\nlabel = \"a fault that never comes\"\nfault = \"heartbeat_lost\"\nwithin_ms = 100\n"
    );
    let s = d.write("failing.toml", &failing);
    let o = kneexo(&d.0, args!["run", s, "--trace", d.path("t.jsonl")]);
    assert_eq!(code(&o), 1, "{}", said(&o));
    let out = text(&o.stdout);
    assert!(
        out.contains("FAIL a fault that never comes"),
        "{}",
        said(&o)
    );
    let lines: Vec<&str> = failing.lines().collect();
    let line = lines
        .iter()
        .rposition(|l| *l == "[[expect]]")
        .expect("the added expectation")
        + 1;
    let place = format!("failing.toml:{line}:1");
    assert!(
        out.contains(&place),
        "the expectation's place {place}: {}",
        said(&o)
    );
    assert!(
        out.contains("heartbeat_lost was never raised"),
        "{}",
        said(&o)
    );
}

#[test]
fn a_bad_scenario_file_exits_2_with_file_line_col_and_what_was_expected() {
    let d = TempDir::new("bad");
    let s = d.write(
        "bad.toml",
        "[scenario]\nname = \"bad\"\n\n[[motion]]\nsit_s = 1.0\n\n[[expect]]\nkind = \"pressure\"\nat = \"seated\"\nbar_gauge = 1.0\ntolerance_bar = 0.1\n",
    );
    let o = kneexo(&d.0, args!["run", s]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    let want = format!(
        "{}:9:6: unknown pressure point `seated`, expected `charged`",
        s.display()
    );
    assert!(err.contains(&want), "{}", said(&o));
    assert_eq!(
        err.lines().count(),
        1,
        "the error prints once, whole: {}",
        said(&o)
    );
    assert!(
        !d.path("kneexo-traces").exists(),
        "nothing ran, so no trace"
    );
}

#[test]
fn an_unknown_target_exits_2_and_lists_the_known_ones() {
    let d = TempDir::new("target");
    let s = d.write("quiet.toml", QUIET);
    let o = kneexo(&d.0, args!["run", s, "--target", "bluetooth:exo"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    assert!(
        err.contains("unknown target `bluetooth:exo`"),
        "{}",
        said(&o)
    );
    assert!(err.contains("serial:PATH"), "{}", said(&o));
}

/// Without the `avr` feature the emulator target is not built in: one line says how to get it.
#[cfg(not(feature = "avr"))]
#[test]
fn the_avr_target_without_the_avr_feature_exits_2_saying_how_to_build_it() {
    let d = TempDir::new("avr");
    let s = d.write("quiet.toml", QUIET);
    for target in ["avr", "avr:board.elf"] {
        let o = kneexo(&d.0, args!["run", s, "--target", target]);
        assert_eq!(code(&o), 2, "{}", said(&o));
        let err = text(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{}", said(&o));
        assert!(
            err.contains("cargo build --release --features avr") && err.contains("libzstd-dev"),
            "{}",
            said(&o)
        );
    }
}

/// With the feature, a missing ELF says in one line how to build it.
#[cfg(feature = "avr")]
#[test]
fn the_avr_target_with_a_missing_elf_exits_2_saying_how_to_build_it() {
    let d = TempDir::new("avr");
    let s = d.write("quiet.toml", QUIET);
    let elf = d.path("no-such.elf");
    let o = kneexo(
        &d.0,
        args!["run", s, "--target", format!("avr:{}", elf.display())],
    );
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{}", said(&o));
    assert!(err.contains("no-such.elf"), "{}", said(&o));
    assert!(err.contains("cargo build --release"), "{}", said(&o));
}

#[test]
fn a_missing_scenario_file_exits_2_naming_the_file() {
    let d = TempDir::new("missing");
    let missing = d.path("no-such-scenario.toml");
    let o = kneexo(&d.0, args!["run", missing]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    assert!(err.contains("no-such-scenario.toml"), "{}", said(&o));
    assert!(err.contains("cannot read the scenario"), "{}", said(&o));
}

#[test]
fn a_serial_port_that_does_not_exist_exits_2() {
    let d = TempDir::new("serial");
    let s = d.write("quiet.toml", QUIET);
    let port = d.path("ttyNONE");
    let target = format!("serial:{}", port.display());
    let o = kneexo(&d.0, args!["run", s, "--target", target, "--yes"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr).contains("cannot open serial port"),
        "{}",
        said(&o)
    );
}

/// A scenario that impairs the simulated link cannot run on a serial target without a
/// simulator's control channel: it exits 2 naming the `[link]` section's line, before it
/// sends anything (a pseudo-terminal nobody answers stands in for the exo).
#[test]
fn a_link_scenario_on_hardware_exits_2_naming_the_link_section() {
    let d = TempDir::new("link-on-hardware");
    let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
    let path = nix::unistd::ttyname(&pty.slave).expect("its name");
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/link/cut.toml");
    let target = format!("serial:{}", path.display());
    let o = kneexo(&d.0, args!["run", scenario, "--target", target]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    let line = std::fs::read_to_string(&scenario)
        .unwrap()
        .lines()
        .position(|l| l.trim() == "[link]")
        .expect("cut.toml has a [link] section")
        + 1;
    let err = text(&o.stderr);
    assert!(
        err.contains(&format!(
            "scenarios/link/cut.toml:{line}:1: [link] impairments needs the simulator"
        )) && err.contains("--sim-control"),
        "{}",
        said(&o)
    );
    assert_eq!(bytes_written_to(&pty.master), 0, "nothing was sent");
    assert!(
        !d.path("kneexo-traces").exists(),
        "no trace was left behind"
    );
}

/// The bytes waiting on a pseudo-terminal's master side: what was written to its slave.
fn bytes_written_to(master: &std::os::fd::OwnedFd) -> usize {
    use nix::fcntl::{FcntlArg, OFlag, fcntl};
    fcntl(master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).expect("non-blocking master");
    let mut n = 0;
    let mut buf = [0u8; 256];
    loop {
        match nix::unistd::read(master, &mut buf) {
            Ok(0) | Err(_) => return n,
            Ok(k) => n += k,
        }
    }
}

/// A plant fault cannot be injected into real hardware: the scenario is refused before the
/// port is opened (zero bytes on the line, no trace), naming the action as the scenario
/// says it and its place, in one message.
#[test]
fn a_sim_only_action_on_hardware_is_refused_before_anything_is_sent() {
    let d = TempDir::new("sim-action-on-hardware");
    let scenario =
        format!("{QUIET}\n[[action]]\nat_s = 1.0\ndo = \"pump_weak\"\nflow_percent = 0\n");
    let s = d.write("weak.toml", &scenario);
    let line = scenario
        .lines()
        .position(|l| l == "[[action]]")
        .expect("the action")
        + 1;
    let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
    let path = nix::unistd::ttyname(&pty.slave).expect("its name");
    let o = kneexo(
        &d.0,
        args!["run", s, "--target", format!("serial:{}", path.display())],
    );
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    let expected = format!("weak.toml:{line}:1: `do = \"pump_weak\"` needs the simulator");
    assert!(err.contains(&expected), "{}", said(&o));
    assert_eq!(
        err.matches("needs the simulator").count(),
        1,
        "{}",
        said(&o)
    );
    assert!(
        !err.contains("PumpWeak"),
        "no Rust debug form: {}",
        said(&o)
    );
    assert_eq!(bytes_written_to(&pty.master), 0, "nothing was sent");
    assert!(
        !d.path("kneexo-traces").exists(),
        "no trace was left behind"
    );

    // The same against a TCP target: not even a connection is made.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a local port");
    listener.set_nonblocking(true).expect("non-blocking");
    let addr = listener.local_addr().unwrap();
    let o = kneexo(&d.0, args!["run", s, "--target", format!("tcp:{addr}")]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(text(&o.stderr).contains(&expected), "{}", said(&o));
    assert!(
        matches!(listener.accept(), Err(e) if e.kind() == std::io::ErrorKind::WouldBlock),
        "the harness connected"
    );
}

/// Logs written to a file (not a terminal) carry no colour codes.
#[test]
fn logs_redirected_to_a_file_have_no_colour_codes() {
    let d = TempDir::new("plain-logs");
    let s = d.write("quiet.toml", QUIET);
    let o = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args([std::ffi::OsStr::new("run"), s.as_os_str()])
        .current_dir(&d.0)
        .env("RUST_LOG", "debug")
        .output()
        .expect("run the kneexo binary");
    assert_eq!(code(&o), 0, "{}", said(&o));
    let err = text(&o.stderr);
    assert!(
        err.contains("DEBUG"),
        "debug logs were written: {}",
        said(&o)
    );
    assert!(!err.contains('\u{1b}'), "{}", said(&o));
}

/// An error whose message already names its cause says it once.
#[test]
fn a_missing_scenario_is_named_once_with_its_cause() {
    let d = TempDir::new("missing");
    let o = kneexo(&d.0, args!["run", d.path("nowhere.toml")]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    let err = text(&o.stderr);
    assert!(err.contains("nowhere.toml"), "{}", said(&o));
    assert_eq!(
        err.matches("No such file or directory").count(),
        1,
        "{}",
        said(&o)
    );
}

/// Starts `kneexo sim serve --pty` in `dir`; returns the server and its standard output.
fn serve_on_a_pty(
    dir: &Path,
) -> (
    std::process::Child,
    std::io::BufReader<std::process::ChildStdout>,
) {
    let mut server = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args([
            "sim",
            "serve",
            "--pty",
            "--report-s",
            "0",
            "--spin-us",
            "200",
        ])
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start the server");
    let out = std::io::BufReader::new(server.stdout.take().unwrap());
    (server, out)
}

/// `kneexo sim serve` as a user runs it: it prints the two endpoints, a scenario run against
/// them from another process passes, and Ctrl-C (SIGINT) stops it with its report and exit 0.
#[test]
fn sim_serve_prints_its_endpoints_serves_a_run_and_reports_at_ctrl_c() {
    use std::io::BufRead;
    let d = TempDir::new("serve");
    let (mut server, mut out) = serve_on_a_pty(&d.0);
    let mut endpoint = |prefix: &str| {
        let mut line = String::new();
        while out.read_line(&mut line).expect("server output") > 0 {
            if let Some(rest) = line.trim().strip_prefix(prefix) {
                return rest.trim().to_string();
            }
            line.clear();
        }
        panic!("the server never printed `{prefix}`");
    };
    let device = endpoint("device link:");
    let control = endpoint("control channel:");
    assert!(device.starts_with("serial:/dev/"), "{device}");
    let s = d.write("quiet.toml", QUIET);
    let o = kneexo(
        &d.0,
        args!["run", s, "--target", device, "--sim-control", control],
    );
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(server.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("Ctrl-C");
    let status = server.wait().expect("the server stops");
    let mut report = String::new();
    std::io::Read::read_to_string(&mut out, &mut report).unwrap();
    assert_eq!(code(&o), 0, "{}", said(&o));
    assert!(text(&o.stdout).contains("verdict: PASS"), "{}", said(&o));
    assert!(status.success(), "{status:?}\n{report}");
    assert!(
        report.contains("loop: ") && report.contains("1 clients"),
        "{report}"
    );
}

/// `--live` as a user gives it: `sim serve --live=127.0.0.1:0` prints where Foxglove
/// connects and listens there until Ctrl-C; `run --live` says where, draws no status line
/// when stderr is not a terminal, and a non-loopback address needs `--live-allow-remote`.
#[test]
fn live_flags_print_where_foxglove_connects_and_keep_to_loopback() {
    use std::io::BufRead;
    let d = TempDir::new("live");
    let mut server = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args([
            "sim",
            "serve",
            "--tcp",
            "127.0.0.1:0",
            "--live=127.0.0.1:0",
            "--report-s",
            "0",
        ])
        .current_dir(&d.0)
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start the server");
    let mut out = std::io::BufReader::new(server.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).expect("server output");
    let addr = line
        .trim()
        .strip_prefix("live view:")
        .and_then(|r| r.trim().strip_prefix("ws://"))
        .and_then(|r| r.split_whitespace().next())
        .unwrap_or_else(|| panic!("the first line names the live view: {line}"))
        .to_string();
    let addr: std::net::SocketAddr = addr.parse().expect("ADDR:PORT");
    assert!(addr.ip().is_loopback() && addr.port() != 0, "{addr}");
    std::net::TcpStream::connect(addr).expect("the live view listens");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(server.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("Ctrl-C");
    assert!(server.wait().expect("the server stops").success());

    let s = d.write("quiet.toml", QUIET);
    let o = kneexo(
        &d.0,
        args!["run", s, "--live=127.0.0.1:0", "--trace", d.path("t.jsonl")],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    let err = text(&o.stderr);
    assert!(err.contains("live view: ws://127.0.0.1:"), "{}", said(&o));
    assert!(
        !err.contains("\x1b[2K"),
        "no status line on a pipe: {}",
        said(&o)
    );
    let o = kneexo(
        &d.0,
        args!["run", s, "--live=0.0.0.0:0", "--trace", d.path("t.jsonl")],
    );
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr).contains("--live-allow-remote"),
        "{}",
        said(&o)
    );
}

/// A link impairment out of range is refused before anything is served.
#[test]
fn sim_serve_refuses_an_impairment_out_of_range() {
    let d = TempDir::new("serve-bad");
    let o = kneexo(&d.0, args!["sim", "serve", "--flip-rate", "5"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr).contains("--flip-rate must be 0 … 0.1 (a probability), got 5"),
        "{}",
        said(&o)
    );
}

/// The keys of a JSON object, sorted.
fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v
        .as_object()
        .unwrap_or_else(|| panic!("an object, got {v}"))
        .keys()
        .cloned()
        .collect();
    k.sort();
    k
}

fn assert_keys(v: &serde_json::Value, want: &[&str], at: &str) {
    let mut want: Vec<String> = want.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(keys(v), want, "keys of {at}");
}

fn assert_number(v: &serde_json::Value, at: &str) {
    assert!(
        v.as_f64().is_some_and(f64::is_finite),
        "{at} is a finite number, got {v}"
    );
}

#[test]
fn model_json_has_exactly_the_shape_of_issues_3_and_14_and_everything_the_text_report_shows() {
    let d = TempDir::new("model");
    let o = kneexo(&d.0, args!["model", "--json"]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("model --json is JSON");
    assert_keys(
        &v,
        &[
            "table1",
            "cycle",
            "table1_printed",
            "max_torque_at_8_bar_nm",
            "subject_moments_right_leg",
            "parameters",
            "figures",
            "sensitivity",
            "choices",
            "pump_fill",
            "refused_steps",
        ],
        "the top level",
    );
    // Issue 14: every cycle figure beside the paper's, marked fitted or predicted.
    let figures = v["figures"].as_array().expect("figures is a list");
    assert!(figures.iter().any(|f| f["role"] == "predicted"));
    for f in figures {
        assert_keys(
            f,
            &[
                "name",
                "unit",
                "paper",
                "model",
                "error",
                "tolerance",
                "role",
                "within",
            ],
            "figures[]",
        );
        assert_number(&f["model"], "figures[].model");
    }
    assert!(!v["sensitivity"].as_array().expect("a list").is_empty());
    assert_keys(&v["table1"], &["paper_inputs", "simulated"], "table1");
    for source in ["paper_inputs", "simulated"] {
        let t = &v["table1"][source];
        assert_keys(t, &["BD-04A-20L", "BD-07A-35L"], source);
        for pump in ["BD-04A-20L", "BD-07A-35L"] {
            let p = &t[pump];
            let at = format!("table1.{source}.{pump}");
            assert_keys(
                p,
                &["refill_s", "max_frequency_per_min", "endurance_ratio"],
                &at,
            );
            assert_keys(
                &p["refill_s"],
                &["with_recovery", "without_recovery"],
                &format!("{at}.refill_s"),
            );
            for r in ["with_recovery", "without_recovery"] {
                let legs = &p["refill_s"][r];
                assert_keys(
                    legs,
                    &["one_leg", "both_legs"],
                    &format!("{at}.refill_s.{r}"),
                );
                assert_number(&legs["one_leg"], &format!("{at}.refill_s.{r}.one_leg"));
                assert_number(&legs["both_legs"], &format!("{at}.refill_s.{r}.both_legs"));
            }
            let f = &p["max_frequency_per_min"];
            assert_keys(
                f,
                &["with_recovery", "without_recovery"],
                &format!("{at}.max_frequency_per_min"),
            );
            assert_number(&f["with_recovery"], &at);
            assert_number(&f["without_recovery"], &at);
            assert_number(&p["endurance_ratio"], &format!("{at}.endurance_ratio"));
        }
    }
    let c = &v["cycle"];
    assert_keys(c, &["pressure_bar", "torque_nm"], "cycle");
    assert_keys(
        &c["pressure_bar"],
        &["charged", "standing", "after_return", "transparent"],
        "cycle.pressure_bar",
    );
    assert_keys(
        &c["torque_nm"],
        &["rise_start", "standing", "sit_peak"],
        "cycle.torque_nm",
    );
    for k in ["charged", "standing", "after_return", "transparent"] {
        assert_number(&c["pressure_bar"][k], k);
    }
    for k in ["rise_start", "standing", "sit_peak"] {
        assert_number(&c["torque_nm"][k], k);
    }
    // Eq. 1 on the paper's pressures (2.46 → 3.2 bar, both PAMs, BD-04A-20L): 7.21 s.
    let both = v["table1"]["paper_inputs"]["BD-04A-20L"]["refill_s"]["with_recovery"]["both_legs"]
        .as_f64()
        .unwrap();
    assert!(
        (both - 7.21).abs() < 0.01,
        "computed from Eq. 1, got {both}"
    );
    // What the text report shows beside: the paper's cycle figures with their tolerances
    // (the paper's 3.2 bar charge, its 20 N·m at 8 bar), Table I as printed, the moments,
    // the parameters with their provenance.
    let figures = v["figures"].as_array().unwrap();
    let first = &figures[0];
    assert_eq!(
        (&first["name"], &first["paper"], &first["role"]),
        (
            &serde_json::json!("charged"),
            &serde_json::json!(3.2),
            &serde_json::json!("setpoint")
        )
    );
    let eight_bar = figures.last().unwrap();
    assert_eq!(eight_bar["paper"], 20.0);
    assert_eq!(eight_bar["model"], v["max_torque_at_8_bar_nm"]);
    let printed = &v["table1_printed"]["BD-04A-20L"]["refill_s"]["with_recovery"]["both_legs"];
    assert_eq!(printed, 7.21, "as printed in the paper's Table I");
    for who in ["assisted", "unassisted"] {
        assert_number(
            &v["subject_moments_right_leg"][who]["stand_up_subject_nm"],
            who,
        );
    }
    let params = v["parameters"].as_array().unwrap();
    assert!(params.len() > 10, "{params:?}");
    for p in params {
        let prov = p["provenance"].as_str().unwrap();
        assert!(
            ["paper", "datasheet", "derived", "fitted", "assumed"].contains(&prov),
            "{p}"
        );
        assert_number(&p["value"], p["name"].as_str().unwrap());
    }
}

#[test]
fn run_json_speaks_bar_gauge_and_snake_case_names() {
    let d = TempDir::new("run-json");
    let s = d.write("one.toml", ONE_REP);
    let o = kneexo(
        &d.0,
        args!["run", s, "--json", "--trace", d.path("t.jsonl")],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("run --json is JSON");
    let left = &v["repetitions"]["left"][0];
    let charged = left["charged_bar_gauge"].as_f64().unwrap();
    assert!(
        (charged - 3.2).abs() < 0.1,
        "the 3.2 bar setpoint in bar gauge: {left}"
    );
    let phases: Vec<&str> = left["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["phase"].as_str().unwrap())
        .collect();
    assert_eq!(phases[..2], ["torque", "damper"], "{left}");
    assert_eq!(left["phases"][0]["paper_state"], 4);
    assert_eq!(left["phases"][0]["cause"], "rise_detected");
    assert_eq!(v["outcomes"][0]["passed"], true);
}

#[test]
fn trace_summary_reads_a_trace_and_names_its_scenario() {
    let d = TempDir::new("summary");
    let s = d.write("quiet.toml", QUIET);
    let trace = d.path("quiet.jsonl");
    assert_eq!(code(&kneexo(&d.0, args!["run", s, "--trace", trace])), 0);
    let o = kneexo(&d.0, args!["trace", "summary", trace]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let out = text(&o.stdout);
    assert!(out.contains("quiet"), "{}", said(&o));
    assert!(out.contains("sim"), "the target: {}", said(&o));
    assert!(
        out.contains(
            "calibration valid: encoders 1024 / 1024 counts, pressure 102 counts, load cells 512 / 512 counts"
        ),
        "the device's calibration: {}",
        said(&o)
    );
}

#[test]
fn calibrate_json_finds_a_sim_offset_and_traces_the_write() {
    let d = TempDir::new("calibrate");
    let o = kneexo(
        &d.0,
        args![
            "calibrate",
            "--sim-offset",
            "pressure=-7",
            "--samples",
            "50",
            "--json"
        ],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    assert_eq!(
        v["before"]["Valid"]["pressure_zero_adc"],
        102,
        "{}",
        said(&o)
    );
    assert_eq!(v["after"]["pressure_zero_adc"], 95, "{}", said(&o));
    assert_eq!(v["after"]["angle_zero_counts"][0], 1024, "{}", said(&o));
    let trace = d.path("kneexo-traces/calibrate.sim.jsonl");
    let s = kneexo(&d.0, args!["trace", "summary", trace]);
    assert!(
        text(&s.stdout)
            .contains("calibration valid: encoders 1024 / 1024 counts, pressure 95 counts"),
        "{}",
        said(&s)
    );
}

#[test]
fn identify_pump_json_gives_the_papers_three_figures() {
    let d = TempDir::new("identify");
    let o = kneexo(&d.0, args!["identify", "pump", "--fill-s", "6", "--json"]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    for key in ["p_max_bar", "k_s", "r2"] {
        assert_number(&v[key], key);
    }
    let p_max = v["p_max_bar"].as_f64().unwrap();
    assert!((3.2..3.45).contains(&p_max), "{}", said(&o));
    let o = kneexo(&d.0, args!["identify", "pump", "--pump", "BD-99"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr).contains("--pump `BD-99`: expected `BD-04A-20L` or `BD-07A-35L`"),
        "{}",
        said(&o)
    );
}

#[test]
fn identify_volume_writes_a_result_that_a_scenario_and_the_model_take_as_measured() {
    let d = TempDir::new("identify-volume");
    let out = d.path("rig-volume.toml");
    let o = kneexo(
        &d.0,
        args![
            "identify",
            "volume",
            "--sim-dead-volume-cm3",
            "25",
            "--json",
            "--out",
            out
        ],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    for key in ["dead_volume_cm3", "residual_cm3", "quantisation_cm3"] {
        assert_number(&v[key], key);
    }
    let (cm3, bound) = (
        v["dead_volume_cm3"].as_f64().unwrap(),
        v["quantisation_cm3"].as_f64().unwrap(),
    );
    assert!((cm3 - 25.0).abs() <= bound, "{}", said(&o));
    assert_eq!(
        v["shares"].as_array().map(Vec::len),
        Some(4),
        "{}",
        said(&o)
    );
    let file = std::fs::read_to_string(&out).unwrap();
    assert!(
        file.contains("kind = \"volume\"") && file.contains("target = \"sim\""),
        "{file}"
    );
    let scenario = d.write(
        "rig.toml",
        &format!("{QUIET}\n[sim]\nidentified = [\"rig-volume.toml\"]\n"),
    );
    let trace = d.path("rig.jsonl");
    let o = kneexo(&d.0, args!["run", scenario, "--trace", trace]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    assert!(
        text(&o.stdout).contains(&format!(
            "model with measured dead volume {cm3:.2} cm³ from"
        )),
        "{}",
        said(&o)
    );
    let header = std::fs::read_to_string(&trace).unwrap();
    let header: serde_json::Value = serde_json::from_str(header.lines().next().unwrap()).unwrap();
    let recorded = &header["data"]["identified"][0];
    assert_eq!(recorded["kind"], "volume", "{header}");
    assert!((recorded["dead_volume_m3"].as_f64().unwrap() * 1e6 - cm3).abs() < 1e-9);
    let o = kneexo(&d.0, args!["model", "--identified", out]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let line = text(&o.stdout)
        .lines()
        .find(|l| l.contains("cylinder.dead_volume"))
        .map(str::to_string)
        .unwrap_or_default();
    assert!(
        line.contains(&format!("{cm3:.6}")) && line.contains("Measured"),
        "{line}"
    );
    let o = kneexo(&d.0, args!["identify", "volume", "--charge-bar", "9"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
}

#[test]
fn calibrate_refuses_bad_offsets_and_offsets_on_hardware_before_opening_it() {
    let d = TempDir::new("calibrate-bad");
    let o = kneexo(&d.0, args!["calibrate", "--sim-offset", "knee=3"]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(text(&o.stderr).contains("`knee`: not a sensor (one of angle_left, angle_right, pressure, force_left, force_right)"), "{}", said(&o));
    let o = kneexo(
        &d.0,
        args![
            "calibrate",
            "--port",
            "/dev/kneexo-no-such-port",
            "--sim-offset",
            "pressure=3"
        ],
    );
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr)
            .contains("--sim-offset needs a simulated target; serial:/dev/kneexo-no-such-port"),
        "{}",
        said(&o)
    );
}

#[test]
fn run_exports_and_plots_beside_its_trace_and_trace_plot_draws_svg_and_png() {
    let d = TempDir::new("export");
    let s = d.write("one.toml", ONE_REP);
    let trace = d.path("one.jsonl");
    let fig = d.path("one.png");
    let o = kneexo(
        &d.0,
        args![
            "run", s, "--trace", trace, "--export", "csv", "--export", "mcap", "--plot", fig
        ],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    for name in ["one.csv", "one.events.csv", "one.mcap"] {
        assert!(d.path(name).is_file(), "{name}: {}", said(&o));
    }
    let csv = std::fs::read_to_string(d.path("one.csv")).unwrap();
    assert!(csv.starts_with("t_s,device_time_s,seq,p_manifold_pa,p_manifold_bar_gauge,"));
    let mcap = std::fs::read(d.path("one.mcap")).unwrap();
    assert_eq!(&mcap[..8], b"\x89MCAP0\r\n", "the MCAP magic");
    let png = std::fs::read(&fig).expect("the figure of --plot");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = d.path("one.svg");
    let o = kneexo(&d.0, args!["trace", "plot", trace, "-o", svg]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    let text_svg = std::fs::read_to_string(&svg).unwrap();
    assert!(text_svg.contains("<svg") && text_svg.contains("one-rep on sim: PASS"));
    assert!(text_svg.contains("torque, N·m"), "axis labels with units");
}

#[test]
fn trace_export_without_an_output_and_plot_to_an_unknown_format_exit_2() {
    let d = TempDir::new("export-bad");
    let s = d.write("quiet.toml", QUIET);
    let trace = d.path("quiet.jsonl");
    assert_eq!(code(&kneexo(&d.0, args!["run", s, "--trace", trace])), 0);
    let o = kneexo(&d.0, args!["trace", "export", trace]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(text(&o.stderr).contains("--csv"), "{}", said(&o));
    let o = kneexo(&d.0, args!["trace", "plot", trace, "-o", d.path("x.jpg")]);
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(text(&o.stderr).contains(".svg or .png"), "{}", said(&o));
}

#[test]
fn trace_diff_of_a_trace_with_itself_exits_0() {
    let d = TempDir::new("diff-same");
    let s = d.write("one.toml", ONE_REP);
    let trace = d.path("one.jsonl");
    assert_eq!(code(&kneexo(&d.0, args!["run", s, "--trace", trace])), 0);
    let o = kneexo(&d.0, args!["trace", "diff", trace, trace]);
    assert_eq!(code(&o), 0, "{}", said(&o));
    assert!(
        text(&o.stdout).contains("same within tolerances"),
        "{}",
        said(&o)
    );
}

#[test]
fn trace_diff_of_another_seed_or_another_scenario_exits_1() {
    let d = TempDir::new("diff-other");
    let a = d.write("a.toml", ONE_REP);
    let seed = d.write("seed.toml", &ONE_REP.replace("seed = 1", "seed = 2"));
    let other = d.write(
        "other.toml",
        &ONE_REP.replace("setpoint_bar_gauge = 3.2", "setpoint_bar_gauge = 2.5"),
    );
    let (ta, ts, to) = (d.path("a.jsonl"), d.path("s.jsonl"), d.path("o.jsonl"));
    for (s, t) in [(&a, &ta), (&seed, &ts), (&other, &to)] {
        let o = kneexo(&d.0, args!["run", s, "--trace", t]);
        assert_eq!(code(&o), 0, "{}", said(&o));
    }
    let o = kneexo(&d.0, args!["trace", "diff", ta, to]);
    assert_eq!(
        code(&o),
        1,
        "a 2.5 bar session differs from a 3.2 bar one: {}",
        said(&o)
    );
    assert!(text(&o.stdout).contains("traces differ"), "{}", said(&o));
    let o = kneexo(&d.0, args!["trace", "diff", ta, ts]);
    assert_eq!(
        code(&o),
        1,
        "another seed's noise differs beyond the tolerances: {}",
        said(&o)
    );
}

#[test]
fn trace_summary_of_a_file_that_is_not_a_trace_exits_2() {
    let d = TempDir::new("not-a-trace");
    let f = d.write("x.jsonl", "{\"type\":\"cue\",\"data\":{}}\n");
    let o = kneexo(&d.0, args!["trace", "summary", f]);
    assert_eq!(code(&o), 2, "{}", said(&o));
}

#[test]
fn suite_runs_a_folder_and_writes_junit_xml() {
    let d = TempDir::new("suite");
    d.write("scenarios/quiet.toml", QUIET);
    d.write("scenarios/more/one-rep.toml", ONE_REP);
    let junit = d.path("junit.xml");
    let o = kneexo(
        &d.0,
        args![
            "suite",
            d.path("scenarios"),
            "--junit",
            junit,
            "--traces",
            d.path("traces")
        ],
    );
    assert_eq!(code(&o), 0, "{}", said(&o));
    assert!(
        text(&o.stdout).contains("2 passed, 0 failed, 0 could not run"),
        "{}",
        said(&o)
    );
    let xml = std::fs::read_to_string(&junit).expect("the JUnit file is written");
    assert!(xml.starts_with("<?xml"), "an XML declaration: {xml}");
    assert!(xml.contains("<testsuites"), "{xml}");
    assert_eq!(
        xml.matches("<testsuite ").count(),
        2,
        "one suite per scenario: {xml}"
    );
    assert_eq!(
        xml.matches("<testcase ").count(),
        3,
        "one case per expectation: {xml}"
    );
    assert!(!xml.contains("<failure"), "{xml}");
    assert!(xml.trim_end().ends_with("</testsuites>"), "{xml}");
    // Traces are named as `run` names them, below the scenario's own subfolder.
    for t in ["traces/quiet.sim.jsonl", "traces/more/one-rep.sim.jsonl"] {
        assert!(d.path(t).is_file(), "{t}: {}", said(&o));
    }
    // Each verdict as it finishes, with the progress: the second line says 2/2, nothing left.
    let out = text(&o.stdout);
    let lines: Vec<&str> = out.lines().collect();
    assert!(
        lines[0].starts_with("PASS  ")
            && lines[0].contains("one-rep.toml")
            && lines[0].contains("[1/2, "),
        "{out}"
    );
    assert!(
        lines[0].contains("left]"),
        "an estimate of what is left: {out}"
    );
    assert!(
        lines[1].contains("quiet.toml")
            && lines[1].contains("[2/2, ")
            && !lines[1].contains("left]"),
        "{out}"
    );
    // Times: the whole run, each scenario's, and each case's own (a check, far shorter than
    // its scenario's session).
    let times = junit_times(&xml);
    assert_eq!(times.len(), 1 + 2 + 3, "{xml}");
    let (total, suite_one, suite_quiet) = (times[0], times[1], times[3]);
    assert!(total >= suite_one + suite_quiet - 0.01, "{times:?}");
    assert!(times[2] < suite_one / 10.0, "{times:?}");
    assert!(
        times[4] < suite_quiet / 10.0 && times[5] < suite_quiet / 10.0,
        "{times:?}"
    );
}

/// The `time="…"` attributes of a JUnit file, in document order.
fn junit_times(xml: &str) -> Vec<f64> {
    xml.split(" time=\"")
        .skip(1)
        .map(|rest| {
            rest.split('"')
                .next()
                .unwrap()
                .parse()
                .expect("a number of seconds")
        })
        .collect()
}

#[test]
fn suite_jobs_runs_side_by_side_and_reports_in_path_order_and_not_on_a_device() {
    let d = TempDir::new("suite-jobs");
    d.write("s/a-quiet.toml", QUIET);
    d.write("s/b-one.toml", ONE_REP);
    d.write(
        "s/c-quiet.toml",
        &QUIET.replace("name = \"quiet\"", "name = \"quiet-c\""),
    );
    let order = |jobs: &str, junit: &PathBuf| {
        let o = kneexo(
            &d.0,
            args![
                "suite",
                d.path("s"),
                "--jobs",
                jobs,
                "--junit",
                junit,
                "--traces",
                d.path(jobs)
            ],
        );
        assert_eq!(code(&o), 0, "{}", said(&o));
        let names: Vec<String> = text(&o.stdout)
            .lines()
            .filter(|l| l.starts_with("PASS"))
            .map(|l| l.split_whitespace().nth(1).unwrap().to_string())
            .collect();
        let xml = std::fs::read_to_string(junit).unwrap();
        let suites: Vec<String> = xml
            .split("<testsuite name=\"")
            .skip(1)
            .map(|r| r.split('"').next().unwrap().to_string())
            .collect();
        (names, suites)
    };
    let (one, two) = (order("1", &d.path("j1.xml")), order("3", &d.path("j3.xml")));
    assert_eq!(one.0.len(), 3);
    assert_eq!(one, two, "the same order with 3 jobs as with 1");
    let o = kneexo(
        &d.0,
        args![
            "suite",
            d.path("s"),
            "--jobs",
            "2",
            "--target",
            "tcp:127.0.0.1:9"
        ],
    );
    assert_eq!(code(&o), 2, "{}", said(&o));
    assert!(
        text(&o.stderr).contains("only the simulated targets"),
        "{}",
        said(&o)
    );
}

#[test]
fn suite_with_a_failing_and_a_broken_scenario_exits_2_and_reports_both_in_junit() {
    let d = TempDir::new("suite-bad");
    d.write("s/quiet.toml", QUIET);
    d.write(
        "s/failing.toml",
        &format!("{QUIET}\n[[expect]]\nkind = \"pump_on_time\"\nlabel = \"impossible\"\nmax_s = -0.0\n[[expect]]\nkind = \"fault\"\nfault = \"pump_timeout\"\nwithin_ms = 1\n"),
    );
    d.write("s/broken.toml", "[scenario]\n");
    let junit = d.path("junit.xml");
    let o = kneexo(
        &d.0,
        args![
            "suite",
            d.path("s"),
            "--junit",
            junit,
            "--traces",
            d.path("t")
        ],
    );
    assert_eq!(
        code(&o),
        2,
        "a scenario that could not run wins: {}",
        said(&o)
    );
    assert!(
        text(&o.stdout).contains("1 passed, 1 failed, 1 could not run"),
        "{}",
        said(&o)
    );
    let xml = std::fs::read_to_string(&junit).expect("the JUnit file is written");
    assert!(xml.contains("<failure"), "{xml}");
    assert!(xml.contains("<error"), "{xml}");
}

/// `kneexo flash` as a user runs it, with a stand-in for avrdude that records its arguments
/// and a served virtual exo in place of the board: it runs avrdude with the Mega 2560's
/// bootloader arguments, then confirms the handshake over the same port and prints the
/// firmware's identity; a failing avrdude exits 2 and no handshake is tried.
#[test]
fn flash_runs_avrdude_with_the_bootloader_arguments_then_confirms_the_handshake() {
    use std::io::BufRead;
    use std::os::unix::fs::PermissionsExt;
    let d = TempDir::new("flash");
    let hex = d.write("fw.hex", ":00000001FF\n");
    let args_file = d.path("avrdude-args");
    let fake = d.write(
        "avrdude",
        &format!("#!/bin/sh\necho \"$@\" > '{}'\n", args_file.display()),
    );
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let failing = d.write("avrdude-fails", "#!/bin/sh\nexit 3\n");
    std::fs::set_permissions(&failing, std::fs::Permissions::from_mode(0o755)).unwrap();

    let (mut server, mut out) = serve_on_a_pty(&d.0);
    let mut line = String::new();
    let port = loop {
        line.clear();
        assert!(
            out.read_line(&mut line).expect("server output") > 0,
            "no endpoint"
        );
        if let Some(rest) = line.trim().strip_prefix("device link:") {
            break rest.trim().trim_start_matches("serial:").to_string();
        }
    };
    let o = kneexo(
        &d.0,
        args!["flash", "--port", port, "--hex", hex, "--avrdude", fake],
    );
    let bad = kneexo(
        &d.0,
        args!["flash", "--port", port, "--hex", hex, "--avrdude", failing],
    );
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(server.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("Ctrl-C");
    server.wait().expect("the server stops");

    assert_eq!(code(&o), 0, "{}", said(&o));
    let recorded = std::fs::read_to_string(&args_file).expect("avrdude ran");
    assert_eq!(
        recorded.trim(),
        format!(
            "-p atmega2560 -c wiring -P {port} -b 115200 -D -U flash:w:{}:i",
            hex.display()
        )
    );
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains(&format!("schema id {:#010x}", kneexo_protocol::SCHEMA_ID)),
        "{stdout}"
    );
    assert!(stdout.contains("control rate 1000 Hz"), "{stdout}");
    assert!(stdout.contains("last reset: PowerOn"), "{stdout}");
    assert_eq!(code(&bad), 2, "{}", said(&bad));
    assert!(text(&bad.stderr).contains("failed with"), "{}", said(&bad));
    assert!(!text(&bad.stdout).contains("schema id"), "{}", said(&bad));
}

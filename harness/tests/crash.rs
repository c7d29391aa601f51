//! A run killed with SIGKILL keeps its trace: the writer hands records to the operating
//! system within 100 ms, so what happened more than 100 ms before the kill is in the file,
//! and the reader accepts the file as it was left (no `end` record, maybe a cut line).

#![cfg(unix)]

use std::process::Command;
use std::time::{Duration, Instant};

use kneexo_harness::trace::{Record, Trace};
use kneexo_protocol::Command as DeviceCommand;
use serialport::SerialPort as _;

const SCENARIO: &str = "[scenario]\nname = \"killed\"\n\n[[motion]]\nsit_s = 30.0\n";

fn hellos(trace: &Trace) -> usize {
    trace
        .records
        .iter()
        .filter(|r| matches!(r, Record::Sent { message, .. } if matches!(message.command, DeviceCommand::Hello { .. })))
        .count()
}

#[test]
fn a_run_killed_with_sigkill_keeps_its_trace_up_to_the_last_100_ms() {
    // A pseudo-terminal with nobody on the device side: the harness sends its hello every
    // 200 ms and waits for an answer that never comes.
    let (master, slave) = serialport::TTYPort::pair().expect("a pty pair");
    let device = slave.name().expect("the pty has a name");
    drop(slave);
    let dir = std::env::temp_dir().join(format!("kneexo-crash-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("killed.toml");
    std::fs::write(&scenario, SCENARIO).unwrap();
    let trace_path = dir.join("killed.jsonl");
    let mut child = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args(["run", scenario.to_str().unwrap(), "--target"])
        .arg(format!("serial:{device}"))
        .arg("--trace")
        .arg(&trace_path)
        .arg("--yes")
        .spawn()
        .expect("kneexo starts");

    // Wait until the first hello has reached the file, then 600 ms more: the second hello
    // (200 ms after the first) is then at least 400 ms old.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(
            Instant::now() < deadline,
            "the first hello never reached the trace"
        );
        if let Ok(t) = Trace::read(&trace_path)
            && hellos(&t) >= 1
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(600));
    child.kill().expect("SIGKILL");
    let status = child.wait().unwrap();
    assert!(!status.success());

    let t = Trace::read(&trace_path).expect("a killed run's trace still reads");
    assert_eq!(t.header.scenario, "killed");
    assert!(!t.closed, "no end record: the process was killed");
    assert!(
        hellos(&t) >= 2,
        "records older than 100 ms are in the file: {} hellos",
        hellos(&t)
    );
    drop(master);
    let _ = std::fs::remove_dir_all(dir);
}

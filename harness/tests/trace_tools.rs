//! `trace summary` and `trace diff` on real simulator traces, each changed in memory the way
//! a damaged link, a regression or a crash would change it: a fault event lost, two legs'
//! same-millisecond events in swapped order, a trace cut short, a valve that switched
//! otherwise, a verdict that flipped, a signal off by one or two sensor counts.

use kneexo_harness::runner::{RunOptions, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_harness::trace::tools::{Tolerances, diff, force_count_n, pressure_count_bar, summary};
use kneexo_harness::trace::{Record, Trace};
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::sim::SimReply;
use kneexo_protocol::{Actuators, DeviceMessage, EventKind, Telemetry, Valve};

/// Charged with the large pump, one rise, then an emergency stop while standing.
const STOP: &str = r#"
[scenario]
name = "stop"
seed = 3

[device]
setpoint_bar_gauge = 3.2

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 5.0

[[motion]]
stand_up_s = 2.0

[[motion]]
stand_s = 2.0

[[action]]
at_s = 8.0
do = "emergency_stop"

[[expect]]
kind = "fault"
label = "emergency stop"
fault = "emergency_stop"
within_ms = 22
"#;

/// Runs [`STOP`] once per test binary and reads its trace (its files removed at once).
fn stop_trace() -> Trace {
    static TRACE: std::sync::OnceLock<Trace> = std::sync::OnceLock::new();
    TRACE
        .get_or_init(|| {
            let dir =
                std::env::temp_dir().join(format!("kneexo-trace-tools-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let scenario = dir.join("stop.toml");
            std::fs::write(&scenario, STOP).unwrap();
            let trace = dir.join("stop.sim.jsonl");
            let r = run_scenario(
                &scenario,
                &RunOptions {
                    target: TargetSpec::Sim,
                    trace: Some(trace.clone()),
                    interrupt: Interrupt::new(),
                },
            )
            .expect("the scenario runs");
            assert!(r.passed(), "{:?}", r.outcomes);
            let t = Trace::read(&trace).expect("the trace reads back");
            let _ = std::fs::remove_dir_all(&dir);
            t
        })
        .clone()
}

fn telemetry_mut(r: &mut Record) -> Option<&mut Telemetry> {
    match r {
        Record::Telemetry(f) => match &mut f.message.message {
            DeviceMessage::Telemetry(t) => Some(t),
            _ => None,
        },
        _ => None,
    }
}

fn event_kind(r: &Record) -> Option<(u64, EventKind)> {
    match r.device_message()?.1.message {
        DeviceMessage::Event(e) => Some((e.time_us, e.kind)),
        _ => None,
    }
}

#[test]
fn summary_lists_a_fault_whose_event_was_lost_from_the_telemetry_flag() {
    let mut t = stop_trace();
    let full = summary(&t);
    assert!(full.contains("faults     emergency_stop at "), "{full}");
    assert!(!full.contains("the event lost"), "{full}");
    let before = t.records.len();
    t.records
        .retain(|r| !matches!(event_kind(r), Some((_, EventKind::FaultRaised { .. }))));
    assert_eq!(t.records.len(), before - 1, "one fault event in the trace");
    let lost = summary(&t);
    assert!(
        lost.contains("faults     emergency_stop at ")
            && lost.contains("(flag in telemetry, the event lost)"),
        "{lost}"
    );
}

#[test]
fn a_trace_is_the_same_as_itself_and_swapped_same_millisecond_events_of_two_legs_are_equal() {
    let a = stop_trace();
    assert!(diff(&a, &a, Tolerances::default()).same());
    let mut b = a.clone();
    let events: Vec<usize> = (0..b.records.len())
        .filter(|&i| event_kind(&b.records[i]).is_some())
        .collect();
    let (i, j) = events
        .windows(2)
        .map(|w| (w[0], w[1]))
        .find(
            |&(i, j)| match (event_kind(&b.records[i]), event_kind(&b.records[j])) {
                (
                    Some((t1, EventKind::PhaseChanged { leg: l1, .. })),
                    Some((t2, EventKind::PhaseChanged { leg: l2, .. })),
                ) => t1 / 1000 == t2 / 1000 && l1 != l2,
                _ => false,
            },
        )
        .expect("both legs change phase in the same millisecond somewhere");
    b.records.swap(i, j);
    let d = diff(&a, &b, Tolerances::default());
    assert!(d.same(), "{:?}", d.differences);
}

#[test]
fn a_trace_cut_short_is_said_to_end_early_and_not_compared_past_its_end() {
    let a = stop_trace();
    let mut b = a.clone();
    let cut = b
        .records
        .iter()
        .position(|r| r.device_message().is_some_and(|(t, _)| t > 6.0))
        .unwrap();
    b.records.truncate(cut);
    let d = diff(&a, &b, Tolerances::default());
    assert!(!d.same());
    assert!(
        d.differences[0].starts_with("verdicts: A has them, B none"),
        "verdicts first: {:?}",
        d.differences
    );
    assert!(
        d.differences[1].starts_with("B ends early"),
        "{:?}",
        d.differences
    );
    // Nothing after B's end counts: no transition or signal line beyond the cut, and the
    // emergency stop at 8 s is not reported as missing from B.
    assert_eq!(d.differences.len(), 2, "{:?}", d.differences);
}

#[test]
fn a_valve_difference_names_the_valve_and_its_states() {
    let a = stop_trace();
    let mut b = a.clone();
    let mut changed = 0;
    for r in &mut b.records {
        if let Some(t) = telemetry_mut(r)
            && (3_000_000..3_100_000).contains(&t.time_us)
        {
            let flipped = t.actuators.bits() ^ Valve::Right2.bit();
            t.actuators = Actuators::from_bits(flipped).unwrap();
            changed += 1;
        }
    }
    assert!(changed >= 9, "about 10 samples at 100 Hz: {changed}");
    let d = diff(&a, &b, Tolerances::default());
    let line = d
        .differences
        .iter()
        .find(|l| l.starts_with("right valve 2 (transfer)"))
        .unwrap_or_else(|| panic!("{:?}", d.differences));
    assert!(
        line.contains(&format!("differs in {changed} samples"))
            && line.contains("energised (position 2)")
            && line.contains("de-energised (position 1)"),
        "{line}"
    );
    assert!(!d.differences.iter().any(|l| l.contains("differs by 1.000")));
}

#[test]
fn a_flipped_verdict_comes_first() {
    let a = stop_trace();
    let mut b = a.clone();
    for r in &mut b.records {
        if let Record::Verdict { passed, .. } = r {
            *passed = false;
        }
        if let Some(t) = telemetry_mut(r)
            && t.time_us > 4_000_000
        {
            t.manifold_pressure_pa += 50_000;
        }
    }
    let d = diff(&a, &b, Tolerances::default());
    assert!(
        d.differences[0].starts_with("verdict \"emergency stop\": A PASS"),
        "{:?}",
        d.differences
    );
    assert!(
        d.differences[1].starts_with("manifold pressure at device time"),
        "then the signals: {:?}",
        d.differences
    );
}

#[test]
fn one_sensor_count_is_within_the_default_tolerance_and_two_are_not() {
    let cal = SensorCalibration::DEFAULT;
    let count_pa = (pressure_count_bar(&cal) * 1e5).round() as u32;
    let count_dn = (force_count_n(&cal) * 10.0).round() as i16;
    let shifted = |counts: u32| {
        let mut b = stop_trace();
        for r in &mut b.records {
            if let Some(t) = telemetry_mut(r) {
                t.manifold_pressure_pa += counts * count_pa;
                t.legs[0].cylinder_force_dn += counts as i16 * count_dn;
            }
        }
        b
    };
    let a = stop_trace();
    let one = diff(&a, &shifted(1), Tolerances::default());
    assert!(one.same(), "{:?}", one.differences);
    let two = diff(&a, &shifted(2), Tolerances::default());
    assert!(
        two.differences
            .iter()
            .any(|l| l.starts_with("manifold pressure"))
            && two
                .differences
                .iter()
                .any(|l| l.starts_with("left cylinder force")),
        "{:?}",
        two.differences
    );
}

#[test]
fn another_target_is_a_set_up_difference_not_a_behaviour_difference() {
    let a = stop_trace();
    let mut b = a.clone();
    b.header.target = "avr:firmware.elf".into();
    let d = diff(&a, &b, Tolerances::default());
    assert!(d.same(), "{:?}", d.differences);
    assert_eq!(
        d.setup,
        vec!["target: A sim, B avr:firmware.elf".to_string()]
    );
}

/// Two runs of the same ELF path whose builds differ: the set-up says which firmware each
/// ran, and the behaviour is compared as ever.
#[test]
fn another_build_of_the_firmware_is_a_set_up_difference() {
    let mut a = stop_trace();
    a.header.target = "avr:firmware.elf".into();
    let mut b = a.clone();
    a.header.firmware_sha256 = Some("ab".repeat(32));
    b.header.firmware_sha256 = Some("cd".repeat(32));
    let d = diff(&a, &b, Tolerances::default());
    assert!(d.same(), "{:?}", d.differences);
    assert_eq!(
        d.setup,
        vec![format!(
            "firmware: A ELF sha256 {}, B ELF sha256 {}",
            "ab".repeat(32),
            "cd".repeat(32)
        )]
    );
    b.header.firmware_sha256 = None;
    assert_eq!(
        diff(&a, &b, Tolerances::default()).setup,
        vec![format!(
            "firmware: A ELF sha256 {}, B no emulated firmware",
            "ab".repeat(32)
        )]
    );
    assert!(diff(&a, &a, Tolerances::default()).setup.is_empty());
}

/// The summary of a board run in the emulator names the ELF and the emulator, says how the
/// run differs from the simulator's, and does not call its link ideal: its bytes crossed
/// the emulated UART at the UART's rate. A simulator trace says none of that.
#[test]
fn the_summary_of_an_emulated_board_names_its_firmware_and_how_it_differs_from_sim() {
    let sim = stop_trace();
    let plain = summary(&sim);
    assert!(
        plain.contains("link       ideal (no line rate, no damage)"),
        "{plain}"
    );
    assert!(
        !plain.contains("firmware   ") && !plain.contains("unlike sim"),
        "{plain}"
    );
    let mut board = sim.clone();
    board.header.target = "avr:firmware.elf".into();
    board.header.firmware_sha256 = Some("ab".repeat(32));
    board.header.emulator = Some("simavr, ATmega2560 @ 16 MHz".into());
    board.header.unlike_sim = vec![
        "step time is the board's".into(),
        "bytes at 117 647 baud".into(),
    ];
    let s = summary(&board);
    assert!(
        s.contains(&format!(
            "firmware   ELF sha256 {} in simavr, ATmega2560 @ 16 MHz",
            "ab".repeat(32)
        )),
        "{s}"
    );
    assert!(
        s.contains("unlike sim step time is the board's\nunlike sim bytes at 117 647 baud\n"),
        "{s}"
    );
    assert!(
        s.contains(
            "link       no damage; the bytes cross the emulated board's UART0 at its own rate"
        ),
        "{s}"
    );
    // A scenario's own line rate is said as it is, on the board as on the simulator.
    let mut paced = board.clone();
    for r in &mut paced.records {
        if let Record::Sim {
            reply: SimReply::Link { setup, .. },
            ..
        } = r
        {
            setup.baud = 115_200;
        }
    }
    let s = summary(&paced);
    assert!(s.contains("link       115200 baud 8N1\n"), "{s}");
}

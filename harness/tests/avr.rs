//! The processor-in-the-loop target against simavr's real peripherals: a C probe (built here
//! with avr-gcc, `tests/fixtures/pil_probe.c`) checks the ADC transfer for every count, the
//! I²C bus model through the chip's TWI, the output pins and the UART's line rate; the board
//! firmware's ELF runs shipped scenarios to the same verdicts as `--target sim`.
#![cfg(feature = "avr")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use avr_tester::AvrTester;
use kneexo_harness::targets::avr::adc::{
    SIMAVR_DEFAULT_VREF_MV, emulated_mv_for_counts, simavr_avcc_mv,
};
use kneexo_harness::targets::avr::{
    EmulatedBoard, attach_sensor_bus, driven_actuators, set_adc_mv,
};
use kneexo_harness::targets::sim::Exo;
use kneexo_mega2560_map::{
    ADC_FORCE, ADC_PRESSURE, ADC_REFERENCE_MV, AS5600_ADDRESS, AS5600_RAW_ANGLE, MUX_ADDRESS,
    MUX_CHANNEL, OUTPUT_MASK, TWBR, UBRR0, adc_mv_for_counts,
};
use kneexo_plant_sim::Params;
use kneexo_protocol::Actuators;
use kneexo_protocol::plant::READ_FAILED;

/// The probe's ELF, built once per test binary.
fn probe() -> &'static Path {
    static ELF: OnceLock<PathBuf> = OnceLock::new();
    ELF.get_or_init(|| {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pil_probe.c");
        let elf = Path::new(env!("CARGO_TARGET_TMPDIR")).join("pil_probe.elf");
        let define = |name: &str, value: u32| format!("-D{name}={value}");
        let status = Command::new("avr-gcc")
            .args(["-mmcu=atmega2560", "-Os", "-DF_CPU=16000000UL"])
            .arg(define("MUX_ADDRESS", MUX_ADDRESS.into()))
            .arg(define("AS5600_ADDRESS", AS5600_ADDRESS.into()))
            .arg(define("AS5600_RAW_ANGLE", AS5600_RAW_ANGLE.into()))
            .arg(define("OUTPUT_MASK", OUTPUT_MASK.into()))
            .arg(define("UBRR0_VALUE", UBRR0.into()))
            .arg(define("TWBR_VALUE", TWBR.into()))
            .arg(&src)
            .arg("-o")
            .arg(&elf)
            .status()
            .expect("avr-gcc (apt-get install gcc-avr avr-libc) builds the probe");
        assert!(status.success(), "avr-gcc failed on {}", src.display());
        elf
    })
}

fn probe_avr() -> AvrTester {
    AvrTester::atmega2560().with_clock_of_16_mhz().load(probe())
}

/// Sends one command and runs until `n` answer bytes came back (at most 20 ms).
fn ask(avr: &mut AvrTester, command: u8, n: usize) -> Vec<u8> {
    avr.uart0().write(command);
    let mut got = Vec::new();
    for _ in 0..200 {
        avr.run_for_us(100);
        got.extend(avr.uart0().read::<Vec<u8>>());
        if got.len() >= n {
            break;
        }
    }
    assert_eq!(got.len(), n, "answer to {command:#04x}");
    got
}

fn word(bytes: &[u8]) -> u16 {
    u16::from_be_bytes([bytes[0], bytes[1]])
}

#[test]
fn every_adc_count_reads_back_through_simavrs_converter() {
    let elf = std::fs::read(probe()).unwrap();
    let vref = simavr_avcc_mv(&elf);
    assert_eq!(
        vref, SIMAVR_DEFAULT_VREF_MV,
        "a probe without .mmcu, like the board's ELF"
    );
    let mut avr = probe_avr();
    avr.run_for_ms(1);
    let mut datasheet_misses = 0;
    for channel in [ADC_PRESSURE, ADC_FORCE[0], ADC_FORCE[1]] {
        for counts in 0..=1023u16 {
            set_adc_mv(&mut avr, channel, emulated_mv_for_counts(counts, vref));
            assert_eq!(
                word(&ask(&mut avr, channel, 2)),
                counts,
                "channel {channel}"
            );
        }
    }
    // The datasheet's millivolts (the board map's, at 5 V) miss in simavr: this is why the
    // target feeds simavr's own transfer function.
    for counts in (0..=1023u16).step_by(31) {
        set_adc_mv(&mut avr, ADC_PRESSURE, adc_mv_for_counts(counts));
        if word(&ask(&mut avr, ADC_PRESSURE, 2)) != counts {
            datasheet_misses += 1;
        }
    }
    assert!(datasheet_misses > 0, "at {ADC_REFERENCE_MV} mV");
}

#[test]
fn the_chips_twi_reads_each_encoder_through_the_mux_and_a_nack_for_a_disconnected_one() {
    let mut avr = probe_avr();
    let bus = attach_sensor_bus(&mut avr);
    avr.run_for_ms(1);
    let read = |avr: &mut AvrTester, leg: usize| word(&ask(avr, 0x80 | MUX_CHANNEL[leg], 2));
    bus.borrow_mut().set_counts([0x0ABC, 0x0123]);
    assert_eq!(read(&mut avr, 0), 0x0ABC);
    assert_eq!(read(&mut avr, 1), 0x0123);
    assert_eq!(bus.borrow().mux_control(), 1 << MUX_CHANNEL[1]);
    bus.borrow_mut().set_counts([READ_FAILED, 4095]);
    assert_eq!(read(&mut avr, 0), 0xFFFF, "not acknowledged");
    assert_eq!(read(&mut avr, 1), 4095);
}

#[test]
fn output_pins_become_the_actuator_word_only_when_configured_as_outputs() {
    let mut avr = probe_avr();
    avr.run_for_ms(1);
    assert_eq!(driven_actuators(&mut avr), Actuators::from_bits(0).unwrap());
    for bits in [0b00_0001u8, 0b10_1010, 0b11_1111, 0] {
        assert_eq!(ask(&mut avr, 0x40 | bits, 1), [0x40 | bits]);
        assert_eq!(driven_actuators(&mut avr).bits(), bits);
    }
}

#[test]
fn host_bytes_reach_the_firmware_at_simavrs_line_rate_in_order_and_none_is_lost() {
    // Each output command is answered with one byte, so answers follow the commands' arrival:
    // at 117 647 baud simavr's byte takes 11 bit times, 93.5 µs: 10 or 11 in a millisecond.
    let mut board = EmulatedBoard::load(probe(), Params::default(), 1).unwrap();
    // The probe's UART is enabled within its first microseconds; a byte before is lost.
    board.tick().unwrap();
    let commands: Vec<u8> = (0..100u8).map(|i| 0x40 | (i & OUTPUT_MASK)).collect();
    board.receive(&commands);
    let mut answers = Vec::new();
    let mut per_tick = Vec::new();
    for _ in 0..12 {
        let before = answers.len();
        board.tick().unwrap();
        board.transmit_up_to(&mut answers, usize::MAX);
        per_tick.push(answers.len() - before);
    }
    assert_eq!(answers, commands, "every byte, in order ({per_tick:?})");
    assert!(per_tick.iter().all(|&n| n <= 11), "{per_tick:?}");
    assert!(per_tick[1..8].iter().all(|&n| n >= 10), "{per_tick:?}");
}

// ---- The board firmware's ELF against shipped scenarios ------------------------------------

/// The board crate's release ELF; these tests need it built.
fn board_elf() -> PathBuf {
    let elf = kneexo_harness::targets::default_elf();
    assert!(
        elf.is_file(),
        "no board firmware at {}: cd firmware/boards/mega2560 && CARGO_TARGET_DIR=$PWD/target cargo build --release",
        elf.display()
    );
    elf
}

fn scenario(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn run_on_board(path: &Path, trace: &Path) -> kneexo_harness::runner::RunResult {
    use kneexo_harness::runner::{RunOptions, run_scenario};
    use kneexo_harness::session::Interrupt;
    use kneexo_harness::targets::transport::TargetSpec;
    run_scenario(
        path,
        &RunOptions {
            target: TargetSpec::Avr {
                elf: Some(board_elf()),
            },
            trace: Some(trace.to_path_buf()),
            interrupt: Interrupt::new(),
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn assert_passed(r: &kneexo_harness::runner::RunResult) {
    let failed: Vec<String> = r
        .outcomes
        .iter()
        .filter(|o| !o.passed)
        .map(|o| format!("{} ({}): {}", o.label, o.location, o.detail))
        .collect();
    assert!(failed.is_empty(), "{}: {failed:#?}", r.scenario.name);
    assert!(!r.outcomes.is_empty());
}

fn tmp(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(name)
}

/// The paper's session cut to two repetitions: the shipped file with its repetition counts
/// and its pump-time bound (first charge 12.55 s plus two top-ups at 8.06 s, the same
/// per-step bounds as its 93.2 s for ten) changed, every other expectation as shipped.
#[test]
fn a_two_repetition_paper_session_passes_on_the_board() {
    let paper = std::fs::read_to_string(scenario("scenarios/paper-assisted.toml")).unwrap();
    let mut two = paper.clone();
    for (from, to) in [
        ("name = \"paper-assisted\"", "name = \"paper-two-reps\""),
        ("repeat = 10", "repeat = 2"),
        ("repetitions = 10", "repetitions = 2"),
        ("max_s = 93.2", "max_s = 28.67"),
    ] {
        assert_eq!(two.matches(from).count(), 1, "{from}");
        two = two.replace(from, to);
    }
    let path = tmp("paper-two-reps.toml");
    std::fs::write(&path, two).unwrap();
    let r = run_on_board(&path, &tmp("paper-two-reps.avr.jsonl"));
    assert_passed(&r);
    assert_eq!(r.analysis.legs[0].len(), 2, "two repetitions seen");
    // The board's own timing, as its last telemetry frame reports it: no late tick, the
    // set-up's hello and `Configure` included (decoded and derived between ticks).
    let last = &r.recording.telemetry.last().expect("telemetry").value;
    println!(
        "board: worst step {} µs, {} overruns",
        last.worst_step_us, last.overruns
    );
    assert_eq!(last.overruns, 0, "late ticks on the board");
}

/// The shipped scenario, unchanged: its 22 ms bound (the fault's sample, the latching step,
/// the fault's frames on a 115 200 baud line) holds on the board too, which frames the
/// fault's events and its telemetry frame between ticks as fast as each still fits.
#[test]
fn a_disconnected_angle_encoder_nacks_and_the_board_latches_its_fault() {
    let r = run_on_board(
        &scenario("scenarios/faults/angle-encoder-disconnected.toml"),
        &tmp("angle-encoder-disconnected.avr.jsonl"),
    );
    assert_passed(&r);
}

#[test]
fn a_dead_link_leaves_the_board_safe() {
    let r = run_on_board(
        &scenario("scenarios/link/cut.toml"),
        &tmp("link-cut.avr.jsonl"),
    );
    assert_passed(&r);
}

/// Charging with the large pump and one rise: valves, pump, telemetry and events.
const ONE_REP: &str = r#"
[scenario]
name = "one-rep"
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
stand_s = 1.0

[[expect]]
kind = "no_fault"
"#;

#[test]
fn the_same_scenario_and_seed_give_the_same_trace_bit_for_bit() {
    let path = tmp("one-rep.toml");
    std::fs::write(&path, ONE_REP).unwrap();
    let (a, b) = (
        tmp("determinism-a.avr.jsonl"),
        tmp("determinism-b.avr.jsonl"),
    );
    run_on_board(&path, &a);
    run_on_board(&path, &b);
    let (a, b) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    assert!(a.len() > 10_000, "a trace with a session in it");
    assert!(a == b, "traces differ");
    let header =
        String::from_utf8_lossy(&a[..a.iter().position(|&c| c == b'\n').unwrap()]).into_owned();
    assert!(header.contains("\"target\":\"avr:"), "{header}");
    assert!(header.contains("\"firmware_sha256\":\""), "{header}");
    assert!(header.contains("simavr via avr-tester 0.6.4"), "{header}");
    // How the run differs from the simulator's, as the report says it.
    assert!(
        header.contains("\"unlike_sim\":[\"ADC and encoder quantisation"),
        "{header}"
    );
}

// ---- The board's reset state: every gate driven low before any firmware code runs -----------

/// From the reset on, the six gate pins are never high; they become outputs driven low in
/// the first microseconds, in the start-up code before `.data` is copied and `.bss` cleared
/// (the board's `reset.rs`), so long before `main` sends its first byte (the boot
/// delimiter) — and they stay low until a command drives them.
#[test]
fn from_reset_the_gates_are_driven_low_before_the_firmware_starts() {
    let mut avr = AvrTester::atmega2560()
        .with_clock_of_16_mhz()
        .load(board_elf());
    let mut driven_low_at_us = None;
    let mut first_byte_at_us = None;
    for us in 1..=5_000u32 {
        avr.run_for_us(1);
        let mut pins = avr.pins();
        let gates: [(bool, bool); 6] = core::array::from_fn(|bit| {
            let mut pin = match bit {
                0 => pins.pa0(),
                1 => pins.pa1(),
                2 => pins.pa2(),
                3 => pins.pa3(),
                4 => pins.pa4(),
                _ => pins.pa5(),
            };
            (pin.is_output(), pin.is_high())
        });
        let outputs = gates.iter().filter(|(output, _)| *output).count();
        assert!(
            gates.iter().all(|&(output, high)| !(output && high)),
            "a gate high at {us} µs"
        );
        // All six at once (one write of DDRA), never some of them.
        assert!(
            outputs == 0 || outputs == 6,
            "{outputs} of the six gates outputs at {us} µs"
        );
        if outputs == 6 {
            driven_low_at_us.get_or_insert(us);
        } else {
            assert!(
                driven_low_at_us.is_none(),
                "a gate went back to an input at {us} µs"
            );
        }
        if first_byte_at_us.is_none() && !avr.uart0().read::<Vec<u8>>().is_empty() {
            first_byte_at_us = Some(us);
        }
    }
    let low = driven_low_at_us.expect("the gates became outputs");
    let first = first_byte_at_us.expect("the board sent its boot delimiter");
    // The start-up code before `.init3` is a handful of instructions (stack pointer, zero
    // register): under a microsecond at 16 MHz.
    assert!(low <= 2, "gates driven low only {low} µs after the reset");
    // Copying `.data` (≈ 2.7 KB) alone takes over 1 ms before `main` runs.
    assert!(
        first > low + 1_000,
        "first byte at {first} µs, gates driven low at {low} µs"
    );
    assert_eq!(driven_actuators(&mut avr), Actuators::SAFE);
}

// ---- The board's watchdog: a hung firmware ends with every output off ----------------------

/// The board crate's `hang-test` ELF (`build.sh` writes it beside the release ELF).
fn hang_test_elf() -> PathBuf {
    let elf = board_elf().with_file_name("kneexo-mega2560-hang-test.elf");
    assert!(
        elf.is_file(),
        "no hang-test build at {}: bash firmware/boards/mega2560/build.sh",
        elf.display()
    );
    elf
}

/// A minimal host on the emulated board's UART: frames requests, decodes what comes back.
struct Host {
    board: EmulatedBoard,
    decoder: kneexo_protocol::Decoder<kneexo_protocol::DeviceToHost>,
    next_id: u16,
    heard: Vec<kneexo_protocol::DeviceMessage>,
    /// The board's own step timing from the last telemetry frame heard: worst step, µs,
    /// and overruns since boot.
    timing: (u16, u32),
}

impl Host {
    fn new(elf: &Path) -> Host {
        let board = EmulatedBoard::load(elf, Params::default(), 1).expect("the ELF loads");
        Host {
            board,
            decoder: kneexo_protocol::Decoder::new(),
            next_id: 1,
            heard: Vec::new(),
            timing: (0, 0),
        }
    }

    fn send(&mut self, command: kneexo_protocol::Command) -> u16 {
        let request_id = self.next_id;
        self.next_id += 1;
        let frame = kneexo_protocol::frame::Frame::new(&kneexo_protocol::HostToDevice {
            request_id,
            command,
        })
        .unwrap();
        self.board.receive(frame.as_bytes());
        request_id
    }

    /// One millisecond of board and plant; what the board sent is decoded into `heard`.
    fn tick(&mut self) {
        self.board.tick().expect("the board runs");
        let mut out = Vec::new();
        self.board.transmit_up_to(&mut out, usize::MAX);
        let mut input = out.as_slice();
        while !input.is_empty() {
            match self.decoder.feed(input) {
                kneexo_protocol::Feed::Message { message, rest } => {
                    if let kneexo_protocol::DeviceMessage::Telemetry(t) = &message.message {
                        self.timing = (t.worst_step_us, t.overruns);
                    }
                    self.heard.push(message.message);
                    input = rest;
                }
                kneexo_protocol::Feed::Error { rest, .. } => input = rest,
                kneexo_protocol::Feed::Consumed => break,
            }
        }
    }

    /// Sends `command` and runs until its answer came (at most 100 ms).
    fn request(&mut self, command: kneexo_protocol::Command) -> kneexo_protocol::DeviceMessage {
        let id = self.send(command);
        for _ in 0..100 {
            self.tick();
            if let Some(i) = self.heard.iter().position(|m| m.request_id() == Some(id)) {
                return self.heard.remove(i);
            }
        }
        panic!("no answer to request {id} ({command:?})");
    }

    /// The test build's report (a `Ping` with nonce 0xDEAD_0003, one `key=value` line on
    /// USART1), its numeric fields by name.
    fn report(&mut self) -> std::collections::BTreeMap<String, u32> {
        self.board.take_uart1();
        self.send(kneexo_protocol::Command::Ping { nonce: 0xDEAD_0003 });
        let mut report = String::new();
        for _ in 0..50 {
            self.tick();
            report.push_str(&String::from_utf8_lossy(&self.board.take_uart1()));
            if report.ends_with('\n') {
                break;
            }
        }
        assert!(report.ends_with('\n'), "no report: {report:?}");
        report
            .split_whitespace()
            .filter_map(|kv| {
                let (k, v) = kv.split_once('=')?;
                Some((k.to_string(), v.parse().ok()?))
            })
            .collect()
    }

    fn hello(&mut self) -> kneexo_protocol::HelloReply {
        let local = kneexo_protocol::handshake::Identity::LOCAL;
        match self.request(kneexo_protocol::Command::Hello {
            protocol_version: local.protocol_version,
            schema_id: local.schema_id,
        }) {
            kneexo_protocol::DeviceMessage::HelloReply(h) => h,
            other => panic!("a hello answered with {other:?}"),
        }
    }

    /// What the board holds as its calibration.
    fn read_calibration(&mut self) -> kneexo_protocol::StoredCalibration {
        match self.request(kneexo_protocol::Command::ReadCalibration) {
            kneexo_protocol::DeviceMessage::Calibration { stored, .. } => stored,
            other => panic!("a calibration read answered with {other:?}"),
        }
    }

    /// Writes the plant's zeros (the nominal record) as the board's calibration.
    fn calibrate(&mut self) {
        self.ack(kneexo_protocol::Command::WriteCalibration(
            kneexo_protocol::CalibrationRecord::NOMINAL,
        ));
    }

    fn ack(&mut self, command: kneexo_protocol::Command) {
        let reply = self.request(command);
        assert!(
            matches!(reply, kneexo_protocol::DeviceMessage::Ack { .. }),
            "{command:?} answered with {reply:?}"
        );
    }
}

/// In bench mode with valves energised, the hang-test build hangs on the magic ping (a loop
/// that spins, or Timer1 stopped): the outputs stay as last driven until the 32 ms watchdog
/// resets the chip, whose pins then go high-Z (every gate off); the rebooted board says
/// in its next hello that the watchdog reset it.
fn a_hung_board_is_reset_by_its_watchdog(nonce: u32) {
    use kneexo_mega2560_map::WATCHDOG_PERIOD_US;
    use kneexo_protocol::{Command, Mode, ResetCause};
    let mut host = Host::new(&hang_test_elf());
    for _ in 0..20 {
        host.tick();
    }
    assert_eq!(host.hello().reset_cause, ResetCause::PowerOn);
    host.calibrate();
    // At once, while the EEPROM-ready interrupt still writes the record (15 bytes, 3.4 ms
    // each): every request is answered. (Before framing went a piece at a time, an `Arm`
    // here left the board silent after its events: the framing starved between ticks.)
    host.ack(Command::ClearFault);
    host.ack(Command::SetMode(Mode::Bench));
    host.ack(Command::Arm);
    let valves = Actuators::from_bits(0b0000_0101).unwrap();
    host.ack(Command::Bench { actuators: valves });
    for _ in 0..5 {
        host.tick();
    }
    assert_eq!(host.board.outputs(), valves, "the bench valves are driven");

    host.send(Command::Ping { nonce });
    let sent_us = host.board.time_us();
    let mut off_us = None;
    for _ in 0..(2 * WATCHDOG_PERIOD_US / 1_000) {
        host.tick();
        if host.board.outputs() == Actuators::SAFE {
            off_us = Some(host.board.time_us() - sent_us);
            break;
        }
    }
    let off_us = off_us.expect("the outputs went off");
    let period_us = u64::from(WATCHDOG_PERIOD_US);
    // From the ping's first byte: ≤ 1.1 ms on the line (11 B at simavr's 93.5 µs a byte),
    // ≤ 1 ms to the tick that reads it; the last feed of the watchdog is the tick before
    // (a spin inside that tick) or that tick itself (Timer1 stopped, the tick completes);
    // then one watchdog period, seen at the end of a 1 ms plant period. Not before one
    // period after the ping either: the outputs stay as driven until the reset.
    assert!(
        off_us + 1_000 >= period_us && off_us <= period_us + 4_000,
        "outputs off {off_us} µs after the ping; the watchdog period is {WATCHDOG_PERIOD_US} µs"
    );
    for _ in 0..20 {
        host.tick();
    }
    assert_eq!(host.board.outputs(), Actuators::SAFE);
    assert_eq!(host.hello().reset_cause, ResetCause::Watchdog);
}

/// A new board (simavr's EEPROM is erased, every byte 0xFF) has no calibration and refuses
/// to arm; a written record is stored in the EEPROM by the EEPROM-ready interrupt and is
/// what the board boots with after a reset (a watchdog reset of the hang-test build).
#[test]
fn a_new_board_refuses_to_arm_until_calibrated_and_keeps_its_calibration_across_a_reset() {
    use kneexo_protocol::{CalibrationRecord, Command, NackReason, ResetCause, StoredCalibration};
    let mut host = Host::new(&hang_test_elf());
    for _ in 0..20 {
        host.tick();
    }
    assert_eq!(host.hello().reset_cause, ResetCause::PowerOn);
    assert_eq!(host.read_calibration(), StoredCalibration::Missing);
    let reply = host.request(Command::Arm);
    assert!(
        matches!(
            reply,
            kneexo_protocol::DeviceMessage::Nack {
                reason: NackReason::NotCalibrated,
                ..
            }
        ),
        "{reply:?}"
    );
    let record = CalibrationRecord {
        angle_zero_counts: [1_100, 990],
        pressure_zero_adc: 98,
        force_zero_adc: [520, 505],
    };
    host.ack(Command::WriteCalibration(record));
    assert_eq!(host.read_calibration(), StoredCalibration::Valid(record));
    // 15 bytes of 3.4 ms each at most; heartbeats meanwhile.
    for i in 0..100 {
        if i % 50 == 0 {
            host.send(Command::Heartbeat);
        }
        host.tick();
    }
    host.send(Command::Ping { nonce: 0xDEAD_0001 });
    for _ in 0..80 {
        host.tick();
    }
    assert_eq!(host.hello().reset_cause, ResetCause::Watchdog);
    assert_eq!(host.read_calibration(), StoredCalibration::Valid(record));
    host.ack(Command::Arm);
}

#[test]
fn a_spinning_firmware_is_reset_by_the_watchdog_with_every_output_off() {
    a_hung_board_is_reset_by_its_watchdog(0xDEAD_0001);
}

#[test]
fn a_stopped_control_timer_is_reset_by_the_watchdog_with_every_output_off() {
    a_hung_board_is_reset_by_its_watchdog(0xDEAD_0002);
}

/// The SRAM budget with the stack measured, not assumed: the hang-test build paints the free
/// SRAM at boot and reports its deepest use on USART1 on a Ping with nonce 0xDEAD_0003. Run
/// through every kind of tick first — the hello, assisted charging with telemetry, a phase
/// change, a disarm, bench valve words, a configuration, a fault and its clearing — then
/// static RAM (`.data` + `.bss` + `.noinit`) plus the deepest stack must stay within 6 KB of
/// the 8 KB.
#[test]
fn the_static_ram_and_the_deepest_stack_fit_six_of_the_eight_kilobytes() {
    use kneexo_protocol::{Command, Mode};
    let mut host = Host::new(&hang_test_elf());
    for _ in 0..20 {
        host.tick();
    }
    host.hello();
    host.calibrate();
    // At once, while the EEPROM-ready interrupt still writes the record (15 bytes, 3.4 ms
    // each): every request is answered. (Before framing went a piece at a time, an `Arm`
    // here left the board silent after its events: the framing starved between ticks.)
    host.ack(Command::ClearFault);
    host.ack(Command::SetMode(Mode::Assisted));
    host.ack(Command::Arm);
    for i in 0..3_000 {
        if i % 50 == 0 {
            host.send(Command::Heartbeat);
        }
        host.tick();
    }
    host.ack(Command::Disarm);
    host.ack(Command::Configure(kneexo_firmware::DEFAULT_CONFIG));
    host.ack(Command::SetMode(Mode::Bench));
    host.ack(Command::Arm);
    for bits in 0..20u8 {
        host.ack(Command::Bench {
            actuators: Actuators::from_bits(bits & 0b0000_1111).unwrap(),
        });
    }
    host.ack(Command::EmergencyStop);
    host.ack(Command::Disarm);
    let report = host.report();
    let field = |name: &str| -> u32 {
        *report
            .get(name)
            .unwrap_or_else(|| panic!("no {name} in the report {report:?}"))
    };
    let (stack, statics) = (field("stack_max"), field("static"));
    println!(
        "deepest stack {stack} B, static RAM {statics} B: {} B of 8192",
        stack + statics
    );
    assert!(stack > 64, "the painted stack was read: {report:?}");
    assert!(stack + statics <= 6_144, "{report:?}");
}

/// `kneexo sim serve --firmware ELF` as a user runs it: the emulated board, paced to wall time
/// on a pseudo-terminal, with the simulator's control channel on a second one; a scenario run
/// against it from another process (power-cycled into the scenario's plant first) passes, and
/// Ctrl-C stops the server with exit 0.
#[test]
fn the_served_board_runs_a_scenario_over_a_pty() {
    use std::io::BufRead;
    let dir = tmp("served-board");
    std::fs::create_dir_all(&dir).unwrap();
    let mut server = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .args(["sim", "serve", "--pty", "--report-s", "0", "--firmware"])
        .arg(board_elf())
        .current_dir(&dir)
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start the server");
    let mut out = std::io::BufReader::new(server.stdout.take().unwrap());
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
    let scenario = dir.join("one-rep.toml");
    std::fs::write(&scenario, ONE_REP).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_kneexo"))
        .arg("run")
        .arg(&scenario)
        .args(["--target", &device, "--sim-control", &control])
        .current_dir(&dir)
        .env_remove("RUST_LOG")
        .output()
        .expect("run the kneexo binary");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(server.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("Ctrl-C");
    let status = server.wait().expect("the server stops");
    let said = format!(
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(run.status.code(), Some(0), "{said}");
    assert!(said.contains("verdict: PASS"), "{said}");
    let trace_line = said
        .lines()
        .find_map(|l| l.strip_prefix("trace: "))
        .expect("the run names its trace");
    let trace = std::fs::read_to_string(dir.join(trace_line.trim())).unwrap();
    assert!(
        trace.contains(r#""board":"Mega2560""#),
        "the board firmware answered the hello"
    );
    assert!(status.success(), "{status:?}");
}

/// A scenario whose line is slower than the board's UART cannot be emulated there: it is
/// refused before the board is even loaded, naming the `[link]` section's line.
#[test]
fn a_line_slower_than_the_boards_uart_is_refused_naming_its_section() {
    use kneexo_harness::runner::{RunError, RunOptions, run_scenario};
    use kneexo_harness::session::Interrupt;
    use kneexo_harness::targets::transport::TargetSpec;
    let path = scenario("scenarios/link/slow-line.toml");
    let err = run_scenario(
        &path,
        &RunOptions {
            target: TargetSpec::Avr {
                elf: Some(PathBuf::from("/nonexistent/never-loaded.elf")),
            },
            trace: Some(tmp("never-written.jsonl")),
            interrupt: Interrupt::new(),
        },
    )
    .expect_err("refused");
    assert!(
        matches!(err, RunError::LineSlowerThanBoard { baud: 9_600, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("slow-line.toml:31:1"), "{err}");
    assert!(!tmp("never-written.jsonl").exists());
}

// ---- Every answer path on the board, with the board's own step timing ----------------------

/// Requests one answer path of the firmware after another, as a host could, and checks each
/// answer. With `restart`, each path begins with the test build's `RESTART_TIMING` ping, so
/// the board's `worst_step_us` and `overruns` count that path's ticks only. `on_path(host,
/// name)` runs after each path, once a telemetry frame queued after its answer came (15
/// ticks: the frame of a tick reports the ticks before it, every 10 ms). Every `Nack` reason is requested but `AboveCeiling`
/// (a bench pump at 5.5 bar gauge, which the default plant cannot reach while sitting).
/// Ticks of `first_charge`, after the 1.5 s of `assisted_with_heartbeats`: the first charge
/// from atmosphere to the setpoint takes ≈ 12 s (`paper-assisted.toml`).
const FIRST_CHARGE_TICKS: u32 = 13_000;

fn exercise_every_path(host: &mut Host, restart: bool, mut on_path: impl FnMut(&mut Host, &str)) {
    use kneexo_protocol::sim::PlantFault;
    use kneexo_protocol::{
        CalibrationRecord, Command, DeviceMessage, Mode, NackReason, Sensor, StoredCalibration,
    };
    let local = kneexo_protocol::handshake::Identity::LOCAL;
    let hello = Command::Hello {
        protocol_version: local.protocol_version,
        schema_id: local.schema_id,
    };
    fn idle(host: &mut Host, ticks: u32) {
        for i in 0..ticks {
            if i % 50 == 0 {
                host.send(kneexo_protocol::Command::Heartbeat);
            }
            host.tick();
        }
    }
    let mut path = |host: &mut Host,
                    name: &str,
                    command: Option<Command>,
                    expect: &dyn Fn(&DeviceMessage) -> bool| {
        if restart {
            // Answered with a pong, or before the hello with a nack: acted on either way.
            host.request(Command::Ping {
                nonce: RESTART_TIMING,
            });
        }
        match command {
            Some(command) => {
                let reply = host.request(command);
                assert!(
                    expect(&reply),
                    "{name}: {command:?} answered with {reply:?}"
                );
            }
            None if name == "first_charge" => {
                idle(host, FIRST_CHARGE_TICKS);
                let charged = host.heard.iter().any(|m| {
                    matches!(m, DeviceMessage::Event(e) if matches!(
                        e.kind,
                        kneexo_protocol::EventKind::PhaseChanged {
                            to: kneexo_protocol::Phase::Charged,
                            ..
                        }
                    ))
                });
                assert!(
                    charged,
                    "{name}: no end of charge in {FIRST_CHARGE_TICKS} ms"
                );
            }
            None => idle(host, 1_500),
        }
        for _ in 0..15 {
            host.tick();
        }
        on_path(host, name);
    };
    let ack = |m: &DeviceMessage| matches!(m, DeviceMessage::Ack { .. });
    let nack = |reason: NackReason| move |m: &DeviceMessage| matches!(m, DeviceMessage::Nack { reason: r, .. } if *r == reason);
    for _ in 0..20 {
        host.tick();
    }
    path(
        host,
        "nack_not_connected",
        Some(Command::Arm),
        &nack(NackReason::NotConnected),
    );
    let refused = Command::Hello {
        protocol_version: local.protocol_version,
        schema_id: local.schema_id ^ 1,
    };
    path(
        host,
        "refused_hello",
        Some(refused),
        &|m| matches!(m, DeviceMessage::HelloReply(h) if !h.accepted),
    );
    path(
        host,
        "nack_version_mismatch",
        Some(Command::Arm),
        &nack(NackReason::VersionMismatch),
    );
    path(
        host,
        "hello",
        Some(hello),
        &|m| matches!(m, DeviceMessage::HelloReply(h) if h.accepted),
    );
    path(host, "clear_fault", Some(Command::ClearFault), &ack);
    let mut config = kneexo_firmware::DEFAULT_CONFIG;
    config.thresholds.seated_angle_mrad = 1_536;
    path(host, "configure", Some(Command::Configure(config)), &ack);
    let mut invalid = config;
    invalid.thresholds.dwell_ms = 0;
    path(
        host,
        "nack_invalid_value",
        Some(Command::Configure(invalid)),
        &nack(NackReason::InvalidValue),
    );
    path(
        host,
        "set_mode",
        Some(Command::SetMode(Mode::Assisted)),
        &ack,
    );
    let valves = Actuators::from_bits(0b0000_0101).unwrap();
    path(
        host,
        "nack_wrong_mode",
        Some(Command::Bench { actuators: valves }),
        &nack(NackReason::WrongMode),
    );
    path(
        host,
        "nack_not_calibrated",
        Some(Command::Arm),
        &nack(NackReason::NotCalibrated),
    );
    path(
        host,
        "read_calibration_missing",
        Some(Command::ReadCalibration),
        &|m| {
            matches!(
                m,
                DeviceMessage::Calibration {
                    stored: StoredCalibration::Missing,
                    ..
                }
            )
        },
    );
    path(
        host,
        "write_calibration",
        Some(Command::WriteCalibration(CalibrationRecord::NOMINAL)),
        &ack,
    );
    path(
        host,
        "read_calibration",
        Some(Command::ReadCalibration),
        &|m| {
            matches!(
                m,
                DeviceMessage::Calibration {
                    stored: StoredCalibration::Valid(r),
                    ..
                } if *r == CalibrationRecord::NOMINAL
            )
        },
    );
    path(host, "arm", Some(Command::Arm), &ack);
    path(
        host,
        "nack_not_disarmed",
        Some(Command::Configure(config)),
        &nack(NackReason::NotDisarmed),
    );
    path(
        host,
        "ping",
        Some(Command::Ping { nonce: 0x1234_5678 }),
        &|m| {
            matches!(
                m,
                DeviceMessage::Pong {
                    nonce: 0x1234_5678,
                    ..
                }
            )
        },
    );
    path(host, "assisted_with_heartbeats", None, &|_| true);
    // On to the end of the first charge: both legs' `PhaseChanged`, the pump's event and a
    // telemetry frame in one tick, the paper session's longest kind of tick.
    path(host, "first_charge", None, &|_| true);
    path(host, "emergency_stop", Some(Command::EmergencyStop), &ack);
    path(
        host,
        "nack_fault_latched",
        Some(Command::Arm),
        &nack(NackReason::FaultLatched),
    );
    path(
        host,
        "clear_fault_after_stop",
        Some(Command::ClearFault),
        &ack,
    );
    path(host, "disarm", Some(Command::Disarm), &ack);
    path(
        host,
        "bench_mode",
        Some(Command::SetMode(Mode::Bench)),
        &ack,
    );
    path(
        host,
        "nack_not_armed",
        Some(Command::Bench { actuators: valves }),
        &nack(NackReason::NotArmed),
    );
    path(host, "arm_bench", Some(Command::Arm), &ack);
    path(
        host,
        "bench_word",
        Some(Command::Bench { actuators: valves }),
        &ack,
    );
    path(
        host,
        "second_hello",
        Some(hello),
        &|m| matches!(m, DeviceMessage::HelloReply(h) if h.accepted),
    );
    host.board
        .plant_mut()
        .inject(PlantFault::SensorDisconnected {
            sensor: Sensor::AngleLeft,
        })
        .unwrap();
    idle(host, 10);
    path(
        host,
        "nack_fault_persists",
        Some(Command::ClearFault),
        &nack(NackReason::FaultPersists),
    );
    host.board.plant_mut().clear_faults();
    idle(host, 10);
    path(
        host,
        "clear_fault_once_gone",
        Some(Command::ClearFault),
        &ack,
    );
}

/// The hang-test build's ping nonce that restarts its step-time accounting.
const RESTART_TIMING: u32 = 0xDEAD_0004;

/// Each answer path's own ticks on the test build (`RESTART_TIMING` before each; the timed
/// part of its tick is the release build's): from the request to 15 ticks after its answer,
/// the worst tick and the overruns (telemetry) and the longest wait of a tick for the main
/// loop (the build's report), printed as `path NAME=µs overruns=n latency_us=µs`, then
/// the mean step over every path's ticks. `cargo test --release -p kneexo-harness
/// --features avr --test avr -- --nocapture each_answer_path` prints them.
#[test]
fn each_answer_path_step_time_on_the_board() {
    let mut host = Host::new(&hang_test_elf());
    let (mut ticks, mut sum_us) = (0u64, 0u64);
    exercise_every_path(&mut host, true, |host, name| {
        let report = host.report();
        let (worst_us, overruns) = host.timing;
        println!(
            "path {name}={worst_us} overruns={overruns} latency_us={} worst tick: begun {} stepped {} end {} µs, {} TWI interrupts",
            report["worst_latency_us"],
            report["worst_tick_latency_us"],
            report["worst_tick_stepped_us"],
            report["worst_tick_us"],
            report["worst_tick_twi_interrupts"],
        );
        ticks += u64::from(report["ticks"]);
        sum_us += u64::from(report["step_sum_us"]);
    });
    println!(
        "mean_step_us={:.1} over {ticks} ticks",
        sum_us as f64 / ticks as f64
    );
}

/// Every answer path on the release ELF, each answer checked, with the board's step timing
/// from its telemetry after each path (`worst_step_us` and `overruns` since boot, so a path
/// shows only where it raises them), printed as `path NAME worst_us=… overruns=…`:
/// `cargo test --release -p kneexo-harness --features avr --test avr -- --nocapture
/// every_answer_path`. The set-up paths still overrun on the board (firmware/README.md,
/// "A tick that carries out a request"); once under way, no tick may be late.
#[test]
fn every_answer_path_is_answered_on_the_board() {
    let mut host = Host::new(&board_elf());
    let mut overruns_at_ping = None;
    exercise_every_path(&mut host, false, |host, name| {
        let (worst_us, overruns) = host.timing;
        println!("path {name} worst_us={worst_us} overruns={overruns}");
        if name == "ping" {
            overruns_at_ping = Some(overruns);
        }
        if name == "assisted_with_heartbeats" || name == "first_charge" {
            assert_eq!(
                Some(overruns),
                overruns_at_ping,
                "{name}: assisted with heartbeats, no late tick"
            );
        }
    });
}

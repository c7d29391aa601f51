//! Execution time of the control step and of framing on the ATmega2560, in cycles of Timer1
//! (clk/8, 0.5 µs at 16 MHz), under simavr, no interrupts. First every command path, one
//! tick each (`handle_rx` of the request's whole frame plus the `step`, timed together), as
//! `path <name>=<µs>` lines: the host's set-up (hello, disarm, clear fault, mode, configure,
//! arm), then a heartbeat, a ping, a nack, an emergency stop and its clear, bench mode, a
//! bench word, a refused configuration and a second hello. Then deferred framing on, a session is opened,
//! assisted mode armed, and 4400 steps run on a synthetic charging trace (through the end of
//! the charge) with telemetry
//! every 10 ms and a heartbeat every 100 ms; after each step every queued message is framed
//! a piece at a time with `frame_piece` (as the board does), each piece timed. Reported on USART0 as text: the first step, the
//! mean and worst of the other steps (which frame nothing), the mean and worst of those that
//! queued no message, the worst of those that queued one, the worst framing of a telemetry
//! frame (≥ 30 bytes, the sum of its pieces) and of an event or answer (shorter), and the
//! worst single piece; then the CPU sleeps with interrupts off, which ends the
//! simulation. Built with the `crc-table` feature it measures the table CRC.
#![no_std]
#![no_main]
#![feature(asm_experimental_arch)]

use core::ptr::{addr_of_mut, read_volatile, write_volatile};

use kneexo_avr_probe as _;
use kneexo_firmware::Controller;
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::{Actuators, Board as BoardKind, Command, HostToDevice, Mode, frame};

static mut CONTROLLER: Controller = Controller::new(
    BoardKind::Mega2560,
    SensorCalibration::DEFAULT,
    kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
);

const TCCR1B: *mut u8 = 0x81 as *mut u8;
const TCNT1L: *mut u8 = 0x84 as *mut u8;
const TCNT1H: *mut u8 = 0x85 as *mut u8;
const UCSR0A: *mut u8 = 0xC0 as *mut u8;
const UCSR0B: *mut u8 = 0xC1 as *mut u8;
const UDR0: *mut u8 = 0xC6 as *mut u8;

fn timer1() -> u16 {
    // SAFETY: Timer1 registers of the ATmega2560; the low byte first latches the high byte.
    unsafe {
        let lo = read_volatile(TCNT1L) as u16;
        let hi = read_volatile(TCNT1H) as u16;
        hi << 8 | lo
    }
}

fn put(byte: u8) {
    // SAFETY: USART0 registers; wait for an empty data register, then write.
    unsafe {
        while read_volatile(UCSR0A) & (1 << 5) == 0 {}
        write_volatile(UDR0, byte);
    }
}

fn put_str(s: &str) {
    s.bytes().for_each(put);
}

fn put_u32(mut v: u32) {
    let mut digits = [0u8; 10];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    digits[..n].iter().rev().for_each(|&d| put(d));
}

fn send(controller: &mut Controller, now_us: u64, request_id: u16, command: Command) {
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    if let Ok(n) = frame::encode(
        &HostToDevice {
            request_id,
            command,
        },
        &mut buf,
    ) {
        controller.handle_rx(now_us, &buf[..n]);
    }
}

/// One tick that carries out `command`: `handle_rx` of its whole frame and the `step`,
/// timed together (the frame is encoded before the clock starts), then everything queued
/// framed and sent. Prints a line `path <name>=<µs>` with the tick's time.
fn command_tick(
    controller: &mut Controller,
    now_us: u64,
    request_id: u16,
    command: Command,
    name: &str,
) {
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    let n = frame::encode(
        &HostToDevice {
            request_id,
            command,
        },
        &mut buf,
    )
    .unwrap_or(0);
    let start = timer1();
    controller.handle_rx(now_us, &buf[..n]);
    let out = controller.step(now_us, &quiet_sample());
    let cycles8 = timer1().wrapping_sub(start) as u32;
    // SAFETY: keeps the output alive.
    unsafe { write_volatile(addr_of_mut!(SINK), out.bits()) };
    while controller.frame_pending() {}
    let n = controller.pending_tx().len();
    controller.consume_tx(n);
    put_str("path ");
    put_str(name);
    put(b'=');
    put_u32(cycles8 / 2);
    put(b'\n');
}

/// A seated knee, the manifold at the setpoint, no load: no phase changes by itself.
fn quiet_sample() -> SensorSample {
    SensorSample {
        angle_counts: [2_162, 2_162],
        pressure_adc: SensorCalibration::DEFAULT.adc_from_pressure_pa(421_325.0),
        force_adc: [512, 512],
    }
}

/// Every command path in the order a host session takes them (the harness's set-up:
/// hello, disarm, clear fault, mode, configure, arm), then the other answers: a ping, a
/// nack, an emergency stop and its clear, bench mode with a valve word, a refused
/// configuration and a hello into the open session. Each in its own tick, 1 ms apart from
/// `*now_us`, with a quiet step between them.
fn command_paths(controller: &mut Controller, now_us: &mut u64) {
    let hello = Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    };
    let mut configured = kneexo_firmware::DEFAULT_CONFIG;
    configured.thresholds.seated_angle_mrad = 1_536;
    let mut invalid = configured;
    invalid.thresholds.dwell_ms = 0;
    let paths: [(Command, &str); 16] = [
        (hello, "hello_us"),
        (Command::Disarm, "disarm_us"),
        (Command::ClearFault, "clear_fault_us"),
        (Command::SetMode(Mode::Assisted), "set_mode_us"),
        (Command::Configure(configured), "configure_us"),
        (Command::Arm, "arm_us"),
        (Command::Heartbeat, "heartbeat_us"),
        (Command::Ping { nonce: 7 }, "ping_us"),
        (Command::SetMode(Mode::Bench), "nack_us"),
        (Command::EmergencyStop, "emergency_stop_us"),
        (Command::ClearFault, "clear_estop_us"),
        (Command::SetMode(Mode::Bench), "bench_mode_us"),
        (Command::Arm, "arm_bench_us"),
        (
            Command::Bench {
                actuators: Actuators::SAFE.with_pump(true),
            },
            "bench_us",
        ),
        (Command::Configure(invalid), "configure_invalid_us"),
        (hello, "hello_again_us"),
    ];
    for (i, (command, name)) in paths.into_iter().enumerate() {
        command_tick(controller, *now_us, 10 + i as u16, command, name);
        *now_us += 1_000;
        controller.step(*now_us, &quiet_sample());
        while controller.frame_pending() {}
        let n = controller.pending_tx().len();
        controller.consume_tx(n);
        *now_us += 1_000;
    }
    put_str("path faults=");
    put_u32(controller.faults().0 as u32);
    put(b'\n');
}

#[unsafe(no_mangle)]
extern "C" fn main() -> ! {
    // SAFETY: Timer1 at clk/8, USART0 transmitter on; the only reference to CONTROLLER.
    let controller = unsafe {
        write_volatile(TCCR1B, 0x02);
        write_volatile(UCSR0B, 1 << 3);
        &mut *addr_of_mut!(CONTROLLER)
    };
    let hello = Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    };
    controller.prepare();
    controller.set_deferred_framing(true);
    let mut base_us = 1_000;
    command_paths(controller, &mut base_us);
    send(controller, base_us, 1, hello);
    send(controller, base_us, 2, Command::SetMode(Mode::Assisted));
    send(controller, base_us, 3, Command::Arm);
    let cal = SensorCalibration::DEFAULT;
    let mut first: u32 = 0;
    let mut step_worst: u32 = 0;
    let mut step_total: u32 = 0;
    let mut queuing_worst: u32 = 0;
    let mut telemetry_step_worst: u32 = 0;
    let mut telemetry_step_total: u32 = 0;
    let mut telemetry_steps: u32 = 0;
    let mut quiet_worst: u32 = 0;
    let mut quiet_total: u32 = 0;
    let mut quiet_steps: u32 = 0;
    let mut telemetry_worst: u32 = 0;
    let mut other_worst: u32 = 0;
    let mut piece_worst: u32 = 0;
    let mut frames: u32 = 0;
    // The ramp passes the 3.2 bar setpoint at step 4 200: the end of the charge (both legs'
    // `PhaseChanged`, the pump's event and a telemetry frame), the longest kind of tick.
    const STEPS: u32 = 4_400;
    for i in 0..STEPS {
        let now_us = base_us + 1_000 * (i as u64 + 1);
        if i % 100 == 0 {
            send(controller, now_us, 4, Command::Heartbeat);
        }
        let bar = if i < 1_000 {
            0.0
        } else {
            (i - 1_000) as f32 * 1e-3
        };
        let sample = SensorSample {
            angle_counts: [2_162, 2_162],
            pressure_adc: cal.adc_from_pressure_pa(101_325.0 + bar * 1e5),
            force_adc: [512, 512],
        };
        let start = timer1();
        let out = controller.step(now_us, &sample);
        let cycles8 = timer1().wrapping_sub(start) as u32;
        // SAFETY: keeps the output alive.
        unsafe { write_volatile(addr_of_mut!(SINK), out.bits()) };
        // As the board does: the telemetry's mean step time is a division of these.
        controller.record_step_time(cycles8 / 2);
        let queued = controller.queued_messages();
        let step_cycles8 = cycles8;
        if controller.pending_tx().len() != 0 {
            put_str("the step framed\n");
        }
        if i == 0 {
            first = cycles8;
        } else {
            step_worst = step_worst.max(cycles8);
            step_total += cycles8;
            if queued > 0 {
                queuing_worst = queuing_worst.max(cycles8);
            } else {
                quiet_worst = quiet_worst.max(cycles8);
                quiet_total += cycles8;
                quiet_steps += 1;
            }
        }
        let mut telemetry_framed = false;
        // Framed a piece at a time, as the board does; a frame's time is the sum of its
        // pieces'.
        let mut frame_cycles8: u32 = 0;
        loop {
            let start = timer1();
            let more = controller.frame_piece();
            let cycles8 = timer1().wrapping_sub(start) as u32;
            if !more {
                break;
            }
            piece_worst = piece_worst.max(cycles8);
            frame_cycles8 += cycles8;
            let n = controller.pending_tx().len();
            if n == 0 {
                continue;
            }
            controller.consume_tx(n);
            frames += 1;
            if n >= 30 {
                telemetry_framed = true;
                telemetry_worst = telemetry_worst.max(frame_cycles8);
            } else {
                other_worst = other_worst.max(frame_cycles8);
            }
            frame_cycles8 = 0;
        }
        if i > 0 && queued == 1 && telemetry_framed {
            telemetry_step_worst = telemetry_step_worst.max(step_cycles8);
            telemetry_step_total += step_cycles8;
            telemetry_steps += 1;
        }
    }
    put_str("steps=");
    put_u32(STEPS);
    put_str(" first_us=");
    put_u32(first / 2);
    put_str(" step_mean_us=");
    put_u32(step_total / (STEPS - 1) / 2);
    put_str(" step_worst_us=");
    put_u32(step_worst / 2);
    put_str(" quiet_mean_us=");
    put_u32(quiet_total / quiet_steps.max(1) / 2);
    put_str(" quiet_worst_us=");
    put_u32(quiet_worst / 2);
    put_str(" queuing_step_worst_us=");
    put_u32(queuing_worst / 2);
    put_str(" frames=");
    put_u32(frames);
    put_str(" frame_telemetry_worst_us=");
    put_u32(telemetry_worst / 2);
    put_str(" frame_other_worst_us=");
    put_u32(other_worst / 2);
    put_str(" frame_piece_worst_us=");
    put_u32(piece_worst / 2);
    put_str(" phase=");
    put_u32(controller.phase(kneexo_protocol::Leg::Left) as u32);
    put_str(" faults=");
    put_u32(controller.faults().0 as u32);
    put_str("\ntelemetry_step_mean_us=");
    put_u32(telemetry_step_total / telemetry_steps.max(1) / 2);
    put_str(" telemetry_step_worst_us=");
    put_u32(telemetry_step_worst / 2);
    put(b'\n');
    check_quotient();
    // SAFETY: sleep with interrupts disabled ends the simulation.
    unsafe { core::arch::asm!("cli", "sleep") };
    loop {}
}

static mut SINK: u8 = 0;

/// The telemetry mean's division (`kneexo_firmware::timing::quotient_u16`, AVR assembly on
/// this target) against the library's `/` on the chip: edge cases and 4 000 pseudo-random
/// pairs, the divisors of both kinds (≤ 16 bits and wider). Reported as
/// `quotient_checked=<n> quotient_mismatches=<n>`; `firmware/ci.sh` requires 0 mismatches.
fn check_quotient() {
    use core::hint::black_box;
    let expected = |n: u32, d: u32| n.checked_div(d).map_or(0, |q| q.min(65_535) as u16);
    let edges: [(u32, u32); 10] = [
        (0, 1),
        (65_535, 1),
        (65_536, 1),
        (u32::MAX, 65_535),
        (u32::MAX, 65_536),
        (0xFFFE_FFFF, 0xFFFF),
        (0x8000_0000, 0x8001),
        (0xC000_0000, 0xC001),
        (9_999, 10),
        (5, 0),
    ];
    let (mut checked, mut mismatches) = (0u32, 0u32);
    let mut check = |n: u32, d: u32| {
        checked += 1;
        if kneexo_firmware::timing::quotient_u16(black_box(n), black_box(d)) != expected(n, d) {
            mismatches += 1;
        }
    };
    for (n, d) in edges {
        check(n, d);
    }
    let mut x: u32 = 0x1234_5678;
    let mut next = || {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        x
    };
    for i in 0..4_000u32 {
        let n = next();
        let d = match i % 4 {
            0 => next() >> 16,
            1 => next() >> 24,
            2 => next(),
            _ => (next() >> 20) + 1,
        };
        let n = if i % 4 == 3 { n >> 8 } else { n };
        check(n, d);
    }
    put_str("quotient_checked=");
    put_u32(checked);
    put_str(" quotient_mismatches=");
    put_u32(mismatches);
    put(b'\n');
}

// avr-libc's `memcpy`/`memset`, libm and libgcc's integer division, as the board firmware
// links them (its main.rs).
#[link(name = "c")]
unsafe extern "C" {}
#[link(name = "m")]
unsafe extern "C" {}
#[link(name = "gcc")]
unsafe extern "C" {}

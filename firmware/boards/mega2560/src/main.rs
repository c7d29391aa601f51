//! # kneexo-mega2560: the JSI-KneExo firmware for the Arduino Mega 2560
//!
//! Register-level drivers on avr-device around the sans-IO control core
//! (`kneexo_firmware::Controller`): boot, the main loop and its control tick. Each
//! peripheral has one owner module: [`reset`] (first instructions, reset cause),
//! [`clock`] (Timer1: tick and µs clock), [`serial`] (USART0 rings), [`sensors`] (ADC and the
//! sample), [`encoders`] (TWI, TCA9548A, AS5600), [`outputs`] (PORTA), [`watchdog`],
//! [`stack`] (painting), [`eeprom`] (the stored calibration); `hang_test` only in the test
//! build. Every pin, channel, address, clock and scaling comes from `kneexo_mega2560_map`.
//!
//! ## Boot and main loop
//!
//! ```text
//!  reset ──.init3 (reset.rs)──▶ gates low, MCUSR saved and cleared, watchdog off
//!        ──.init4 (avr-libc)──▶ .data copied, .bss cleared ──main()──▶ Boot
//!  Boot: stack painted, core prepared, calibration loaded from the EEPROM (erased or
//!        damaged: the core refuses to arm until one is written), USART0 on (0x00 queued), ADC + TWI on (first
//!        round), Timer1 started, watchdog armed (32 ms), interrupts on ──▶ Idle
//!  Idle ──a tick is due (Timer1 counted a compare match not yet served)──▶ Control
//!  Idle ──no tick due──▶ Between (between.rs): bytes moved from the core's ring to the UART
//!        ring; received bytes fed to the core's decoder; then the first piece of work that
//!        is due and whose estimated time still ends before the next compare match: a
//!        frame's decoding at its delimiter, the oldest ready request carried out (stamped
//!        with the next tick's time), a step of a Configure's derivation, or the next piece
//!        of the oldest queued message's framing ──▶ Idle (so several a period); in the
//!        last 50 µs of the period, where none can start, it waits for the compare match
//!        on the one-byte tick count instead
//!  Control: the last closed sensor round → step (which queues its messages, deferred
//!           framing); PORTA written; step time recorded; the next sensor round started;
//!           watchdog fed ──▶ Idle
//!  any ──32 ms without a completed Control (loop hung, Timer1 stopped)──▶ watchdog reset
//! ```
//!
//! The tick computes; everything that can wait for the idle time does: framing
//! (`Controller::set_deferred_framing`: the step only queues its events, telemetry and
//! answers), decoding the host's frames, deriving a `Configure`'s settings and carrying the
//! requests out (the split receive path, `kneexo_firmware::received`: a request is carried
//! out once it is decoded and derived, stamped with the next tick's time, and answered at
//! the end of that tick, as if that tick had carried it out), and the sensor round's
//! interrupts (started once the tick's work is done, by compare match B at 500 µs at the
//! latest, [`sensors`]). Each piece of work between ticks is begun only if its estimated time
//! (learned per kind, [`between`]) still ends before the next compare match; what does not
//! fit waits for the next period's idle time, and the core's queue paces telemetry by it as
//! by a slow link.
//!
//! The loop polls rather than sleeping in idle mode between ticks: avr-tester 0.6.4, which
//! runs this ELF in simavr for the processor-in-the-loop tests, stops with a panic ("AVR went
//! to sleep … no way to wake up the microcontroller yet") at the first `sleep`, and the
//! saving (≈ 10 mA of the MCU at 5 V) is nothing beside the valves and the pump.
//!
//! The core is given the time of the compare match that made the tick due (the instant the
//! sample was closed, see [`sensors`]), so its periods are exact; the step time recorded is
//! from that compare match to the end of the tick's work, so a tick whose work ran past the
//! next compare match (however late it started) records more than 1 000 µs and counts as
//! an overrun in the core's timing. If the loop falls more than a tick behind, it serves
//! the latest due tick once (a missed tick is not replayed: the core is driven by the time
//! it is given).
//!
//! Measured in the processor-in-the-loop paper session (firmware/README.md, "Step time on
//! the board"): 0 overruns, worst tick 438 µs (the end of a top-up: both legs' phase
//! changes, the pump's event and a telemetry frame), every one of the 19 143 telemetry
//! frames sent; mean 251.6 µs. Every answer path's worst is ≤ 426 µs. The goal is 500 µs.
//!
//! Fault reports (firmware/README.md, "A fault's report on the board"): the six shipped
//! scenarios bounded at 22 ms show the safe state at the host 15–21 ms after the action.
#![no_std]
#![no_main]
#![feature(abi_avr_interrupt, asm_experimental_arch)]

mod between;
mod clock;
mod eeprom;
mod encoders;
#[cfg(feature = "hang-test")]
mod hang_test;
mod outputs;
mod reset;
mod sensors;
mod serial;
mod stack;
mod watchdog;

use core::ptr::addr_of_mut;

use kneexo_firmware::Controller;
#[cfg(feature = "hang-test")]
use kneexo_mega2560_map::TIMER1_COUNTS_PER_US;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::{Board as BoardKind, StoredCalibration};

/// The control core, in a static so that its RAM is counted in `.bss`; its calibration is
/// the EEPROM's, loaded at boot.
static mut CONTROLLER: Controller = Controller::new(
    BoardKind::Mega2560,
    SensorCalibration::DEFAULT,
    StoredCalibration::Missing,
);

#[cfg(feature = "hang-test")]
static mut HANG_TEST: hang_test::HangTest = hang_test::HangTest::new();

#[avr_device::entry]
fn main() -> ! {
    stack::paint();
    // SAFETY: the only reference to CONTROLLER, taken once; main never returns.
    let controller = unsafe { &mut *addr_of_mut!(CONTROLLER) };
    controller.prepare();
    controller.set_deferred_framing(true);
    controller.set_reset_cause(reset::last_cause());
    controller.load_calibration(eeprom::load());
    controller.set_calibration_store(eeprom::store);
    #[cfg(feature = "hang-test")]
    // SAFETY: the only reference to HANG_TEST, taken once.
    let hang_test = unsafe { &mut *addr_of_mut!(HANG_TEST) };
    #[cfg(feature = "hang-test")]
    hang_test.init();
    // The peripherals last, the timer just before the interrupts: the first sensor round
    // then has its whole first millisecond (a compare match pending behind slow set-up
    // would close it before its interrupts ever ran).
    serial::init();
    sensors::init();
    clock::start();
    watchdog::arm();
    // SAFETY: every interrupt handler and the state it shares are set up.
    unsafe { avr_device::interrupt::enable() };

    let mut served_us: u64 = 0;
    let mut between = between::Between::new();
    loop {
        let tick_us = clock::tick_us();
        if tick_us != served_us {
            served_us = tick_us;
            #[cfg(feature = "hang-test")]
            let latency_us = (clock::now_us() - tick_us) as u32;
            #[cfg(feature = "hang-test")]
            let twi_before = encoders::interrupts();
            let actuators = controller.step(tick_us, &sensors::latest());
            #[cfg(feature = "hang-test")]
            let stepped = clock::count();
            outputs::drive(actuators);
            // The bytes go to the UART's ring in the next pass of the loop, first thing
            // (topping up its 16 B had cost a tick up to ≈ 35 µs after a long piece of
            // work between ticks had let it run low).
            let elapsed_us = (clock::now_us() - tick_us).min(u32::MAX as u64) as u32;
            controller.record_step_time(elapsed_us);
            sensors::start_round();
            #[cfg(feature = "hang-test")]
            hang_test.after_tick(hang_test::TickMarks {
                latency_us,
                stepped_us: u32::from(stepped / TIMER1_COUNTS_PER_US as u16),
                elapsed_us,
                twi_interrupts: encoders::interrupts().wrapping_sub(twi_before),
            });
            watchdog::feed();
        } else {
            move_tx(controller);
            let decoded = between.run(controller, tick_us);
            #[cfg(feature = "hang-test")]
            if decoded {
                hang_test.inspect(controller);
            }
            #[cfg(not(feature = "hang-test"))]
            let _ = decoded;
            wait_for_tick_when_nothing_can_start(tick_us, served_us);
        }
    }
}

/// In the last [`between::MARGIN_US`] of a period no work between ticks can start (each
/// must end that long before the compare match): the loop waits for the compare match in
/// a loop of a few cycles on [`clock::ticks`], so the tick's work begins as soon as the
/// compare interrupt returns, not when a pass of the loop (≈ 10–20 µs: the rings, the
/// core's queues, the clock) comes round to it. Received bytes wait in their ring meanwhile
/// (128 B, 11 ms of the line), and the UART's ring was just topped up.
fn wait_for_tick_when_nothing_can_start(tick_us: u64, served_us: u64) {
    let into_period_us = clock::now_us().saturating_sub(tick_us);
    if into_period_us < u64::from(kneexo_firmware::CONTROL_PERIOD_US - between::MARGIN_US) {
        return;
    }
    let seen = clock::ticks();
    // A compare match served before `seen` was read has moved the tick time already.
    if clock::tick_us() == served_us {
        while clock::ticks() == seen {}
    }
}

/// Moves what the UART ring takes from the core's transmit ring.
fn move_tx(controller: &mut Controller) {
    loop {
        let pending = controller.pending_tx();
        if pending.is_empty() {
            return;
        }
        let n = serial::transmit(pending);
        if n == 0 {
            return;
        }
        controller.consume_tx(n);
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // Interrupts off, no watchdog feed: the chip resets within 32 ms, its pins high-Z.
    avr_device::interrupt::disable();
    loop {}
}

// `memcpy` and `memset` from avr-libc's hand-written assembly instead of compiler_builtins'
// generic Rust ones: every copy of a value bigger than a few bytes is a `memcpy` call on the
// AVR, and the generic loop took ≈ 20 cycles a byte (a temporary probe: queuing an event in
// the outbox 47 → 36 µs, holding an answer 26 → 16 µs). Linked before compiler_builtins, as
// libm below, so the linker resolves them here.
#[link(name = "c")]
unsafe extern "C" {}

// The soft-float routines (`__addsf3`, `__mulsf3`, `__divsf3`, conversions) from avr-libc's
// hand-written libm instead of compiler_builtins' generic ones (≈ 1 KB instead of ≈ 7.5 KB of
// flash), linked before compiler_builtins so the linker resolves them here.
#[link(name = "m")]
unsafe extern "C" {}

// The integer division routines (`__udivmodsi4`, `__divmodsi4`, `__udivmodhi4`, the 64-bit
// ones) from libgcc's hand-written assembly instead of compiler_builtins' generic Rust ones,
// which are weak symbols: linked before compiler_builtins, libgcc's strong ones are taken.
// The telemetry's mean step time (a 32-bit division each frame, then in the step) took
// 72 µs with compiler_builtins' and 44 µs with libgcc's (the test build's marks in the
// processor-in-the-loop paper session); it is now 16 steps of assembly at framing
// (`kneexo_firmware::timing::quotient_u16`), and libgcc's serve the other divisions.
#[link(name = "gcc")]
unsafe extern "C" {}

//! Timer1: the 1 kHz control tick and the microsecond clock.
//!
//! Owns Timer1 (TC1). It runs in CTC mode (WGM1 = 4) at clk/[`TIMER1_PRESCALER`], so it
//! counts `0..=TIMER1_TOP` and raises a compare match A every millisecond. The compare
//! interrupt advances the time of the latest compare match by one control period (the
//! tick count × 1000 µs, kept as a sum: a 64-bit multiplication costs the AVR far more than
//! an addition) and hands over to the sensor acquisition ([`crate::sensors::on_tick`]).
//! The µs clock is that time + TCNT1 / counts-per-µs, corrected for a compare match that is
//! pending but not yet serviced (interrupts off). A u64 of µs does not wrap.
//!
//! Compare match B, [`SENSOR_DEADLINE_US`] into each period, starts the period's sensor
//! round if the main loop has not started it yet ([`crate::sensors::start_round_by_deadline`]):
//! the loop starts it when the tick's work is done, so that its interrupts fall in the idle
//! time, and the deadline leaves the round the rest of the period (it takes ≈ 0.37 ms:
//! measured in the processor-in-the-loop target, from the first START to the last STOP on
//! the bus model) however long the tick's work takes.

use core::cell::Cell;
use core::sync::atomic::{AtomicU8, Ordering};

use avr_device::atmega2560::TC1;
use avr_device::interrupt::{self, Mutex};
use kneexo_firmware::CONTROL_PERIOD_US;
use kneexo_mega2560_map::{TIMER1_COUNTS_PER_US, TIMER1_PRESCALER, TIMER1_TOP};

/// Time of the latest compare match, µs since [`start`] (ticks × [`CONTROL_PERIOD_US`]).
static TICK_US: Mutex<Cell<u64>> = Mutex::new(Cell::new(0));
/// Compare matches A served, wrapping: one byte, read without turning interrupts off
/// ([`ticks`]).
static TICKS: AtomicU8 = AtomicU8::new(0);

/// How far into a period the sensor round starts at the latest, µs.
pub const SENSOR_DEADLINE_US: u32 = 500;
/// Compare value B: [`SENSOR_DEADLINE_US`] after the compare match A that begins a period.
const OCR1B_DEADLINE: u16 = (SENSOR_DEADLINE_US * TIMER1_COUNTS_PER_US) as u16;
const _: () = assert!(SENSOR_DEADLINE_US < CONTROL_PERIOD_US);

// The clock-select bits below name the prescaler the map gives.
const _: () = assert!(TIMER1_PRESCALER == 8);
// One compare period is one control period.
const _: () = assert!((TIMER1_TOP as u32 + 1) / TIMER1_COUNTS_PER_US == CONTROL_PERIOD_US);

fn tc1() -> &'static avr_device::atmega2560::tc1::RegisterBlock {
    // SAFETY: this module is the only user of Timer1; its registers are plain MMIO.
    unsafe { &*TC1::ptr() }
}

/// Starts Timer1 from 0 with its compare interrupts enabled (they fire once interrupts are).
pub fn start() {
    let t = tc1();
    t.tccr1a().write(|w| w.wgm1().set(0));
    t.ocr1a().write(|w| w.set(TIMER1_TOP));
    t.ocr1b().write(|w| w.set(OCR1B_DEADLINE));
    t.tcnt1().write(|w| w.set(0));
    t.tifr1().write(|w| w.ocf1a().set_bit().ocf1b().set_bit());
    t.timsk1()
        .write(|w| w.ocie1a().set_bit().ocie1b().set_bit());
    t.tccr1b().write(|w| w.wgm1().set(0b01).cs1().prescale_8());
}

/// Stops Timer1's clock: no tick comes any more (used by the hang test).
#[cfg(feature = "hang-test")]
pub fn stop() {
    tc1().tccr1b().write(|w| w.cs1().no_clock());
}

/// Time of the latest compare match, µs: the time of the latest tick that became due.
pub fn tick_us() -> u64 {
    interrupt::free(|cs| TICK_US.borrow(cs).get())
}

/// Compare matches served so far, wrapping at 256: a change is a tick due. A single-byte
/// load, so the main loop can wait for the compare match in a loop of a few cycles
/// (`main.rs`).
pub fn ticks() -> u8 {
    TICKS.load(Ordering::Relaxed)
}

/// Timer1's count into the current period (0.5 µs a count), read as it stands: the test
/// build's cheap marks inside a tick (`hang_test`), which wrap at the next compare match.
#[cfg(feature = "hang-test")]
pub fn count() -> u16 {
    tc1().tcnt1().read().bits()
}

/// Microseconds since [`start`].
pub fn now_us() -> u64 {
    interrupt::free(|cs| {
        let t = tc1();
        let mut tick_us = TICK_US.borrow(cs).get();
        let mut count = t.tcnt1().read().bits();
        if t.tifr1().read().ocf1a().bit_is_set() {
            // A compare match came after interrupts went off: the count wrapped, and a read
            // after seeing the flag is certainly past the wrap.
            tick_us += CONTROL_PERIOD_US as u64;
            count = t.tcnt1().read().bits();
        }
        tick_us + (count / TIMER1_COUNTS_PER_US as u16) as u64
    })
}

// Advances the tick time and closes the sensor round of the tick that ended.
#[avr_device::interrupt(atmega2560)]
fn TIMER1_COMPA() {
    interrupt::free(|cs| {
        let tick_us = TICK_US.borrow(cs);
        tick_us.set(tick_us.get() + CONTROL_PERIOD_US as u64);
        TICKS.store(
            TICKS.load(Ordering::Relaxed).wrapping_add(1),
            Ordering::Relaxed,
        );
        crate::sensors::on_tick(cs);
    });
}

// The sensor round's deadline: starts it unless the main loop already has.
#[avr_device::interrupt(atmega2560)]
fn TIMER1_COMPB() {
    interrupt::free(crate::sensors::start_round_by_deadline);
}

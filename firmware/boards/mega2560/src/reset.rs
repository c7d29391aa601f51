//! The first instructions after a reset and the reset cause.
//!
//! Owns the `.init3` fragment of avr-libc's start-up code. It runs right after the stack
//! pointer and the zero register are set up (`.init2`) and *before* `.data` is copied and
//! `.bss` cleared (`.init4`), so before any Rust code:
//!
//! 1. `PORTA = 0`, then `DDRA = OUTPUT_MASK`: every MOSFET gate is driven low. From the reset
//!    until this point the port pins are high-impedance inputs and the gates' pull-down
//!    resistors hold every MOSFET off; writing the port before the direction means the pins
//!    go from "held low by the pull-down" straight to "driven low", never high.
//! 2. MCUSR is saved to [`RESET_FLAGS`] (a `.noinit` byte the `.bss` clear leaves alone),
//!    then cleared. WDRF has to be cleared before the watchdog can be turned off.
//! 3. The watchdog is disabled with its timed sequence (WDCE|WDE, then 0 within four
//!    cycles). After a watchdog reset the watchdog stays enabled, in reset mode with the
//!    shortest period (16 ms); without this the start-up could be reset again before the
//!    main loop arms it ([`crate::watchdog::arm`]).
//!
//! Interrupts are off throughout (they are off after every reset).

use core::mem::MaybeUninit;
use core::ptr::addr_of;

use kneexo_mega2560_map::{OUTPUT_MASK, reset_cause, wdtcsr};
use kneexo_protocol::ResetCause;

/// MCUSR as it was at the reset, written by the `.init3` code.
#[unsafe(link_section = ".noinit")]
static mut RESET_FLAGS: MaybeUninit<u8> = MaybeUninit::uninit();

// I/O addresses (for `in`/`out`) and the data address of WDTCSR (outside the `out` range),
// ATmega2560 datasheet, register summary.
core::arch::global_asm!(
    ".pushsection .init3,\"ax\",@progbits",
    "out {porta}, r1",
    "ldi r24, {mask}",
    "out {ddra}, r24",
    "in r24, {mcusr}",
    "sts {flags}, r24",
    "out {mcusr}, r1",
    "ldi r24, {wdce_wde}",
    "sts {wdtcsr}, r24",
    "sts {wdtcsr}, r1",
    ".popsection",
    porta = const 0x02,
    ddra = const 0x01,
    mcusr = const 0x34,
    wdtcsr = const 0x60,
    wdce_wde = const wdtcsr::WDCE | wdtcsr::WDE,
    mask = const OUTPUT_MASK,
    flags = sym RESET_FLAGS,
);

/// The MCUSR flags saved at this reset.
fn flags() -> u8 {
    // SAFETY: written once by the `.init3` code before any Rust code runs, only read after.
    unsafe { (*addr_of!(RESET_FLAGS)).assume_init() }
}

/// Why the chip last reset, from the MCUSR flags saved at this reset
/// ([`kneexo_mega2560_map::reset_cause`]: the priority among several flags, host-tested).
pub fn last_cause() -> ResetCause {
    reset_cause(flags())
}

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

use kneexo_mega2560_map::OUTPUT_MASK;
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
    wdce_wde = const (1 << 4) | (1 << 3),
    mask = const OUTPUT_MASK,
    flags = sym RESET_FLAGS,
);

/// MCUSR bits (datasheet, MCU Status Register).
const PORF: u8 = 1 << 0;
const EXTRF: u8 = 1 << 1;
const BORF: u8 = 1 << 2;
const WDRF: u8 = 1 << 3;
const JTRF: u8 = 1 << 4;

/// The MCUSR flags saved at this reset.
fn flags() -> u8 {
    // SAFETY: written once by the `.init3` code before any Rust code runs, only read after.
    unsafe { (*addr_of!(RESET_FLAGS)).assume_init() }
}

/// Why the chip last reset, from the MCUSR flags saved at this reset.
pub fn last_cause() -> ResetCause {
    cause(flags())
}

/// The reset cause the MCUSR flags `flags` tell.
///
/// Flags accumulate until cleared, so several can be set: a watchdog or JTAG reset is the
/// most specific and wins; a power-on also sets BORF when the supply rose slowly, so BORF
/// counts as a brown-out only without PORF. No flag at all means something cleared MCUSR
/// before the application ran (a bootloader may do so) — `Unknown`.
fn cause(flags: u8) -> ResetCause {
    if flags & WDRF != 0 {
        ResetCause::Watchdog
    } else if flags & JTRF != 0 {
        ResetCause::Jtag
    } else if flags & PORF != 0 {
        ResetCause::PowerOn
    } else if flags & BORF != 0 {
        ResetCause::BrownOut
    } else if flags & EXTRF != 0 {
        ResetCause::External
    } else {
        ResetCause::Unknown
    }
}

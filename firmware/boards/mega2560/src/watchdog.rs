//! The hardware watchdog: the last line of defence against a hung main loop.
//!
//! Owns WDTCSR. Armed once the peripherals are set up, in reset mode (no interrupt) with
//! [`WATCHDOG_WDP`] (32 ms), and fed ([`feed`]) only at the end of a completed control
//! tick. A main loop stuck anywhere, or a Timer1 that stopped (no tick becomes due), misses
//! ≈ 32 ticks and the watchdog resets the chip: its pins go high-impedance at once and the
//! gates' pull-downs switch every valve and the pump off; the next boot reports the
//! reset cause `Watchdog`. The reset code ([`crate::reset`]) disables it first thing after a
//! reset, since a watchdog reset leaves it running with its shortest period.

use kneexo_mega2560_map::WATCHDOG_WDP;

/// WDTCSR bits (datasheet, Watchdog Timer Control Register).
const WDCE: u8 = 1 << 4;
const WDE: u8 = 1 << 3;
/// WDP3 sits apart from WDP2..0.
const WDP3: u8 = 1 << 5;

/// WDTCSR for reset mode with the map's prescaler.
const ARMED: u8 = WDE | (WATCHDOG_WDP & 0b0111) | if WATCHDOG_WDP & 0b1000 != 0 { WDP3 } else { 0 };

/// Arms the watchdog (reset mode, [`WATCHDOG_WDP`]). Interrupts must be off: the timed
/// sequence allows four cycles between its two writes.
pub fn arm() {
    // SAFETY: the datasheet's timed sequence for WDTCSR (data address 0x60): WDCE|WDE,
    // then the new value two cycles later; both values are in registers beforehand.
    unsafe {
        core::arch::asm!(
            "wdr",
            "sts {wdtcsr}, {change}",
            "sts {wdtcsr}, {armed}",
            wdtcsr = const 0x60,
            change = in(reg) WDCE | WDE,
            armed = in(reg) ARMED,
            options(nostack),
        )
    };
}

/// Restarts the watchdog's period.
pub fn feed() {
    avr_device::asm::wdr();
}

//! The hardware watchdog: the last line of defence against a hung main loop.
//!
//! Owns WDTCSR. Armed once the peripherals are set up, in reset mode (no interrupt) with
//! the map's [`WATCHDOG_WDTCSR`] (32 ms, host-tested there), and fed ([`feed`]) only at the
//! end of a completed control tick. A main loop stuck anywhere, or a Timer1 that stopped
//! (no tick becomes due), misses ≈ 32 ticks and the watchdog resets the chip: its pins go
//! high-impedance at once and the gates' pull-downs switch every valve and the pump off; the
//! next boot reports the reset cause `Watchdog`. The reset code ([`crate::reset`]) disables it first thing after a
//! reset, since a watchdog reset leaves it running with its shortest period.

use kneexo_mega2560_map::WATCHDOG_WDTCSR;
use kneexo_mega2560_map::wdtcsr::{WDCE, WDE};

/// Arms the watchdog ([`WATCHDOG_WDTCSR`]: reset mode, 32 ms). Interrupts must be off: the timed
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
            armed = in(reg) WATCHDOG_WDTCSR,
            options(nostack),
        )
    };
}

/// Restarts the watchdog's period.
pub fn feed() {
    avr_device::asm::wdr();
}

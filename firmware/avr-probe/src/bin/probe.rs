//! The core on the probe board, in a static so that its RAM shows in `.bss`/`.data`.
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use kneexo_avr_probe::ProbeBoard;
use kneexo_firmware::{Board, Controller};
use kneexo_protocol::sensor::SensorCalibration;

static mut CONTROLLER: Controller = Controller::new(
    ProbeBoard::KIND,
    SensorCalibration::DEFAULT,
    kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
);

#[unsafe(no_mangle)]
extern "C" fn main() -> ! {
    // SAFETY: the only reference to CONTROLLER, taken once before the loop that never returns.
    let controller = unsafe { &mut *addr_of_mut!(CONTROLLER) };
    kneexo_firmware::run(&mut ProbeBoard, controller)
}

// `memcpy` and `memset` from avr-libc's hand-written assembly instead of compiler_builtins'
// generic Rust ones: every copy of a value bigger than a few bytes is a `memcpy` call on the
// AVR, and the generic loop took ≈ 20 cycles a byte (a temporary probe: queuing an event in
// the outbox 47 → 36 µs, holding an answer 26 → 16 µs). Linked before compiler_builtins, as
// libm below, so the linker resolves them here.
#[link(name = "c")]
unsafe extern "C" {}

// The soft-float routines (`__addsf3`, `__mulsf3`, `__divsf3`, conversions) from avr-libc's
// hand-written libm instead of compiler_builtins' generic ones: ~1 KB instead of ~7.5 KB of
// flash. Linked here, before compiler_builtins, so the linker resolves them from libm.
#[link(name = "m")]
unsafe extern "C" {}

// libgcc's integer division (hand-written assembly), before compiler_builtins' weak generic
// one, as the board firmware links it (its main.rs).
#[link(name = "gcc")]
unsafe extern "C" {}

//! # kneexo-firmware
//!
//! The control core of the JSI-KneExo, written once and run unchanged on the ATmega2560, on
//! Cortex-M and on the host (simulator, tests). It is *sans-IO* in the manner of quinn-proto:
//! it owns no peripheral and reads no clock. The caller passes the time, feeds the bytes it
//! received, hands over one [`SensorSample`](kneexo_protocol::plant::SensorSample) per control
//! tick and gets back the [`Actuators`](kneexo_protocol::Actuators) word to drive and the
//! frames to send. No allocation; every buffer has a fixed size.
//!
//! Where things live:
//! - [`controller`]: [`Controller`], the core the board calls each tick; command handling.
//! - [`cycle`]: the paper's per-leg sit-stand state machine and its single `set_phase`.
//! - [`pump`]: pump regulation with hysteresis, the valve-P vent, pump-on accounting.
//! - [`supervisor`]: the safety rules, checked every step, independent of the cycle.
//! - [`detect`]: fixed-point knee velocity filter and debounced posture.
//! - [`measure`]: raw counts to SI and back; [`settings`]: the validated configuration;
//!   [`limits`]: hard ceilings (component limits) and fixed constants, with sources.
//! - [`endpoint`]: framing, handshake gate; [`outbox`]: the transmit ring and `seq`.
//! - [`timing`]: worst step time and overruns; [`board`]: the board trait and the driver
//!   loop; [`host`]: the board used by the simulator and the tests.
//!
//! One control tick, as [`board::run_tick`] performs it:
//! 1. [`Controller::handle_rx`] with the bytes received since the last tick;
//! 2. [`Controller::step`] with the tick's time and sensor sample, returning the actuators
//!    (it queues the tick's telemetry frame, then frames the answers to the tick's requests);
//! 3. drive the actuators; send [`Controller::pending_tx`], then [`Controller::consume_tx`];
//! 4. [`Controller::record_step_time`] with the tick's execution time from the board's clock.
//!
//! With deferred framing ([`Controller::set_deferred_framing`]) step 2 only queues the
//! tick's messages; between ticks the board calls [`Controller::frame_pending`] until it
//! returns false (or its time is up) and sends the ring ([`board::transmit_pending`]).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![cfg_attr(target_arch = "avr", feature(asm_experimental_arch))]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod board;
pub mod controller;
pub mod cycle;
pub mod detect;
pub mod endpoint;
pub mod host;
pub mod limits;
pub mod measure;
pub mod outbox;
pub mod pump;
pub mod received;
pub mod settings;
pub mod supervisor;
pub mod timing;

pub use board::{Board, run, run_tick, transmit_pending};
pub use controller::Controller;
pub use host::HostBoard;
pub use settings::{DEFAULT_CONFIG, Settings};

use kneexo_protocol::FirmwareVersion;

/// Control loop rate, Hz. The paper's device needs at least 500 Hz; the core runs at 1 kHz.
pub const CONTROL_RATE_HZ: u16 = 1_000;
/// Control period, µs.
pub const CONTROL_PERIOD_US: u32 = 1_000_000 / CONTROL_RATE_HZ as u32;

/// This firmware's version, from the crate version.
pub const FIRMWARE_VERSION: FirmwareVersion = FirmwareVersion {
    major: parse_u8(env!("CARGO_PKG_VERSION_MAJOR")),
    minor: parse_u8(env!("CARGO_PKG_VERSION_MINOR")),
    patch: parse_u8(env!("CARGO_PKG_VERSION_PATCH")),
};

/// A decimal version component at compile time; a component above 255 fails the build.
const fn parse_u8(digits: &str) -> u8 {
    let bytes = digits.as_bytes();
    let mut value: u32 = 0;
    let mut i = 0;
    while i < bytes.len() {
        value = value * 10 + (bytes[i] - b'0') as u32;
        i += 1;
    }
    assert!(value <= u8::MAX as u32, "version component above 255");
    value as u8
}

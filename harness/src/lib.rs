//! # kneexo-harness
//!
//! The hardware-in-the-loop harness of the JSI-KneExo: one scripted sit-stand scenario, run
//! against the real exo over USB serial or against the simulated plant, checked against the
//! model, traced, and compared by snapshot.
//!
//! Where things live, by concept:
//! - [`scenario`]: the scenario file format (TOML) — parse raw, then resolve and validate,
//!   with `file:line:col` errors.
//! - [`targets`]: what a session runs against. [`targets::transport`]: one trait for every
//!   target, the serial port, the target names; [`targets::sim`]: the virtual exo (a device
//!   under test and the plant in lock-step on its serial line) and the `sim` target, the
//!   plant model the analysis uses; [`targets::avr`] (cargo feature `avr`): the board
//!   firmware's ELF in an emulator against the plant; [`targets::line`]: the serial line
//!   model and its impairments; [`targets::remote`]: the TCP target and a served
//!   simulator's control channel.
//! - [`session`]: handshake, configuration, the timeline of cues and actions (on the clock, or
//!   driven by the device's state for a person in the exo), heartbeats,
//!   the safe ending. [`operator`]: the person at the bench (cues, confirmation, stop key).
//!   [`runner`]: a scenario file from start to verdict.
//! - [`calibrate`]: `kneexo calibrate`, the sensor zeros stored on the device, and the
//!   calibration check before arming.
//! - [`identify`]: `kneexo identify pump`, the paper's pump characterisation (Eq. 1 fitted
//!   to a bench-mode fill).
//! - [`analysis`]: repetitions, key figures, expectations checked. [`report`]: the table and
//!   verdict a run prints. [`suite`]: a folder of scenarios, JUnit XML. [`campaign`]: the
//!   generated fault campaign and its table.
//! - [`trace`]: the JSON Lines trace (written as the session goes); [`trace::tools`]:
//!   summary and diff; [`trace::snapshot`]: the discrete outcome the snapshot tests hold.
//! - [`serve`]: `kneexo sim serve`, the virtual exo on wall-clock time behind a pty or TCP
//!   port, paced by [`serve::pace`].
//! - [`cli`]: the `kneexo` command line; [`ports`]: serial port listing; [`flash`]: writing
//!   the board firmware with avrdude and confirming its handshake.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod analysis;
pub mod calibrate;
pub mod campaign;
pub mod cli;
pub mod flash;
pub mod identify;
pub mod live;
pub mod operator;
pub mod ports;
pub mod report;
pub mod runner;
pub mod scenario;
pub mod serve;
pub mod session;
pub mod suite;
pub mod targets;
pub mod trace;

/// Exit code: every expectation held.
pub const EXIT_PASSED: u8 = 0;
/// Exit code: an expectation failed (or two traces differ).
pub const EXIT_FAILED: u8 = 1;
/// Exit code: the harness could not run (bad file, no device, version mismatch).
pub const EXIT_COULD_NOT_RUN: u8 = 2;

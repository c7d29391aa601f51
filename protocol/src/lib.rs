//! # kneexo-protocol
//!
//! The wire protocol of the JSI-KneExo, the one definition that the host harness, the
//! firmware and the simulator share. `no_std`, no allocation, no panics on any input.
//!
//! - [`message`]: the device link (host ↔ device), [`sim`]: the simulator's control
//!   channel, [`plant`]: the processor-in-the-loop plant link; [`types`]: their vocabulary.
//! - [`frame`]: `cobs(postcard(msg) ‖ crc32c) ‖ 0x00`; [`decoder`]: the streaming decoder.
//! - [`handshake`]: version and schema check, heartbeat rules.
//! - [`sensor`]: raw sensor scaling; [`calibration`]: the device's stored zeros; [`units`]: the gauge-bar ↔ absolute-Pa conversions.
//!
//! The byte-level specification is `WIRE.md` beside this crate.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod calibration;
pub mod decoder;
pub mod error;
pub mod frame;
pub mod handshake;
pub mod message;
pub mod plant;
pub mod sensor;
pub mod sim;
pub mod types;
pub mod units;

pub use calibration::{CalibrationRecord, StoredCalibration};
pub use decoder::{Decoder, DecoderStats, Feed};
pub use error::{DecodeError, EncodeError};
pub use frame::Channel;
pub use message::{
    Command, Config, DeviceMessage, DeviceToHost, Event, EventKind, FirmwareVersion, HelloReply,
    HostToDevice, LegTelemetry, LinkCounters, NO_READING, NO_READING_PA, NackReason, RxErrors,
    Telemetry, Thresholds,
};
pub use types::{
    Actuators, Board, Cause, Fault, FaultFlags, Leg, LegValves, Mode, Phase, ResetCause, Sensor,
    Valve, ValvePosition,
};

use postcard_schema::Schema;

/// The protocol version. Moves when the meaning of a message changes, or when the layout
/// changes (see `WIRE.md`, "Stability").
pub const PROTOCOL_VERSION: u16 = 3;

/// Every top-level message set, so that the schema id covers all of them. Never sent.
#[derive(Schema)]
#[allow(dead_code)]
struct WireSchema {
    device_link: (message::HostToDevice, message::DeviceToHost),
    sim_channel: (sim::SimRequest, sim::SimReply),
    plant_link: (plant::PlantToBoard, plant::BoardToPlant),
}

/// The schema id: FNV-1a-64 over the postcard schema of every message set (field and
/// variant names, their order and types; not type names), folded to 32 bits. Computed at
/// compile time, so any change of a message's wire layout changes it; `tests/schema.rs`
/// pins its value so the change is seen, and recomputes it from WIRE.md §10, which gives
/// the algorithm and its input.
pub const SCHEMA_ID: u32 = {
    let key = postcard_schema::key::Key::for_path::<WireSchema>("kneexo").to_bytes();
    let wide = u64::from_le_bytes(key);
    (wide as u32) ^ ((wide >> 32) as u32)
};

//! The device link's two message sets: host → device requests and device → host messages.
//!
//! Every host message is a [`HostToDevice`]: a request id and a [`Command`]. The device
//! answers each one it reads (an [`DeviceMessage::Ack`], [`DeviceMessage::Nack`],
//! [`DeviceMessage::HelloReply`] or [`DeviceMessage::Pong`] echoing the id) and on its own
//! streams [`Telemetry`] and [`Event`]s. Every device message is a [`DeviceToHost`]: a
//! sequence number that grows by one per frame sent, so the host counts lost frames, and the
//! message.
//!
//! Wire units are integers with the unit in the name: `_pa` absolute pascals, `_mrad`
//! milliradians, `_mrad_s` milliradians per second, `_dn` decinewtons, `_us`/`_ms` time.

use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

use crate::calibration::{CalibrationRecord, StoredCalibration};
use crate::types::{Actuators, Board, Cause, Fault, FaultFlags, Leg, Mode, Phase, ResetCause};

/// A host request: an id the device echoes in its answer, and the command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct HostToDevice {
    /// Chosen by the host; echoed by the answer. Wraps.
    pub request_id: u16,
    /// What to do.
    pub command: Command,
}

impl crate::frame::Channel for HostToDevice {
    /// Device link, host → device.
    const LINK_BYTE: u8 = 0x01;
    /// Every field is a varint, an enum index (a varint) or the actuator word, whose bits
    /// 6 and 7 must be zero (so its byte stays below 0x80).
    const VARINTS_ONLY: bool = true;
}

/// What the host asks of the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Command {
    /// Opens a session: the host's protocol version and schema id. Answered by
    /// [`DeviceMessage::HelloReply`]; every other command is refused until a hello matched.
    Hello {
        /// [`crate::PROTOCOL_VERSION`] of the host.
        protocol_version: u16,
        /// [`crate::SCHEMA_ID`] of the host.
        schema_id: u32,
    },
    /// Keeps the device's watchdog fed. Any valid request feeds it too; this one has no
    /// other effect and is not answered.
    Heartbeat,
    /// Selects the mode. Only while disarmed.
    SetMode(Mode),
    /// Sets the controller's parameters. Only while disarmed; checked against the hard
    /// ceilings.
    Configure(Config),
    /// Enables actuation in the selected mode. Refused while a fault is latched.
    Arm,
    /// Back to the safe state, keeping the mode and configuration.
    Disarm,
    /// Immediate safe state and a latched [`Fault::EmergencyStop`].
    EmergencyStop,
    /// Clears latched faults whose condition is gone.
    ClearFault,
    /// Round-trip probe; answered by [`DeviceMessage::Pong`] with the same nonce.
    Ping {
        /// Echoed.
        nonce: u32,
    },
    /// Direct valve and pump control. Honoured only in [`Mode::Bench`], armed, and still
    /// under the safety supervisor.
    Bench {
        /// The actuator word to drive.
        actuators: Actuators,
    },
    /// Reads the configuration in force back; answered by [`DeviceMessage::Config`].
    ReadConfig,
    /// Reads the device's sensor calibration; answered by [`DeviceMessage::Calibration`].
    ReadCalibration,
    /// Puts a sensor calibration in force and stores it on the device (only while disarmed;
    /// `InvalidValue` when a value is out of range,
    /// [`crate::calibration::CalibrationRecord::is_valid`]).
    WriteCalibration(CalibrationRecord),
}

/// The controller's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct Config {
    /// PAM pressure setpoint, absolute Pa (paper: 3.2 bar gauge = 421 325 Pa).
    pub pressure_setpoint_pa: u32,
    /// The pump restarts below setpoint − hysteresis, Pa.
    pub pressure_hysteresis_pa: u32,
    /// Detection thresholds of the sit-stand state machine.
    pub thresholds: Thresholds,
    /// Heartbeat watchdog timeout, ms.
    pub heartbeat_timeout_ms: u16,
    /// Telemetry period, ms; 0 stops the stream.
    pub telemetry_period_ms: u16,
}

/// Thresholds of the sit-stand state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct Thresholds {
    /// Knee angle above which the leg counts as seated, mrad.
    pub seated_angle_mrad: i16,
    /// Knee angle below which the leg counts as standing, mrad.
    pub standing_angle_mrad: i16,
    /// Extension speed (−dθ/dt) above which a seated leg is rising, mrad/s.
    pub rise_velocity_mrad_s: i16,
    /// How long an angle condition must hold before it counts, ms.
    pub dwell_ms: u16,
    /// Time in air return before the leg holds the air, ms.
    pub air_return_ms: u16,
    /// Time constant of the velocity filter, ms.
    pub velocity_filter_ms: u16,
}

/// A device message with its sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct DeviceToHost {
    /// +1 per frame the device sends, wrapping; a gap is a lost frame.
    pub seq: u16,
    /// The message.
    pub message: DeviceMessage,
}

impl crate::frame::Channel for DeviceToHost {
    /// Device link, device → host.
    const LINK_BYTE: u8 = 0x02;
}

/// Postcard's variant index of each [`DeviceMessage`] (its place in the enum): the varint
/// behind `seq` in the payload (checked against the serialized messages in the tests).
mod variant {
    pub const HELLO_REPLY: u32 = 0;
    pub const ACK: u32 = 1;
    pub const NACK: u32 = 2;
    pub const TELEMETRY: u32 = 3;
    pub const EVENT: u32 = 4;
    pub const PONG: u32 = 5;
    pub const CONFIG: u32 = 6;
    pub const CALIBRATION: u32 = 7;
}

impl DeviceToHost {
    /// The pieces [`DeviceToHost::append_piece`] serializes this message in, each 20–110 µs
    /// of postcard on the ATmega2560 (a telemetry frame in one go ≈ 350 µs, an event
    /// ≈ 180 µs): six for a telemetry frame, three for an event, two for a hello reply, a
    /// configuration or a calibration, one for an ack, a nack or a pong.
    pub fn pieces(&self) -> u8 {
        match self.message {
            DeviceMessage::Telemetry(_) => 6,
            DeviceMessage::Event(_) => 3,
            DeviceMessage::HelloReply(_)
            | DeviceMessage::Config { .. }
            | DeviceMessage::Calibration { .. } => 2,
            DeviceMessage::Ack { .. } | DeviceMessage::Nack { .. } | DeviceMessage::Pong { .. } => {
                1
            }
        }
    }

    /// Serializes piece `k` (of [`DeviceToHost::pieces`]) into `frame`: appended in order,
    /// the pieces are the message's postcard payload byte for byte. Postcard writes a
    /// struct's fields, and an enum variant's index then its fields, one after the other
    /// with nothing between them, so a message is cut between fields, `seq` and the variant
    /// always in the first piece: a telemetry frame after `time_us`, after each leg, after
    /// the faults and after the overruns (the link counters last); an event after the
    /// variant and after `time_us`; a hello reply, a configuration and a calibration after
    /// the variant (and the request id). A `k` past the last piece appends nothing.
    ///
    /// The message as a whole is never serialized here, so a device that frames only
    /// through this links postcard's code for the pieces alone.
    pub fn append_piece(
        &self,
        k: u8,
        frame: &mut crate::frame::RingFrame,
        ring: &mut [u8; crate::frame::RING_LEN],
    ) -> Result<(), crate::EncodeError> {
        let seq = self.seq;
        match (&self.message, k) {
            (DeviceMessage::HelloReply(_), 0) => frame.append(ring, &(seq, variant::HELLO_REPLY)),
            (DeviceMessage::HelloReply(reply), 1) => frame.append(ring, reply),
            (DeviceMessage::Ack { request_id }, 0) => {
                frame.append(ring, &(seq, variant::ACK, request_id))
            }
            (DeviceMessage::Nack { request_id, reason }, 0) => {
                frame.append(ring, &(seq, variant::NACK, request_id, reason))
            }
            (DeviceMessage::Telemetry(t), 0) => {
                frame.append(ring, &(seq, variant::TELEMETRY, t.time_us))
            }
            (DeviceMessage::Telemetry(t), 1) => frame.append(ring, &t.legs[0]),
            (DeviceMessage::Telemetry(t), 2) => frame.append(ring, &t.legs[1]),
            (DeviceMessage::Telemetry(t), 3) => frame.append(
                ring,
                &(
                    t.manifold_pressure_pa,
                    t.actuators,
                    t.mode,
                    t.armed,
                    t.faults,
                ),
            ),
            (DeviceMessage::Telemetry(t), 4) => {
                frame.append(ring, &(t.worst_step_us, t.mean_step_us, t.overruns))
            }
            (DeviceMessage::Telemetry(t), 5) => frame.append(ring, &t.link),
            (DeviceMessage::Event(_), 0) => frame.append(ring, &(seq, variant::EVENT)),
            (DeviceMessage::Event(e), 1) => frame.append(ring, &e.time_us),
            (DeviceMessage::Event(e), 2) => frame.append(ring, &e.kind),
            (DeviceMessage::Pong { request_id, nonce }, 0) => {
                frame.append(ring, &(seq, variant::PONG, request_id, nonce))
            }
            (DeviceMessage::Config { request_id, .. }, 0) => {
                frame.append(ring, &(seq, variant::CONFIG, request_id))
            }
            (DeviceMessage::Config { config, .. }, 1) => frame.append(ring, config),
            (DeviceMessage::Calibration { request_id, .. }, 0) => {
                frame.append(ring, &(seq, variant::CALIBRATION, request_id))
            }
            (DeviceMessage::Calibration { stored, .. }, 1) => frame.append(ring, stored),
            _ => Ok(()),
        }
    }
}

/// What the device sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum DeviceMessage {
    /// Answer to [`Command::Hello`].
    HelloReply(HelloReply),
    /// The request was carried out.
    Ack {
        /// The request answered.
        request_id: u16,
    },
    /// The request was refused.
    Nack {
        /// The request answered.
        request_id: u16,
        /// Why.
        reason: NackReason,
    },
    /// The periodic state report.
    Telemetry(Telemetry),
    /// Something happened.
    Event(Event),
    /// Answer to [`Command::Ping`].
    Pong {
        /// The request answered.
        request_id: u16,
        /// The ping's nonce.
        nonce: u32,
    },
    /// Answer to [`Command::ReadConfig`]: the configuration in force.
    Config {
        /// The request answered.
        request_id: u16,
        /// The active configuration (the defaults until a `Configure` in this session).
        config: Config,
    },
    /// Answer to [`Command::ReadCalibration`]: the device's calibration, or why it has none.
    Calibration {
        /// The request answered.
        request_id: u16,
        /// What the device holds.
        stored: StoredCalibration,
    },
}

impl DeviceMessage {
    /// The request this answers (hello reply, ack, nack, pong); `None` for telemetry and
    /// events.
    pub fn request_id(&self) -> Option<u16> {
        match *self {
            DeviceMessage::HelloReply(h) => Some(h.request_id),
            DeviceMessage::Ack { request_id }
            | DeviceMessage::Nack { request_id, .. }
            | DeviceMessage::Pong { request_id, .. }
            | DeviceMessage::Config { request_id, .. }
            | DeviceMessage::Calibration { request_id, .. } => Some(request_id),
            DeviceMessage::Telemetry(_) | DeviceMessage::Event(_) => None,
        }
    }
}

/// A firmware's semantic version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct FirmwareVersion {
    /// Major.
    pub major: u8,
    /// Minor.
    pub minor: u8,
    /// Patch.
    pub patch: u8,
}

/// Who the device is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct HelloReply {
    /// The hello answered.
    pub request_id: u16,
    /// The firmware's [`crate::PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// The firmware's [`crate::SCHEMA_ID`].
    pub schema_id: u32,
    /// Whether the device accepted the session (version and schema both match).
    pub accepted: bool,
    /// Firmware version.
    pub firmware_version: FirmwareVersion,
    /// Board.
    pub board: Board,
    /// Control loop rate, Hz.
    pub control_rate_hz: u16,
    /// Why the board last started.
    pub reset_cause: ResetCause,
}

/// Why the device refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum NackReason {
    /// No hello with a matching version and schema yet.
    NotConnected,
    /// The hello's protocol version or schema id differs from the firmware's.
    VersionMismatch,
    /// The command needs another mode (bench commands outside bench mode).
    WrongMode,
    /// The command needs the device disarmed (mode, configuration).
    NotDisarmed,
    /// The command needs the device armed (bench commands).
    NotArmed,
    /// A value is beyond a hard ceiling (component limit).
    AboveCeiling,
    /// A value is inconsistent or out of range.
    InvalidValue,
    /// A fault is latched; clear it first.
    FaultLatched,
    /// The condition behind a latched fault is still present.
    FaultPersists,
    /// `HeartbeatLost` stays latched: no valid host frame arrived between the silence and
    /// this `ClearFault` (the heartbeats have not resumed).
    HeartbeatNotResumed,
    /// `Arm` refused: the device has no valid sensor calibration (none stored, a damaged
    /// record or one of another version); write one with `WriteCalibration` first.
    NotCalibrated,
}

/// "No reading" in a telemetry field of type `i16` (knee angle, knee velocity, cylinder
/// force): the sensor gave no usable value (encoder not answering, ADC outside the
/// sensor's electrical window). No measurement has this value.
pub const NO_READING: i16 = i16::MIN;

/// "No reading" in [`Telemetry::manifold_pressure_pa`]: 0 Pa absolute, which no sensor
/// reading gives (the transducer's range starts at the atmosphere).
pub const NO_READING_PA: u32 = 0;

/// One leg's share of the telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct LegTelemetry {
    /// Knee angle, flexion positive, mrad; [`NO_READING`] without a usable encoder reading.
    pub knee_angle_mrad: i16,
    /// Filtered knee angular velocity, mrad/s; [`NO_READING`] without a usable encoder
    /// reading.
    pub knee_velocity_mrad_s: i16,
    /// Cylinder force from the load cell, pushing positive, dN (0.1 N); [`NO_READING`]
    /// without a usable load-cell reading.
    pub cylinder_force_dn: i16,
    /// The controller's phase.
    pub phase: Phase,
}

/// Link statistics the device keeps, since boot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct LinkCounters {
    /// Frames received and decoded.
    pub rx_frames: u32,
    /// Frames rejected, per kind (WIRE.md §2).
    pub rx_errors: RxErrors,
    /// Frames the device could not send (transmit buffer full); saturates at 65 535.
    pub tx_dropped: u16,
}

/// Received frames rejected, one counter per kind of receive error (WIRE.md §2), each
/// saturating at 65 535. Displayed as their total.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct RxErrors {
    /// No delimiter within the longest frame (*frame too long*).
    pub too_long: u16,
    /// Not valid COBS (*invalid COBS*).
    pub cobs: u16,
    /// Four bytes or fewer after COBS (*too short*).
    pub too_short: u16,
    /// CRC mismatch: damage, or a frame of another link or direction (*CRC mismatch*).
    pub crc: u16,
    /// CRC matched but the payload is not a message of this link in its one encoding
    /// (*invalid payload*).
    pub payload: u16,
}

impl RxErrors {
    /// Every rejected frame.
    pub fn total(&self) -> u32 {
        [
            self.too_long,
            self.cobs,
            self.too_short,
            self.crc,
            self.payload,
        ]
        .iter()
        .map(|&n| u32::from(n))
        .sum()
    }
}

impl core::fmt::Display for RxErrors {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}", self.total())
    }
}

/// The periodic state report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct Telemetry {
    /// Device time, µs since boot.
    pub time_us: u64,
    /// Per leg (left, right).
    pub legs: [LegTelemetry; 2],
    /// Manifold pressure, absolute Pa.
    pub manifold_pressure_pa: u32,
    /// Valves and pump as driven.
    pub actuators: Actuators,
    /// Mode.
    pub mode: Mode,
    /// Whether actuation is enabled.
    pub armed: bool,
    /// Latched faults.
    pub faults: FaultFlags,
    /// Worst execution time of the control step since boot, µs (saturates at 65 535).
    pub worst_step_us: u16,
    /// Mean execution time of the control steps since the previous telemetry frame, µs
    /// (rounded down; since boot for the first frame).
    pub mean_step_us: u16,
    /// Control steps that overran their period since boot.
    pub overruns: u32,
    /// Link statistics.
    pub link: LinkCounters,
}

/// Something that happened on the device, with its time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct Event {
    /// Device time, µs since boot.
    pub time_us: u64,
    /// What.
    pub kind: EventKind,
}

/// The kinds of [`Event`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum EventKind {
    /// A leg's controller phase changed.
    PhaseChanged {
        /// Which leg.
        leg: Leg,
        /// Old phase.
        from: Phase,
        /// New phase.
        to: Phase,
        /// Why.
        cause: Cause,
    },
    /// The mode changed.
    ModeChanged {
        /// Old mode.
        from: Mode,
        /// New mode.
        to: Mode,
    },
    /// Armed or disarmed.
    ArmChanged {
        /// New state.
        armed: bool,
    },
    /// The supervisor latched a fault.
    FaultRaised {
        /// Which.
        fault: Fault,
    },
    /// A latched fault was cleared.
    FaultCleared {
        /// Which.
        fault: Fault,
    },
    /// No valid host frame for longer than the heartbeat timeout.
    WatchdogExpired {
        /// How long the host had been silent, ms.
        silent_ms: u32,
    },
    /// The pump started or stopped.
    PumpChanged {
        /// New state.
        on: bool,
        /// Total pump-on time since boot, ms (the paper's energy figure).
        pump_on_total_ms: u32,
    },
}

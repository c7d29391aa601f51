//! The transmit side: every device message is numbered (`seq`) as it is framed and queued as
//! bytes in a fixed ring the board drains at its own pace.
//!
//! Answers (hello replies, acks, nacks, pongs) always go out; events and telemetry only
//! while a session is open (after an accepted hello). An answer or event that does not fit
//! is dropped and counted (`tx_dropped`); its `seq` is used anyway, so the host sees the gap.
//!
//! **Order within a tick**: events as they happen, then the tick's telemetry frame, then the
//! answers to the requests handled in the tick, in request order. An answer is *held*
//! ([`Outbox::answer`], at most [`MAX_HELD_ANSWERS`], compactly as an [`Answer`]) and framed
//! at [`Outbox::end_tick`], after the telemetry frame, so the frame showing what a command
//! did is not queued behind the command's ack on the wire; its `seq` is taken when it is
//! framed, so `seq` counts up in wire order. Room for the held answers is reserved: events
//! and telemetry are queued only if the held answers still fit behind them (each counted at
//! its longest frame, [`Answer::max_frame_len`]), so holding never loses an answer. An
//! answer that cannot be held (the hold is full, or the ring too full to reserve its room)
//! is framed at once, after the answers held before it: answers
//! keep their request order in every case, and none is lost or sent twice.
//!
//! Telemetry is paced by the link and never dropped: a frame is queued only while less than
//! [`TELEMETRY_BACKLOG`] bytes of earlier ticks' output still wait in the ring (what this
//! tick queued before it does not count: [`Outbox::end_tick`] marks the tick) and the frame
//! leaves [`EVENT_RESERVE`] bytes free, besides the held answers' room, for what follows it.
//! Otherwise it is *deferred* ([`Outbox::telemetry_deferred`]): it takes no `seq` number and
//! nothing is counted as lost; the controller offers a fresh sample on a later tick, so a
//! slow link shows as a lower sample rate, not as a gap.
//!
//! For the pacing to see the link, the board's `transmit` should take only what its UART can
//! send soon (a FIFO's worth, one DMA transfer at a time), leaving the backlog here.
//!
//! **Deferred framing** ([`Outbox::set_deferred_framing`], off by default): framing costs
//! ≈ 0.8 ms a telemetry frame on the ATmega2560 (0.31 ms with `crc-table`), too much for the step, so a
//! board may have the step only *queue* its messages, as values, in a fixed queue of
//! [`QUEUE_LEN`] entries, and frame them one at a time from its main loop between ticks
//! ([`Outbox::frame_pending`]). Every rule above keeps its meaning: a message takes its
//! `seq` when it is queued, in the same order and at the same moment it would have been
//! framed; room is reserved for it at its frame length, so that framing it later never
//! fails, and every room and backlog check counts the ring's bytes plus the queued
//! messages' reserved lengths. The reserved length is exact for events and answers (their
//! `seq` is known when they are queued; [`queued_frame_len`]) and the longest telemetry
//! frame, [`MAX_TELEMETRY_FRAME_LEN`] = 85 bytes, for a telemetry frame (an exact count
//! would walk all its fields; the frame's 35–48 real bytes replace the bound once it is
//! framed). So when the board frames everything queued before the next tick, every
//! decision, and the byte stream, is the one of framing in the step. A message queued while
//! the queue is full, or a telemetry frame queued while the one before it still waits
//! (its value has one slot), first frames the oldest queued messages at once: nothing is
//! lost or reordered.

use kneexo_protocol::frame::{CRC_LEN, Channel, MAX_FRAME_LEN, RING_LEN, RingFrame};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::{
    Actuators, Board as BoardKind, Config, DeviceMessage, DeviceToHost, Event, EventKind,
    FaultFlags, HelloReply, LegTelemetry, LinkCounters, Mode, NackReason, Phase, ResetCause,
    RxErrors, StoredCalibration, Telemetry,
};

use crate::board::MAX_RX_PER_TICK;
use crate::measure::{Readings, WireScaling};
use crate::settings::DEFAULT_CONFIG;
use crate::timing::Mean;
use crate::{CONTROL_RATE_HZ, FIRMWARE_VERSION};

/// Size of the transmit ring, bytes: the protocol's ring length, whose `u8` indices wrap
/// for free, so that a frame is built straight in the ring (`frame::RingFrame`).
pub const TX_BUFFER_LEN: usize = RING_LEN;
/// Bytes kept free for events and answers when telemetry is queued.
pub const EVENT_RESERVE: usize = 96;
/// Telemetry is queued only while less than this much output of earlier ticks waits in
/// the ring, bytes: one two-leg telemetry frame's worth (≤ 48 bytes over a 9.5 h session,
/// `protocol/tests/sizes.rs`).
///
/// Why one frame: a frame held back finds ≥ 48 bytes still waiting, more than the board
/// sends in one 1 ms tick on any link up to 480 kbaud (11.5 bytes at 115 200 baud), and a
/// frame queued adds its own ≥ 35 bytes; so while the stream runs flat out the ring never
/// runs dry between two ticks and the line stays busy back to back. More would only queue
/// older samples: with this bound a sample waits behind less than 48 bytes (4.2 ms at
/// 115 200 baud, 50 ms at 9 600) and the ring holds at most two telemetry frames, which
/// leaves ≥ 256 − 48 − 86 = 122 bytes for events and answers, more than [`EVENT_RESERVE`].
pub const TELEMETRY_BACKLOG: usize = 48;

/// The shortest frame of a request that is answered, bytes: a command without fields
/// (`Arm`, `Disarm`, `EmergencyStop`, `ClearFault`) with a one-byte request id — payload 2,
/// CRC 4, COBS 1, delimiter 1 (checked in the tests).
pub const MIN_ANSWERED_REQUEST_LEN: usize = 8;

/// Most answers one tick holds for after its telemetry frame: as many requests as
/// [`crate::run_tick`] can complete in one tick. It hands the core at most
/// [`MAX_RX_PER_TICK`] = 64 bytes a tick; the first request may need only its last byte (the
/// rest came in the tick before), every further one at least [`MIN_ANSWERED_REQUEST_LEN`]:
/// 1 + ⌊63 / 8⌋ = ⌈64 / 8⌉ = 8. So under the driver loop no answer is ever framed early; only
/// a caller feeding [`crate::Controller::handle_rx`] more bytes at once gets the early answers
/// (in order, none lost). Costs 8 × 7 bytes of RAM on the ATmega2560.
pub const MAX_HELD_ANSWERS: usize = MAX_RX_PER_TICK.div_ceil(MIN_ANSWERED_REQUEST_LEN);

/// Frame length of a payload of at most `payload` bytes (short enough for one COBS block):
/// payload, CRC, one COBS overhead byte, the delimiter.
const fn frame_len(payload: usize) -> usize {
    payload + CRC_LEN + 2
}

/// Postcard's length of an unsigned integer (a varint: 7 bits a byte). Comparisons, not a
/// loop of shifts: a multi-byte shift is a loop of its own on the 8-bit AVR, and every
/// queued event and answer needs two or three of these lengths.
const fn varint_len(value: u32) -> usize {
    if value < 1 << 7 {
        1
    } else if value < 1 << 14 {
        2
    } else if value < 1 << 21 {
        3
    } else if value < 1 << 28 {
        4
    } else {
        5
    }
}

/// Postcard's length of a `u16` varint, in 16-bit comparisons.
const fn varint_len_u16(value: u16) -> usize {
    if value < 1 << 7 {
        1
    } else if value < 1 << 14 {
        2
    } else {
        3
    }
}

/// Postcard's length of an unsigned 64-bit integer: a `u32`'s when the high half is 0 (a
/// time in µs is, for the first 71 minutes after boot), else 5 bytes for the low 35 bits
/// and one for each further 7.
#[inline(always)]
const fn varint_len_u64(value: u64) -> usize {
    if value >> 32 == 0 {
        return varint_len(value as u32);
    }
    let high = (value >> 35) as u32;
    5 + varint_len(high) - (high == 0) as usize
}

/// Longest `seq` (a `u16` varint): it is known only when the answer is framed.
const SEQ: usize = 3;
/// A variant index (or a `bool`, a `u8`).
const TAG: usize = 1;
/// Longest varints of a `u16` (or zigzagged `i16`), `u32` and `u64`.
const U16: usize = 3;
const U32: usize = 5;
const U64: usize = 10;

/// Longest telemetry frame, bytes: every field at its longest varint — `seq`, the message's
/// variant, `time_us`, per leg three `i16` and the phase, the pressure, the actuator byte,
/// mode, armed, the fault word, `worst_step_us`, `mean_step_us`, `overruns`, `rx_frames`,
/// the five receive-error counters and `tx_dropped` (checked in the tests against an
/// encoded frame): 85 bytes, within the protocol's 86.
pub const MAX_TELEMETRY_FRAME_LEN: usize = frame_len(
    SEQ + TAG
        + U64
        + 2 * (3 * U16 + TAG)
        + U32
        + 1
        + TAG
        + TAG
        + U16
        + 2 * U16
        + U32
        + U32
        + 6 * U16,
);

/// Entries of the deferred-framing queue: a tick queues its events, its telemetry frame and
/// its answers (a phase transition: two events, the pump's, the frame; an emergency stop:
/// the fault's, the arm's, both legs' and the pump's events, the frame and the ack), while
/// the frames of the ticks before may still be built a piece at a time. A full queue
/// frames its oldest message in the step (≈ 0.4 ms for a telemetry frame on the
/// ATmega2560), so it holds two such ticks. A power of two: the ring index wraps by a mask
/// (any other length costs a 16-bit division per index on the AVR). Each entry is 16 bytes
/// on the ATmega2560.
pub const QUEUE_LEN: usize = 16;
/// Body bytes the CRC or COBS takes in one [`Outbox::frame_piece`]: ≈ 65 µs on the
/// ATmega2560 (CRC ≈ 2.1 µs a byte with the table, COBS ≈ 1.9 µs; firmware/README.md),
/// about as long as a telemetry frame's longest serialized piece.
pub const SEAL_CHUNK: usize = 32;
/// What a hello reply carries besides its request id: protocol version, schema id,
/// accepted, the three version bytes, board, control rate, reset cause.
const HELLO_FIXED: usize = varint_len(Identity::LOCAL.protocol_version as u32)
    + varint_len(Identity::LOCAL.schema_id)
    + TAG
    + 3
    + TAG
    + varint_len(CONTROL_RATE_HZ as u32)
    + TAG;

/// An answer to a request, as the outbox holds it until it is framed: only what differs
/// between answers (a hello reply's versions, schema and control rate are this firmware's).
/// 7 bytes on the ATmega2560.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// [`DeviceMessage::HelloReply`] with this firmware's identity.
    HelloReply {
        /// Echoed.
        request_id: u16,
        /// Whether the session is open.
        accepted: bool,
        /// This board.
        board: BoardKind,
        /// Why it last started.
        reset_cause: ResetCause,
    },
    /// [`DeviceMessage::Ack`].
    Ack {
        /// Echoed.
        request_id: u16,
    },
    /// [`DeviceMessage::Nack`].
    Nack {
        /// Echoed.
        request_id: u16,
        /// Why.
        reason: NackReason,
    },
    /// [`DeviceMessage::Pong`].
    Pong {
        /// Echoed.
        request_id: u16,
        /// Echoed.
        nonce: u32,
    },
    /// [`DeviceMessage::Calibration`] with the outbox's calibration
    /// ([`Outbox::set_calibration`]).
    Calibration {
        /// Echoed.
        request_id: u16,
        /// The encoded length of that calibration, bytes ([`calibration_len`]).
        len: u8,
    },
    /// [`DeviceMessage::Config`] with the outbox's configuration ([`Outbox::set_config`]).
    Config {
        /// Echoed.
        request_id: u16,
        /// The encoded length of that configuration, bytes ([`config_len`]).
        len: u8,
    },
}

/// Postcard's length of a configuration, bytes (at most 34).
pub const fn config_len(config: &Config) -> usize {
    let t = &config.thresholds;
    varint_len(config.pressure_setpoint_pa)
        + varint_len(config.pressure_hysteresis_pa)
        + varint_len(zigzag(t.seated_angle_mrad))
        + varint_len(zigzag(t.standing_angle_mrad))
        + varint_len(zigzag(t.rise_velocity_mrad_s))
        + varint_len(t.dwell_ms as u32)
        + varint_len(t.air_return_ms as u32)
        + varint_len(t.velocity_filter_ms as u32)
        + varint_len(config.heartbeat_timeout_ms as u32)
        + varint_len(config.telemetry_period_ms as u32)
}

/// Postcard's length of a stored calibration, bytes (at most 16).
pub const fn calibration_len(stored: &StoredCalibration) -> usize {
    TAG + match stored {
        StoredCalibration::Valid(r) => {
            varint_len(r.angle_zero_counts[0] as u32)
                + varint_len(r.angle_zero_counts[1] as u32)
                + varint_len(r.pressure_zero_adc as u32)
                + varint_len(r.force_zero_adc[0] as u32)
                + varint_len(r.force_zero_adc[1] as u32)
        }
        StoredCalibration::Missing | StoredCalibration::Corrupt => 0,
        StoredCalibration::OtherVersion { .. } => 1,
    }
}

/// Postcard's zigzag of an `i16`, as the varint it is sent as.
const fn zigzag(n: i16) -> u32 {
    (((n as i32) << 1) ^ ((n as i32) >> 15)) as u16 as u32
}

impl Answer {
    /// The message sent, a configuration answer with `config`, a calibration answer with
    /// `calibration`.
    pub fn message(self, carried: &Carried) -> DeviceMessage {
        let Carried {
            config,
            calibration,
        } = carried;
        match self {
            Answer::HelloReply {
                request_id,
                accepted,
                board,
                reset_cause,
            } => DeviceMessage::HelloReply(HelloReply {
                request_id,
                protocol_version: Identity::LOCAL.protocol_version,
                schema_id: Identity::LOCAL.schema_id,
                accepted,
                firmware_version: FIRMWARE_VERSION,
                board,
                control_rate_hz: CONTROL_RATE_HZ,
                reset_cause,
            }),
            Answer::Ack { request_id } => DeviceMessage::Ack { request_id },
            Answer::Nack { request_id, reason } => DeviceMessage::Nack { request_id, reason },
            Answer::Pong { request_id, nonce } => DeviceMessage::Pong { request_id, nonce },
            Answer::Config { request_id, .. } => DeviceMessage::Config {
                request_id,
                config: *config,
            },
            Answer::Calibration { request_id, .. } => DeviceMessage::Calibration {
                request_id,
                stored: *calibration,
            },
        }
    }

    /// Longest frame of this answer, whatever its `seq`, bytes: the room reserved for it
    /// while it is held (exact for a `seq` of 16 384 or more, else up to 2 bytes over).
    pub const fn max_frame_len(self) -> usize {
        frame_len(SEQ + self.payload_len_without_seq())
    }

    /// Its frame's length with this `seq`, bytes (exact).
    pub const fn frame_len(self, seq: u16) -> usize {
        frame_len(varint_len(seq as u32) + self.payload_len_without_seq())
    }

    const fn payload_len_without_seq(self) -> usize {
        let (request_id, rest) = match self {
            Answer::HelloReply { request_id, .. } => (request_id, HELLO_FIXED),
            Answer::Ack { request_id } => (request_id, 0),
            Answer::Nack { request_id, .. } => (request_id, TAG),
            Answer::Pong { request_id, nonce } => (request_id, varint_len(nonce)),
            Answer::Config { request_id, len } | Answer::Calibration { request_id, len } => {
                (request_id, len as usize)
            }
        };
        TAG + varint_len(request_id as u32) + rest
    }
}

/// A device message as the outbox queues it: only what differs between messages. A
/// telemetry frame's value waits in the outbox's one telemetry slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queued {
    /// [`DeviceMessage::Event`].
    Event(Event),
    /// An answer.
    Answer(Answer),
    /// [`DeviceMessage::Telemetry`], the value in the slot.
    Telemetry,
}

/// The length reserved for a queued message with this `seq`, bytes: its exact frame length
/// for an event or an answer, [`MAX_TELEMETRY_FRAME_LEN`] for a telemetry frame.
pub fn queued_frame_len(seq: u16, message: &Queued) -> usize {
    match message {
        Queued::Event(event) => event_frame_len(seq, event.time_us, &event.kind),
        Queued::Answer(answer) => answer.frame_len(seq),
        Queued::Telemetry => MAX_TELEMETRY_FRAME_LEN,
    }
}

/// The frame length of the event `kind` at `time_us` with this `seq`.
#[inline(always)]
const fn event_frame_len(seq: u16, time_us: u64, kind: &EventKind) -> usize {
    let kind = match *kind {
        EventKind::PhaseChanged { .. } => 4,
        EventKind::ModeChanged { .. } => 2,
        EventKind::ArmChanged { .. }
        | EventKind::FaultRaised { .. }
        | EventKind::FaultCleared { .. } => 1,
        EventKind::WatchdogExpired { silent_ms } => varint_len(silent_ms),
        EventKind::PumpChanged {
            pump_on_total_ms, ..
        } => TAG + varint_len(pump_on_total_ms),
    };
    frame_len(varint_len_u16(seq) + TAG + varint_len_u64(time_us) + TAG + kind)
}

/// A message waiting to be framed.
#[derive(Debug, Clone, Copy)]
struct Entry {
    seq: u16,
    /// Room reserved in the ring, [`queued_frame_len`].
    reserved: u8,
    message: Queued,
}

/// The transmit ring and the sequence counter.
pub struct Outbox {
    ring: [u8; TX_BUFFER_LEN],
    head: usize,
    len: usize,
    seq: u16,
    open: bool,
    dropped: u32,
    deferred: u32,
    /// Bytes queued since [`Outbox::end_tick`], at the ring's tail.
    this_tick: usize,
    /// An event was offered since [`Outbox::take_event_noted`].
    event_noted: bool,
    /// Answers of this tick, in request order, not yet framed: `held[..held_len]`.
    held: [Answer; MAX_HELD_ANSWERS],
    held_len: usize,
    /// Room reserved for them: the sum of their [`Answer::max_frame_len`]. Invariant:
    /// `len + queued_bytes + held_bytes <= TX_BUFFER_LEN`.
    held_bytes: usize,
    /// Messages are queued as values and framed by [`Outbox::frame_pending`].
    defer: bool,
    /// Messages waiting to be framed, oldest at `queue_head`, `queue_len` of them.
    queue: [Entry; QUEUE_LEN],
    queue_head: usize,
    queue_len: usize,
    /// Room reserved for them: the sum of their `reserved`.
    queued_bytes: usize,
    /// Messages queued since [`Outbox::end_tick`], framed since or not. The queue is first
    /// in, first out, so this tick's messages are its newest and the oldest one queued is of
    /// this tick exactly when at most this many are queued; once one of this tick's is
    /// framed, every message still queued is this tick's as well, so the count needs no
    /// decrement.
    queued_this_tick: usize,
    /// The telemetry frame last queued or framed, its `seq` set as it is framed; a
    /// [`Queued::Telemetry`] in the queue refers to it (`telemetry_queued`).
    telemetry: DeviceToHost,
    telemetry_queued: bool,
    /// The slot holds readings, to be converted to wire units with `wire` as the frame is
    /// begun ([`Outbox::telemetry_readings_with`]).
    readings: bool,
    /// The conversion of such readings: the controller's, the same for its lifetime, kept
    /// from the first frame of readings on (a copy every frame cost the tick ≈ 20 µs on the
    /// ATmega2560).
    wire: Option<WireScaling>,
    /// What a frame of readings keeps beside it.
    kept: Readings,
    /// What configuration and calibration answers carry.
    carried: Carried,
    /// The frame of the oldest queued message while [`Outbox::frame_piece`] builds it.
    building: Option<Building>,
}

/// What the answers that report the device's state carry: their values change rarely, so
/// the outbox holds them once instead of in every held answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Carried {
    /// The configuration a [`Answer::Config`] carries.
    pub config: Config,
    /// The calibration a [`Answer::Calibration`] carries.
    pub calibration: StoredCalibration,
}

/// A frame being built piece by piece at the ring's tail.
#[derive(Clone)]
struct Building {
    frame: RingFrame,
    /// The next piece of the message to serialize.
    piece: u8,
    /// Its pieces (`DeviceToHost::pieces`), known once the first is serialized.
    pieces: u8,
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

impl Outbox {
    /// Empty, session closed.
    pub const fn new() -> Outbox {
        Outbox {
            ring: [0; TX_BUFFER_LEN],
            head: 0,
            len: 0,
            seq: 0,
            open: false,
            dropped: 0,
            deferred: 0,
            this_tick: 0,
            event_noted: false,
            held: [Answer::Ack { request_id: 0 }; MAX_HELD_ANSWERS],
            held_len: 0,
            held_bytes: 0,
            defer: false,
            queue: [Entry {
                seq: 0,
                reserved: 0,
                message: Queued::Telemetry,
            }; QUEUE_LEN],
            queue_head: 0,
            queue_len: 0,
            queued_bytes: 0,
            queued_this_tick: 0,
            telemetry: DeviceToHost {
                seq: 0,
                message: DeviceMessage::Telemetry(Telemetry {
                    time_us: 0,
                    legs: [LegTelemetry {
                        knee_angle_mrad: 0,
                        knee_velocity_mrad_s: 0,
                        cylinder_force_dn: 0,
                        phase: Phase::Safe,
                    }; 2],
                    manifold_pressure_pa: 0,
                    actuators: Actuators::SAFE,
                    mode: Mode::Unassisted,
                    armed: false,
                    faults: FaultFlags::NONE,
                    worst_step_us: 0,
                    mean_step_us: 0,
                    overruns: 0,
                    link: LinkCounters {
                        rx_frames: 0,
                        rx_errors: RxErrors {
                            too_long: 0,
                            cobs: 0,
                            too_short: 0,
                            crc: 0,
                            payload: 0,
                        },
                        tx_dropped: 0,
                    },
                }),
            },
            telemetry_queued: false,
            readings: false,
            wire: None,
            kept: Readings {
                velocities: [0; 2],
                mean: Mean {
                    sum_us: 0,
                    steps: 0,
                },
            },
            carried: Carried {
                config: DEFAULT_CONFIG,
                calibration: StoredCalibration::Missing,
            },
            building: None,
        }
    }

    /// Empty but for the boot delimiter, a lone 0x00 (WIRE.md §2): the first byte a device
    /// sends after any reset, so that a frame the reset cut short ends there instead of
    /// merging with the first frame after it. The controller starts with this outbox.
    pub const fn booted() -> Outbox {
        let mut outbox = Outbox::new();
        // The ring is all zeros: its first byte is the delimiter.
        outbox.len = 1;
        outbox
    }

    /// The configuration that configuration answers carry from now on. A configuration
    /// answer still queued is framed first (with what is queued before it), so an answer
    /// queued earlier carries the configuration of its own tick.
    pub fn set_config(&mut self, config: Config) {
        self.frame_through_last(|a| matches!(a, Answer::Config { .. }));
        self.carried.config = config;
    }

    /// This outbox, its calibration answers carrying `calibration` (for a controller's
    /// construction, before anything is queued).
    pub const fn with_calibration(mut self, calibration: StoredCalibration) -> Outbox {
        self.carried.calibration = calibration;
        self
    }

    /// The calibration that calibration answers carry from now on; a calibration answer
    /// still queued is framed first, as for [`Outbox::set_config`].
    pub fn set_calibration(&mut self, calibration: StoredCalibration) {
        self.frame_through_last(|a| matches!(a, Answer::Calibration { .. }));
        self.carried.calibration = calibration;
    }

    /// Frames the queued messages up to the last queued answer that `carries` (with what is
    /// queued before it), so that it is framed with what it carries now. Only such an
    /// answer needs it: framing everything queued would cost the tick ≈ 0.4 ms a telemetry
    /// frame on the ATmega2560.
    fn frame_through_last(&mut self, carries: impl Fn(&Answer) -> bool) {
        let last = (0..self.queue_len).rev().find(|&i| {
            let entry = &self.queue[(self.queue_head + i) % QUEUE_LEN];
            matches!(&entry.message, Queued::Answer(a) if carries(a))
        });
        if let Some(last) = last {
            for _ in 0..=last {
                self.frame_pending();
            }
        }
    }

    /// Switches deferred framing on or off (see the module notes). Switched off, what is
    /// still queued is framed now.
    pub fn set_deferred_framing(&mut self, on: bool) {
        if !on {
            while self.frame_pending() {}
        }
        self.defer = on;
    }

    /// Frames the oldest queued message into the ring (its room was reserved): the rest of
    /// its pieces at once ([`Outbox::frame_piece`]); returns false when nothing was queued.
    /// Out of line: the step needs it only in rare cases (a full queue, a telemetry frame or
    /// a configuration answer still waiting), and inlined it would weigh on every queued
    /// message's registers.
    #[inline(never)]
    pub fn frame_pending(&mut self) -> bool {
        let queued = self.queue_len;
        if queued == 0 {
            return false;
        }
        while self.queue_len == queued {
            self.frame_piece();
        }
        true
    }

    /// Does one piece of the framing of the oldest queued message, so that a board can
    /// frame in whatever idle time a period leaves (see the module notes): the first call
    /// begins the frame in the ring's free room (a telemetry frame of readings converted to
    /// wire units first, [`Outbox::telemetry_readings_with`]) and serializes the message's
    /// first piece,
    /// the next ones its further pieces (a telemetry frame has six,
    /// `DeviceToHost::append_piece`), then the CRC and COBS, [`SEAL_CHUNK`] bytes a call.
    /// With the last, the frame joins the bytes to send, and every count is as if it had
    /// been framed whole at that moment. Returns false when nothing was queued.
    pub fn frame_piece(&mut self) -> bool {
        if self.queue_len == 0 {
            return false;
        }
        let head = self.queue_head;
        if self.building.is_none() {
            // It is built in the room reserved for it, at its frame's length, so it fits
            // and touches nothing else; were it ever not to, it would be counted as dropped
            // and its `seq` would show the gap. The ring's `u8` indices wrap by themselves.
            if matches!(self.queue[head].message, Queued::Telemetry) {
                self.convert_readings();
            }
            let entry = &self.queue[head];
            let tail = (self.head + self.len) as u8;
            self.telemetry.seq = entry.seq;
            self.building = Some(Building {
                frame: RingFrame::begin(tail, entry.reserved as usize, DeviceToHost::LINK_BYTE),
                piece: 0,
                pieces: 0,
            });
        }
        // In place, the fields borrowed apart: on the ATmega2560 every copy of the entry or
        // of the frame being built costs the piece µs.
        let Outbox {
            ring,
            queue,
            telemetry,
            carried,
            building,
            ..
        } = self;
        let Some(b) = building.as_mut() else {
            return true;
        };
        let entry = &queue[head];
        let done = if b.piece == 0 || b.piece < b.pieces {
            // A telemetry frame is serialized from its slot, by reference; the others are
            // made from their entry for each of their pieces.
            let other;
            let message = match entry.message {
                Queued::Event(event) => {
                    other = DeviceToHost {
                        seq: entry.seq,
                        message: DeviceMessage::Event(event),
                    };
                    &other
                }
                Queued::Answer(answer) => {
                    other = DeviceToHost {
                        seq: entry.seq,
                        message: answer.message(carried),
                    };
                    &other
                }
                Queued::Telemetry => &*telemetry,
            };
            b.pieces = message.pieces();
            let appended = message.append_piece(b.piece, &mut b.frame, ring);
            b.piece += 1;
            appended.map(|()| None)
        } else {
            b.frame.seal(ring, SEAL_CHUNK)
        };
        match done {
            Ok(None) => {}
            Ok(Some(n)) => self.framed(Some(n)),
            Err(_) => self.framed(None),
        }
        true
    }

    /// The oldest queued message's frame is complete, `n` bytes long, or it was dropped
    /// (`None`): it leaves the queue, and its bytes join the ring.
    fn framed(&mut self, n: Option<usize>) {
        self.building = None;
        let entry = &self.queue[self.queue_head];
        let reserved = entry.reserved as usize;
        self.telemetry_queued &= !matches!(entry.message, Queued::Telemetry);
        let of_this_tick = self.queue_len <= self.queued_this_tick;
        self.queue_head = (self.queue_head + 1) % QUEUE_LEN;
        self.queue_len -= 1;
        self.queued_bytes -= reserved;
        let n = match n {
            Some(n) => {
                self.len += n;
                n
            }
            None => {
                self.dropped = self.dropped.saturating_add(1);
                0
            }
        };
        if of_this_tick {
            // Still this tick's bytes, now at their framed length. (`queued_this_tick` stays:
            // every message still queued is this tick's too, see its note.)
            self.this_tick = self.this_tick - reserved + n;
        }
    }

    /// Messages queued and not yet framed (deferred framing).
    pub fn queued(&self) -> usize {
        self.queue_len
    }

    /// Whether the next [`Outbox::frame_piece`] begins a telemetry frame of readings, and
    /// so converts them to wire units first ([`WireScaling::convert`]): the longest piece,
    /// which a board may schedule on a time model of its own.
    pub fn next_piece_converts(&self) -> bool {
        // Readings wait only in a queued telemetry frame not yet begun (its first piece or
        // its framing whole converts them; one not queued leaves none), so the queue is
        // not empty.
        self.readings
            && self.building.is_none()
            && matches!(self.queue[self.queue_head].message, Queued::Telemetry)
    }

    /// Opens or closes the stream of events and telemetry.
    pub fn set_open(&mut self, open: bool) {
        self.open = open;
    }

    /// Whether events and telemetry are sent.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Answers a request: holds the answer for [`Outbox::end_tick`], which frames it after
    /// the tick's telemetry frame, with its room in the ring reserved. If it cannot be held
    /// ([`MAX_HELD_ANSWERS`] held already, or the ring has no room left to reserve), the held
    /// answers and then this one are framed now, this one dropped and counted if it does
    /// not fit.
    pub fn answer(&mut self, answer: Answer) {
        let room = answer.max_frame_len();
        if self.held_len < MAX_HELD_ANSWERS && self.used() + self.held_bytes + room <= TX_BUFFER_LEN
        {
            self.held[self.held_len] = answer;
            self.held_len += 1;
            self.held_bytes += room;
        } else {
            self.frame_held_answers();
            self.push_or_drop(Queued::Answer(answer));
        }
    }

    /// Answers held for the end of the tick.
    pub fn held_answers(&self) -> usize {
        self.held_len
    }

    /// Queues an event, if a session is open, and notes it (also when it is dropped). It is
    /// dropped if it does not fit with the held answers' room to spare.
    #[inline(always)]
    pub fn event(&mut self, now_us: u64, kind: EventKind) {
        if !self.open {
            return;
        }
        self.event_noted = true;
        let event = || {
            Queued::Event(Event {
                time_us: now_us,
                kind,
            })
        };
        let queued = if self.defer {
            // Its length from the values at hand and the entry written in place: on the
            // ATmega2560 building the message first and copying it in cost ≈ 5 µs an event.
            let n = event_frame_len(self.seq, now_us, &kind);
            self.queue_with(n, false, self.held_bytes, event)
        } else {
            self.push(event(), self.held_bytes)
        };
        if !queued {
            self.note_drop();
        }
    }

    /// Whether a telemetry frame would be queued now: a session is open, less than
    /// [`TELEMETRY_BACKLOG`] bytes of earlier ticks wait and the largest frame fits with the
    /// held answers' room and [`EVENT_RESERVE`] to spare. Checked before the frame is built
    /// (framing costs ≈ 0.3–0.8 ms on the AVR).
    pub fn telemetry_ready(&self) -> bool {
        self.open
            && self.backlog() < TELEMETRY_BACKLOG
            && self.used() + self.held_bytes + MAX_FRAME_LEN + EVENT_RESERVE <= TX_BUFFER_LEN
    }

    /// Bytes queued before this tick that still wait (the ring is drained from its head,
    /// so this tick's bytes are the last to go), a message not yet framed at its reserved
    /// length.
    pub fn backlog(&self) -> usize {
        self.used().saturating_sub(self.this_tick)
    }

    /// Bytes in the ring and reserved for queued messages.
    fn used(&self) -> usize {
        self.len + self.queued_bytes
    }

    /// Ends a control tick: frames the held answers (after everything else the tick queued,
    /// its telemetry frame included; they fit, their room was reserved), and what is queued
    /// now is earlier output to the next tick.
    pub fn end_tick(&mut self) {
        if self.held_len > 0 {
            self.frame_held_answers();
        }
        self.this_tick = 0;
        self.queued_this_tick = 0;
    }

    /// Queues a telemetry frame if a session is open and [`Outbox::telemetry_ready`];
    /// returns whether it was queued. A frame not queued in an open session is deferred:
    /// counted in [`Outbox::telemetry_deferred`], without a `seq` number or a drop.
    pub fn telemetry(&mut self, telemetry: Telemetry) -> bool {
        self.telemetry_with(|slot| *slot = telemetry)
    }

    /// [`Outbox::telemetry`] with the frame's value written by `fill` straight into the
    /// outbox's telemetry slot, and only if it is queued: on the ATmega2560 this spares the
    /// step the copies of a 49-byte value (≈ 70 µs, `avr-probe`).
    pub fn telemetry_with(&mut self, fill: impl FnOnce(&mut Telemetry)) -> bool {
        self.queue_telemetry(false, |t, _| fill(t))
    }

    /// [`Outbox::telemetry_with`] with `fill` writing readings instead of wire units (the
    /// convention of [`WireScaling::convert`]): the frame's value is converted with `wire`
    /// when its framing begins, between ticks under deferred framing.
    /// `wire` must be the same on every call (the controller's scaling, fixed by its
    /// calibration); it is copied once.
    pub fn telemetry_readings_with(
        &mut self,
        wire: &WireScaling,
        fill: impl FnOnce(&mut Telemetry, &mut Readings),
    ) -> bool {
        match &self.wire {
            None => self.wire = Some(*wire),
            Some(kept) => debug_assert_eq!(kept, wire, "one scaling for the outbox's lifetime"),
        }
        self.queue_telemetry(true, fill)
    }

    fn queue_telemetry(
        &mut self,
        readings: bool,
        fill: impl FnOnce(&mut Telemetry, &mut Readings),
    ) -> bool {
        if !self.open {
            return false;
        }
        let queued = self.backlog() < TELEMETRY_BACKLOG && {
            // Its slot is free unless a telemetry frame still waits (only when one was
            // queued earlier in this tick: one of an earlier tick holds the backlog).
            while self.telemetry_queued {
                self.frame_pending();
            }
            // The slot only ever holds a telemetry frame.
            let DeviceMessage::Telemetry(slot) = &mut self.telemetry.message else {
                return false;
            };
            fill(slot, &mut self.kept);
            // Set before the push, which frames a frame at once without deferred framing
            // and converts it there; a frame that did not fit leaves no readings waiting.
            self.readings = readings;
            let pushed = self.push(Queued::Telemetry, self.held_bytes + EVENT_RESERVE);
            if !pushed {
                self.readings = false;
            }
            pushed
        };
        if !queued {
            self.defer_telemetry();
        }
        queued
    }

    /// Whether an event was offered in an open session since the last call; the controller
    /// sends telemetry after every event, since every change of state it shows comes with
    /// one.
    pub fn take_event_noted(&mut self) -> bool {
        core::mem::take(&mut self.event_noted)
    }

    /// Counts a telemetry frame that was due but not queued for want of room.
    pub fn defer_telemetry(&mut self) {
        self.deferred = self.deferred.saturating_add(1);
    }

    /// Messages dropped for lack of room (or too long to frame).
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// Ticks on which a due telemetry frame waited for the link (not sent, nothing lost).
    pub fn telemetry_deferred(&self) -> u32 {
        self.deferred
    }

    /// Bytes waiting in the ring (all of them, also past the wrap).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The next bytes to send: a contiguous run from the ring's head (the rest follows once
    /// these are consumed).
    pub fn pending(&self) -> &[u8] {
        let end = (self.head + self.len).min(TX_BUFFER_LEN);
        &self.ring[self.head..end]
    }

    /// Marks `n` bytes of [`Outbox::pending`] as sent.
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.head = (self.head + n) % TX_BUFFER_LEN;
        self.len -= n;
        // Back to the start when empty, unless a frame is being built at the tail.
        if self.len == 0 && self.building.is_none() {
            self.head = 0;
        }
    }

    /// Frames the held answers, in order. Each fits: their room was kept free. Out of line,
    /// so that the quiet step's `end_tick` stays a test and a store (inlined, this cost
    /// every step ≈ 8 µs on the ATmega2560).
    #[inline(never)]
    fn frame_held_answers(&mut self) {
        let held = core::mem::take(&mut self.held_len);
        self.held_bytes = 0;
        for i in 0..held {
            self.push_or_drop(Queued::Answer(self.held[i]));
        }
    }

    /// Queues an answer or event if it fits with the held answers' room to spare; one that
    /// does not fit uses its `seq` and is counted.
    #[inline(always)]
    fn push_or_drop(&mut self, message: Queued) {
        if !self.push(message, self.held_bytes) {
            self.note_drop();
        }
    }

    /// A message that did not fit: its `seq` is used and it is counted.
    fn note_drop(&mut self) {
        self.seq = self.seq.wrapping_add(1);
        self.dropped = self.dropped.saturating_add(1);
    }

    /// Frames `message` with the next `seq` into the ring, or queues it for
    /// [`Outbox::frame_pending`] under deferred framing, if it fits with `reserve` bytes to
    /// spare; the `seq` is used only then.
    #[inline(always)]
    fn push(&mut self, message: Queued, reserve: usize) -> bool {
        if self.defer {
            let n = queued_frame_len(self.seq, &message);
            return self.queue_with(n, matches!(message, Queued::Telemetry), reserve, || message);
        }
        let seq = self.seq;
        match self.write(seq, &message, reserve) {
            Some(n) => {
                self.seq = seq.wrapping_add(1);
                self.this_tick += n;
                true
            }
            None => false,
        }
    }

    /// Queues the message `make` gives, with the next `seq` and `n` bytes reserved (its
    /// [`queued_frame_len`]; `telemetry`: it is the telemetry slot's), if it fits with
    /// `reserve` bytes to spare; the `seq` is used only then. The message is made straight
    /// into its entry, after a full queue has framed its oldest.
    #[inline(always)]
    fn queue_with(
        &mut self,
        n: usize,
        telemetry: bool,
        reserve: usize,
        make: impl FnOnce() -> Queued,
    ) -> bool {
        if self.used() + n + reserve > TX_BUFFER_LEN {
            return false;
        }
        if self.queue_len == QUEUE_LEN {
            self.frame_pending();
        }
        let seq = self.seq;
        let entry = &mut self.queue[(self.queue_head + self.queue_len) % QUEUE_LEN];
        entry.seq = seq;
        entry.reserved = n as u8;
        entry.message = make();
        self.queue_len += 1;
        self.queued_this_tick += 1;
        self.queued_bytes += n;
        self.telemetry_queued |= telemetry;
        self.seq = seq.wrapping_add(1);
        self.this_tick += n;
        true
    }

    /// Frames `message` with `seq` into the ring if it fits with `reserve` bytes to spare
    /// besides the reserved room; returns its length.
    /// Out of line, for the same reason as [`Outbox::frame_pending`].
    #[inline(never)]
    fn write(&mut self, seq: u16, message: &Queued, reserve: usize) -> Option<usize> {
        let (tail, room) = self.room(reserve)?;
        if matches!(message, Queued::Telemetry) {
            self.convert_readings();
        }
        let n = frame_into(
            &mut self.ring,
            tail,
            room,
            seq,
            message,
            &mut self.telemetry,
            &self.carried,
        )?;
        self.len += n;
        Some(n)
    }

    /// Converts the telemetry slot's readings to wire units, if it holds readings.
    fn convert_readings(&mut self) {
        if core::mem::take(&mut self.readings)
            && let (Some(wire), DeviceMessage::Telemetry(t)) =
                (&self.wire, &mut self.telemetry.message)
        {
            wire.convert(t, &self.kept);
        }
    }

    /// Where the next frame starts in the ring and how long it may be with `reserve` bytes
    /// to spare besides the reserved room; `None` when nothing is left.
    fn room(&self, reserve: usize) -> Option<(u8, usize)> {
        let room = TX_BUFFER_LEN.checked_sub(self.used() + reserve)?;
        Some(((self.head + self.len) as u8, room))
    }
}

/// Frames `message` with `seq` into the ring from `tail` on, if it takes at most `room`
/// bytes; returns its length. The frame is built straight in the ring's free room, all its
/// pieces at once (`frame::RingFrame`, as [`Outbox::frame_piece`] builds it a piece at a
/// time: one serializer for both), so it costs no buffer and no copy; a telemetry frame is
/// serialized from its slot, by reference.
fn frame_into(
    ring: &mut [u8; TX_BUFFER_LEN],
    tail: u8,
    room: usize,
    seq: u16,
    message: &Queued,
    telemetry: &mut DeviceToHost,
    carried: &Carried,
) -> Option<usize> {
    let other;
    let message = match *message {
        Queued::Event(event) => {
            other = DeviceToHost {
                seq,
                message: DeviceMessage::Event(event),
            };
            &other
        }
        Queued::Answer(answer) => {
            other = DeviceToHost {
                seq,
                message: answer.message(carried),
            };
            &other
        }
        Queued::Telemetry => {
            telemetry.seq = seq;
            &*telemetry
        }
    };
    let mut frame = RingFrame::begin(tail, room, DeviceToHost::LINK_BYTE);
    for k in 0..message.pieces() {
        message.append_piece(k, &mut frame, ring).ok()?;
    }
    loop {
        if let Some(n) = frame.seal(ring, RING_LEN).ok()? {
            return Some(n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A LEB128 varint's length, 7 bits a byte, the way postcard writes them.
    fn groups_of_seven(mut value: u64) -> usize {
        let mut n = 1;
        while value >= 0x80 {
            value >>= 7;
            n += 1;
        }
        n
    }

    #[test]
    fn varint_lengths_at_every_boundary() {
        let mut values: Vec<u64> = vec![0, u64::MAX];
        for bits in 1..64 {
            values.extend([(1u64 << bits) - 1, 1u64 << bits, (1u64 << bits) + 1]);
        }
        for value in values {
            assert_eq!(varint_len_u64(value), groups_of_seven(value), "{value}");
            if let Ok(small) = u32::try_from(value) {
                assert_eq!(varint_len(small), groups_of_seven(value), "{small}");
            }
            if let Ok(small) = u16::try_from(value) {
                assert_eq!(varint_len_u16(small), groups_of_seven(value), "{small}");
            }
        }
    }
    use kneexo_protocol::decoder::{Decoder, Feed};
    use kneexo_protocol::frame;

    fn drain(outbox: &mut Outbox) -> Vec<DeviceToHost> {
        let mut decoder = Decoder::<DeviceToHost>::new();
        let mut got = Vec::new();
        loop {
            let chunk = outbox.pending().to_vec();
            if chunk.is_empty() {
                return got;
            }
            let mut input = &chunk[..];
            while let Feed::Message { message, rest } = decoder.feed(input) {
                got.push(message);
                input = rest;
            }
            outbox.consume(chunk.len());
        }
    }

    #[test]
    fn frames_survive_the_ring_wrapping_and_seq_counts_up() {
        let mut outbox = Outbox::new();
        let mut next = 0u16;
        for round in 0..40u16 {
            outbox.answer(Answer::Ack { request_id: round });
            outbox.answer(Answer::Pong {
                request_id: round,
                nonce: 0xdead_beef,
            });
            outbox.end_tick();
            for m in drain(&mut outbox) {
                assert_eq!(m.seq, next);
                next += 1;
            }
        }
        assert_eq!(next, 80);
        assert_eq!(outbox.dropped(), 0);
    }

    #[test]
    fn a_full_ring_drops_and_leaves_a_gap_in_seq() {
        let mut outbox = Outbox::new();
        for id in 0..100 {
            outbox.answer(Answer::Ack { request_id: id });
        }
        assert!(outbox.dropped() > 0);
        outbox.end_tick();
        let got = drain(&mut outbox);
        assert_eq!(got.len() as u32 + outbox.dropped(), 100);
        assert!(got.windows(2).all(|w| w[1].seq > w[0].seq));
        outbox.answer(Answer::Ack { request_id: 0 });
        outbox.end_tick();
        assert_eq!(drain(&mut outbox)[0].seq, 100);
    }

    fn telemetry(time_us: u64) -> Telemetry {
        let leg = kneexo_protocol::LegTelemetry {
            knee_angle_mrad: 1_745,
            knee_velocity_mrad_s: 0,
            cylinder_force_dn: 0,
            phase: kneexo_protocol::Phase::Safe,
        };
        Telemetry {
            time_us,
            legs: [leg, leg],
            manifold_pressure_pa: 101_325,
            actuators: kneexo_protocol::Actuators::SAFE,
            mode: kneexo_protocol::Mode::Unassisted,
            armed: false,
            faults: kneexo_protocol::FaultFlags::NONE,
            worst_step_us: 0,
            mean_step_us: 0,
            overruns: 0,
            link: kneexo_protocol::LinkCounters::default(),
        }
    }

    #[test]
    fn telemetry_waits_for_the_backlog_and_a_deferred_frame_takes_no_seq() {
        let mut outbox = Outbox::new();
        assert!(!outbox.telemetry(telemetry(0)), "no session");
        assert_eq!(outbox.telemetry_deferred(), 0, "closed: nothing is due");
        outbox.set_open(true);
        assert!(outbox.telemetry_ready());
        // What the same tick queued before does not hold telemetry back.
        for _ in 0..3 {
            outbox.event(0, EventKind::ArmChanged { armed: false });
        }
        assert!(outbox.telemetry(telemetry(1)));
        let first = outbox.len();
        assert!(first >= TELEMETRY_BACKLOG, "{first}");
        drain(&mut outbox);
        assert!(outbox.telemetry(telemetry(1)));
        outbox.end_tick();
        assert!((30..TELEMETRY_BACKLOG).contains(&outbox.backlog()));
        // Below the backlog bound the next tick's frame goes in behind the first.
        assert!(outbox.telemetry(telemetry(2)));
        outbox.end_tick();
        assert!(outbox.backlog() >= TELEMETRY_BACKLOG);
        // Now it waits, however often it is offered, and nothing is lost.
        for t in 3..10 {
            assert!(!outbox.telemetry_ready());
            assert!(!outbox.telemetry(telemetry(t)));
            outbox.end_tick();
        }
        assert_eq!((outbox.telemetry_deferred(), outbox.dropped()), (7, 0));
        // Answers still go in.
        outbox.answer(Answer::Ack { request_id: 7 });
        outbox.end_tick();
        let got = drain(&mut outbox);
        assert_eq!(got.iter().map(|m| m.seq).collect::<Vec<_>>(), [4, 5, 6]);
        outbox.end_tick();
        assert!(outbox.telemetry(telemetry(10)));
        assert_eq!(drain(&mut outbox)[0].seq, 7, "no gap after deferred frames");
    }

    #[test]
    fn events_wait_for_an_open_session() {
        let mut outbox = Outbox::new();
        outbox.event(1, EventKind::ArmChanged { armed: false });
        assert!(outbox.pending().is_empty());
        outbox.set_open(true);
        outbox.event(1, EventKind::ArmChanged { armed: false });
        assert!(!outbox.pending().is_empty());
    }

    fn kinds(got: &[DeviceToHost]) -> Vec<char> {
        got.iter()
            .map(|m| match m.message {
                DeviceMessage::Telemetry(_) => 'T',
                DeviceMessage::Event(_) => 'E',
                DeviceMessage::Ack { .. } => 'A',
                DeviceMessage::Pong { .. } => 'P',
                DeviceMessage::Nack { .. } => 'N',
                DeviceMessage::HelloReply(_) => 'H',
                DeviceMessage::Config { .. } => 'C',
                DeviceMessage::Calibration { .. } => 'K',
            })
            .collect()
    }

    fn gapless(got: &[DeviceToHost]) -> bool {
        got.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1))
    }

    #[test]
    fn held_answers_follow_the_tick_s_telemetry_and_are_numbered_in_wire_order() {
        let mut outbox = Outbox::new();
        outbox.set_open(true);
        outbox.answer(Answer::Pong {
            request_id: 1,
            nonce: 9,
        });
        outbox.event(0, EventKind::ArmChanged { armed: true });
        outbox.answer(Answer::Ack { request_id: 2 });
        assert_eq!(outbox.held_answers(), 2);
        assert!(outbox.telemetry(telemetry(0)));
        outbox.answer(Answer::Nack {
            request_id: 3,
            reason: NackReason::NotArmed,
        });
        outbox.end_tick();
        assert_eq!(outbox.held_answers(), 0);
        let got = drain(&mut outbox);
        assert_eq!(kinds(&got), ['E', 'T', 'P', 'A', 'N']);
        assert!(gapless(&got) && got[0].seq == 0);
        // A tick without telemetry: the answers at its end, all the same.
        outbox.answer(Answer::Ack { request_id: 4 });
        outbox.end_tick();
        assert_eq!(drain(&mut outbox)[0].seq, 5);
    }

    #[test]
    fn answers_beyond_the_hold_are_framed_at_once_in_order_and_none_is_lost() {
        let mut outbox = Outbox::new();
        outbox.set_open(true);
        let n = MAX_HELD_ANSWERS as u16 + 3;
        for request_id in 0..n {
            outbox.answer(Answer::Ack { request_id });
        }
        // The hold filled up: the next answer framed it and itself; two are held again.
        assert_eq!(outbox.held_answers(), 2);
        assert!(outbox.telemetry(telemetry(0)));
        outbox.end_tick();
        let got = drain(&mut outbox);
        let mut expected = vec!['A'; MAX_HELD_ANSWERS + 1];
        expected.extend(['T', 'A', 'A']);
        assert_eq!(kinds(&got), expected);
        let ids: Vec<u16> = got
            .iter()
            .filter_map(|m| match m.message {
                DeviceMessage::Ack { request_id } => Some(request_id),
                _ => None,
            })
            .collect();
        assert_eq!(
            ids,
            (0..n).collect::<Vec<_>>(),
            "each once, in request order"
        );
        assert!(gapless(&got));
        assert_eq!(outbox.dropped(), 0);
    }

    #[test]
    fn events_and_telemetry_never_take_the_room_of_held_answers() {
        let mut outbox = Outbox::new();
        outbox.set_open(true);
        for request_id in 0..MAX_HELD_ANSWERS as u16 {
            outbox.answer(Answer::Pong {
                request_id,
                nonce: u32::MAX,
            });
        }
        let mut events = 0;
        while outbox.dropped() == 0 {
            outbox.event(u64::MAX, EventKind::ArmChanged { armed: true });
            events += 1;
        }
        assert!(!outbox.telemetry_ready());
        assert!(!outbox.telemetry(telemetry(0)));
        outbox.end_tick();
        let got = drain(&mut outbox);
        assert_eq!(got.len(), events - 1 + MAX_HELD_ANSWERS);
        assert!(kinds(&got).ends_with(&['P'; MAX_HELD_ANSWERS]));
        assert_eq!(outbox.dropped(), 1, "only the event that did not fit");
    }

    #[test]
    fn an_answer_the_ring_has_no_room_to_reserve_for_is_framed_at_once() {
        let mut outbox = Outbox::new();
        outbox.set_open(true);
        let ack = Answer::Ack { request_id: 1 };
        let mut seq = 0u16;
        while outbox.len() + ack.max_frame_len() <= TX_BUFFER_LEN {
            outbox.event(0, EventKind::ArmChanged { armed: true });
            seq += 1;
        }
        let before = outbox.len();
        outbox.answer(ack);
        assert_eq!(outbox.held_answers(), 0);
        // Framed now, at its real length with the next seq: queued if that fits the ring
        // (its longest frame did not), dropped and counted if not.
        let mut wire = [0u8; MAX_FRAME_LEN];
        let real = frame::encode(
            &DeviceToHost {
                seq,
                message: DeviceMessage::Ack { request_id: 1 },
            },
            &mut wire,
        )
        .unwrap();
        if before + real <= TX_BUFFER_LEN {
            assert_eq!((outbox.len(), outbox.dropped()), (before + real, 0));
        } else {
            assert_eq!((outbox.len(), outbox.dropped()), (before, 1));
        }
    }

    #[test]
    fn max_frame_len_is_the_frame_length_at_the_longest_seq() {
        let check_with = |answer: Answer, config: Config, calibration: StoredCalibration| {
            for (seq, slack) in [(u16::MAX, 0), (16_384, 0), (16_383, 1), (127, 2), (0, 2)] {
                let mut bytes = [0u8; MAX_FRAME_LEN];
                let message = answer.message(&Carried {
                    config,
                    calibration,
                });
                let n = frame::encode(&DeviceToHost { seq, message }, &mut bytes).unwrap();
                assert_eq!(n + slack, answer.max_frame_len(), "{answer:?} at seq {seq}");
                assert_eq!(n, answer.frame_len(seq), "{answer:?} at seq {seq}");
            }
        };
        let check =
            |answer: Answer, config: Config| check_with(answer, config, StoredCalibration::Missing);
        for request_id in [0, 127, 128, 16_383, 16_384, u16::MAX] {
            let d = DEFAULT_CONFIG;
            let record = |angle: u16, adc: u16| kneexo_protocol::CalibrationRecord {
                angle_zero_counts: [angle, 4095 - angle],
                pressure_zero_adc: adc,
                force_zero_adc: [adc, 1023 - adc],
            };
            for stored in [
                StoredCalibration::Missing,
                StoredCalibration::Corrupt,
                StoredCalibration::OtherVersion { version: 255 },
                StoredCalibration::Valid(record(0, 0)),
                StoredCalibration::Valid(record(127, 128)),
                StoredCalibration::Valid(record(4095, 1023)),
            ] {
                let len = calibration_len(&stored) as u8;
                check_with(Answer::Calibration { request_id, len }, d, stored);
            }
            check(Answer::Ack { request_id }, d);
            for reason in [NackReason::NotConnected, NackReason::FaultPersists] {
                check(Answer::Nack { request_id, reason }, d);
            }
            for nonce in [0, 127, 128, 1 << 21, 1 << 28, u32::MAX] {
                check(Answer::Pong { request_id, nonce }, d);
            }
            let mut longest = DEFAULT_CONFIG;
            longest.pressure_setpoint_pa = u32::MAX;
            longest.pressure_hysteresis_pa = 1 << 28;
            longest.thresholds.seated_angle_mrad = i16::MIN;
            longest.thresholds.standing_angle_mrad = i16::MAX;
            longest.thresholds.rise_velocity_mrad_s = -64;
            longest.thresholds.dwell_ms = u16::MAX;
            longest.heartbeat_timeout_ms = 127;
            longest.telemetry_period_ms = 0;
            for config in [DEFAULT_CONFIG, longest] {
                let len = config_len(&config) as u8;
                check(Answer::Config { request_id, len }, config);
            }
            for board in [BoardKind::Mega2560, BoardKind::HostSimulator] {
                for accepted in [false, true] {
                    for reset_cause in [ResetCause::PowerOn, ResetCause::Unknown] {
                        check(
                            Answer::HelloReply {
                                request_id,
                                accepted,
                                board,
                                reset_cause,
                            },
                            d,
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn config_len_is_the_encoded_length_whatever_the_thresholds() {
        let values = [
            i16::MIN,
            -8_193,
            -8_192,
            -65,
            -64,
            -1,
            0,
            1,
            63,
            64,
            8_191,
            8_192,
            i16::MAX,
        ];
        for n in values {
            for field in 0..3 {
                let mut config = DEFAULT_CONFIG;
                let t = &mut config.thresholds;
                *[
                    &mut t.seated_angle_mrad,
                    &mut t.standing_angle_mrad,
                    &mut t.rise_velocity_mrad_s,
                ][field] = n;
                let answer = Answer::Config {
                    request_id: 1,
                    len: config_len(&config) as u8,
                };
                assert_eq!(
                    answer.frame_len(0),
                    encoded_len(
                        0,
                        answer.message(&Carried {
                            config,
                            calibration: StoredCalibration::Missing,
                        })
                    ),
                    "{n} in threshold {field}"
                );
            }
        }
    }

    fn encoded_len(seq: u16, message: DeviceMessage) -> usize {
        let mut bytes = [0u8; MAX_FRAME_LEN];
        frame::encode(&DeviceToHost { seq, message }, &mut bytes).unwrap()
    }

    #[test]
    fn an_event_is_reserved_at_its_exact_frame_length() {
        use kneexo_protocol::{Cause, Fault, Leg};
        let mut kinds = vec![
            EventKind::PhaseChanged {
                leg: Leg::Right,
                from: Phase::AirReturn,
                to: Phase::Holding,
                cause: Cause::AirReturned,
            },
            EventKind::ModeChanged {
                from: Mode::Assisted,
                to: Mode::Bench,
            },
            EventKind::ArmChanged { armed: true },
            EventKind::FaultRaised {
                fault: Fault::HeartbeatLost,
            },
            EventKind::FaultCleared {
                fault: Fault::EmergencyStop,
            },
        ];
        for value in [0, 127, 128, 16_383, 16_384, 1 << 21, 1 << 28, u32::MAX] {
            kinds.push(EventKind::WatchdogExpired { silent_ms: value });
            kinds.push(EventKind::PumpChanged {
                on: true,
                pump_on_total_ms: value,
            });
        }
        for kind in kinds {
            for time_us in [0, 127, 128, 1 << 35, u64::MAX] {
                for seq in [0, 127, 128, 16_384, u16::MAX] {
                    let event = Event { time_us, kind };
                    assert_eq!(
                        queued_frame_len(seq, &Queued::Event(event)),
                        encoded_len(seq, DeviceMessage::Event(event)),
                        "{event:?} at seq {seq}"
                    );
                }
            }
        }
    }

    #[test]
    fn max_telemetry_frame_len_is_the_longest_telemetry_frame() {
        let mut longest = telemetry(u64::MAX);
        let leg = LegTelemetry {
            knee_angle_mrad: i16::MIN,
            knee_velocity_mrad_s: i16::MAX,
            cylinder_force_dn: i16::MIN,
            phase: Phase::Damper,
        };
        longest.legs = [leg, leg];
        longest.manifold_pressure_pa = u32::MAX;
        longest.actuators = Actuators::from_bits(Actuators::VALID_BITS).unwrap();
        longest.faults = FaultFlags(u16::MAX);
        longest.worst_step_us = u16::MAX;
        longest.mean_step_us = u16::MAX;
        longest.overruns = u32::MAX;
        longest.link = LinkCounters {
            rx_frames: u32::MAX,
            rx_errors: RxErrors {
                too_long: u16::MAX,
                cobs: u16::MAX,
                too_short: u16::MAX,
                crc: u16::MAX,
                payload: u16::MAX,
            },
            tx_dropped: u16::MAX,
        };
        let n = encoded_len(u16::MAX, DeviceMessage::Telemetry(longest));
        assert_eq!(n, MAX_TELEMETRY_FRAME_LEN);
        assert!(
            n <= MAX_FRAME_LEN,
            "the longest telemetry frame is a valid frame"
        );
        assert!(
            n >= TELEMETRY_BACKLOG,
            "one waiting frame holds the next back"
        );
    }

    /// The same calls on two outboxes, one framing at once and one deferred and framed
    /// before every `end_tick`'s successor.
    fn deferred_and_not() -> [Outbox; 2] {
        let mut deferred = Outbox::new();
        deferred.set_deferred_framing(true);
        [Outbox::new(), deferred]
    }

    fn all_bytes(outbox: &mut Outbox) -> Vec<u8> {
        let mut bytes = Vec::new();
        loop {
            let chunk = outbox.pending().to_vec();
            if chunk.is_empty() {
                return bytes;
            }
            bytes.extend_from_slice(&chunk);
            outbox.consume(chunk.len());
        }
    }

    #[test]
    fn deferred_framing_queues_without_framing_and_frames_the_same_bytes() {
        let mut outboxes = deferred_and_not();
        let mut wires = [Vec::new(), Vec::new()];
        for (outbox, wire) in outboxes.iter_mut().zip(&mut wires) {
            outbox.set_open(true);
            for tick in 0..30u16 {
                outbox.answer(Answer::Pong {
                    request_id: tick,
                    nonce: 1 << tick,
                });
                outbox.event(tick as u64, EventKind::ArmChanged { armed: true });
                outbox.telemetry(telemetry(tick as u64));
                outbox.end_tick();
                if outbox.defer {
                    assert!(outbox.is_empty(), "nothing framed in the tick");
                    assert_eq!(outbox.queued(), 3);
                    let pong = DeviceMessage::Pong {
                        request_id: tick,
                        nonce: 1 << tick,
                    };
                    let event = DeviceMessage::Event(Event {
                        time_us: tick as u64,
                        kind: EventKind::ArmChanged { armed: true },
                    });
                    let exact = encoded_len(3 * tick, event) + encoded_len(3 * tick + 2, pong);
                    assert_eq!(outbox.backlog(), exact + MAX_TELEMETRY_FRAME_LEN);
                    while outbox.frame_pending() {}
                    assert!(outbox.backlog() < exact + MAX_TELEMETRY_FRAME_LEN);
                }
                wire.extend(all_bytes(outbox));
            }
        }
        assert!(!wires[0].is_empty());
        assert_eq!(wires[0], wires[1]);
    }

    #[test]
    fn a_full_queue_or_telemetry_slot_frames_the_oldest_at_once_in_order() {
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        for i in 0..QUEUE_LEN as u64 + 2 {
            outbox.event(i, EventKind::ArmChanged { armed: true });
        }
        assert_eq!(outbox.queued(), QUEUE_LEN);
        assert!(!outbox.is_empty(), "two framed at once");
        outbox.end_tick();
        while outbox.frame_pending() {}
        let mut got = drain(&mut outbox);
        assert!(outbox.telemetry(telemetry(1)));
        assert!(
            outbox.telemetry(telemetry(2)),
            "the first one is framed to free its slot"
        );
        assert_eq!(outbox.queued(), 1);
        outbox.end_tick();
        while outbox.frame_pending() {}
        got.extend(drain(&mut outbox));
        let mut expected = vec!['E'; QUEUE_LEN + 2];
        expected.extend(['T', 'T']);
        assert_eq!(kinds(&got), expected);
        assert!(gapless(&got) && got[0].seq == 0);
        let times: Vec<u64> = got
            .iter()
            .map(|m| match m.message {
                DeviceMessage::Event(e) => e.time_us,
                DeviceMessage::Telemetry(t) => t.time_us,
                _ => unreachable!(),
            })
            .collect();
        let mut want: Vec<u64> = (0..QUEUE_LEN as u64 + 2).collect();
        want.extend([1, 2]);
        assert_eq!(times, want);
        assert_eq!(outbox.dropped(), 0);
    }

    /// The backlog is what earlier ticks left waiting. A tick that queues more than the
    /// queue holds frames its own oldest messages at once; those bytes are still this tick's
    /// and never count as backlog, whether framed or queued.
    #[test]
    fn bytes_a_tick_frames_itself_stay_out_of_the_backlog() {
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        // An earlier tick's event, framed between ticks and not yet sent.
        outbox.event(0, EventKind::ArmChanged { armed: true });
        outbox.end_tick();
        while outbox.frame_pending() {}
        let earlier = outbox.len();
        assert_eq!(earlier, 11);
        assert_eq!(outbox.backlog(), earlier);
        for i in 1..=QUEUE_LEN as u64 + 2 {
            outbox.event(i, EventKind::ArmChanged { armed: true });
            assert_eq!(outbox.backlog(), earlier, "after event {i}");
        }
        assert_eq!(
            outbox.len(),
            earlier + 2 * 11,
            "two of this tick's framed at once"
        );
        assert_eq!(outbox.queued(), QUEUE_LEN);
        // At the tick's end all of it is earlier output.
        outbox.end_tick();
        assert_eq!(outbox.backlog(), earlier + (QUEUE_LEN + 2) * 11);
        while outbox.frame_pending() {}
        assert_eq!(outbox.backlog(), outbox.len());
        let got = drain(&mut outbox);
        assert_eq!(got.len(), QUEUE_LEN + 3);
        assert!(gapless(&got) && outbox.dropped() == 0);

        // A second telemetry frame in a tick frames the first to free its slot: the first
        // was reserved at the longest telemetry frame and is now shorter, still this tick's.
        outbox.event(0, EventKind::ArmChanged { armed: true });
        outbox.end_tick();
        while outbox.frame_pending() {}
        assert_eq!(outbox.backlog(), earlier);
        assert!(outbox.telemetry(telemetry(1)));
        assert_eq!(outbox.backlog(), earlier);
        assert!(outbox.telemetry(telemetry(2)));
        assert!(outbox.len() > earlier && outbox.len() < earlier + MAX_TELEMETRY_FRAME_LEN);
        assert_eq!(
            outbox.backlog(),
            earlier,
            "the framed telemetry is this tick's"
        );
    }

    /// Telemetry is queued while less than [`TELEMETRY_BACKLOG`] bytes of earlier ticks
    /// wait: at 47 bytes yes, at 48 no (12-byte events: an `ArmChanged` at a two-byte time).
    #[test]
    fn telemetry_is_ready_below_the_backlog_bound_and_not_at_it() {
        assert_eq!(TELEMETRY_BACKLOG, 48);
        for (times, ready) in [([0, 200, 200, 200], true), ([200, 200, 200, 200], false)] {
            let mut outbox = Outbox::new();
            outbox.set_open(true);
            for t in times {
                outbox.event(t, EventKind::ArmChanged { armed: true });
            }
            outbox.end_tick();
            let waiting = if ready { 47 } else { 48 };
            assert_eq!(outbox.backlog(), waiting);
            assert_eq!(outbox.telemetry_ready(), ready, "{waiting} bytes waiting");
            assert_eq!(outbox.telemetry(telemetry(1)), ready);
            assert_eq!(outbox.telemetry_deferred(), u32::from(!ready));
        }
    }

    /// `next_piece_converts` names exactly the piece that converts a frame of readings:
    /// the first of a telemetry frame of readings at the queue's head, not an event's
    /// before it, not its later pieces, not a frame of wire units.
    #[test]
    fn the_converting_piece_is_the_first_of_a_telemetry_frame_of_readings() {
        let wire =
            *crate::measure::Scaling::new(&kneexo_protocol::sensor::SensorCalibration::DEFAULT)
                .wire();
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        assert!(!outbox.next_piece_converts(), "nothing queued");
        outbox.event(5, EventKind::ArmChanged { armed: true });
        assert!(outbox.telemetry_readings_with(&wire, |t, _| *t = telemetry(6)));
        outbox.end_tick();
        assert!(!outbox.next_piece_converts(), "an event is first");
        while outbox.queued() == 2 {
            assert!(!outbox.next_piece_converts(), "the event's pieces");
            outbox.frame_piece();
        }
        assert!(
            outbox.next_piece_converts(),
            "the telemetry frame's first piece"
        );
        outbox.frame_piece();
        assert!(!outbox.next_piece_converts(), "converted: its second piece");
        while outbox.frame_piece() {
            assert!(!outbox.next_piece_converts());
        }
        all_bytes(&mut outbox);
        assert!(outbox.telemetry(telemetry(7)), "a frame of wire units");
        outbox.end_tick();
        assert!(!outbox.next_piece_converts(), "nothing to convert");
        outbox.frame_pending();
        all_bytes(&mut outbox);
        assert!(outbox.telemetry_readings_with(&wire, |t, _| *t = telemetry(8)));
        outbox.end_tick();
        assert!(outbox.next_piece_converts(), "readings again");
    }

    #[test]
    fn framing_piece_by_piece_sends_each_frame_only_once_complete_and_in_order() {
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        assert!(!outbox.frame_piece(), "nothing queued");
        outbox.event(
            1_234_567,
            EventKind::PumpChanged {
                on: true,
                pump_on_total_ms: 70_000,
            },
        );
        assert!(outbox.telemetry(telemetry(2)));
        outbox.answer(Answer::Ack { request_id: 300 });
        outbox.end_tick();
        assert_eq!(outbox.queued(), 3);
        // Drained while the frames are built: the ring's head moves past the bytes sent
        // and a frame shows only once complete.
        let mut decoder = Decoder::<DeviceToHost>::new();
        let mut got = Vec::new();
        let mut pieces = Vec::new();
        let mut calls = 0;
        while outbox.frame_piece() {
            calls += 1;
            let sent = outbox.pending().to_vec();
            if !sent.is_empty() {
                assert_eq!(sent.last(), Some(&0), "a frame is sent whole");
                pieces.push(calls);
                calls = 0;
                let mut input = &sent[..];
                while let Feed::Message { message, rest } = decoder.feed(input) {
                    got.push(message);
                    input = rest;
                }
                outbox.consume(sent.len());
            }
        }
        assert_eq!(kinds(&got), ['E', 'T', 'A']);
        assert_eq!(got.iter().map(|m| m.seq).collect::<Vec<_>>(), [0, 1, 2]);
        // An event (≤ 32 B body): three pieces, the CRC, one COBS chunk; the telemetry
        // frame: six pieces, its CRC and COBS in chunks of 32 body bytes; an ack: one
        // piece, the CRC, one COBS chunk.
        assert_eq!(pieces[0], 5);
        let n = encoded_len(1, DeviceMessage::Telemetry(telemetry(2)));
        let payload = n - CRC_LEN - 2;
        assert_eq!(
            pieces[1],
            6 + payload.div_ceil(SEAL_CHUNK) + (payload + CRC_LEN).div_ceil(SEAL_CHUNK)
        );
        assert_eq!(pieces[2], 3);
        assert_eq!(outbox.queued(), 0);
        assert_eq!(outbox.dropped(), 0);
    }

    #[test]
    fn a_new_configuration_frames_only_up_to_the_last_queued_configuration_answer() {
        let config = |setpoint: u32| Config {
            pressure_setpoint_pa: setpoint,
            ..DEFAULT_CONFIG
        };
        let answer = |request_id: u16, c: &Config| Answer::Config {
            request_id,
            len: config_len(c) as u8,
        };
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        let old = config(400_000);
        outbox.set_config(old);
        outbox.answer(Answer::Ack { request_id: 1 });
        outbox.answer(answer(2, &old));
        outbox.answer(Answer::Ack { request_id: 3 });
        outbox.end_tick();
        assert_eq!(outbox.queued(), 3);
        outbox.set_config(config(410_000));
        assert_eq!(outbox.queued(), 1, "framed up to the configuration answer");
        // Nothing queued carries the configuration: nothing is framed.
        outbox.set_config(config(420_000));
        assert_eq!(outbox.queued(), 1);
        outbox.set_deferred_framing(false);
        let got = drain(&mut outbox);
        assert_eq!(
            got.iter().map(|m| m.message).collect::<Vec<_>>(),
            [
                DeviceMessage::Ack { request_id: 1 },
                DeviceMessage::Config {
                    request_id: 2,
                    config: old
                },
                DeviceMessage::Ack { request_id: 3 },
            ]
        );
    }

    #[test]
    fn a_frame_half_built_is_finished_before_anything_queued_after_it() {
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.set_open(true);
        assert!(outbox.telemetry(telemetry(2)));
        outbox.end_tick();
        for _ in 0..3 {
            assert!(outbox.frame_piece());
        }
        assert!(outbox.is_empty(), "not sent half built");
        // The next tick queues behind it; switching deferral off frames what is left, the
        // half-built frame first.
        outbox.event(3_000, EventKind::ArmChanged { armed: true });
        outbox.answer(Answer::Ack { request_id: 7 });
        outbox.end_tick();
        outbox.set_deferred_framing(false);
        let got = drain(&mut outbox);
        assert_eq!(kinds(&got), ['T', 'E', 'A']);
        assert_eq!(got.iter().map(|m| m.seq).collect::<Vec<_>>(), [0, 1, 2]);
    }

    #[test]
    fn switching_deferral_off_frames_what_is_queued() {
        let mut outbox = Outbox::new();
        outbox.set_deferred_framing(true);
        outbox.answer(Answer::Ack { request_id: 5 });
        outbox.end_tick();
        assert_eq!((outbox.queued(), outbox.len()), (1, 0));
        outbox.set_deferred_framing(false);
        assert_eq!(outbox.queued(), 0);
        assert!(!outbox.frame_pending());
        assert_eq!(kinds(&drain(&mut outbox)), ['A']);
    }

    #[test]
    fn queued_messages_count_against_the_room_and_the_backlog() {
        let [mut now, mut later] = deferred_and_not();
        for outbox in [&mut now, &mut later] {
            outbox.set_open(true);
            let mut events = 0;
            while outbox.dropped() == 0 {
                outbox.event(0, EventKind::ArmChanged { armed: true });
                events += 1;
                if outbox.defer {
                    while outbox.queued() > 1 {
                        outbox.frame_pending();
                    }
                }
            }
            assert_eq!(
                events,
                TX_BUFFER_LEN / 11 + 1,
                "11-byte events until one is dropped"
            );
            outbox.end_tick();
            assert!(!outbox.telemetry_ready());
        }
    }

    /// A message that fills the ring to its last byte fits; one byte more does not.
    /// 20 events of 11 bytes and 3 of 12 (an `ArmChanged` at a one-byte and at a two-byte
    /// time) are exactly [`TX_BUFFER_LEN`].
    #[test]
    fn the_ring_takes_frames_up_to_its_last_byte() {
        assert_eq!(20 * 11 + 3 * 12, TX_BUFFER_LEN);
        for mut outbox in deferred_and_not() {
            outbox.set_open(true);
            for i in 0..23u64 {
                let time_us = if i < 20 { i } else { 200 + i };
                outbox.event(time_us, EventKind::ArmChanged { armed: true });
            }
            assert_eq!(outbox.dropped(), 0, "deferred: {}", outbox.defer);
            outbox.event(0, EventKind::ArmChanged { armed: true });
            assert_eq!(outbox.dropped(), 1, "deferred: {}", outbox.defer);
            outbox.end_tick();
            while outbox.frame_pending() {}
            assert_eq!(outbox.len(), TX_BUFFER_LEN);
            let got = drain(&mut outbox);
            assert_eq!(got.len(), 23);
            assert!(gapless(&got));
        }
    }

    #[test]
    fn the_shortest_answered_request_is_min_answered_request_len() {
        use kneexo_protocol::{Actuators, Command, HostToDevice, Mode};
        let commands = [
            Command::Hello {
                protocol_version: 0,
                schema_id: 0,
            },
            Command::SetMode(Mode::Unassisted),
            Command::Configure(crate::DEFAULT_CONFIG),
            Command::Arm,
            Command::Disarm,
            Command::EmergencyStop,
            Command::ClearFault,
            Command::Ping { nonce: 0 },
            Command::Bench {
                actuators: Actuators::SAFE,
            },
            Command::ReadCalibration,
            Command::WriteCalibration(kneexo_protocol::CalibrationRecord::NOMINAL),
        ];
        let shortest = commands
            .iter()
            .map(|&command| {
                let mut bytes = [0u8; MAX_FRAME_LEN];
                frame::encode(
                    &HostToDevice {
                        request_id: 0,
                        command,
                    },
                    &mut bytes,
                )
                .unwrap()
            })
            .min();
        assert_eq!(shortest, Some(MIN_ANSWERED_REQUEST_LEN));
        assert_eq!(MAX_HELD_ANSWERS, 8);
    }
}

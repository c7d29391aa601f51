//! The simulator's control channel: a second endpoint of a virtual exo, through which the
//! harness cues the simulated subject and injects faults, as it would cue a person on the
//! bench. The device link itself never carries these messages.

use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

use crate::types::{Sensor, Valve, ValvePosition};

/// Which legs a cue or fault applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Legs {
    /// Left only.
    Left,
    /// Right only.
    Right,
    /// Both legs.
    Both,
}

/// A movement of the simulated subject.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Motion {
    /// Stay seated.
    Sit,
    /// Sit-to-stand, from the seated angle to straight.
    StandUp,
    /// Stay standing.
    Stand,
    /// Stand-to-sit, from straight to the seated angle.
    SitDown,
}

/// A movement cue: the subject starts `motion` now and takes `duration_ms` for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct Cue {
    /// Legs that move.
    pub legs: Legs,
    /// The movement.
    pub motion: Motion,
    /// Its duration, ms.
    pub duration_ms: u32,
}

/// A chamber of the pneumatic network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Chamber {
    /// Left PAM.
    PamLeft,
    /// Right PAM.
    PamRight,
    /// Left cylinder chamber.
    CylinderLeft,
    /// Right cylinder chamber.
    CylinderRight,
    /// The manifold with the pressure sensor.
    Manifold,
    /// The pump line between pump, check valve and valve P.
    PumpLine,
}

/// A fault the simulated plant can be given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum PlantFault {
    /// An orifice to atmosphere on a chamber, of the given effective diameter (µm).
    Leak {
        /// Where.
        chamber: Chamber,
        /// Effective orifice diameter, µm.
        diameter_um: u16,
    },
    /// A valve stuck in one position whatever the board drives.
    ValveStuck {
        /// Which valve.
        valve: Valve,
        /// Where it sticks.
        position: ValvePosition,
    },
    /// The pump delivers only this share of its flow (0 = dead).
    PumpWeak {
        /// Remaining flow, percent of nominal.
        flow_percent: u8,
    },
    /// The sensor keeps reporting its last value.
    SensorStuck {
        /// Which sensor.
        sensor: Sensor,
    },
    /// The sensor reads off by a constant number of counts.
    SensorOffset {
        /// Which sensor.
        sensor: Sensor,
        /// Offset, counts.
        offset_counts: i16,
    },
    /// Extra Gaussian noise on the sensor (standard deviation in counts).
    SensorNoisy {
        /// Which sensor.
        sensor: Sensor,
        /// Standard deviation, counts.
        sigma_counts: u16,
    },
    /// The sensor is disconnected: the ADC reads 0, the encoder does not answer.
    SensorDisconnected {
        /// Which sensor.
        sensor: Sensor,
    },
}

/// The pump model of the simulated plant (the paper's two, Table I).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum SimPump {
    /// BodenFlo BD-04A-20L, the paper's pump: 3.32 bar max, k = 1.8302 s.
    Bd04a20l,
    /// BodenFlo BD-07A-35L: 6.5 bar max, k = 2.0713 s.
    Bd07a35l,
}

/// The simulated plant a scenario runs against: what [`SimCommand::Reset`] builds. Angles in
/// µrad and times in µs, so that a setup crosses the wire exactly and the in-process
/// simulator, which builds its plant from the same setup, is the served one bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct PlantSetup {
    /// The pump.
    pub pump: SimPump,
    /// The subject's seated knee angle, µrad; `None`: the plant's calibrated one.
    pub seated_angle_urad: Option<u32>,
    /// The right leg starts each movement this much after the left, µs.
    pub right_leg_delay_us: u32,
    /// The right knee's seated angle minus the left's, µrad.
    pub right_seated_offset_urad: i32,
    /// Standard deviation of the subject's knee-angle tremor, µrad.
    pub tremor_urad: u32,
    /// Seed of the plant's noise.
    pub seed: u64,
}

/// What the virtual serial link does to the bytes it carries, both directions; each
/// direction draws its damage from its own generator seeded from `seed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct LinkSetup {
    /// Line rate, baud, 8N1 (ten bit times a byte); 0: as fast as the bytes come.
    pub baud: u32,
    /// Probability that a bit is flipped, parts per billion.
    pub flip_ppb: u32,
    /// Probability that a byte is lost, parts per billion.
    pub drop_ppb: u32,
    /// Probability that a byte arrives twice, parts per billion.
    pub dup_ppb: u32,
    /// Extra delay of every byte after its time on the wire, µs.
    pub delay_us: u32,
    /// Seed of the damage.
    pub seed: u64,
}

/// What one direction of the virtual link did since the last reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct LinkDamage {
    /// Bytes handed to the line.
    pub bytes: u32,
    /// Bits flipped.
    pub flipped_bits: u32,
    /// Bytes lost at random.
    pub dropped: u32,
    /// Bytes delivered twice.
    pub duplicated: u32,
    /// Bytes lost while the link was cut.
    pub cut: u32,
}

/// A command on the simulator's control channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum SimCommand {
    /// Cue the simulated subject.
    Cue(Cue),
    /// Inject a fault now.
    InjectFault(PlantFault),
    /// Remove every injected fault.
    ClearFaults,
    /// Ask for a [`SimReply::Status`].
    Status,
    /// Power-cycle the virtual exo: a new plant from this setup, the firmware rebooted (its
    /// session closed, its faults and counters cleared), the link's queues and counters
    /// emptied, and the link back to the settings the simulator started with (a
    /// [`SimCommand::SetLink`] lasts until the next reset).
    Reset(PlantSetup),
    /// Impair the virtual serial link from now on (both directions; counters carry on).
    SetLink(LinkSetup),
    /// Ask for a [`SimReply::Link`].
    GetLink,
    /// Ask for a [`SimReply::LinkCounters`].
    GetLinkCounters,
    /// Cut the virtual serial link both ways for this long, ms: everything sent meanwhile
    /// is lost, as with a pulled cable.
    CutLink {
        /// How long, ms.
        duration_ms: u32,
    },
}

/// A request on the simulator's control channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct SimRequest {
    /// Echoed in the reply.
    pub request_id: u16,
    /// What to do.
    pub command: SimCommand,
}

impl crate::frame::Channel for SimRequest {
    /// Simulator control channel, host → simulator.
    const LINK_BYTE: u8 = 0x03;
}

/// Why the simulator refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum SimRefusal {
    /// A parameter is outside its range (duration 0, flow above 100 %, a probability above
    /// one, a plant the simulator cannot build).
    InvalidValue,
    /// Too many faults are injected already.
    TooManyFaults,
}

/// The simulator's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum SimReply {
    /// Done.
    Ack {
        /// The request answered.
        request_id: u16,
    },
    /// Refused.
    Nack {
        /// The request answered.
        request_id: u16,
        /// Why.
        reason: SimRefusal,
    },
    /// The simulator's state.
    Status {
        /// The request answered.
        request_id: u16,
        /// Simulated time, µs.
        sim_time_us: u64,
        /// Knee angles, mrad, per leg.
        knee_angle_mrad: [i16; 2],
        /// Faults injected at the moment.
        injected_faults: u8,
    },
    /// The virtual link's settings.
    Link {
        /// The request answered.
        request_id: u16,
        /// Its settings.
        setup: LinkSetup,
    },
    /// What the virtual link did since the last reset.
    LinkCounters {
        /// The request answered.
        request_id: u16,
        /// Host → device.
        to_device: LinkDamage,
        /// Device → host since the last reset.
        to_host: LinkDamage,
        /// Control ticks since the last reset at whose end host bytes that had reached
        /// the device still waited unread: the device reads at most 64 bytes a tick
        /// (WIRE.md §5), so a host sending faster queues its own later frames behind.
        input_waited_ticks: u32,
    },
}

impl crate::frame::Channel for SimReply {
    /// Simulator control channel, simulator → host.
    const LINK_BYTE: u8 = 0x04;
}

impl SimReply {
    /// The request this answers.
    pub fn request_id(&self) -> u16 {
        match *self {
            SimReply::Ack { request_id }
            | SimReply::Nack { request_id, .. }
            | SimReply::Status { request_id, .. }
            | SimReply::Link { request_id, .. }
            | SimReply::LinkCounters { request_id, .. } => request_id,
        }
    }
}

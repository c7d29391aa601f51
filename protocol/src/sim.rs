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

/// Why the simulator refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum SimRefusal {
    /// A parameter is outside its range (duration 0, flow above 100 %).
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
}

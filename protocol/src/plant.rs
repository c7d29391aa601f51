//! The plant link of a processor-in-the-loop build: the simulated plant hands the board one
//! sensor sample per control tick, the board answers with its actuator word for that tick.
//!
//! Raw sensor values travel exactly as the board's peripherals would read them (encoder
//! counts, ADC counts, see [`crate::sensor`]), so the firmware under test runs its real
//! conversion and plausibility code.

use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

use crate::types::Actuators;

/// The value a [`SensorSample`] field holds when the board could not read that sensor (an
/// AS5600 that did not answer on I²C). No real reading has it: encoder counts stop at 4095,
/// ADC counts at 1023.
pub const READ_FAILED: u16 = u16::MAX;

/// The board's five raw sensor readings at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct SensorSample {
    /// AS5600 readings, counts (0..4095, or [`READ_FAILED`]), per leg (left, right).
    pub angle_counts: [u16; 2],
    /// Manifold pressure transducer, 10-bit ADC counts.
    pub pressure_adc: u16,
    /// Load cell amplifiers, 10-bit ADC counts, per leg.
    pub force_adc: [u16; 2],
}

/// Plant → board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum PlantToBoard {
    /// The sensors for control tick `tick`; the board runs one control step on it.
    Sample {
        /// Control tick number, from 0 at the plant's start.
        tick: u32,
        /// The readings.
        sample: SensorSample,
    },
}

impl crate::frame::Channel for PlantToBoard {
    /// Plant link, plant → board.
    const LINK_BYTE: u8 = 0x05;
}

/// Board → plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum BoardToPlant {
    /// The actuator word the board drives after the control step of `tick`.
    Outputs {
        /// The tick this answers.
        tick: u32,
        /// Valves and pump.
        actuators: Actuators,
    },
}

impl crate::frame::Channel for BoardToPlant {
    /// Plant link, board → plant.
    const LINK_BYTE: u8 = 0x06;
}

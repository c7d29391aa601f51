//! The device's own sensor calibration: the zero readings of its five sensors, as the
//! device stores them (a versioned, CRC-checked record in the board's EEPROM) and as the
//! device link carries them (`Command::WriteCalibration`, `DeviceMessage::Calibration`).
//!
//! [`crate::sensor::SensorCalibration`] is the sensors' transfer function (datasheet
//! scaling, the same for every device); a [`CalibrationRecord`] is what differs between two
//! devices built alike: where each encoder reads a straight knee, what the pressure sensor
//! reads vented and what each load cell reads unloaded. The device corrects every raw
//! sample by the record before it scales it (WIRE.md §5 "Calibration"; the firmware's
//! `measure::Correction`), so a calibrated device reads 0 rad standing straight, the
//! atmosphere vented and 0 N unloaded.
//!
//! What the device holds is a [`StoredCalibration`]: a valid record, or why it has none
//! (nothing stored, a damaged record, a record of another layout). Without a valid record
//! the device refuses to arm (`NackReason::NotCalibrated`).
//!
//! The stored image ([`CalibrationRecord::to_image`], WIRE.md §5 "Calibration"): the layout
//! version ([`CALIBRATION_VERSION`]), the five zero readings as little-endian `u16`, and the
//! CRC-32C of those bytes, little-endian: [`CALIBRATION_IMAGE_LEN`] bytes. An erased EEPROM
//! (every byte 0xFF) is [`StoredCalibration::Missing`].

use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

use crate::sensor::{AS5600_COUNTS_PER_REV, SensorCalibration};

/// Layout version of the stored image. Moves when the image's layout or meaning changes; a
/// device that finds another version refuses to use the record.
pub const CALIBRATION_VERSION: u8 = 1;

/// Bytes of the stored image: version, five `u16`, the CRC-32C.
pub const CALIBRATION_IMAGE_LEN: usize = 1 + 5 * 2 + 4;

/// Farthest an ADC zero may lie from its nominal reading, counts (pressure: ≈ 0.49 bar;
/// force: ≈ 98 N). Kept below the 51 counts between the rails and the sensors' electrical
/// windows, so that a corrected reading of an open or shorted sensor stays implausible.
pub const MAX_ZERO_OFFSET_COUNTS: u16 = 40;

/// The zero readings of one device's sensors, raw counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct CalibrationRecord {
    /// Encoder reading with the knee straight (left, right), 0 … 4095.
    pub angle_zero_counts: [u16; 2],
    /// Pressure-sensor ADC reading with the manifold vented to the atmosphere.
    pub pressure_zero_adc: u16,
    /// Load-cell ADC reading with the cylinder unloaded (left, right).
    pub force_zero_adc: [u16; 2],
}

/// Why a stored record cannot be used, or the record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum StoredCalibration {
    /// A valid record, in force.
    Valid(CalibrationRecord),
    /// Nothing stored: the image is erased (every byte 0xFF), as on a new board.
    Missing,
    /// The image's CRC does not match its bytes, or its values are out of range.
    Corrupt,
    /// A record of another layout version.
    OtherVersion {
        /// The version byte found.
        version: u8,
    },
}

impl StoredCalibration {
    /// The record, if valid.
    pub const fn record(&self) -> Option<&CalibrationRecord> {
        match self {
            StoredCalibration::Valid(record) => Some(record),
            _ => None,
        }
    }
}

impl CalibrationRecord {
    /// The readings a device built exactly to [`SensorCalibration::DEFAULT`] gives (its
    /// conversions at 0 rad, the atmosphere and 0 N, rounded: a test checks them): what a
    /// simulated device is calibrated to, its plant's sensors having no offset of their own.
    pub const NOMINAL: CalibrationRecord = CalibrationRecord {
        angle_zero_counts: [SensorCalibration::DEFAULT.angle_zero_counts; 2],
        pressure_zero_adc: 102,
        force_zero_adc: [512; 2],
    };

    /// Whether every value is in range: encoder zeros below 4096, ADC zeros within
    /// [`MAX_ZERO_OFFSET_COUNTS`] of [`CalibrationRecord::NOMINAL`]'s.
    pub fn is_valid(&self) -> bool {
        let nominal = CalibrationRecord::NOMINAL;
        let near = |value: u16, nominal: u16| value.abs_diff(nominal) <= MAX_ZERO_OFFSET_COUNTS;
        self.angle_zero_counts
            .iter()
            .all(|&c| c < AS5600_COUNTS_PER_REV)
            && near(self.pressure_zero_adc, nominal.pressure_zero_adc)
            && near(self.force_zero_adc[0], nominal.force_zero_adc[0])
            && near(self.force_zero_adc[1], nominal.force_zero_adc[1])
    }

    /// The stored image: version, the five zeros little-endian (angle left, angle right,
    /// pressure, force left, force right), CRC-32C of the bytes before it, little-endian.
    pub fn to_image(&self) -> [u8; CALIBRATION_IMAGE_LEN] {
        let mut image = [0u8; CALIBRATION_IMAGE_LEN];
        image[0] = CALIBRATION_VERSION;
        let values = self.values();
        for (i, v) in values.iter().enumerate() {
            image[1 + 2 * i..3 + 2 * i].copy_from_slice(&v.to_le_bytes());
        }
        let crc = crate::frame::checksum(&image[..CALIBRATION_IMAGE_LEN - 4]);
        image[CALIBRATION_IMAGE_LEN - 4..].copy_from_slice(&crc.to_le_bytes());
        image
    }

    /// What a stored image holds: erased → `Missing`; a CRC mismatch or a value out of
    /// range → `Corrupt`; another version (CRC fine) → `OtherVersion`.
    pub fn from_image(image: &[u8; CALIBRATION_IMAGE_LEN]) -> StoredCalibration {
        if image.iter().all(|&b| b == 0xFF) {
            return StoredCalibration::Missing;
        }
        let body = &image[..CALIBRATION_IMAGE_LEN - 4];
        let mut crc = [0u8; 4];
        crc.copy_from_slice(&image[CALIBRATION_IMAGE_LEN - 4..]);
        if crate::frame::checksum(body) != u32::from_le_bytes(crc) {
            return StoredCalibration::Corrupt;
        }
        if image[0] != CALIBRATION_VERSION {
            return StoredCalibration::OtherVersion { version: image[0] };
        }
        let v = |i: usize| u16::from_le_bytes([image[1 + 2 * i], image[2 + 2 * i]]);
        let record = CalibrationRecord {
            angle_zero_counts: [v(0), v(1)],
            pressure_zero_adc: v(2),
            force_zero_adc: [v(3), v(4)],
        };
        if record.is_valid() {
            StoredCalibration::Valid(record)
        } else {
            StoredCalibration::Corrupt
        }
    }

    fn values(&self) -> [u16; 5] {
        [
            self.angle_zero_counts[0],
            self.angle_zero_counts[1],
            self.pressure_zero_adc,
            self.force_zero_adc[0],
            self.force_zero_adc[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::ATMOSPHERE_PA_F32;

    fn record() -> CalibrationRecord {
        CalibrationRecord {
            angle_zero_counts: [1100, 4090],
            pressure_zero_adc: 110,
            force_zero_adc: [500, 530],
        }
    }

    #[test]
    fn nominal_zeros_are_the_default_scaling_s() {
        // 0.5 V of 5 V on the 10-bit ADC is 102.3 counts; mid-scale 511.5.
        let n = CalibrationRecord::NOMINAL;
        let cal = SensorCalibration::DEFAULT;
        assert_eq!(n.angle_zero_counts, [cal.counts_from_angle_rad(0.0); 2]);
        assert_eq!(
            n.pressure_zero_adc,
            cal.adc_from_pressure_pa(ATMOSPHERE_PA_F32)
        );
        assert_eq!(n.force_zero_adc, [cal.adc_from_force_n(0.0); 2]);
        assert_eq!(n.pressure_zero_adc, 102);
        assert_eq!(n.force_zero_adc, [512, 512]);
        assert!(n.is_valid());
    }

    #[test]
    fn an_image_round_trips_and_every_damage_is_caught() {
        let r = record();
        let image = r.to_image();
        assert_eq!(image[0], CALIBRATION_VERSION);
        assert_eq!(&image[1..3], &1100u16.to_le_bytes());
        assert_eq!(
            CalibrationRecord::from_image(&image),
            StoredCalibration::Valid(r)
        );
        for i in 0..CALIBRATION_IMAGE_LEN {
            for bit in 0..8 {
                let mut damaged = image;
                damaged[i] ^= 1 << bit;
                assert_eq!(
                    CalibrationRecord::from_image(&damaged),
                    StoredCalibration::Corrupt,
                    "byte {i} bit {bit}"
                );
            }
        }
    }

    #[test]
    fn erased_other_version_and_out_of_range_images() {
        let erased = [0xFF; CALIBRATION_IMAGE_LEN];
        assert_eq!(
            CalibrationRecord::from_image(&erased),
            StoredCalibration::Missing
        );
        let mut other = record().to_image();
        other[0] = 2;
        let crc = crate::frame::checksum(&other[..CALIBRATION_IMAGE_LEN - 4]);
        other[CALIBRATION_IMAGE_LEN - 4..].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(
            CalibrationRecord::from_image(&other),
            StoredCalibration::OtherVersion { version: 2 }
        );
        let far = CalibrationRecord {
            pressure_zero_adc: 102 + MAX_ZERO_OFFSET_COUNTS + 1,
            ..record()
        };
        assert!(!far.is_valid());
        assert_eq!(
            CalibrationRecord::from_image(&far.to_image()),
            StoredCalibration::Corrupt
        );
        let bad_angle = CalibrationRecord {
            angle_zero_counts: [4096, 0],
            ..record()
        };
        assert!(!bad_angle.is_valid());
    }
}

//! How the board's raw sensor readings map to SI quantities: the scaling shared by the
//! firmware (counts → SI) and the plant simulator (SI → counts), so both sides of a
//! processor-in-the-loop link agree by construction.
//!
//! | sensor | part | raw | provenance |
//! | --- | --- | --- | --- |
//! | knee angle | AS5600, 12 bit, 4096 counts/rev, I²C 0x36 | `u16` 0..4095 | datasheet |
//! | manifold pressure | ratiometric 0.5–4.5 V transducer, 0–10 bar gauge, on the 10-bit ADC | `u16` 0..1023 | assumed |
//! | cylinder force | ZMME-S100 load cell (100 kg), amplifier 0.5–4.5 V for ±981 N, 10-bit ADC | `u16` 0..1023 | range assumed |
//!
//! Electrical plausibility: a ratiometric output below 0.25 V or above 4.75 V means an open
//! or shorted sensor; the windows are [`SensorCalibration::adc_plausible`].

use crate::units::ATMOSPHERE_PA_F32;

/// AS5600 counts per revolution (12 bit, datasheet).
pub const AS5600_COUNTS_PER_REV: u16 = 4096;
/// Full scale of the ATmega2560's 10-bit ADC.
pub const ADC_MAX: u16 = 1023;
/// Standard gravity, m/s², for the load cell's kilogram rating.
pub const STANDARD_GRAVITY: f32 = 9.806_65;

/// Scaling and plausibility windows of the five sensors. One value is the device's default,
/// [`SensorCalibration::DEFAULT`]; a bench rig may carry its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCalibration {
    /// Encoder reading at knee angle 0 (leg straight), counts. 1024 places the magnet so
    /// that the knee's 0–135° range sits well inside one revolution (assumed mounting).
    pub angle_zero_counts: u16,
    /// +1 when counts grow with knee flexion, −1 otherwise.
    pub angle_direction: i8,
    /// Pressure transducer full scale, Pa gauge (10 bar, assumed).
    pub pressure_full_scale_pa_gauge: f32,
    /// Load cell full scale, N each way (100 kg × g).
    pub force_full_scale_n: f32,
    /// Lowest plausible ratiometric ADC reading (0.25 V of 5 V).
    pub adc_plausible_min: u16,
    /// Highest plausible ratiometric ADC reading (4.75 V of 5 V).
    pub adc_plausible_max: u16,
}

/// Ratiometric output at zero input, as a fraction of the supply (0.5 V of 5 V).
const RATIO_ZERO: f32 = 0.1;
/// Ratiometric span, as a fraction of the supply (4 V of 5 V).
const RATIO_SPAN: f32 = 0.8;

impl SensorCalibration {
    /// The paper's device as modelled here.
    pub const DEFAULT: SensorCalibration = SensorCalibration {
        angle_zero_counts: 1024,
        angle_direction: 1,
        pressure_full_scale_pa_gauge: 1_000_000.0,
        force_full_scale_n: 100.0 * STANDARD_GRAVITY,
        adc_plausible_min: 51,
        adc_plausible_max: 972,
    };

    /// Knee angle (rad, flexion positive) from encoder counts, in (−π, π].
    pub fn angle_rad_from_counts(&self, counts: u16) -> f32 {
        let rev = AS5600_COUNTS_PER_REV as i32;
        let mut d = (counts as i32 & (rev - 1)) - self.angle_zero_counts as i32;
        if d > rev / 2 {
            d -= rev;
        } else if d <= -rev / 2 {
            d += rev;
        }
        let rad = d as f32 * (core::f32::consts::TAU / rev as f32);
        if self.angle_direction < 0 { -rad } else { rad }
    }

    /// Encoder counts (rounded, wrapped to 12 bit) for a knee angle in rad.
    pub fn counts_from_angle_rad(&self, angle_rad: f32) -> u16 {
        let signed = if self.angle_direction < 0 {
            -angle_rad
        } else {
            angle_rad
        };
        let rev = AS5600_COUNTS_PER_REV as f32;
        let c =
            round_f32(signed * rev / core::f32::consts::TAU) as i32 + self.angle_zero_counts as i32;
        (c.rem_euclid(AS5600_COUNTS_PER_REV as i32)) as u16
    }

    /// Absolute manifold pressure (Pa) from the ADC reading.
    pub fn pressure_pa_from_adc(&self, adc: u16) -> f32 {
        let ratio = adc as f32 / ADC_MAX as f32;
        (ratio - RATIO_ZERO) / RATIO_SPAN * self.pressure_full_scale_pa_gauge + ATMOSPHERE_PA_F32
    }

    /// ADC reading (rounded, clamped to 10 bit) for an absolute pressure in Pa.
    pub fn adc_from_pressure_pa(&self, pressure_pa: f32) -> u16 {
        let gauge = pressure_pa - ATMOSPHERE_PA_F32;
        let ratio = RATIO_ZERO + RATIO_SPAN * gauge / self.pressure_full_scale_pa_gauge;
        clamp_adc(ratio)
    }

    /// Cylinder force (N, pushing positive) from the ADC reading.
    pub fn force_n_from_adc(&self, adc: u16) -> f32 {
        let ratio = adc as f32 / ADC_MAX as f32;
        (ratio - 0.5) / (RATIO_SPAN / 2.0) * self.force_full_scale_n
    }

    /// ADC reading (rounded, clamped to 10 bit) for a cylinder force in N.
    pub fn adc_from_force_n(&self, force_n: f32) -> u16 {
        let ratio = 0.5 + force_n / self.force_full_scale_n * (RATIO_SPAN / 2.0);
        clamp_adc(ratio)
    }

    /// Whether a ratiometric ADC reading is inside the electrical window (not open, not
    /// shorted).
    pub fn adc_plausible(&self, adc: u16) -> bool {
        (self.adc_plausible_min..=self.adc_plausible_max).contains(&adc)
    }
}

impl Default for SensorCalibration {
    fn default() -> Self {
        Self::DEFAULT
    }
}

fn clamp_adc(ratio: f32) -> u16 {
    let counts = round_f32(ratio * ADC_MAX as f32);
    if counts.is_nan() || counts <= 0.0 {
        0
    } else if counts >= ADC_MAX as f32 {
        ADC_MAX
    } else {
        counts as u16
    }
}

/// Round half away from zero without `std` (no `f32::round` in `core` on every target).
fn round_f32(x: f32) -> f32 {
    if x >= 0.0 {
        (x + 0.5) as i32 as f32
    } else {
        (x - 0.5) as i32 as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAL: SensorCalibration = SensorCalibration::DEFAULT;

    #[test]
    fn angle_counts_round_trip_over_the_knee_range() {
        for deg in -10..=145 {
            let rad = (deg as f32).to_radians();
            let back = CAL.angle_rad_from_counts(CAL.counts_from_angle_rad(rad));
            assert!(
                (back - rad).abs() <= core::f32::consts::TAU / 4096.0,
                "{deg}°"
            );
        }
        assert_eq!(CAL.counts_from_angle_rad(0.0), 1024);
    }

    #[test]
    fn pressure_adc_round_trip_within_one_count() {
        let lsb = CAL.pressure_full_scale_pa_gauge / (RATIO_SPAN * ADC_MAX as f32);
        for bar in 0..=9 {
            let pa = ATMOSPHERE_PA_F32 + bar as f32 * 1e5;
            let back = CAL.pressure_pa_from_adc(CAL.adc_from_pressure_pa(pa));
            assert!((back - pa).abs() <= lsb, "{bar} bar: {back} vs {pa}");
            assert!(CAL.adc_plausible(CAL.adc_from_pressure_pa(pa)));
        }
        assert!(
            !CAL.adc_plausible(0),
            "an open pressure sensor reads 0 counts"
        );
    }

    #[test]
    fn force_adc_round_trip_and_zero_mid_scale() {
        assert_eq!(CAL.adc_from_force_n(0.0), 512);
        for n in [-900.0f32, -100.0, 0.0, 33.0, 393.0, 900.0] {
            let back = CAL.force_n_from_adc(CAL.adc_from_force_n(n));
            assert!((back - n).abs() <= 2.5, "{n} N -> {back}");
        }
    }
}

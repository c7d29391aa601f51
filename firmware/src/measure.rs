//! From the board's raw readings to SI quantities, through the shared
//! [`SensorCalibration`]. Conversion only: whether a reading is believable is the
//! supervisor's question ([`crate::supervisor`]).
//!
//! The ratiometric ADC conversions of the calibration are affine in the counts but divide
//! on every call; on the ATmega2560 a soft-float division costs ~500 cycles. [`Scaling`]
//! samples the calibration's own functions once and keeps slope and offset, so that a step
//! multiplies and adds only, and agrees with the calibration by construction.
//!
//! A board that could not read a sensor (encoder not answering on I²C, ADC timeout) puts
//! [`READ_FAILED`] in that field of the [`SensorSample`]; no real reading has that value
//! (encoder counts are 12 bit, ADC counts 10 bit).

use kneexo_protocol::CalibrationRecord;
use kneexo_protocol::message::{NO_READING, NO_READING_PA, Telemetry};
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::{ADC_MAX, AS5600_COUNTS_PER_REV, SensorCalibration};

pub use kneexo_protocol::plant::READ_FAILED;

/// One encoder count, rad.
pub const ANGLE_LSB_RAD: f32 = core::f32::consts::TAU / AS5600_COUNTS_PER_REV as f32;

/// What the control law uses of a sample, in SI units. The load cells are not converted
/// every step: only the supervisor (in counts) and the telemetry look at them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurements {
    /// Knee angles, rad, flexion positive (left, right).
    pub angle_rad: [f32; 2],
    /// Manifold pressure, absolute Pa.
    pub pressure_pa: f32,
}

/// Affine ADC scalings taken from a calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaling {
    calibration: SensorCalibration,
    pressure_pa_at_zero: f32,
    pressure_pa_per_count: f32,
    /// `1 / pressure_pa_per_count`: a first guess at a threshold without a division.
    pressure_counts_per_pa: f32,
    force_n_at_zero: f32,
    force_n_per_count: f32,
    /// The telemetry's integer conversions of the same lines.
    wire: WireScaling,
}

/// The telemetry's conversions of ADC counts to its wire units, in integers (offset and
/// slope with `WIRE_FRAC_BITS` fractional bits). Kept apart from [`Scaling`] so that the
/// outbox can convert a telemetry frame's readings when it frames it ([`WireScaling::convert`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireScaling {
    /// The pressure line in Pa: (offset, slope).
    pressure_fixed: (i32, i32),
    /// The force line in dN: (offset, slope).
    force_dn_fixed: (i32, i32),
}

/// Fractional bits of the integer telemetry conversions (10: 1023 counts × 1222 Pa · 2^10
/// stays inside `i32`).
const WIRE_FRAC_BITS: u32 = 10;
/// mrad per encoder count with 16 fractional bits (1.533981 mrad).
const MRAD_PER_COUNT_Q16: i32 = (ANGLE_LSB_RAD * 1e3 * 65_536.0 + 0.5) as i32;

/// `x` scaled by 2^[`WIRE_FRAC_BITS`], rounded.
fn fixed(x: f32) -> i32 {
    let scaled = x * (1u32 << WIRE_FRAC_BITS) as f32;
    (if scaled < 0.0 {
        scaled - 0.5
    } else {
        scaled + 0.5
    }) as i32
}

/// Knee angle in mrad (the telemetry's unit) from encoder counts, without soft-float.
pub fn mrad_from_counts(counts: i16) -> i16 {
    ((counts as i32 * MRAD_PER_COUNT_Q16) >> 16) as i16
}

impl WireScaling {
    /// Manifold pressure in whole Pa (the telemetry's unit) without soft-float; 0 below 0.
    pub fn pressure_wire_pa(&self, adc: u16) -> u32 {
        let (b, a) = self.pressure_fixed;
        let v = (adc.min(ADC_MAX) as i32 * a + b) >> WIRE_FRAC_BITS;
        v.max(0) as u32
    }

    /// Cylinder force in dN (the telemetry's unit) without soft-float.
    pub fn force_wire_dn(&self, adc: u16) -> i16 {
        let (b, a) = self.force_dn_fixed;
        let v = (adc.min(ADC_MAX) as i32 * a + b) >> WIRE_FRAC_BITS;
        v.clamp(i16::MIN as i32, i16::MAX as i32) as i16
    }

    /// Converts, in place, a telemetry frame that the control step filled with readings
    /// instead of wire units, for the outbox to convert when it frames it (on the board
    /// between ticks, which spares the tick the frame's seven 32-bit products, their clamps
    /// and the mean's division): a leg's `knee_angle_mrad` holds the knee's encoder counts and
    /// `cylinder_force_dn` the force ADC counts (as `i16`), each [`NO_READING`] when not
    /// read; its `knee_velocity_mrad_s` is [`NO_READING`] when not read and anything else
    /// when read, the knee's filtered velocity being in `readings`; `manifold_pressure_pa`
    /// holds the pressure ADC counts, or [`RAW_NO_READING_PA`] when not read; the mean
    /// step time is `readings`'. No reading collides with a marker: counts are 12 and 10
    /// bit (a failed read is [`READ_FAILED`], −1 as `i16`).
    pub fn convert(&self, t: &mut Telemetry, readings: &Readings) {
        t.mean_step_us = readings.mean.us_u16();
        for (leg, &velocity) in t.legs.iter_mut().zip(&readings.velocities) {
            if leg.knee_angle_mrad != NO_READING {
                leg.knee_angle_mrad = mrad_from_counts(leg.knee_angle_mrad);
            }
            if leg.knee_velocity_mrad_s != NO_READING {
                leg.knee_velocity_mrad_s = crate::detect::mrad_s_from_velocity(velocity);
            }
            if leg.cylinder_force_dn != NO_READING {
                leg.cylinder_force_dn = self.force_wire_dn(leg.cylinder_force_dn as u16);
            }
        }
        t.manifold_pressure_pa = match u16::try_from(t.manifold_pressure_pa) {
            Ok(adc) => self.pressure_wire_pa(adc),
            Err(_) => NO_READING_PA,
        };
    }
}

/// What a telemetry frame filled with readings keeps beside the frame until it is
/// converted ([`WireScaling::convert`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Readings {
    /// The knees' filtered velocities ([`crate::detect::KneeState::velocity`]).
    pub velocities: [i32; 2],
    /// The steps of the frame's mean step time.
    pub mean: crate::timing::Mean,
}

/// "Pressure not read" in a telemetry frame filled with readings ([`WireScaling::convert`]):
/// outside every `u16` count.
pub const RAW_NO_READING_PA: u32 = u32::MAX;

impl Scaling {
    /// Slope and offset of the calibration's pressure and force conversions.
    pub fn new(calibration: &SensorCalibration) -> Scaling {
        let full = ADC_MAX as f32;
        let p0 = calibration.pressure_pa_from_adc(0);
        let f0 = calibration.force_n_from_adc(0);
        let dp = (calibration.pressure_pa_from_adc(ADC_MAX) - p0) / full;
        let df = (calibration.force_n_from_adc(ADC_MAX) - f0) / full;
        Scaling {
            calibration: *calibration,
            pressure_pa_at_zero: p0,
            pressure_pa_per_count: dp,
            pressure_counts_per_pa: 1.0 / dp,
            force_n_at_zero: f0,
            force_n_per_count: df,
            wire: WireScaling {
                pressure_fixed: (fixed(p0), fixed(dp)),
                force_dn_fixed: (fixed(f0 * 10.0), fixed(df * 10.0)),
            },
        }
    }

    /// The telemetry's integer conversions.
    pub fn wire(&self) -> &WireScaling {
        &self.wire
    }

    /// The calibration this scaling came from.
    pub fn calibration(&self) -> &SensorCalibration {
        &self.calibration
    }

    /// Manifold pressure, absolute Pa, from ADC counts.
    pub fn pressure_pa(&self, adc: u16) -> f32 {
        self.pressure_pa_at_zero + self.pressure_pa_per_count * adc as f32
    }

    /// The lowest pressure reading at or above `pa` (absolute Pa); `ADC_MAX + 1` when no
    /// reading gets there.
    ///
    /// The answer is the conversion's own ([`Scaling::pressure_pa`] grows with the count),
    /// whatever the first guess: that only sets how many steps settle it (a NaN, which
    /// compares false everywhere, stays at its guess, 0). The guess multiplies by the
    /// reciprocal slope and saturates in the integer cast, rather than dividing and
    /// comparing in soft-float (≈ 50 µs less per threshold on the ATmega2560).
    pub fn pressure_adc_at_or_above(&self, pa: f32) -> u16 {
        // Rounded up: the answer is mostly the count just above the real-valued one, so the
        // guess usually needs only its two confirming conversions.
        let guess = ((pa - self.pressure_pa_at_zero) * self.pressure_counts_per_pa) as i32;
        let mut c = if guess > 0 {
            guess.saturating_add(1).min(ADC_MAX as i32) as u16
        } else {
            0
        };
        // Settle the guess against the conversion itself.
        while c > 0 && self.pressure_pa(c - 1) >= pa {
            c -= 1;
        }
        while c <= ADC_MAX && self.pressure_pa(c) < pa {
            c += 1;
        }
        c
    }

    /// Pressure change per ADC count, Pa.
    pub fn pressure_pa_per_count(&self) -> f32 {
        self.pressure_pa_per_count
    }

    /// Cylinder force, N, from ADC counts.
    pub fn force_n(&self, adc: u16) -> f32 {
        self.force_n_at_zero + self.force_n_per_count * adc as f32
    }

    /// Force change per ADC count, N.
    pub fn force_n_per_count(&self) -> f32 {
        self.force_n_per_count
    }

    /// Knee angle in encoder counts from straight, flexion positive, in (−2048, 2048]: the
    /// integer part of `SensorCalibration::angle_rad_from_counts`.
    pub fn angle_counts(&self, counts: u16) -> i16 {
        let rev = AS5600_COUNTS_PER_REV as i16;
        let mut d = (counts & (AS5600_COUNTS_PER_REV - 1)) as i16
            - (self.calibration.angle_zero_counts & (AS5600_COUNTS_PER_REV - 1)) as i16;
        if d > rev / 2 {
            d -= rev;
        } else if d <= -rev / 2 {
            d += rev;
        }
        if self.calibration.angle_direction < 0 {
            -d
        } else {
            d
        }
    }

    /// Converts a raw sample. Unreadable fields convert to meaningless values; the
    /// supervisor faults them before anything acts on them.
    pub fn measure(&self, sample: &SensorSample) -> Measurements {
        Measurements {
            angle_rad: sample
                .angle_counts
                .map(|c| self.angle_counts(c) as f32 * ANGLE_LSB_RAD),
            pressure_pa: self.pressure_pa(sample.pressure_adc),
        }
    }
}

/// A calibration record as the step applies it (WIRE.md §5 "Calibration"): each reading
/// moved by the nominal zero minus the record's, so that the scaling, the supervisor and
/// the telemetry see a device with the nominal zeros. The differences are taken once, when
/// the record comes into force; per sample it is 16-bit adds, out of line: ≈ 0.7 KB of the
/// ATmega2560's flash in the probe (the same correction in 32-bit arithmetic inside the step
/// took ≈ 0.9 KB).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Correction {
    /// Added to each encoder reading, modulo 4096.
    angle_counts: [u16; 2],
    /// Added to the pressure and the two load-cell readings, then clamped to 0 … 1023.
    adc_counts: [i16; 3],
}

impl Correction {
    /// The correction of a record (valid or not: the values' range is the caller's check).
    pub const fn new(record: &CalibrationRecord) -> Correction {
        let n = &CalibrationRecord::NOMINAL;
        let rev = AS5600_COUNTS_PER_REV;
        let (z, nz) = (record.angle_zero_counts, n.angle_zero_counts);
        Correction {
            angle_counts: [
                (nz[0] + rev - z[0] % rev) % rev,
                (nz[1] + rev - z[1] % rev) % rev,
            ],
            adc_counts: [
                n.pressure_zero_adc as i16 - record.pressure_zero_adc as i16,
                n.force_zero_adc[0] as i16 - record.force_zero_adc[0] as i16,
                n.force_zero_adc[1] as i16 - record.force_zero_adc[1] as i16,
            ],
        }
    }

    /// Corrects the sample in place: encoder counts modulo 4096 and ADC counts clamped to
    /// 0 … 1023 (a reading above 1023, which a 10-bit ADC does not give, first to 1023);
    /// [`READ_FAILED`] stays. In place: on the ATmega2560 a sample passed and returned by
    /// value costs two `memcpy` calls of its 10 bytes.
    #[inline(never)]
    pub fn apply(&self, out: &mut SensorSample) {
        let angle = |c: &mut u16, d: u16| {
            if *c != READ_FAILED {
                *c = c.wrapping_add(d) & (AS5600_COUNTS_PER_REV - 1);
            }
        };
        angle(&mut out.angle_counts[0], self.angle_counts[0]);
        angle(&mut out.angle_counts[1], self.angle_counts[1]);
        let adc = |raw: &mut u16, d: i16| {
            if *raw != READ_FAILED {
                *raw = ((*raw).min(ADC_MAX) as i16 + d).clamp(0, ADC_MAX as i16) as u16;
            }
        };
        adc(&mut out.pressure_adc, self.adc_counts[0]);
        adc(&mut out.force_adc[0], self.adc_counts[1]);
        adc(&mut out.force_adc[1], self.adc_counts[2]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correction_moves_each_reading_to_the_nominal_zero() {
        let r = CalibrationRecord {
            angle_zero_counts: [1100, 4090],
            pressure_zero_adc: 110,
            force_zero_adc: [500, 530],
        };
        let c = Correction::new(&r);
        let at_zero = SensorSample {
            angle_counts: r.angle_zero_counts,
            pressure_adc: r.pressure_zero_adc,
            force_adc: r.force_zero_adc,
        };
        let n = CalibrationRecord::NOMINAL;
        let corrected = |c: &Correction, mut s: SensorSample| {
            c.apply(&mut s);
            s
        };
        let z = corrected(&c, at_zero);
        assert_eq!(z.angle_counts, n.angle_zero_counts);
        assert_eq!(z.pressure_adc, n.pressure_zero_adc);
        assert_eq!(z.force_adc, n.force_zero_adc);
        // 10 counts of flexion past a zero of 4090 wrap to 4; ADC clamps at the rails.
        let c2 = corrected(
            &c,
            SensorSample {
                angle_counts: [READ_FAILED, 4],
                pressure_adc: 1023,
                force_adc: [0, READ_FAILED],
            },
        );
        assert_eq!(c2.angle_counts, [READ_FAILED, 1034]);
        assert_eq!(c2.pressure_adc, 1015);
        assert_eq!(c2.force_adc, [12, READ_FAILED]);
        // The nominal record corrects nothing.
        let same = SensorSample {
            angle_counts: [7, 4095],
            pressure_adc: 0,
            force_adc: [1023, 511],
        };
        assert_eq!(corrected(&Correction::new(&n), same), same);
    }

    #[test]
    fn a_frame_of_readings_converts_to_the_wire_units_and_keeps_no_reading() {
        use kneexo_protocol::{Actuators, FaultFlags, LegTelemetry, LinkCounters, Mode, Phase};
        let leg = |angle, velocity, force| LegTelemetry {
            knee_angle_mrad: angle,
            knee_velocity_mrad_s: velocity,
            cylinder_force_dn: force,
            phase: Phase::Charged,
        };
        let frame = || Telemetry {
            time_us: 0,
            legs: [leg(0, 0, 0); 2],
            manifold_pressure_pa: 0,
            actuators: Actuators::SAFE,
            mode: Mode::Assisted,
            armed: true,
            faults: FaultFlags::NONE,
            worst_step_us: 0,
            mean_step_us: 0,
            overruns: 0,
            link: LinkCounters::default(),
        };
        let wire = *Scaling::new(&SensorCalibration::DEFAULT).wire();
        for (counts, adc, pressure_adc) in [(0, 0, 0), (1_000, 1_023, 700), (-2_047, 512, 1_023)] {
            let mut t = frame();
            t.legs = [leg(counts, 0, adc), leg(NO_READING, NO_READING, NO_READING)];
            t.manifold_pressure_pa = pressure_adc;
            let velocity = counts as i32 * 321;
            let readings = Readings {
                velocities: [velocity, 77],
                mean: crate::timing::Mean {
                    sum_us: 2_999,
                    steps: 10,
                },
            };
            wire.convert(&mut t, &readings);
            assert_eq!(t.mean_step_us, 299);
            // Each reading converted as the step once did it.
            assert_eq!(
                t.legs[0],
                leg(
                    mrad_from_counts(counts),
                    crate::detect::mrad_s_from_velocity(velocity),
                    wire.force_wire_dn(adc as u16)
                )
            );
            assert_eq!(t.legs[1], leg(NO_READING, NO_READING, NO_READING));
            assert_eq!(
                t.manifold_pressure_pa,
                wire.pressure_wire_pa(pressure_adc as u16)
            );
        }
        let mut t = frame();
        t.manifold_pressure_pa = RAW_NO_READING_PA;
        wire.convert(&mut t, &Readings::default());
        assert_eq!(t.mean_step_us, 0, "no step");
        assert_eq!(t.manifold_pressure_pa, NO_READING_PA);
    }

    #[test]
    fn the_affine_scaling_agrees_with_the_calibration_over_every_count() {
        let cal = SensorCalibration::DEFAULT;
        let s = Scaling::new(&cal);
        for adc in 0..=ADC_MAX {
            let p = cal.pressure_pa_from_adc(adc);
            let f = cal.force_n_from_adc(adc);
            assert!(
                (s.pressure_pa(adc) - p).abs() <= 1e-6 * p.abs() + 0.1,
                "{adc}"
            );
            assert!((s.force_n(adc) - f).abs() <= 1e-3, "{adc}");
        }
    }

    #[test]
    fn integer_telemetry_units_agree_with_the_float_conversions() {
        let s = Scaling::new(&SensorCalibration::DEFAULT);
        for adc in 0..=ADC_MAX {
            let pa = s.pressure_pa(adc).max(0.0);
            assert!(
                (s.wire().pressure_wire_pa(adc) as f32 - pa).abs() <= 2.0,
                "{adc}"
            );
            let dn = s.force_n(adc) * 10.0;
            assert!(
                (s.wire().force_wire_dn(adc) as f32 - dn).abs() <= 1.5,
                "{adc}"
            );
        }
        for counts in -2047i16..=2048 {
            let mrad = counts as f32 * ANGLE_LSB_RAD * 1e3;
            assert!(
                (mrad_from_counts(counts) as f32 - mrad).abs() <= 1.0,
                "{counts}"
            );
        }
    }

    #[test]
    fn pressure_thresholds_in_counts_are_exact() {
        let s = Scaling::new(&SensorCalibration::DEFAULT);
        for pa in [0.0, 101_325.0, 411_325.0, 421_325.0, 651_325.0, 2e6] {
            let c = s.pressure_adc_at_or_above(pa);
            assert!(c > ADC_MAX || s.pressure_pa(c) >= pa, "{pa}");
            assert!(c == 0 || s.pressure_pa(c - 1) < pa, "{pa}");
        }
        assert_eq!(s.pressure_adc_at_or_above(2e6), ADC_MAX + 1);
    }

    #[test]
    fn pressure_thresholds_are_exact_at_every_count_edge() {
        let s = Scaling::new(&SensorCalibration::DEFAULT);
        for adc in 0..=ADC_MAX {
            let edge = s.pressure_pa(adc);
            for pa in [edge - 0.5, edge, edge + 0.5, edge.ceil(), edge.floor()] {
                let c = s.pressure_adc_at_or_above(pa);
                assert!(c > ADC_MAX || s.pressure_pa(c) >= pa, "{pa}");
                assert!(c == 0 || s.pressure_pa(c - 1) < pa, "{pa}");
            }
        }
        // No reading is at or above infinity; every one is above −∞; NaN compares false,
        // so the settling never moves from its first guess, count 0.
        assert_eq!(s.pressure_adc_at_or_above(f32::INFINITY), ADC_MAX + 1);
        assert_eq!(s.pressure_adc_at_or_above(f32::NEG_INFINITY), 0);
        assert_eq!(s.pressure_adc_at_or_above(f32::NAN), 0);
    }

    #[test]
    fn integer_angles_agree_with_the_calibration_over_every_count() {
        for direction in [1, -1] {
            let cal = SensorCalibration {
                angle_direction: direction,
                ..SensorCalibration::DEFAULT
            };
            let s = Scaling::new(&cal);
            for counts in 0..AS5600_COUNTS_PER_REV {
                let rad = cal.angle_rad_from_counts(counts);
                let got = s.measure(&SensorSample {
                    angle_counts: [counts; 2],
                    ..SensorSample::default()
                });
                assert!((got.angle_rad[0] - rad).abs() < 1e-5, "{counts}: {rad}");
            }
        }
    }
}

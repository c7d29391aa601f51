//! The sensors as the firmware reads them: AS5600 12-bit angle per knee, the manifold
//! pressure transducer on the 10-bit ADC, a load cell per cylinder on the 10-bit ADC.
//! Scaling and quantisation are `kneexo_protocol::sensor::SensorCalibration`'s (shared with
//! the firmware); Gaussian noise is added in SI before quantisation, drawn from the plant's
//! seeded RNG (five draws per sample, always, so the sequence does not depend on the values).
//!
//! Sensor faults act on the counts, in the order they were injected:
//! offset adds counts (encoder counts wrap at 4096, ADC counts clamp to 0..1023), noisy adds
//! Gaussian counts, stuck repeats the previous sample's value, disconnected reads 0 on an ADC
//! and [`READ_FAILED`] on an encoder.

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::{ADC_MAX, AS5600_COUNTS_PER_REV};
use kneexo_protocol::sim::PlantFault;
use kneexo_protocol::types::Sensor;

use crate::faults::Faults;
use crate::params::SensorParams;
use crate::rng::Rng;

use kneexo_protocol::plant::READ_FAILED;

/// The true values the sensors measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Knee angles, rad (left, right).
    pub angle_rad: [f64; 2],
    /// Manifold pressure, absolute Pa.
    pub manifold_pa: f64,
    /// Cylinder forces, N (left, right).
    pub force_n: [f64; 2],
}

/// One sample of all five sensors, with noise and faults.
pub fn read(
    params: &SensorParams,
    truth: &Truth,
    faults: &Faults,
    rng: &mut Rng,
    last: &SensorSample,
) -> SensorSample {
    let cal = &params.calibration;
    let mut noise = [0.0; 5];
    for n in &mut noise {
        *n = rng.gaussian();
    }
    let angle = |i: usize| {
        cal.counts_from_angle_rad((truth.angle_rad[i] + params.angle_noise_rad * noise[i]) as f32)
    };
    let force = |i: usize| {
        cal.adc_from_force_n((truth.force_n[i] + params.force_noise_n * noise[3 + i]) as f32)
    };
    let raw = SensorSample {
        angle_counts: [angle(0), angle(1)],
        pressure_adc: cal
            .adc_from_pressure_pa((truth.manifold_pa + params.pressure_noise_pa * noise[2]) as f32),
        force_adc: [force(0), force(1)],
    };
    if faults.active().is_empty() {
        return raw;
    }
    SensorSample {
        angle_counts: [
            apply(
                Sensor::AngleLeft,
                raw.angle_counts[0],
                last.angle_counts[0],
                faults,
                rng,
            ),
            apply(
                Sensor::AngleRight,
                raw.angle_counts[1],
                last.angle_counts[1],
                faults,
                rng,
            ),
        ],
        pressure_adc: apply(
            Sensor::Pressure,
            raw.pressure_adc,
            last.pressure_adc,
            faults,
            rng,
        ),
        force_adc: [
            apply(
                Sensor::ForceLeft,
                raw.force_adc[0],
                last.force_adc[0],
                faults,
                rng,
            ),
            apply(
                Sensor::ForceRight,
                raw.force_adc[1],
                last.force_adc[1],
                faults,
                rng,
            ),
        ],
    }
}

fn apply(sensor: Sensor, raw: u16, last: u16, faults: &Faults, rng: &mut Rng) -> u16 {
    let encoder = matches!(sensor, Sensor::AngleLeft | Sensor::AngleRight);
    let shift = |value: u16, by: i64| -> u16 {
        if encoder {
            (i64::from(value) + by).rem_euclid(i64::from(AS5600_COUNTS_PER_REV)) as u16
        } else {
            (i64::from(value) + by).clamp(0, i64::from(ADC_MAX)) as u16
        }
    };
    let mut value = raw;
    for fault in faults.sensor_faults(sensor) {
        value = match *fault {
            PlantFault::SensorOffset { offset_counts, .. } => {
                shift(value, i64::from(offset_counts))
            }
            PlantFault::SensorNoisy { sigma_counts, .. } => shift(
                value,
                (f64::from(sigma_counts) * rng.gaussian()).round() as i64,
            ),
            PlantFault::SensorStuck { .. } => last,
            PlantFault::SensorDisconnected { .. } => {
                if encoder {
                    READ_FAILED
                } else {
                    0
                }
            }
            _ => value,
        };
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use kneexo_protocol::units::pa_from_bar_gauge;

    fn truth() -> Truth {
        Truth {
            angle_rad: [0.0, 1.0],
            manifold_pa: pa_from_bar_gauge(3.2),
            force_n: [0.0, 150.0],
        }
    }

    #[test]
    fn noiseless_reading_is_the_calibration_of_the_truth() {
        let mut p = Params::default().sensors;
        p.angle_noise_rad = 0.0;
        p.pressure_noise_pa = 0.0;
        p.force_noise_n = 0.0;
        let s = read(
            &p,
            &truth(),
            &Faults::default(),
            &mut Rng::new(1),
            &SensorSample::default(),
        );
        let cal = p.calibration;
        assert_eq!(s.angle_counts, [1024, cal.counts_from_angle_rad(1.0)]);
        assert_eq!(
            s.pressure_adc,
            cal.adc_from_pressure_pa(pa_from_bar_gauge(3.2) as f32)
        );
        assert_eq!(s.force_adc[0], 512);
    }

    #[test]
    fn faults_offset_stick_and_disconnect() {
        let p = Params::default().sensors;
        let mut f = Faults::default();
        f.schedule(
            0.0,
            PlantFault::SensorOffset {
                sensor: Sensor::AngleLeft,
                offset_counts: -2000,
            },
        )
        .unwrap();
        f.schedule(
            0.0,
            PlantFault::SensorDisconnected {
                sensor: Sensor::Pressure,
            },
        )
        .unwrap();
        f.schedule(
            0.0,
            PlantFault::SensorDisconnected {
                sensor: Sensor::AngleRight,
            },
        )
        .unwrap();
        f.schedule(
            0.0,
            PlantFault::SensorStuck {
                sensor: Sensor::ForceRight,
            },
        )
        .unwrap();
        f.activate_due(0.0);
        let last = SensorSample {
            force_adc: [0, 777],
            ..SensorSample::default()
        };
        let s = read(&p, &truth(), &f, &mut Rng::new(1), &last);
        // 1024 − 2000 wraps to 3120 (± the half-count noise).
        assert!(
            (3115..=3125).contains(&s.angle_counts[0]),
            "{}",
            s.angle_counts[0]
        );
        assert_eq!(s.pressure_adc, 0);
        assert_eq!(s.angle_counts[1], READ_FAILED);
        assert_eq!(s.force_adc[1], 777);
    }
}

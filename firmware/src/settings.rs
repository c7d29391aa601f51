//! The controller's configuration: the wire [`Config`], validated against the hard ceilings
//! of [`crate::limits`] and the ranges below, and converted once into the `f32`/µs values
//! the control step uses.
//!
//! Defaults ([`DEFAULT_CONFIG`]) and why:
//!
//! | parameter | default | reason |
//! | --- | --- | --- |
//! | pressure setpoint | 3.2 bar gauge (421 325 Pa) | the paper's experiment |
//! | hysteresis | 0.1 bar (10 000 Pa) | ≈ 8 ADC counts; the pump restarts below 3.1 bar |
//! | seated angle | 1222 mrad (70°) | seated knees sit at 90–107° (the seated range the plant model allows, plant-sim/README.md); margin for posture |
//! | standing angle | 262 mrad (15°) | standing knee ≈ 0°; margin for sway and mounting |
//! | rise velocity | 524 mrad/s (30°/s) | a 1.5–2.3 s rise over ~100° peaks at 80–125°/s; 30°/s is reached ≈ 0.35 s in, still seated; ≫ filtered encoder noise (≈ 50 mrad/s) |
//! | dwell | 200 ms | rejects sway and noise; small against a 1.5 s transfer |
//! | air return | 500 ms | cylinder air flows back through one MHE2 in ~0.1 s; margin |
//! | velocity filter | 30 ms | first-order low-pass on the 1 kHz difference quotient |
//! | heartbeat timeout | 250 ms | `handshake::DEFAULT_HEARTBEAT_TIMEOUT_MS` |
//! | telemetry period | 10 ms | the wire specification's default; 0 = off, 1 ms = as fast as the link takes (see [`Settings::telemetry_period_us`]) |

use kneexo_protocol::handshake::{
    DEFAULT_HEARTBEAT_TIMEOUT_MS, MAX_HEARTBEAT_TIMEOUT_MS, MIN_HEARTBEAT_TIMEOUT_MS,
};
use kneexo_protocol::units::ATMOSPHERE_PA_F32;
use kneexo_protocol::{Config, NackReason, Thresholds};

use crate::CONTROL_PERIOD_US;
use crate::limits::{KNEE_MAX_MRAD, SETPOINT_CEILING_PA};
use crate::measure::ANGLE_LSB_RAD;

/// The control period, s.
const CONTROL_PERIOD_S: f32 = CONTROL_PERIOD_US as f32 * 1e-6;

/// The boot configuration.
pub const DEFAULT_CONFIG: Config = Config {
    pressure_setpoint_pa: 421_325,
    pressure_hysteresis_pa: 10_000,
    thresholds: Thresholds {
        seated_angle_mrad: 1_222,
        standing_angle_mrad: 262,
        rise_velocity_mrad_s: 524,
        dwell_ms: 200,
        air_return_ms: 500,
        velocity_filter_ms: 30,
    },
    heartbeat_timeout_ms: DEFAULT_HEARTBEAT_TIMEOUT_MS,
    telemetry_period_ms: 10,
};

/// Smallest hysteresis, Pa: two ADC counts of the pressure transducer (1.22 kPa each).
pub const MIN_HYSTERESIS_PA: u32 = 2_500;
/// Largest hysteresis, Pa (1 bar).
pub const MAX_HYSTERESIS_PA: u32 = 100_000;
/// Smallest gap between the seated and the standing angle, mrad (10°).
pub const MIN_POSTURE_GAP_MRAD: i16 = 175;
/// Smallest rise-velocity threshold, mrad/s: below it filtered encoder noise could start a
/// torque phase in a seated user.
pub const MIN_RISE_VELOCITY_MRAD_S: i16 = 100;
/// Range of the dwell time, ms.
pub const DWELL_RANGE_MS: (u16, u16) = (10, 2_000);
/// Range of the air-return time, ms.
pub const AIR_RETURN_RANGE_MS: (u16, u16) = (50, 5_000);
/// Range of the velocity-filter time constant, ms.
pub const VELOCITY_FILTER_RANGE_MS: (u16, u16) = (5, 500);

/// Fractional bits of the fixed-point knee velocity (encoder counts per control period).
pub const VELOCITY_FRAC_BITS: u32 = 12;
/// Fractional bits of the velocity filter's gain.
pub const ALPHA_FRAC_BITS: u32 = 10;

/// A validated configuration in the units the control step uses: integers on the hot
/// path (soft-float costs ~130 cycles an operation on the AVR), absolute Pa for the
/// pressures (turned into ADC counts with the calibration by [`crate::pump::PressureBand`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    config: Config,
    /// Pressure setpoint, absolute Pa.
    pub setpoint_pa: f32,
    /// Setpoint less the hysteresis, absolute Pa: below it a charged leg tops up.
    pub top_up_pa: f32,
    /// Seated threshold, encoder counts from straight.
    pub seated_counts: i16,
    /// Standing threshold, encoder counts from straight.
    pub standing_counts: i16,
    /// Rise threshold: extension per control period, counts with [`VELOCITY_FRAC_BITS`].
    pub rise_per_period: i32,
    /// Dwell, µs.
    pub dwell_us: u64,
    /// Air-return time, µs.
    pub air_return_us: u64,
    /// Velocity-filter time constant, µs.
    pub velocity_filter_us: u32,
    /// The filter's gain `dt/(τ+dt)` for one control period, [`ALPHA_FRAC_BITS`].
    pub velocity_alpha: i32,
    /// Heartbeat timeout, µs.
    pub heartbeat_timeout_us: u64,
    /// Telemetry period, µs; 0: off. Every period is valid, the shortest, 1 ms, being one
    /// frame per control tick: a period shorter than the link can carry is harmless, since
    /// telemetry is paced by the transmit ring (`crate::outbox`) — a frame the link has no room
    /// for waits for a later tick and none is dropped — so 1 ms means "as fast as the link
    /// takes" (≈ 330 frames/s at 115 200 baud). Frames also go out on every state change,
    /// whatever the period.
    ///
    /// On the ATmega2560 framing one telemetry frame takes longer than a quiet control step
    /// (firmware/README.md, "Step time"): framed in the step (the default) a short period
    /// overruns the 1 ms control period; with deferred framing (the board firmware) the step
    /// stays inside the period and a short period is paced by the board's framing instead.
    /// Cortex-M and the host are not affected.
    pub telemetry_period_us: u64,
}

impl Settings {
    /// The boot settings, from [`DEFAULT_CONFIG`].
    pub const DEFAULT: Settings = Settings::convert(DEFAULT_CONFIG);

    /// Validates a configuration: `AboveCeiling` for a value beyond a hard ceiling,
    /// `InvalidValue` for one outside its range or inconsistent with another.
    pub fn new(config: Config) -> Result<Settings, NackReason> {
        let t = &config.thresholds;
        if config.pressure_setpoint_pa > SETPOINT_CEILING_PA
            || config.heartbeat_timeout_ms > MAX_HEARTBEAT_TIMEOUT_MS
        {
            return Err(NackReason::AboveCeiling);
        }
        let in_range = |v: u16, (lo, hi): (u16, u16)| (lo..=hi).contains(&v);
        let valid = (MIN_HYSTERESIS_PA..=MAX_HYSTERESIS_PA)
            .contains(&config.pressure_hysteresis_pa)
            && config.pressure_setpoint_pa > ATMOSPHERE_WHOLE_PA + config.pressure_hysteresis_pa
            && t.standing_angle_mrad >= 0
            && t.seated_angle_mrad <= KNEE_MAX_MRAD
            && t.seated_angle_mrad - t.standing_angle_mrad >= MIN_POSTURE_GAP_MRAD
            && t.rise_velocity_mrad_s >= MIN_RISE_VELOCITY_MRAD_S
            && in_range(t.dwell_ms, DWELL_RANGE_MS)
            && in_range(t.air_return_ms, AIR_RETURN_RANGE_MS)
            && in_range(t.velocity_filter_ms, VELOCITY_FILTER_RANGE_MS)
            && config.heartbeat_timeout_ms >= MIN_HEARTBEAT_TIMEOUT_MS;
        if valid {
            Ok(Settings::convert(config))
        } else {
            Err(NackReason::InvalidValue)
        }
    }

    /// The configuration these settings came from.
    pub const fn config(&self) -> Config {
        self.config
    }

    const fn convert(config: Config) -> Settings {
        let t = config.thresholds;
        let tau_us = t.velocity_filter_ms as u32 * 1_000;
        Settings {
            config,
            setpoint_pa: config.pressure_setpoint_pa as f32,
            top_up_pa: config.pressure_setpoint_pa as f32 - config.pressure_hysteresis_pa as f32,
            seated_counts: counts_from_mrad(t.seated_angle_mrad),
            standing_counts: counts_from_mrad(t.standing_angle_mrad),
            rise_per_period: (t.rise_velocity_mrad_s as f32 * 1e-3 * CONTROL_PERIOD_S
                / ANGLE_LSB_RAD
                * (1u32 << VELOCITY_FRAC_BITS) as f32) as i32,
            dwell_us: (t.dwell_ms as u32 * 1_000) as u64,
            air_return_us: (t.air_return_ms as u32 * 1_000) as u64,
            velocity_filter_us: tau_us,
            velocity_alpha: velocity_alpha(t.velocity_filter_ms),
            heartbeat_timeout_us: (config.heartbeat_timeout_ms as u32 * 1_000) as u64,
            telemetry_period_us: (config.telemetry_period_ms as u32 * 1_000) as u64,
        }
    }
}

/// The atmosphere in whole Pa (exact: 101 325 Pa), for comparisons with the wire's
/// integer pressures (at validation they are below 2^24, so this is the `f32` comparison).
const ATMOSPHERE_WHOLE_PA: u32 = ATMOSPHERE_PA_F32 as u32;

/// Encoder counts per mrad with 20 fractional bits, rounded (4096 / 2000π).
const COUNTS_PER_MRAD_Q20: u32 = (1e-3 / ANGLE_LSB_RAD * (1u32 << 20) as f32 + 0.5) as u32;

/// Encoder counts, rounded, for an angle in `0..=KNEE_MAX_MRAD` mrad (the range validation
/// allows), in integers: soft-float made this ≈ 50 µs of a `Configure` on the ATmega2560.
/// Equal to `(mrad · 10⁻³ / ANGLE_LSB_RAD + 0.5) as i16` in `f32` over that range (tested).
const fn counts_from_mrad(mrad: i16) -> i16 {
    ((mrad as u32 * COUNTS_PER_MRAD_Q20 + (1 << 19)) >> 20) as i16
}

/// The velocity filter's gain `dt/(τ+dt)` for one control period (1 ms), rounded, with
/// [`ALPHA_FRAC_BITS`], for τ in ms: `(2¹¹ + τ + 1) / (2 (τ + 1))` in 16 bits, equal to the
/// rounded `2¹⁰ · 1000 / (1000 τ + 1000)` (tested over the valid range; no quotient there
/// ends in exactly one half).
const fn velocity_alpha(tau_ms: u16) -> i32 {
    let periods = tau_ms + 1;
    ((2 * (1 << ALPHA_FRAC_BITS) + periods) / (2 * periods)) as i32
}

impl Default for Settings {
    fn default() -> Self {
        Settings::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kneexo_protocol::units;

    #[test]
    fn defaults_are_valid_and_match_the_paper() {
        assert_eq!(Settings::new(DEFAULT_CONFIG), Ok(Settings::DEFAULT));
        assert_eq!(
            DEFAULT_CONFIG.pressure_setpoint_pa,
            units::wire_pa_from_bar_gauge(3.2)
        );
        assert!((units::rad_from_deg(70.0) * 1e3 - 1_222.0).abs() < 1.0);
        assert!((units::rad_from_deg(15.0) * 1e3 - 262.0).abs() < 1.0);
        assert!((units::rad_from_deg(30.0) * 1e3 - 524.0).abs() < 1.0);
    }

    #[test]
    fn integer_thresholds_match_the_configured_values() {
        let s = Settings::DEFAULT;
        let lsb_mrad = ANGLE_LSB_RAD * 1e3;
        assert!((s.seated_counts as f32 * lsb_mrad - 1_222.0).abs() <= lsb_mrad / 2.0);
        assert!((s.standing_counts as f32 * lsb_mrad - 262.0).abs() <= lsb_mrad / 2.0);
        let rise_mrad_s = s.rise_per_period as f32 / 4096.0 * lsb_mrad / CONTROL_PERIOD_S;
        assert!((rise_mrad_s - 524.0).abs() < 1.0, "{rise_mrad_s}");
        let alpha = s.velocity_alpha as f32 / 1024.0;
        assert!((alpha - 1.0 / 31.0).abs() < 0.001, "{alpha}");
    }

    #[test]
    fn integer_conversions_equal_the_float_formulas_over_every_valid_value() {
        for mrad in 0..=KNEE_MAX_MRAD {
            let float = (mrad as f32 * 1e-3 / ANGLE_LSB_RAD + 0.5) as i16;
            assert_eq!(counts_from_mrad(mrad), float, "{mrad} mrad");
        }
        let (lo, hi) = VELOCITY_FILTER_RANGE_MS;
        for tau_ms in lo..=hi {
            let tau_us = tau_ms as u32 * 1_000;
            let period = CONTROL_PERIOD_US;
            let rounded =
                ((1u32 << ALPHA_FRAC_BITS) * period + (tau_us + period) / 2) / (tau_us + period);
            assert_eq!(velocity_alpha(tau_ms), rounded as i32, "{tau_ms} ms");
        }
    }

    #[test]
    fn the_setpoint_must_exceed_the_atmosphere_by_the_hysteresis() {
        let mut c = DEFAULT_CONFIG;
        c.pressure_hysteresis_pa = 10_000;
        c.pressure_setpoint_pa = 111_325;
        assert_eq!(Settings::new(c), Err(NackReason::InvalidValue));
        c.pressure_setpoint_pa = 111_326;
        assert!(Settings::new(c).is_ok());
    }

    #[test]
    fn setpoint_and_heartbeat_above_their_ceilings_are_refused() {
        let mut c = DEFAULT_CONFIG;
        c.pressure_setpoint_pa = SETPOINT_CEILING_PA + 1;
        assert_eq!(Settings::new(c), Err(NackReason::AboveCeiling));
        c.pressure_setpoint_pa = SETPOINT_CEILING_PA;
        assert!(Settings::new(c).is_ok());
        let mut c = DEFAULT_CONFIG;
        c.heartbeat_timeout_ms = MAX_HEARTBEAT_TIMEOUT_MS + 1;
        assert_eq!(Settings::new(c), Err(NackReason::AboveCeiling));
    }

    #[test]
    fn inconsistent_values_are_invalid() {
        let cases: [fn(&mut Config); 9] = [
            |c| c.pressure_hysteresis_pa = 0,
            |c| c.pressure_setpoint_pa = 105_000,
            |c| c.thresholds.standing_angle_mrad = c.thresholds.seated_angle_mrad,
            |c| c.thresholds.seated_angle_mrad = KNEE_MAX_MRAD + 1,
            |c| c.thresholds.rise_velocity_mrad_s = 0,
            |c| c.thresholds.dwell_ms = 0,
            |c| c.thresholds.velocity_filter_ms = 0,
            |c| c.heartbeat_timeout_ms = MIN_HEARTBEAT_TIMEOUT_MS - 1,
            |c| c.pressure_hysteresis_pa = MAX_HYSTERESIS_PA + 1,
        ];
        for (i, edit) in cases.iter().enumerate() {
            let mut c = DEFAULT_CONFIG;
            edit(&mut c);
            assert_eq!(Settings::new(c), Err(NackReason::InvalidValue), "case {i}");
        }
    }

    #[test]
    fn telemetry_period_zero_is_off_and_one_ms_is_the_shortest() {
        for (ms, us) in [(0u16, 0u64), (1, 1_000), (4, 4_000), (u16::MAX, 65_535_000)] {
            let mut c = DEFAULT_CONFIG;
            c.telemetry_period_ms = ms;
            let s = Settings::new(c).unwrap_or_else(|e| panic!("{ms} ms refused: {e:?}"));
            assert_eq!(s.telemetry_period_us, us, "{ms} ms");
        }
    }
}

//! What the state machine knows about a knee: its angle, a filtered numerical derivative of
//! it (the paper: "knee angular velocity derived through knee angle numerical
//! differentiation") and a debounced posture.
//!
//! Everything is in encoder counts and fixed point, so that the 1 kHz step needs no
//! soft-float on the AVR. The velocity is the per-period difference of the angle through a
//! first-order low-pass with the configured time constant τ, `v += α · (Δθ − v)`,
//! `α = dt/(τ+dt)`; `v` is in counts per control period with
//! [`crate::settings::VELOCITY_FRAC_BITS`] fractional bits. The posture
//! is the zone the angle is in (seated above the seated threshold, standing below the
//! standing threshold, between otherwise), taken over only after the angle stayed in that
//! zone for the dwell time; [`KneeState::became`] marks the step it changes.

use crate::CONTROL_PERIOD_US;
use crate::measure::ANGLE_LSB_RAD;
use crate::settings::{ALPHA_FRAC_BITS, Settings, VELOCITY_FRAC_BITS};

/// Largest per-period angle step the filter takes, counts: far beyond any knee (the
/// supervisor faults a jump long before), and it keeps the fixed-point products in `i32`.
const MAX_STEP_COUNTS: i32 = 127;
/// The filter's input bound in fixed point.
const MAX_RAW: i32 = MAX_STEP_COUNTS << VELOCITY_FRAC_BITS;

/// rad/s of one unit of the fixed-point velocity.
const RAD_S_PER_UNIT: f32 =
    ANGLE_LSB_RAD * 1e6 / (CONTROL_PERIOD_US as f32 * (1u32 << VELOCITY_FRAC_BITS) as f32);

/// A debounced posture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Posture {
    /// Not yet settled in any zone (after boot or a sensor reset).
    #[default]
    Unknown,
    /// Knee flexed beyond the seated threshold.
    Seated,
    /// Between the two thresholds.
    Between,
    /// Knee extended beyond the standing threshold.
    Standing,
}

/// One step's view of a knee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct KneeState {
    /// Knee angle, encoder counts from straight, flexion positive.
    pub angle_counts: i16,
    /// Filtered velocity, counts per control period in fixed point, flexion positive.
    pub velocity: i32,
    /// Debounced posture.
    pub posture: Posture,
    /// The posture this step changed to, if it did.
    pub became: Option<Posture>,
}

impl KneeState {
    /// Whether a seated knee extends faster than the rise threshold.
    pub fn rising(&self, settings: &Settings) -> bool {
        self.posture == Posture::Seated && -self.velocity >= settings.rise_per_period
    }

    /// The angle, rad.
    pub fn angle_rad(&self) -> f32 {
        self.angle_counts as f32 * ANGLE_LSB_RAD
    }

    /// The filtered velocity, rad/s.
    pub fn velocity_rad_s(&self) -> f32 {
        self.velocity as f32 * RAD_S_PER_UNIT
    }
}

/// A filtered velocity ([`KneeState::velocity`]) in mrad/s (the telemetry's unit),
/// saturated, without soft-float.
pub fn mrad_s_from_velocity(velocity: i32) -> i16 {
    // The factor with 14 fractional bits; the clamp keeps the product in 32 bits and
    // saturates the result.
    const FACTOR_Q14: i32 = (RAD_S_PER_UNIT * 1e3 * 16_384.0 + 0.5) as i32;
    const LIMIT: i32 = (i16::MAX as i32) * 16_384 / FACTOR_Q14;
    ((velocity.clamp(-LIMIT, LIMIT) * FACTOR_Q14) >> 14) as i16
}

/// The estimator of one knee.
#[derive(Debug, Clone, Copy)]
pub struct Knee {
    last: Option<(u64, i16)>,
    velocity: i32,
    posture: Posture,
    zone: Posture,
    zone_since_us: u64,
}

impl Default for Knee {
    fn default() -> Self {
        Self::new()
    }
}

impl Knee {
    /// No history yet.
    pub const fn new() -> Knee {
        Knee {
            last: None,
            velocity: 0,
            posture: Posture::Unknown,
            zone: Posture::Unknown,
            zone_since_us: 0,
        }
    }

    /// Forgets the history (after the encoder was implausible).
    pub fn reset(&mut self) {
        *self = Knee::new();
    }

    /// Takes one angle reading, in counts from straight.
    #[inline(always)]
    pub fn update(&mut self, now_us: u64, angle_counts: i16, settings: &Settings) -> KneeState {
        // One subtraction tells whether this reading is later than the last one, and by how
        // much; an earlier one (the clock went back) leaves the history as it is.
        let since_last = self
            .last
            .map(|(then_us, then_counts)| (now_us.overflowing_sub(then_us), then_counts));
        if let Some(((dt_us, false), then_counts)) = since_last
            && dt_us > 0
        {
            let step =
                (angle_counts as i32 - then_counts as i32).clamp(-MAX_STEP_COUNTS, MAX_STEP_COUNTS);
            // The regular period needs no division; other intervals rescale to it.
            let (raw, alpha) = if dt_us == CONTROL_PERIOD_US as u64 {
                (step << VELOCITY_FRAC_BITS, settings.velocity_alpha)
            } else {
                rescaled(step, dt_us, settings)
            };
            self.velocity += (alpha * (raw - self.velocity)) >> ALPHA_FRAC_BITS;
        }
        if !matches!(since_last, Some(((_, true), _))) {
            self.last = Some((now_us, angle_counts));
        }

        let zone = if angle_counts > settings.seated_counts {
            Posture::Seated
        } else if angle_counts < settings.standing_counts {
            Posture::Standing
        } else {
            Posture::Between
        };
        if zone != self.zone {
            self.zone = zone;
            self.zone_since_us = now_us;
        }
        let mut became = None;
        if zone != self.posture && now_us.saturating_sub(self.zone_since_us) >= settings.dwell_us {
            self.posture = zone;
            became = Some(zone);
        }
        KneeState {
            angle_counts,
            velocity: self.velocity,
            posture: self.posture,
            became,
        }
    }
}

/// The filter's input and gain for a step over an interval other than the control
/// period. Out of line: it divides, and it is rare.
#[cold]
#[inline(never)]
fn rescaled(step: i32, dt_us: u64, settings: &Settings) -> (i32, i32) {
    // |step| ≤ 127 and dt ≤ 1 s keep both products inside 32 bits.
    let dt = dt_us.min(1_000_000) as u32;
    let raw = (step << VELOCITY_FRAC_BITS) * CONTROL_PERIOD_US as i32 / dt as i32;
    let tau = settings.velocity_filter_us;
    let alpha = ((1u32 << ALPHA_FRAC_BITS) * dt / (tau + dt)) as i32;
    (raw.clamp(-MAX_RAW, MAX_RAW), alpha)
}

/// Both knees' readings of one step, in one out-of-line call with each knee's update
/// inlined, rather than a call per knee each returning its state (this and the cycle's
/// legs inlined per leg saved ≈ 40 µs a step on the ATmega2560).
#[inline(never)]
pub fn update_both(
    knees: &mut [Knee; 2],
    states: &mut [KneeState; 2],
    now_us: u64,
    angle_counts: [i16; 2],
    settings: &Settings,
) {
    states[0] = knees[0].update(now_us, angle_counts[0], settings);
    states[1] = knees[1].update(now_us, angle_counts[1], settings);
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Settings = Settings::DEFAULT;

    /// Counts for an angle in rad.
    fn counts(rad: f32) -> i16 {
        (rad / ANGLE_LSB_RAD).round() as i16
    }

    #[test]
    fn velocity_follows_a_constant_rate_after_a_few_time_constants() {
        let mut knee = Knee::new();
        let mut state = KneeState::default();
        for ms in 0..300u64 {
            state = knee.update(ms * 1_000, counts(1.8 - 1.0 * ms as f32 * 1e-3), &S);
        }
        let v = state.velocity_rad_s();
        assert!((v + 1.0).abs() < 0.03, "{v}");
    }

    #[test]
    fn posture_changes_after_the_dwell_only() {
        let mut knee = Knee::new();
        let seated = S.seated_counts + 100;
        assert_eq!(knee.update(0, seated, &S).became, None);
        assert_eq!(knee.update(S.dwell_us - 1, seated, &S).became, None);
        let s = knee.update(S.dwell_us, seated, &S);
        assert_eq!(
            (s.posture, s.became),
            (Posture::Seated, Some(Posture::Seated))
        );
        assert_eq!(knee.update(S.dwell_us + 1_000, seated, &S).became, None);
        // A short excursion into the standing zone does not count.
        knee.update(S.dwell_us + 2_000, 0, &S);
        let s = knee.update(S.dwell_us + 3_000, seated, &S);
        assert_eq!((s.posture, s.became), (Posture::Seated, None));
    }

    #[test]
    fn the_regular_period_and_the_general_path_agree() {
        let (mut a, mut b) = (Knee::new(), Knee::new());
        for ms in 0..60u64 {
            let angle = counts(1.0 + 0.02 * ms as f32);
            a.update(ms * 1_000, angle, &S);
            // Same trace, every other time stamp one µs off the period grid.
            b.update(ms * 1_000 + ms % 2, angle, &S);
        }
        let (va, vb) = (a.velocity, b.velocity);
        assert!((va - vb).abs() <= va.abs() / 50, "{va} vs {vb}");
    }

    #[test]
    fn the_integer_velocity_in_mrad_s_matches_and_saturates() {
        for v in [-600_000, -4_000, -1, 0, 1, 2_731, 87_000, 600_000] {
            let k = KneeState {
                velocity: v,
                ..KneeState::default()
            };
            let want = (k.velocity_rad_s() * 1e3).clamp(-32_768.0, 32_767.0);
            assert!(
                (mrad_s_from_velocity(k.velocity) as f32 - want).abs() <= 1.0,
                "{v}: {want}"
            );
        }
    }

    #[test]
    fn extreme_steps_and_times_are_harmless() {
        let mut knee = Knee::new();
        knee.update(5_000, 2_000, &S);
        knee.update(5_001, -2_000, &S);
        knee.update(5_001, 2_000, &S);
        knee.update(4_000, -2_000, &S);
        let s = knee.update(u64::MAX, 2_000, &S);
        assert!(s.velocity.abs() <= MAX_RAW);
    }
}

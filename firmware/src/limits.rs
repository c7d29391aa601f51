//! Hard ceilings and fixed constants of the control law, each with its source.
//!
//! Ceilings come from component limits and are not configurable; a configuration or bench
//! command beyond them is refused with `Nack AboveCeiling`. Pressures are absolute Pa
//! (written as atmosphere + gauge, see `kneexo_protocol::units`); the tests of this module
//! check every literal against the `units` conversions.
//!
//! | limit | value | source |
//! | --- | --- | --- |
//! | manifold trip | 6.0 bar gauge | Festo DMSP-20 pneumatic muscle, max. operating pressure 6 bar (datasheet) |
//! | setpoint ceiling | 5.5 bar gauge | the manifold trip less 0.5 bar for overshoot and sensor error (derived) |
//! | cylinder trip | 8.0 bar gauge | Festo MHE2 valves on the cylinder line, max. 8 bar (datasheet; the DNSU-25 cylinder is rated 10 bar; the paper's 20 Nm is at 8 bar) |
//! | piston area | 490.9 mm² | DNSU-25 bore 25 mm (paper): π·25²/4 |
//! | heartbeat timeout | 150…1000 ms | `kneexo_protocol::handshake` |

use kneexo_protocol::units::{ATMOSPHERE_PA_F32, PA_PER_BAR_F32};

/// Manifold over-pressure trip, absolute Pa: 6.0 bar gauge, the DMSP-20's rating.
pub const MANIFOLD_TRIP_PA: f32 = ATMOSPHERE_PA_F32 + 6.0 * PA_PER_BAR_F32;

/// Highest pressure setpoint a host may configure, absolute Pa (5.5 bar gauge). Also the
/// pressure at which a bench command's pump is cut.
pub const SETPOINT_CEILING_PA: u32 = 651_325;

/// Estimated-cylinder over-pressure trip, gauge Pa: 8 bar, the valves' rating.
pub const CYLINDER_TRIP_PA_GAUGE: f32 = 8.0 * PA_PER_BAR_F32;

/// Piston area of the DNSU-25 cylinder, m² (π · (25 mm)² / 4 = 490.9 mm²).
pub const PISTON_AREA_M2: f32 = core::f32::consts::PI * 0.025 * 0.025 / 4.0;

/// Load-cell force at which the estimated cylinder pressure reaches the trip, N (392.7 N).
pub const CYLINDER_TRIP_FORCE_N: f32 = CYLINDER_TRIP_PA_GAUGE * PISTON_AREA_M2;

/// Knee range of motion, mrad: 0…135° (paper, 2356 mrad). Angle thresholds must lie in it.
pub const KNEE_MAX_MRAD: i16 = 2_356;

/// Plausible encoder angle window, rad: the 0…135° range widened by 10° each way for
/// mounting tolerance (assumed). Outside it the encoder is faulted.
pub const ANGLE_PLAUSIBLE_MIN_RAD: f32 = -10.0 * core::f32::consts::PI / 180.0;
/// Upper end of the plausible encoder window, rad (145°).
pub const ANGLE_PLAUSIBLE_MAX_RAD: f32 = 145.0 * core::f32::consts::PI / 180.0;

/// Fastest plausible knee rotation, rad/s (≈ 1150°/s, above any voluntary movement;
/// assumed). A bigger step between two samples is a jump.
pub const KNEE_RATE_MAX_RAD_S: f32 = 20.0;
/// Largest plausible manifold pressure change between two samples, Pa (1.5 bar; venting a
/// PAM through an MHE2 takes tens of ms, assumed).
pub const PRESSURE_JUMP_PA: f32 = 1.5 * PA_PER_BAR_F32;
/// Largest plausible load-cell change between two samples, N (≈ 5 bar on the piston;
/// assumed).
pub const FORCE_JUMP_N: f32 = 250.0;

/// Pressure-stuck rule: with the pump running into a closed manifold, the reading must rise
/// by more than [`STUCK_PRESSURE_RISE_COUNTS`] within this window, µs (3 s; near 3.2 bar the
/// BD-04A-20L still adds ≈ 0.06 bar/s to both PAMs, paper Eq. 1, i.e. ≈ 14 counts in 3 s).
pub const STUCK_PRESSURE_WINDOW_US: u64 = 3_000_000;
/// See [`STUCK_PRESSURE_WINDOW_US`]; 2 ADC counts ≈ 2.4 kPa.
pub const STUCK_PRESSURE_RISE_COUNTS: u16 = 2;
/// Air-leak rule: a fall of the manifold reading of more than this many counts below the
/// window's first reading (≈ 14.6 kPa, 0.15 bar) with the pump off and both legs holding
/// their air (PAMs and manifold sealed by the check valve and valve 2). Derived from what a
/// healthy sealed volume can show: the transducer's noise (σ ≈ 0.3 count) and quantisation
/// (1 count), a 1-count drift over 2.4 s as the charged air settles; 12 counts is 4.3 σ of
/// the difference of two readings of a transducer as noisy as σ = 2 counts. The hold's
/// top-up starts 0.1 bar (≈ 8 counts) below the setpoint and ends the sealed hold, so only
/// a leak that falls 12 counts before the pump starts (a gross one) is seen here; a slower
/// one shows as no rise while the pump tops up (`PumpNoRise`).
pub const AIR_LEAK_FALL_COUNTS: u16 = 12;
/// The sealed-decay rule's window, µs (3 s, as [`STUCK_PRESSURE_WINDOW_US`]): its first
/// reading is renewed at each window's end, so that a slow fall (the charged air settling,
/// a leak of less than 12 counts in 3 s, which the top-up keeps up with) never adds up, and
/// a swing of the reading within a window (the knee moving the PAMs) counts only as far as
/// it ends below the window's start.
pub const SEALED_WINDOW_US: u64 = 3_000_000;
/// Angle-stuck rule: in the damper (cylinder sealed on its own), a load-cell rise of more
/// than this, N (≈ 2 bar on the piston), needs the piston, hence the knee, to move.
pub const STUCK_ANGLE_FORCE_RISE_N: f32 = 100.0;
/// Angle-stuck rule in torque: the cylinder joined to its PAM and the pump off (the pump's
/// interlock), the joined air's volume grows only as the knee extends. A fall of the
/// manifold reading by more than this many counts (≈ 14.6 kPa, 0.15 bar) together with a
/// fall of the leg's load cell by more than [`TORQUE_STUCK_FORCE_FALL_N`], within
/// [`TORQUE_STUCK_WINDOW_US`] and with the encoder unmoved, needs the knee to move. Neither
/// the fill of the leg's cylinder at the rise (its force rises) nor the air return (the
/// manifold rises) looks like that. 12 counts: as [`AIR_LEAK_FALL_COUNTS`], beyond the
/// transducer's noise. The stand-up extends the joined air from ≈ 3.2 to ≈ 1.9 bar gauge
/// (the plant's calibrated cycle), about 100 counts, so a stuck encoder is found within
/// the first ≈ 10 % of the movement left.
pub const TORQUE_STUCK_PRESSURE_FALL_COUNTS: u16 = 12;
/// See [`TORQUE_STUCK_PRESSURE_FALL_COUNTS`]: the load cell's fall, N. The joined
/// cylinder's pressure is the manifold's, so its force falls by ≈ 0.15 bar × 490.9 mm²
/// = 7.4 N with the 12 counts; 5 N leaves a third of that for seal friction, and is five
/// times the load cell's noise (σ ≈ 1 N).
pub const TORQUE_STUCK_FORCE_FALL_N: f32 = 5.0;
/// See [`TORQUE_STUCK_PRESSURE_FALL_COUNTS`]: the falls count from a reference renewed this
/// often, µs (1 s), so that the joined air's slow settling after the fill (heat exchange
/// with the walls, seconds) does not add up while a knee rests in torque.
pub const TORQUE_STUCK_WINDOW_US: u64 = 1_000_000;
/// See [`STUCK_ANGLE_FORCE_RISE_N`]: the encoder counts as unmoved within this many counts.
pub const STUCK_ANGLE_COUNTS: u16 = 2;

/// Longest continuous pump run before [`kneexo_protocol::Fault::PumpTimeout`], µs (30 s).
/// Filling both PAMs from atmosphere to 3.2 bar takes 2 · 1.8302 s · ln(3.32 / 0.12) ≈ 12.2 s
/// with the BD-04A-20L (paper Eq. 1, derived).
pub const PUMP_TIMEOUT_US: u64 = 30_000_000;
/// Time valve P vents the pump line before the pump may restart, µs (250 ms, assumed; the
/// paper: a pump restarting against back-pressure stalls).
pub const PUMP_VENT_US: u64 = 250_000;
/// Switching time of a leg valve, µs: the paper's five solenoid valves are identical and
/// monostable and move between '1' and '2' in about 2 ms ("Pneumatic circuit"). A leg moves
/// its second valve only this long after its first (`crate::cycle`), so that the first has
/// arrived.
pub const VALVE_SWITCH_US: u64 = 2_000;
/// Time of the "release all" phase at arming, µs (1 s, assumed: the PAMs vent through two
/// MHE2 valves in well under a second).
pub const RELEASE_ALL_US: u64 = 1_000_000;

#[cfg(test)]
mod tests {
    use super::*;
    use kneexo_protocol::units;

    #[test]
    fn pressure_literals_match_the_units_conversions() {
        assert_eq!(units::wire_pa_from_bar_gauge(5.5), SETPOINT_CEILING_PA);
        assert_eq!(MANIFOLD_TRIP_PA, units::pa_from_bar_gauge_f32(6.0));
        assert!(SETPOINT_CEILING_PA as f32 + 0.4e5 < MANIFOLD_TRIP_PA);
    }

    #[test]
    fn piston_area_and_cylinder_trip_force() {
        assert!((PISTON_AREA_M2 * 1e6 - 490.87).abs() < 0.01);
        assert!((CYLINDER_TRIP_FORCE_N - 392.7).abs() < 0.1);
    }
}

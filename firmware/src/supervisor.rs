//! The safety supervisor: rules checked on every control step, independent of the state
//! machine. It looks only at the raw sample (in counts, against thresholds converted once
//! from the calibration: [`CountLimits`]), the actuator word that was driven during the
//! period the sample covers, and the host link's silence; it knows no phase. What it finds the controller latches, which forces the safe state
//! (`Actuators::SAFE`: every valve de-energised, so PAMs and cylinders vent and the joint is
//! transparent; pump off).
//!
//! | rule | fault | condition present (blocks `ClearFault`) |
//! | --- | --- | --- |
//! | manifold above [`MANIFOLD_TRIP_PA`] | `ManifoldOverPressure` | while above |
//! | load cell above [`CYLINDER_TRIP_FORCE_N`] (8 bar on 490.9 mm²) | `CylinderOverPressure` | while above |
//! | encoder read failed ([`READ_FAILED`], counts > 4095) or angle outside 145°…−10° | `AngleSensor*` | while so |
//! | ADC outside the electrical window (open / short / read failed) | `PressureSensor`, `ForceSensor*` | while so |
//! | step between two samples faster than physics allows (jump) | the sensor's | — |
//! | pump running into a closed manifold, pressure not rising for 3 s | `PumpNoRise` | — |
//! | pump off, both legs holding their air, pressure falling by more than [`AIR_LEAK_FALL_COUNTS`] within [`SEALED_WINDOW_US`] | `AirLeak` | — |
//! | damper sealed, load cell up by 100 N, encoder unmoved (stuck) | `AngleSensor*` | — |
//! | torque, manifold down by 12 counts and load cell down by 5 N within 1 s, encoder unmoved (stuck) | `AngleSensor*` | — |
//! | pump on longer than [`PUMP_TIMEOUT_US`] | `PumpTimeout` | while on |
//! | no valid host frame for the heartbeat timeout | `HeartbeatLost` | until a frame arrived before the `ClearFault` frame |
//!
//! **Attribution, and where the sensors cannot tell.** One transducer sees the manifold
//! and both PAMs; nothing measures the pump's current or the pump line. So:
//! - A flat reading while the pump feeds a closed manifold is `PumpNoRise`: a dead pump,
//!   valve P stuck venting, a leak of the pump line, a PAM or manifold leak the pump only
//!   balances, and a frozen transducer all look alike (a frozen transducer shows no noise,
//!   but the live one's 0.3-count noise often shows none either, so that is no test).
//! - A reading falling in a sealed hold (pump off, both legs holding their air) is
//!   `AirLeak`: a dead pump or a frozen transducer cannot make it fall. A fall while
//!   pumping is no test: right after an air return the PAMs' air settles and cools, and
//!   the reading falls by more than a leak threshold with a dead pump too. Which chamber
//!   leaks (left PAM, right PAM, manifold: one volume at the transducer) and a leg's valve 2
//!   stuck joining its PAM to the vented cylinder cannot be told apart. A leak small enough
//!   for the top-up to keep up with is not a fault (the cycle's pressures hold).
//! - A cylinder leak shows on no rule: the cylinder is vented except in the damper, torque
//!   and air return, where its force depends on the subject's movement.
//! - A stuck encoder is seen where the knee's movement must show in the force: in the
//!   damper (cylinder sealed on its own: a force rise needs compression) and in torque
//!   (cylinder joined to its PAM, pump off: the manifold and the load cell falling together
//!   need the joined air to expand, i.e. the knee to extend; the cylinder's own fill raises
//!   its force and the air return raises the manifold, so neither looks like it). A fill of
//!   the other leg's cylinder lowers the shared manifold and this leg's joined force too: if
//!   this knee rests in torque while the other leg rises late, the two look alike (the
//!   legs rise within a fraction of a second of each other, with this knee moving). Nor can
//!   a leak of the joined air: a valve 1 stuck venting a loaded cylinder at the air return
//!   (the knee seated, the TORQUE word) lowers manifold and load cells together, and the
//!   rule latches the encoder fault of a leg (the device stops; the label is wrong). Seated
//!   or standing with the cylinder vented, a stuck encoder reads what a still knee would:
//!   nothing can see it, and nothing is driven by it but the rise detector (no rise, no
//!   assistance).
//!
//! The emergency stop and the ceilings on commands are enforced by the controller
//! ([`crate::controller`]).

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::{ADC_MAX, AS5600_COUNTS_PER_REV};
use kneexo_protocol::{Actuators, Fault, FaultFlags, Leg, LegValves, Valve};

use crate::CONTROL_PERIOD_US;
use crate::limits::{
    AIR_LEAK_FALL_COUNTS, ANGLE_PLAUSIBLE_MAX_RAD, ANGLE_PLAUSIBLE_MIN_RAD, CYLINDER_TRIP_FORCE_N,
    FORCE_JUMP_N, KNEE_RATE_MAX_RAD_S, MANIFOLD_TRIP_PA, PRESSURE_JUMP_PA, PUMP_TIMEOUT_US,
    SEALED_WINDOW_US, STUCK_ANGLE_COUNTS, STUCK_ANGLE_FORCE_RISE_N, STUCK_PRESSURE_RISE_COUNTS,
    STUCK_PRESSURE_WINDOW_US, TORQUE_STUCK_FORCE_FALL_N, TORQUE_STUCK_PRESSURE_FALL_COUNTS,
    TORQUE_STUCK_WINDOW_US,
};
use crate::measure::{ANGLE_LSB_RAD, READ_FAILED, Scaling};

/// The encoder fault of a leg.
pub const fn angle_fault(leg: Leg) -> Fault {
    match leg {
        Leg::Left => Fault::AngleSensorLeft,
        Leg::Right => Fault::AngleSensorRight,
    }
}

/// The load-cell fault of a leg.
pub const fn force_fault(leg: Leg) -> Fault {
    match leg {
        Leg::Left => Fault::ForceSensorLeft,
        Leg::Right => Fault::ForceSensorRight,
    }
}

/// Jump allowance of the encoder per control period, counts: the fastest plausible knee
/// over one period (truncated, so one count for that) plus two counts of quantisation.
const ANGLE_JUMP_COUNTS: u16 =
    (KNEE_RATE_MAX_RAD_S * (CONTROL_PERIOD_US as f32 * 1e-6) / ANGLE_LSB_RAD) as u16 + 3;
/// The plausible angle window in encoder counts from straight.
const ANGLE_MIN_COUNTS: i16 = (ANGLE_PLAUSIBLE_MIN_RAD / ANGLE_LSB_RAD) as i16;
/// See [`ANGLE_MIN_COUNTS`].
const ANGLE_MAX_COUNTS: i16 = (ANGLE_PLAUSIBLE_MAX_RAD / ANGLE_LSB_RAD) as i16;

/// The rules' thresholds in ADC counts, derived once from the scaling so that a step
/// compares integers only (soft-float costs ~130 cycles an operation on the AVR).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CountLimits {
    /// Highest pressure reading at or below [`MANIFOLD_TRIP_PA`].
    pub pressure_trip_adc: u16,
    /// Highest load-cell reading at or below [`CYLINDER_TRIP_FORCE_N`].
    pub force_trip_adc: u16,
    /// [`PRESSURE_JUMP_PA`] in counts, rounded up.
    pub pressure_jump_adc: u16,
    /// [`FORCE_JUMP_N`] in counts, rounded up.
    pub force_jump_adc: u16,
    /// [`STUCK_ANGLE_FORCE_RISE_N`] in counts, rounded up.
    pub stuck_force_rise_adc: u16,
    /// [`TORQUE_STUCK_FORCE_FALL_N`] in counts, rounded up.
    pub torque_force_fall_adc: u16,
}

impl CountLimits {
    /// From a scaling (slopes are positive: readings grow with pressure and push force).
    pub fn new(scaling: &Scaling) -> CountLimits {
        let p0 = scaling.pressure_pa(0);
        let f0 = scaling.force_n(0);
        let dp = scaling.pressure_pa_per_count();
        let df = scaling.force_n_per_count();
        CountLimits {
            pressure_trip_adc: floor_count((MANIFOLD_TRIP_PA - p0) / dp),
            force_trip_adc: floor_count((CYLINDER_TRIP_FORCE_N - f0) / df),
            pressure_jump_adc: floor_count(PRESSURE_JUMP_PA / dp) + 1,
            force_jump_adc: floor_count(FORCE_JUMP_N / df) + 1,
            stuck_force_rise_adc: floor_count(STUCK_ANGLE_FORCE_RISE_N / df) + 1,
            torque_force_fall_adc: floor_count(TORQUE_STUCK_FORCE_FALL_N / df) + 1,
        }
    }
}

/// A count from a non-negative real, clamped to the 10-bit range.
fn floor_count(x: f32) -> u16 {
    // `as` saturates: NaN and every negative real give 0.
    if x >= ADC_MAX as f32 {
        ADC_MAX
    } else {
        x as u16
    }
}

/// The host-silence watchdog: runs while a session is open.
#[derive(Debug, Clone, Copy, Default)]
struct Watchdog {
    last_frame_us: Option<u64>,
    expired: bool,
    /// The frame that ended an expired silence was the only one since: the heartbeats have
    /// not yet resumed (a lone `ClearFault` after the silence does not clear the fault).
    resuming: bool,
}

/// The readings of the previous step, for the jump rules; only the believable ones count
/// (none before the first check).
#[derive(Debug, Clone, Copy, Default)]
struct Previous {
    time_us: u64,
    angle: [i16; 2],
    pressure_adc: u16,
    force_adc: [u16; 2],
    angle_ok: [bool; 2],
    pressure_ok: bool,
    force_ok: [bool; 2],
}

/// Where a leg's torque window started: time, encoder, manifold and load-cell readings.
#[derive(Debug, Clone, Copy)]
struct TorqueAnchor {
    since_us: u64,
    counts: u16,
    pressure_adc: u16,
    force_adc: u16,
}

/// Whole control periods from `then_us` to `now_us`, at least one, saturated at
/// `u16::MAX`: the jump allowances grow with it.
fn periods_between(then_us: u64, now_us: u64) -> u16 {
    let dt_us = now_us.saturating_sub(then_us);
    if dt_us <= CONTROL_PERIOD_US as u64 {
        1
    } else {
        let periods =
            dt_us.min(u16::MAX as u64 * CONTROL_PERIOD_US as u64) as u32 / CONTROL_PERIOD_US + 1;
        periods.min(u16::MAX as u32) as u16
    }
}

/// A jump allowance per period over `periods` periods, saturated. The regular period
/// needs no multiplication.
fn allowance(per_period: u16, periods: u16) -> u16 {
    if periods == 1 {
        per_period
    } else {
        per_period.saturating_mul(periods)
    }
}

/// The supervisor's memory between steps.
#[derive(Debug, Clone, Copy, Default)]
pub struct Supervisor {
    limits: Option<CountLimits>,
    previous: Previous,
    pressure_window: Option<(u64, u16)>,
    sealed_window: Option<(u64, u16)>,
    damper_anchor: [Option<(u16, u16)>; 2],
    torque_anchor: [Option<TorqueAnchor>; 2],
    pump_on_since_us: Option<u64>,
    watchdog: Watchdog,
    present: FaultFlags,
}

impl Supervisor {
    /// Nothing seen yet, watchdog idle.
    pub const fn new() -> Supervisor {
        Supervisor {
            limits: None,
            previous: Previous {
                time_us: 0,
                angle: [0; 2],
                pressure_adc: 0,
                force_adc: [0; 2],
                angle_ok: [false; 2],
                pressure_ok: false,
                force_ok: [false; 2],
            },
            pressure_window: None,
            sealed_window: None,
            damper_anchor: [None; 2],
            torque_anchor: [None; 2],
            pump_on_since_us: None,
            watchdog: Watchdog {
                last_frame_us: None,
                expired: false,
                resuming: false,
            },
            present: FaultFlags::NONE,
        }
    }

    /// Converts the thresholds to counts now rather than in the first check.
    pub fn prepare(&mut self, scaling: &Scaling) {
        self.limits = Some(CountLimits::new(scaling));
    }

    /// The readings move by a new calibration: the rules that compare a reading with an
    /// earlier one (jumps, the pressure-stuck window, the sealed-hold window, the damper's
    /// and the torque's anchors) start afresh, so the step a new zero makes is not taken for
    /// a sensor fault or a leak.
    pub fn rezero(&mut self) {
        let p = &mut self.previous;
        p.angle_ok = [false; 2];
        p.pressure_ok = false;
        p.force_ok = [false; 2];
        self.pressure_window = None;
        self.sealed_window = None;
        self.damper_anchor = [None; 2];
        self.torque_anchor = [None; 2];
    }

    /// The faults whose condition held at the last check: these cannot be cleared.
    /// `HeartbeatLost` is present while the host is silent and until a second valid frame
    /// arrived after the silence.
    pub fn present(&self) -> FaultFlags {
        let mut present = self.present;
        if self.heartbeat_not_resumed() {
            present = present.with(Fault::HeartbeatLost);
        }
        present
    }

    /// Whether the host's heartbeats have not resumed since the watchdog expired: still
    /// silent, or only one frame since (the one being handled).
    pub fn heartbeat_not_resumed(&self) -> bool {
        self.watchdog.expired || self.watchdog.resuming
    }

    /// Starts the watchdog (a hello was accepted).
    pub fn open_session(&mut self, now_us: u64) {
        self.watchdog = Watchdog {
            last_frame_us: Some(now_us),
            expired: false,
            resuming: false,
        };
    }

    /// Stops the watchdog (no session).
    pub fn close_session(&mut self) {
        self.watchdog = Watchdog::default();
    }

    /// A valid host frame arrived: feeds the watchdog. The first frame after an expired
    /// silence leaves the heartbeats "resuming"; the next one resumes them.
    pub fn host_frame(&mut self, now_us: u64) {
        if self.watchdog.last_frame_us.is_some() {
            self.watchdog = Watchdog {
                last_frame_us: Some(now_us),
                expired: false,
                resuming: self.watchdog.expired,
            };
        }
    }

    /// The watchdog rule: `Some(silent_ms)` on the step it expires, once per silence.
    pub fn check_watchdog(&mut self, now_us: u64, timeout_us: u64) -> Option<u32> {
        let last = self.watchdog.last_frame_us?;
        let silent_us = now_us.saturating_sub(last);
        if self.watchdog.expired || silent_us <= timeout_us {
            return None;
        }
        self.watchdog.expired = true;
        Some(silent_us.min(u32::MAX as u64) as u32 / 1_000)
    }

    /// Runs the sensor and actuator rules on one sample; returns every fault they find.
    /// `driven` is the actuator word that was applied while the sample was taken.
    ///
    /// Out of line, in 16-bit arithmetic where the ranges allow, and with the rules of each
    /// leg inlined for that leg (`check_leg`): inlined into the step, with an
    /// `Option` for every reading, 32-bit allowances and loops over the legs, it cost
    /// ≈ 150 µs a step on the ATmega2560.
    #[inline(never)]
    pub fn check(
        &mut self,
        now_us: u64,
        sample: &SensorSample,
        driven: Actuators,
        scaling: &Scaling,
    ) -> FaultFlags {
        let limits = match self.limits {
            Some(limits) => limits,
            None => *self.limits.insert(CountLimits::new(scaling)),
        };
        let mut present = FaultFlags::NONE;
        let mut found = FaultFlags::NONE;
        // The jump allowances grow with the time since the previous sample.
        let periods = periods_between(self.previous.time_us, now_us);

        // The manifold: electrical window, over-pressure on a believable reading only (an
        // implausible one faults as such), and jumps between believable readings.
        let pressure_adc = sample.pressure_adc;
        let pressure_ok = scaling.calibration().adc_plausible(pressure_adc);
        if !pressure_ok {
            present = present.with(Fault::PressureSensor);
        } else if pressure_adc > limits.pressure_trip_adc {
            present = present.with(Fault::ManifoldOverPressure);
        }
        let prev = &mut self.previous;
        if pressure_ok
            && prev.pressure_ok
            && pressure_adc.abs_diff(prev.pressure_adc)
                > allowance(limits.pressure_jump_adc, periods)
        {
            found = found.with(Fault::PressureSensor);
        }
        (prev.time_us, prev.pressure_adc, prev.pressure_ok) = (now_us, pressure_adc, pressure_ok);

        // Each leg's encoder and load cell.
        let mut legs = LegFindings {
            now_us,
            pressure_ok,
            present,
            found,
            sample,
            driven,
            scaling,
            limits: &limits,
            periods,
        };
        self.check_leg(Leg::Left, &mut legs);
        self.check_leg(Leg::Right, &mut legs);
        let (mut present, mut found) = (legs.present, legs.found);

        // No rise: the pump runs into a closed manifold (valve P closed, no leg venting), so
        // the reading must rise.
        let closed_manifold = driven.pump()
            && driven.energised(Valve::Pump)
            && driven.leg(Leg::Left) != LegValves::RELEASE_ALL
            && driven.leg(Leg::Right) != LegValves::RELEASE_ALL;
        self.pressure_window = match self.pressure_window {
            Some((since, adc)) if closed_manifold && pressure_ok => {
                if pressure_adc > adc.saturating_add(STUCK_PRESSURE_RISE_COUNTS) {
                    Some((now_us, pressure_adc))
                } else {
                    if now_us.saturating_sub(since) >= STUCK_PRESSURE_WINDOW_US {
                        found = found.with(Fault::PumpNoRise);
                    }
                    Some((since, adc))
                }
            }
            None if closed_manifold && pressure_ok => Some((now_us, pressure_adc)),
            _ => None,
        };

        // Sealed decay: pump off and both legs holding their air (PAM isolated from the
        // vented cylinder), the manifold and PAMs are sealed; the reading must not fall.
        let sealed = !driven.pump()
            && driven.leg(Leg::Left) == LegValves::HOLD_AIR
            && driven.leg(Leg::Right) == LegValves::HOLD_AIR;
        self.sealed_window = match self.sealed_window {
            Some((since, adc))
                if sealed && pressure_ok && now_us.saturating_sub(since) < SEALED_WINDOW_US =>
            {
                if pressure_adc.saturating_add(AIR_LEAK_FALL_COUNTS) < adc {
                    found = found.with(Fault::AirLeak);
                }
                Some((since, adc))
            }
            _ if sealed && pressure_ok => Some((now_us, pressure_adc)),
            _ => None,
        };

        // Pump run time.
        self.pump_on_since_us = match (driven.pump(), self.pump_on_since_us) {
            (true, Some(since)) => Some(since),
            (true, None) => Some(now_us),
            (false, _) => None,
        };
        if let Some(since) = self.pump_on_since_us
            && now_us.saturating_sub(since) > PUMP_TIMEOUT_US
        {
            present = present.with(Fault::PumpTimeout);
        }

        self.present = present;
        found.union(present)
    }

    /// The rules on one leg's encoder and load cell. Always inlined, once per leg, so that
    /// the leg's indices and fault bits are constants.
    #[inline(always)]
    fn check_leg(&mut self, leg: Leg, f: &mut LegFindings<'_>) {
        let i = leg.index();
        let counts = f.sample.angle_counts[i];
        let force = f.sample.force_adc[i];

        // Electrical window, read failures, range.
        let angle = f.scaling.angle_counts(counts);
        let angle_ok = counts != READ_FAILED
            && counts < AS5600_COUNTS_PER_REV
            && (ANGLE_MIN_COUNTS..=ANGLE_MAX_COUNTS).contains(&angle);
        if !angle_ok {
            f.present = f.present.with(angle_fault(leg));
        }
        let force_ok = f.scaling.calibration().adc_plausible(force);
        if !force_ok {
            f.present = f.present.with(force_fault(leg));
        }

        // Over-pressure of the cylinder, on a believable reading only.
        if force_ok && force > f.limits.force_trip_adc {
            f.present = f.present.with(Fault::CylinderOverPressure);
        }

        // Jumps between consecutive believable readings.
        let prev = &mut self.previous;
        if angle_ok
            && prev.angle_ok[i]
            && angle.abs_diff(prev.angle[i]) > allowance(ANGLE_JUMP_COUNTS, f.periods)
        {
            f.found = f.found.with(angle_fault(leg));
        }
        if force_ok
            && prev.force_ok[i]
            && force.abs_diff(prev.force_adc[i]) > allowance(f.limits.force_jump_adc, f.periods)
        {
            f.found = f.found.with(force_fault(leg));
        }
        (prev.angle[i], prev.angle_ok[i]) = (angle, angle_ok);
        (prev.force_adc[i], prev.force_ok[i]) = (force, force_ok);

        // Angle stuck: a sealed damper whose force rises needs a moving knee.
        let sealed = f.driven.leg(leg) == LegValves::DAMPER && angle_ok && force_ok;
        self.damper_anchor[i] = match self.damper_anchor[i] {
            Some((c, anchor_force)) if sealed && counts.abs_diff(c) <= STUCK_ANGLE_COUNTS => {
                if force > anchor_force.saturating_add(f.limits.stuck_force_rise_adc) {
                    f.found = f.found.with(angle_fault(leg));
                }
                Some((c, anchor_force))
            }
            _ if sealed => Some((counts, force)),
            _ => None,
        };

        // Angle stuck in torque: the joined air expands (manifold and load cell falling
        // together) only as the knee extends.
        let torque =
            f.driven.leg(leg) == LegValves::TORQUE && angle_ok && force_ok && f.pressure_ok;
        let pressure_adc = f.sample.pressure_adc;
        self.torque_anchor[i] = match self.torque_anchor[i] {
            Some(a)
                if torque
                    && counts.abs_diff(a.counts) <= STUCK_ANGLE_COUNTS
                    && f.now_us.saturating_sub(a.since_us) < TORQUE_STUCK_WINDOW_US =>
            {
                if pressure_adc.saturating_add(TORQUE_STUCK_PRESSURE_FALL_COUNTS) < a.pressure_adc
                    && force.saturating_add(f.limits.torque_force_fall_adc) < a.force_adc
                {
                    f.found = f.found.with(angle_fault(leg));
                }
                Some(a)
            }
            _ if torque => Some(TorqueAnchor {
                since_us: f.now_us,
                counts,
                pressure_adc,
                force_adc: force,
            }),
            _ => None,
        };
    }
}

/// What [`Supervisor::check_leg`] reads and adds to.
struct LegFindings<'a> {
    now_us: u64,
    pressure_ok: bool,
    present: FaultFlags,
    found: FaultFlags,
    sample: &'a SensorSample,
    driven: Actuators,
    scaling: &'a Scaling,
    limits: &'a CountLimits,
    periods: u16,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pump;
    use kneexo_protocol::sensor::SensorCalibration;

    #[test]
    fn count_limits_sit_on_the_physical_limits() {
        let s = Scaling::new(&SensorCalibration::DEFAULT);
        let l = CountLimits::new(&s);
        assert!(s.pressure_pa(l.pressure_trip_adc) <= MANIFOLD_TRIP_PA);
        assert!(s.pressure_pa(l.pressure_trip_adc + 1) > MANIFOLD_TRIP_PA);
        assert!(s.force_n(l.force_trip_adc) <= CYLINDER_TRIP_FORCE_N);
        assert!(s.force_n(l.force_trip_adc + 1) > CYLINDER_TRIP_FORCE_N);
        assert!(l.pressure_jump_adc as f32 * s.pressure_pa_per_count() > PRESSURE_JUMP_PA);
        assert!(l.force_jump_adc as f32 * s.force_n_per_count() > FORCE_JUMP_N);
        assert!(ANGLE_JUMP_COUNTS as f32 * ANGLE_LSB_RAD > KNEE_RATE_MAX_RAD_S * 1e-3);
    }

    /// Believable readings: both knees at 60°, the manifold near 1 bar gauge, both load
    /// cells near zero force.
    fn calm(scaling: &Scaling) -> SensorSample {
        let cal = scaling.calibration();
        let knee = cal.counts_from_angle_rad(60f32.to_radians());
        SensorSample {
            angle_counts: [knee, knee],
            pressure_adc: cal.adc_from_pressure_pa(201_325.0),
            force_adc: [cal.adc_from_force_n(0.0); 2],
        }
    }

    fn setup() -> (Supervisor, Scaling, SensorSample) {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let sample = calm(&scaling);
        let mut sup = Supervisor::new();
        assert_eq!(
            sup.check(1_000, &sample, Actuators::SAFE, &scaling),
            FaultFlags::NONE
        );
        (sup, scaling, sample)
    }

    /// The left knee moves by `periods_of_jump` allowances of one period, `dt_us` after the
    /// first sample; whether that faults the left encoder.
    fn knee_jump_faults(dt_us: u64, periods_of_jump: u16) -> bool {
        let (mut sup, scaling, mut sample) = setup();
        sample.angle_counts[0] += periods_of_jump * ANGLE_JUMP_COUNTS;
        sup.check(1_000 + dt_us, &sample, Actuators::SAFE, &scaling)
            .contains(Fault::AngleSensorLeft)
    }

    #[test]
    fn the_knee_jump_allowance_grows_with_the_time_since_the_last_sample() {
        // One period: one allowance.
        assert!(!knee_jump_faults(1_000, 1));
        assert!(knee_jump_faults(1_000, 2));
        // 10 ms after the last sample (ten periods missed, eleven started): eleven allowances.
        assert!(!knee_jump_faults(10_000, 11));
        assert!(knee_jump_faults(10_000, 12));
        // 2.5 ms: three periods started.
        assert!(!knee_jump_faults(2_500, 3));
        assert!(knee_jump_faults(2_500, 4));
    }

    #[test]
    fn after_a_long_gap_the_allowance_saturates_instead_of_wrapping() {
        // 70 s without a sample (65 535 periods at most, far more than any jump): the knee
        // may have moved across its whole range, −8° to 132°.
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let cal = *scaling.calibration();
        let mut sample = calm(&scaling);
        sample.angle_counts[0] = cal.counts_from_angle_rad((-8f32).to_radians());
        let mut sup = Supervisor::new();
        assert_eq!(
            sup.check(1_000, &sample, Actuators::SAFE, &scaling),
            FaultFlags::NONE
        );
        let jump = 100 * ANGLE_JUMP_COUNTS;
        sample.angle_counts[0] += jump;
        assert!(scaling.angle_counts(sample.angle_counts[0]) < ANGLE_MAX_COUNTS);
        let found = sup.check(70_001_000, &sample, Actuators::SAFE, &scaling);
        assert_eq!(found, FaultFlags::NONE, "{jump} counts after 70 s");
    }

    #[test]
    fn an_encoder_reading_beyond_twelve_bits_faults_even_if_not_the_failed_marker() {
        // On the first sample, so that no jump rule can see it instead.
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        for counts in [
            AS5600_COUNTS_PER_REV,
            AS5600_COUNTS_PER_REV + 1024,
            READ_FAILED,
        ] {
            let mut sample = calm(&scaling);
            sample.angle_counts[1] = counts;
            let found = Supervisor::new().check(1_000, &sample, Actuators::SAFE, &scaling);
            assert_eq!(
                found,
                FaultFlags::NONE.with(Fault::AngleSensorRight),
                "{counts}"
            );
        }
    }

    /// The pump runs for 4 s on a pressure that does not rise, with `driven` valves.
    fn flat_pressure_while_pumping(driven: Actuators) -> FaultFlags {
        let (mut sup, scaling, sample) = setup();
        let mut found = FaultFlags::NONE;
        for ms in 2..4_002u64 {
            found = found.union(sup.check(ms * 1_000, &sample, driven, &scaling));
        }
        found
    }

    #[test]
    fn a_flat_pressure_is_stuck_only_while_the_pump_feeds_a_closed_manifold() {
        let closed = closed_manifold();
        assert!(closed.pump() && closed.energised(Valve::Pump));
        assert!(flat_pressure_while_pumping(closed).contains(Fault::PumpNoRise));
        // Valve P open: the pump vents, the pressure need not rise.
        let vented = closed.with_valve(Valve::Pump, kneexo_protocol::ValvePosition::One);
        assert!(!flat_pressure_while_pumping(vented).contains(Fault::PumpNoRise));
        // A leg releasing all: the manifold vents through it.
        let releasing = closed.with_leg(Leg::Right, LegValves::RELEASE_ALL);
        assert!(!flat_pressure_while_pumping(releasing).contains(Fault::PumpNoRise));
    }

    fn closed_manifold() -> Actuators {
        let holding = Actuators::SAFE
            .with_leg(Leg::Left, LegValves::HOLD_AIR)
            .with_leg(Leg::Right, LegValves::HOLD_AIR);
        pump::drive(holding, true)
    }

    #[test]
    fn a_pressure_window_started_on_a_closed_manifold_ends_when_it_opens() {
        let (mut sup, scaling, sample) = setup();
        let closed = closed_manifold();
        let vented = closed.with_valve(Valve::Pump, kneexo_protocol::ValvePosition::One);
        let mut found = FaultFlags::NONE;
        for ms in 2..4_002u64 {
            // Closed for the first second, then valve P vents for the rest.
            let driven = if ms < 1_000 { closed } else { vented };
            found = found.union(sup.check(ms * 1_000, &sample, driven, &scaling));
        }
        assert_eq!(found, FaultFlags::NONE);
    }

    /// The pump feeds a closed manifold for 3.5 s; after 1 s the reading steps up by
    /// `rise_counts` and stays. Whether the pressure sensor is found stuck.
    fn stuck_after_a_rise_of(rise_counts: u16) -> bool {
        let (mut sup, scaling, mut sample) = setup();
        let closed = closed_manifold();
        let start = sample.pressure_adc;
        let mut found = FaultFlags::NONE;
        for ms in 2..3_502u64 {
            if ms == 1_000 {
                sample.pressure_adc = start + rise_counts;
            }
            found = found.union(sup.check(ms * 1_000, &sample, closed, &scaling));
        }
        found.contains(Fault::PumpNoRise)
    }

    #[test]
    fn a_rise_of_more_than_the_stuck_threshold_restarts_the_pressure_window() {
        // 3.5 s in all: stuck unless the rise at 1 s restarted the 3 s window.
        assert!(stuck_after_a_rise_of(0));
        assert!(stuck_after_a_rise_of(STUCK_PRESSURE_RISE_COUNTS));
        assert!(!stuck_after_a_rise_of(STUCK_PRESSURE_RISE_COUNTS + 1));
    }

    #[test]
    fn a_damper_anchor_ends_when_the_leg_leaves_the_damper() {
        let (mut sup, scaling, mut sample) = setup();
        let cal = *scaling.calibration();
        let damper = Actuators::SAFE.with_leg(Leg::Left, LegValves::DAMPER);
        let holding = Actuators::SAFE.with_leg(Leg::Left, LegValves::HOLD_AIR);
        let mut found = FaultFlags::NONE;
        for ms in 2..1_102u64 {
            // 100 ms sealed at rest (the anchor is taken), then holding while the force rises.
            let driven = if ms < 102 { damper } else { holding };
            let f = if ms < 102 {
                0.0
            } else {
                150.0 * (ms - 102) as f32 / 1_000.0
            };
            sample.force_adc[0] = cal.adc_from_force_n(f);
            found = found.union(sup.check(ms * 1_000, &sample, driven, &scaling));
        }
        assert!(!found.contains(Fault::AngleSensorLeft), "{found:?}");
    }

    #[test]
    fn an_encoder_reading_past_twelve_bits_faults_whatever_the_mounting() {
        // With the magnet's zero at count 0, 4096 would read as 0° once masked to 12 bits.
        let calibration = SensorCalibration {
            angle_zero_counts: 0,
            ..SensorCalibration::DEFAULT
        };
        let scaling = Scaling::new(&calibration);
        let mut sample = calm(&scaling);
        sample.angle_counts[0] = AS5600_COUNTS_PER_REV;
        let found = Supervisor::new().check(1_000, &sample, Actuators::SAFE, &scaling);
        assert_eq!(found, FaultFlags::NONE.with(Fault::AngleSensorLeft));
    }

    #[test]
    fn the_stuck_pressure_window_counts_from_the_first_tick_of_a_closed_manifold() {
        // Holding (not closed: valve P vents) until 100 ms, then pumping into a closed
        // manifold on a flat reading: stuck exactly the window after the first closed tick.
        let (mut sup, scaling, sample) = setup();
        let closed = closed_manifold();
        let vented = closed.with_valve(Valve::Pump, kneexo_protocol::ValvePosition::One);
        let first_closed_ms = 100u64;
        let window_ms = STUCK_PRESSURE_WINDOW_US / 1_000;
        for ms in 2..first_closed_ms + window_ms + 1 {
            let driven = if ms < first_closed_ms { vented } else { closed };
            let found = sup.check(ms * 1_000, &sample, driven, &scaling);
            let due = ms >= first_closed_ms + window_ms;
            assert_eq!(found.contains(Fault::PumpNoRise), due, "at {ms} ms");
        }
    }

    /// A fresh supervisor's first check of `sample`: no jump rule can fire on it.
    fn first_check(sample: &SensorSample, driven: Actuators) -> FaultFlags {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        Supervisor::new().check(1_000, sample, driven, &scaling)
    }

    #[test]
    fn a_reading_at_a_trip_limit_is_not_over_it_and_one_count_more_is() {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let limits = CountLimits::new(&scaling);
        let mut sample = calm(&scaling);
        sample.pressure_adc = limits.pressure_trip_adc;
        assert_eq!(first_check(&sample, Actuators::SAFE), FaultFlags::NONE);
        sample.pressure_adc += 1;
        let found = first_check(&sample, Actuators::SAFE);
        assert_eq!(found, FaultFlags::NONE.with(Fault::ManifoldOverPressure));
        let mut sample = calm(&scaling);
        sample.force_adc[1] = limits.force_trip_adc;
        assert_eq!(first_check(&sample, Actuators::SAFE), FaultFlags::NONE);
        sample.force_adc[1] += 1;
        let found = first_check(&sample, Actuators::SAFE);
        assert_eq!(found, FaultFlags::NONE.with(Fault::CylinderOverPressure));
    }

    #[test]
    fn a_jump_of_exactly_the_allowance_is_believed_and_one_count_more_is_not() {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let limits = CountLimits::new(&scaling);
        for (step, fault) in [
            (limits.pressure_jump_adc, Fault::PressureSensor),
            (limits.force_jump_adc, Fault::ForceSensorLeft),
        ] {
            for (by, faults) in [(step, false), (step + 1, true)] {
                let (mut sup, scaling, mut sample) = setup();
                if fault == Fault::PressureSensor {
                    sample.pressure_adc += by;
                } else {
                    sample.force_adc[0] += by;
                }
                let found = sup.check(2_000, &sample, Actuators::SAFE, &scaling);
                assert_eq!(found.contains(fault), faults, "{fault:?} by {by}");
            }
        }
    }

    #[test]
    fn the_sealed_damper_counts_its_force_rise_from_the_tick_it_sealed() {
        // At rest for 100 ms with the valves holding, then sealed with a force already
        // 150 N higher (a step within the jump allowance), then steady: the rise is counted
        // from the sealed tick, so nothing rose while sealed.
        let (mut sup, scaling, mut sample) = setup();
        let cal = *scaling.calibration();
        let holding = Actuators::SAFE.with_leg(Leg::Left, LegValves::HOLD_AIR);
        let damper = Actuators::SAFE.with_leg(Leg::Left, LegValves::DAMPER);
        let mut found = FaultFlags::NONE;
        for ms in 2..400u64 {
            let (driven, force_n) = if ms < 102 {
                (holding, 0.0)
            } else {
                (damper, 150.0)
            };
            sample.force_adc[0] = cal.adc_from_force_n(force_n);
            found = found.union(sup.check(ms * 1_000, &sample, driven, &scaling));
        }
        assert_eq!(found, FaultFlags::NONE);
    }

    #[test]
    fn a_sealed_force_rise_of_exactly_the_threshold_is_not_stuck_and_one_count_more_is() {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let rise = CountLimits::new(&scaling).stuck_force_rise_adc;
        for (by, stuck) in [(rise, false), (rise + 1, true)] {
            let (mut sup, scaling, mut sample) = setup();
            let damper = Actuators::SAFE.with_leg(Leg::Left, LegValves::DAMPER);
            let start = sample.force_adc[0];
            let mut found = FaultFlags::NONE;
            for ms in 2..200u64 {
                // Anchored at the first sealed tick, then one count a tick up to `by`.
                sample.force_adc[0] = start + by.min((ms - 2) as u16);
                found = found.union(sup.check(ms * 1_000, &sample, damper, &scaling));
            }
            assert_eq!(found.contains(Fault::AngleSensorLeft), stuck, "rise {by}");
        }
    }

    /// The left load cell's force rises by `rise_n` over 1 s with the encoder unmoved and
    /// the left leg's valves at `valves`; whether the left encoder is found stuck.
    fn force_rises_with_the_knee_unmoved(valves: LegValves, rise_n: f32) -> bool {
        let (mut sup, scaling, mut sample) = setup();
        let driven = Actuators::SAFE.with_leg(Leg::Left, valves);
        let cal = *scaling.calibration();
        let mut stuck = false;
        for ms in 2..1_002u64 {
            let f = rise_n * (ms - 2) as f32 / 1_000.0;
            sample.force_adc[0] = cal.adc_from_force_n(f);
            stuck |= sup
                .check(ms * 1_000, &sample, driven, &scaling)
                .contains(Fault::AngleSensorLeft);
        }
        stuck
    }

    #[test]
    fn an_unmoving_encoder_is_stuck_only_in_the_sealed_damper() {
        assert!(force_rises_with_the_knee_unmoved(LegValves::DAMPER, 150.0));
        for valves in [
            LegValves::HOLD_AIR,
            LegValves::TORQUE,
            LegValves::RELEASE_ALL,
        ] {
            assert!(
                !force_rises_with_the_knee_unmoved(valves, 150.0),
                "{valves:?} is not sealed"
            );
        }
        // Sealed, but the force rose less than the rule's threshold.
        assert!(!force_rises_with_the_knee_unmoved(LegValves::DAMPER, 50.0));
    }

    #[test]
    fn a_fall_while_pumping_is_not_a_leak() {
        // The pump feeds a closed manifold; at 1 s the reading steps down by 40 counts, then
        // stays: only the no-rise rule may fire, 3 s after the window opened.
        let (mut sup, scaling, mut sample) = setup();
        let closed = closed_manifold();
        let start = sample.pressure_adc;
        let mut found = FaultFlags::NONE;
        for ms in 2..2_500u64 {
            if ms == 1_000 {
                sample.pressure_adc = start - 40;
            }
            found = found.union(sup.check(ms * 1_000, &sample, closed, &scaling));
        }
        assert_eq!(found, FaultFlags::NONE);
    }

    fn holding() -> Actuators {
        Actuators::SAFE
            .with_leg(Leg::Left, LegValves::HOLD_AIR)
            .with_leg(Leg::Right, LegValves::HOLD_AIR)
    }

    /// Pump off, with `driven` valves; the reading falls one count every `ms_per_count` ms
    /// for 6 s, by at most `fall_counts` in all. Whether the supervisor finds a leak.
    fn sealed_reading_falls(driven: Actuators, fall_counts: u16, ms_per_count: u64) -> bool {
        let (mut sup, scaling, mut sample) = setup();
        let start = sample.pressure_adc;
        let mut leak = false;
        for ms in 2..6_002u64 {
            let fallen = ((ms - 2) / ms_per_count).min(fall_counts as u64) as u16;
            sample.pressure_adc = start - fallen;
            leak |= sup
                .check(ms * 1_000, &sample, driven, &scaling)
                .contains(Fault::AirLeak);
        }
        leak
    }

    #[test]
    fn a_sealed_hold_leaks_when_the_reading_falls_by_more_than_the_threshold_in_a_window() {
        let fast = 100;
        assert!(!sealed_reading_falls(holding(), AIR_LEAK_FALL_COUNTS, fast));
        assert!(sealed_reading_falls(
            holding(),
            AIR_LEAK_FALL_COUNTS + 1,
            fast
        ));
        // The same fall spread over more than a window is renewed away (a slow settling).
        let slow = SEALED_WINDOW_US / 1_000 / AIR_LEAK_FALL_COUNTS as u64 + 1;
        assert!(!sealed_reading_falls(holding(), 60, slow));
        // Not sealed: the pump running (the no-rise rule watches that), a leg in torque,
        // damper or releasing (the knee moves the air between PAM and cylinder).
        let fall = AIR_LEAK_FALL_COUNTS + 10;
        assert!(!sealed_reading_falls(holding().with_pump(true), fall, fast));
        for valves in [LegValves::TORQUE, LegValves::DAMPER, LegValves::RELEASE_ALL] {
            let driven = holding().with_leg(Leg::Right, valves);
            assert!(!sealed_reading_falls(driven, fall, fast), "{valves:?}");
            let driven = holding().with_leg(Leg::Left, valves);
            assert!(!sealed_reading_falls(driven, fall, fast), "{valves:?}");
        }
    }

    #[test]
    fn a_new_zero_during_a_sealed_hold_is_not_a_leak() {
        // Holding at 0.5 s the readings step down by 30 counts: a new calibration (rezero)
        // makes no leak of it, the same step without one is a leak.
        for (rezeroed, leak) in [(true, false), (false, true)] {
            let (mut sup, scaling, mut sample) = setup();
            let start = sample.pressure_adc;
            let mut found = FaultFlags::NONE;
            for ms in 2..1_002u64 {
                if ms == 500 {
                    sample.pressure_adc = start - 30;
                    if rezeroed {
                        sup.rezero();
                    }
                }
                found = found.union(sup.check(ms * 1_000, &sample, holding(), &scaling));
            }
            assert_eq!(found.contains(Fault::AirLeak), leak, "rezeroed {rezeroed}");
        }
    }

    #[test]
    fn a_sealed_fall_counts_from_the_windows_first_reading_not_from_a_peak() {
        // Up 20 counts at 0.5 s (the knee moving the PAMs), back by 1.5 s: no lower than
        // the window's first reading, no leak; 13 counts below it is one.
        for (end_below, leak) in [(0, false), (AIR_LEAK_FALL_COUNTS + 1, true)] {
            let (mut sup, scaling, mut sample) = setup();
            let start = sample.pressure_adc;
            let mut found = FaultFlags::NONE;
            for ms in 2..2_002u64 {
                sample.pressure_adc = match ms {
                    500..1_500 => start + 20,
                    1_500.. => start - end_below,
                    _ => start,
                };
                found = found.union(sup.check(ms * 1_000, &sample, holding(), &scaling));
            }
            assert_eq!(found.contains(Fault::AirLeak), leak, "{end_below} below");
        }
    }

    /// The left leg in `valves`; over 0.5 s the manifold falls steadily by `pressure_fall`
    /// counts and the left load cell by `force_fall` counts, while the encoder moves by
    /// `moved` counts at the end of each 100 ms. Whether the left encoder is found stuck.
    fn torque_falls(valves: LegValves, pressure_fall: u16, force_fall: u16, moved: u16) -> bool {
        let (mut sup, scaling, mut sample) = setup();
        let cal = *scaling.calibration();
        sample.force_adc[0] = cal.adc_from_force_n(150.0);
        let (p0, f0, a0) = (
            sample.pressure_adc,
            sample.force_adc[0],
            sample.angle_counts[0],
        );
        let driven = Actuators::SAFE.with_leg(Leg::Left, valves);
        let mut stuck = false;
        for ms in 2..503u64 {
            let k = (ms - 2) as u16;
            let share = |fall: u16| (u32::from(fall) * u32::from(k) / 500) as u16;
            sample.pressure_adc = p0 - share(pressure_fall);
            sample.force_adc[0] = f0 - share(force_fall);
            sample.angle_counts[0] = a0 + moved * (k / 100);
            stuck |= sup
                .check(ms * 1_000, &sample, driven, &scaling)
                .contains(Fault::AngleSensorLeft);
        }
        stuck
    }

    #[test]
    fn in_torque_the_encoder_is_stuck_when_manifold_and_force_fall_together_with_it_unmoved() {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        let force_fall = CountLimits::new(&scaling).torque_force_fall_adc;
        let (p, f) = (TORQUE_STUCK_PRESSURE_FALL_COUNTS, force_fall);
        assert!(torque_falls(LegValves::TORQUE, p + 1, f + 1, 0));
        // Exactly the thresholds, or only one of the two falling: not stuck.
        assert!(!torque_falls(LegValves::TORQUE, p, f + 1, 0));
        assert!(!torque_falls(LegValves::TORQUE, p + 1, f, 0));
        assert!(!torque_falls(LegValves::TORQUE, 0, f + 20, 0));
        assert!(!torque_falls(LegValves::TORQUE, p + 20, 0, 0));
        // Within the unmoved band the encoder is still; beyond it the knee moved.
        assert!(torque_falls(
            LegValves::TORQUE,
            p + 20,
            f + 20,
            STUCK_ANGLE_COUNTS
        ));
        assert!(!torque_falls(
            LegValves::TORQUE,
            p + 20,
            f + 20,
            STUCK_ANGLE_COUNTS + 1
        ));
        // Other valve words: the cylinder is not joined to the PAM.
        for valves in [
            LegValves::HOLD_AIR,
            LegValves::DAMPER,
            LegValves::RELEASE_ALL,
        ] {
            assert!(!torque_falls(valves, p + 20, f + 20, 0), "{valves:?}");
        }
    }

    /// Pump off, legs holding from 2 ms; the reading steady at the start, then down by
    /// 13 counts (one more than the leak threshold) from `drop_ms` on. What is found.
    fn sealed_then_drop_at(drop_ms: u64, before: Actuators) -> FaultFlags {
        let (mut sup, scaling, mut sample) = setup();
        let start = sample.pressure_adc;
        let mut found = FaultFlags::NONE;
        for ms in 2..drop_ms + 3 {
            // `before` until 100 ms, then the sealed hold.
            let driven = if ms < 100 { before } else { holding() };
            sample.pressure_adc = if ms >= drop_ms {
                start - AIR_LEAK_FALL_COUNTS - 1
            } else {
                start
            };
            found = found.union(sup.check(ms * 1_000, &sample, driven, &scaling));
        }
        found
    }

    #[test]
    fn the_sealed_window_opens_on_the_first_sealed_tick_and_renews_exactly_after_the_window() {
        // The hold starts at 100 ms: a reading already 13 counts down then is the window's
        // first, not a fall from the tick before (the pump was still running).
        let pumping = closed_manifold();
        assert_eq!(sealed_then_drop_at(100, pumping), FaultFlags::NONE);
        assert_eq!(sealed_then_drop_at(100, Actuators::SAFE), FaultFlags::NONE);
        // A tick later it is a fall within the window.
        assert_eq!(
            sealed_then_drop_at(101, pumping),
            FaultFlags::NONE.with(Fault::AirLeak)
        );
        // The window opened at 100 ms: one tick before its end the fall counts, at its end
        // the reference is renewed first.
        let end_ms = 100 + SEALED_WINDOW_US / 1_000;
        assert_eq!(
            sealed_then_drop_at(end_ms - 1, pumping),
            FaultFlags::NONE.with(Fault::AirLeak)
        );
        assert_eq!(sealed_then_drop_at(end_ms, pumping), FaultFlags::NONE);
    }

    #[test]
    fn the_torque_reference_is_renewed_exactly_at_the_end_of_its_window() {
        // In torque from 2 ms, steady; at `at_ms` manifold and load cell step down past
        // both thresholds with the encoder unmoved.
        let fall_at = |at_ms: u64| {
            let (mut sup, scaling, mut sample) = setup();
            let limits = CountLimits::new(&scaling);
            let cal = *scaling.calibration();
            sample.force_adc[0] = cal.adc_from_force_n(150.0);
            let (p0, f0) = (sample.pressure_adc, sample.force_adc[0]);
            let torque = Actuators::SAFE.with_leg(Leg::Left, LegValves::TORQUE);
            let mut found = FaultFlags::NONE;
            for ms in 2..at_ms + 2 {
                if ms >= at_ms {
                    sample.pressure_adc = p0 - TORQUE_STUCK_PRESSURE_FALL_COUNTS - 1;
                    sample.force_adc[0] = f0 - limits.torque_force_fall_adc - 1;
                }
                found = found.union(sup.check(ms * 1_000, &sample, torque, &scaling));
            }
            found.contains(Fault::AngleSensorLeft)
        };
        let end_ms = 2 + TORQUE_STUCK_WINDOW_US / 1_000;
        assert!(fall_at(end_ms - 1));
        assert!(!fall_at(end_ms));
    }

    #[test]
    fn the_torque_window_renews_its_reference_after_a_second() {
        // The same falls spread over more than the window: manifold and force down one
        // count every 100 ms, 15 counts in 1.5 s, never more than 11 within a window.
        let (mut sup, scaling, mut sample) = setup();
        let cal = *scaling.calibration();
        sample.force_adc[0] = cal.adc_from_force_n(150.0);
        let (p0, f0) = (sample.pressure_adc, sample.force_adc[0]);
        let torque = Actuators::SAFE.with_leg(Leg::Left, LegValves::TORQUE);
        let mut found = FaultFlags::NONE;
        for ms in 2..1_502u64 {
            let k = ((ms - 2) / 100) as u16;
            sample.pressure_adc = p0 - k;
            sample.force_adc[0] = f0 - k * 4;
            found = found.union(sup.check(ms * 1_000, &sample, torque, &scaling));
        }
        assert!(!found.contains(Fault::AngleSensorLeft), "{found:?}");
    }

    #[test]
    fn the_pump_times_out_only_once_it_ran_longer_than_the_timeout() {
        let (mut sup, scaling, sample) = setup();
        // Pump and valve P on while both legs vent: no stuck-pressure window runs.
        let pumping = pump::drive(Actuators::SAFE, true);
        let on_us = 2_000;
        let at = |sup: &mut Supervisor, t_us: u64| {
            sup.check(t_us, &sample, pumping, &scaling)
                .contains(Fault::PumpTimeout)
        };
        assert!(!at(&mut sup, on_us));
        assert!(
            !at(&mut sup, on_us + PUMP_TIMEOUT_US),
            "exactly the timeout is allowed"
        );
        assert!(at(
            &mut sup,
            on_us + PUMP_TIMEOUT_US + CONTROL_PERIOD_US as u64
        ));
        assert!(
            sup.present().contains(Fault::PumpTimeout),
            "held while it runs"
        );
        assert!(
            !sup.check(
                on_us + PUMP_TIMEOUT_US + 2 * CONTROL_PERIOD_US as u64,
                &sample,
                Actuators::SAFE,
                &scaling
            )
            .contains(Fault::PumpTimeout),
            "gone once the pump is off"
        );
    }

    #[test]
    fn the_watchdog_reports_the_silence_in_whole_ms_once() {
        let mut sup = Supervisor::new();
        let timeout_us = 250_000;
        sup.open_session(10_000);
        assert_eq!(sup.check_watchdog(10_000 + timeout_us, timeout_us), None);
        assert_eq!(
            sup.check_watchdog(10_000 + timeout_us + 1_700, timeout_us),
            Some(251),
            "251.7 ms of silence reported as 251 ms"
        );
        assert!(sup.present().contains(Fault::HeartbeatLost));
        assert_eq!(
            sup.check_watchdog(10_000 + 2 * timeout_us, timeout_us),
            None,
            "once"
        );
        sup.host_frame(600_000);
        assert!(
            sup.present().contains(Fault::HeartbeatLost),
            "one frame after the silence is not yet a resumed heartbeat"
        );
        sup.host_frame(650_000);
        assert!(
            !sup.present().contains(Fault::HeartbeatLost),
            "the second frame ends the silence"
        );
        assert_eq!(
            sup.check_watchdog(650_000 + timeout_us + 1_000, timeout_us),
            Some(251)
        );
    }

    #[test]
    fn a_closed_session_has_no_watchdog_and_a_frame_does_not_restart_it() {
        let mut sup = Supervisor::new();
        sup.open_session(0);
        sup.close_session();
        assert_eq!(sup.check_watchdog(10_000_000, 250_000), None);
        sup.host_frame(10_000_000);
        assert_eq!(sup.check_watchdog(20_000_000, 250_000), None);
        assert!(!sup.present().contains(Fault::HeartbeatLost));
    }

    #[test]
    fn an_expired_watchdog_is_cleared_by_closing_the_session() {
        let mut sup = Supervisor::new();
        sup.open_session(0);
        assert_eq!(sup.check_watchdog(300_000, 250_000), Some(300));
        sup.close_session();
        assert!(!sup.present().contains(Fault::HeartbeatLost));
    }

    #[test]
    fn a_count_from_a_negative_or_undefined_real_is_zero_and_from_a_large_one_the_top() {
        assert_eq!(floor_count(-3.5), 0);
        assert_eq!(floor_count(f32::NAN), 0);
        assert_eq!(floor_count(0.99), 0);
        assert_eq!(floor_count(41.7), 41);
        assert_eq!(floor_count(1e9), ADC_MAX);
    }
}

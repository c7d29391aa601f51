//! The shared pump: regulation to the setpoint with hysteresis, valve P, and the pump-on
//! time (the paper's energy figure).
//!
//! - **Hysteresis.** The band is `[setpoint − hysteresis, setpoint]`, held in ADC counts
//!   ([`PressureBand`]): a charged manifold that falls below the lower edge needs a top-up;
//!   pumping stops at the upper edge. The cycle turns those into phase changes, the pump
//!   follows the phases.
//! - **Valve P** is energised (closed) while the pump runs and de-energised after each
//!   pumping interval, venting the pump line so that the next start is not against
//!   back-pressure (paper, Fig. 2). The pump restarts only after the line vented for
//!   [`PUMP_VENT_US`].
//! - **Interlock.** The pump runs only while every leg keeps its PAM apart from a sealed
//!   cylinder and does not vent it ([`may_pump`]): pumping during torque or air return would
//!   push air straight into a loaded cylinder.
//! - **Accounting.** [`Pump::account`] sees the actuator word actually driven (any mode) and
//!   reports each start and stop as `PumpChanged` with the total on-time.

use kneexo_protocol::{Actuators, EventKind, Leg, LegValves, Valve, ValvePosition};

use crate::limits::PUMP_VENT_US;
use crate::measure::Scaling;
use crate::outbox::Outbox;
use crate::settings::Settings;

/// The pressure band in ADC counts of the manifold sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PressureBand {
    /// Lowest reading at or above the setpoint.
    pub setpoint_adc: u16,
    /// Lowest reading at or above setpoint − hysteresis.
    pub top_up_adc: u16,
}

impl PressureBand {
    /// The band of `settings` as `scaling` reads it.
    pub fn new(settings: &Settings, scaling: &Scaling) -> PressureBand {
        PressureBand {
            setpoint_adc: scaling.pressure_adc_at_or_above(settings.setpoint_pa),
            top_up_adc: scaling.pressure_adc_at_or_above(settings.top_up_pa),
        }
    }

    /// Whether the manifold fell below the band: pump again.
    pub fn needs_top_up(&self, pressure_adc: u16) -> bool {
        pressure_adc < self.top_up_adc
    }

    /// Whether the manifold reached the setpoint: stop pumping.
    pub fn setpoint_reached(&self, pressure_adc: u16) -> bool {
        pressure_adc >= self.setpoint_adc
    }
}

/// Whether the legs' valves allow pumping: each leg in hold-air (1,2) or damper (2,2),
/// i.e. its PAM isolated from the cylinder and not vented.
pub fn may_pump(valves: Actuators) -> bool {
    Leg::BOTH.iter().all(|&leg| {
        let v = valves.leg(leg);
        v == LegValves::HOLD_AIR || v == LegValves::DAMPER
    })
}

/// `valves` with the pump and valve P set for a pump state.
pub fn drive(valves: Actuators, on: bool) -> Actuators {
    let p = if on {
        ValvePosition::Two
    } else {
        ValvePosition::One
    };
    valves.with_pump(on).with_valve(Valve::Pump, p)
}

/// The pump's state and its on-time account.
///
/// The total is kept as whole milliseconds and a microsecond remainder, both `u32`, so that
/// no 64-bit division is needed (it costs almost 3 KB of flash on the AVR), and a running
/// pump's time is added to it on every step ([`Pump::account`]), so that the step that
/// stops the pump carries a millisecond or two instead of dividing a whole run: the
/// division of a 3 s run cost that step ≈ 75 µs on the ATmega2560.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pump {
    on: bool,
    changed_us: u64,
    /// While on: the time up to which the run is in the total.
    accrued_us: u64,
    on_total_ms: u32,
    on_total_rem_us: u32,
}

impl Pump {
    /// Off since boot, nothing accounted.
    pub const fn new() -> Pump {
        Pump {
            on: false,
            changed_us: 0,
            accrued_us: 0,
            on_total_ms: 0,
            on_total_rem_us: 0,
        }
    }

    /// Whether the pump should run this step, given whether a leg asks for charging (and
    /// [`may_pump`] allows it).
    pub fn regulate(
        &self,
        now_us: u64,
        request: bool,
        pressure_adc: u16,
        band: &PressureBand,
    ) -> bool {
        if !request || band.setpoint_reached(pressure_adc) {
            false
        } else {
            self.on || now_us.saturating_sub(self.changed_us) >= PUMP_VENT_US
        }
    }

    /// Records the pump state as driven, every step: a running pump's time since the last
    /// step joins the total; emits `PumpChanged` on each change.
    pub fn account(&mut self, now_us: u64, on: bool, outbox: &mut Outbox) {
        if self.on && now_us > self.accrued_us {
            // A time earlier than the last (the clock went back) adds nothing, and the run
            // goes on from the latest time seen.
            (self.on_total_ms, self.on_total_rem_us) = self.with_run(now_us);
            self.accrued_us = now_us;
        }
        if on == self.on {
            return;
        }
        self.on = on;
        self.changed_us = now_us;
        self.accrued_us = now_us;
        outbox.event(
            now_us,
            EventKind::PumpChanged {
                on,
                pump_on_total_ms: self.on_total_ms,
            },
        );
    }

    /// Total pump-on time since boot up to `now_us`, ms.
    pub fn on_total_ms(&self, now_us: u64) -> u32 {
        if self.on {
            self.with_run(now_us).0
        } else {
            self.on_total_ms
        }
    }

    /// The total with the run since the last accrual added, as (ms, µs remainder). One
    /// run is bounded by the pump timeout, far below `u32::MAX` µs; longer ones saturate.
    fn with_run(&self, now_us: u64) -> (u32, u32) {
        // One 64-bit subtraction, and the high half tested for 0 (a run shorter than 71
        // minutes): each step of a running pump comes here. An earlier time adds nothing.
        let run_us = match now_us.checked_sub(self.accrued_us) {
            None => 0,
            Some(run_us) if run_us >> 32 == 0 => run_us as u32,
            Some(_) => u32::MAX,
        };
        let rem_us = self.on_total_rem_us.saturating_add(run_us);
        if rem_us < 1_000 {
            (self.on_total_ms, rem_us)
        } else if rem_us < 2_000 {
            // A step of the control period carries one ms at most: no division.
            (self.on_total_ms.saturating_add(1), rem_us - 1_000)
        } else {
            (
                self.on_total_ms.saturating_add(rem_us / 1_000),
                rem_us % 1_000,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use kneexo_protocol::sensor::SensorCalibration;

    fn band() -> (PressureBand, Scaling) {
        let scaling = Scaling::new(&SensorCalibration::DEFAULT);
        (PressureBand::new(&Settings::DEFAULT, &scaling), scaling)
    }

    #[test]
    fn band_edges_sit_on_the_configured_pressures() {
        let (b, s) = band();
        let settings = Settings::DEFAULT;
        assert!(b.setpoint_reached(b.setpoint_adc) && !b.setpoint_reached(b.setpoint_adc - 1));
        assert!(s.pressure_pa(b.setpoint_adc) >= settings.setpoint_pa);
        assert!(s.pressure_pa(b.setpoint_adc - 1) < settings.setpoint_pa);
        assert!(b.needs_top_up(b.top_up_adc - 1) && !b.needs_top_up(b.top_up_adc));
        assert!(s.pressure_pa(b.top_up_adc - 1) < settings.top_up_pa);
        assert!(s.pressure_pa(b.top_up_adc) >= settings.top_up_pa);
    }

    #[test]
    fn restarts_only_after_the_pump_line_vented() {
        let (b, _) = band();
        let mut outbox = Outbox::new();
        let mut pump = Pump::new();
        let low = b.top_up_adc - 40;
        assert!(pump.regulate(PUMP_VENT_US, true, low, &b));
        pump.account(PUMP_VENT_US, true, &mut outbox);
        assert!(!pump.regulate(PUMP_VENT_US + 5, true, b.setpoint_adc, &b));
        pump.account(2 * PUMP_VENT_US, false, &mut outbox);
        assert!(!pump.regulate(3 * PUMP_VENT_US - 1, true, low, &b));
        assert!(pump.regulate(3 * PUMP_VENT_US, true, low, &b));
        assert_eq!(
            pump.on_total_ms(10 * PUMP_VENT_US),
            (PUMP_VENT_US / 1_000) as u32
        );
    }

    #[test]
    fn sub_millisecond_remainders_carry_across_runs() {
        // Three runs of 1.5 ms each: 4.5 ms in all, so 4 whole ms; dropping each run's
        // remainder would give 3, keeping only its whole ms would too.
        let mut outbox = Outbox::new();
        let mut pump = Pump::new();
        let mut t_us = 0;
        for _ in 0..3 {
            pump.account(t_us, true, &mut outbox);
            t_us += 1_500;
            pump.account(t_us, false, &mut outbox);
            t_us += 10_000;
        }
        assert_eq!(pump.on_total_ms(t_us), 4);
        pump.account(t_us, true, &mut outbox);
        assert_eq!(
            pump.on_total_ms(t_us + 500),
            5,
            "the open run adds to the carried 0.5 ms"
        );
    }

    proptest::proptest! {
        /// Accounted step by step, with steps of any length (the control period, shorter,
        /// longer than 2 ms, none), the total is the whole ms of the pump's on-time at
        /// every step, before and after it is accounted (after, it is the value a
        /// `PumpChanged` carries).
        #[test]
        fn the_total_is_the_whole_ms_of_the_on_time_whatever_the_steps(
            steps in proptest::collection::vec((0u64..5_000, proptest::bool::ANY), 1..300),
        ) {
            let mut outbox = Outbox::booted();
            outbox.set_open(true);
            let mut pump = Pump::new();
            let (mut t_us, mut on_us, mut was_on) = (0u64, 0u64, false);
            for (dt_us, on) in steps {
                // A third of the steps are the regular 1 ms.
                let dt_us = if dt_us % 3 == 0 { 1_000 } else { dt_us };
                t_us += dt_us;
                if was_on {
                    on_us += dt_us;
                }
                proptest::prop_assert_eq!(pump.on_total_ms(t_us) as u64, on_us / 1_000);
                pump.account(t_us, on, &mut outbox);
                proptest::prop_assert_eq!(pump.on_total_ms(t_us) as u64, on_us / 1_000);
                was_on = on;
            }
        }
    }

    #[test]
    fn a_step_longer_than_u32_microseconds_saturates_rather_than_wraps() {
        // A host that steps once after 71.6 minutes of pumping: the run counts as
        // u32::MAX µs, not as what is left of it modulo 2^32.
        let mut outbox = Outbox::new();
        let mut pump = Pump::new();
        pump.account(0, true, &mut outbox);
        let later = (1u64 << 32) + 5_000;
        assert_eq!(pump.on_total_ms(later), u32::MAX / 1_000);
        pump.account(later, false, &mut outbox);
        assert_eq!(pump.on_total_ms(later), u32::MAX / 1_000);
    }

    #[test]
    fn a_step_that_brings_the_remainder_to_two_ms_carries_both() {
        // 0.5 ms, then 1.5 ms more: exactly 2 ms, past the one-ms carry of a regular step.
        let mut outbox = Outbox::new();
        let mut pump = Pump::new();
        pump.account(0, true, &mut outbox);
        pump.account(500, true, &mut outbox);
        pump.account(2_000, true, &mut outbox);
        assert_eq!(pump.on_total_ms(2_000), 2);
        pump.account(2_999, false, &mut outbox);
        assert_eq!(pump.on_total_ms(2_999), 2, "and 999 µs over");
    }

    #[test]
    fn a_clock_that_went_back_adds_nothing_and_the_run_goes_on_from_the_latest_time() {
        let mut outbox = Outbox::new();
        let mut pump = Pump::new();
        pump.account(0, true, &mut outbox);
        pump.account(5_000, true, &mut outbox);
        pump.account(3_000, true, &mut outbox);
        assert_eq!(pump.on_total_ms(3_000), 5);
        pump.account(6_500, false, &mut outbox);
        assert_eq!(pump.on_total_ms(6_500), 6, "5 ms, then 1.5 ms from 5 ms on");
    }

    #[test]
    fn valve_p_follows_the_pump() {
        let v = Actuators::SAFE.with_leg(Leg::Left, LegValves::HOLD_AIR);
        assert!(drive(v, true).energised(Valve::Pump) && drive(v, true).pump());
        assert!(!drive(v, false).energised(Valve::Pump) && !drive(v, false).pump());
        assert!(!may_pump(v), "the right leg releases all");
        assert!(may_pump(v.with_leg(Leg::Right, LegValves::DAMPER)));
        assert!(!may_pump(v.with_leg(Leg::Right, LegValves::TORQUE)));
    }
}

//! The paper's assisted sit-stand cycle, one state machine per leg, sharing the pump and the
//! manifold pressure. Every phase change goes through [`Cycle::set_phase`], which reports it
//! as `PhaseChanged` with its [`Cause`].
//!
//! ```text
//!  Safe ──arm (Assisted)──▶ ① ReleaseAll (1,1) ──Vented──▶ ② Charging (1,2), pump
//!  ② Charging ──SetpointReached──▶ ③ Charged (1,2)
//!  ③ Charged  ──RiseDetected──▶ ④ Torque (2,1)     ③ Charged ──TopUp──▶ ②
//!  ④ Torque   ──StandingDetected──▶ ⑤ Damper (2,2)
//!  ④ Torque   ──SeatedDetected──▶ ⑥ (rise given up, seated again)
//!  ⑤ Damper   ──SeatedDetected──▶ ⑥ AirReturn (2,1)
//!  ⑥ AirReturn ──AirReturned──▶ ⑦ Holding (1,2)
//!  ⑦ Holding  ──TopUp──▶ ② (next repetition)       ⑦ Holding ──RiseDetected──▶ ④
//!  any ──Command / Fault / Watchdog / EmergencyStop──▶ Safe
//! ```
//!
//! Triggers: *Vented* after [`RELEASE_ALL_US`]; *SetpointReached* and *TopUp* from the
//! pressure band ([`PressureBand`]); *RiseDetected* when the knee is seated (debounced) and
//! extends faster than the rise threshold; *StandingDetected* / *SeatedDetected* when the
//! debounced posture becomes standing / seated ([`crate::detect`]); *AirReturned* after the
//! configured air-return time. The two PAMs share the manifold, so *TopUp* waits while
//! either leg is in ④ or ⑥ (its PAM is exchanging air with its cylinder, and the pressure
//! drop is that exchange, not a loss), and a rise takes precedence over a top-up. A rise during ② gets no torque: the leg stays transparent
//! until charged. The paper's cycle has no ④→⑥ edge; it is the way back when a user sits
//! down again without standing up, so the leg does not stay in torque while seated.
//!
//! **Valve order.** A phase names its leg's valve pair ([`leg_valves`]); the pair driven
//! moves towards it one valve at a time ([`next_valves`]), the second valve
//! [`VALVE_SWITCH_US`] after the first (the valves' ≈ 2 ms switching time), and a leg
//! *closes before it opens*: of two valves that both change, the one going to position '2'
//! moves first. Position '2' of valve 1 seals the cylinder from the atmosphere and position
//! '2' of valve 2 isolates the PAM, so every intermediate pair is the damper (2,2), which
//! vents nothing. The two edges where it matters, from the paper's valve table:
//!
//! | edge | pairs | order | the other order would pass through |
//! | --- | --- | --- | --- |
//! | ③/⑦ → ④ (rise) | (1,2) → (2,1) | valve 1 to '2', then valve 2 to '1' | (1,1): the PAM's air out through the open clutch |
//! | ⑥ → ⑦ (air returned) | (2,1) → (1,2) | valve 2 to '2', then valve 1 to '1' | (1,1): the recovered air out of the PAM |
//!
//! This is the paper's "crucial" remark for the torque state: valve 1 back to '2' before
//! valve 2 lets the PAM's air into the cylinder. Every other edge changes one valve. The
//! safe state is not sequenced: it vents everything on purpose, at once (the controller's
//! gate drives [`Actuators::SAFE`] in the tick it is decided).

use kneexo_protocol::{Actuators, Cause, EventKind, Leg, LegValves, Mode, Phase, ValvePosition};

use crate::detect::{KneeState, Posture};
use crate::limits::{RELEASE_ALL_US, VALVE_SWITCH_US};
use crate::outbox::Outbox;
use crate::pump::PressureBand;
use crate::settings::Settings;

/// What both legs' transitions see of the shared pneumatics in one step.
#[derive(Clone, Copy)]
struct Shared {
    /// Manifold pressure, ADC counts.
    pressure_adc: u16,
    /// Whether a leg's PAM is joined to its cylinder (torque or air return).
    exchanging: bool,
}

/// The valves of a leg in a phase, as (valve 1, valve 2) in the paper's numbering.
pub const fn leg_valves(phase: Phase) -> LegValves {
    match phase {
        Phase::Safe | Phase::ReleaseAll | Phase::Bench => LegValves::RELEASE_ALL,
        Phase::Charging | Phase::Charged | Phase::Holding => LegValves::HOLD_AIR,
        Phase::Torque | Phase::AirReturn => LegValves::TORQUE,
        Phase::Damper => LegValves::DAMPER,
    }
}

/// The valve pair a leg drives next, on its way from `driven` (last changed at
/// `switched_us`) to `target`: unchanged until the last change is [`VALVE_SWITCH_US`] old,
/// then one valve, the one that closes first (see the module notes).
pub const fn next_valves(
    driven: LegValves,
    switched_us: u64,
    target: LegValves,
    now_us: u64,
) -> LegValves {
    let clutch_moves = driven.clutch as u8 != target.clutch as u8;
    let transfer_moves = driven.transfer as u8 != target.transfer as u8;
    if !clutch_moves && !transfer_moves {
        return driven;
    }
    if now_us.saturating_sub(switched_us) < VALVE_SWITCH_US {
        return driven;
    }
    if clutch_moves && transfer_moves {
        // Close before open: the valve going to '2' first (the clutch when both do).
        return if matches!(target.clutch, ValvePosition::Two)
            || matches!(target.transfer, ValvePosition::One)
        {
            LegValves {
                clutch: target.clutch,
                transfer: driven.transfer,
            }
        } else {
            LegValves {
                clutch: driven.clutch,
                transfer: target.transfer,
            }
        };
    }
    target
}

/// What the cycle asks of the outputs this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleOutput {
    /// The four leg valves (pump and valve P off).
    pub valves: Actuators,
    /// Whether a leg is charging and wants the pump.
    pub charging: bool,
}

#[derive(Debug, Clone, Copy)]
struct LegCycle {
    phase: Phase,
    since_us: u64,
    /// The valve pair driven, on its way to the phase's ([`next_valves`]).
    driven: LegValves,
    /// When `driven` last changed.
    switched_us: u64,
}

/// Both legs' state machines.
#[derive(Debug, Clone, Copy)]
pub struct Cycle {
    legs: [LegCycle; 2],
}

impl Default for Cycle {
    fn default() -> Self {
        Self::new()
    }
}

impl Cycle {
    /// Both legs safe.
    pub const fn new() -> Cycle {
        let leg = LegCycle {
            phase: Phase::Safe,
            since_us: 0,
            driven: LegValves::RELEASE_ALL,
            switched_us: 0,
        };
        Cycle { legs: [leg; 2] }
    }

    /// The phase of a leg.
    pub fn phase(&self, leg: Leg) -> Phase {
        self.legs[leg.index()].phase
    }

    /// The one place a phase changes: records the entry time and reports the change.
    pub fn set_phase(
        &mut self,
        leg: Leg,
        to: Phase,
        cause: Cause,
        now_us: u64,
        outbox: &mut Outbox,
    ) {
        let state = &mut self.legs[leg.index()];
        let from = state.phase;
        if from == to {
            return;
        }
        state.phase = to;
        state.since_us = now_us;
        outbox.event(
            now_us,
            EventKind::PhaseChanged {
                leg,
                from,
                to,
                cause,
            },
        );
    }

    /// Enters a mode's first phase on arming.
    pub fn arm(&mut self, mode: Mode, now_us: u64, outbox: &mut Outbox) {
        let first = match mode {
            Mode::Unassisted => Phase::Safe,
            Mode::Assisted => Phase::ReleaseAll,
            Mode::Bench => Phase::Bench,
        };
        for leg in Leg::BOTH {
            self.set_phase(leg, first, Cause::Command, now_us, outbox);
        }
    }

    /// Both legs to the safe phase; their valves are de-energised at once (the controller
    /// drives the safe state in this tick).
    pub fn to_safe(&mut self, cause: Cause, now_us: u64, outbox: &mut Outbox) {
        for leg in Leg::BOTH {
            self.set_phase(leg, Phase::Safe, cause, now_us, outbox);
            let state = &mut self.legs[leg.index()];
            if state.driven != LegValves::RELEASE_ALL {
                state.driven = LegValves::RELEASE_ALL;
                state.switched_us = now_us;
            }
        }
    }

    /// One step of the assisted cycle.
    pub fn update(
        &mut self,
        now_us: u64,
        knees: &[KneeState; 2],
        pressure_adc: u16,
        band: &PressureBand,
        settings: &Settings,
        outbox: &mut Outbox,
    ) -> CycleOutput {
        let mut valves = Actuators::SAFE;
        let mut charging = false;
        // The PAMs share the manifold: while a leg's PAM feeds its cylinder (torque) or takes
        // air back (air return), the manifold pressure is that exchange, not a loss to top up.
        let exchanging = Leg::BOTH
            .iter()
            .any(|l| matches!(self.phase(*l), Phase::Torque | Phase::AirReturn));
        for leg in Leg::BOTH {
            let knee = &knees[leg.index()];
            let shared = Shared {
                pressure_adc,
                exchanging,
            };
            if let Some((to, cause)) = self.next(leg, now_us, knee, shared, band, settings) {
                self.set_phase(leg, to, cause, now_us, outbox);
            }
            let state = &mut self.legs[leg.index()];
            charging |= state.phase == Phase::Charging;
            let next = next_valves(
                state.driven,
                state.switched_us,
                leg_valves(state.phase),
                now_us,
            );
            if next != state.driven {
                state.driven = next;
                state.switched_us = now_us;
            }
            valves = valves.with_leg(leg, next);
        }
        CycleOutput { valves, charging }
    }

    /// The transition a leg takes this step, if any.
    fn next(
        &self,
        leg: Leg,
        now_us: u64,
        knee: &KneeState,
        shared: Shared,
        band: &PressureBand,
        settings: &Settings,
    ) -> Option<(Phase, Cause)> {
        let pressure_adc = shared.pressure_adc;
        let state = &self.legs[leg.index()];
        let elapsed = now_us.saturating_sub(state.since_us);
        match state.phase {
            Phase::ReleaseAll if elapsed >= RELEASE_ALL_US => {
                Some((Phase::Charging, Cause::Vented))
            }
            Phase::Charging if band.setpoint_reached(pressure_adc) => {
                Some((Phase::Charged, Cause::SetpointReached))
            }
            // A rise takes precedence over a top-up: the user is standing up now.
            Phase::Charged | Phase::Holding if knee.rising(settings) => {
                Some((Phase::Torque, Cause::RiseDetected))
            }
            Phase::Charged | Phase::Holding
                if !shared.exchanging && band.needs_top_up(pressure_adc) =>
            {
                Some((Phase::Charging, Cause::TopUp))
            }
            Phase::Torque if knee.became == Some(Posture::Standing) => {
                Some((Phase::Damper, Cause::StandingDetected))
            }
            Phase::Torque | Phase::Damper if knee.became == Some(Posture::Seated) => {
                Some((Phase::AirReturn, Cause::SeatedDetected))
            }
            Phase::AirReturn if elapsed >= settings.air_return_us => {
                Some((Phase::Holding, Cause::AirReturned))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAIRS: [LegValves; 4] = [
        LegValves::RELEASE_ALL,
        LegValves::HOLD_AIR,
        LegValves::TORQUE,
        LegValves::DAMPER,
    ];

    fn changed(a: LegValves, b: LegValves) -> usize {
        usize::from(a.clutch != b.clutch) + usize::from(a.transfer != b.transfer)
    }

    /// Every transition between two valve pairs, on both legs, tick by tick at the 1 kHz
    /// control rate on the actuator word: one valve at a time, the second at least the
    /// switching time after the first, never through "release all" (which vents the PAM)
    /// unless it is an end of the transition, there within two switching times, the other
    /// leg's bits untouched.
    #[test]
    fn every_leg_transition_moves_one_valve_at_a_time_and_never_vents_on_the_way() {
        let tick_us = crate::CONTROL_PERIOD_US as u64;
        for leg in Leg::BOTH {
            let other = match leg {
                Leg::Left => Leg::Right,
                Leg::Right => Leg::Left,
            };
            for from in PAIRS {
                for to in PAIRS {
                    let t0 = 10_000_000;
                    let mut driven = from;
                    let mut switched_us = 0;
                    let mut word = Actuators::SAFE
                        .with_leg(other, LegValves::DAMPER)
                        .with_leg(leg, from);
                    let mut changes = Vec::new();
                    for tick in 0..10 {
                        let now_us = t0 + tick * tick_us;
                        let next = next_valves(driven, switched_us, to, now_us);
                        let next_word = word.with_leg(leg, next);
                        assert_eq!(next_word.leg(other), LegValves::DAMPER);
                        let n = changed(word.leg(leg), next_word.leg(leg));
                        assert!(n <= 1, "{from:?} → {to:?}: two valves in one tick");
                        if n == 1 {
                            changes.push(now_us);
                            switched_us = now_us;
                        }
                        if next == LegValves::RELEASE_ALL {
                            assert!(
                                from == LegValves::RELEASE_ALL || to == LegValves::RELEASE_ALL,
                                "{from:?} → {to:?} passes through release all"
                            );
                        }
                        driven = next;
                        word = next_word;
                    }
                    assert_eq!(word.leg(leg), to, "{from:?} → {to:?} arrives");
                    assert_eq!(changes.len(), changed(from, to), "{from:?} → {to:?}");
                    if let [first, second] = changes[..] {
                        assert_eq!(first, t0, "the first valve moves at once");
                        assert_eq!(second - first, VALVE_SWITCH_US, "{from:?} → {to:?}");
                    } else if let [first] = changes[..] {
                        assert_eq!(first, t0);
                    }
                }
            }
        }
    }

    #[test]
    fn the_rise_closes_the_clutch_first_and_the_air_return_isolates_the_pam_first() {
        let one_step = |from, to| next_valves(from, 0, to, VALVE_SWITCH_US);
        assert_eq!(
            one_step(LegValves::HOLD_AIR, LegValves::TORQUE),
            LegValves::DAMPER,
            "valve 1 to '2' before valve 2 lets the PAM's air into the cylinder"
        );
        assert_eq!(
            one_step(LegValves::TORQUE, LegValves::HOLD_AIR),
            LegValves::DAMPER,
            "valve 2 to '2' before valve 1 vents the cylinder"
        );
    }

    #[test]
    fn of_two_valves_both_going_to_two_the_clutch_moves_first() {
        assert_eq!(
            next_valves(
                LegValves::RELEASE_ALL,
                0,
                LegValves::DAMPER,
                VALVE_SWITCH_US
            ),
            LegValves::TORQUE,
            "(1,1) → (2,2): valve 1 seals the cylinder first"
        );
    }

    #[test]
    fn a_valve_waits_until_the_last_change_is_a_switching_time_old() {
        let from = LegValves::DAMPER;
        let to = LegValves::TORQUE;
        assert_eq!(
            next_valves(from, 5_000, to, 5_000 + VALVE_SWITCH_US - 1),
            from
        );
        assert_eq!(next_valves(from, 5_000, to, 5_000 + VALVE_SWITCH_US), to);
    }
}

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

use kneexo_protocol::{Actuators, Cause, EventKind, Leg, LegValves, Mode, Phase};

use crate::detect::{KneeState, Posture};
use crate::limits::RELEASE_ALL_US;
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

    /// Both legs to the safe phase.
    pub fn to_safe(&mut self, cause: Cause, now_us: u64, outbox: &mut Outbox) {
        for leg in Leg::BOTH {
            self.set_phase(leg, Phase::Safe, cause, now_us, outbox);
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
            let phase = self.phase(leg);
            charging |= phase == Phase::Charging;
            valves = valves.with_leg(leg, leg_valves(phase));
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

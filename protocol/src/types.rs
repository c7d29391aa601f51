//! Vocabulary shared by every message set: legs, valves, the actuator word, modes, the
//! controller's phases and their causes, faults.
//!
//! Valve naming follows the paper's pneumatic circuit (Fig. 2): per leg, **valve 1** is the
//! clutch (cylinder chamber to atmosphere in position '1', closed in '2') and **valve 2**
//! joins PAM and cylinder ('1') or isolates them ('2'); **valve P** in the control unit vents
//! the pump line. All five are monostable and normally open: *de-energised = position '1'*,
//! so a board without power vents everything and leaves the joint transparent.

use postcard_schema::Schema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// One side of the exoskeleton.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Leg {
    /// Left leg (index 0 in every per-leg array).
    Left,
    /// Right leg (index 1).
    Right,
}

impl Leg {
    /// Both legs, in array order.
    pub const BOTH: [Leg; 2] = [Leg::Left, Leg::Right];

    /// Index of this leg in per-leg arrays.
    #[inline]
    pub const fn index(self) -> usize {
        match self {
            Leg::Left => 0,
            Leg::Right => 1,
        }
    }
}

/// One of the five solenoid valves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Valve {
    /// Left valve 1: the clutch, cylinder chamber to atmosphere when de-energised.
    Left1,
    /// Left valve 2: PAM to cylinder when de-energised.
    Left2,
    /// Right valve 1.
    Right1,
    /// Right valve 2.
    Right2,
    /// Valve P: vents the pump line when de-energised.
    Pump,
}

impl Valve {
    /// All five valves in bit order.
    pub const ALL: [Valve; 5] = [
        Valve::Left1,
        Valve::Left2,
        Valve::Right1,
        Valve::Right2,
        Valve::Pump,
    ];

    /// Valve 1 (the clutch) of a leg.
    #[inline]
    pub const fn clutch(leg: Leg) -> Valve {
        match leg {
            Leg::Left => Valve::Left1,
            Leg::Right => Valve::Right1,
        }
    }

    /// Valve 2 (PAM to cylinder) of a leg.
    #[inline]
    pub const fn transfer(leg: Leg) -> Valve {
        match leg {
            Leg::Left => Valve::Left2,
            Leg::Right => Valve::Right2,
        }
    }

    /// Bit of this valve in [`Actuators`].
    #[inline]
    pub const fn bit(self) -> u8 {
        match self {
            Valve::Left1 => 1 << 0,
            Valve::Left2 => 1 << 1,
            Valve::Right1 => 1 << 2,
            Valve::Right2 => 1 << 3,
            Valve::Pump => 1 << 4,
        }
    }
}

/// Position of a 3/2 valve, numbered as in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum ValvePosition {
    /// Position '1', de-energised (the spring position).
    One,
    /// Position '2', energised.
    Two,
}

/// The states of the five valves and the pump: what the board drives, in one byte.
///
/// Bits 0–4 are the valves in [`Valve::ALL`] order (set = energised = position '2'),
/// bit 5 the pump (set = running). Bits 6 and 7 are reserved and must be zero: a byte with
/// them set does not decode, so a corrupted actuator word cannot be taken for a real one.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, Schema)]
pub struct Actuators(u8);

impl Actuators {
    /// Bit of the pump.
    pub const PUMP_BIT: u8 = 1 << 5;
    /// Bits that may be set.
    pub const VALID_BITS: u8 = 0b0011_1111;
    /// The safe state: every valve de-energised (position '1', everything vents, joint
    /// transparent) and the pump off.
    pub const SAFE: Actuators = Actuators(0);

    /// From the raw byte; `None` when a reserved bit is set.
    #[inline]
    pub const fn from_bits(bits: u8) -> Option<Actuators> {
        if bits & !Self::VALID_BITS == 0 {
            Some(Actuators(bits))
        } else {
            None
        }
    }

    /// The raw byte.
    #[inline]
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Position of one valve.
    #[inline]
    pub const fn valve(self, valve: Valve) -> ValvePosition {
        if self.0 & valve.bit() != 0 {
            ValvePosition::Two
        } else {
            ValvePosition::One
        }
    }

    /// Whether a valve is energised (position '2').
    #[inline]
    pub const fn energised(self, valve: Valve) -> bool {
        self.0 & valve.bit() != 0
    }

    /// With one valve set to a position.
    #[inline]
    #[must_use]
    pub const fn with_valve(self, valve: Valve, position: ValvePosition) -> Actuators {
        match position {
            ValvePosition::One => Actuators(self.0 & !valve.bit()),
            ValvePosition::Two => Actuators(self.0 | valve.bit()),
        }
    }

    /// Whether the pump runs.
    #[inline]
    pub const fn pump(self) -> bool {
        self.0 & Self::PUMP_BIT != 0
    }

    /// With the pump on or off.
    #[inline]
    #[must_use]
    pub const fn with_pump(self, on: bool) -> Actuators {
        if on {
            Actuators(self.0 | Self::PUMP_BIT)
        } else {
            Actuators(self.0 & !Self::PUMP_BIT)
        }
    }

    /// With both valves of a leg set to a [`LegValves`] combination.
    #[inline]
    #[must_use]
    pub const fn with_leg(self, leg: Leg, valves: LegValves) -> Actuators {
        self.with_valve(Valve::clutch(leg), valves.clutch)
            .with_valve(Valve::transfer(leg), valves.transfer)
    }

    /// The valve pair of one leg.
    #[inline]
    pub const fn leg(self, leg: Leg) -> LegValves {
        LegValves {
            clutch: self.valve(Valve::clutch(leg)),
            transfer: self.valve(Valve::transfer(leg)),
        }
    }

    /// Whether every valve is de-energised and the pump is off.
    #[inline]
    pub const fn is_safe(self) -> bool {
        self.0 == 0
    }
}

impl core::fmt::Debug for Actuators {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let p = |v: Valve| if self.energised(v) { '2' } else { '1' };
        write!(
            f,
            "Actuators(L{}{} R{}{} P{} pump {})",
            p(Valve::Left1),
            p(Valve::Left2),
            p(Valve::Right1),
            p(Valve::Right2),
            p(Valve::Pump),
            if self.pump() { "on" } else { "off" }
        )
    }
}

impl Serialize for Actuators {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_newtype_struct("Actuators", &self.0)
    }
}

impl<'de> Deserialize<'de> for Actuators {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(rename = "Actuators")]
        struct Raw(u8);
        let Raw(bits) = Raw::deserialize(deserializer)?;
        Actuators::from_bits(bits).ok_or_else(|| {
            serde::de::Error::invalid_value(
                serde::de::Unexpected::Unsigned(bits as u64),
                &"an actuator byte with bits 6 and 7 clear",
            )
        })
    }
}

#[cfg(feature = "proptest")]
impl proptest::arbitrary::Arbitrary for Actuators {
    type Parameters = ();
    type Strategy = proptest::strategy::Map<core::ops::Range<u8>, fn(u8) -> Actuators>;

    fn arbitrary_with(_: ()) -> Self::Strategy {
        use proptest::strategy::Strategy;
        (0..Actuators::VALID_BITS + 1).prop_map(Actuators)
    }
}

/// The two valves of one leg, as the paper names its exo states by (valve 1, valve 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LegValves {
    /// Valve 1, the clutch.
    pub clutch: ValvePosition,
    /// Valve 2, PAM to cylinder.
    pub transfer: ValvePosition,
}

impl LegValves {
    /// (1,1) "Release all": cylinder and PAM to atmosphere.
    pub const RELEASE_ALL: LegValves = LegValves {
        clutch: ValvePosition::One,
        transfer: ValvePosition::One,
    };
    /// (1,2) "Hold air, transparent": PAM isolated, cylinder vented.
    pub const HOLD_AIR: LegValves = LegValves {
        clutch: ValvePosition::One,
        transfer: ValvePosition::Two,
    };
    /// (2,1) "Torque" (active mode) and the air return: PAM and cylinder joined, sealed.
    pub const TORQUE: LegValves = LegValves {
        clutch: ValvePosition::Two,
        transfer: ValvePosition::One,
    };
    /// (2,2) "Quasi-passive damper": the cylinder sealed on its own.
    pub const DAMPER: LegValves = LegValves {
        clutch: ValvePosition::Two,
        transfer: ValvePosition::Two,
    };
}

/// Operating mode requested by the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Mode {
    /// "Release all": every valve de-energised, the joint transparent. The boot mode.
    Unassisted,
    /// The paper's assisted sit-stand cycle, run by the device's state machine.
    Assisted,
    /// Direct valve and pump control from the host, for rig tests; still supervised.
    Bench,
}

/// The controller's phase of one leg. Numbers in the docs are the paper's state numbers
/// (Fig. 9/10 of the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Phase {
    /// Disarmed, faulted or unassisted: the safe state, valves (1,1), pump off.
    #[default]
    Safe,
    /// ① Release all (1,1): vent PAM and cylinder to atmosphere before a session.
    ReleaseAll,
    /// ② Pumping: the pump fills the PAMs to the setpoint, leg in (1,2).
    Charging,
    /// ③ Hold air, transparent (1,2): charged, waiting for the rise.
    Charged,
    /// ④ Torque (2,1): rise detected, PAM air drives the cylinder.
    Torque,
    /// ⑤ Quasi-passive damper (2,2): standing; sitting down compresses the cylinder.
    Damper,
    /// ⑥ Air return (2,1): seated, the compressed cylinder air flows back into the PAM.
    AirReturn,
    /// ⑦ Transparent sitting (1,2): the PAM holds the recovered air, cylinder vented.
    Holding,
    /// Bench mode: the host drives the valves directly.
    Bench,
}

/// Why a phase changed. Every transition of the state machine names one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Cause {
    /// A host command (mode, arm, disarm).
    Command,
    /// Release-all vent time elapsed.
    Vented,
    /// Manifold pressure reached the setpoint.
    SetpointReached,
    /// Knee extension velocity beyond the rise threshold while seated.
    RiseDetected,
    /// Knee angle below the standing threshold long enough.
    StandingDetected,
    /// Knee angle above the seated threshold long enough.
    SeatedDetected,
    /// The air return time elapsed.
    AirReturned,
    /// Manifold pressure fell below the setpoint minus the hysteresis: top up.
    TopUp,
    /// The safety supervisor latched a fault.
    Fault,
    /// The host heartbeat was missing for longer than the timeout.
    Watchdog,
    /// Emergency stop.
    EmergencyStop,
}

/// One fault the safety supervisor can latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Fault {
    /// Manifold pressure above the ceiling.
    ManifoldOverPressure,
    /// Estimated cylinder pressure (load cell) above the ceiling.
    CylinderOverPressure,
    /// Pressure sensor out of range, stuck, jumping or disconnected.
    PressureSensor,
    /// Left angle encoder implausible.
    AngleSensorLeft,
    /// Right angle encoder implausible.
    AngleSensorRight,
    /// Left load cell implausible.
    ForceSensorLeft,
    /// Right load cell implausible.
    ForceSensorRight,
    /// The host heartbeat was missing for longer than the timeout.
    HeartbeatLost,
    /// Emergency stop commanded.
    EmergencyStop,
    /// The pump ran longer than its limit without reaching the setpoint (leak, weak pump).
    PumpTimeout,
    /// The pump fed a closed manifold and the pressure reading did not rise: a dead pump,
    /// valve P stuck venting, a leak the pump only balances, or a frozen transducer (the
    /// sensors cannot tell these apart).
    PumpNoRise,
    /// The manifold pressure fell while nothing should let air out (pump off, both legs
    /// holding their air): a leak of a PAM or the manifold, or a leg's valve 2 stuck
    /// joining its PAM to the vented cylinder.
    AirLeak,
}

impl Fault {
    /// Every fault, in bit order.
    pub const ALL: [Fault; 12] = [
        Fault::ManifoldOverPressure,
        Fault::CylinderOverPressure,
        Fault::PressureSensor,
        Fault::AngleSensorLeft,
        Fault::AngleSensorRight,
        Fault::ForceSensorLeft,
        Fault::ForceSensorRight,
        Fault::HeartbeatLost,
        Fault::EmergencyStop,
        Fault::PumpTimeout,
        Fault::PumpNoRise,
        Fault::AirLeak,
    ];

    /// Bit of this fault in [`FaultFlags`].
    #[inline]
    pub const fn bit(self) -> u16 {
        1 << (self as u16)
    }
}

/// A set of [`Fault`]s, one bit each (bit n = `Fault::ALL[n]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub struct FaultFlags(pub u16);

impl FaultFlags {
    /// No fault.
    pub const NONE: FaultFlags = FaultFlags(0);

    /// Whether a fault is in the set.
    #[inline]
    pub const fn contains(self, fault: Fault) -> bool {
        self.0 & fault.bit() != 0
    }

    /// With a fault added.
    #[inline]
    #[must_use]
    pub const fn with(self, fault: Fault) -> FaultFlags {
        FaultFlags(self.0 | fault.bit())
    }

    /// With a fault removed.
    #[inline]
    #[must_use]
    pub const fn without(self, fault: Fault) -> FaultFlags {
        FaultFlags(self.0 & !fault.bit())
    }

    /// The faults of both sets.
    #[inline]
    #[must_use]
    pub const fn union(self, other: FaultFlags) -> FaultFlags {
        FaultFlags(self.0 | other.0)
    }

    /// Whether no fault is set.
    #[inline]
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The faults in the set, in bit order.
    pub fn iter(self) -> impl Iterator<Item = Fault> {
        Fault::ALL.into_iter().filter(move |f| self.contains(*f))
    }
}

/// The five sensors of the device, as the board reads them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Sensor {
    /// AS5600 encoder of the left knee.
    AngleLeft,
    /// AS5600 encoder of the right knee.
    AngleRight,
    /// Manifold pressure sensor (sees both PAMs).
    Pressure,
    /// Load cell of the left cylinder.
    ForceLeft,
    /// Load cell of the right cylinder.
    ForceRight,
}

/// Which board a firmware runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum Board {
    /// Arduino Mega 2560 (ATmega2560), the paper's controller, on the bench or in an emulator
    /// (a processor-in-the-loop trace names its emulator in the header).
    Mega2560,
    /// A Cortex-M build (portability check, QEMU self-tests).
    CortexM,
    /// The firmware core compiled for the host, driven by the plant simulator.
    HostSimulator,
}

/// Why the board last started, as its hello reply reports it.
///
/// On the ATmega2560 the board reads it from MCUSR's flags at boot: PORF (power-on), EXTRF
/// (external reset pin), BORF (brown-out), WDRF (watchdog), JTRF (JTAG). When several flags
/// are set it reports one, by priority Watchdog > Jtag > PowerOn > BrownOut > External (a
/// slowly rising supply sets BORF with PORF: a power-on). A board that cannot tell reports
/// `Unknown`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema)]
#[cfg_attr(feature = "proptest", derive(proptest_derive::Arbitrary))]
pub enum ResetCause {
    /// Power applied (PORF).
    PowerOn,
    /// The external reset pin (EXTRF), e.g. the USB-serial adapter's DTR on an Arduino.
    External,
    /// The supply fell below the brown-out threshold (BORF).
    BrownOut,
    /// The watchdog timer expired (WDRF): the firmware hung or reset itself.
    Watchdog,
    /// A JTAG reset (JTRF).
    Jtag,
    /// Not known (no flag set, or a board without reset flags).
    Unknown,
}

//! Fault injection: the faults of `kneexo_protocol::sim::PlantFault`, injected now or
//! scheduled at a simulated time, and what each one does to the plant.
//!
//! - **Leak**: an orifice to atmosphere on a chamber, of the given effective diameter d:
//!   ISO 6358 with the conductance of an ideal nozzle of area πd²/4 (C = A·0.6847/(ρ0 √(R T0)),
//!   b = 0.528; derived), so that its choked flow is the isentropic nozzle flow.
//! - **ValveStuck**: the valve's spool goes to (and stays in) the given position whatever the
//!   board drives; it still travels at the valve's switching speed.
//! - **PumpWeak**: the pump delivers this share of its flow (0 % = dead); several multiply.
//! - **SensorStuck / Offset / Noisy / Disconnected**: see [`crate::sensors`].

use kneexo_protocol::sim::{Chamber, PlantFault};
use kneexo_protocol::types::{Sensor, Valve, ValvePosition};

use crate::error::PlantError;
use crate::valve::{Orifice, RHO0_KG_PER_M3};

/// Most faults the plant keeps at once (active and pending).
pub const MAX_FAULTS: usize = 16;

/// Critical pressure ratio of an ideal nozzle, (2/(γ+1))^(γ/(γ−1)) for γ = 1.4.
pub const NOZZLE_CRITICAL_RATIO: f64 = 0.528;

/// Injected and scheduled faults.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Faults {
    pending: Vec<(f64, PlantFault)>,
    active: Vec<PlantFault>,
}

impl Faults {
    /// Checks a fault's values.
    pub fn validate(fault: &PlantFault) -> Result<(), PlantError> {
        match *fault {
            PlantFault::Leak { diameter_um: 0, .. } => {
                Err(PlantError::InvalidFault("leak diameter 0 µm"))
            }
            PlantFault::PumpWeak { flow_percent } if flow_percent > 100 => {
                Err(PlantError::InvalidFault("pump flow above 100 %"))
            }
            _ => Ok(()),
        }
    }

    /// Schedules `fault` at `at_s` (active from the first step starting at or after it).
    pub fn schedule(&mut self, at_s: f64, fault: PlantFault) -> Result<(), PlantError> {
        Self::validate(&fault)?;
        if !at_s.is_finite() {
            return Err(PlantError::InvalidTime(at_s));
        }
        if self.pending.len() + self.active.len() >= MAX_FAULTS {
            return Err(PlantError::TooManyFaults(MAX_FAULTS));
        }
        self.pending.push((at_s, fault));
        Ok(())
    }

    /// Makes every fault due at `now_s` active, in the order they were scheduled.
    #[inline]
    pub fn activate_due(&mut self, now_s: f64) {
        if self.pending.iter().any(|(at, _)| *at <= now_s) {
            let (due, later): (Vec<_>, Vec<_>) =
                self.pending.drain(..).partition(|(at, _)| *at <= now_s);
            self.active.extend(due.into_iter().map(|(_, f)| f));
            self.pending = later;
        }
    }

    /// Removes every fault, active and pending.
    pub fn clear(&mut self) {
        self.pending.clear();
        self.active.clear();
    }

    /// Active faults, in activation order.
    pub fn active(&self) -> &[PlantFault] {
        &self.active
    }

    /// Faults scheduled for later, with their times.
    pub fn pending(&self) -> &[(f64, PlantFault)] {
        &self.pending
    }

    /// Where a stuck valve sits, if it is stuck (the latest fault wins).
    #[inline]
    pub fn valve_override(&self, valve: Valve) -> Option<ValvePosition> {
        self.active.iter().rev().find_map(|f| match *f {
            PlantFault::ValveStuck { valve: v, position } if v == valve => Some(position),
            _ => None,
        })
    }

    /// Share of nominal flow the pump delivers.
    #[inline]
    pub fn pump_share(&self) -> f64 {
        self.active
            .iter()
            .map(|f| match *f {
                PlantFault::PumpWeak { flow_percent } => f64::from(flow_percent) / 100.0,
                _ => 1.0,
            })
            .product()
    }

    /// The leak orifice of a chamber (all its leaks together), if it has any.
    pub fn leak(
        &self,
        chamber: Chamber,
        gas_constant: f64,
        reference_temperature_k: f64,
    ) -> Option<Orifice> {
        let area: f64 = self
            .active
            .iter()
            .map(|f| match *f {
                PlantFault::Leak {
                    chamber: c,
                    diameter_um,
                } if c == chamber => {
                    let d = f64::from(diameter_um) * 1e-6;
                    core::f64::consts::PI * d * d / 4.0
                }
                _ => 0.0,
            })
            .sum();
        (area > 0.0).then(|| Orifice {
            conductance: area * 0.6847
                / (RHO0_KG_PER_M3 * (gas_constant * reference_temperature_k).sqrt()),
            critical_ratio: NOZZLE_CRITICAL_RATIO,
        })
    }

    /// The active faults that concern one sensor, in activation order.
    pub fn sensor_faults(&self, sensor: Sensor) -> impl Iterator<Item = &PlantFault> {
        self.active.iter().filter(move |f| match **f {
            PlantFault::SensorStuck { sensor: s }
            | PlantFault::SensorOffset { sensor: s, .. }
            | PlantFault::SensorNoisy { sensor: s, .. }
            | PlantFault::SensorDisconnected { sensor: s } => s == sensor,
            _ => false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scheduled_faults_activate_on_time_and_invalid_ones_are_refused() {
        let mut f = Faults::default();
        f.schedule(1.0, PlantFault::PumpWeak { flow_percent: 50 })
            .unwrap();
        f.activate_due(0.5);
        assert_eq!(f.pump_share(), 1.0);
        f.activate_due(1.0);
        assert_eq!(f.pump_share(), 0.5);
        assert!(
            f.schedule(0.0, PlantFault::PumpWeak { flow_percent: 101 })
                .is_err()
        );
        assert!(
            f.schedule(f64::NAN, PlantFault::PumpWeak { flow_percent: 1 })
                .is_err()
        );
        let leak = PlantFault::Leak {
            chamber: Chamber::PamLeft,
            diameter_um: 0,
        };
        assert!(f.schedule(0.0, leak).is_err());
    }

    #[test]
    fn leak_conductance_is_the_ideal_nozzle() {
        let mut f = Faults::default();
        f.schedule(
            0.0,
            PlantFault::Leak {
                chamber: Chamber::Manifold,
                diameter_um: 1000,
            },
        )
        .unwrap();
        f.activate_due(0.0);
        let o = f.leak(Chamber::Manifold, 287.05, 293.15).unwrap();
        // ~0.2 l/(s·bar) per mm² of nozzle.
        let c_l_per_s_bar = o.conductance * 1e8;
        let area_mm2 = core::f64::consts::PI / 4.0;
        assert!(
            (c_l_per_s_bar / area_mm2 - 0.1993).abs() < 1e-3,
            "{c_l_per_s_bar}"
        );
        assert!(f.leak(Chamber::PamLeft, 287.05, 293.15).is_none());
    }
}

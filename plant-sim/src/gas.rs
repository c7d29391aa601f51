//! The gas law of every chamber: air mass is the state, absolute pressure follows from mass
//! and volume. Isothermal by default (the paper, p·V = m·R·T); with a polytropic exponent
//! n > 1 the gas is barotropic, p = p_atm (ρ/ρ_atm)^n, so a closed chamber follows p·V^n =
//! const and its temperature T = T_ref (p/p_atm)^((n−1)/n) enters the valve flows.

use kneexo_protocol::units::ATMOSPHERE_PA;

use crate::params::GasParams;

/// The gas law with its constants precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Gas {
    n: f64,
    /// R·T, J/kg.
    rt: f64,
    /// Density at atmospheric pressure, kg/m³.
    rho_atm: f64,
    /// √(293.15 K / T): the ISO 6358 reference-temperature factor at atmospheric temperature.
    temperature_factor_atm: f64,
}

impl Gas {
    /// From the gas parameters.
    pub fn new(params: &GasParams) -> Gas {
        let rt = params.gas_constant_j_per_kg_k * params.temperature_k;
        Gas {
            n: params.polytropic_exponent,
            rt,
            rho_atm: ATMOSPHERE_PA / rt,
            temperature_factor_atm: (293.15 / params.temperature_k).sqrt(),
        }
    }

    /// Whether the gas is isothermal (n = 1).
    #[inline]
    pub fn isothermal(&self) -> bool {
        self.n == 1.0
    }

    /// Absolute pressure (Pa) of `mass_kg` in `volume_m3`.
    #[inline]
    pub fn pressure_pa(&self, mass_kg: f64, volume_m3: f64) -> f64 {
        if self.isothermal() {
            mass_kg * self.rt / volume_m3
        } else {
            ATMOSPHERE_PA * (mass_kg / (volume_m3 * self.rho_atm)).powf(self.n)
        }
    }

    /// Air mass (kg) in `volume_m3` at `pressure_pa`.
    #[inline]
    pub fn mass_kg(&self, pressure_pa: f64, volume_m3: f64) -> f64 {
        if self.isothermal() {
            pressure_pa * volume_m3 / self.rt
        } else {
            self.rho_atm * volume_m3 * (pressure_pa / ATMOSPHERE_PA).powf(1.0 / self.n)
        }
    }

    /// ∂m/∂p at constant volume, kg/Pa.
    #[inline]
    pub fn dmass_dpressure(&self, pressure_pa: f64, volume_m3: f64) -> f64 {
        self.mass_kg(pressure_pa, volume_m3) / (self.n * pressure_pa)
    }

    /// √(T_ref/T) of gas at `pressure_pa` (ISO 6358's temperature correction).
    #[inline]
    pub fn temperature_factor(&self, pressure_pa: f64) -> f64 {
        if self.isothermal() {
            self.temperature_factor_atm
        } else {
            self.temperature_factor_atm
                * (pressure_pa / ATMOSPHERE_PA).powf(-(self.n - 1.0) / (2.0 * self.n))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn pressure_and_mass_are_inverse_and_polytropic_closed_chamber_follows_pv_n() {
        let mut gas = Params::default().gas;
        for n in [1.0, 1.2, 1.4] {
            gas.polytropic_exponent = n;
            let g = Gas::new(&gas);
            let m = g.mass_kg(4.2e5, 50e-6);
            assert!((g.pressure_pa(m, 50e-6) / 4.2e5 - 1.0).abs() < 1e-12);
            let p2 = g.pressure_pa(m, 25e-6);
            assert!((p2 / 4.2e5 - 2f64.powf(n)).abs() < 1e-9, "n {n}");
        }
    }
}

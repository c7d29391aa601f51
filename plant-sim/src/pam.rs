//! The pneumatic artificial muscle (Festo DMSP-20-100N-RM-RM), as the paper models it:
//! contraction ε(p) from the identified polynomial (paper Eq. 2, p in bar gauge, ε in percent
//! of L0), length L_m = L0 (1 − ε/100), and volume by Martens & Boblan's formula (paper Eq. 3)
//! with the thread length L_f and number of turns n from Chou & Hannaford:
//!
//! V_m = (L_m L_f² − L_m³) / (4π n²), L_f = L0 / cos θ0, n = L0 tan θ0 / (π D0),
//!
//! plus the volume of its tube (paper Eq. 6). Eq. 2 is a fit over the pressures of the
//! experiment; below 0 bar gauge ε is held at ε(0) (a PAM does not contract under vacuum) and
//! it is capped at the muscle's maximum contraction (25 %, paper).
//!
//! The chamber's state is its air mass; [`Pam::solve`] finds the pressure at which the
//! mass fills the pressure-dependent volume.

use kneexo_protocol::units::{PA_PER_BAR, bar_gauge_from_pa};

use crate::error::PlantError;
use crate::gas::Gas;
use crate::params::PamParams;

/// The PAM with its Martens constants precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Pam {
    c: [f64; 5],
    max_contraction_percent: f64,
    rest_length_m: f64,
    /// L_f², m².
    thread_length_sq: f64,
    /// 1/(4π n²).
    inv_4pi_n2: f64,
    tube_volume_m3: f64,
}

/// The PAM chamber at one pressure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PamPoint {
    /// Absolute pressure, Pa.
    pub pressure_pa: f64,
    /// Contraction, percent of L0.
    pub contraction_percent: f64,
    /// Muscle length L_m, m.
    pub length_m: f64,
    /// Chamber volume (muscle and tube), m³.
    pub volume_m3: f64,
    /// Air mass, kg.
    pub mass_kg: f64,
    /// dm/dp of the chamber along its pressure-volume curve, kg/Pa.
    pub dmass_dpressure: f64,
}

impl Pam {
    /// From the PAM parameters and the volume of its tube.
    pub fn new(params: &PamParams, tube_volume_m3: f64) -> Pam {
        let l0 = params.rest_length_m;
        let theta = params.braid_angle_rad;
        let lf = l0 / theta.cos();
        let n = l0 * theta.tan() / (core::f64::consts::PI * params.rest_diameter_m);
        Pam {
            c: params.contraction_coefficients,
            max_contraction_percent: params.max_contraction_percent,
            rest_length_m: l0,
            thread_length_sq: lf * lf,
            inv_4pi_n2: 1.0 / (4.0 * core::f64::consts::PI * n * n),
            tube_volume_m3,
        }
    }

    /// Eq. 2: contraction (percent) and its slope (percent per bar) at a gauge pressure in bar,
    /// held at ε(0) below 0 bar and capped at the maximum contraction.
    #[inline]
    pub fn contraction(&self, p_bar_gauge: f64) -> (f64, f64) {
        let c = &self.c;
        if p_bar_gauge <= 0.0 {
            return (c[4].min(self.max_contraction_percent), 0.0);
        }
        let p = p_bar_gauge;
        let eps = (((c[0] * p + c[1]) * p + c[2]) * p + c[3]) * p + c[4];
        if eps >= self.max_contraction_percent {
            return (self.max_contraction_percent, 0.0);
        }
        let slope = ((4.0 * c[0] * p + 3.0 * c[1]) * p + 2.0 * c[2]) * p + c[3];
        (eps, slope)
    }

    /// Martens volume of the muscle alone at length `l` (m), m³.
    #[inline]
    pub fn muscle_volume_m3(&self, l: f64) -> f64 {
        (l * self.thread_length_sq - l * l * l) * self.inv_4pi_n2
    }

    /// Length (m) of the muscle at an absolute pressure (Pa).
    #[inline]
    pub fn length_m(&self, pressure_pa: f64) -> f64 {
        let (eps, _) = self.contraction(bar_gauge_from_pa(pressure_pa));
        self.rest_length_m * (1.0 - eps / 100.0)
    }

    /// The chamber at an absolute pressure.
    #[inline]
    pub fn at_pressure(&self, gas: &Gas, pressure_pa: f64) -> PamPoint {
        let (eps, slope) = self.contraction(bar_gauge_from_pa(pressure_pa));
        let l = self.rest_length_m * (1.0 - eps / 100.0);
        let volume = self.muscle_volume_m3(l) + self.tube_volume_m3;
        let dv_dl = (self.thread_length_sq - 3.0 * l * l) * self.inv_4pi_n2;
        let dl_dp = -self.rest_length_m * slope / (100.0 * PA_PER_BAR);
        let mass = gas.mass_kg(pressure_pa, volume);
        let dmass = gas.dmass_dpressure(pressure_pa, volume) + mass / volume * dv_dl * dl_dp;
        PamPoint {
            pressure_pa,
            contraction_percent: eps,
            length_m: l,
            volume_m3: volume,
            mass_kg: mass,
            dmass_dpressure: dmass,
        }
    }

    /// The chamber holding `mass_kg`, by safeguarded Newton iteration started from the
    /// tangent prediction off `previous` (the chamber's last solution).
    pub fn solve(&self, gas: &Gas, mass_kg: f64, previous: &PamPoint) -> PamPoint {
        let mut lo = 0.0f64;
        let mut hi = f64::INFINITY;
        let predicted =
            previous.pressure_pa + (mass_kg - previous.mass_kg) / previous.dmass_dpressure;
        let mut p = if predicted > 0.0 && predicted.is_finite() {
            predicted
        } else {
            0.5 * previous.pressure_pa.max(1.0)
        };
        let mut point = self.at_pressure(gas, p);
        for _ in 0..60 {
            let residual = point.mass_kg - mass_kg;
            if residual.abs() <= 1e-11 * mass_kg {
                break;
            }
            if residual > 0.0 {
                hi = hi.min(p);
            } else {
                lo = lo.max(p);
            }
            let mut next = p - residual / point.dmass_dpressure;
            if !(next > lo && next < hi) {
                next = if hi.is_finite() {
                    0.5 * (lo + hi)
                } else {
                    2.0 * p.max(lo)
                };
            }
            let converged = (next - p).abs() <= 1e-12 * p;
            p = next;
            point = self.at_pressure(gas, p);
            if converged {
                break;
            }
        }
        point
    }

    /// Checks that the chamber's mass grows with pressure over 0–10 bar gauge, so that
    /// [`Pam::solve`] has one answer.
    pub fn check_invertible(&self, gas: &Gas) -> Result<(), PlantError> {
        let mut last = 0.0;
        for i in 0..=1000 {
            let p_bar = i as f64 * 0.01;
            let point = self.at_pressure(gas, kneexo_protocol::units::pa_from_bar_gauge(p_bar));
            if point.dmass_dpressure <= 0.0 || point.mass_kg <= last {
                return Err(PlantError::PamNotInvertible {
                    pressure_bar_gauge: p_bar,
                });
            }
            last = point.mass_kg;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use kneexo_protocol::units::pa_from_bar_gauge;

    fn pam() -> (Pam, Gas) {
        let p = Params::default();
        (Pam::new(&p.pam, p.pam_tube_volume_m3()), Gas::new(&p.gas))
    }

    #[test]
    fn eq2_contractions_at_the_papers_pressures() {
        let (pam, _) = pam();
        let eps = |p: f64| pam.contraction(p).0;
        let poly =
            |p: f64| 0.1022 * p.powi(4) - 1.3370 * p.powi(3) + 5.1426 * p * p - 0.8131 * p + 0.4189;
        for p in [3.32, 3.2, 2.46, 1.85] {
            assert!((eps(p) - poly(p)).abs() < 1e-12, "{p}");
        }
        assert!((eps(3.32) - 17.894).abs() < 1e-3);
        assert!((eps(1.85) - 9.247).abs() < 1e-3);
        assert_eq!(eps(-0.5), 0.4189);
        assert_eq!(eps(8.0), 25.0);
    }

    #[test]
    fn martens_volume_at_rest_is_the_cylinder_of_the_rest_shape() {
        let (pam, _) = pam();
        let v = pam.muscle_volume_m3(0.1);
        let expected = core::f64::consts::PI * 0.01 * 0.01 * 0.1;
        assert!((v / expected - 1.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn solve_inverts_at_pressure() {
        let (pam, gas) = pam();
        for bar in [-0.5, 0.0, 0.05, 1.0, 1.85, 3.2, 6.0, 9.0] {
            let p = pa_from_bar_gauge(bar);
            let m = pam.at_pressure(&gas, p).mass_kg;
            for guess in [1e5, 3e5, 9e5] {
                let s = pam.solve(&gas, m, &pam.at_pressure(&gas, guess));
                assert!(
                    (s.pressure_pa / p - 1.0).abs() < 1e-10,
                    "{bar} from {guess}"
                );
            }
        }
    }
}

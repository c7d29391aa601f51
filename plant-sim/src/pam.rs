//! The pneumatic artificial muscle (Festo DMSP-20-100N-RM-RM): its free contraction, its
//! force law and its volume.
//!
//! **Free contraction** (the paper's Eq. 2, identified with the muscle unloaded on its linear
//! bearing): ε_f(p) = c1 p⁴ + c2 p³ + c3 p² + c4 p + c5, p in bar gauge, ε in percent of L0.
//! Below 0 bar gauge ε_f is held at ε_f(0) (a PAM does not contract under vacuum); it is
//! capped at the muscle's maximum contraction (25 %, paper).
//!
//! **Force law.** In the actuator the muscle is in series with the cylinder and carries its
//! rod force as tension F ≥ 0, so its length follows pressure *and* load. Tondu and Lopez
//! ("Modeling and control of McKibben artificial muscle robot actuators", 2000) write the
//! tension of a braided muscle of rest radius r0 and rest braid angle α0 as
//!
//! F = π r0² p [a (1 − k ε)² − b],  a = 3/tan²α0, b = 1/sin²α0,
//!
//! with k an empirical correction of the ideal (k = 1) cylinder model. Here k is not a new
//! constant: it follows, at each pressure, from the paper's measurement — F = 0 at ε_f(p)
//! gives (1 − k ε_f)² = b/a = s0², s0 = 1/(√3 cos α0). Solved for the contraction,
//!
//! ε(p, F) = ε_f(p) (1 − √(s0² + F/(a π r0² p))) / (1 − s0),
//!
//! which is Eq. 2 exactly when unloaded and shortens less (is stretched) under tension. α0 is
//! the braid angle the volume formula already uses (fitted). Below rest length the braid
//! would have to extend: ε is held ≥ 0 (the muscle at L0 takes any further tension; assumed).
//!
//! **Volume** by Martens and Boblan ("Modeling the static force of a Festo pneumatic muscle
//! actuator", 2017; the paper's Eq. 3) with the thread length and turns of Chou and
//! Hannaford ("Measurement and modeling of McKibben pneumatic artificial muscles", 1996):
//! V_m = (L_m L_f² − L_m³) / (4π n²), L_f = L0 / cos α0, n = L0 tan α0 / (π D0), plus the
//! volume of its tube (the paper's Eq. 6).

use kneexo_protocol::units::{ATMOSPHERE_PA, PA_PER_BAR, bar_gauge_from_pa};

use crate::params::PamParams;

/// The PAM with its constants precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Pam {
    c: [f64; 5],
    max_contraction_percent: f64,
    rest_length_m: f64,
    /// Length at the largest contraction, m.
    min_length_m: f64,
    /// L_f², m².
    thread_length_sq: f64,
    /// 1/(4π n²).
    inv_4pi_n2: f64,
    tube_volume_m3: f64,
    /// s0² = b/a of the force law.
    s0_sq: f64,
    /// 1/(1 − s0).
    inv_one_minus_s0: f64,
    /// 1/(a π r0²), 1/m².
    inv_a_area: f64,
    /// L0/100: length per percent of contraction, m.
    length_per_percent_m: f64,
}

/// 1/[`PA_PER_BAR`], for the slope ∂ε/∂p by a multiplication (the muscle's law runs in every
/// iteration of every leg solve, where the divisions are the long part of the work).
const BAR_PER_PA: f64 = 1.0 / PA_PER_BAR;

/// The muscle's length under a pressure and a tension, with its sensitivities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loaded {
    /// Contraction, percent of L0.
    pub contraction_percent: f64,
    /// Length L_m, m.
    pub length_m: f64,
    /// ∂L/∂p at constant tension, m/Pa.
    pub dl_dp: f64,
    /// ∂L/∂F at constant pressure, m/N.
    pub dl_df: f64,
}

/// The PAM chamber at one pressure and tension.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PamPoint {
    /// Absolute pressure, Pa.
    pub pressure_pa: f64,
    /// Tension the muscle carries, N (≥ 0).
    pub tension_n: f64,
    /// Contraction, percent of L0.
    pub contraction_percent: f64,
    /// Muscle length L_m, m.
    pub length_m: f64,
    /// Chamber volume (muscle and tube), m³.
    pub volume_m3: f64,
    /// Air mass, kg.
    pub mass_kg: f64,
    /// dm/dp of the chamber at constant tension and temperature, kg/Pa.
    pub dmass_dpressure: f64,
}

impl Pam {
    /// From the PAM parameters and the volume of its tube.
    pub fn new(params: &PamParams, tube_volume_m3: f64) -> Pam {
        let l0 = params.rest_length_m;
        let theta = params.braid_angle_rad;
        let lf = l0 / theta.cos();
        let n = l0 * theta.tan() / (core::f64::consts::PI * params.rest_diameter_m);
        let a = 3.0 / theta.tan().powi(2);
        let r0 = params.rest_diameter_m / 2.0;
        let s0 = 1.0 / (3f64.sqrt() * theta.cos());
        Pam {
            c: params.contraction_coefficients,
            max_contraction_percent: params.max_contraction_percent,
            rest_length_m: l0,
            min_length_m: l0 * (1.0 - params.max_contraction_percent / 100.0),
            thread_length_sq: lf * lf,
            inv_4pi_n2: 1.0 / (4.0 * core::f64::consts::PI * n * n),
            tube_volume_m3,
            s0_sq: s0 * s0,
            inv_one_minus_s0: 1.0 / (1.0 - s0),
            inv_a_area: 1.0 / (a * core::f64::consts::PI * r0 * r0),
            length_per_percent_m: l0 / 100.0,
        }
    }

    /// Eq. 2: free contraction (percent) and its slope (percent per bar) at a gauge pressure
    /// in bar, held at ε(0) below 0 bar and capped at the maximum contraction.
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

    /// Rest length L0, m.
    #[inline]
    pub fn rest_length_m(&self) -> f64 {
        self.rest_length_m
    }

    /// Length at the largest contraction, m.
    #[inline]
    pub fn min_length_m(&self) -> f64 {
        self.min_length_m
    }

    /// Unloaded length (m) at an absolute pressure (Pa): Eq. 2.
    #[inline]
    pub fn free_length_m(&self, pressure_pa: f64) -> f64 {
        let (eps, _) = self.contraction(bar_gauge_from_pa(pressure_pa));
        self.rest_length_m * (1.0 - eps / 100.0)
    }

    /// Length under `tension_n` (clamped at 0: a PAM carries no compression) at gauge
    /// pressure `gauge_pa`, by the force law of the module doc.
    ///
    /// Written for the leg solve's inner loop: the constant divisors are precomputed
    /// reciprocals, and 1/p and 1/√(s0² + φ) are each taken once.
    #[inline]
    pub fn loaded(&self, gauge_pa: f64, tension_n: f64) -> Loaded {
        let tension = tension_n.max(0.0);
        // Pa to bar by division, as the other callers of `contraction` do, so that unloaded
        // the length is Eq. 2's to the bit (this division runs beside 1/p, not after it).
        let (eps_free, slope_per_bar) = self.contraction(gauge_pa / PA_PER_BAR);
        // At zero tension ∂ε/∂F is the slope of the law's limit F → 0⁺, where it is smooth.
        let (eps, de_dp, de_df) = if gauge_pa <= 0.0 {
            let eps = if tension == 0.0 { eps_free } else { 0.0 };
            (eps, 0.0, 0.0)
        } else {
            let inv_gauge = 1.0 / gauge_pa;
            let phi = tension * self.inv_a_area * inv_gauge;
            let root = (self.s0_sq + phi).sqrt();
            // Unloaded the shape is 1 exactly (the muscle follows Eq. 2 to the bit), which the
            // product with the rounded 1/(1 − s0) would not guarantee.
            let shape = if phi == 0.0 {
                1.0
            } else {
                (1.0 - root) * self.inv_one_minus_s0
            };
            let eps = eps_free * shape;
            if eps <= 0.0 {
                (0.0, 0.0, 0.0)
            } else {
                let de_dphi = -0.5 * eps_free * self.inv_one_minus_s0 / root;
                let de_dp = slope_per_bar * BAR_PER_PA * shape - de_dphi * phi * inv_gauge;
                (eps, de_dp, de_dphi * self.inv_a_area * inv_gauge)
            }
        };
        let per_percent = self.length_per_percent_m;
        Loaded {
            contraction_percent: eps,
            length_m: self.rest_length_m - per_percent * eps,
            dl_dp: -per_percent * de_dp,
            dl_df: -per_percent * de_df,
        }
    }

    /// Martens volume of the muscle alone at length `l` (m), m³.
    #[inline]
    pub fn muscle_volume_m3(&self, l: f64) -> f64 {
        (l * self.thread_length_sq - l * l * l) * self.inv_4pi_n2
    }

    /// dV/dL of the muscle at length `l`, m².
    #[inline]
    pub fn volume_slope_m2(&self, l: f64) -> f64 {
        (self.thread_length_sq - 3.0 * l * l) * self.inv_4pi_n2
    }

    /// Chamber volume (muscle and tube) at length `l`, m³.
    #[inline]
    pub fn chamber_volume_m3(&self, l: f64) -> f64 {
        self.muscle_volume_m3(l) + self.tube_volume_m3
    }

    /// The chamber at an absolute pressure under a tension, its gas at `rt` = R·T (J/kg).
    #[inline]
    pub fn point(&self, rt: f64, pressure_pa: f64, tension_n: f64) -> PamPoint {
        let loaded = self.loaded(pressure_pa - ATMOSPHERE_PA, tension_n);
        let l = loaded.length_m;
        let volume = self.chamber_volume_m3(l);
        let mass = pressure_pa * volume / rt;
        let dmass = (volume + pressure_pa * self.volume_slope_m2(l) * loaded.dl_dp) / rt;
        PamPoint {
            pressure_pa,
            tension_n: tension_n.max(0.0),
            contraction_percent: loaded.contraction_percent,
            length_m: l,
            volume_m3: volume,
            mass_kg: mass,
            dmass_dpressure: dmass,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use kneexo_protocol::units::pa_from_bar_gauge;

    fn pam() -> Pam {
        let p = Params::default();
        Pam::new(&p.pam, p.pam_tube_volume_m3())
    }

    #[test]
    fn eq2_contractions_at_the_papers_pressures() {
        let pam = pam();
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
        let pam = pam();
        let v = pam.muscle_volume_m3(0.1);
        let expected = core::f64::consts::PI * 0.01 * 0.01 * 0.1;
        assert!((v / expected - 1.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn unloaded_is_eq2_and_tension_stretches_by_the_tondu_lopez_law() {
        let pam = pam();
        let p = Params::default().pam;
        let (a, b) = (
            3.0 / p.braid_angle_rad.tan().powi(2),
            1.0 / p.braid_angle_rad.sin().powi(2),
        );
        let area = core::f64::consts::PI * 0.01 * 0.01;
        for bar in [0.5, 1.85, 2.46, 3.2] {
            let g = bar * 1e5;
            let free = pam.loaded(g, 0.0);
            assert_eq!(free.contraction_percent, pam.contraction(bar).0);
            let mut last = free.length_m;
            for f in [20.0, 100.0, 280.0] {
                let l = pam.loaded(g, f);
                if l.contraction_percent == 0.0 {
                    // More than the muscle pulls at its rest length: it stops there.
                    assert!(area * g * (a - b) < f, "{bar} bar, {f} N");
                    assert_eq!(l.length_m, pam.rest_length_m());
                    continue;
                }
                assert!(l.length_m > last, "{bar} bar, {f} N: stretched");
                last = l.length_m;
                // The law forward: with k from F = 0 at Eq. 2's contraction, the tension at
                // the loaded contraction is the one applied.
                let e_free = pam.contraction(bar).0 / 100.0;
                let k = (1.0 - (b / a).sqrt()) / e_free;
                let e = l.contraction_percent / 100.0;
                let back = area * g * (a * (1.0 - k * e).powi(2) - b);
                assert!((back - f).abs() < 1e-9 * f, "{bar} bar: {back} vs {f}");
                // The sensitivities against finite differences.
                let h = 1e-3;
                let dfd =
                    (pam.loaded(g, f + h).length_m - pam.loaded(g, f - h).length_m) / (2.0 * h);
                assert!(
                    (dfd / l.dl_df - 1.0).abs() < 1e-5,
                    "dL/dF {dfd} {}",
                    l.dl_df
                );
                let hp = 1.0;
                let dpd =
                    (pam.loaded(g + hp, f).length_m - pam.loaded(g - hp, f).length_m) / (2.0 * hp);
                assert!(
                    (dpd / l.dl_dp - 1.0).abs() < 1e-4,
                    "dL/dp {dpd} {}",
                    l.dl_dp
                );
            }
        }
        // No pressure, any tension: the muscle at its rest length.
        assert_eq!(pam.loaded(0.0, 50.0).length_m, pam.rest_length_m());
        // Compression is not carried: a negative tension is no tension.
        assert_eq!(pam.loaded(2e5, -40.0), pam.loaded(2e5, 0.0));
    }

    #[test]
    fn chamber_mass_sensitivity_matches_a_finite_difference() {
        let pam = pam();
        let rt = 287.05 * 293.15;
        for (bar, f) in [(1.85, 0.0), (2.46, 150.0), (3.2, 280.0)] {
            let p = pa_from_bar_gauge(bar);
            let pt = pam.point(rt, p, f);
            let h = 10.0;
            let d = (pam.point(rt, p + h, f).mass_kg - pam.point(rt, p - h, f).mass_kg) / (2.0 * h);
            assert!(
                (d / pt.dmass_dpressure - 1.0).abs() < 1e-4,
                "{bar}: {d} {}",
                pt.dmass_dpressure
            );
        }
    }
}

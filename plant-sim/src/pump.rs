//! The air pump as a mass-flow source whose filling of one PAM reproduces the paper's Eq. 1,
//! p(t) = p_max (1 − e^(−t/k)) (gauge), for both pumps the paper identified.
//!
//! Eq. 1 is a fill curve of one PAM, not a pump characteristic. A characteristic that
//! reproduces it follows from differentiating the air mass of the filled system along the
//! curve: with M(p) the air mass of one PAM chamber (muscle + tube), the manifold and the
//! pump line at pressure p, dp/dt = (p_max − p)/k gives
//!
//! Q(p) = M'(p) (p_max − p) / k,   p the pump-line pressure, Q = 0 at and above p_max.
//!
//! Filling both PAMs then takes twice as long, less the share of the manifold and pump line
//! that the two legs have in common (Table I doubles the one-leg time). The pump never runs
//! backwards; a check valve (zero cracking pressure) sits between pump line and manifold.
//! For the BD-04A-20L this is ≈ 3.9 l/min of free air at 0 bar, rising to ≈ 6.7 l/min at
//! 1 bar and falling to zero at p_max, far below its rated 20 l/min free flow: Eq. 1 describes
//! the pump filling this PAM through its tubing, which is all the plant needs. A pump curve
//! that falls linearly with back pressure ([`linear_pump_fill`]) cannot follow Eq. 1 into
//! this PAM, whose volume grows as it contracts (the plant-sim README, section 6).

use kneexo_protocol::units::{PA_PER_BAR, bar_gauge_from_pa};

/// A pump identified by the paper (Fig. 3, Eq. 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PumpModel {
    /// Model name as the paper prints it.
    pub name: &'static str,
    /// p_max of Eq. 1, bar gauge (paper).
    pub max_pressure_bar_gauge: f64,
    /// k of Eq. 1, s (paper).
    pub time_constant_s: f64,
    /// Rated free flow at 0 bar, l/min (paper; for reference, not used by the model).
    pub free_flow_l_per_min: f64,
}

/// BodenFlo BD-04A-20L, the device's pump: 3.32 bar, k = 1.8302 s, 20 l/min (paper).
pub const BD_04A_20L: PumpModel = PumpModel {
    name: "BD-04A-20L",
    max_pressure_bar_gauge: 3.32,
    time_constant_s: 1.8302,
    free_flow_l_per_min: 20.0,
};

/// BodenFlo BD-07A-35L, the larger piston pump: 6.5 bar, k = 2.0713 s, 35 l/min (paper).
pub const BD_07A_35L: PumpModel = PumpModel {
    name: "BD-07A-35L",
    max_pressure_bar_gauge: 6.5,
    time_constant_s: 2.0713,
    free_flow_l_per_min: 35.0,
};

/// Both pumps of the paper, in Table I's column order.
pub const PAPER_PUMPS: [PumpModel; 2] = [BD_04A_20L, BD_07A_35L];

impl PumpModel {
    /// Eq. 1: gauge pressure (bar) in one PAM `t_s` after the pump starts at 0 bar.
    pub fn eq1_pressure_bar_gauge(&self, t_s: f64) -> f64 {
        self.max_pressure_bar_gauge * (1.0 - (-t_s / self.time_constant_s).exp())
    }

    /// Eq. 1 inverted: time (s) to fill one PAM from `from_bar_gauge` to `to_bar_gauge`;
    /// infinite when the target is at or above p_max.
    pub fn eq1_fill_time_s(&self, from_bar_gauge: f64, to_bar_gauge: f64) -> f64 {
        let p_max = self.max_pressure_bar_gauge;
        if to_bar_gauge >= p_max {
            return f64::INFINITY;
        }
        self.time_constant_s * ((p_max - from_bar_gauge) / (p_max - to_bar_gauge)).ln()
    }

    /// Mass flow (kg/s) into the pump line at absolute pressure `line_pa`, and its
    /// derivative by that pressure, given the one-PAM system's compliance M'(p) (kg/Pa) at
    /// that pressure and the share of nominal flow the pump delivers (1 = healthy, 0 = dead).
    #[inline]
    pub fn mass_flow(&self, line_pa: f64, compliance_kg_per_pa: f64, share: f64) -> (f64, f64) {
        let headroom_pa = (self.max_pressure_bar_gauge - bar_gauge_from_pa(line_pa)) * PA_PER_BAR;
        if headroom_pa <= 0.0 || share <= 0.0 {
            return (0.0, 0.0);
        }
        let gain = share * compliance_kg_per_pa / self.time_constant_s;
        (gain * headroom_pa, -gain)
    }
}

/// The fill from 0 bar gauge of a system whose air mass has the slope `compliance(p)` (kg/Pa,
/// at gauge pressure `p` in Pa) by a pump whose free-air flow falls linearly with back
/// pressure to zero at `p_max_pa` (gauge), Q = Q0 (1 − p/p_max), Q0 = `free_flow_m3_s`:
/// dp/dt = ρ_atm Q(p) / M'(p), `air_density` = ρ_atm (kg/m³). The gauge pressure (Pa) at
/// `step_s`, 2 `step_s`, … up to `end_s` (classical Runge–Kutta).
///
/// Into a rigid volume V (M' = V/(R T) at the air's temperature) this is exactly Eq. 1 with
/// k = V p_max / (p_atm Q0); into a PAM, whose volume grows as it contracts, it is not.
pub fn linear_pump_fill(
    free_flow_m3_s: f64,
    p_max_pa: f64,
    air_density: f64,
    compliance: impl Fn(f64) -> f64,
    step_s: f64,
    end_s: f64,
) -> Vec<f64> {
    let rate =
        |p: f64| air_density * free_flow_m3_s * (1.0 - p / p_max_pa).max(0.0) / compliance(p);
    let steps = (end_s / step_s).round() as usize;
    let mut p = 0.0;
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let k1 = rate(p);
        let k2 = rate(p + 0.5 * step_s * k1);
        let k3 = rate(p + 0.5 * step_s * k2);
        let k4 = rate(p + step_s * k3);
        p += step_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        out.push(p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq1_fill_times_of_table_1() {
        let t = BD_04A_20L.eq1_fill_time_s(2.46, 3.2);
        assert!((t - 3.604).abs() < 1e-3, "{t}");
        let t = BD_07A_35L.eq1_fill_time_s(1.85, 3.2);
        assert!((t - 0.7104).abs() < 1e-3, "{t}");
        let p = BD_04A_20L.eq1_pressure_bar_gauge(BD_04A_20L.eq1_fill_time_s(0.0, 3.2));
        assert!((p - 3.2).abs() < 1e-12);
        assert_eq!(BD_04A_20L.eq1_fill_time_s(0.0, 3.32), f64::INFINITY);
    }

    #[test]
    fn a_linear_pump_into_a_rigid_volume_is_eq1() {
        // 186 cm³ at 20 °C and the BD-04A-20L's rated 20 l/min: k = V p_max / (p_atm Q0).
        let (v, q0, p_max) = (186e-6, 20e-3 / 60.0, 3.32e5);
        let rt = 287.05 * 293.15;
        let rho = kneexo_protocol::units::ATMOSPHERE_PA / rt;
        let k = v * p_max / (kneexo_protocol::units::ATMOSPHERE_PA * q0);
        let fill = linear_pump_fill(q0, p_max, rho, |_| v / rt, 0.005, 8.0);
        let model = PumpModel {
            time_constant_s: k,
            ..BD_04A_20L
        };
        for (i, p) in fill.iter().enumerate() {
            let t = 0.005 * (i + 1) as f64;
            let eq1 = model.eq1_pressure_bar_gauge(t) * PA_PER_BAR;
            assert!((p - eq1).abs() < 1e-6, "t {t}: {p} Pa vs Eq. 1 {eq1} Pa");
        }
        assert_eq!(fill.len(), 1_600);
    }
}

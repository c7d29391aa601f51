//! Flow through an orifice by ISO 6358 (sonic conductance C, critical pressure ratio b), with
//! a linear ("laminar") branch as the pressure ratio approaches 1 so that the flow is smooth
//! through Δp = 0 and its derivative finite; and the solenoid valve's spool, which travels
//! between its positions in the switching time.
//!
//! For upstream p1 and downstream p2 (absolute), r = p2/p1:
//! - choked, r ≤ b: ṁ = C ρ0 p1 √(T0/T1)
//! - subsonic, b < r ≤ r_l: ṁ = C ρ0 p1 √(T0/T1) √(1 − ((r − b)/(1 − b))²)
//! - laminar, r > r_l: the subsonic value at r_l, scaled linearly to 0 at r = 1, which is
//!   linear in p1 − p2.
//!
//! For the implicit integrator every flow also carries its *secant* conductance
//! G = ṁ/(p1 − p2) (the laminar slope near Δp = 0) instead of the tangent ∂ṁ/∂p: ṁ is concave
//! in Δp, so a tangent linearisation predicts flow past Δp = 0 within a step (and through a
//! check valve, backwards), draining small chambers below their neighbours; the secant's
//! linear model stops exactly at equal pressures.

use kneexo_protocol::types::ValvePosition;

/// ISO 6358 reference density of air, kg/m³ (ISO 8778 ANR).
pub const RHO0_KG_PER_M3: f64 = 1.185;

/// A flow between two nodes a and b with the sensitivities the implicit integrator uses.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeFlow {
    /// Mass flow from a to b, kg/s (negative: b to a).
    pub mass_flow: f64,
    /// Sensitivity to p_a, kg/(s·Pa): the secant conductance G.
    pub d_pa: f64,
    /// Sensitivity to p_b, kg/(s·Pa): −G.
    pub d_pb: f64,
}

/// An orifice: conductance and critical ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orifice {
    /// Sonic conductance, m³/(s·Pa).
    pub conductance: f64,
    /// Critical pressure ratio.
    pub critical_ratio: f64,
}

impl Orifice {
    /// Flow from a to b at absolute pressures `pa`, `pb`, with the upstream temperature
    /// factors √(T0/T) of either side; `laminar_ratio` is r_l. An opening in [0, 1] scales
    /// the conductance (a spool in transit).
    #[inline]
    pub fn flow(
        &self,
        opening: f64,
        laminar_ratio: f64,
        pa: f64,
        pb: f64,
        temp_a: f64,
        temp_b: f64,
    ) -> EdgeFlow {
        let c = self.conductance * opening;
        if c <= 0.0 {
            return EdgeFlow::default();
        }
        let (q, g) = if pa >= pb {
            forward(
                c * RHO0_KG_PER_M3 * temp_a,
                self.critical_ratio,
                laminar_ratio,
                pa,
                pb,
            )
        } else {
            let (q, g) = forward(
                c * RHO0_KG_PER_M3 * temp_b,
                self.critical_ratio,
                laminar_ratio,
                pb,
                pa,
            );
            (-q, g)
        };
        EdgeFlow {
            mass_flow: q,
            d_pa: g,
            d_pb: -g,
        }
    }

    /// Flow from a to b that is only allowed in that direction (a check valve with zero
    /// cracking pressure).
    #[inline]
    pub fn one_way_flow(&self, laminar_ratio: f64, pa: f64, pb: f64, temp_a: f64) -> EdgeFlow {
        if pa <= pb {
            return EdgeFlow::default();
        }
        let (q, g) = forward(
            self.conductance * RHO0_KG_PER_M3 * temp_a,
            self.critical_ratio,
            laminar_ratio,
            pa,
            pb,
        );
        EdgeFlow {
            mass_flow: q,
            d_pa: g,
            d_pb: -g,
        }
    }
}

/// ṁ(p_up ≥ p_dn) and its secant conductance ṁ/(p_up − p_dn); `k` = C ρ0 √(T0/T1).
#[inline]
fn forward(k: f64, b: f64, rl: f64, pu: f64, pd: f64) -> (f64, f64) {
    let r = pd / pu;
    if r <= rl {
        let q = if r <= b {
            k * pu
        } else {
            let s = (r - b) / (1.0 - b);
            k * pu * (1.0 - s * s).sqrt()
        };
        (q, q / (pu - pd))
    } else {
        let sl = (rl - b) / (1.0 - b);
        let slope = k * (1.0 - sl * sl).sqrt() / (1.0 - rl);
        (slope * (pu - pd), slope)
    }
}

/// A monostable solenoid valve's spool: 0 = position '1' (de-energised), 1 = position '2'.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Spool {
    position: f64,
}

impl Spool {
    /// A spool resting in `position`.
    pub fn at(position: ValvePosition) -> Spool {
        Spool {
            position: target(position),
        }
    }

    /// Moves towards `commanded` for `dt_s`, at full travel per `switch_time_s`.
    #[inline]
    pub fn advance(&mut self, commanded: ValvePosition, dt_s: f64, switch_time_s: f64) {
        let goal = target(commanded);
        if self.position == goal {
            // At rest where commanded (most steps): nothing moves.
            return;
        }
        let step = dt_s / switch_time_s;
        self.position = if goal > self.position {
            (self.position + step).min(goal)
        } else {
            (self.position - step).max(goal)
        };
    }

    /// Travel towards position '2', 0..1.
    #[inline]
    pub fn position(&self) -> f64 {
        self.position
    }

    /// Opening of the path that is open in position '1' (every valve of the circuit opens
    /// its path in '1'), 0..1.
    #[inline]
    pub fn opening_in_one(&self) -> f64 {
        1.0 - self.position
    }
}

#[inline]
fn target(position: ValvePosition) -> f64 {
    match position {
        ValvePosition::One => 0.0,
        ValvePosition::Two => 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const O: Orifice = Orifice {
        conductance: 4e-9,
        critical_ratio: 0.3,
    };

    #[test]
    fn choked_flow_is_c_rho0_p1_and_flow_is_continuous_and_antisymmetric() {
        let f = O.flow(1.0, 0.999, 5e5, 1e5, 1.0, 1.0);
        assert!((f.mass_flow - 4e-9 * RHO0_KG_PER_M3 * 5e5).abs() < 1e-15);
        let rl = 0.999;
        let below = O.flow(1.0, rl, 1e5, 1e5 * (rl - 1e-9), 1.0, 1.0).mass_flow;
        let above = O.flow(1.0, rl, 1e5, 1e5 * (rl + 1e-9), 1.0, 1.0).mass_flow;
        assert!((below - above).abs() / below < 1e-4);
        let ab = O.flow(1.0, rl, 3e5, 2e5, 1.0, 1.0);
        let ba = O.flow(1.0, rl, 2e5, 3e5, 1.0, 1.0);
        assert_eq!(ab.mass_flow, -ba.mass_flow);
        assert_eq!(O.flow(1.0, rl, 2e5, 2e5, 1.0, 1.0).mass_flow, 0.0);
    }

    #[test]
    fn sensitivity_is_the_secant_conductance_and_at_least_the_tangent() {
        for (pa, pb) in [(5e5, 1e5), (3e5, 2.5e5), (2e5, 1.9995e5), (1e5, 4e5)] {
            let f = O.flow(1.0, 0.999, pa, pb, 1.0, 1.0);
            assert!((f.d_pa * (pa - pb) - f.mass_flow).abs() <= 1e-12 * f.mass_flow.abs());
            assert_eq!(f.d_pb, -f.d_pa);
            let h = 1.0;
            let tangent = (O.flow(1.0, 0.999, pa + h, pb, 1.0, 1.0).mass_flow
                - O.flow(1.0, 0.999, pa - h, pb, 1.0, 1.0).mass_flow)
                / (2.0 * h);
            assert!(f.d_pa >= tangent * (1.0 - 1e-6), "{pa} {pb}");
        }
    }

    #[test]
    fn spool_takes_the_switching_time() {
        let mut s = Spool::at(ValvePosition::One);
        s.advance(ValvePosition::Two, 0.001, 0.002);
        assert_eq!(s.position(), 0.5);
        s.advance(ValvePosition::Two, 0.005, 0.002);
        assert_eq!(s.position(), 1.0);
        assert_eq!(s.opening_in_one(), 0.0);
    }
}

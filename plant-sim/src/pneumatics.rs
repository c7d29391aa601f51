//! The pneumatic network and its integrator.
//!
//! **Chambers** (state: the air mass of each, and its temperature, see [`crate::thermal`]):
//! left and right PAM (muscle and tube), left and right cylinder chamber (with dead volume and
//! tube), the manifold with the pressure sensor, and the pump line. Absolute pressure follows
//! from mass, temperature and volume ([`crate::gas`]). Per leg the PAM and its cylinder are
//! one algebraic loop: the PAM's length follows its pressure and the rod force it carries
//! ([`crate::pam`]), the cylinder's volume the knee angle and that length ([`crate::joint`]);
//! each evaluation solves it for the PAM length.
//!
//! **Connections** (paper Fig. 2): per leg, valve 1 joins cylinder and atmosphere in position
//! '1' (the clutch), valve 2 joins PAM and cylinder in '1'; valve P joins pump line and
//! atmosphere in '1'; the check valve lets air from pump line into manifold; a tube joins the
//! manifold to each attached leg's PAM (so the one pressure sensor sees both PAMs); optional
//! leaks join any chamber to atmosphere; the pump feeds the pump line. Position '2' closes
//! every valve's path (its third port is plugged in this circuit).
//!
//! **Integrator.** The tubes and manifold are a fraction of a cm³ behind valves of
//! 0.4 l/(s·bar), so their time constants are ~0.1 ms while the cycle lasts seconds: stiff.
//! Each step is one linearly implicit (Rosenbrock–) Euler step,
//! (I − h J) Δm = h f(m), J ≈ ∂f/∂m, with f the chambers' exact net mass flows and J
//! assembled from every connection's secant conductance G = ṁ/Δp ([`crate::valve`]) times
//! each chamber's ∂p/∂m (the cylinder's dependence on the PAM length is left out of J; the geometry is that of
//! the step's start). For
//! a linear network this is backward Euler, L-stable: fast modes settle instead of ringing at
//! any step, and with the secant no flow is predicted past equal pressures. Every connection adds ±ṁ to two chambers and its
//! Jacobian columns sum to zero, and I − hJ then keeps Σm exactly (to rounding) when nothing
//! vents: 1ᵀ(I − hJ) = 1ᵀ ⇒ 1ᵀΔm = h 1ᵀf = 0. I − hJ is a column diagonally dominant
//! M-matrix, so elimination needs no pivoting; in leaf-first order it creates no fill-in. A step that would leave a non-positive mass is
//! refused and the caller halves it.

use kneexo_protocol::sim::{Chamber, Legs};
use kneexo_protocol::types::{Leg, Valve};
use kneexo_protocol::units::ATMOSPHERE_PA;

use crate::error::PlantError;
use crate::faults::Faults;
use crate::gas::Gas;
use crate::joint::{Joint, JointPoint};
use crate::pam::{Pam, PamPoint};
use crate::params::Params;
use crate::pump::PumpModel;
use crate::valve::{EdgeFlow, Orifice};

/// Number of chambers.
pub const CHAMBERS: usize = 6;

/// The chambers in state order.
pub const ALL_CHAMBERS: [Chamber; CHAMBERS] = [
    Chamber::PamLeft,
    Chamber::PamRight,
    Chamber::CylinderLeft,
    Chamber::CylinderRight,
    Chamber::Manifold,
    Chamber::PumpLine,
];

const PAM: [usize; 2] = [0, 1];
const CYLINDER: [usize; 2] = [2, 3];
const MANIFOLD: usize = 4;
const PUMP_LINE: usize = 5;
/// The network between chambers is a tree rooted at the manifold: each chamber's neighbour
/// towards it (the manifold is its own). Every connection joins a chamber to its parent or
/// to the atmosphere, so ∂f/∂p has a chamber's own entry and the two between it and its
/// parent, nothing else ([`Assembly`] keeps just those).
const PARENT: [usize; CHAMBERS] = [MANIFOLD, MANIFOLD, PAM[0], PAM[1], MANIFOLD, MANIFOLD];
/// Elimination order of the implicit solve: the tree's leaves first (cylinders, pump line,
/// then the PAMs), the root, the manifold, last.
const LEAVES_FIRST: [usize; CHAMBERS - 1] = [2, 3, 5, 0, 1];

/// State index of a chamber.
#[inline]
pub const fn index(chamber: Chamber) -> usize {
    match chamber {
        Chamber::PamLeft => 0,
        Chamber::PamRight => 1,
        Chamber::CylinderLeft => 2,
        Chamber::CylinderRight => 3,
        Chamber::Manifold => 4,
        Chamber::PumpLine => 5,
    }
}

/// The PAM chamber of a leg.
#[inline]
pub const fn pam_of(leg: Leg) -> Chamber {
    match leg {
        Leg::Left => Chamber::PamLeft,
        Leg::Right => Chamber::PamRight,
    }
}

/// The cylinder chamber of a leg.
#[inline]
pub const fn cylinder_of(leg: Leg) -> Chamber {
    match leg {
        Leg::Left => Chamber::CylinderLeft,
        Leg::Right => Chamber::CylinderRight,
    }
}

/// The network's constant parts, built once from [`Params`].
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Gas constants.
    pub gas: Gas,
    /// PAM model (both legs alike).
    pub pam: Pam,
    /// Mount geometry (both legs alike).
    pub joint: Joint,
    /// Pump.
    pub pump: PumpModel,
    valve: Orifice,
    tube: Orifice,
    check: Orifice,
    laminar_ratio: f64,
    manifold_volume_m3: f64,
    pump_line_volume_m3: f64,
    attached: [bool; 2],
    friction: Friction,
    /// √(T_ref/T) at wall temperature: that of the atmosphere, and of every chamber the
    /// energy equation leaves at it (the manifold and pump line always, the PAMs by default).
    ambient_temperature_factor: f64,
}

/// The cylinder's seal friction (see [`crate::joint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Friction {
    coulomb_n: f64,
    viscous_n_s_per_m: f64,
    /// 1/v_s, s/m: the Coulomb term's smoothing velocity, as a reciprocal.
    inv_velocity_s_per_m: f64,
}

impl Friction {
    /// Friction force on the rod, N, for a piston velocity (positive: extending): always
    /// against the motion, zero at rest.
    #[inline]
    fn force_n(&self, velocity_m_per_s: f64) -> f64 {
        -(self.coulomb_n * (velocity_m_per_s * self.inv_velocity_s_per_m).tanh()
            + self.viscous_n_s_per_m * velocity_m_per_s)
    }
}

/// One leg's solve: the PAM and the cylinder at the PAM length found.
#[derive(Debug, Clone, Copy)]
struct LegSolution {
    pam: PamPoint,
    joint: JointPoint,
    /// Cylinder pressure, Pa.
    cylinder_pa: f64,
    /// The cylinder's ∂p/∂m, Pa/kg.
    cylinder_dp_dm: f64,
    /// The root as best known for the predictor: the accepted length less the Newton
    /// correction from it (see [`Network::evaluate`]).
    root_m: f64,
}

/// The chambers' pressures and geometry for a given state and knee angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Absolute pressures, Pa, in state order.
    pub pressure_pa: [f64; CHAMBERS],
    /// ∂p/∂m of each chamber at constant temperature (a PAM at constant tension), Pa/kg.
    pub dp_dm: [f64; CHAMBERS],
    /// Volume of each chamber, m³.
    pub volume_m3: [f64; CHAMBERS],
    /// The PAMs.
    pub pam: [PamPoint; 2],
    /// The cylinders and joints.
    pub joint: [JointPoint; 2],
    /// Each leg's PAM-length root as the solve left it, m: `pam[leg].length_m` less the
    /// Newton correction from there (the predictor's history, see [`Network::evaluate`]).
    pub root_length_m: [f64; 2],
    /// The same at the three evaluations before this one, m (the latest first).
    pub earlier_length_m: [[f64; 3]; 2],
}

impl Evaluation {
    /// The pressures after the chambers' temperatures changed from `before_k` to `after_k`
    /// at the same masses and volumes (p ∝ T), for the step's end; the rod forces follow
    /// their cylinders' pressures on a piston of `piston_area_m2`.
    pub fn rescale_temperatures(
        &mut self,
        before_k: &[f64; CHAMBERS],
        after_k: &[f64; CHAMBERS],
        piston_area_m2: f64,
    ) {
        for i in 0..CHAMBERS {
            if before_k[i] != after_k[i] {
                let ratio = after_k[i] / before_k[i];
                self.pressure_pa[i] *= ratio;
                self.dp_dm[i] *= ratio;
            }
        }
        for leg in 0..2 {
            self.pam[leg].pressure_pa = self.pressure_pa[PAM[leg]];
            let c = CYLINDER[leg];
            if before_k[c] != after_k[c] {
                let old = self.pressure_pa[c] * before_k[c] / after_k[c];
                self.joint[leg].rod_force_n += piston_area_m2 * (self.pressure_pa[c] - old);
            }
        }
    }
}

/// Where [`Network::evaluate`] starts each leg's PAM-length solve.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// No earlier evaluation: from the PAM's rest length.
    Rest,
    /// The same instant as this evaluation with a changed state (an initial condition, a
    /// halved step's restart): from its lengths, and the length history starts over.
    Same(&'a Evaluation),
    /// One step after this evaluation: from the lengths extrapolated from it.
    Next(&'a Evaluation),
}

impl<'a> Start<'a> {
    fn previous(self) -> Option<&'a Evaluation> {
        match self {
            Start::Rest => None,
            Start::Same(e) | Start::Next(e) => Some(e),
        }
    }
}

/// Everything that drives the flows during one step besides the state.
#[derive(Debug, Clone, Copy)]
pub struct Drive<'a> {
    /// Mean opening over the step of each valve's path that is open in position '1', 0..1,
    /// in `Valve::ALL` order (the spool's travel is linear, so the mean is exact).
    pub openings: &'a [f64; 5],
    /// Whether the pump runs.
    pub pump_on: bool,
    /// Active faults.
    pub faults: &'a Faults,
}

/// Most connections a network has: per leg valve 1, valve 2 and tube; valve P, the check
/// valve; a leak on each chamber.
pub const MAX_EDGES: usize = 8 + CHAMBERS;

/// One connection of an assembly: from chamber `a` to `b` (`None`: atmosphere).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Edge {
    /// Upstream chamber of a positive flow.
    pub a: usize,
    /// Downstream chamber, or atmosphere.
    pub b: Option<usize>,
    /// Flow and sensitivities.
    pub flow: EdgeFlow,
}

/// Net mass flows f (kg/s) and their pressure sensitivities G = ∂f/∂p: the network is a
/// tree, so only each chamber's own entry and the two between it and its parent (its
/// neighbour towards the manifold) can be non-zero, and only those are kept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assembly {
    /// Net inflow per chamber, kg/s.
    pub rate: [f64; CHAMBERS],
    /// ∂rate_i/∂p_i, kg/(s·Pa).
    pub g_own: [f64; CHAMBERS],
    /// ∂rate_i/∂p_parent(i), kg/(s·Pa) (0 for the manifold, the root).
    pub g_to_parent: [f64; CHAMBERS],
    /// ∂rate_parent(i)/∂p_i, kg/(s·Pa) (0 for the manifold, the root).
    pub g_of_parent: [f64; CHAMBERS],
    /// The connections, for the energy equation.
    pub edges: [Edge; MAX_EDGES],
    /// How many of `edges` are used.
    pub edge_count: usize,
    /// Mass flow the pump delivers into the pump line, kg/s, and its pressure sensitivity.
    pub pump: (f64, f64),
}

impl Assembly {
    /// No flows.
    pub fn zero() -> Assembly {
        Assembly {
            rate: [0.0; CHAMBERS],
            g_own: [0.0; CHAMBERS],
            g_to_parent: [0.0; CHAMBERS],
            g_of_parent: [0.0; CHAMBERS],
            edges: [Edge::default(); MAX_EDGES],
            edge_count: 0,
            pump: (0.0, 0.0),
        }
    }

    /// The connections in use.
    pub fn edges(&self) -> &[Edge] {
        &self.edges[..self.edge_count]
    }

    /// A connection from chamber `a` to chamber `b` (or atmosphere, `None`); `a` and `b`
    /// are neighbours in the tree.
    #[inline]
    fn edge(&mut self, a: usize, b: Option<usize>, f: EdgeFlow) {
        if f.mass_flow == 0.0 && f.d_pa == 0.0 {
            return;
        }
        self.edges[self.edge_count] = Edge { a, b, flow: f };
        self.edge_count += 1;
        self.rate[a] -= f.mass_flow;
        self.g_own[a] -= f.d_pa;
        if let Some(b) = b {
            self.rate[b] += f.mass_flow;
            if PARENT[a] == b {
                self.g_to_parent[a] -= f.d_pb;
                self.g_of_parent[a] += f.d_pa;
            } else {
                debug_assert_eq!(PARENT[b], a, "a connection off the tree");
                self.g_of_parent[b] -= f.d_pb;
                self.g_to_parent[b] += f.d_pa;
            }
            self.g_own[b] += f.d_pb;
        }
    }

    /// The linearly implicit Euler increment Δm for step `h`; `None` if it would leave a
    /// mass non-positive or non-finite.
    ///
    /// I − hJ has the tree's pattern, so Gaussian elimination leaves first touches only each
    /// chamber's parent: one multiplier per chamber, no fill-in (dense elimination in that
    /// order with its zero products skipped).
    pub fn implicit_increment(
        &self,
        mass: &[f64; CHAMBERS],
        dp_dm: &[f64; CHAMBERS],
        h: f64,
    ) -> Option<[f64; CHAMBERS]> {
        // (I − hJ)_ii, (I − hJ)_i,parent(i), (I − hJ)_parent(i),i and the right-hand side.
        let mut own = [0.0; CHAMBERS];
        let mut to_parent = [0.0; CHAMBERS];
        let mut of_parent = [0.0; CHAMBERS];
        let mut x = [0.0; CHAMBERS];
        for i in 0..CHAMBERS {
            own[i] = -h * self.g_own[i] * dp_dm[i] + 1.0;
            to_parent[i] = -h * self.g_to_parent[i] * dp_dm[PARENT[i]];
            of_parent[i] = -h * self.g_of_parent[i] * dp_dm[i];
            x[i] = h * self.rate[i];
        }
        // A chamber's pivot is final once its children are eliminated; its reciprocal serves
        // its multiplier and its back substitution (one division per chamber, and the chain
        // of dependent divisions from the leaves to the root and back is halved). A closed
        // connection's multiplier is 0 and its update changes nothing.
        let mut inv_own = [0.0; CHAMBERS];
        for k in LEAVES_FIRST {
            inv_own[k] = 1.0 / own[k];
            let factor = of_parent[k] * inv_own[k];
            let parent = PARENT[k];
            own[parent] -= factor * to_parent[k];
            x[parent] -= factor * x[k];
        }
        x[MANIFOLD] /= own[MANIFOLD];
        for k in LEAVES_FIRST.into_iter().rev() {
            x[k] = (x[k] - to_parent[k] * x[PARENT[k]]) * inv_own[k];
        }
        // Every new mass positive and finite: the least one positive and their sum finite (a
        // NaN or an infinity anywhere makes it not), two tests instead of twelve.
        let next: [f64; CHAMBERS] = core::array::from_fn(|i| mass[i] + x[i]);
        let least = next.iter().copied().fold(f64::INFINITY, f64::min);
        let ok = least > 0.0 && next.iter().sum::<f64>().is_finite();
        ok.then_some(x)
    }
}

impl Network {
    /// From validated parameters.
    pub fn new(params: &Params) -> Result<Network, PlantError> {
        params.validate()?;
        let gas = Gas::new(&params.gas);
        let pam = Pam::new(&params.pam, params.pam_tube_volume_m3());
        let reference =
            kneexo_protocol::units::pa_from_bar_gauge(params.joint.end_stop_pressure_bar_gauge);
        let joint = Joint::new(params, pam.free_length_m(reference));
        let n = &params.network;
        Ok(Network {
            gas,
            pam,
            joint,
            pump: params.pump,
            valve: Orifice {
                conductance: params.valves.conductance_m3_per_s_pa,
                critical_ratio: params.valves.critical_ratio,
            },
            tube: Orifice {
                conductance: n.pam_tube_conductance_m3_per_s_pa,
                critical_ratio: n.pam_tube_critical_ratio,
            },
            check: Orifice {
                conductance: n.check_valve_conductance_m3_per_s_pa,
                critical_ratio: n.check_valve_critical_ratio,
            },
            laminar_ratio: n.laminar_ratio,
            manifold_volume_m3: n.manifold_volume_m3,
            pump_line_volume_m3: n.pump_line_volume_m3,
            attached: match params.legs {
                Legs::Left => [true, false],
                Legs::Right => [false, true],
                Legs::Both => [true, true],
            },
            friction: Friction {
                coulomb_n: params.cylinder.coulomb_friction_n,
                viscous_n_s_per_m: params.cylinder.viscous_friction_n_s_per_m,
                inv_velocity_s_per_m: 1.0 / params.cylinder.friction_velocity_m_per_s,
            },
            ambient_temperature_factor: gas.temperature_factor(gas.ambient_k),
        })
    }

    /// Whether a leg's PAM is connected to the manifold.
    pub fn attached(&self, leg: Leg) -> bool {
        self.attached[leg.index()]
    }

    /// Masses of every chamber at the given absolute pressures and temperatures and knee
    /// (angle rad, velocity rad/s): each PAM carries its cylinder's rod force, which sets its
    /// length.
    pub fn masses_at(
        &self,
        pressure_pa: &[f64; CHAMBERS],
        temperature_k: &[f64; CHAMBERS],
        knee: [(f64, f64); 2],
    ) -> [f64; CHAMBERS] {
        let rt = temperature_k.map(|t| self.gas.r * t);
        let mut m = [0.0; CHAMBERS];
        for leg in 0..2 {
            let (p, c) = (PAM[leg], CYLINDER[leg]);
            let (knee_rad, knee_velocity) = knee[leg];
            let velocity = -self.joint.lever_arm_m(knee_rad) * knee_velocity;
            let tension = self.joint.force_n(pressure_pa[c] - ATMOSPHERE_PA)
                + self.friction.force_n(velocity);
            let pam = self.pam.point(rt[p], pressure_pa[p], tension);
            m[p] = pam.mass_kg;
            let joint = self.joint.at(knee_rad, pam.length_m, None);
            m[c] = pressure_pa[c] * joint.chamber_volume_m3 / rt[c];
        }
        m[MANIFOLD] = pressure_pa[MANIFOLD] * self.manifold_volume_m3 / rt[MANIFOLD];
        m[PUMP_LINE] = pressure_pa[PUMP_LINE] * self.pump_line_volume_m3 / rt[PUMP_LINE];
        m
    }

    /// One leg's PAM and cylinder for their air masses at R·T `rt_pam`, `rt_cyl`: the PAM
    /// length L at which the muscle's law, under the tension of the cylinder pressure that
    /// L leaves, gives L back. The residual L − L_law(p_m(L), F(L)) grows with L at a slope
    /// ≥ 1 (a longer PAM has less pressure and gives the cylinder more room, hence less
    /// tension), so the root in [L_min, L0] is unique: safeguarded Newton from `start_m`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn solve_leg(
        &self,
        mass_pam: f64,
        mass_cyl: f64,
        rt_pam: f64,
        rt_cyl: f64,
        knee: (f64, f64),
        previous: Option<&JointPoint>,
        start_m: f64,
    ) -> LegSolution {
        let (knee_rad, knee_velocity) = knee;
        let (span, lever_arm) = self.joint.span_and_lever_arm(knee_rad, previous);
        // The piston's velocity from the span's, dD/dt = −r θ̇ (the PAM's own rate left out).
        let friction = self.friction.force_n(-lever_arm * knee_velocity);
        let area = self.joint.piston_area_m2();
        // p = m R T / V: m R T is fixed during the solve, and each volume's reciprocal serves
        // the pressure and the slope's ∂p/∂L both (one division each per iteration).
        let (mrt_pam, mrt_cyl) = (mass_pam * rt_pam, mass_cyl * rt_cyl);
        let (mut lo, mut hi) = (self.pam.min_length_m(), self.pam.rest_length_m());
        let mut l = start_m.clamp(lo, hi);
        let mut iterations = 0;
        loop {
            let v_pam = self.pam.chamber_volume_m3(l);
            let inv_v_pam = 1.0 / v_pam;
            let p_pam = mrt_pam * inv_v_pam;
            let (raw, v_cyl) = self.joint.chamber(span, l);
            let inv_v_cyl = 1.0 / v_cyl;
            let p_cyl = mrt_cyl * inv_v_cyl;
            let sliding = raw > 0.0 && raw < self.joint.stroke_m();
            let force =
                self.joint.force_n(p_cyl - ATMOSPHERE_PA) + if sliding { friction } else { 0.0 };
            let law = self.pam.loaded(p_pam - ATMOSPHERE_PA, force);
            let residual = l - law.length_m;
            iterations += 1;
            let volume_slope = self.pam.volume_slope_m2(l);
            let dp_pam_dl = -p_pam * volume_slope * inv_v_pam;
            let df_dl = if force > 0.0 && sliding {
                -area * area * p_cyl * inv_v_cyl
            } else {
                0.0
            };
            let slope = 1.0 - law.dl_dp * dp_pam_dl - law.dl_df * df_dl;
            let step = residual / slope;
            let converged = residual.abs() <= 1e-13;
            if converged || iterations >= 40 || hi - lo <= 1e-14 {
                let dmass_dpressure = (v_pam + p_pam * volume_slope * law.dl_dp) / rt_pam;
                let pam = PamPoint {
                    pressure_pa: p_pam,
                    tension_n: force.max(0.0),
                    contraction_percent: 100.0 * (1.0 - l / self.pam.rest_length_m()),
                    length_m: l,
                    volume_m3: v_pam,
                    mass_kg: mass_pam,
                    dmass_dpressure,
                };
                let mut joint = self.joint.point(knee_rad, span, lever_arm, raw, v_cyl);
                joint.rod_force_n = force;
                return LegSolution {
                    pam,
                    joint,
                    cylinder_pa: p_cyl,
                    cylinder_dp_dm: rt_cyl * inv_v_cyl,
                    // Within the tolerance (slope ≥ 1: a shift of at most 1e-13 m); a solve
                    // that stopped otherwise (a kink) keeps its length.
                    root_m: if converged { l - step } else { l },
                };
            }
            if residual > 0.0 {
                hi = l;
            } else {
                lo = l;
            }
            let next = l - step;
            l = if next > lo && next < hi {
                next
            } else {
                0.5 * (lo + hi)
            };
        }
    }

    /// Pressures and geometry of a state at the chambers' temperatures and the knees' (angle
    /// rad, velocity rad/s), whose velocity sets the seal friction. An earlier evaluation
    /// (`start`) starts each leg's solve and lends its trigonometry to a knee that has not
    /// moved.
    ///
    /// **Predictor.** A step later ([`Start::Next`]) each leg's solve starts from the cubic
    /// through its last four lengths, L₀ + 3(ΔL₁ − ΔL₂) + ΔL₃ (ΔL₁, ΔL₂, ΔL₃ the last three
    /// changes, the latest first). Between valve switches the length is smooth in time, so
    /// this start is off by O(h⁴ L⁗) where the last length is off by O(h L′): in the paper's
    /// session five solves in six then meet the tolerance at the start, and the mean falls
    /// from 2.85 iterations to 1.26 (a quadratic gives 1.63; a knee with tremor, rough in
    /// time, still takes 2.8). The history is of the roots as best known, each accepted
    /// length less its Newton correction: the accepted lengths themselves are off by up to
    /// the tolerance, which the extrapolation would amplify eightfold into the next start.
    /// The tolerance and the safeguards are the solver's own, so the result still meets
    /// |residual| ≤ 1e-13 m and differs from a solve started elsewhere only within it. After
    /// a switch or a jump the prediction is just a poorer start: the solve is bracketed in
    /// [L_min, L0] and falls back to bisection whatever it starts from. The history assumes
    /// equal steps (the plant's fixed step); unequal ones only make the start poorer.
    #[inline]
    pub fn evaluate(
        &self,
        mass: &[f64; CHAMBERS],
        temperature_k: &[f64; CHAMBERS],
        start: Start<'_>,
        knee: [(f64, f64); 2],
    ) -> Evaluation {
        let previous = start.previous();
        let solve = |leg: usize| {
            let guess = match start {
                Start::Rest => self.pam.rest_length_m(),
                Start::Same(e) => e.pam[leg].length_m,
                Start::Next(e) => {
                    let last = e.root_length_m[leg];
                    let [l1, l2, l3] = e.earlier_length_m[leg];
                    let (d1, d2, d3) = (last - l1, l1 - l2, l2 - l3);
                    last + (3.0 * (d1 - d2) + d3)
                }
            };
            let (p, c) = (PAM[leg], CYLINDER[leg]);
            self.solve_leg(
                mass[p],
                mass[c],
                self.gas.r * temperature_k[p],
                self.gas.r * temperature_k[c],
                knee[leg],
                previous.map(|e| &e.joint[leg]),
                guess,
            )
        };
        let legs = [solve(0), solve(1)];
        let mut pressure = [0.0; CHAMBERS];
        let mut dp_dm = [0.0; CHAMBERS];
        let mut volume = [0.0; CHAMBERS];
        for (leg, solved) in legs.iter().enumerate() {
            let (p, c) = (PAM[leg], CYLINDER[leg]);
            pressure[p] = solved.pam.pressure_pa;
            dp_dm[p] = 1.0 / solved.pam.dmass_dpressure;
            volume[p] = solved.pam.volume_m3;
            pressure[c] = solved.cylinder_pa;
            dp_dm[c] = solved.cylinder_dp_dm;
            volume[c] = solved.joint.chamber_volume_m3;
        }
        for (i, v) in [
            (MANIFOLD, self.manifold_volume_m3),
            (PUMP_LINE, self.pump_line_volume_m3),
        ] {
            let rt = self.gas.r * temperature_k[i];
            pressure[i] = mass[i] * rt / v;
            dp_dm[i] = rt / v;
            volume[i] = v;
        }
        Evaluation {
            pressure_pa: pressure,
            dp_dm,
            volume_m3: volume,
            pam: legs.map(|solved| solved.pam),
            joint: legs.map(|solved| solved.joint),
            root_length_m: legs.map(|solved| solved.root_m),
            earlier_length_m: core::array::from_fn(|leg| match start {
                Start::Next(e) => {
                    let [l1, l2, _] = e.earlier_length_m[leg];
                    [e.root_length_m[leg], l1, l2]
                }
                Start::Rest | Start::Same(_) => [legs[leg].root_m; 3],
            }),
        }
    }

    /// M'(p) of the one-PAM reference system that Eq. 1 describes (the unloaded PAM chamber,
    /// the manifold and the pump line at one pressure, at ambient temperature), kg/Pa.
    #[inline]
    pub fn reference_compliance(&self, pressure_pa: f64) -> f64 {
        let rt = self.gas.r * self.gas.ambient_k;
        self.pam.point(rt, pressure_pa, 0.0).dmass_dpressure
            + (self.manifold_volume_m3 + self.pump_line_volume_m3) / rt
    }

    /// Net flows and sensitivities of a state, written over `asm`: in the caller's place
    /// rather than returned, since the returned value was copied out (most of a kilobyte,
    /// every step).
    #[inline]
    pub fn assemble_into(
        &self,
        eval: &Evaluation,
        temperature_k: &[f64; CHAMBERS],
        drive: &Drive<'_>,
        asm: &mut Assembly,
    ) {
        *asm = Assembly::zero();
        let p = &eval.pressure_pa;
        let rl = self.laminar_ratio;
        // A chamber at wall temperature (most of them, most of the time) takes the factor
        // computed once: the same value without its square root and division.
        let tf_atm = self.ambient_temperature_factor;
        let tf = temperature_k.map(|t| {
            if t == self.gas.ambient_k {
                tf_atm
            } else {
                self.gas.temperature_factor(t)
            }
        });
        for leg in Leg::BOTH {
            let i = leg.index();
            let (pam, cyl) = (PAM[i], CYLINDER[i]);
            let clutch = drive.openings[valve_slot(Valve::clutch(leg))];
            asm.edge(
                cyl,
                None,
                self.valve
                    .flow(clutch, rl, p[cyl], ATMOSPHERE_PA, tf[cyl], tf_atm),
            );
            let transfer = drive.openings[valve_slot(Valve::transfer(leg))];
            asm.edge(
                pam,
                Some(cyl),
                self.valve
                    .flow(transfer, rl, p[pam], p[cyl], tf[pam], tf[cyl]),
            );
            if self.attached[i] {
                asm.edge(
                    MANIFOLD,
                    Some(pam),
                    self.tube
                        .flow(1.0, rl, p[MANIFOLD], p[pam], tf[MANIFOLD], tf[pam]),
                );
            }
        }
        let vent = drive.openings[valve_slot(Valve::Pump)];
        asm.edge(
            PUMP_LINE,
            None,
            self.valve
                .flow(vent, rl, p[PUMP_LINE], ATMOSPHERE_PA, tf[PUMP_LINE], tf_atm),
        );
        asm.edge(
            PUMP_LINE,
            Some(MANIFOLD),
            self.check
                .one_way_flow(rl, p[PUMP_LINE], p[MANIFOLD], tf[PUMP_LINE]),
        );
        if drive.pump_on {
            let share = drive.faults.pump_share();
            let (q, dq) =
                self.pump
                    .mass_flow(p[PUMP_LINE], self.reference_compliance(p[PUMP_LINE]), share);
            asm.rate[PUMP_LINE] += q;
            asm.g_own[PUMP_LINE] += dq;
            asm.pump = (q, dq);
        }
        if !drive.faults.active().is_empty() {
            for (i, chamber) in ALL_CHAMBERS.into_iter().enumerate() {
                if let Some(leak) = drive.faults.leak(chamber, self.gas.r, self.gas.ambient_k) {
                    asm.edge(
                        i,
                        None,
                        leak.flow(1.0, rl, p[i], ATMOSPHERE_PA, tf[i], tf_atm),
                    );
                }
            }
        }
    }
}

/// Slot of a valve in `Valve::ALL` order.
#[inline]
pub const fn valve_slot(valve: Valve) -> usize {
    match valve {
        Valve::Left1 => 0,
        Valve::Left2 => 1,
        Valve::Right1 => 2,
        Valve::Right2 => 3,
        Valve::Pump => 4,
    }
}

//! The pneumatic network and its integrator.
//!
//! **Chambers** (state: the air mass of each): left and right PAM (muscle and tube), left and
//! right cylinder chamber (with dead volume and tube), the manifold with the pressure sensor,
//! and the pump line. Absolute pressure follows from mass and volume by [`crate::gas`]; the
//! PAM's volume depends on its own pressure ([`crate::pam`]), the cylinder's on the knee angle
//! and the PAM's length ([`crate::joint`]).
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
/// Elimination order of the implicit solve: the tree's leaves first.
const ELIMINATION_ORDER: [usize; CHAMBERS] = [2, 3, 5, 0, 1, 4];
const CYLINDER: [usize; 2] = [2, 3];
const MANIFOLD: usize = 4;
const PUMP_LINE: usize = 5;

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
    /// Gas law.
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
    gas_constant: f64,
    temperature_k: f64,
}

/// The chambers' pressures and geometry for a given state and knee angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Absolute pressures, Pa, in state order.
    pub pressure_pa: [f64; CHAMBERS],
    /// ∂p/∂m of each chamber, Pa/kg.
    pub dp_dm: [f64; CHAMBERS],
    /// The PAMs.
    pub pam: [PamPoint; 2],
    /// The cylinders and joints.
    pub joint: [JointPoint; 2],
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

/// Net mass flows f (kg/s) and their pressure sensitivities G = ∂f/∂p.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assembly {
    /// Net inflow per chamber, kg/s.
    pub rate: [f64; CHAMBERS],
    /// ∂rate_i/∂p_j, kg/(s·Pa).
    pub g: [[f64; CHAMBERS]; CHAMBERS],
}

impl Assembly {
    fn zero() -> Assembly {
        Assembly {
            rate: [0.0; CHAMBERS],
            g: [[0.0; CHAMBERS]; CHAMBERS],
        }
    }

    /// A connection from chamber `a` to chamber `b` (or atmosphere, `None`).
    #[inline]
    fn edge(&mut self, a: usize, b: Option<usize>, f: EdgeFlow) {
        self.rate[a] -= f.mass_flow;
        self.g[a][a] -= f.d_pa;
        if let Some(b) = b {
            self.rate[b] += f.mass_flow;
            self.g[a][b] -= f.d_pb;
            self.g[b][a] += f.d_pa;
            self.g[b][b] += f.d_pb;
        }
    }

    /// The linearly implicit Euler increment Δm for step `h`; `None` if it would leave a
    /// mass non-positive or non-finite.
    pub fn implicit_increment(
        &self,
        mass: &[f64; CHAMBERS],
        dp_dm: &[f64; CHAMBERS],
        h: f64,
    ) -> Option<[f64; CHAMBERS]> {
        let mut m = [[0.0; CHAMBERS]; CHAMBERS];
        let mut x = [0.0; CHAMBERS];
        for i in 0..CHAMBERS {
            for j in 0..CHAMBERS {
                m[i][j] = -h * self.g[i][j] * dp_dm[j];
            }
            m[i][i] += 1.0;
            x[i] = h * self.rate[i];
        }
        // Leaves first (cylinders, pump line, then the PAMs, the manifold last): the network
        // is a tree, so this order creates no fill-in.
        for (n, &k) in ELIMINATION_ORDER.iter().enumerate() {
            let pivot = m[k][k];
            let row_k = m[k];
            for &i in &ELIMINATION_ORDER[n + 1..] {
                let factor = m[i][k] / pivot;
                if factor != 0.0 {
                    for &j in &ELIMINATION_ORDER[n + 1..] {
                        m[i][j] -= factor * row_k[j];
                    }
                    x[i] -= factor * x[k];
                }
            }
        }
        for (n, &k) in ELIMINATION_ORDER.iter().enumerate().rev() {
            let mut s = x[k];
            for &j in &ELIMINATION_ORDER[n + 1..] {
                s -= m[k][j] * x[j];
            }
            x[k] = s / m[k][k];
        }
        let ok = (0..CHAMBERS).all(|i| {
            let next = mass[i] + x[i];
            next.is_finite() && next > 0.0
        });
        ok.then_some(x)
    }
}

impl Network {
    /// From validated parameters; checks that the PAM's pressure is a function of its mass.
    pub fn new(params: &Params) -> Result<Network, PlantError> {
        params.validate()?;
        let gas = Gas::new(&params.gas);
        let pam = Pam::new(&params.pam, params.pam_tube_volume_m3());
        pam.check_invertible(&gas)?;
        let reference =
            kneexo_protocol::units::pa_from_bar_gauge(params.joint.end_stop_pressure_bar_gauge);
        let joint = Joint::new(params, pam.length_m(reference));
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
            gas_constant: params.gas.gas_constant_j_per_kg_k,
            temperature_k: params.gas.temperature_k,
        })
    }

    /// Whether a leg's PAM is connected to the manifold.
    pub fn attached(&self, leg: Leg) -> bool {
        self.attached[leg.index()]
    }

    /// Masses of every chamber at the given absolute pressures, knee angles and (for the
    /// PAMs' lengths) PAM pressures.
    pub fn masses_at(&self, pressure_pa: &[f64; CHAMBERS], knee_rad: [f64; 2]) -> [f64; CHAMBERS] {
        let mut m = [0.0; CHAMBERS];
        for leg in 0..2 {
            let pam = self.pam.at_pressure(&self.gas, pressure_pa[PAM[leg]]);
            m[PAM[leg]] = pam.mass_kg;
            let joint = self.joint.at(knee_rad[leg], pam.length_m, None);
            m[CYLINDER[leg]] = self
                .gas
                .mass_kg(pressure_pa[CYLINDER[leg]], joint.chamber_volume_m3);
        }
        m[MANIFOLD] = self
            .gas
            .mass_kg(pressure_pa[MANIFOLD], self.manifold_volume_m3);
        m[PUMP_LINE] = self
            .gas
            .mass_kg(pressure_pa[PUMP_LINE], self.pump_line_volume_m3);
        m
    }

    /// Pressures and geometry of a state. `previous`, the last evaluation, starts the PAM
    /// pressure solve and lends its trigonometry to a knee that has not moved; without it the
    /// solve starts from atmospheric pressure.
    #[inline]
    pub fn evaluate(
        &self,
        mass: &[f64; CHAMBERS],
        previous: Option<&Evaluation>,
        knee_rad: [f64; 2],
    ) -> Evaluation {
        let mut pressure = [0.0; CHAMBERS];
        let mut dp_dm = [0.0; CHAMBERS];
        let rest = self.pam.at_pressure(&self.gas, ATMOSPHERE_PA);
        let mut pams = [rest; 2];
        let mut joints = [JointPoint::default(); 2];
        for leg in 0..2 {
            let start = previous.map_or(&rest, |e| &e.pam[leg]);
            let pam = self.pam.solve(&self.gas, mass[PAM[leg]], start);
            pressure[PAM[leg]] = pam.pressure_pa;
            dp_dm[PAM[leg]] = 1.0 / pam.dmass_dpressure;
            let joint = self
                .joint
                .at(knee_rad[leg], pam.length_m, previous.map(|e| &e.joint[leg]));
            let c = CYLINDER[leg];
            pressure[c] = self.gas.pressure_pa(mass[c], joint.chamber_volume_m3);
            dp_dm[c] = 1.0
                / self
                    .gas
                    .dmass_dpressure(pressure[c], joint.chamber_volume_m3);
            pams[leg] = pam;
            joints[leg] = joint;
        }
        for (i, v) in [
            (MANIFOLD, self.manifold_volume_m3),
            (PUMP_LINE, self.pump_line_volume_m3),
        ] {
            pressure[i] = self.gas.pressure_pa(mass[i], v);
            dp_dm[i] = 1.0 / self.gas.dmass_dpressure(pressure[i], v);
        }
        Evaluation {
            pressure_pa: pressure,
            dp_dm,
            pam: pams,
            joint: joints,
        }
    }

    /// M'(p) of the one-PAM reference system that Eq. 1 describes (PAM chamber, manifold and
    /// pump line at one pressure), kg/Pa.
    #[inline]
    pub fn reference_compliance(&self, pressure_pa: f64) -> f64 {
        self.pam.at_pressure(&self.gas, pressure_pa).dmass_dpressure
            + self.gas.dmass_dpressure(
                pressure_pa,
                self.manifold_volume_m3 + self.pump_line_volume_m3,
            )
    }

    /// Net flows and sensitivities of a state.
    #[inline]
    pub fn assemble(&self, eval: &Evaluation, drive: &Drive<'_>) -> Assembly {
        let p = &eval.pressure_pa;
        let rl = self.laminar_ratio;
        let mut tf = [0.0; CHAMBERS];
        for i in 0..CHAMBERS {
            tf[i] = self.gas.temperature_factor(p[i]);
        }
        let tf_atm = self.gas.temperature_factor(ATMOSPHERE_PA);
        let mut asm = Assembly::zero();
        for leg in Leg::BOTH {
            let (pam, cyl) = (PAM[leg.index()], CYLINDER[leg.index()]);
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
            if self.attached[leg.index()] {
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
            asm.g[PUMP_LINE][PUMP_LINE] += dq;
        }
        if !drive.faults.active().is_empty() {
            for (i, chamber) in ALL_CHAMBERS.into_iter().enumerate() {
                if let Some(leak) =
                    drive
                        .faults
                        .leak(chamber, self.gas_constant, self.temperature_k)
                {
                    asm.edge(
                        i,
                        None,
                        leak.flow(1.0, rl, p[i], ATMOSPHERE_PA, tf[i], tf_atm),
                    );
                }
            }
        }
        asm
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

//! [`Plant`]: the whole simulated exoskeleton, stepped at a fixed step, deterministic and
//! sans-IO — actuator word in, sensor sample out, simulated time advanced by the caller.
//!
//! Persistent state (chamber masses, valve spools, the subject's moves and tremor, faults,
//! RNG, last sensor sample) is kept apart from what is derived from it (pressures, geometry,
//! forces), which every step recomputes starting from the previous evaluation (it seeds the
//! PAM pressure solve, so it is part of the snapshot); a clone is a snapshot that replays
//! bit-identically. Within a step the order is: activate due faults,
//! move the spools towards the commanded (or stuck) positions, one implicit step of the
//! network's air masses ([`crate::pneumatics`]) with the flows of the step's starting
//! geometry, then the subject advanced to the step's end, the pressures of the new masses in
//! the new geometry, and last the energy equation of the PAM and cylinder chambers
//! ([`crate::thermal`]) with the step's flows and volume changes, whose new temperatures
//! scale the end pressures (the PAM's length follows them from the next step on).

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sim::{Chamber, Cue, PlantFault};
use kneexo_protocol::types::{Actuators, Leg, Valve, ValvePosition};
use kneexo_protocol::units::{ATMOSPHERE_PA, gauge_pa_from_pa};

use crate::error::PlantError;
use crate::faults::Faults;
use crate::human::Subject;
use crate::params::Params;
use crate::pneumatics::{
    self, Assembly, CHAMBERS, Drive, Evaluation, Network, Start, cylinder_of, pam_of, valve_slot,
};
use crate::rng::Rng;
use crate::sensors::{self, Truth};
use crate::thermal::{self, EnergyBudget, THERMAL, Transfers};
use crate::valve::Spool;

/// How often a refused step (one that would leave a non-positive mass) is halved before the
/// plant keeps the masses of that piece unchanged and counts it in [`RefusedSteps`].
pub const MAX_HALVINGS: u32 = 12;

/// Pieces of steps the integrator refused even after [`MAX_HALVINGS`] halvings: their masses
/// were kept unchanged. Never expected; reported, so that a run where it happens says so.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefusedSteps {
    /// How many pieces were refused.
    pub count: u64,
    /// Simulated time of the first, s.
    pub first_at_s: Option<f64>,
}

/// The simulated JSI-KneExo with its subject.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    params: Params,
    net: Network,
    time_s: f64,
    mass_kg: [f64; CHAMBERS],
    spools: [Spool; 5],
    actuators: Actuators,
    subject: Subject,
    faults: Faults,
    rng: Rng,
    last_sample: SensorSample,
    knee: [(f64, f64); 2],
    eval: Evaluation,
    temperature_k: [f64; CHAMBERS],
    time_constant_s: [f64; CHAMBERS],
    energy: [EnergyBudget; CHAMBERS],
    refused: RefusedSteps,
}

impl Plant {
    /// A plant at rest: subject seated, every chamber at atmospheric pressure, valves
    /// de-energised, pump off, time 0. `seed` seeds every random draw (sensor noise, tremor).
    pub fn new(params: Params, seed: u64) -> Result<Plant, PlantError> {
        let net = Network::new(&params)?;
        let subject = Subject::seated(&params.human);
        let max = params.joint.max_angle_rad;
        let knee = [
            subject.angle(Leg::Left, 0.0, max),
            subject.angle(Leg::Right, 0.0, max),
        ];
        let temperature_k = [params.gas.temperature_k; CHAMBERS];
        let mass_kg = net.masses_at(&[ATMOSPHERE_PA; CHAMBERS], &temperature_k, knee);
        let eval = net.evaluate(&mass_kg, &temperature_k, Start::Rest, knee);
        let (tp, tc) = (
            params.gas.pam_heat_time_constant_s,
            params.gas.cylinder_heat_time_constant_s,
        );
        let time_constant_s = [tp, tp, tc, tc, f64::INFINITY, f64::INFINITY];
        Ok(Plant {
            params,
            net,
            time_s: 0.0,
            mass_kg,
            spools: [Spool::at(ValvePosition::One); 5],
            actuators: Actuators::SAFE,
            subject,
            faults: Faults::default(),
            rng: Rng::new(seed),
            last_sample: SensorSample::default(),
            knee,
            eval,
            temperature_k,
            time_constant_s,
            energy: [EnergyBudget::default(); CHAMBERS],
            refused: RefusedSteps::default(),
        })
    }

    /// Advances the plant by `dt_s` with the board driving `actuators` throughout, in equal
    /// internal steps no longer than `params.integration.max_step_s` (1 ms by default: one
    /// step per 1 kHz control tick). `dt_s = 0` changes nothing.
    pub fn step(&mut self, dt_s: f64, actuators: Actuators) -> Result<(), PlantError> {
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(PlantError::InvalidStep(dt_s));
        }
        if dt_s == 0.0 {
            return Ok(());
        }
        self.actuators = actuators;
        let n = (dt_s / self.params.integration.max_step_s).ceil().max(1.0);
        let h = dt_s / n;
        for _ in 0..n as u64 {
            self.substep(h, actuators, None);
        }
        Ok(())
    }

    /// Like [`Plant::step`], but the knees follow a prescribed path instead of the subject:
    /// from their present angles linearly to `knee_end_rad` (per leg, clamped to the
    /// modelled range) at the step's end. This replays a recorded session through the model:
    /// the harness's model-conformance check feeds it measured knee angles and valve states
    /// and compares the predicted pressures and forces with the measured ones.
    pub fn step_following(
        &mut self,
        dt_s: f64,
        actuators: Actuators,
        knee_end_rad: [f64; 2],
    ) -> Result<(), PlantError> {
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(PlantError::InvalidStep(dt_s));
        }
        if !knee_end_rad.iter().all(|a| a.is_finite()) {
            return Err(PlantError::InvalidParameter {
                name: "knee_end_rad",
                reason: "must be finite",
            });
        }
        if dt_s == 0.0 {
            return Ok(());
        }
        self.actuators = actuators;
        let max = self.params.joint.max_angle_rad;
        let start = [self.knee[0].0, self.knee[1].0];
        let end = knee_end_rad.map(|a| a.clamp(0.0, max));
        let velocity = [(end[0] - start[0]) / dt_s, (end[1] - start[1]) / dt_s];
        let n = (dt_s / self.params.integration.max_step_s).ceil().max(1.0);
        let h = dt_s / n;
        for i in 1..=n as u64 {
            let f = i as f64 / n;
            let knee = [
                (start[0] + f * (end[0] - start[0]), velocity[0]),
                (start[1] + f * (end[1] - start[1]), velocity[1]),
            ];
            self.substep(h, actuators, Some(knee));
        }
        Ok(())
    }

    /// One internal step; `prescribed` gives the knees' (angle, velocity) at its end instead
    /// of the subject's.
    fn substep(&mut self, h: f64, actuators: Actuators, prescribed: Option<[(f64, f64); 2]>) {
        self.faults.activate_due(self.time_s);
        let switch = self.params.valves.switch_time_s;
        let mut openings = [0.0; 5];
        for valve in Valve::ALL {
            let commanded = self
                .faults
                .valve_override(valve)
                .unwrap_or(actuators.valve(valve));
            let spool = &mut self.spools[valve_slot(valve)];
            let start = spool.opening_in_one();
            spool.advance(commanded, h, switch);
            openings[valve_slot(valve)] = 0.5 * (start + spool.opening_in_one());
        }
        if prescribed.is_none() {
            self.subject.advance(h, &self.params.human, &mut self.rng);
        }
        let before = self.knee;
        let start_mass = self.mass_kg;
        let start_volume = self.eval.volume_m3;
        let mut transfers = Transfers::default();
        self.advance_masses(h, before, &openings, actuators.pump(), 0, &mut transfers);
        let t = self.time_s + h;
        let max = self.params.joint.max_angle_rad;
        self.knee = prescribed.unwrap_or_else(|| {
            [
                self.subject.angle(Leg::Left, t, max),
                self.subject.angle(Leg::Right, t, max),
            ]
        });
        self.time_s = t;
        self.eval = self.net.evaluate(
            &self.mass_kg,
            &self.temperature_k,
            Start::Next(&self.eval),
            self.knee,
        );
        let energy = thermal::step(
            &self.net.gas,
            h,
            &self.time_constant_s,
            &transfers,
            (&start_mass, &self.mass_kg),
            (&start_volume, &self.eval.volume_m3),
            &self.temperature_k,
        );
        for (total, add) in self.energy.iter_mut().zip(energy.budget) {
            total.enthalpy_in_j += add.enthalpy_in_j;
            total.enthalpy_out_j += add.enthalpy_out_j;
            total.work_j += add.work_j;
            total.heat_j += add.heat_j;
        }
        self.eval.rescale_temperatures(
            &self.temperature_k,
            &energy.temperature_k,
            self.net.joint.piston_area_m2(),
        );
        self.temperature_k = energy.temperature_k;
    }

    /// One implicit step of the masses. The flows are those of the geometry at the step's
    /// start (the knee moves explicitly, the air implicitly); the pressures at the step's end
    /// then follow from the new masses in the new geometry, so a sealed chamber's compression
    /// is exact whatever the step.
    fn advance_masses(
        &mut self,
        h: f64,
        angles: [(f64, f64); 2],
        openings: &[f64; 5],
        pump_on: bool,
        depth: u32,
        transfers: &mut Transfers,
    ) {
        let refreshed;
        let eval = if depth == 0 {
            &self.eval
        } else {
            refreshed = self.net.evaluate(
                &self.mass_kg,
                &self.temperature_k,
                Start::Same(&self.eval),
                angles,
            );
            &refreshed
        };
        let drive = Drive {
            openings,
            pump_on,
            faults: &self.faults,
        };
        let mut asm = Assembly::zero();
        self.net
            .assemble_into(eval, &self.temperature_k, &drive, &mut asm);
        let increment = asm.implicit_increment(&self.mass_kg, &eval.dp_dm, h);
        match increment {
            Some(dm) => {
                transfers.add(
                    &self.net.gas,
                    h,
                    &asm,
                    &eval.dp_dm,
                    &dm,
                    &self.temperature_k,
                );
                for (m, d) in self.mass_kg.iter_mut().zip(dm) {
                    *m += d;
                }
            }
            None if depth < MAX_HALVINGS => {
                self.advance_masses(h / 2.0, angles, openings, pump_on, depth + 1, transfers);
                self.advance_masses(h / 2.0, angles, openings, pump_on, depth + 1, transfers);
            }
            None => {
                self.refused.count += 1;
                self.refused.first_at_s.get_or_insert(self.time_s);
            }
        }
    }

    /// The five sensor readings now, with noise drawn from the plant's RNG and sensor faults
    /// applied (see [`crate::sensors`]).
    pub fn sensors(&mut self) -> SensorSample {
        let truth = Truth {
            angle_rad: [self.knee[0].0, self.knee[1].0],
            manifold_pa: self.pressure_pa(Chamber::Manifold),
            force_n: [
                self.cylinder_force_n(Leg::Left),
                self.cylinder_force_n(Leg::Right),
            ],
        };
        let sample = sensors::read(
            &self.params.sensors,
            &truth,
            &self.faults,
            &mut self.rng,
            &self.last_sample,
        );
        self.last_sample = sample;
        sample
    }

    /// The subject starts a move now.
    pub fn cue(&mut self, cue: Cue) -> Result<(), PlantError> {
        if cue.duration_ms == 0 {
            return Err(PlantError::ZeroDuration);
        }
        self.subject.cue(cue, self.time_s, &self.params.human);
        Ok(())
    }

    /// Injects a fault, active from the next step.
    pub fn inject(&mut self, fault: PlantFault) -> Result<(), PlantError> {
        self.faults.schedule(self.time_s, fault)
    }

    /// Schedules a fault at simulated time `at_s` (active from the first step that starts at
    /// or after it; a time already past means the next step).
    pub fn schedule(&mut self, at_s: f64, fault: PlantFault) -> Result<(), PlantError> {
        self.faults.schedule(at_s, fault)
    }

    /// Removes every fault, active and scheduled.
    pub fn clear_faults(&mut self) {
        self.faults.clear();
    }

    /// Sets a chamber's absolute pressure (its air mass at the present geometry), for initial
    /// conditions. Setting a PAM changes its length and so its cylinder's volume and pressure.
    pub fn set_pressure_pa(
        &mut self,
        chamber: Chamber,
        pressure_pa: f64,
    ) -> Result<(), PlantError> {
        if !(pressure_pa.is_finite() && pressure_pa > 0.0) {
            return Err(PlantError::InvalidParameter {
                name: "pressure_pa",
                reason: "must be finite and > 0",
            });
        }
        let mut p = self.eval.pressure_pa;
        p[pneumatics::index(chamber)] = pressure_pa;
        let angles = self.knee;
        let target = self.net.masses_at(&p, &self.temperature_k, angles);
        let i = pneumatics::index(chamber);
        self.mass_kg[i] = target[i];
        self.eval = self.net.evaluate(
            &self.mass_kg,
            &self.temperature_k,
            Start::Same(&self.eval),
            angles,
        );
        Ok(())
    }

    /// Puts the knees at these angles (clamped to the modelled range), at rest, keeping every
    /// chamber's air mass; for initial conditions, before [`Plant::set_pressure_pa`].
    pub fn set_knee_rad(&mut self, knee_rad: [f64; 2]) -> Result<(), PlantError> {
        if !knee_rad.iter().all(|a| a.is_finite()) {
            return Err(PlantError::InvalidParameter {
                name: "knee_rad",
                reason: "must be finite",
            });
        }
        let max = self.params.joint.max_angle_rad;
        let k = knee_rad.map(|a| a.clamp(0.0, max));
        self.knee = [(k[0], 0.0), (k[1], 0.0)];
        self.eval = self.net.evaluate(
            &self.mass_kg,
            &self.temperature_k,
            Start::Same(&self.eval),
            self.knee,
        );
        Ok(())
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The network model built from the parameters.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The actuator word of the last step.
    pub fn actuators(&self) -> Actuators {
        self.actuators
    }

    /// Faults, active and scheduled.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Absolute pressure of a chamber, Pa.
    pub fn pressure_pa(&self, chamber: Chamber) -> f64 {
        self.eval.pressure_pa[pneumatics::index(chamber)]
    }

    /// Air mass of a chamber, kg.
    pub fn mass_kg(&self, chamber: Chamber) -> f64 {
        self.mass_kg[pneumatics::index(chamber)]
    }

    /// Gas temperature of a chamber, K (the manifold and pump line are at wall temperature).
    pub fn temperature_k(&self, chamber: Chamber) -> f64 {
        self.temperature_k[pneumatics::index(chamber)]
    }

    /// Internal energy m c_v T of a chamber's air, J.
    pub fn internal_energy_j(&self, chamber: Chamber) -> f64 {
        let i = pneumatics::index(chamber);
        self.mass_kg[i] * self.net.gas.cv * self.temperature_k[i]
    }

    /// A chamber's energy terms since the plant started (zero where the chamber has no
    /// energy equation, see [`crate::thermal::THERMAL`]).
    pub fn energy_budget(&self, chamber: Chamber) -> EnergyBudget {
        let i = pneumatics::index(chamber);
        if THERMAL[i] {
            self.energy[i]
        } else {
            EnergyBudget::default()
        }
    }

    /// Step pieces the integrator refused after its halvings (their masses kept).
    pub fn refused_steps(&self) -> RefusedSteps {
        self.refused
    }

    /// Tension the PAM of a leg carries, N (≥ 0: the cylinder's push).
    pub fn pam_tension_n(&self, leg: Leg) -> f64 {
        self.eval.pam[leg.index()].tension_n
    }

    /// Air mass of the whole network, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.mass_kg.iter().sum()
    }

    /// Travel of a valve's spool towards position '2', 0..1.
    pub fn spool_position(&self, valve: Valve) -> f64 {
        self.spools[valve_slot(valve)].position()
    }

    /// Knee angle, rad (flexion positive).
    pub fn knee_angle_rad(&self, leg: Leg) -> f64 {
        self.knee[leg.index()].0
    }

    /// Knee angular velocity of the prescribed move, rad/s.
    pub fn knee_velocity_rad_per_s(&self, leg: Leg) -> f64 {
        self.knee[leg.index()].1
    }

    /// PAM contraction, percent of L0.
    pub fn pam_contraction_percent(&self, leg: Leg) -> f64 {
        self.eval.pam[leg.index()].contraction_percent
    }

    /// PAM length, m.
    pub fn pam_length_m(&self, leg: Leg) -> f64 {
        self.eval.pam[leg.index()].length_m
    }

    /// PAM chamber volume (muscle and tube), m³.
    pub fn pam_volume_m3(&self, leg: Leg) -> f64 {
        self.eval.pam[leg.index()].volume_m3
    }

    /// How far the mechanism would stretch the PAM with the piston on its end stop, m
    /// (reported only, see [`crate::joint`]).
    pub fn pam_stretch_m(&self, leg: Leg) -> f64 {
        self.eval.joint[leg.index()].pam_stretch_m
    }

    /// Cylinder chamber length z, m (0 = piston on its end stop).
    pub fn piston_m(&self, leg: Leg) -> f64 {
        self.eval.joint[leg.index()].piston_m
    }

    /// Cylinder chamber volume, m³.
    pub fn cylinder_volume_m3(&self, leg: Leg) -> f64 {
        self.eval.joint[leg.index()].chamber_volume_m3
    }

    /// Lever arm of the cylinder about the knee, m.
    pub fn lever_arm_m(&self, leg: Leg) -> f64 {
        self.eval.joint[leg.index()].lever_arm_m
    }

    /// Rod force of the cylinder, N (positive pushes, extending the knee): the pressure
    /// force p_gauge A_c and the seal friction — what the load cell reads.
    pub fn cylinder_force_n(&self, leg: Leg) -> f64 {
        self.eval.joint[leg.index()].rod_force_n
    }

    /// Pressure force p_gauge A_c of the cylinder alone, N.
    pub fn cylinder_pressure_force_n(&self, leg: Leg) -> f64 {
        self.net
            .joint
            .force_n(gauge_pa_from_pa(self.pressure_pa(cylinder_of(leg))))
    }

    /// Exoskeleton torque T = F r(θ) from the rod force, N·m (positive extends the knee).
    pub fn exo_torque_nm(&self, leg: Leg) -> f64 {
        self.cylinder_force_n(leg) * self.lever_arm_m(leg)
    }

    /// PAM pressure of a leg, absolute Pa.
    pub fn pam_pressure_pa(&self, leg: Leg) -> f64 {
        self.pressure_pa(pam_of(leg))
    }

    /// Knee extensor moment the posture requires, N·m — a model quantity ([`crate::human`]).
    pub fn required_moment_nm(&self, leg: Leg) -> f64 {
        self.subject.required_moment_nm(
            leg,
            self.knee_angle_rad(leg),
            self.time_s,
            &self.params.human,
        )
    }

    /// Knee extensor moment the subject produces with the exo's help (required minus exo
    /// torque), N·m — a model quantity ([`crate::human`]).
    pub fn subject_moment_nm(&self, leg: Leg) -> f64 {
        self.required_moment_nm(leg) - self.exo_torque_nm(leg)
    }

    /// The subject's current move on a leg.
    pub fn motion(&self, leg: Leg) -> crate::human::LegMotion {
        self.subject.motion(leg)
    }
}

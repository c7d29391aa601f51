//! `kneexo identify volume`: the cylinder's dead volume from pressure-sharing tests at
//! known knee angles, on the rig or against the plant.
//!
//! **One share.** With the knee held still at an angle the encoder reads: vent; in bench
//! mode charge the PAMs (every leg "hold air", valve P closed, the pump on) to the charge
//! pressure; stop the pump and vent the pump line (valve P at '1': the check valve then
//! keeps the manifold's air); let it settle and read the manifold, p₀. Seal one leg's
//! cylinder at atmospheric pressure (its valve 1 at '2'), then open its valve 2: the air of
//! the PAMs, their tubes and the manifold shares into that cylinder. After the cylinder's
//! air has given its heat of compression back to the walls, read p₁; then the safe state.
//!
//! **The model.** The gas is isothermal at the ambient temperature in both readings and no
//! air leaves the closed set {the attached PAMs, the manifold, that cylinder}, so its mass
//! is the same before and after (Boyle's law across chambers). The masses come from the
//! plant's own chamber model (`kneexo_plant_sim::pneumatics::Network::masses_at`): the PAM
//! volume at its pressure and its tension (the cylinder's rod force), the cylinder's volume
//! A·z(θ, L_PAM) + V_dead + V_tube at the measured knee angle. Only V_dead is unknown and the
//! mass balance is linear in it: r(V) = r(V_ref) + (V − V_ref)(p₁ − p_atm)/(R T), so each
//! share gives one estimate V_i, and several shares the least-squares V = Σ a_i² V_i / Σ a_i²
//! with a_i = (p₁ − p_atm)/(R T); the residual is the RMS of V_i − V.
//!
//! **Why this separates the dead volume from the seated angle.** In the sit–stand cycle the
//! cylinder's air volume with the subject seated is V_dead + A·z(θ_seated): the paper's
//! cycle figures constrain that sum, so the plant's fit trades a larger seated angle (a
//! shorter z) against a larger dead volume with the same pressures and torques. Here the
//! angle is not fitted but read by the encoder at each share, z(θ) follows from the mount
//! geometry, and the volume comes from the pressures alone: the intercept of the cylinder's
//! volume against its swept part is V_dead.
//!
//! **Quantisation bound.** Each mean pressure is within half a pressure-sensor count of the
//! true value (the noise dithers the counts; the mean's own scatter over
//! [`READ_S`] of frames is far smaller), each mean angle within half an encoder count plus
//! the telemetry's 0.5 mrad rounding. The bound of V_i is the sum of |∂V_i/∂x| times those
//! half-steps over p₀, p₁ and θ (numerical derivatives of the same model); the bound of V is
//! the same weighted mean of the V_i's bounds.

use kneexo_plant_sim::Params;
use kneexo_plant_sim::pneumatics::{CHAMBERS, Network, cylinder_of, index, pam_of};
use kneexo_protocol::sensor::{ADC_MAX, AS5600_COUNTS_PER_REV};
use kneexo_protocol::sim::Chamber;
use kneexo_protocol::units::ATMOSPHERE_PA;
use kneexo_protocol::{
    Actuators, Command, Leg, LegValves, Mode, NO_READING, NO_READING_PA, Telemetry, Valve,
    ValvePosition,
};
use serde::Serialize;

use super::{IdentifyError, VENT_S, fill_word, ok, run_for};
use crate::calibrate::{Pose, Subject};
use crate::session::Session;

/// Default charge pressure, bar gauge: high enough that the shared pressure stands well
/// above the sensor's counts, below the device pump's 3.32 bar p_max.
pub const DEFAULT_CHARGE_BAR: f64 = 2.5;
/// Longest charge, s (the firmware cuts a bench pump after 30 s).
pub const CHARGE_TIMEOUT_S: f64 = 25.0;
/// Settling after the charge, s.
pub const CHARGE_SETTLE_S: f64 = 1.0;
/// Between sealing the cylinder and opening valve 2, s (the spools travel in ≈ 2 ms).
pub const SEAL_S: f64 = 0.1;
/// Settling after the share, s: the cylinder's air gives back its heat of compression with
/// a time constant of about a second (the plant's 1 s wall time constant), ≈ 0.03 % of
/// the first deviation left after 8 s.
pub const SHARE_SETTLE_S: f64 = 8.0;
/// Each reading is the mean over this long, s.
pub const READ_S: f64 = 0.5;
/// The telemetry's knee-angle rounding, rad (it carries mrad).
const TELEMETRY_ANGLE_STEP_RAD: f64 = 1e-3;

/// One pressure-sharing test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Share {
    /// The leg whose cylinder took the air.
    pub leg: Leg,
    /// The knee angles (left, right) during the share, rad (encoder, mean over the reading).
    pub knee_rad: [f64; 2],
    /// Manifold pressure after the charge, Pa absolute.
    pub charged_pa: f64,
    /// Manifold pressure after the share, Pa absolute.
    pub shared_pa: f64,
}

/// What one share says about the dead volume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ShareEstimate {
    /// The share.
    #[serde(flatten)]
    pub share: Share,
    /// Its dead volume, m³.
    pub dead_volume_m3: f64,
    /// Its quantisation bound, m³.
    pub bound_m3: f64,
    /// The cylinder's swept volume A·z at that angle after the share, m³.
    pub swept_m3: f64,
}

/// The dead volume fitted to several shares.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VolumeFit {
    /// The least-squares dead volume, m³.
    pub dead_volume_m3: f64,
    /// RMS of the shares' estimates about it, m³.
    pub residual_m3: f64,
    /// Its bound from the sensors' quantisation, m³.
    pub quantisation_m3: f64,
    /// Every share.
    pub shares: Vec<ShareEstimate>,
}

/// The sensors' half-steps the bound is taken over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolution {
    /// Half a pressure count, Pa.
    pub pressure_pa: f64,
    /// Half an encoder count plus the telemetry's rounding, rad.
    pub angle_rad: f64,
}

impl Resolution {
    /// Of a plant's (or the device's) sensor scaling.
    pub fn of(params: &Params) -> Resolution {
        let count_pa = f64::from(params.sensors.calibration.pressure_full_scale_pa_gauge)
            / (f64::from(ADC_MAX) * 0.8);
        Resolution {
            pressure_pa: count_pa / 2.0,
            angle_rad: core::f64::consts::TAU / f64::from(AS5600_COUNTS_PER_REV) / 2.0
                + TELEMETRY_ANGLE_STEP_RAD / 2.0,
        }
    }
}

/// The mass balance of a share with the model's dead volume: (mass after − mass before, kg;
/// ∂/∂V_dead, kg/m³; the cylinder's swept volume after, m³).
fn balance(network: &Network, params: &Params, s: &Share) -> (f64, f64, f64) {
    let t = [params.gas.temperature_k; CHAMBERS];
    let knee = [(s.knee_rad[0], 0.0), (s.knee_rad[1], 0.0)];
    let closed: Vec<usize> = Leg::BOTH
        .iter()
        .filter(|&&l| network.attached(l))
        .map(|&l| index(pam_of(l)))
        .chain([index(Chamber::Manifold), index(cylinder_of(s.leg))])
        .collect();
    let state = |p_up: f64, p_cyl: f64| {
        let mut p = [ATMOSPHERE_PA; CHAMBERS];
        for leg in Leg::BOTH {
            p[index(pam_of(leg))] = p_up;
        }
        p[index(Chamber::Manifold)] = p_up;
        p[index(cylinder_of(s.leg))] = p_cyl;
        p
    };
    let before = network.masses_at(&state(s.charged_pa, ATMOSPHERE_PA), &t, knee);
    let after = network.masses_at(&state(s.shared_pa, s.shared_pa), &t, knee);
    let residual: f64 = closed.iter().map(|&i| after[i] - before[i]).sum();
    let rt = network.gas.r * params.gas.temperature_k;
    let cylinder = index(cylinder_of(s.leg));
    let swept = after[cylinder] * rt / s.shared_pa - params.cylinder_min_volume_m3();
    (residual, (s.shared_pa - ATMOSPHERE_PA) / rt, swept)
}

/// The dead volume one share gives, m³, and its weight a = ∂r/∂V.
fn estimate(network: &Network, params: &Params, s: &Share) -> (f64, f64, f64) {
    let (r, a, swept) = balance(network, params, s);
    (params.cylinder.dead_volume_m3 - r / a, a, swept)
}

/// Fits the dead volume to the shares with the plant model of `params` (its dead volume
/// only the reference the linear balance is taken about).
pub fn fit_dead_volume(
    params: &Params,
    shares: &[Share],
    resolution: Resolution,
) -> Result<VolumeFit, IdentifyError> {
    let network = Network::new(params).map_err(IdentifyError::Model)?;
    if shares.is_empty() {
        return Err(IdentifyError::NoShare);
    }
    let mut estimates = Vec::with_capacity(shares.len());
    let mut weights = Vec::with_capacity(shares.len());
    for s in shares {
        if s.shared_pa <= ATMOSPHERE_PA + 4.0 * resolution.pressure_pa
            || s.charged_pa <= s.shared_pa
        {
            return Err(IdentifyError::NoShareDrop {
                leg: s.leg,
                charged_bar: (s.charged_pa - ATMOSPHERE_PA) / 1e5,
                shared_bar: (s.shared_pa - ATMOSPHERE_PA) / 1e5,
            });
        }
        let (v, a, swept) = estimate(&network, params, s);
        let leg = s.leg.index();
        let partial = |step: &dyn Fn(&mut Share)| {
            let mut moved = *s;
            step(&mut moved);
            (estimate(&network, params, &moved).0 - v).abs()
        };
        let (dp, dth) = (resolution.pressure_pa, resolution.angle_rad);
        let bound = partial(&|m| m.charged_pa += dp)
            + partial(&|m| m.shared_pa += dp)
            + partial(&|m| m.knee_rad[leg] += dth);
        estimates.push(ShareEstimate {
            share: *s,
            dead_volume_m3: v,
            bound_m3: bound,
            swept_m3: swept,
        });
        weights.push(a * a);
    }
    let total: f64 = weights.iter().sum();
    let mean = |f: &dyn Fn(&ShareEstimate) -> f64| {
        estimates
            .iter()
            .zip(&weights)
            .map(|(e, w)| w * f(e))
            .sum::<f64>()
            / total
    };
    let dead_volume_m3 = mean(&|e| e.dead_volume_m3);
    let quantisation_m3 = mean(&|e| e.bound_m3);
    let residual_m3 = (estimates
        .iter()
        .map(|e| (e.dead_volume_m3 - dead_volume_m3).powi(2))
        .sum::<f64>()
        / estimates.len() as f64)
        .sqrt();
    Ok(VolumeFit {
        dead_volume_m3,
        residual_m3,
        quantisation_m3,
        shares: estimates,
    })
}

/// The manifold pressure (Pa) and knee angles (rad) averaged over the frames from `first`.
fn mean_reading(session: &Session<'_>, first: usize) -> Result<(f64, [f64; 2]), IdentifyError> {
    let frames: Vec<&Telemetry> = session.recording.telemetry[first..]
        .iter()
        .map(|t| &t.value)
        .collect();
    if frames.is_empty() {
        return Err(IdentifyError::TooFewSamples { samples: 0 });
    }
    let n = frames.len() as f64;
    let mut pressure = 0.0;
    let mut knee = [0.0; 2];
    for t in &frames {
        if t.manifold_pressure_pa == NO_READING_PA {
            return Err(IdentifyError::NoReading);
        }
        pressure += f64::from(t.manifold_pressure_pa) / n;
        for (k, leg) in knee.iter_mut().zip(&t.legs) {
            if leg.knee_angle_mrad == NO_READING {
                return Err(IdentifyError::NoAngle);
            }
            *k += f64::from(leg.knee_angle_mrad) * 1e-3 / n;
        }
    }
    Ok((pressure, knee))
}

/// Runs `s` and averages the frames of its last [`READ_S`].
fn settle_and_read(session: &mut Session<'_>, s: f64) -> Result<(f64, [f64; 2]), IdentifyError> {
    run_for(session, s - READ_S)?;
    let first = session.recording.telemetry.len();
    run_for(session, READ_S)?;
    mean_reading(session, first)
}

fn bench(
    session: &mut Session<'_>,
    actuators: Actuators,
    what: &'static str,
) -> Result<(), IdentifyError> {
    ok(session, Command::Bench { actuators }, what)
}

/// One share into `leg`'s cylinder, the knee held where it is; the device is left safe.
pub fn share(session: &mut Session<'_>, leg: Leg, charge_bar: f64) -> Result<Share, IdentifyError> {
    let result = share_steps(session, leg, charge_bar);
    let safe = session.make_safe();
    let share = result?;
    safe?;
    Ok(share)
}

fn share_steps(
    session: &mut Session<'_>,
    leg: Leg,
    charge_bar: f64,
) -> Result<Share, IdentifyError> {
    session.make_safe()?;
    run_for(session, VENT_S)?;
    ok(session, Command::ClearFault, "clearing the faults")?;
    ok(session, Command::SetMode(Mode::Bench), "bench mode")?;
    ok(session, Command::Arm, "arming")?;
    bench(session, fill_word(), "the charge's valves and pump")?;
    let target_pa = ATMOSPHERE_PA + charge_bar * 1e5;
    let end = session.now_s() + CHARGE_TIMEOUT_S;
    loop {
        let now = session.now_s();
        if now >= end {
            return Err(IdentifyError::ChargeTimeout {
                charge_bar,
                timeout_s: CHARGE_TIMEOUT_S,
            });
        }
        run_for(session, 0.05)?;
        let last = session.recording.telemetry.last().map(|t| t.value);
        if let Some(t) = last {
            if t.manifold_pressure_pa != NO_READING_PA
                && f64::from(t.manifold_pressure_pa) >= target_pa
            {
                break;
            }
            if !t.actuators.pump() && session.now_s() > now + 0.5 {
                return Err(IdentifyError::ChargeTimeout {
                    charge_bar,
                    timeout_s: CHARGE_TIMEOUT_S,
                });
            }
        }
    }
    let hold = fill_word()
        .with_pump(false)
        .with_valve(Valve::Pump, ValvePosition::One);
    bench(session, hold, "the pump off, its line vented")?;
    let (charged_pa, _) = settle_and_read(session, CHARGE_SETTLE_S)?;
    bench(
        session,
        hold.with_leg(leg, LegValves::DAMPER),
        "the cylinder sealed",
    )?;
    run_for(session, SEAL_S)?;
    bench(
        session,
        hold.with_leg(leg, LegValves::TORQUE),
        "valve 2 open: the PAMs' air shared into the cylinder",
    )?;
    let (shared_pa, knee_rad) = settle_and_read(session, SHARE_SETTLE_S)?;
    bench(session, Actuators::SAFE, "the safe word")?;
    ok(session, Command::Disarm, "disarming")?;
    Ok(Share {
        leg,
        knee_rad,
        charged_pa,
        shared_pa,
    })
}

/// The poses the shares are taken in: standing straight and seated, each leg's cylinder in
/// turn (the legs `params` attaches), then the fit against `params`' model.
pub fn volume(
    session: &mut Session<'_>,
    subject: &mut dyn Subject,
    params: &Params,
    charge_bar: f64,
) -> Result<VolumeFit, IdentifyError> {
    let network = Network::new(params).map_err(IdentifyError::Model)?;
    let mut shares = Vec::new();
    for pose in [Pose::StandStraight, Pose::Sit] {
        subject
            .take(session, pose)
            .map_err(|e| IdentifyError::Pose(Box::new(e)))?;
        for leg in Leg::BOTH {
            if network.attached(leg) {
                shares.push(share(session, leg, charge_bar)?);
            }
        }
    }
    fit_dead_volume(params, &shares, Resolution::of(params))
}

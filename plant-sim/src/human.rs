//! The simulated subject: prescribed knee-angle trajectories per leg and a model estimate of
//! the knee moment the subject must produce.
//!
//! **Motion.** Every cue ([`Cue`]) starts a minimum-jerk move from the leg's current angle to
//! the cue's target — seated angle for `Sit` and `SitDown`, straight (0) for `Stand` and
//! `StandUp` — over the cue's duration: θ(t) = θs + (θe − θs)(10τ³ − 15τ⁴ + 6τ⁵), τ = t/T
//! (a common stand-in for sit-to-stand, which takes ~1.5–2.3 s in healthy adults, Kawagoe
//! et al. 1993). `Sit` and `Stand` on a leg already there simply hold it. A cue arriving
//! mid-move starts from the angle reached. Asymmetry: the right leg may sit at another angle
//! and start every move later. Tremor: an Ornstein–Uhlenbeck process per leg from the
//! plant's seeded RNG. Angles are clamped to the mechanism's 0–135°.
//!
//! **Knee moment (a model quantity, not a measurement).** A quasi-static squat with the body's
//! centre of mass above the ankles and the shank inclined by half the knee angle: each knee
//! carries half the body weight at a horizontal distance l_shank·sin(θ/2), so the extensor
//! moment required is M_req = w · (m g / 2) · l_shank · sin(θ/2), w = 1 while the legs bear
//! the body (standing up, standing, sitting down) and 0 on the chair (seated, after sitting
//! down). The subject produces M_req − T_exo. Inertia and the hip strategy are left out; the
//! figure is for comparing assisted and unassisted effort in the same model, beside the
//! paper's EMG results (−31 % vastus medialis sitting down, −13 % standing up), not for
//! absolute values.

use kneexo_protocol::sim::{Cue, Legs, Motion};
use kneexo_protocol::types::Leg;

use crate::params::HumanParams;
use crate::rng::Rng;

/// Standard gravity, m/s².
pub const GRAVITY_M_PER_S2: f64 = 9.806_65;

/// One leg's current move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegMotion {
    /// The cued movement.
    pub motion: Motion,
    /// Angle at the start of the move, rad.
    pub from_rad: f64,
    /// Angle at its end, rad.
    pub to_rad: f64,
    /// Start time, s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
}

impl LegMotion {
    /// Nominal angle (rad) and angular velocity (rad/s) at time `t_s`.
    #[inline]
    pub fn angle_at(&self, t_s: f64) -> (f64, f64) {
        let tau = ((t_s - self.start_s) / self.duration_s).clamp(0.0, 1.0);
        let span = self.to_rad - self.from_rad;
        let t2 = tau * tau;
        let shape = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        let rate = 30.0 * t2 * (1.0 - tau) * (1.0 - tau);
        (self.from_rad + span * shape, span * rate / self.duration_s)
    }

    /// Whether the move is over at `t_s`.
    #[inline]
    pub fn done(&self, t_s: f64) -> bool {
        t_s >= self.start_s + self.duration_s
    }
}

/// The subject: one move per leg and the tremor state.
#[derive(Debug, Clone, PartialEq)]
pub struct Subject {
    legs: [LegMotion; 2],
    tremor_rad: [f64; 2],
}

impl Subject {
    /// Seated, at rest.
    pub fn seated(params: &HumanParams) -> Subject {
        let hold = |angle| LegMotion {
            motion: Motion::Sit,
            from_rad: angle,
            to_rad: angle,
            start_s: 0.0,
            duration_s: 1.0,
        };
        Subject {
            legs: [
                hold(params.seated_angle_rad),
                hold(params.seated_angle_rad + params.right_seated_offset_rad),
            ],
            tremor_rad: [0.0; 2],
        }
    }

    /// Starts a cued move at `now_s` (the caller has checked the duration is not zero).
    pub fn cue(&mut self, cue: Cue, now_s: f64, params: &HumanParams) {
        let legs: &[Leg] = match cue.legs {
            Legs::Left => &[Leg::Left],
            Legs::Right => &[Leg::Right],
            Legs::Both => &Leg::BOTH,
        };
        for &leg in legs {
            let (seated, delay) = match leg {
                Leg::Left => (params.seated_angle_rad, 0.0),
                Leg::Right => (
                    params.seated_angle_rad + params.right_seated_offset_rad,
                    params.right_leg_delay_s,
                ),
            };
            let to_rad = match cue.motion {
                Motion::Sit | Motion::SitDown => seated,
                Motion::Stand | Motion::StandUp => 0.0,
            };
            let current = &mut self.legs[leg.index()];
            let (from_rad, _) = current.angle_at(now_s);
            *current = LegMotion {
                motion: cue.motion,
                from_rad,
                to_rad,
                start_s: now_s + delay,
                duration_s: f64::from(cue.duration_ms) / 1000.0,
            };
        }
    }

    /// Advances the tremor by `dt_s` (draws from `rng` only when tremor is enabled).
    pub fn advance(&mut self, dt_s: f64, params: &HumanParams, rng: &mut Rng) {
        if params.tremor_rad <= 0.0 {
            return;
        }
        let decay = (-dt_s / params.tremor_time_constant_s).exp();
        let kick = params.tremor_rad * (1.0 - decay * decay).sqrt();
        for x in &mut self.tremor_rad {
            *x = *x * decay + kick * rng.gaussian();
        }
    }

    /// Knee angle (rad, flexion positive, within [0, max]) and velocity (rad/s) of a leg.
    #[inline]
    pub fn angle(&self, leg: Leg, t_s: f64, max_rad: f64) -> (f64, f64) {
        let (nominal, rate) = self.legs[leg.index()].angle_at(t_s);
        (
            (nominal + self.tremor_rad[leg.index()]).clamp(0.0, max_rad),
            rate,
        )
    }

    /// The move a leg is making.
    pub fn motion(&self, leg: Leg) -> LegMotion {
        self.legs[leg.index()]
    }

    /// Share of the body weight the legs bear (0 on the chair, 1 otherwise).
    pub fn weight_share(&self, leg: Leg, t_s: f64) -> f64 {
        let m = &self.legs[leg.index()];
        match m.motion {
            Motion::Sit => 0.0,
            Motion::SitDown if m.done(t_s) => 0.0,
            Motion::SitDown | Motion::StandUp | Motion::Stand => 1.0,
        }
    }

    /// Knee extensor moment the posture requires of one leg, N·m (model quantity, see the
    /// module doc).
    pub fn required_moment_nm(
        &self,
        leg: Leg,
        knee_rad: f64,
        t_s: f64,
        params: &HumanParams,
    ) -> f64 {
        let shank = params.shank_length_fraction * params.body_height_m;
        self.weight_share(leg, t_s) * params.body_mass_kg * GRAVITY_M_PER_S2 / 2.0
            * shank
            * (knee_rad / 2.0).sin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn minimum_jerk_stand_up_ends_straight_with_zero_velocity() {
        let h = Params::default().human;
        let mut s = Subject::seated(&h);
        s.cue(
            Cue {
                legs: Legs::Both,
                motion: Motion::StandUp,
                duration_ms: 2000,
            },
            1.0,
            &h,
        );
        let max = 135f64.to_radians();
        assert_eq!(s.angle(Leg::Left, 1.0, max).0, h.seated_angle_rad);
        let (mid, v) = s.angle(Leg::Left, 2.0, max);
        assert!((mid - h.seated_angle_rad / 2.0).abs() < 1e-12);
        assert!((v + 1.875 * h.seated_angle_rad / 2.0).abs() < 1e-12);
        assert_eq!(s.angle(Leg::Right, 3.0, max), (0.0, 0.0));
        assert_eq!(s.weight_share(Leg::Left, 3.0), 1.0);
    }
}

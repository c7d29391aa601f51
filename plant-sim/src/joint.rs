//! Cylinder and knee joint: where the piston is for a knee angle and a PAM length, the
//! cylinder chamber's volume, force and torque (paper Eqs. 4–5, 8–9).
//!
//! The mount is a triangle (MODEL.md): the knee axis, a thigh point at distance a and a shank
//! point at distance b. With the included angle φ = ψ0 − θ (θ knee flexion, ψ0 the angle with
//! the knee straight) the mount span is D(θ) = √(a² + b² − 2ab cos φ) and the cylinder's
//! lever arm r(θ) = a b sin φ / D. The cylinder sits in series with the PAM's sliding end
//! (the linear bearing, assumed parallel to the cylinder axis), so a PAM shorter by ΔL leaves
//! the cylinder ΔL more room. The piston reaches its end stop (chamber length z = 0) at
//! θ = 107° when the PAM is contracted to ε(3.32 bar) (paper), hence
//!
//! z(θ, L_m) = D(θ) − D(107°) + L_m(3.32 bar) − L_m, clamped to [0, stroke],
//!
//! and V_c = A_c z + V_dead + A_tc l_tc, F = p_gauge A_c (pushing, extends the knee),
//! T = F r(θ).
//!
//! Beyond the end stop — knee flexion past the point where z reaches 0, which with a PAM
//! below 3.32 bar happens before 107°, and always past 107° up to the mechanical 135° — the
//! piston stays on its stop and the mechanism would stretch the PAM by the missing length.
//! The paper does not model that stretch; neither does this crate: the stretch is reported
//! ([`JointPoint::pam_stretch_m`]) but its elastic force and its effect on the PAM volume are
//! left out, and the torque stays F·r(θ) from the cylinder pressure alone.

use crate::params::Params;

/// The mount geometry with its reference span precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    a: f64,
    b: f64,
    psi0: f64,
    stroke_m: f64,
    piston_area_m2: f64,
    min_volume_m3: f64,
    /// D(107°) + L_m(3.32 bar): z = D(θ) − L_m − this.
    reference_m: f64,
}

/// The cylinder and joint at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointPoint {
    /// Knee angle, rad.
    pub knee_rad: f64,
    /// Mount span D(θ), m.
    pub span_m: f64,
    /// Chamber length z (0 = piston on its end stop), m.
    pub piston_m: f64,
    /// How much the mechanism would stretch the PAM with the piston on its stop, m (not
    /// modelled beyond this report).
    pub pam_stretch_m: f64,
    /// Lever arm r(θ), m.
    pub lever_arm_m: f64,
    /// Chamber volume with dead volume and tube, m³.
    pub chamber_volume_m3: f64,
}

impl Joint {
    /// From the parameters; `reference_pam_length_m` is L_m(3.32 bar).
    pub fn new(params: &Params, reference_pam_length_m: f64) -> Joint {
        let j = &params.joint;
        let mut joint = Joint {
            a: j.thigh_mount_m,
            b: j.shank_mount_m,
            psi0: j.included_angle_at_extension_rad,
            stroke_m: params.cylinder.stroke_m,
            piston_area_m2: params.piston_area_m2(),
            min_volume_m3: params.cylinder_min_volume_m3(),
            reference_m: 0.0,
        };
        joint.reference_m = joint.span_m(j.end_stop_angle_rad) - reference_pam_length_m;
        joint
    }

    /// Mount span D(θ), m.
    #[inline]
    pub fn span_m(&self, knee_rad: f64) -> f64 {
        let (a, b) = (self.a, self.b);
        (a * a + b * b - 2.0 * a * b * (self.psi0 - knee_rad).cos()).sqrt()
    }

    /// Lever arm r(θ), m.
    #[inline]
    pub fn lever_arm_m(&self, knee_rad: f64) -> f64 {
        self.a * self.b * (self.psi0 - knee_rad).sin() / self.span_m(knee_rad)
    }

    /// Chamber length before clamping (negative: the PAM would be stretched), m.
    #[inline]
    pub fn raw_piston_m(&self, knee_rad: f64, pam_length_m: f64) -> f64 {
        self.span_m(knee_rad) - pam_length_m - self.reference_m
    }

    /// The cylinder at a knee angle with the PAM at `pam_length_m`; the span and lever arm
    /// of `previous` are reused when the knee has not moved.
    #[inline]
    pub fn at(
        &self,
        knee_rad: f64,
        pam_length_m: f64,
        previous: Option<&JointPoint>,
    ) -> JointPoint {
        let (span, lever_arm) = match previous {
            Some(p) if p.knee_rad == knee_rad => (p.span_m, p.lever_arm_m),
            _ => {
                let (s, c) = (self.psi0 - knee_rad).sin_cos();
                let (a, b) = (self.a, self.b);
                let span = (a * a + b * b - 2.0 * a * b * c).sqrt();
                (span, a * b * s / span)
            }
        };
        let raw = span - pam_length_m - self.reference_m;
        let piston = raw.clamp(0.0, self.stroke_m);
        JointPoint {
            knee_rad,
            span_m: span,
            piston_m: piston,
            pam_stretch_m: (-raw).max(0.0),
            lever_arm_m: lever_arm,
            chamber_volume_m3: self.piston_area_m2 * piston + self.min_volume_m3,
        }
    }

    /// Cylinder force F = p_gauge A_c, N (positive pushes, extending the knee).
    #[inline]
    pub fn force_n(&self, gauge_pa: f64) -> f64 {
        gauge_pa * self.piston_area_m2
    }

    /// Largest lever arm over a knee range, m (sampled every 0.1°).
    pub fn max_lever_arm_m(&self, from_rad: f64, to_rad: f64) -> f64 {
        let n = ((to_rad - from_rad).to_degrees() * 10.0).ceil().max(1.0) as usize;
        (0..=n)
            .map(|i| self.lever_arm_m(from_rad + (to_rad - from_rad) * i as f64 / n as f64))
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pam::Pam;
    use kneexo_protocol::units::pa_from_bar_gauge;

    #[test]
    fn piston_on_its_stop_at_107_deg_with_the_pam_at_3_32_bar() {
        let p = Params::default();
        let pam = Pam::new(&p.pam, p.pam_tube_volume_m3());
        let l_ref = pam.length_m(pa_from_bar_gauge(3.32));
        let joint = Joint::new(&p, l_ref);
        assert!(joint.raw_piston_m(107f64.to_radians(), l_ref).abs() < 1e-12);
        let at_120 = joint.at(120f64.to_radians(), l_ref, None);
        assert_eq!(joint.at(120f64.to_radians(), l_ref, Some(&at_120)), at_120);
        assert_eq!(at_120.piston_m, 0.0);
        assert!(at_120.pam_stretch_m > 0.0);
        assert_eq!(at_120.chamber_volume_m3, p.cylinder_min_volume_m3());
    }

    #[test]
    fn lever_arm_is_the_triangle_height() {
        let p = Params::default();
        let joint = Joint::new(&p, 0.08);
        let theta = 0.7;
        let (a, b) = (p.joint.thigh_mount_m, p.joint.shank_mount_m);
        let area2 = a * b * (p.joint.included_angle_at_extension_rad - theta).sin();
        assert!((joint.lever_arm_m(theta) - area2 / joint.span_m(theta)).abs() < 1e-15);
        assert!(joint.max_lever_arm_m(0.0, 2.0) <= a.min(b) + 1e-12);
    }
}

//! The sliding-mode inner laws of chapters 4, 5 and 7, on one axis.
//!
//! `e = angle - reference`, `s = a e + e_dot`, `e_dot` the body rate (eq 4.29) or the rate error
//! (a documented variant, chosen by the controller). `J` and `l` are the nominal model's; for yaw
//! `l = 1` (`u4` acts directly, eq 2.22).

use control_core::{sat, sgn};
use rig_contract::scenario::{
    ApproxGains, Ch7Gains, MixedGains, SatGains, SatRobustGains, SignExactGains, SignRobustGains,
};

use super::{AxisInput, AxisModel, AxisStep};

/// One sliding-mode law with its gains. Stateless: the output depends on this sample only.
#[derive(Debug, Clone, PartialEq)]
pub enum Smc {
    /// Eq 4.24: `u = -k sgn(s) - (J/l) a e_dot`.
    SignExact { a: f64, k: f64, j_over_l: f64 },
    /// Eq 4.40: `u = -(k1 + k2 |e_dot|) sgn(s)`.
    SignRobust { a: f64, k1: f64, k2: f64 },
    /// Eq 5.6: `u = -k sat(s/eps) - (J/l) a e_dot`.
    Sat { a: f64, k: f64, eps: f64, j_over_l: f64 },
    /// Eq 5.11: `u = -(k1 + k2 |e_dot|) sat(s/eps)`.
    SatRobust { a: f64, k1: f64, k2: f64, eps: f64 },
    /// Eq 5.2: `u = -k s / (|s| + eps2)`.
    Approx { a: f64, k: f64, eps2: f64 },
    /// Eq 5.17: `u = -k1a sat(s/eps) - (k1b + k2 |e_dot|) sgn(s)`.
    Mixed { a: f64, k1a: f64, k1b: f64, k2: f64, eps: f64 },
    /// Eq 7.2: `u = -k1 sat(s/eps) - k2 e_dot`.
    Ch7 { a: f64, k1: f64, k2: f64, eps: f64 },
}

impl Smc {
    pub fn sign_exact(g: &SignExactGains, m: AxisModel) -> Self {
        Self::SignExact { a: g.a, k: g.k, j_over_l: m.inertia_kg_m2 / m.arm_m }
    }
    pub fn sign_robust(g: &SignRobustGains) -> Self {
        Self::SignRobust { a: g.a, k1: g.k1, k2: g.k2 }
    }
    pub fn sat(g: &SatGains, m: AxisModel) -> Self {
        Self::Sat { a: g.a, k: g.k, eps: g.eps, j_over_l: m.inertia_kg_m2 / m.arm_m }
    }
    pub fn sat_robust(g: &SatRobustGains) -> Self {
        Self::SatRobust { a: g.a, k1: g.k1, k2: g.k2, eps: g.eps }
    }
    pub fn approx(g: &ApproxGains) -> Self {
        Self::Approx { a: g.a, k: g.k, eps2: g.eps2 }
    }
    pub fn mixed(g: &MixedGains) -> Self {
        Self::Mixed { a: g.a, k1a: g.k1a, k1b: g.k1b, k2: g.k2, eps: g.eps }
    }
    pub fn ch7(g: &Ch7Gains) -> Self {
        Self::Ch7 { a: g.a, k1: g.k1, k2: g.k2, eps: g.eps }
    }

    /// The surface slope `a`.
    pub fn slope(&self) -> f64 {
        match *self {
            Self::SignExact { a, .. }
            | Self::SignRobust { a, .. }
            | Self::Sat { a, .. }
            | Self::SatRobust { a, .. }
            | Self::Approx { a, .. }
            | Self::Mixed { a, .. }
            | Self::Ch7 { a, .. } => a,
        }
    }

    /// One sample; `e_dot` is the error rate the controller chose.
    pub fn update(&self, x: &AxisInput, e_dot: f64) -> AxisStep {
        let e = x.angle_rad - x.angle_ref_rad;
        let s = self.slope() * e + e_dot;
        let u = match *self {
            Self::SignExact { a, k, j_over_l } => -k * sgn(s) - j_over_l * a * e_dot,
            Self::SignRobust { k1, k2, .. } => -(k1 + k2 * e_dot.abs()) * sgn(s),
            Self::Sat { a, k, eps, j_over_l } => -k * sat(s / eps) - j_over_l * a * e_dot,
            Self::SatRobust { k1, k2, eps, .. } => -(k1 + k2 * e_dot.abs()) * sat(s / eps),
            Self::Approx { k, eps2, .. } => -k * s / (s.abs() + eps2),
            Self::Mixed { k1a, k1b, k2, eps, .. } => -k1a * sat(s / eps) - (k1b + k2 * e_dot.abs()) * sgn(s),
            Self::Ch7 { k1, k2, eps, .. } => -k1 * sat(s / eps) - k2 * e_dot,
        };
        AxisStep { e, e_dot, s, u }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODEL: AxisModel = AxisModel { inertia_kg_m2: 0.05, arm_m: 0.25 };

    fn all() -> Vec<Smc> {
        vec![
            Smc::sign_exact(&SignExactGains { a: 2.0, k: 2.0 }, MODEL),
            Smc::sign_robust(&SignRobustGains { a: 1.0, k1: 0.7, k2: 0.4 }),
            Smc::sat(&SatGains { a: 2.0, k: 2.0, eps: 0.1 }, MODEL),
            Smc::sat_robust(&SatRobustGains { a: 2.0, k1: 2.0, k2: 0.8, eps: 0.1 }),
            Smc::approx(&ApproxGains { a: 2.0, k: 2.0, eps2: 0.01 }),
            Smc::mixed(&MixedGains { a: 2.0, k1a: 2.0, k1b: 0.6, k2: 0.8, eps: 0.1 }),
            Smc::ch7(&Ch7Gains { a: 6.0, k1: 10.0, k2: 2.4, eps: 0.1 }),
        ]
    }

    #[test]
    fn all_zero_case() {
        for law in all() {
            assert_eq!(law.update(&AxisInput::default(), 0.0), AxisStep::default(), "{law:?}");
        }
    }

    #[test]
    fn every_law_pushes_back_against_the_error() {
        // GIVEN the angle above its reference and at rest, WHEN each law acts, THEN u < 0 and s > 0.
        for law in all() {
            let x = AxisInput { angle_rad: 0.3, ..Default::default() };
            let step = law.update(&x, 0.0);
            assert!(step.u < 0.0 && step.s > 0.0 && step.e == 0.3, "{law:?}: {step:?}");
        }
    }

    #[test]
    fn boundary_layer_is_linear_inside_and_saturates_outside() {
        let law = Smc::sat_robust(&SatRobustGains { a: 2.0, k1: 2.0, k2: 0.0, eps: 0.1 });
        let inside = law.update(&AxisInput { angle_rad: 0.01, ..Default::default() }, 0.0);
        assert!((inside.u - (-2.0 * 0.02 / 0.1)).abs() < 1e-12);
        let outside = law.update(&AxisInput { angle_rad: 1.0, ..Default::default() }, 0.0);
        assert_eq!(outside.u, -2.0);
    }

    #[test]
    fn exhaustive_sign_grid() {
        // Every combination of error and rate signs: the switching term always opposes s.
        for law in all() {
            for e in [-0.2, 0.0, 0.2] {
                for r in [-1.0, 0.0, 1.0] {
                    let step = law.update(&AxisInput { angle_rad: e, rate_rad_s: r, ..Default::default() }, r);
                    if let Smc::SignRobust { .. } | Smc::SatRobust { .. } | Smc::Approx { .. } | Smc::Mixed { .. } = law
                    {
                        assert!(step.u * step.s <= 0.0, "{law:?} e={e} r={r}: {step:?}");
                    }
                }
            }
        }
    }
}

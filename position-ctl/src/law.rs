//! Outer laws on one axis (x shown; y and altitude alike), chapters 6-7 and PID.
//!
//! `e = reference - position`, `e_dot = reference rate - velocity`, `T = m0 g`. The output `w` is
//! dimensionless: an angle reference for x and y, a fractional collective for altitude.

use control_core::pid::sign;
use control_core::{Pid, sat, sgn};
use rig_contract::scenario::{
    AgileGains, CsmcGains, CsmcIntegralGains, CsmcSwitchingGains, DerivativeOn, ErrorSign, PidGains,
};

/// The nominal model one axis needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    pub mass_kg: f64,
    /// `m0 g`, N.
    pub thrust_n: f64,
    /// Drag on this axis, N s/m.
    pub drag_n_s_m: f64,
}

/// One sample of an outer law.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OuterStep {
    pub e: f64,
    pub e_dot: f64,
    pub s: f64,
    pub w: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum OuterLaw {
    /// PID on `e` (or `-e`, per its error sign).
    Pid { pid: Pid, sign: f64 },
    /// Eq 6.3: `w = k3 s + (m/T) a2 e_dot + (m/T) L sgn(s) + (K/T) x_dot`.
    CsmcSwitching { a2: f64, k3: f64, l: f64 },
    /// Eqs 6.10/7.3 as the notes read them: `w = k3 s + (k4/T) e_dot + (K/T) x_dot`, optionally
    /// plus 6.3's robust term in boundary-layer form `(m0/T) L sat(s/eps)`.
    Csmc { a2: f64, k3: f64, k4: f64, robust: Option<(f64, f64)> },
    /// Eq 7.4: `s = (1/(|e| + a2) + a3) e + e_dot`,
    /// `w = (1/(|s| + k3) + k4) s + (m0/T)(a2/(|e| + a2)^2 + a3) e_dot + (K/T) x_dot`.
    Agile { a2: f64, a3: f64, k3: f64, k4: f64 },
    /// Eq 7.3 plus integral action on `e` (forward Euler, clamped): no sag under mass error.
    CsmcIntegral { a2: f64, k3: f64, k4: f64, ki: f64, limit: f64, integral: f64 },
}

impl OuterLaw {
    pub fn pid(g: &PidGains) -> Self {
        Self::Pid { pid: Pid::new(g), sign: sign(g.error_sign, ErrorSign::ReferenceMinusMeasured) }
    }
    pub fn csmc_switching(g: &CsmcSwitchingGains) -> Self {
        Self::CsmcSwitching { a2: g.a2, k3: g.k3, l: g.disturbance_bound }
    }
    pub fn csmc(g: &CsmcGains) -> Self {
        Self::Csmc { a2: g.a2, k3: g.k3, k4: g.k4, robust: g.robust.as_ref().map(|r| (r.disturbance_bound, r.eps)) }
    }
    pub fn agile(g: &AgileGains) -> Self {
        Self::Agile { a2: g.a2, a3: g.a3, k3: g.k3, k4: g.k4 }
    }
    pub fn csmc_integral(g: &CsmcIntegralGains) -> Self {
        Self::CsmcIntegral { a2: g.a2, k3: g.k3, k4: g.k4, ki: g.ki, limit: g.integral_limit, integral: 0.0 }
    }

    /// One sample: `e`, `e_dot`, the velocity `x_dot`, the model, the sample time.
    pub fn update(&mut self, e: f64, e_dot: f64, x_dot: f64, m: &AxisModel, dt_s: f64) -> OuterStep {
        let drag = m.drag_n_s_m / m.thrust_n * x_dot;
        let m_over_t = m.mass_kg / m.thrust_n;
        let (s, w) = match self {
            Self::Pid { pid, sign } => {
                let rate = if pid.derivative_on() == DerivativeOn::Measurement { -x_dot } else { e_dot };
                (0.0, pid.output(*sign * e, *sign * rate, dt_s))
            }
            Self::CsmcSwitching { a2, k3, l } => {
                let s = *a2 * e + e_dot;
                (s, *k3 * s + m_over_t * *a2 * e_dot + m_over_t * *l * sgn(s) + drag)
            }
            Self::Csmc { a2, k3, k4, robust } => {
                let s = *a2 * e + e_dot;
                let r = robust.map_or(0.0, |(l, eps)| m_over_t * l * sat(s / eps));
                (s, *k3 * s + *k4 / m.thrust_n * e_dot + drag + r)
            }
            Self::Agile { a2, a3, k3, k4 } => {
                let d = e.abs() + *a2;
                let s = (1.0 / d + *a3) * e + e_dot;
                (s, (1.0 / (s.abs() + *k3) + *k4) * s + m_over_t * (*a2 / (d * d) + *a3) * e_dot + drag)
            }
            Self::CsmcIntegral { a2, k3, k4, ki, limit, integral } => {
                let s = *a2 * e + e_dot;
                let w = *k3 * s + *k4 / m.thrust_n * e_dot + drag + *ki * *integral;
                *integral += e * dt_s;
                if *ki > 0.0 {
                    *integral = integral.clamp(-*limit / *ki, *limit / *ki);
                }
                (s, w)
            }
        };
        OuterStep { e, e_dot, s, w }
    }

    pub fn set_saturation(&mut self, direction: i8) {
        if let Self::Pid { pid, .. } = self {
            pid.set_saturation(direction);
        }
    }

    pub fn reset(&mut self) {
        match self {
            Self::Pid { pid, .. } => pid.reset(),
            Self::CsmcIntegral { integral, .. } => *integral = 0.0,
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.01;
    const M: AxisModel = AxisModel { mass_kg: 1.0, thrust_n: 9.81, drag_n_s_m: 0.01 };

    fn laws() -> Vec<OuterLaw> {
        vec![
            OuterLaw::pid(&PidGains {
                kp: 0.2,
                ki: 0.05,
                kd: 0.1,
                error_sign: ErrorSign::ReferenceMinusMeasured,
                anti_windup: false,
                integral_limit: None,
                derivative_on: DerivativeOn::Error,
            }),
            OuterLaw::csmc_switching(&CsmcSwitchingGains { a2: 1.5, k3: 0.6, disturbance_bound: 0.5 }),
            OuterLaw::csmc(&CsmcGains { a2: 1.5, k3: 0.6, k4: 2.25, robust: None }),
            OuterLaw::agile(&AgileGains { a2: 0.2, a3: 1.0, k3: 8.0, k4: 0.1 }),
            OuterLaw::csmc_integral(&CsmcIntegralGains { a2: 1.5, k3: 0.6, k4: 2.25, ki: 0.1, integral_limit: 0.2 }),
        ]
    }

    #[test]
    fn all_zero_case() {
        for mut law in laws() {
            assert_eq!(law.update(0.0, 0.0, 0.0, &M, DT), OuterStep::default(), "{law:?}");
        }
    }

    #[test]
    fn positive_error_asks_to_move_forward() {
        for mut law in laws() {
            let step = law.update(0.5, 0.0, 0.0, &M, DT);
            assert!(step.w > 0.0, "{law:?}: {step:?}");
        }
    }

    #[test]
    fn csmc_value() {
        // w = k3 (a2 e + e_dot) + k4/T e_dot + K/T x_dot
        let mut law = OuterLaw::csmc(&CsmcGains { a2: 1.5, k3: 0.6, k4: 2.25, robust: None });
        let step = law.update(0.5, -0.2, 0.2, &M, DT);
        let expected = 0.6 * (0.75 - 0.2) + 2.25 / 9.81 * -0.2 + 0.01 / 9.81 * 0.2;
        assert!((step.w - expected).abs() < 1e-15);
    }

    #[test]
    fn agile_surface_is_the_exact_derivative() {
        // d/dt [e / (|e| + a2)] = a2 e_dot / (|e| + a2)^2: check by finite difference along e(t) = 0.3 - 0.1 t.
        let (a2, a3) = (0.2, 1.0);
        let f = |e: f64| e / (e.abs() + a2) + a3 * e;
        let (e, e_dot, h) = (0.3, -0.1, 1e-6);
        let numeric = (f(e + e_dot * h) - f(e - e_dot * h)) / (2.0 * h);
        let analytic = (a2 / (e.abs() + a2).powi(2) + a3) * e_dot;
        assert!((numeric - analytic).abs() < 1e-8);
    }

    #[test]
    fn integral_removes_the_offset() {
        // A constant error keeps growing the integral term until its clamp.
        let mut law =
            OuterLaw::csmc_integral(&CsmcIntegralGains { a2: 1.5, k3: 0.0, k4: 0.0, ki: 0.1, integral_limit: 0.2 });
        let first = law.update(0.1, 0.0, 0.0, &M, DT).w;
        let mut last = first;
        for _ in 0..100_000 {
            last = law.update(0.1, 0.0, 0.0, &M, DT).w;
        }
        assert!(first == 0.0 && (last - 0.2).abs() < 1e-12, "{first} {last}");
    }
}

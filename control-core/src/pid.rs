//! PID, eq 7.1: `u = kp e + ki int(e) + kd e_dot` (Tables 3.1-3.6, 7.3).
//!
//! The integral is forward Euler at the loop rate: the output of sample k uses the integral of
//! the errors up to sample k - 1. Each loop forms `e` and `e_dot` from its own error (the inner
//! loop's `angle - reference`, the outer loop's `reference - position`) and turns it into the
//! gains' convention with [`sign`]; what the derivative acts on is the loop's choice too
//! ([`Pid::derivative_on`]).

use rig_contract::scenario::{DerivativeOn, ErrorSign, PidGains};

/// `+1` when the gains are written for the error the loop computes, `-1` when for its negation:
/// the factor that turns the loop's error into the gains' convention.
pub fn sign(gains: ErrorSign, loop_error: ErrorSign) -> f64 {
    if gains == loop_error { 1.0 } else { -1.0 }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    // Gains
    kp: f64,
    ki: f64,
    kd: f64,
    derivative_on: DerivativeOn,
    // Limits
    anti_windup: bool,
    integral_limit: Option<f64>,
    // State
    integral: f64,
    saturation: i8,
}

impl Pid {
    /// The law of `g`; its `error_sign` is the caller's to apply ([`sign`]).
    pub fn new(g: &PidGains) -> Self {
        Self {
            kp: g.kp,
            ki: g.ki,
            kd: g.kd,
            derivative_on: g.derivative_on,
            anti_windup: g.anti_windup,
            integral_limit: g.integral_limit,
            integral: 0.0,
            saturation: 0,
        }
    }

    /// The law on an error already in the gains' sign convention.
    pub fn output(&mut self, e: f64, e_dot: f64, dt_s: f64) -> f64 {
        let u = self.kp * e + self.ki * self.integral + self.kd * e_dot;
        // Anti-windup: do not integrate further into a limit the output is already held at.
        let pushes = (self.ki * e).signum() as i8;
        if !(self.anti_windup && self.saturation != 0 && pushes == self.saturation) {
            self.integral += e * dt_s;
        }
        if let (Some(limit), true) = (self.integral_limit, self.ki != 0.0) {
            let bound = limit / self.ki.abs();
            self.integral = self.integral.clamp(-bound, bound);
        }
        u
    }

    /// Feeds back how the output was limited downstream: `+1` clamped from above, `-1` from
    /// below, `0` not at all (anti-windup).
    pub fn set_saturation(&mut self, direction: i8) {
        self.saturation = direction;
    }

    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.saturation = 0;
    }

    /// What the derivative acts on.
    pub fn derivative_on(&self) -> DerivativeOn {
        self.derivative_on
    }

    /// The integral of the error so far.
    pub fn integral(&self) -> f64 {
        self.integral
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn gains(kp: f64, ki: f64, kd: f64) -> PidGains {
        PidGains {
            kp,
            ki,
            kd,
            error_sign: ErrorSign::MeasuredMinusReference,
            anti_windup: false,
            integral_limit: None,
            derivative_on: DerivativeOn::Error,
        }
    }

    #[test]
    fn all_zero_case() {
        let mut p = Pid::new(&gains(2.0, 0.5, 1.0));
        assert_eq!(p.output(0.0, 0.0, DT), 0.0);
        assert_eq!(p.integral(), 0.0);
    }

    #[test]
    fn sign_turns_the_loop_error_into_the_gains_convention() {
        use ErrorSign::*;
        assert_eq!(sign(MeasuredMinusReference, MeasuredMinusReference), 1.0);
        assert_eq!(sign(ReferenceMinusMeasured, ReferenceMinusMeasured), 1.0);
        assert_eq!(sign(ReferenceMinusMeasured, MeasuredMinusReference), -1.0);
        assert_eq!(sign(MeasuredMinusReference, ReferenceMinusMeasured), -1.0);
    }

    #[test]
    fn forward_euler_integral() {
        // GIVEN ki only and a constant error of 1
        let mut p = Pid::new(&gains(0.0, 1.0, 0.0));
        // THEN sample k outputs k * DT
        for k in 0..5 {
            assert!((p.output(1.0, 0.0, DT) - k as f64 * DT).abs() < 1e-15);
        }
    }

    #[test]
    fn anti_windup_stops_integrating_into_the_limit() {
        let mut g = gains(0.0, 1.0, 0.0);
        g.anti_windup = true;
        let mut p = Pid::new(&g);
        p.set_saturation(1);
        for _ in 0..100 {
            p.output(1.0, 0.0, DT);
        }
        assert_eq!(p.integral(), 0.0);
        // An error that pulls out of the limit still integrates.
        p.output(-1.0, 0.0, DT);
        assert!(p.integral() < 0.0);
    }

    #[test]
    fn integral_limit_clamps_the_term() {
        let mut g = gains(0.0, 2.0, 0.0);
        g.integral_limit = Some(0.1);
        let mut p = Pid::new(&g);
        for _ in 0..1000 {
            p.output(1.0, 0.0, DT);
        }
        assert!((p.output(1.0, 0.0, DT) - 0.1).abs() < 1e-12);
    }
}

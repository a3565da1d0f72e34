//! The PID on an attitude axis (eq 7.1, Tables 3.1-3.6, 7.3), on the inner error
//! `e = angle - reference`.
//!
//! The derivative acts on the error (`rate - reference rate`), never on the measurement alone:
//! with derivative on the measurement the Table 7.3 cascade is unstable even linearised (notes).
//! The law itself (integral, anti-windup, limits) is [`control_core::Pid`], shared with the outer
//! loop.

use control_core::Pid;
use control_core::pid::sign;
use rig_contract::scenario::{DerivativeOn, ErrorSign, PidGains};

use super::{AxisInput, AxisStep};

/// A PID and the factor that turns the inner error into its gains' sign convention.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisPid {
    pid: Pid,
    sign: f64,
}

impl AxisPid {
    pub fn new(g: &PidGains) -> Self {
        Self { pid: Pid::new(g), sign: sign(g.error_sign, ErrorSign::MeasuredMinusReference) }
    }

    /// One sample on an attitude axis.
    pub fn update(&mut self, x: &AxisInput, dt_s: f64) -> AxisStep {
        let e = x.angle_rad - x.angle_ref_rad;
        let e_dot = match self.pid.derivative_on() {
            DerivativeOn::Error => x.rate_rad_s - x.rate_ref_rad_s,
            DerivativeOn::Measurement => x.rate_rad_s,
        };
        let u = self.pid.output(self.sign * e, self.sign * e_dot, dt_s);
        AxisStep { e, e_dot, s: 0.0, u }
    }

    /// Feeds back how the output was limited downstream (anti-windup; see [`Pid::set_saturation`]).
    pub fn set_saturation(&mut self, direction: i8) {
        self.pid.set_saturation(direction);
    }

    pub fn reset(&mut self) {
        self.pid.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn gains(kp: f64, ki: f64, kd: f64, sign: ErrorSign) -> PidGains {
        PidGains {
            kp,
            ki,
            kd,
            error_sign: sign,
            anti_windup: false,
            integral_limit: None,
            derivative_on: DerivativeOn::Error,
        }
    }

    #[test]
    fn all_zero_case() {
        let mut p = AxisPid::new(&gains(2.0, 0.5, 1.0, ErrorSign::MeasuredMinusReference));
        assert_eq!(p.update(&AxisInput::default(), DT), AxisStep::default());
    }

    #[test]
    fn sign_conventions_agree() {
        // Table 7.3's negative gains on (angle - ref) equal positive gains on (ref - angle).
        let x = AxisInput { angle_rad: 0.1, rate_rad_s: -0.3, angle_ref_rad: 0.2, rate_ref_rad_s: 0.1 };
        let mut a = AxisPid::new(&gains(-2.0, -0.5, -1.0, ErrorSign::MeasuredMinusReference));
        let mut b = AxisPid::new(&gains(2.0, 0.5, 1.0, ErrorSign::ReferenceMinusMeasured));
        for _ in 0..10 {
            assert_eq!(a.update(&x, DT).u, b.update(&x, DT).u);
        }
    }

    #[test]
    fn forward_euler_integral() {
        // GIVEN ki only and a constant angle error of 1
        let mut p = AxisPid::new(&gains(0.0, 1.0, 0.0, ErrorSign::MeasuredMinusReference));
        let x = AxisInput { angle_rad: 1.0, ..Default::default() };
        // THEN sample k outputs k * DT
        for k in 0..5 {
            assert!((p.update(&x, DT).u - k as f64 * DT).abs() < 1e-15);
        }
    }
}

//! PID, eq 7.1: `u = kp e + ki int(e) + kd e_dot` (Tables 3.1-3.6, 7.3).
//!
//! The derivative acts on the error (`rate - reference rate`), never on the measurement alone:
//! with derivative on the measurement the Table 7.3 cascade is unstable even linearised (notes).
//! The integral is forward Euler at the loop rate: the output of sample k uses the integral of
//! the errors up to sample k - 1.

use rig_contract::scenario::{DerivativeOn, ErrorSign, PidGains};

use super::{AxisInput, AxisStep};

#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    // Gains
    kp: f64,
    ki: f64,
    kd: f64,
    sign: f64,
    derivative_on: DerivativeOn,
    // Limits
    anti_windup: bool,
    integral_limit: Option<f64>,
    // State
    integral: f64,
    saturation: i8,
}

impl Pid {
    pub fn new(g: &PidGains) -> Self {
        Self {
            kp: g.kp,
            ki: g.ki,
            kd: g.kd,
            sign: match g.error_sign {
                ErrorSign::MeasuredMinusReference => 1.0,
                ErrorSign::ReferenceMinusMeasured => -1.0,
            },
            derivative_on: g.derivative_on,
            anti_windup: g.anti_windup,
            integral_limit: g.integral_limit,
            integral: 0.0,
            saturation: 0,
        }
    }

    /// One sample on an attitude axis.
    pub fn update(&mut self, x: &AxisInput, dt_s: f64) -> AxisStep {
        let e = x.angle_rad - x.angle_ref_rad;
        let e_dot = match self.derivative_on {
            DerivativeOn::Error => x.rate_rad_s - x.rate_ref_rad_s,
            DerivativeOn::Measurement => x.rate_rad_s,
        };
        let u = self.output(self.sign * e, self.sign * e_dot, dt_s);
        AxisStep { e, e_dot, s: 0.0, u }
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
        let mut p = Pid::new(&gains(2.0, 0.5, 1.0, ErrorSign::MeasuredMinusReference));
        assert_eq!(p.update(&AxisInput::default(), DT), AxisStep::default());
    }

    #[test]
    fn sign_conventions_agree() {
        // Table 7.3's negative gains on (angle - ref) equal positive gains on (ref - angle).
        let x = AxisInput { angle_rad: 0.1, rate_rad_s: -0.3, angle_ref_rad: 0.2, rate_ref_rad_s: 0.1 };
        let mut a = Pid::new(&gains(-2.0, -0.5, -1.0, ErrorSign::MeasuredMinusReference));
        let mut b = Pid::new(&gains(2.0, 0.5, 1.0, ErrorSign::ReferenceMinusMeasured));
        for _ in 0..10 {
            assert_eq!(a.update(&x, DT).u, b.update(&x, DT).u);
        }
    }

    #[test]
    fn forward_euler_integral() {
        // GIVEN ki only and a constant error of 1
        let mut p = Pid::new(&gains(0.0, 1.0, 0.0, ErrorSign::MeasuredMinusReference));
        let x = AxisInput { angle_rad: 1.0, ..Default::default() };
        // THEN sample k outputs k * DT
        for k in 0..5 {
            assert!((p.update(&x, DT).u - k as f64 * DT).abs() < 1e-15);
        }
    }

    #[test]
    fn anti_windup_stops_integrating_into_the_limit() {
        let mut g = gains(0.0, 1.0, 0.0, ErrorSign::MeasuredMinusReference);
        g.anti_windup = true;
        let mut p = Pid::new(&g);
        let x = AxisInput { angle_rad: 1.0, ..Default::default() };
        p.set_saturation(1);
        for _ in 0..100 {
            p.update(&x, DT);
        }
        assert_eq!(p.integral(), 0.0);
        // An error that pulls out of the limit still integrates.
        let back = AxisInput { angle_rad: -1.0, ..Default::default() };
        p.update(&back, DT);
        assert!(p.integral() < 0.0);
    }

    #[test]
    fn integral_limit_clamps_the_term() {
        let mut g = gains(0.0, 2.0, 0.0, ErrorSign::MeasuredMinusReference);
        g.integral_limit = Some(0.1);
        let mut p = Pid::new(&g);
        let x = AxisInput { angle_rad: 1.0, ..Default::default() };
        for _ in 0..1000 {
            p.update(&x, DT);
        }
        assert!((p.update(&x, DT).u - 0.1).abs() < 1e-12);
    }
}

//! The reduced models the thesis states its chapter 4 and 5 results on.

use nalgebra::SVector;

use crate::rk4::rk4;

/// The single-axis design model, eqs 4.20-4.21: `q_dot = l u / J + d`, `theta_dot = q`.
#[derive(Debug, Clone, PartialEq)]
pub struct SingleAxis {
    pub inertia_kg_m2: f64,
    pub arm_m: f64,
    /// `[angle (rad), rate (rad/s)]`.
    pub x: SVector<f64, 2>,
}

impl SingleAxis {
    /// Advances by `h_s` with input `u` and disturbance `d` held.
    pub fn step(&mut self, u: f64, d: f64, h_s: f64) {
        let b = self.arm_m / self.inertia_kg_m2;
        self.x = rk4(&self.x, h_s, |x| SVector::<f64, 2>::new(x[1], b * u + d));
    }
}

/// The chapter 4.2 example plant, eq 4.1: `x_dot = a1 x + a2 x^2 + u + d`.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    pub a1: f64,
    pub a2: f64,
    pub x: f64,
}

impl Example {
    /// Advances by `h_s` with input `u` and disturbance `d` held.
    pub fn step(&mut self, u: f64, d: f64, h_s: f64) {
        let (a1, a2) = (self.a1, self.a2);
        let x = SVector::<f64, 1>::new(self.x);
        self.x = rk4(&x, h_s, |x| SVector::<f64, 1>::new(a1 * x[0] + a2 * x[0] * x[0] + u + d))[0];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_axis_constant_acceleration() {
        // theta'' = l u / J + d is constant: theta = a t^2 / 2 exactly (RK4 is exact on polynomials of degree <= 4).
        let mut m = SingleAxis { inertia_kg_m2: 0.05, arm_m: 0.25, x: SVector::zeros() };
        for _ in 0..1000 {
            m.step(0.1, 1.0, 1e-3);
        }
        let acc = 0.25 * 0.1 / 0.05 + 1.0;
        assert!((m.x[0] - 0.5 * acc).abs() < 1e-12 && (m.x[1] - acc).abs() < 1e-12);
    }

    #[test]
    fn example_plant_logistic_growth() {
        // x' = x + x^2 from x0 = 0.1: x(t) = x0 e^t / (1 + x0 (1 - e^t)).
        let mut m = Example { a1: 1.0, a2: 1.0, x: 0.1 };
        for _ in 0..1000 {
            m.step(0.0, 0.0, 1e-3);
        }
        let e = 1.0f64.exp();
        let exact = 0.1 * e / (1.0 + 0.1 * (1.0 - e));
        assert!((m.x - exact).abs() < 1e-9, "{} vs {exact}", m.x);
    }
}

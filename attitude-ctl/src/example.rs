//! Laws of the chapter 4.2 example plant `x_dot = a1 x + a2 x^2 + u + d`.
//!
//! Sign SMC, eq 4.10: `u = -k1 sgn(s) x^2 - k2 sgn(s) - a1 x`. On this first-order plant the
//! printed surface `s = a e + e_dot` would put `u` inside `e_dot` (an algebraic loop); the proof
//! (eq 4.15, `s_dot = a x_dot`) uses `sgn(s) = sgn(e)`, so the rig takes `s = e = x - x_ref`
//! (docs/decisions/0002). PID (Tables 4.1-4.2): `e_dot` by backward difference at the loop rate.

use rig_contract::msg::AxisInternals;
use rig_contract::scenario::AttitudeLawConfig;

use crate::law::{sgn, Pid};

#[derive(Debug, Clone, PartialEq)]
pub enum ExampleLaw {
    Sign { k1: f64, k2: f64, a1: f64 },
    Pid { pid: Pid, sign: f64, prev_e: Option<f64> },
}

impl ExampleLaw {
    pub fn new(cfg: &AttitudeLawConfig) -> Self {
        match cfg {
            AttitudeLawConfig::ExampleSign(g) => Self::Sign { k1: g.k1, k2: g.k2, a1: g.a1 },
            AttitudeLawConfig::ExamplePid(g) => Self::Pid {
                pid: Pid::new(g),
                sign: match g.error_sign {
                    rig_contract::scenario::ErrorSign::MeasuredMinusReference => 1.0,
                    rig_contract::scenario::ErrorSign::ReferenceMinusMeasured => -1.0,
                },
                prev_e: None,
            },
            other => panic!("`{}` is not an example-plant law; Scenario::validate rejects this", other.name()),
        }
    }

    /// One sample: `u` and the internals (`e = x - x_ref`).
    pub fn update(&mut self, x: f64, x_ref: f64, dt_s: f64) -> (f64, AxisInternals) {
        let e = x - x_ref;
        match self {
            Self::Sign { k1, k2, a1 } => {
                let s = e;
                let u = -*k1 * sgn(s) * x * x - *k2 * sgn(s) - *a1 * x;
                (u, AxisInternals { e, e_dot: 0.0, s, u, u_applied: u })
            }
            Self::Pid { pid, sign, prev_e } => {
                let e_dot = prev_e.map_or(0.0, |p| (e - p) / dt_s);
                *prev_e = Some(e);
                let u = pid.output(*sign * e, *sign * e_dot, dt_s);
                (u, AxisInternals { e, e_dot, s: 0.0, u, u_applied: u })
            }
        }
    }

    pub fn reset(&mut self) {
        if let Self::Pid { pid, prev_e, .. } = self {
            pid.reset();
            *prev_e = None;
        }
    }
}

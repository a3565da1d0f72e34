//! Laws of the chapter 4.2 example plant `x_dot = a1 x + a2 x^2 + u + d`.
//!
//! Sign SMC, eq 4.10: `u = -k1 sgn(s) x^2 - k2 sgn(s) - a1 x`. On this first-order plant the
//! printed surface `s = a e + e_dot` would put `u` inside `e_dot` (an algebraic loop); the proof
//! (eq 4.15, `s_dot = a x_dot`) uses `sgn(s) = sgn(e)`, so the rig takes `s = e = x - x_ref`
//! (docs/decisions/0002). PID (Tables 4.1-4.2): the same loop, `e_dot = x_dot = f(x) + u`, solved
//! for `u` with the nominal `f(x) = a1 x + a2 x^2` (a backward difference of `e` instead makes the
//! sampled loop unstable: with `kd = -2.5` each sample's change is -2.5 times the previous one).

use control_core::pid::sign;
use control_core::{Pid, sgn};
use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState};
use rig_contract::scenario::{AttitudeLawConfig, ErrorSign, PidGains};

use crate::plugin::{AttitudeLaw, LawOutput};

#[derive(Debug, Clone, PartialEq)]
pub enum ExampleLaw {
    Sign { k1: f64, k2: f64, a1: f64 },
    Pid { pid: Pid, sign: f64, kd: f64, a1: f64, a2: f64 },
}

impl ExampleLaw {
    pub fn new(cfg: &AttitudeLawConfig) -> Self {
        match cfg {
            AttitudeLawConfig::ExampleSign(g) => Self::Sign { k1: g.k1, k2: g.k2, a1: g.a1 },
            AttitudeLawConfig::ExamplePid(g) => Self::Pid {
                // The algebraic part (kd) is solved below; the Pid keeps kp, ki and the integral.
                pid: Pid::new(&PidGains {
                    kp: g.kp,
                    ki: g.ki,
                    kd: 0.0,
                    error_sign: ErrorSign::MeasuredMinusReference,
                    anti_windup: false,
                    integral_limit: None,
                    derivative_on: Default::default(),
                }),
                sign: sign(g.error_sign, ErrorSign::MeasuredMinusReference),
                kd: g.kd,
                a1: g.a1,
                a2: g.a2,
            },
            other => panic!("`{}` is not an example-plant law; Scenario::validate rejects this", other.name()),
        }
    }

    /// One sample: `u` and the internals (`e = x - x_ref`).
    pub fn step(&mut self, x: f64, x_ref: f64, dt_s: f64) -> (f64, AxisInternals) {
        let e = x - x_ref;
        match self {
            Self::Sign { k1, k2, a1 } => {
                let s = e;
                let u = -*k1 * sgn(s) * x * x - *k2 * sgn(s) - *a1 * x;
                (u, AxisInternals { e, e_dot: 0.0, s, u, u_applied: u })
            }
            Self::Pid { pid, sign, kd, a1, a2 } => {
                let f = *a1 * x + *a2 * x * x;
                let kp_ki = pid.output(*sign * e, 0.0, dt_s);
                let u = (kp_ki + *kd * *sign * f) / (1.0 - *kd * *sign);
                (u, AxisInternals { e, e_dot: f + u, s: 0.0, u, u_applied: u })
            }
        }
    }
}

/// The plant's one coordinate `x` is the state's `position_m[0]`, its reference the setpoint's
/// `euler_ref_rad[0]`; `u` and the internals go out in entry 0.
impl AttitudeLaw for ExampleLaw {
    fn update(&mut self, state: &PlantState, sp: &AttitudeSetpoint, dt_s: f64) -> LawOutput {
        let (u, internals) = self.step(state.position_m[0], sp.euler_ref_rad[0], dt_s);
        let mut out = LawOutput::default();
        out.torque_nm[0] = u;
        out.internals[0] = internals;
        out
    }

    fn reset(&mut self) {
        if let Self::Pid { pid, .. } = self {
            pid.reset();
        }
    }
}

//! The super-twisting algorithm (Levant), an attitude law that is not in the thesis, plugged into
//! the rig through `attitude_ctl::plugin` without editing the rig.
//!
//! Per axis, on the thesis's surface `s = a e + e_dot` (`e = angle - reference`, `e_dot` the body
//! rate, eq 4.29) and its design model `q_dot = (l/J) u + d`:
//!
//! ```text
//! u = (J/l) ( -a e_dot - k1 |s|^(1/2) sgn(s) + v ),    v_dot = -k2 sgn(s)
//! ```
//!
//! so that `s_dot = -k1 |s|^(1/2) sgn(s) + v + d`. The switching acts on `v_dot`, not on `u`: the
//! command is continuous (no chattering of the first-order sign law), and `v` converges to `-d`,
//! so a constant disturbance leaves no offset (unlike the boundary layer's `s_ss = d J eps / (l k1)`,
//! eq 5.15). Finite-time convergence needs `k2 > |d_dot|` and `k1` large enough (`k1 >= 1.5
//! sqrt(k2)` is the usual rule). The integral `v` stops growing while the rotors saturate in its
//! direction (anti-windup). Yaw uses the same law with `Jz` and an arm of 1 (u4 is a torque).
//!
//! Parameters (`[attitude.law.plugin.params]`): `a`, `k1`, `k2` for roll and pitch; `yaw_a`,
//! `yaw_k1`, `yaw_k2` (default: the roll and pitch values).

use attitude_ctl::plugin::{self, AttitudeLaw, LawContext, LawOutput};
use rig_contract::{AttitudeSetpoint, AxisInternals, PlantState};

/// The name scenarios use: `[attitude.law.plugin] name = "super_twisting"`.
pub const NAME: &str = "super_twisting";

/// Registers the law (call before `rig_cli::main`).
pub fn register() {
    plugin::register(NAME, build);
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    a: f64,
    k1: f64,
    k2: f64,
    /// `J / l` of the nominal model.
    gain: f64,
    v: f64,
    /// Rotor saturation seen on the last sample (`+1`: the demand was clipped from above).
    saturated: i8,
}

impl Axis {
    fn update(&mut self, e: f64, e_dot: f64, dt_s: f64) -> AxisInternals {
        let s = self.a * e + e_dot;
        let sgn = if s > 0.0 {
            1.0
        } else if s < 0.0 {
            -1.0
        } else {
            0.0
        };
        let u = self.gain * (-self.a * e_dot - self.k1 * s.abs().sqrt() * sgn + self.v);
        // Anti-windup: hold v when it would push further into the bound the rotors are at.
        let dv = -self.k2 * sgn * dt_s;
        if !(self.saturated > 0 && dv > 0.0 || self.saturated < 0 && dv < 0.0) {
            self.v += dv;
        }
        AxisInternals { e, e_dot, s, u, u_applied: u }
    }
}

/// The law on roll, pitch and yaw.
#[derive(Debug, Clone, PartialEq)]
pub struct SuperTwisting {
    axes: [Axis; 3],
}

impl AttitudeLaw for SuperTwisting {
    fn update(&mut self, x: &PlantState, sp: &AttitudeSetpoint, dt_s: f64) -> LawOutput {
        let mut out = LawOutput::default();
        for i in 0..3 {
            let e = x.euler_rad[i] - sp.euler_ref_rad[i];
            out.internals[i] = self.axes[i].update(e, x.body_rate_rad_s[i], dt_s);
            out.torque_nm[i] = out.internals[i].u;
        }
        out
    }

    fn saturation(&mut self, direction: [i8; 3]) {
        for (a, d) in self.axes.iter_mut().zip(direction) {
            a.saturated = d;
        }
    }

    fn reset(&mut self) {
        for a in &mut self.axes {
            a.v = 0.0;
            a.saturated = 0;
        }
    }
}

/// Builds the law from its parameters and the nominal model.
pub fn build(ctx: &LawContext) -> Result<Box<dyn AttitudeLaw>, String> {
    ctx.reject_unknown(&["a", "k1", "k2", "yaw_a", "yaw_k1", "yaw_k2"])?;
    let (a, k1, k2) = (ctx.param("a")?, ctx.param("k1")?, ctx.param("k2")?);
    let yaw = (ctx.param_or("yaw_a", Some(a))?, ctx.param_or("yaw_k1", Some(k1))?, ctx.param_or("yaw_k2", Some(k2))?);
    for (name, x) in [("a", a), ("k1", k1), ("k2", k2), ("yaw_a", yaw.0), ("yaw_k1", yaw.1), ("yaw_k2", yaw.2)] {
        if x <= 0.0 {
            return Err(format!("params.{name}: must be > 0 (got {x})"));
        }
    }
    let n = ctx.nominal;
    let axis = |(a, k1, k2): (f64, f64, f64), gain: f64| Axis { a, k1, k2, gain, v: 0.0, saturated: 0 };
    Ok(Box::new(SuperTwisting {
        axes: [
            axis((a, k1, k2), n.inertia_kg_m2[0] / n.arm_m),
            axis((a, k1, k2), n.inertia_kg_m2[1] / n.arm_m),
            axis(yaw, n.inertia_kg_m2[2]),
        ],
    }))
}

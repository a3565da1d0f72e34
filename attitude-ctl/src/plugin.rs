//! Attitude laws from other crates: the stable interface and the registry.
//!
//! A law is a pure function of the plant state, the attitude setpoint in effect, its own state and
//! the sample time: it returns the roll, pitch and yaw torque demands (`u2`, `u3`, `u4`, N m, the
//! thesis's `u`) and the internals of each axis (error, error rate, sliding surface or whatever the
//! law calls its switching variable, and `u`). The rig does the rest: the collective thrust (tilt
//! compensated), the mixer, rotor saturation, which it reports back through
//! [`AttitudeLaw::saturation`] for anti-windup. The rig's own laws fly through the same interface
//! ([`crate::law::AxisLaws`], [`crate::example::ExampleLaw`]); the registry is
//! [`control_core::registry`]'s, the one the position loop's plug-ins use too.
//!
//! A crate registers its law under a name before the rig starts, and a scenario chooses it:
//!
//! ```toml
//! [attitude.law.plugin]
//! name = "super_twisting"
//! params = { a = 6.0, k1 = 1.5, k2 = 1.1 }
//! ```
//!
//! ```
//! use attitude_ctl::plugin::{self, AttitudeLaw, LawContext, LawOutput};
//! use rig_contract::{AttitudeSetpoint, AxisInternals, PlantState};
//!
//! /// A proportional-derivative law, for the example.
//! struct Pd { kp: f64, kd: f64 }
//! impl AttitudeLaw for Pd {
//!     fn update(&mut self, x: &PlantState, sp: &AttitudeSetpoint, _dt_s: f64) -> LawOutput {
//!         let mut out = LawOutput::default();
//!         for i in 0..3 {
//!             let e = x.euler_rad[i] - sp.euler_ref_rad[i];
//!             let u = -self.kp * e - self.kd * x.body_rate_rad_s[i];
//!             out.torque_nm[i] = u;
//!             out.internals[i] = AxisInternals { e, e_dot: x.body_rate_rad_s[i], s: e, u, u_applied: u };
//!         }
//!         out
//!     }
//! }
//!
//! fn build(ctx: &LawContext) -> Result<Box<dyn AttitudeLaw>, String> {
//!     Ok(Box::new(Pd { kp: ctx.param("kp")?, kd: ctx.param("kd")? }))
//! }
//!
//! plugin::register("doc_pd", build);
//! assert!(plugin::registered().contains(&"doc_pd".to_string()));
//! ```

use control_core::registry::Registry;
use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState};
use rig_contract::scenario::{AttitudeLawConfig, Scenario};

pub use control_core::registry::LawContext;

/// What a law returns each sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawOutput {
    /// Roll, pitch and yaw torque demands, N m (`u2`, `u3`, `u4`).
    pub torque_nm: [f64; 3],
    /// Per axis (roll, pitch, yaw): what the law wants logged. `u_applied` is overwritten by the
    /// rig with what the mixer could give.
    pub internals: [AxisInternals; 3],
}

/// An attitude law. `Send`: the rig may build it on one thread and run it on another.
pub trait AttitudeLaw: Send {
    /// One sample: the state the loop read, the setpoint in effect, the sample time.
    fn update(&mut self, state: &PlantState, setpoint: &AttitudeSetpoint, dt_s: f64) -> LawOutput;
    /// After the mixer: per axis, `+1`/`-1` when the rotors could not give the demanded torque
    /// (it was clipped from above/below), `0` when they could. Default: ignored.
    fn saturation(&mut self, _direction: [i8; 3]) {}
    /// Forget every internal state (integrals, estimates). Default: nothing to forget.
    fn reset(&mut self) {}
}

/// A law's constructor: checks the parameters, returns the law or what is wrong with them.
pub type Factory = control_core::registry::Factory<dyn AttitudeLaw>;

static REGISTRY: Registry<dyn AttitudeLaw> = Registry::new("attitude.law.plugin", " (see examples/super-twisting)");

/// Makes `factory` available under `name` (a later registration under the same name wins).
pub fn register(name: &str, factory: Factory) {
    REGISTRY.register(name, factory);
}

/// Every registered name.
pub fn registered() -> Vec<String> {
    REGISTRY.registered()
}

/// Builds the plugin law of a scenario (`Ok(None)` when its law is not a plugin). The error names
/// the field and what to do.
pub fn build(s: &Scenario) -> Result<Option<Box<dyn AttitudeLaw>>, String> {
    let AttitudeLawConfig::Plugin(p) = &s.attitude.law else { return Ok(None) };
    let period_s = s.timing().attitude_period_ns as f64 * 1e-9;
    REGISTRY.build(p, &s.nominal_or_thesis(), period_s).map(Some)
}

/// Checks that a scenario's plugin law (if any) is registered and accepts its parameters.
pub fn check(s: &Scenario) -> Result<(), String> {
    build(s).map(|_| ())
}

//! Attitude laws from other crates: the stable interface and the registry.
//!
//! A law is a pure function of the plant state, the attitude setpoint in effect, its own state and
//! the sample time: it returns the roll, pitch and yaw torque demands (`u2`, `u3`, `u4`, N m, the
//! thesis's `u`) and the internals of each axis (error, error rate, sliding surface or whatever the
//! law calls its switching variable, and `u`). The rig does the rest: the collective thrust (tilt
//! compensated), the mixer, rotor saturation, which it reports back through
//! [`AttitudeLaw::saturation`] for anti-windup.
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

use std::collections::BTreeMap;
use std::sync::RwLock;

use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState};
use rig_contract::scenario::{AttitudeLawConfig, NominalParams, PluginLaw, Scenario};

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

/// What a law's constructor is given.
#[derive(Debug, Clone, Copy)]
pub struct LawContext<'a> {
    /// The scenario's `[attitude.law.plugin]` (its `params` as written).
    pub law: &'a PluginLaw,
    /// The model the controllers assume (the thesis's when the scenario has none).
    pub nominal: &'a NominalParams,
    /// The attitude loop's sample time, s.
    pub period_s: f64,
}

impl LawContext<'_> {
    /// A required number parameter (an integer is taken as a float).
    pub fn param(&self, name: &str) -> Result<f64, String> {
        self.law.number(name, None)
    }

    /// A number parameter with a default.
    pub fn param_or(&self, name: &str, default: Option<f64>) -> Result<f64, String> {
        self.law.number(name, default)
    }

    /// Parameters the law does not know: a typo should not silently leave a default in place.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), String> {
        self.law.reject_unknown(known)
    }
}

/// A law's constructor: checks the parameters, returns the law or what is wrong with them.
pub type Factory = fn(&LawContext) -> Result<Box<dyn AttitudeLaw>, String>;

static REGISTRY: RwLock<BTreeMap<String, Factory>> = RwLock::new(BTreeMap::new());

/// Makes `factory` available under `name` (a later registration under the same name wins).
pub fn register(name: &str, factory: Factory) {
    REGISTRY.write().unwrap_or_else(|e| e.into_inner()).insert(name.to_string(), factory);
}

/// Every registered name.
pub fn registered() -> Vec<String> {
    REGISTRY.read().unwrap_or_else(|e| e.into_inner()).keys().cloned().collect()
}

/// Builds the plugin law of a scenario (`Ok(None)` when its law is not a plugin). The error names
/// the field and what to do.
pub fn build(s: &Scenario) -> Result<Option<Box<dyn AttitudeLaw>>, String> {
    let AttitudeLawConfig::Plugin(p) = &s.attitude.law else { return Ok(None) };
    let factory = REGISTRY.read().unwrap_or_else(|e| e.into_inner()).get(&p.name).copied();
    let Some(factory) = factory else {
        let known = registered();
        return Err(format!(
            "attitude.law.plugin.name: no law is registered as `{}` in this rig binary ({}); a plugin's \
             crate registers it and runs the rig through rig_cli::main (see examples/super-twisting)",
            p.name,
            if known.is_empty() { "none are".to_string() } else { format!("registered: {}", known.join(", ")) }
        ));
    };
    let nominal = s.nominal_or_thesis();
    let ctx = LawContext { law: p, nominal: &nominal, period_s: s.timing().attitude_period_ns as f64 * 1e-9 };
    factory(&ctx).map(Some).map_err(|e| format!("attitude.law.plugin ({}): {e}", p.name))
}

/// Checks that a scenario's plugin law (if any) is registered and accepts its parameters.
pub fn check(s: &Scenario) -> Result<(), String> {
    build(s).map(|_| ())
}

//! Position laws from other crates: the stable interface and the registry (the outer-loop twin of
//! `attitude_ctl::plugin`).
//!
//! A law flies x, y and altitude at once: from the plant state and the reference sample it returns
//! the roll and pitch references and the vertical thrust (N, before tilt compensation: the attitude
//! loop divides it by the tilt), plus the internals of x, y and z. The rig applies the tilt limit
//! (reporting the cut back through [`PositionLaw::tilt_limited`]), differentiates the references
//! and takes the yaw reference from the trajectory.
//!
//! ```toml
//! [position.law.plugin]
//! name = "my_outer_loop"
//! params = { kp = 2.0, kd = 2.5 }
//! # no [position.altitude]: the plugin flies altitude too
//! ```

use std::collections::BTreeMap;
use std::sync::RwLock;

use rig_contract::msg::{AxisInternals, PlantState};
use rig_contract::scenario::{NominalParams, PluginLaw, PositionLawConfig, Scenario};

use crate::reference::RefSample;

/// What a law returns each sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionLawOutput {
    pub roll_ref_rad: f64,
    pub pitch_ref_rad: f64,
    /// Thrust along earth z, N (before tilt compensation).
    pub thrust_vertical_n: f64,
    /// x, y, z.
    pub internals: [AxisInternals; 3],
}

/// A position law. `Send`: it may be built on one thread and run on another.
pub trait PositionLaw: Send {
    fn update(&mut self, state: &PlantState, reference: &RefSample, dt_s: f64) -> PositionLawOutput;
    /// The rig's tilt limit cut the attitude the law asked for (for anti-windup). Default: ignored.
    fn tilt_limited(&mut self, _limited: bool) {}
    /// Forget every internal state. Default: nothing to forget.
    fn reset(&mut self) {}
}

/// What a law's constructor is given.
#[derive(Debug, Clone, Copy)]
pub struct LawContext<'a> {
    /// The scenario's `[position.law.plugin]` (its `params` as written).
    pub law: &'a PluginLaw,
    pub nominal: &'a NominalParams,
    /// The position loop's sample time, s.
    pub period_s: f64,
}

impl LawContext<'_> {
    /// A required number parameter.
    pub fn param(&self, name: &str) -> Result<f64, String> {
        self.law.number(name, None)
    }

    /// A number parameter with a default.
    pub fn param_or(&self, name: &str, default: Option<f64>) -> Result<f64, String> {
        self.law.number(name, default)
    }

    /// Refuses parameters the law does not know.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), String> {
        self.law.reject_unknown(known)
    }
}

pub type Factory = fn(&LawContext) -> Result<Box<dyn PositionLaw>, String>;

static REGISTRY: RwLock<BTreeMap<String, Factory>> = RwLock::new(BTreeMap::new());

/// Makes `factory` available under `name`.
pub fn register(name: &str, factory: Factory) {
    REGISTRY.write().unwrap_or_else(|e| e.into_inner()).insert(name.to_string(), factory);
}

pub fn registered() -> Vec<String> {
    REGISTRY.read().unwrap_or_else(|e| e.into_inner()).keys().cloned().collect()
}

/// Builds the plugin position law of a scenario (`Ok(None)` when it has none).
pub fn build(s: &Scenario) -> Result<Option<Box<dyn PositionLaw>>, String> {
    let Some(PositionLawConfig::Plugin(p)) = s.position.as_ref().map(|p| &p.law) else { return Ok(None) };
    let factory = REGISTRY.read().unwrap_or_else(|e| e.into_inner()).get(&p.name).copied();
    let Some(factory) = factory else {
        let known = registered();
        return Err(format!(
            "position.law.plugin.name: no law is registered as `{}` in this rig binary ({}); a plugin's \
             crate registers it and runs the rig through rig_cli::main",
            p.name,
            if known.is_empty() { "none are".to_string() } else { format!("registered: {}", known.join(", ")) }
        ));
    };
    let nominal = s.nominal_or_thesis();
    let period_s = s.timing().position_period_ns.unwrap_or(0) as f64 * 1e-9;
    let ctx = LawContext { law: p, nominal: &nominal, period_s };
    factory(&ctx).map(Some).map_err(|e| format!("position.law.plugin ({}): {e}", p.name))
}

/// Checks that a scenario's plugin position law (if any) is registered and takes its parameters.
pub fn check(s: &Scenario) -> Result<(), String> {
    build(s).map(|_| ())
}

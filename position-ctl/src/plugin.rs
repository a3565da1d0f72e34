//! Position laws from other crates: the stable interface and the registry (the outer-loop twin of
//! `attitude_ctl::plugin`, on the same [`control_core::registry`]).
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

use control_core::registry::Registry;
use rig_contract::msg::{AxisInternals, PlantState};
use rig_contract::scenario::{PositionLawConfig, Scenario};

pub use control_core::registry::LawContext;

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

/// A law's constructor: checks the parameters, returns the law or what is wrong with them.
pub type Factory = control_core::registry::Factory<dyn PositionLaw>;

static REGISTRY: Registry<dyn PositionLaw> = Registry::new("position.law.plugin", "");

/// Makes `factory` available under `name` (a later registration under the same name wins).
pub fn register(name: &str, factory: Factory) {
    REGISTRY.register(name, factory);
}

/// Every registered name.
pub fn registered() -> Vec<String> {
    REGISTRY.registered()
}

/// Builds the plugin position law of a scenario (`Ok(None)` when it has none).
pub fn build(s: &Scenario) -> Result<Option<Box<dyn PositionLaw>>, String> {
    let Some(PositionLawConfig::Plugin(p)) = s.position.as_ref().map(|p| &p.law) else { return Ok(None) };
    let period_s = s.timing().position_period_ns.unwrap_or(0) as f64 * 1e-9;
    REGISTRY.build(p, &s.nominal_or_thesis(), period_s).map(Some)
}

/// Checks that a scenario's plugin position law (if any) is registered and takes its parameters.
pub fn check(s: &Scenario) -> Result<(), String> {
    build(s).map(|_| ())
}

//! The scenario: one TOML file that describes one run.
//!
//! Parameters flow one way: TOML, then these typed structs (unknown fields rejected), then
//! [`Scenario::validate`], then the laws and the plant. Every unit is in the field name. Values
//! with a thesis default (drag, rotor constants, rates) may be left out; what a run cannot do
//! without (masses, gains, the reference) is required. See `docs/guide/scenarios.md` for a
//! walk through the format (`docs/reference/scenario.md`, generated from these types, for every field) and `scenarios/` for a file per gain table of the thesis.
//!
//! One module per part of the file, each with the checks of what it holds; every type is
//! reachable from here (`rig_contract::scenario::PlantConfig`), the sections with a vocabulary
//! of their own as submodules (`scenario::noise::Pattern`):
//! - `plant`: `[plant]` and `[nominal]`; `disturbance`: `[disturbance]`;
//! - `laws`: `[attitude]` and `[position]`, their laws and the laws' gains (checked by declaration);
//! - `reference`: `[reference]`; `rig`: `[rig]`; `remote`: `[remote]`;
//! - [`log`]: `[log]`, what the log file keeps;
//! - `battery`: `[battery]`, the pack that powers the rotors;
//! - [`noise`], [`sensors`], [`events`] (with the controller stages), [`verdict`] (`[[verdicts]]`
//!   and `[golden]`);
//! - `domain`: the checks that know the domain (decision 0027): the errors [`Scenario::validate`]
//!   runs last, and the warnings of [`Scenario::lint`];
//! - [`schema`]: dotted paths against the schema, and the did-you-mean of a name;
//! - `validate`: [`Scenario::validate`], which runs the parts' checks in a fixed order and checks
//!   what spans parts; `error`: [`ScenarioError`], which places a problem in the file.
//!
//! Here: the top of the file, `[schedule]`, `[limits]`, and parsing.

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::time::{period_ns, s_to_ns};
use noise::NoiseConfig;
use validate::Validator;
use verdict::{GoldenConfig, Verdict};

mod battery;
mod disturbance;
mod domain;
mod error;
pub mod events;
mod external;
mod laws;
pub mod log;
#[cfg(test)]
mod mistakes;
pub mod noise;
mod plant;
mod reference;
mod remote;
mod rig;
pub mod schema;
pub mod sensors;
mod validate;
pub mod verdict;

pub use battery::*;
pub use disturbance::*;
pub use domain::{FieldWarning, MANY_STEPS, SIM_NS_PER_STEP};
pub use error::*;
pub use events::ControllerStage;
pub use external::*;
pub use laws::*;
pub use log::{LogConfig, LogFloats};
pub use plant::*;
pub use reference::*;
pub use remote::*;
pub use rig::*;
pub use validate::FieldError;

/// The schema version this build reads.
pub const SCHEMA_VERSION: u32 = 1;

/// The longest run, s (about 11.6 days; far inside the 584 years a u64 of nanoseconds holds):
/// longer soak tests are several runs.
pub const MAX_DURATION_S: f64 = 1e6;

/// One run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Must be [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Short name, used in folder names and reports.
    pub name: String,
    /// What the run shows, and where its numbers come from.
    #[serde(default)]
    pub description: String,
    /// Simulated duration, s; a whole number of plant steps.
    pub duration_s: f64,
    /// Seed of every random stream of the run.
    #[serde(default)]
    pub seed: u64,
    pub plant: PlantConfig,
    /// The model the controllers assume (the thesis's nominal values). Required by every law
    /// that uses a model (all but PID and the example-plant laws).
    #[serde(default)]
    pub nominal: Option<NominalParams>,
    #[serde(default)]
    pub disturbance: Disturbances,
    /// The inner loop. Required for every plant kind.
    pub attitude: AttitudeConfig,
    /// The outer loop. Required when the reference is a position reference.
    #[serde(default)]
    pub position: Option<PositionConfig>,
    pub reference: ReferenceConfig,
    #[serde(default)]
    pub schedule: ScheduleConfig,
    #[serde(default)]
    pub limits: Limits,
    /// Injected timing faults and CPU noise (see [`noise`]), seeded by `seed`.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// A role on another host (`rig run --remote attitude`): the bridge's endpoint and peers.
    #[serde(default)]
    pub remote: Option<RemoteConfig>,
    /// Loops flown by processes that are not the rig's (`rig run --external`, docs/contract.md).
    #[serde(default)]
    pub external: Option<ExternalConfig>,
    /// What the loops measure (see [`sensors`]); absent: they read the true state.
    #[serde(default)]
    pub sensors: Option<sensors::SensorsConfig>,
    /// The pack that powers the rotors (see `battery`); absent: an ideal supply. Not written when
    /// absent, so a scenario without one serialises as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<BatteryConfig>,
    /// What happens to the vehicle when (see [`events`]).
    #[serde(default)]
    pub events: Vec<events::Event>,
    /// What the run must show to pass (see [`verdict`]).
    #[serde(default)]
    pub verdicts: Vec<Verdict>,
    /// Tolerances for a comparison with a golden summary (`--golden FILE`).
    #[serde(default)]
    pub golden: GoldenConfig,
    /// How `rig run` places and times the processes (ignored by `rig sim`, but for the watchdog
    /// and the failsafe, which act in every mode).
    #[serde(default)]
    pub rig: RigConfig,
    /// What `run.mcap` keeps of each message (see [`log`]); absent: every message, bit for bit.
    #[serde(default, skip_serializing_if = "LogConfig::keeps_everything")]
    pub log: LogConfig,
}

/// Settings of the explicit schedule.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    /// A rotor command takes effect this many plant steps after the state it was computed from
    /// (default 0: the thesis's ideal).
    #[serde(default)]
    pub actuation_delay_steps: u64,
}

/// When a run counts as diverged (and stops).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Tilt (angle between body z and earth z), degrees (default 80).
    #[serde(default = "default_max_tilt")]
    pub max_tilt_deg: f64,
    /// Distance from the reference, m (default 50).
    #[serde(default = "default_max_pos_err")]
    pub max_position_error_m: f64,
    /// Single-axis model: `|angle - reference|`, rad (default 1.5).
    #[serde(default = "default_max_angle_err")]
    pub max_angle_error_rad: f64,
    /// Example plant: `|x - reference|` (default 100).
    #[serde(default = "default_max_scalar_err")]
    pub max_scalar_error: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_tilt_deg: default_max_tilt(),
            max_position_error_m: default_max_pos_err(),
            max_angle_error_rad: default_max_angle_err(),
            max_scalar_error: default_max_scalar_err(),
        }
    }
}
fn default_max_tilt() -> f64 {
    80.0
}
fn default_max_pos_err() -> f64 {
    50.0
}
fn default_max_angle_err() -> f64 {
    1.5
}
fn default_max_scalar_err() -> f64 {
    100.0
}

impl Limits {
    fn validate(&self, v: &mut Validator) {
        v.check(self.max_tilt_deg > 0.0 && self.max_tilt_deg < 90.0, "limits.max_tilt_deg", || {
            format!("must be within (0, 90) (got {})", self.max_tilt_deg)
        });
        v.positive(self.max_position_error_m, "limits.max_position_error_m");
        v.positive(self.max_angle_error_rad, "limits.max_angle_error_rad");
        v.positive(self.max_scalar_error, "limits.max_scalar_error");
    }
}

/// Integer-nanosecond timing of a validated scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunTiming {
    pub step_ns: u64,
    pub plant_period_ns: u64,
    pub attitude_period_ns: u64,
    /// `None` when the run has no position loop.
    pub position_period_ns: Option<u64>,
    pub duration_ns: u64,
}

impl Scenario {
    /// Parses TOML; `origin` names the source in errors (a path, or `<built-in default>`).
    pub fn from_toml(src: &str, origin: &str) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(src).map_err(|e| ScenarioError::unparsable(src, origin, &e))?;
        scenario.validate().map_err(|errors| ScenarioError::invalid(src, origin, errors))?;
        Ok(scenario)
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let src = crate::files::read_text(path).map_err(|e| ScenarioError::unreadable(path, e))?;
        Self::from_toml(&src, &path.display().to_string())
    }

    /// The scenario as TOML (what a log stores to explain itself).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Integer timing; call on a validated scenario.
    pub fn timing(&self) -> RunTiming {
        let t = self.plant.timing();
        RunTiming {
            step_ns: t.step_ns,
            plant_period_ns: period_ns(t.rate_hz).unwrap_or(t.step_ns),
            attitude_period_ns: period_ns(self.attitude.rate_hz).unwrap_or(t.step_ns),
            position_period_ns: self
                .position
                .as_ref()
                .filter(|_| self.reference.is_position())
                .map(|p| period_ns(p.rate_hz).unwrap_or(t.step_ns)),
            duration_ns: s_to_ns(self.duration_s).unwrap_or(0),
        }
    }

    /// The nominal model, or the thesis's when the scenario gives none.
    pub fn nominal_or_thesis(&self) -> NominalParams {
        self.nominal.clone().unwrap_or_else(NominalParams::thesis)
    }
}

/// serde's default of the switches that are on unless turned off.
fn yes() -> bool {
    true
}

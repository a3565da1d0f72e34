//! The run summary: step-response, saturation, chattering and divergence estimators.
//!
//! [`SummaryBuilder`] is a [`MessageSink`](rig_contract::sink::MessageSink): it sees only the
//! messages of a run, in order, so the same estimators summarise `rig sim`, a rig run, or a
//! recorded log. All figures are in SI units (seconds, metres, radians, RPM); undefined figures (a
//! rise time on an axis that never stepped) are `None`, written as JSON `null`, never NaN.
//!
//! Here: the figures' shared definitions; `summary` (the JSON), `builder` (the sink and the
//! figures counted as messages come) with `builder::axes` (the tracking figures), and one module
//! per further part of the summary.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! s.duration_s = 0.5;
//! let mut summary = rig_metrics::SummaryBuilder::new(&s);
//! let outcome = rig_sim::Simulation::new(&s).run(&mut summary);
//! let summary = summary.finish(&outcome.into());
//! assert!(summary.saturation.share >= 0.0);
//! ```

pub mod baseline;
pub mod battery;
mod builder;
pub mod estimation;
pub mod link;
pub mod render;
pub mod segments;
pub mod spill;
pub mod step;
mod summary;
pub mod timing;
pub mod verdict;

pub use builder::SummaryBuilder;
pub use summary::{
    AxisMetrics, Chattering, DivergenceInfo, DroppedOutput, FailsafeSummary, Leftovers, RotorSaturation,
    SUMMARY_SCHEMA, Saturation, Summary, Wall, axis_unit,
};

/// Share of the analysis window, at its end, whose mean is the final value.
pub const FINAL_WINDOW: f64 = 0.1;
/// Settling band, relative to the size of the step.
pub const SETTLING_BAND: f64 = 0.02;

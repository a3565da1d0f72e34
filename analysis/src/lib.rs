//! A run's log, read back: everything `rig report`, `rig compare`, `rig recover` and the plots
//! need, with no shared memory and no clock (it runs on a laptop with the log alone).
//!
//! - [`report`]: a run's summary from its log (the estimators the run used live, the loops'
//!   timing, the baseline the log carries), damaged logs told apart from finished and unfinished
//!   ones, `rig recover`, `rig compare`, the metadata records a log carries, and timing replay's
//!   schedule from a log (`rig sim --schedule-from`);
//! - [`layout`]: the run's Foxglove / Lichtblick layout, from its scenario and its log's channels;
//! - [`plots`]: the report's PNG plots (fonts bundled), thinned to a bounded number of points.
//!
//! Messages are decoded through the catalogue (`rig_recorder::encode::deliver`), so the report and
//! the plots are [`rig_contract::sink::MessageSink`]s like the live summary.

pub mod layout;
pub mod plots;
pub mod report;

//! `[[verdicts]]` and `[golden]`: what a run must show to pass.
//!
//! A verdict bounds one figure of the run's summary, named by its dotted path in `summary.json`
//! (`axes.x.steady_state_error`, `saturation.share`, `timing.processes.attitude-ctl.deadline_misses`)
//! or one of the derived figures: `diverged` (0 or 1), `timing.processes.<process>.deadline_miss_share`
//! (misses over cycles). `[golden]` names tolerances for a comparison with a stored golden summary
//! (`--golden FILE` on `rig run`, `rig sim`). Here: their types and their checks.
//!
//! ```toml
//! [[verdicts]]
//! name = "x settles within 1 cm"
//! metric = "axes.x.steady_state_error"
//! abs_max = 0.01
//!
//! [[verdicts]]
//! metric = "diverged"
//! max = 0
//!
//! [golden]
//! tolerance = { "axes.x.rms_error" = 0.002, "saturation.share" = 0.01 }
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::validate::Validator;

/// One bound on one figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Verdict {
    /// What the check says, for people (default: the metric and its bounds).
    #[serde(default)]
    pub name: Option<String>,
    /// Dotted path into the summary, or a derived figure.
    pub metric: String,
    /// The figure must be at least this.
    #[serde(default)]
    pub min: Option<f64>,
    /// The figure must be at most this.
    #[serde(default)]
    pub max: Option<f64>,
    /// Bound on the magnitude (errors of either sign).
    #[serde(default)]
    pub abs_max: Option<f64>,
}

impl Verdict {
    /// The bounds, as people read them.
    pub fn bounds(&self) -> String {
        let mut b = vec![];
        if let Some(m) = self.min {
            b.push(format!(">= {m}"));
        }
        if let Some(m) = self.max {
            b.push(format!("<= {m}"));
        }
        if let Some(m) = self.abs_max {
            b.push(format!("|x| <= {m}"));
        }
        b.join(" and ")
    }

    pub fn title(&self) -> String {
        self.name.clone().unwrap_or_else(|| format!("{} {}", self.metric, self.bounds()))
    }

    /// Whether `x` is within every bound.
    pub fn holds(&self, x: f64) -> bool {
        x.is_finite()
            && self.min.is_none_or(|m| x >= m)
            && self.max.is_none_or(|m| x <= m)
            && self.abs_max.is_none_or(|m| x.abs() <= m)
    }
}

/// Tolerances of a golden-run comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct GoldenConfig {
    /// Dotted summary path to the largest allowed `|run - golden|`.
    #[serde(default)]
    pub tolerance: BTreeMap<String, f64>,
}

impl Verdict {
    /// `p`: the entry's path (`verdicts.0`).
    pub(crate) fn validate(&self, p: &str, v: &mut Validator) {
        v.check(!self.metric.trim().is_empty(), &format!("{p}.metric"), || "must name a summary figure".into());
        v.check(self.min.is_some() || self.max.is_some() || self.abs_max.is_some(), p, || {
            "give at least one bound: min, max or abs_max".into()
        });
        for (name, b) in [("min", self.min), ("max", self.max), ("abs_max", self.abs_max)] {
            if let Some(b) = b {
                v.finite(b, &format!("{p}.{name}"));
            }
        }
        if let (Some(lo), Some(hi)) = (self.min, self.max) {
            v.check(lo <= hi, &format!("{p}.max"), || format!("must be >= min ({lo})"));
        }
    }
}

impl GoldenConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        for (path, tol) in &self.tolerance {
            v.non_negative(*tol, &format!("golden.tolerance.{path}"));
        }
    }
}

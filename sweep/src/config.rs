//! The sweep file: a base scenario and the axes of a matrix of runs.
//!
//! ```toml
//! name = "pid-vs-csmc"
//! base = "../scenarios/default.toml"     # relative to this file
//! mode = "sim"                           # sim | lockstep | realtime
//! duration_s = 10.0                      # optional: overrides the base's
//! seeds = 3                              # seeds 1..=3, or a list: [1, 7, 42]
//! jobs = 0                               # parallel runs; 0: one per core (realtime: always 1)
//! off_tolerance = { position_m = 0.05, attitude_rad = 0.02 }   # an axis ending farther off: the run is off
//!
//! [uncertainty]                          # the notes' corners, or Monte Carlo in Table 7.1's box
//! corners = ["nominal", "worst"]         # or: monte_carlo = { draws = 16, seed = 7 }
//!
//! [plot]
//! x = "noise"                            # the axis whose `level` is on the x axis
//! series = "controller"                  # one curve per value of this axis
//!
//! [[axis]]
//! name = "controller"
//! [[axis.values]]
//! name = "PID"
//! from = "../scenarios/pid-table-7.3-worst.toml"   # copy these parts of another scenario
//! take = ["attitude", "position"]
//! [[axis.values]]
//! name = "CSMC"                          # the base as it is
//!
//! [[axis]]
//! name = "noise"
//! [[axis.values]]
//! name = "none"
//! level = 0
//! [[axis.values]]
//! name = "slow"
//! level = 1
//! [axis.values.set]                      # dotted path = value, replacing what is there
//! "noise.attitude.compute_delay" = { delay = { exponential = { mean_us = 300 } } }
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The most runs one sweep may have (seeds x uncertainty cases x every axis's values): its cells
/// are kept, a scenario each, while it runs (about 3.5 KB a cell: 10,200 cells expand in 0.8 s to
/// 37 MB resident on the 2-core VM, so 100,000 in about 8 s to about 0.35 GB; a Monte Carlo study
/// of tens of thousands of runs fits, split in shards).
pub const MAX_RUNS: u64 = 100_000;

/// A whole sweep file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The scenario every cell starts from, relative to the sweep file.
    pub base: PathBuf,
    #[serde(default)]
    pub mode: SweepMode,
    /// Overrides the base's duration, s.
    #[serde(default)]
    pub duration_s: Option<f64>,
    #[serde(default)]
    pub seeds: Seeds,
    /// Runs in flight at once; 0: one per core. Realtime runs always go one at a time.
    #[serde(default)]
    pub jobs: usize,
    #[serde(default)]
    pub uncertainty: UncertaintySpec,
    /// The axes of the matrix, in order.
    #[serde(default)]
    pub axis: Vec<Axis>,
    #[serde(default)]
    pub plot: PlotSpec,
    /// The plant axis whose tracking the table reports (`x`, `y`, `z`, `roll`, `pitch`, `yaw`).
    #[serde(default = "default_track")]
    pub track: String,
    /// How far from its reference any axis may end before a run counts as off.
    #[serde(default)]
    pub off_tolerance: OffTolerance,
}

/// `off_tolerance = { position_m = 0.05, attitude_rad = 0.02 }`: a run that did not diverge is
/// off when any axis ends farther than this from its reference (`|final error|`, the mean of the
/// last 10 % of its last step's window).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffTolerance {
    /// x, y and z, m (default 0.05: a tenth of the default 0.5 m step).
    #[serde(default = "default_position_tolerance")]
    pub position_m: f64,
    /// roll, pitch and yaw, rad (default 0.02, about 1.1 deg).
    #[serde(default = "default_attitude_tolerance")]
    pub attitude_rad: f64,
}

fn default_position_tolerance() -> f64 {
    0.05
}
fn default_attitude_tolerance() -> f64 {
    0.02
}

impl Default for OffTolerance {
    fn default() -> Self {
        Self { position_m: default_position_tolerance(), attitude_rad: default_attitude_tolerance() }
    }
}

impl OffTolerance {
    /// The tolerance of a plant axis, in its unit.
    pub fn of(&self, axis: &str) -> f64 {
        if matches!(axis, "x" | "y" | "z") { self.position_m } else { self.attitude_rad }
    }

    /// A tolerance that must be positive and finite, and one that cannot be meant (an attitude in
    /// degrees, a position larger than any flight here), named with the likely fix.
    fn check(&self) -> Result<(), String> {
        for (field, v) in [("position_m", self.position_m), ("attitude_rad", self.attitude_rad)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("off_tolerance.{field}: must be a finite number > 0 (got {v})"));
            }
        }
        if self.attitude_rad >= std::f64::consts::PI {
            return Err(format!(
                "off_tolerance.attitude_rad: {} rad is half a turn or more, so no attitude would ever be off; \
                 is it in degrees? {} deg is {:.4} rad",
                self.attitude_rad,
                self.attitude_rad,
                self.attitude_rad.to_radians()
            ));
        }
        if self.position_m > 100.0 {
            return Err(format!(
                "off_tolerance.position_m: {} m is more than 100 m, so no run would ever be off; is it in \
                 centimetres or millimetres? (the field is in metres)",
                self.position_m
            ));
        }
        Ok(())
    }
}

fn default_track() -> String {
    "x".into()
}

/// How each cell is flown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SweepMode {
    /// `rig sim`: in-process, as fast as the CPU allows, in parallel.
    #[default]
    Sim,
    /// `rig run --mode lockstep`: the processes, bit for bit `rig sim`; in parallel.
    Lockstep,
    /// `rig run`: the processes on the wall clock, one run at a time.
    Realtime,
}

impl SweepMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

/// The seeds of every cell.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    /// Seeds `1..=n`.
    Count(u64),
    List(Vec<u64>),
}

impl Default for Seeds {
    fn default() -> Self {
        Self::Count(1)
    }
}

impl Seeds {
    /// How many seeds, without listing them.
    pub fn count(&self) -> u64 {
        match self {
            Self::Count(n) => *n,
            Self::List(v) => v.len() as u64,
        }
    }

    /// The seeds; call on a checked file (at most [`MAX_RUNS`]).
    pub fn list(&self) -> Vec<u64> {
        match self {
            Self::Count(n) => (1..=*n).collect(),
            Self::List(v) => v.clone(),
        }
    }
}

/// The uncertainty cases of every cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct UncertaintySpec {
    /// Fixed cases (notes, "Uncertainty and disturbance"); `base` keeps the base scenario's values.
    #[serde(default)]
    pub corners: Vec<Corner>,
    /// Seeded uniform draws inside Table 7.1's box.
    #[serde(default)]
    pub monte_carlo: Option<MonteCarlo>,
}

/// A fixed uncertainty case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Corner {
    /// The base scenario's own plant and disturbances.
    Base,
    /// Nominal parameters, no disturbance.
    Nominal,
    /// Nominal parameters, `d1 = 0.2`, `d2 = 1`.
    NominalDisturbance,
    /// `m = 0.5, l = 0.3, Jx = Jy = 0.02, d1 = -0.3, d2 = +0.5`.
    Light,
    /// `m = 1.5, l = 0.2, Jx = Jy = 0.08, d1 = +0.7, d2 = +1.5`.
    Worst,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonteCarlo {
    pub draws: u32,
    #[serde(default)]
    pub seed: u64,
}

/// One axis of the matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    pub name: String,
    pub values: Vec<AxisValue>,
}

/// One value of an axis: what it changes in the base scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisValue {
    pub name: String,
    /// Where the value sits on the plots' x axis (default: its index).
    #[serde(default)]
    pub level: Option<f64>,
    /// Another scenario file (relative to the sweep file) to copy the `take` parts from.
    #[serde(default)]
    pub from: Option<PathBuf>,
    /// Dotted paths copied from `from` (replacing, or removing when `from` has none).
    #[serde(default)]
    pub take: Vec<String>,
    /// Dotted path to value, each replacing what the scenario has there (applied after `take`).
    #[serde(default)]
    pub set: toml::Table,
}

/// Which axes the plots use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PlotSpec {
    /// Default: the last axis.
    #[serde(default)]
    pub x: Option<String>,
    /// Default: the first axis other than `x`.
    #[serde(default)]
    pub series: Option<String>,
}

/// A sweep file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct SweepError {
    pub file: String,
    pub message: String,
}

impl SweepFile {
    /// Reads and checks a sweep file.
    pub fn load(path: &Path) -> Result<Self, SweepError> {
        let file = path.display().to_string();
        let err = |message: String| SweepError { file: file.clone(), message };
        let src = rig_contract::files::read_text(path).map_err(|e| err(format!("cannot read it: {e}")))?;
        let s: Self = toml::from_str(&src).map_err(|e| {
            let line = e.span().map(|sp| src[..sp.start.min(src.len())].matches('\n').count() + 1);
            let message = e.message().to_string();
            match line {
                Some(l) => SweepError { file: format!("{file}:{l}"), message },
                None => err(message),
            }
        })?;
        s.check().map_err(err)?;
        // A base that cannot be read is named by the expansion, with its own context.
        if let Some(base) = rig_contract::files::read_text(&path.parent().unwrap_or(Path::new("")).join(&s.base))
            .ok()
            .and_then(|b| toml::from_str::<toml::Table>(&b).ok())
        {
            s.check_names(&base).map_err(err)?;
        }
        Ok(s)
    }

    /// Every path a value edits (`take`, `set`) names a field of the scenario schema, given the
    /// base's table (which decides, say, which law's gains exist), or is an error naming the
    /// valid names and the closest (decision 0027): a typo (`take = ["atitude"]`) would otherwise
    /// copy nothing, and the value's runs would fly the base while labelled as that value.
    pub fn check_names(&self, base: &toml::Table) -> Result<(), String> {
        use rig_contract::scenario::schema::check_path;
        for (i, a) in self.axis.iter().enumerate() {
            for (j, v) in a.values.iter().enumerate() {
                let at = |field: String, e: String| format!("{field} (axis `{}`, value `{}`): {e}", a.name, v.name);
                for (k, p) in v.take.iter().enumerate() {
                    check_path(base, p).map_err(|e| at(format!("axis.{i}.values.{j}.take.{k}"), e))?;
                }
                for p in v.set.keys() {
                    check_path(base, p).map_err(|e| at(format!("axis.{i}.values.{j}.set.\"{p}\""), e))?;
                }
            }
        }
        Ok(())
    }

    /// Checks a sweep (also after command-line overrides).
    pub(crate) fn check(&self) -> Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("name: must not be empty".into());
        }
        if self.seeds.count() == 0 {
            return Err("seeds: at least one".into());
        }
        if let Some(d) = self.duration_s {
            let max = rig_contract::scenario::MAX_DURATION_S;
            if !(d.is_finite() && d > 0.0 && d <= max) {
                return Err(format!("duration_s: must be > 0 and at most {max:e} s (got {d})"));
            }
        }
        if let Some(mc) = &self.uncertainty.monte_carlo
            && mc.draws == 0
        {
            return Err("uncertainty.monte_carlo.draws: at least one".into());
        }
        self.check_size()?;
        let mut names = std::collections::BTreeSet::new();
        for (i, a) in self.axis.iter().enumerate() {
            if !names.insert(a.name.as_str()) {
                return Err(format!("axis.{i}.name: `{}` is used twice", a.name));
            }
            if matches!(a.name.as_str(), "uncertainty" | "seed") {
                return Err(format!("axis.{i}.name: `{}` is a built-in column; choose another name", a.name));
            }
            if a.values.is_empty() {
                return Err(format!("axis.{i}.values: `{}` has no values", a.name));
            }
            let mut value_names = std::collections::BTreeSet::new();
            for (j, v) in a.values.iter().enumerate() {
                // The name is the row label: two values under one label would read as one.
                if !value_names.insert(v.name.as_str()) {
                    return Err(format!(
                        "axis.{i}.values.{j}.name: `{}` names two values of axis `{}`",
                        v.name, a.name
                    ));
                }
                if v.from.is_none() && !v.take.is_empty() {
                    return Err(format!("axis.{i}.values.{j}.take: needs `from`, the file to take from"));
                }
                if v.from.is_some() && v.take.is_empty() {
                    return Err(format!("axis.{i}.values.{j}.take: say which parts of `from` to take"));
                }
                if let Some(l) = v.level
                    && !l.is_finite()
                {
                    return Err(format!("axis.{i}.values.{j}.level: must be finite"));
                }
            }
        }
        for (what, name) in [("plot.x", &self.plot.x), ("plot.series", &self.plot.series)] {
            if let Some(n) = name
                && !names.contains(n.as_str())
            {
                return Err(format!(
                    "{what}: no axis is called `{n}`{}; the axes: {}",
                    rig_contract::scenario::schema::did_you_mean(n, self.axis.iter().map(|a| a.name.as_str())),
                    self.axis.iter().map(|a| a.name.as_str()).collect::<Vec<_>>().join(", ")
                ));
            }
        }
        if !["x", "y", "z", "roll", "pitch", "yaw"].contains(&self.track.as_str()) {
            let axes = ["x", "y", "z", "roll", "pitch", "yaw"];
            return Err(format!(
                "track: `{}` is not a plant axis{}; the axes: {}",
                self.track,
                rig_contract::scenario::schema::did_you_mean(&self.track, axes),
                axes.join(", ")
            ));
        }
        self.off_tolerance.check()
    }

    /// Uncertainty cases per combination of axis values: the corners and the draws, or the base.
    pub fn case_count(&self) -> u64 {
        let n = self.uncertainty.corners.len() as u64
            + self.uncertainty.monte_carlo.as_ref().map_or(0, |m| u64::from(m.draws));
        n.max(1)
    }

    /// How many runs the matrix has; call on a checked file.
    pub fn run_count(&self) -> usize {
        let per: u64 = self.axis.iter().map(|a| a.values.len() as u64).product();
        (per * self.case_count() * self.seeds.count()) as usize
    }

    /// Refuses a matrix of more than [`MAX_RUNS`] runs before anything is allocated for it,
    /// naming the field that makes it so, or the product.
    fn check_size(&self) -> Result<(), String> {
        let too_many = |field: &str, n: u64| {
            Err(format!(
                "{field}: {n} is more than the {MAX_RUNS} runs a sweep may have (split it into several sweeps)"
            ))
        };
        if self.seeds.count() > MAX_RUNS {
            return too_many("seeds", self.seeds.count());
        }
        if let Some(mc) = &self.uncertainty.monte_carlo
            && u64::from(mc.draws) > MAX_RUNS
        {
            return too_many("uncertainty.monte_carlo.draws", u64::from(mc.draws));
        }
        let mut factors: Vec<(String, u64)> =
            self.axis.iter().map(|a| (a.name.clone(), a.values.len() as u64)).collect();
        factors.push(("uncertainty cases".into(), self.case_count()));
        factors.push(("seeds".into(), self.seeds.count()));
        let runs = factors.iter().try_fold(1u64, |acc, (_, n)| acc.checked_mul(*n));
        if runs.is_none_or(|r| r > MAX_RUNS) {
            let shown: Vec<String> = factors.iter().map(|(name, n)| format!("{n} {name}")).collect();
            let total = runs.map_or("more than 2^64".to_string(), |r| r.to_string());
            return Err(format!(
                "the matrix has {total} runs ({}): a sweep may have at most {MAX_RUNS} (split it into several sweeps)",
                shown.join(" x ")
            ));
        }
        Ok(())
    }

    /// The axis on the plots' x axis, and the one drawn as curves.
    pub fn plot_axes(&self) -> (Option<usize>, Option<usize>) {
        let find = |n: &str| self.axis.iter().position(|a| a.name == n);
        let x = self.plot.x.as_deref().and_then(find).or(self.axis.len().checked_sub(1));
        let series =
            self.plot.series.as_deref().and_then(find).or_else(|| (0..self.axis.len()).find(|i| Some(*i) != x));
        (x, series)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parsed(extra: &str) -> Result<SweepFile, String> {
        let src = format!("name = \"t\"\nbase = \"b.toml\"\n{extra}");
        let f: SweepFile = toml::from_str(&src).map_err(|e| e.message().to_string())?;
        f.check().map(|_| f)
    }

    #[test]
    fn the_off_tolerance_defaults_and_can_be_set() {
        assert_eq!(parsed("").unwrap().off_tolerance, OffTolerance { position_m: 0.05, attitude_rad: 0.02 });
        let f = parsed("off_tolerance = { position_m = 0.1 }").unwrap();
        assert_eq!((f.off_tolerance.of("z"), f.off_tolerance.of("pitch")), (0.1, 0.02));
    }

    #[test]
    fn an_off_tolerance_that_cannot_be_meant_is_refused_with_the_fix() {
        let e = parsed("off_tolerance = { attitude_rad = 5.0 }").unwrap_err();
        assert!(e.contains("off_tolerance.attitude_rad") && e.contains("5 deg is 0.0873 rad"), "{e}");
        let e = parsed("off_tolerance = { position_m = 0.0 }").unwrap_err();
        assert!(e.starts_with("off_tolerance.position_m: must be a finite number > 0"), "{e}");
        let e = parsed("off_tolerance = { position_m = 500.0 }").unwrap_err();
        assert!(e.contains("more than 100 m"), "{e}");
        let e = parsed("off_tolerance = { position = 0.1 }").unwrap_err();
        assert!(e.contains("unknown field `position`"), "{e}");
    }

    /// Issue 26: two different values with the same name appeared as one row label.
    #[test]
    fn two_values_of_an_axis_under_one_name_are_refused() {
        let file = |second: &str| {
            format!(
                "name = \"n\"\nbase = \"b.toml\"\n[[axis]]\nname = \"gain\"\n[[axis.values]]\nname = \"x\"\nlevel = 1\n[[axis.values]]\nname = \"{second}\"\nlevel = 2\n"
            )
        };
        let f: super::SweepFile = toml::from_str(&file("x")).unwrap();
        assert_eq!(f.check().unwrap_err(), "axis.0.values.1.name: `x` names two values of axis `gain`");
        let f: super::SweepFile = toml::from_str(&file("y")).unwrap();
        f.check().unwrap();
    }
}

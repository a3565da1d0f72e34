//! `rig sweep SWEEP.toml`: a matrix of runs and what it shows.
//!
//! A sweep file ([`config`]) names a base scenario and axes whose values edit it (controllers,
//! noise levels, anything else), uncertainty cases (the notes' corners or Monte Carlo draws inside
//! Table 7.1's box) and seeds. [`matrix::expand`] makes every combination a validated scenario;
//! [`run::fly_all`] flies them (in parallel where the mode allows) with a progress bar; [`report`]
//! writes one CSV row per run, a table per combination (CSV and Markdown, with where each series
//! first diverges) and plots of every figure against the x axis, one curve per series.

pub mod config;
pub mod matrix;
pub mod report;
pub mod run;
pub mod slurm;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

pub use config::{SweepFile, SweepMode};

/// Options of one `rig sweep`.
#[derive(Debug, Clone, Default)]
pub struct SweepOptions {
    pub out_dir: PathBuf,
    /// Overrides the file's `jobs` (0: one per core).
    pub jobs: Option<usize>,
    /// Overrides the file's mode.
    pub mode: Option<SweepMode>,
    /// Overrides the file's duration, s.
    pub duration_s: Option<f64>,
}

/// What a sweep produced.
#[derive(Debug)]
pub struct SweepOutcome {
    pub runs: usize,
    pub failed: usize,
    pub diverged: usize,
    pub interrupted: bool,
    pub elapsed_s: f64,
    /// Runs per second of wall time.
    pub throughput: f64,
    pub jobs: usize,
    pub table_md: String,
    pub files: Vec<PathBuf>,
    /// Runs stopped in flight (a second Ctrl-C): rows of status `interrupted`.
    pub aborted: usize,
    /// Runs with a verdict that did not hold.
    pub verdicts_failed: usize,
    /// Every run's verdicts, a suite per run (for JUnit XML).
    pub checks: Vec<(String, Vec<rig_metrics::verdict::Check>)>,
}

/// Runs the sweep in `file`.
pub fn sweep(file: &Path, opts: &SweepOptions, stop: &(dyn Fn() -> bool + Sync)) -> Result<SweepOutcome> {
    let mut f = SweepFile::load(file)?;
    if let Some(m) = opts.mode {
        f.mode = m;
    }
    if opts.duration_s.is_some() {
        f.duration_s = opts.duration_s;
        f.check().map_err(|e| anyhow::anyhow!("{} (with --duration): {e}", file.display()))?;
    }
    let cells = matrix::expand(&f, file)?;
    let cases = matrix::cases(&f);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let asked = opts.jobs.unwrap_or(f.jobs);
    let jobs = match f.mode {
        // Two realtime rigs at once would measure each other.
        SweepMode::Realtime => 1,
        _ if asked == 0 => cores,
        _ => asked,
    }
    .min(cells.len().max(1));
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create the sweep folder {}", opts.out_dir.display()))?;
    // Every cell's scenario, so any run can be flown again alone (`rig sim cells/0007.toml`).
    let cell_dir = opts.out_dir.join("cells");
    std::fs::create_dir_all(&cell_dir).with_context(|| format!("cannot create {}", cell_dir.display()))?;
    for c in &cells {
        let p = cell_dir.join(format!("{:04}.toml", c.index));
        std::fs::write(&p, c.scenario.to_toml()).with_context(|| format!("cannot write {}", p.display()))?;
    }
    eprintln!(
        "rig sweep: {} runs ({} combinations x {} uncertainty cases x {} seeds), mode {}, {jobs} at a time",
        cells.len(),
        cells.len() / (cases.len() * f.seeds.list().len()).max(1),
        cases.len(),
        f.seeds.list().len(),
        f.mode.name()
    );
    let started = std::time::Instant::now();
    let runs_dir = opts.out_dir.join("runs");
    let results = run::fly_all(&cells, f.mode, jobs, &f.track, &runs_dir, stop);
    let elapsed_s = started.elapsed().as_secs_f64();
    // An interrupted sweep reports the runs it made.
    let done: Vec<(matrix::Cell, run::CellResult)> =
        cells.into_iter().zip(results).filter_map(|(c, r)| r.map(|r| (c, r))).collect();
    let aborted = done.iter().filter(|(_, r)| r.status == run::Status::Interrupted).count();
    let interrupted = aborted > 0
        || done.len() < cases.len() * f.seeds.list().len() * f.axis.iter().map(|a| a.values.len()).product::<usize>();
    let (cells, results): (Vec<_>, Vec<_>) = done.into_iter().unzip();
    let mut files = vec![opts.out_dir.join("runs.csv"), opts.out_dir.join("table.csv"), opts.out_dir.join("table.md")];
    report::write_runs_csv(&f, &cells, &cases, &results, &files[0])?;
    let groups = report::groups(&cells, &results);
    let per_group = cases.len() * f.seeds.list().len();
    let table_md = report::write_tables(&f, &groups, per_group, &opts.out_dir)?;
    files.extend(report::write_plots(&f, &groups, &opts.out_dir)?);
    let checks: Vec<(String, Vec<rig_metrics::verdict::Check>)> = cells
        .iter()
        .zip(&results)
        .filter(|(_, r)| !r.checks.is_empty())
        .map(|(c, r)| (format!("{} run {:04} ({})", f.name, c.index, label(&f, c, &cases)), r.checks.clone()))
        .collect();
    Ok(SweepOutcome {
        verdicts_failed: results.iter().filter(|r| !r.failed_verdicts().is_empty()).count(),
        checks,
        runs: results.len(),
        failed: results.iter().filter(|r| r.status == run::Status::Failed).count(),
        diverged: results.iter().filter(|r| r.status == run::Status::Diverged).count(),
        interrupted,
        aborted,
        elapsed_s,
        throughput: results.len() as f64 / elapsed_s.max(1e-9),
        jobs,
        table_md,
        files,
    })
}

/// A run's axis values, uncertainty case and seed, as people read them.
fn label(f: &SweepFile, c: &matrix::Cell, cases: &[matrix::Case]) -> String {
    let mut parts: Vec<String> =
        c.values.iter().enumerate().map(|(a, v)| format!("{}={}", f.axis[a].name, f.axis[a].values[*v].name)).collect();
    parts.push(format!("uncertainty={}", cases[c.uncertainty].name));
    parts.push(format!("seed={}", c.seed));
    parts.join(", ")
}

//! `rig sweep SWEEP.toml`: a matrix of runs and what it shows.
//!
//! A sweep file ([`config`]) names a base scenario and axes whose values edit it (controllers,
//! noise levels, anything else), uncertainty cases (the notes' corners or Monte Carlo draws inside
//! Table 7.1's box) and seeds. [`matrix::expand`] makes every combination a validated scenario;
//! [`run::fly_all`] flies them (in parallel where the mode allows) with a progress bar; [`report`]
//! writes one CSV row per run, a table per combination (CSV and Markdown, with where each series
//! first diverges) and plots of every figure against the x axis, one curve per series.
//! [`shards`] splits a sweep into shards run apart (`--shard K/N`, a job array's tasks) and
//! merges them into the files the whole sweep writes; [`slurm`] runs the shards as a Slurm job
//! array with a merge job after it.

pub mod config;
pub mod matrix;
pub mod report;
pub mod run;
pub mod shards;
pub mod slurm;
pub mod status;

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

/// A sweep file read, with the command line's overrides applied, and its cells.
#[derive(Debug)]
pub struct Prepared {
    pub file: SweepFile,
    pub cells: Vec<matrix::Cell>,
    pub cases: Vec<matrix::Case>,
    /// Runs in flight at once.
    pub jobs: usize,
}

/// Whether `path` holds a sweep rather than a scenario: a `base` scenario or `[[axis]]` entries,
/// which no scenario has (`rig check` takes both).
pub fn is_sweep_file(path: &Path) -> bool {
    // The bounded reader: a FIFO or a device in place of a file is refused, never waited on.
    rig_contract::files::read_text(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .is_some_and(|t| t.contains_key("base") || t.contains_key("axis"))
}

/// Reads the sweep in `file`, applies `opts`' overrides and expands its matrix.
pub fn prepare(file: &Path, opts: &SweepOptions) -> Result<Prepared> {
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
    Ok(Prepared { file: f, cells, cases, jobs })
}

/// Writes each cell's scenario as `dir/cells/NAME.toml`, so any run can be flown again alone
/// (`rig sim cells/0007.toml`).
pub fn write_cells<'a>(dir: &Path, cells: impl IntoIterator<Item = (&'a str, &'a [u8])>) -> Result<()> {
    let cell_dir = dir.join("cells");
    std::fs::create_dir_all(&cell_dir).with_context(|| format!("cannot create {}", cell_dir.display()))?;
    for (name, toml) in cells {
        let p = cell_dir.join(format!("{name}.toml"));
        rig_contract::files::replace_file(&p, toml).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// `runs.csv`, `table.csv`, `table.md` and the plots of the runs made, into `dir`: what a sweep
/// and a merge of its shards both write (the same function, so the files are the same). Returns
/// the Markdown table and the files written.
pub fn write_outputs(
    dir: &Path,
    f: &SweepFile,
    cases: &[matrix::Case],
    places: &[matrix::Place],
    results: &[run::CellResult],
) -> Result<(String, Vec<PathBuf>)> {
    let mut files = vec![dir.join("runs.csv"), dir.join("table.csv"), dir.join("table.md")];
    report::write_runs_csv(f, places, cases, results, &files[0])?;
    let groups = report::groups(places, results);
    let per_group = cases.len() * f.seeds.list().len();
    let table_md = report::write_tables(f, &groups, per_group, dir)?;
    files.extend(report::write_plots(f, &groups, dir)?);
    Ok((table_md, files))
}

/// Refuses `dir` when it holds shards of a sharded sweep: an unsharded sweep's runs.csv would sit
/// beside shards a merge is meant to assemble (and the merge refuse it). Checked before `--force`
/// clears an earlier sweep's files too: shards are never the rig's to delete.
pub fn refuse_shards(dir: &Path) -> Result<()> {
    if let Some(k) = shards::layout::shard_folders(dir).first() {
        anyhow::bail!(
            "{} holds shards of a sharded sweep ({}): merge them with `rig sweep-merge {}`, or choose another --out",
            dir.display(),
            k.display(),
            dir.display()
        );
    }
    Ok(())
}

/// Runs the sweep in `file`.
pub fn sweep(file: &Path, opts: &SweepOptions, stop: &(dyn Fn() -> bool + Sync)) -> Result<SweepOutcome> {
    refuse_shards(&opts.out_dir)?;
    let Prepared { file: f, cells, cases, jobs } = prepare(file, opts)?;
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create the sweep folder {}", opts.out_dir.display()))?;
    let tomls: Vec<String> = cells.iter().map(|c| c.scenario.to_toml()).collect();
    write_cells(&opts.out_dir, cells.iter().zip(&tomls).map(|(c, t)| (c.name.as_str(), t.as_bytes())))?;
    drop(tomls);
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
    let expected = cells.len();
    // An interrupted sweep reports the runs it made.
    let done: Vec<(matrix::Cell, run::CellResult)> =
        cells.into_iter().zip(results).filter_map(|(c, r)| r.map(|r| (c, r))).collect();
    let (cells, results): (Vec<_>, Vec<_>) = done.into_iter().unzip();
    let places: Vec<matrix::Place> = cells.iter().map(matrix::Cell::place).collect();
    let (table_md, files) = write_outputs(&opts.out_dir, &f, &cases, &places, &results)?;
    Ok(outcome(&f, &cases, &places, results, expected, elapsed_s, jobs, table_md, files))
}

/// What the runs made say, for the command to print.
#[allow(clippy::too_many_arguments)]
pub(crate) fn outcome(
    f: &SweepFile,
    cases: &[matrix::Case],
    places: &[matrix::Place],
    results: Vec<run::CellResult>,
    expected: usize,
    elapsed_s: f64,
    jobs: usize,
    table_md: String,
    files: Vec<PathBuf>,
) -> SweepOutcome {
    let aborted = results.iter().filter(|r| r.status == run::Status::Interrupted).count();
    let width = matrix::name_width(f.run_count());
    let checks: Vec<(String, Vec<rig_metrics::verdict::Check>)> = places
        .iter()
        .zip(&results)
        .filter(|(_, r)| !r.checks.is_empty())
        .map(|(c, r)| {
            let name = matrix::cell_name(c.index, width);
            (format!("{} run {name} ({})", f.name, label(f, c, cases)), r.checks.clone())
        })
        .collect();
    SweepOutcome {
        verdicts_failed: results.iter().filter(|r| !r.failed_verdicts().is_empty()).count(),
        checks,
        runs: results.len(),
        failed: results.iter().filter(|r| r.status == run::Status::Failed).count(),
        diverged: results.iter().filter(|r| r.status == run::Status::Diverged).count(),
        interrupted: aborted > 0 || results.len() < expected,
        aborted,
        elapsed_s,
        throughput: results.len() as f64 / elapsed_s.max(1e-9),
        jobs,
        table_md,
        files,
    }
}

/// A run's axis values, uncertainty case and seed, as people read them.
fn label(f: &SweepFile, c: &matrix::Place, cases: &[matrix::Case]) -> String {
    let mut parts: Vec<String> =
        c.values.iter().enumerate().map(|(a, v)| format!("{}={}", f.axis[a].name, f.axis[a].values[*v].name)).collect();
    parts.push(format!("uncertainty={}", cases[c.uncertainty].name));
    parts.push(format!("seed={}", c.seed));
    parts.join(", ")
}

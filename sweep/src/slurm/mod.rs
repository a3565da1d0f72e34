//! `rig sweep FILE --slurm`: a sweep as a Slurm job array, one array task per shard, and a merge
//! job that runs when the array has ended.
//!
//! Everything lives in the sweep folder `OUT`, which must be on storage every node sees:
//! `OUT/slurm/array.sbatch` and `merge.sbatch` (the scripts), `plan.json` (what was asked),
//! `jobs.json` (what Slurm answered) and `logs/` (Slurm's `%A_%a.out`/`.err` files). An array task
//! runs `RIG sweep FILE --shard K/N --out OUT ...`, the shard from `SLURM_ARRAY_TASK_ID`, with
//! the very executable that submitted it (plug-in laws live in the user's own binary); the merge
//! job runs `RIG sweep-merge OUT`. [`query`] reads the tasks' states from `squeue` and
//! `scontrol`, which need no accounting database.
//!
//! Two places read the values this module writes, and each has its own syntax: `#SBATCH` lines
//! (sbatch's own word splitting, then Slurm's `%` file name patterns) and the shell. Every value
//! is checked against what both can carry and quoted for the one it goes into.

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};

use crate::config::{SweepFile, SweepMode};

mod query;
mod script;
mod submit;

pub use query::{
    JobState, Record, SQUEUE_FORMAT, SeenBy, State, Status, parse_scontrol, parse_squeue, parse_task_ids, query,
};
use script::*;
pub use script::{scripts, shell_quote};
pub use submit::{Client, parse_parsable, submit, write_files};

/// What `rig sweep --slurm` was asked for (the command line's options).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlurmOptions {
    /// Array tasks, one per shard (N >= 1).
    pub shards: usize,
    /// Tasks running at once (`%M`, M >= 1).
    pub max_parallel: usize,
    pub partition: Option<String>,
    pub account: Option<String>,
    /// Per task, in one of sbatch's forms (`30`, `1:30:00`, `2-12`, ...).
    pub time_limit: Option<String>,
    /// More `#SBATCH` lines, for both jobs: `#SBATCH --qos=long` or `--qos=long`.
    pub extra_sbatch: Vec<String>,
    /// Write and print the scripts, submit nothing (the caller acts on it).
    pub dry_run: bool,
    /// Overrides the file's mode.
    pub mode: Option<SweepMode>,
    /// Runs in flight in each task (sim and lockstep; 0: one per CPU of the task).
    pub jobs: Option<usize>,
    /// Overrides the file's duration, s.
    pub duration_s: Option<f64>,
    /// CPUs of each task (sim and lockstep; realtime takes a whole node).
    pub cpus_per_task: Option<usize>,
}

/// Everything the scripts are made from, as written to `OUT/slurm/plan.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub shards: usize,
    pub max_parallel: usize,
    /// The executable every task runs: the one that submitted (absolute).
    pub rig: PathBuf,
    pub sweep_file: PathBuf,
    /// The sweep folder (absolute).
    pub out: PathBuf,
    /// The sweep's name.
    pub name: String,
    /// Runs of the whole sweep.
    pub runs: u64,
    pub mode: SweepMode,
    pub duration_s: Option<f64>,
    /// `--jobs` of each task (none in realtime, where runs go one at a time).
    pub jobs: Option<usize>,
    /// `--cpus-per-task` (none in realtime, which takes the node: `--exclusive`).
    pub cpus_per_task: Option<usize>,
    pub exclusive: bool,
    pub partition: Option<String>,
    pub account: Option<String>,
    pub time_limit: Option<String>,
    /// Whole `#SBATCH ...` lines.
    pub extra_sbatch: Vec<String>,
}

/// What `sbatch` answered, as written to `OUT/slurm/jobs.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Jobs {
    pub array_job_id: u64,
    pub merge_job_id: u64,
    pub shards: usize,
    /// When the array was submitted, s since the Unix epoch.
    pub submitted_unix_s: f64,
    /// The cluster `sbatch --parsable` named, on a federation or multi-cluster setup.
    pub cluster: Option<String>,
}

/// The folder of this module's files in a sweep folder.
pub fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

impl Jobs {
    /// Reads `OUT/slurm/jobs.json`.
    pub fn load(out: &Path) -> Result<Self> {
        let path = slurm_dir(out).join("jobs.json");
        let text = rig_contract::files::read_text(&path)
            .with_context(|| format!("cannot read {} (was this sweep submitted with --slurm?)", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not the jobs file rig writes", path.display()))
    }
}

impl Plan {
    /// The plan of `sweep_file` into `out`, run by `rig`; reads and checks the sweep file.
    pub fn new(opts: &SlurmOptions, sweep_file: &Path, out: &Path, rig: &Path) -> Result<Self> {
        let f = SweepFile::load(sweep_file)?;
        Self::for_sweep(opts, &f, sweep_file, out, rig)
    }

    /// The plan of an already loaded sweep file.
    pub fn for_sweep(opts: &SlurmOptions, f: &SweepFile, sweep_file: &Path, out: &Path, rig: &Path) -> Result<Self> {
        if opts.shards == 0 {
            bail!("--shards: at least 1 (one array task per shard)");
        }
        if opts.max_parallel == 0 {
            bail!("--max-parallel: at least 1 (array tasks running at once)");
        }
        let runs = f.axis.iter().map(|a| a.values.len() as u64).product::<u64>() * f.case_count() * f.seeds.count();
        if opts.shards as u64 > runs {
            bail!("--shards {}: the sweep has {runs} runs, so some shards would be empty; at most {runs}", opts.shards);
        }
        let mode = opts.mode.unwrap_or(f.mode);
        if let Some(d) = opts.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            bail!("--duration: must be a positive number of seconds (got {d})");
        }
        let (jobs, cpus_per_task, exclusive) = resources(mode, opts, f.jobs)?;
        let abs = |p: &Path, what: &str| {
            std::path::absolute(p).with_context(|| format!("{what} {}: cannot make it absolute", p.display()))
        };
        let plan = Plan {
            shards: opts.shards,
            max_parallel: opts.max_parallel,
            rig: abs(rig, "the rig executable")?,
            sweep_file: abs(sweep_file, "the sweep file")?,
            out: abs(out, "--out")?,
            name: f.name.clone(),
            runs,
            mode,
            duration_s: opts.duration_s,
            jobs,
            cpus_per_task,
            exclusive,
            partition: opts.partition.clone(),
            account: opts.account.clone(),
            time_limit: opts.time_limit.clone(),
            extra_sbatch: opts.extra_sbatch.iter().map(|l| sbatch_line(l)).collect::<Result<_>>()?,
        };
        plan.check()?;
        Ok(plan)
    }

    /// Checks every value that goes into a script (also of a plan read back from `plan.json`).
    pub fn check(&self) -> Result<()> {
        for (what, p) in [("the rig executable", &self.rig), ("the sweep file", &self.sweep_file), ("--out", &self.out)]
        {
            let s = path_text(p, what)?;
            if !p.is_absolute() {
                bail!("{what} {s}: must be an absolute path (every node resolves it alone)");
            }
        }
        // The sweep folder is the job's working directory and the start of its log file names.
        // Slurm drops a backslash from those names and then expands none of the `%` patterns.
        if self.out.to_string_lossy().contains('\\') {
            bail!(
                "--out {}: Slurm cannot name log files under a path with a backslash; choose a folder without one",
                self.out.display()
            );
        }
        for (what, v) in [("--partition", &self.partition), ("--account", &self.account)] {
            if let Some(v) = v {
                plain_word(v, what)?;
            }
        }
        if let Some(t) = &self.time_limit {
            time_limit(t)?;
        }
        for l in &self.extra_sbatch {
            if sbatch_line(l)? != *l {
                bail!("extra sbatch line `{l}`: write it as `#SBATCH --option=value`");
            }
        }
        Ok(())
    }

    /// The array job's name: `rig-<sweep name>`, in characters every Slurm tool shows as they are.
    pub fn job_name(&self) -> String {
        let safe: String = self
            .name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') { c } else { '_' })
            .take(60)
            .collect();
        format!("rig-{safe}")
    }
}

/// `(jobs, cpus per task, exclusive)` of each array task.
fn resources(mode: SweepMode, opts: &SlurmOptions, file_jobs: usize) -> Result<(Option<usize>, Option<usize>, bool)> {
    match mode {
        // One rig per machine: two would measure each other, so the task takes the node and
        // the rig's own placement (attitude loop alone on its core) and RT settings apply.
        SweepMode::Realtime => {
            if opts.cpus_per_task.is_some() {
                bail!("--cpus-per-task: a realtime task takes a whole node (--exclusive); leave it out");
            }
            if opts.jobs.is_some_and(|j| j > 1) {
                bail!("--jobs: realtime runs go one at a time (two rigs would measure each other)");
            }
            Ok((None, None, true))
        }
        // A sim run keeps one CPU busy. A lockstep run is several processes (plant, loops,
        // recorder) that hand each step to the next and sleep meanwhile: one CPU's worth too.
        // So a task gets a CPU per run in flight, and is told its count: on a node without
        // cgroups the rig would otherwise count the node's cores, not the task's.
        SweepMode::Sim | SweepMode::Lockstep => {
            let jobs = opts.jobs.filter(|&j| j > 0);
            let (jobs, cpus) = match (jobs, opts.cpus_per_task) {
                (_, Some(0)) => bail!("--cpus-per-task: at least 1"),
                (Some(j), Some(c)) if j > c => {
                    bail!(
                        "--jobs {j} with --cpus-per-task {c}: more runs than CPUs would slow each other; raise the CPUs"
                    )
                }
                (Some(j), Some(c)) => (j, c),
                (Some(j), None) => (j, j),
                (None, Some(c)) => (c, c),
                // The parallelism is in the shards; a file's explicit `jobs` still sizes a task.
                (None, None) => (file_jobs.max(1), file_jobs.max(1)),
            };
            Ok((Some(jobs), Some(cpus), false))
        }
    }
}

#[cfg(test)]
mod tests;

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

/// The text of a path that goes into a script: UTF-8 and no control characters (a newline
/// would end a `#SBATCH` line or a shell word and start a line of its own).
fn path_text<'a>(p: &'a Path, what: &str) -> Result<&'a str> {
    let s = p.to_str().ok_or_else(|| anyhow!("{what} {}: the path is not UTF-8; rename it", p.display()))?;
    no_control(s, what)?;
    Ok(s)
}

fn no_control(s: &str, what: &str) -> Result<()> {
    if let Some(c) = s.chars().find(|c| c.is_control()) {
        bail!(
            "{what} `{}`: has the control character {c:?}, which would start a script line of its own",
            s.escape_debug()
        );
    }
    Ok(())
}

/// A partition or account name: Slurm's names are plain words.
fn plain_word(v: &str, what: &str) -> Result<()> {
    no_control(v, what)?;
    if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | ',' | '+' | '@')) {
        bail!("{what} `{v}`: a Slurm name is letters, digits and `_-.,+@`");
    }
    Ok(())
}

/// Checks a time limit against sbatch's forms: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S`,
/// or `UNLIMITED`/`INFINITE`.
fn time_limit(t: &str) -> Result<()> {
    let bad = || anyhow!("--time `{}`: use minutes, M:S, H:M:S, D-H, D-H:M, D-H:M:S or UNLIMITED", t.escape_debug());
    if matches!(t, "UNLIMITED" | "INFINITE") {
        return Ok(());
    }
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, t),
    };
    let digits = |s: &str| !s.is_empty() && s.len() <= 9 && s.bytes().all(|b| b.is_ascii_digit());
    if days.is_some_and(|d| !digits(d)) {
        return Err(bad());
    }
    let parts: Vec<&str> = rest.split(':').collect();
    if parts.len() > 3 || !parts.iter().all(|p| digits(p)) {
        return Err(bad());
    }
    Ok(())
}

/// Options the scripts set themselves: another value would break the plan (`--cpus-per-task`
/// would no longer match `--jobs`).
const OWN_OPTIONS: [&str; 14] = [
    "--array",
    "-a",
    "--dependency",
    "-d",
    "--output",
    "-o",
    "--error",
    "-e",
    "--chdir",
    "-D",
    "--cpus-per-task",
    "-c",
    "--wrap",
    "--parsable",
];

/// An extra line as the script has it: `#SBATCH --opt[=value]`, from that or a bare `--opt[=value]`.
fn sbatch_line(l: &str) -> Result<String> {
    no_control(l, "extra sbatch line")?;
    let opt = l.strip_prefix("#SBATCH").map_or(l, |r| r.trim_start()).trim_end();
    if !opt.starts_with('-') || opt.len() < 2 {
        bail!("extra sbatch line `{l}`: give an option, `#SBATCH --qos=long` or `--qos=long`");
    }
    // sbatch splits the line into words and takes every option in it (`--qos=a --array=0-99`).
    if let Some(own) = sbatch_words(opt).iter().find_map(|w| own_option(w)) {
        bail!("extra sbatch line `{l}`: {own} is set by rig itself (shards, logs, the merge's dependency, CPUs)");
    }
    Ok(format!("#SBATCH {opt}"))
}

/// The words of an `#SBATCH` line as sbatch splits them: at blanks, except inside quotes.
fn sbatch_words(opt: &str) -> Vec<String> {
    let (mut words, mut word, mut quote) = (vec![], String::new(), None);
    let mut chars = opt.chars();
    while let Some(c) = chars.next() {
        match (quote, c) {
            (None, ' ') => words.extend((!word.is_empty()).then(|| std::mem::take(&mut word))),
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (_, '\\') => word.extend(chars.next()),
            (_, c) => word.push(c),
        }
    }
    words.extend((!word.is_empty()).then_some(word));
    words
}

/// Short options of sbatch that take no value, so another may follow in the same word (`-Qa`).
const FLAGS: &str = "HhIkOQsuVvW";

/// Which of [`OWN_OPTIONS`] the word `w` sets, if it is an option that sets one: a long option
/// also abbreviated (sbatch takes `--arr` for `--array`), a short one with its value attached
/// (`-o/tmp/x`) or after flags in one word (`-Qa0-99`).
fn own_option(w: &str) -> Option<&'static str> {
    if let Some(long) = w.strip_prefix("--") {
        let name = long.split('=').next().unwrap_or(long);
        return OWN_OPTIONS
            .iter()
            .copied()
            .find(|o| o.strip_prefix("--").is_some_and(|o| o == name || (name.len() > 1 && o.starts_with(name))));
    }
    for c in w.strip_prefix('-')?.chars() {
        if let Some(own) = OWN_OPTIONS.iter().copied().find(|o| o.len() == 2 && o.ends_with(c)) {
            return Some(own);
        }
        if !FLAGS.contains(c) {
            return None;
        }
    }
    None
}

/// `s` as one sh word: single quotes, each `'` as `'\''`.
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// `s` as one word of an `#SBATCH` line (sbatch splits those itself): double quotes, with `"`
/// and `\` escaped. A `#` inside the quotes is no comment.
fn sbatch_quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', r"\\").replace('"', "\\\""))
}

/// A file name pattern with a literal path in front: `%` in the path is `%%`, Slurm's own escape.
fn log_pattern(dir: &Path, pattern: &str) -> String {
    format!("{}/{pattern}", dir.to_string_lossy().replace('%', "%%"))
}

/// The array script and the merge script of a plan.
pub fn scripts(plan: &Plan) -> Result<(String, String)> {
    plan.check()?;
    let out = plan.out.to_string_lossy();
    let logs = slurm_dir(&plan.out).join("logs");
    let common = vec![format!("#SBATCH --chdir={}", sbatch_quote(&out))];
    let mut tail = Vec::new();
    if let Some(p) = &plan.partition {
        tail.push(format!("#SBATCH --partition={p}"));
    }
    if let Some(a) = &plan.account {
        tail.push(format!("#SBATCH --account={a}"));
    }
    if let Some(t) = &plan.time_limit {
        tail.push(format!("#SBATCH --time={t}"));
    }
    tail.extend(plan.extra_sbatch.iter().cloned());

    let mut array = vec![
        "#!/bin/sh".to_string(),
        format!(
            "# rig sweep --slurm: the sweep `{}` ({} runs) as {} shards, one array task each, {} at a time;",
            plan.name.escape_debug(),
            plan.runs,
            plan.shards,
            plan.max_parallel
        ),
        "# the merge job (merge.sbatch, submitted with --dependency=afterany on this array) merges them.".into(),
        "# Re-run one shard: sbatch --array=K this-script".into(),
        format!("#SBATCH --job-name={}", plan.job_name()),
        format!("#SBATCH --array=0-{}%{}", plan.shards - 1, plan.max_parallel),
    ];
    array.extend(common.iter().cloned());
    array.push(format!("#SBATCH --output={}", sbatch_quote(&log_pattern(&logs, "%A_%a.out"))));
    array.push(format!("#SBATCH --error={}", sbatch_quote(&log_pattern(&logs, "%A_%a.err"))));
    array.push("#SBATCH --ntasks=1".into());
    if let Some(c) = plan.cpus_per_task {
        array.push(format!("#SBATCH --cpus-per-task={c}"));
    }
    if plan.exclusive {
        array.push("#SBATCH --exclusive".into());
        // The node's own limits (RLIMIT_RTPRIO, RLIMIT_MEMLOCK), not the login node's, which
        // sbatch would otherwise carry along and which forbid SCHED_FIFO and mlockall.
        array.push("#SBATCH --propagate=NONE".into());
    }
    array.extend(tail.iter().cloned());
    array.push("set -eu".into());
    array.push(format!("RIG={}", shell_quote(&plan.rig.to_string_lossy())));
    array.push(format!("SWEEP_FILE={}", shell_quote(&plan.sweep_file.to_string_lossy())));
    array.push(format!("OUT={}", shell_quote(&out)));
    array.push(format!("N={}", plan.shards));
    array.push("K=\"${SLURM_ARRAY_TASK_ID:?is not set: submit this script with sbatch}\"".into());
    array.push(
        "echo \"rig sweep: shard $K/$N on $(hostname), job ${SLURM_JOB_ID:-?} of array ${SLURM_ARRAY_JOB_ID:-?}\""
            .into(),
    );
    array.extend(on_every_node_checks(true));
    let mut cmd = String::from("\"$RIG\" sweep \"$SWEEP_FILE\" --shard \"$K/$N\" --out \"$OUT\"");
    cmd.push_str(&format!(" --mode {}", plan.mode.name()));
    if let Some(d) = plan.duration_s {
        cmd.push_str(&format!(" --duration {d}"));
    }
    if let Some(j) = plan.jobs {
        cmd.push_str(&format!(" --jobs {j}"));
    }
    if plan.mode == SweepMode::Realtime {
        // Logs are written to node-local storage while the rig flies, then copied to OUT.
        array.push(
            "SCRATCH=\"${SLURM_TMPDIR:-${TMPDIR:-/tmp}}/rig-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID}\"".into(),
        );
        array.push("mkdir -p \"$SCRATCH\"".into());
        array.push("status=0".into());
        array.push(format!("{cmd} --scratch \"$SCRATCH\" || status=$?"));
        // A failed task's scratch may hold the only copy of its logs.
        array.push("if [ \"$status\" -eq 0 ]; then rm -rf \"$SCRATCH\"; else echo \"rig sweep: exit $status; kept $SCRATCH on $(hostname)\" >&2; fi".into());
        array.push("exit \"$status\"".into());
    } else {
        array.push(format!("exec {cmd}"));
    }

    let mut merge = vec![
        "#!/bin/sh".to_string(),
        format!(
            "# rig sweep --slurm: merges the shards of the sweep `{}` once its array has ended.",
            plan.name.escape_debug()
        ),
        format!("#SBATCH --job-name={}-merge", plan.job_name()),
    ];
    merge.extend(common);
    merge.push(format!("#SBATCH --output={}", sbatch_quote(&log_pattern(&logs, "merge-%j.out"))));
    merge.push(format!("#SBATCH --error={}", sbatch_quote(&log_pattern(&logs, "merge-%j.err"))));
    merge.push("#SBATCH --ntasks=1".into());
    merge.push("#SBATCH --cpus-per-task=1".into());
    merge.extend(tail);
    merge.push("set -eu".into());
    merge.push(format!("RIG={}", shell_quote(&plan.rig.to_string_lossy())));
    merge.push(format!("OUT={}", shell_quote(&out)));
    merge.push("echo \"rig sweep-merge on $(hostname), job ${SLURM_JOB_ID:-?}\"".into());
    merge.extend(on_every_node_checks(false));
    merge.push("exec \"$RIG\" sweep-merge \"$OUT\"".into());
    Ok((array.join("\n") + "\n", merge.join("\n") + "\n"))
}

/// Lines that stop a task at once, saying why, when the node does not see the shared files.
fn on_every_node_checks(sweep_file: bool) -> Vec<String> {
    let mut l = vec![
        "[ -x \"$RIG\" ] || { echo \"rig sweep: $RIG is not an executable on $(hostname): put the rig on storage every node sees\" >&2; exit 2; }".to_string(),
    ];
    if sweep_file {
        l.push("[ -r \"$SWEEP_FILE\" ] || { echo \"rig sweep: $SWEEP_FILE cannot be read on $(hostname): put it on storage every node sees\" >&2; exit 2; }".into());
    }
    l
}

/// How the Slurm commands are run: the environment they get on top of this process's (a
/// `SLURM_CONF` of a test cluster, for one).
#[derive(Debug, Clone, Default)]
pub struct Client {
    pub env: Vec<(OsString, OsString)>,
}

impl Client {
    /// A client whose commands get `key=value` too.
    pub fn with_env(mut self, key: impl Into<OsString>, value: impl Into<OsString>) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        // Times as `2026-01-01T12:00:00` whatever the user's SLURM_TIME_FORMAT says.
        c.env("SLURM_TIME_FORMAT", "standard");
        c.envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// Runs `program args`; its stdout, or an error that names it and quotes its stderr.
    /// `absent` is a stderr text that means "no such job" (an empty answer, not a failure).
    fn run(&self, program: &str, args: &[&OsStr], absent: Option<&str>) -> Result<String> {
        let shown = || {
            let a: Vec<String> = args.iter().map(|a| a.to_string_lossy().into_owned()).collect();
            format!("{program} {}", a.join(" "))
        };
        let out = self.command(program).args(args).output().map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                anyhow!("{program} not found: is this a Slurm login node? (Slurm's commands must be on PATH)")
            } else {
                anyhow!("cannot run {}: {e}", shown())
            }
        })?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !out.status.success() {
            if absent.is_some_and(|a| stderr.contains(a)) {
                return Ok(String::new());
            }
            bail!("{} failed ({}): {}", shown(), out.status, stderr.trim());
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }
}

/// Writes `OUT/slurm/` (plan, scripts, logs folder) and returns the two scripts' paths.
pub fn write_files(plan: &Plan) -> Result<(PathBuf, PathBuf)> {
    let (array, merge) = scripts(plan)?;
    let dir = slurm_dir(&plan.out);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let write = |name: &str, text: &[u8]| {
        let p = dir.join(name);
        rig_contract::files::replace_file(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        Ok::<_, anyhow::Error>(p)
    };
    write("plan.json", &serde_json::to_vec_pretty(plan)?)?;
    Ok((write("array.sbatch", array.as_bytes())?, write("merge.sbatch", merge.as_bytes())?))
}

/// Submits the plan: writes `OUT/slurm/`, `sbatch --parsable` the array, then the merge job
/// with `--dependency=afterany:<array>` (it runs however the tasks end: the merge names what is
/// missing), and writes `jobs.json`.
pub fn submit(client: &Client, plan: &Plan) -> Result<Jobs> {
    let jobs_file = slurm_dir(&plan.out).join("jobs.json");
    if let Ok(old) = Jobs::load(&plan.out) {
        bail!(
            "{} exists: this folder was submitted already (array job {}); choose another --out, or cancel that \
             job and remove {} first",
            jobs_file.display(),
            old.array_job_id,
            slurm_dir(&plan.out).display()
        );
    }
    let (array, merge) = write_files(plan)?;
    let submitted_unix_s = unix_now();
    let (array_job_id, cluster) =
        parse_parsable(&client.run("sbatch", &[OsStr::new("--parsable"), array.as_os_str()], None)?)?;
    let dependency = format!("--dependency=afterany:{array_job_id}");
    let merge_job_id =
        match client.run("sbatch", &[OsStr::new("--parsable"), OsStr::new(&dependency), merge.as_os_str()], None) {
            Ok(text) => parse_parsable(&text)?.0,
            Err(e) => {
                return Err(e.context(format!(
                    "the array job {array_job_id} is submitted, its merge job is not: merge when it ends with \
                 `rig sweep-merge {}`, or `scancel {array_job_id}`",
                    plan.out.display()
                )));
            }
        };
    let jobs = Jobs { array_job_id, merge_job_id, shards: plan.shards, submitted_unix_s, cluster };
    rig_contract::files::replace_file(&jobs_file, &serde_json::to_vec_pretty(&jobs)?).with_context(|| {
        format!("cannot write {} (jobs {array_job_id} and {merge_job_id} are submitted)", jobs_file.display())
    })?;
    Ok(jobs)
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `sbatch --parsable`'s answer: `ID` or `ID;CLUSTER`.
pub fn parse_parsable(text: &str) -> Result<(u64, Option<String>)> {
    let line = text.lines().map(str::trim).rfind(|l| !l.is_empty()).unwrap_or("");
    let (id, cluster) = match line.split_once(';') {
        Some((id, c)) => (id, Some(c.to_string())),
        None => (line, None),
    };
    let id = id.parse().map_err(|_| anyhow!("sbatch answered `{}`, not a job id", text.trim()))?;
    Ok((id, cluster))
}

/// A job's state as Slurm names it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    Pending,
    Running,
    Suspended,
    Completing,
    Completed,
    Cancelled,
    Failed,
    Timeout,
    OutOfMemory,
    NodeFail,
    Preempted,
    BootFail,
    Deadline,
    /// Another of Slurm's states, as it names it.
    Other(String),
    /// Neither `squeue` nor `scontrol` knows it: aged out of slurmctld's memory (`MinJobAge`),
    /// or, for an array task, cancelled before it started (Slurm keeps no record of those).
    Unknown,
}

impl State {
    /// From `squeue %T` or `scontrol`'s `JobState=` (`CANCELLED` may come as `CANCELLED+`).
    pub fn parse(s: &str) -> Self {
        let word = s.split_whitespace().next().unwrap_or("").trim_end_matches('+');
        match word {
            "PENDING" => Self::Pending,
            "RUNNING" => Self::Running,
            "SUSPENDED" => Self::Suspended,
            "COMPLETING" => Self::Completing,
            "COMPLETED" => Self::Completed,
            "CANCELLED" => Self::Cancelled,
            "FAILED" => Self::Failed,
            "TIMEOUT" => Self::Timeout,
            "OUT_OF_MEMORY" => Self::OutOfMemory,
            "NODE_FAIL" => Self::NodeFail,
            "PREEMPTED" => Self::Preempted,
            "BOOT_FAIL" => Self::BootFail,
            "DEADLINE" => Self::Deadline,
            "" => Self::Unknown,
            other => Self::Other(other.to_string()),
        }
    }

    /// Still to run or running: Slurm will say more later.
    pub fn is_active(&self) -> bool {
        match self {
            Self::Pending | Self::Running | Self::Suspended | Self::Completing => true,
            // REQUEUED, CONFIGURING, RESIZING, SIGNALING, STAGE_OUT, ...: on the way somewhere.
            Self::Other(_) => true,
            _ => false,
        }
    }
}

/// Where a state was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeenBy {
    Squeue,
    Scontrol,
    Neither,
}

/// One job's (or array task's) state and what Slurm says with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobState {
    pub state: State,
    /// The task's own job id (an array task has one besides the array's).
    pub job_id: Option<u64>,
    /// Why it waits or how it ended (`Dependency`, `JobArrayTaskLimit`, `JobLaunchFailure`...).
    pub reason: Option<String>,
    /// `exit:signal`, from `scontrol`.
    pub exit_code: Option<String>,
    pub start_time: Option<String>,
    pub end_time: Option<String>,
    pub nodes: Option<String>,
    pub seen_by: SeenBy,
}

impl JobState {
    fn unknown() -> Self {
        JobState {
            state: State::Unknown,
            job_id: None,
            reason: None,
            exit_code: None,
            start_time: None,
            end_time: None,
            nodes: None,
            seen_by: SeenBy::Neither,
        }
    }
}

/// Every array task's state (index = shard) and the merge job's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub tasks: Vec<JobState>,
    pub merge: JobState,
}

/// The `squeue` output format [`parse_squeue`] reads: job id, array job id, array task id, state,
/// start, end, nodes, reason (last: it is free text).
pub const SQUEUE_FORMAT: &str = "%A|%F|%K|%T|%S|%e|%N|%r";

/// The states of the jobs' tasks and merge job: `squeue` (every state slurmctld still holds),
/// then `scontrol show job` for what squeue did not list. What neither knows is
/// [`State::Unknown`]: the shard folders say more then.
pub fn query(client: &Client, jobs: &Jobs) -> Result<Status> {
    if jobs.shards as u64 > crate::config::MAX_RUNS {
        bail!("jobs.json: {} shards is more than a sweep's {} runs", jobs.shards, crate::config::MAX_RUNS);
    }
    let ids = format!("{},{}", jobs.array_job_id, jobs.merge_job_id);
    let squeue = client.run(
        "squeue",
        &["-h", "-r", "-t", "all", "-j", ids.as_str(), "-o", SQUEUE_FORMAT].map(OsStr::new),
        Some("Invalid job id"),
    )?;
    let mut status = Status { tasks: vec![JobState::unknown(); jobs.shards], merge: JobState::unknown() };
    for r in parse_squeue(&squeue) {
        place(&mut status, jobs, r, SeenBy::Squeue);
    }
    let missing = |s: &Status| s.tasks.iter().any(|t| t.seen_by == SeenBy::Neither);
    if missing(&status) {
        let text = client.run(
            "scontrol",
            &["-o", "show", "job", jobs.array_job_id.to_string().as_str()].map(OsStr::new),
            Some("not found"),
        )?;
        for r in parse_scontrol(&text) {
            place(&mut status, jobs, r, SeenBy::Scontrol);
        }
    }
    if status.merge.seen_by == SeenBy::Neither {
        let text = client.run(
            "scontrol",
            &["-o", "show", "job", jobs.merge_job_id.to_string().as_str()].map(OsStr::new),
            Some("not found"),
        )?;
        for r in parse_scontrol(&text) {
            place(&mut status, jobs, r, SeenBy::Scontrol);
        }
    }
    Ok(status)
}

/// One record of `squeue` or `scontrol`: a job, an array task, or an array's still pending tasks.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub job_id: Option<u64>,
    pub array_job_id: Option<u64>,
    /// The array tasks it stands for (one; several for a pending range like `2-3%2`).
    pub tasks: Vec<usize>,
    pub state: State,
    pub reason: Option<String>,
    pub exit_code: Option<String>,
    pub start_time: Option<String>,
    pub end_time: Option<String>,
    pub nodes: Option<String>,
}

fn place(status: &mut Status, jobs: &Jobs, r: Record, seen_by: SeenBy) {
    let state = |r: &Record| JobState {
        state: r.state.clone(),
        job_id: r.job_id,
        reason: r.reason.clone(),
        exit_code: r.exit_code.clone(),
        start_time: r.start_time.clone(),
        end_time: r.end_time.clone(),
        nodes: r.nodes.clone(),
        seen_by,
    };
    if r.array_job_id == Some(jobs.array_job_id) && !r.tasks.is_empty() {
        for &t in &r.tasks {
            // squeue's word stands: scontrol only fills in what it did not list.
            if let Some(slot) = status.tasks.get_mut(t)
                && slot.seen_by == SeenBy::Neither
            {
                *slot = state(&r);
            }
        }
    } else if r.job_id == Some(jobs.merge_job_id) && status.merge.seen_by == SeenBy::Neither {
        status.merge = state(&r);
    }
}

/// `None` for Slurm's words for nothing.
fn field(s: &str) -> Option<String> {
    let s = s.trim();
    (!matches!(s, "" | "N/A" | "(null)" | "None" | "NONE" | "Unknown")).then(|| s.to_string())
}

/// Array task ids: `3`, or a pending range `0-1,3,5-9:2%2` (the `%` throttle is dropped).
pub fn parse_task_ids(s: &str) -> Vec<usize> {
    let s = s.split('%').next().unwrap_or("");
    let mut ids = Vec::new();
    for part in s.split(',').filter(|p| !p.is_empty()) {
        let (range, step) = match part.split_once(':') {
            Some((r, st)) => (r, st.parse::<usize>().unwrap_or(0)),
            None => (part, 1),
        };
        let bounds = match range.split_once('-') {
            Some((a, b)) => a.parse::<usize>().ok().zip(b.parse::<usize>().ok()),
            None => range.parse::<usize>().ok().map(|a| (a, a)),
        };
        // A hostile or mangled range must not make a huge list: an array has at most the sweep's runs.
        if let Some((a, b)) = bounds
            && step > 0
            && a <= b
            && b - a <= crate::config::MAX_RUNS as usize
        {
            ids.extend((a..=b).step_by(step));
        }
    }
    ids
}

/// Lines of `squeue -h -r -o` [`SQUEUE_FORMAT`].
pub fn parse_squeue(text: &str) -> Vec<Record> {
    text.lines()
        .filter_map(|line| {
            let f: Vec<&str> = line.splitn(8, '|').collect();
            if f.len() < 8 {
                return None;
            }
            let job_id = f[0].trim().parse().ok();
            let array_job_id = f[1].trim().parse().ok();
            // A job that is no array task has `N/A` here; its array job id is its own.
            let tasks = if f[2].trim() == "N/A" { vec![] } else { parse_task_ids(f[2].trim()) };
            Some(Record {
                job_id,
                array_job_id: if tasks.is_empty() { None } else { array_job_id },
                tasks,
                state: State::parse(f[3]),
                start_time: field(f[4]),
                end_time: field(f[5]),
                nodes: field(f[6]),
                reason: field(f[7]),
                exit_code: None,
            })
        })
        .collect()
}

/// The `Key=Value` pairs of one `scontrol -o show job` line. Values may hold spaces (a working
/// directory, a command): a word that does not start a `Key=` continues the value before it, and
/// the first of a key stands (the fields read here come before any path a user names).
fn scontrol_pairs(line: &str) -> Vec<(&str, String)> {
    let mut pairs: Vec<(&str, String)> = Vec::new();
    for word in line.split(' ') {
        let key = word.split_once('=').map(|(k, _)| k).filter(|k| {
            k.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                && k.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '/' | ':' | '.'))
        });
        match (key, pairs.last_mut()) {
            (Some(k), _) => pairs.push((k, word[k.len() + 1..].to_string())),
            (None, Some((_, v))) => {
                v.push(' ');
                v.push_str(word);
            }
            (None, None) => {}
        }
    }
    pairs
}

/// Records of `scontrol -o show job ID` (one line per job or array task).
pub fn parse_scontrol(text: &str) -> Vec<Record> {
    text.lines()
        .filter(|l| l.starts_with("JobId="))
        .map(|line| {
            let pairs = scontrol_pairs(line);
            let get = |k: &str| pairs.iter().find(|(key, _)| *key == k).map(|(_, v)| v.as_str());
            let tasks = get("ArrayTaskId").map(parse_task_ids).unwrap_or_default();
            Record {
                job_id: get("JobId").and_then(|v| v.parse().ok()),
                array_job_id: if tasks.is_empty() { None } else { get("ArrayJobId").and_then(|v| v.parse().ok()) },
                tasks,
                state: State::parse(get("JobState").unwrap_or("")),
                reason: get("Reason").and_then(field),
                exit_code: get("ExitCode").and_then(field),
                start_time: get("StartTime").and_then(field),
                end_time: get("EndTime").and_then(field),
                nodes: get("NodeList").and_then(field),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SWEEP: &str = r#"
name = "tiny sweep"
base = "../scenarios/default.toml"
seeds = 4
[uncertainty]
corners = ["nominal", "worst"]
[[axis]]
name = "controller"
[[axis.values]]
name = "CSMC"
[[axis.values]]
name = "again"
"#;

    fn sweep(extra: &str) -> SweepFile {
        toml::from_str(&format!("{extra}\n{SWEEP}")).unwrap()
    }

    fn opts() -> SlurmOptions {
        SlurmOptions { shards: 4, max_parallel: 2, ..Default::default() }
    }

    fn plan_at(o: &SlurmOptions, f: &SweepFile, out: &str, rig: &str) -> Result<Plan> {
        Plan::for_sweep(o, f, Path::new("/shared/sweeps/tiny.toml"), Path::new(out), Path::new(rig))
    }

    fn plan(o: &SlurmOptions) -> Result<Plan> {
        plan_at(o, &sweep(""), "/shared/out", "/shared/bin/rig")
    }

    #[test]
    fn the_array_has_a_task_per_shard_and_a_cpu_per_run_in_flight() {
        let p = plan(&opts()).unwrap();
        assert_eq!(p.runs, 16);
        let (array, merge) = scripts(&p).unwrap();
        assert!(array.contains("\n#SBATCH --array=0-3%2\n"), "{array}");
        assert!(array.contains("\n#SBATCH --cpus-per-task=1\n"), "{array}");
        assert!(!array.contains("--exclusive"), "{array}");
        assert!(array.contains("\n#SBATCH --job-name=rig-tiny_sweep\n"), "{array}");
        assert!(array.contains(r#"#SBATCH --output="/shared/out/slurm/logs/%A_%a.out""#), "{array}");
        assert!(
            array.ends_with(
                "exec \"$RIG\" sweep \"$SWEEP_FILE\" --shard \"$K/$N\" --out \"$OUT\" --mode sim --jobs 1\n"
            )
        );
        assert!(merge.contains("\n#SBATCH --cpus-per-task=1\n") && !merge.contains("--array"), "{merge}");
        assert!(merge.ends_with("exec \"$RIG\" sweep-merge \"$OUT\"\n"), "{merge}");
        let o = SlurmOptions { jobs: Some(3), mode: Some(SweepMode::Lockstep), duration_s: Some(2.5), ..opts() };
        let (array, _) = scripts(&plan(&o).unwrap()).unwrap();
        assert!(array.contains("\n#SBATCH --cpus-per-task=3\n"), "{array}");
        assert!(array.contains("--mode lockstep --duration 2.5 --jobs 3\n"), "{array}");
        let (array, _) = scripts(&plan(&SlurmOptions { cpus_per_task: Some(4), ..opts() }).unwrap()).unwrap();
        assert!(array.contains("--cpus-per-task=4\n") && array.contains("--jobs 4\n"), "{array}");
        let p = plan_at(&opts(), &sweep("jobs = 2"), "/o", "/r").unwrap();
        assert_eq!((p.jobs, p.cpus_per_task), (Some(2), Some(2)));
        let e = plan(&SlurmOptions { jobs: Some(4), cpus_per_task: Some(2), ..opts() }).unwrap_err();
        assert!(e.to_string().contains("--jobs 4 with --cpus-per-task 2"), "{e}");
    }

    #[test]
    fn a_realtime_task_takes_a_node_and_flies_into_node_local_scratch() {
        let p = plan(&SlurmOptions { mode: Some(SweepMode::Realtime), ..opts() }).unwrap();
        let (array, _) = scripts(&p).unwrap();
        assert!(array.contains("\n#SBATCH --exclusive\n#SBATCH --propagate=NONE\n"), "{array}");
        assert!(!array.contains("--cpus-per-task") && !array.contains("--jobs"), "{array}");
        assert!(
            array.contains(
                "SCRATCH=\"${SLURM_TMPDIR:-${TMPDIR:-/tmp}}/rig-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID}\""
            ),
            "{array}"
        );
        assert!(array.contains("--mode realtime --scratch \"$SCRATCH\" || status=$?"), "{array}");
        let e = plan(&SlurmOptions { mode: Some(SweepMode::Realtime), cpus_per_task: Some(2), ..opts() });
        assert!(e.unwrap_err().to_string().contains("whole node"));
        let e = plan_at(&opts(), &sweep("mode = \"realtime\""), "/o", "/r").unwrap();
        assert!(e.exclusive);
    }

    #[test]
    fn partition_account_time_and_extra_lines_pass_through_to_both_jobs() {
        let o = SlurmOptions {
            partition: Some("long,gpu".into()),
            account: Some("lab-42".into()),
            time_limit: Some("1-12:00".into()),
            extra_sbatch: vec![
                "#SBATCH --qos=high".into(),
                "--mem-per-cpu=2G".into(),
                "--constraint=\"avx2&rt\"".into(),
            ],
            ..opts()
        };
        let (array, merge) = scripts(&plan(&o).unwrap()).unwrap();
        for s in [&array, &merge] {
            assert!(
                s.contains(
                    "#SBATCH --partition=long,gpu\n#SBATCH --account=lab-42\n#SBATCH --time=1-12:00\n\
                     #SBATCH --qos=high\n#SBATCH --mem-per-cpu=2G\n#SBATCH --constraint=\"avx2&rt\"\n"
                ),
                "{s}"
            );
        }
    }

    #[test]
    fn values_that_would_inject_lines_or_break_the_plan_are_refused() {
        let bad = |o: SlurmOptions, says: &str| {
            let e = plan(&o).unwrap_err().to_string();
            assert!(e.contains(says), "{e}");
        };
        bad(SlurmOptions { shards: 0, ..opts() }, "--shards: at least 1");
        bad(SlurmOptions { max_parallel: 0, ..opts() }, "--max-parallel: at least 1");
        bad(SlurmOptions { shards: 17, ..opts() }, "the sweep has 16 runs");
        bad(SlurmOptions { partition: Some("a\n#SBATCH --x".into()), ..opts() }, "control character");
        bad(SlurmOptions { account: Some("a b".into()), ..opts() }, "a Slurm name");
        bad(SlurmOptions { time_limit: Some("1:2:3:4".into()), ..opts() }, "--time");
        bad(SlurmOptions { time_limit: Some("soon".into()), ..opts() }, "--time");
        bad(SlurmOptions { extra_sbatch: vec!["--qos=a\necho pwned".into()], ..opts() }, "control character");
        bad(SlurmOptions { extra_sbatch: vec!["echo pwned".into()], ..opts() }, "give an option");
        // Passed on as it is (sbatch judges it), without cutting a character in two.
        plan(&SlurmOptions { extra_sbatch: vec!["-é".into()], ..opts() }).unwrap();
        bad(SlurmOptions { extra_sbatch: vec!["#SBATCH --array=0-99".into()], ..opts() }, "set by rig itself");
        bad(SlurmOptions { extra_sbatch: vec!["-o/tmp/x".into()], ..opts() }, "-o is set by rig itself");
        bad(SlurmOptions { extra_sbatch: vec!["--arr=1".into()], ..opts() }, "--array is set by rig itself");
        bad(SlurmOptions { extra_sbatch: vec!["#SBATCH -c 8".into()], ..opts() }, "-c is set by rig itself");
        // Issue 26: every spelling of what the rig sets, however the line puts it, by name.
        for (line, own) in [
            ("--array=0-99", "--array"),
            ("--array 0-99", "--array"),
            ("#SBATCH   --array 0-99", "--array"),
            ("-a 0-99", "-a"),
            ("-a0-99", "-a"),
            ("-Qa0-99", "-a"),
            ("--qos=long --array=0-99", "--array"),
            ("--qos=\"a b\" -a 3", "-a"),
            ("--dep=afterok:1", "--dependency"),
            ("-d afterok:1", "-d"),
            ("--chdir=/", "--chdir"),
            ("-D /", "-D"),
            ("--output=/tmp/o", "--output"),
            ("-o /tmp/o", "-o"),
            ("--error /tmp/e", "--error"),
            ("-e/tmp/e", "-e"),
            ("--wrap=true", "--wrap"),
        ] {
            bad(SlurmOptions { extra_sbatch: vec![line.into()], ..opts() }, &format!("{own} is set by rig itself"));
        }
        // Values are no options, and options of the rig's only in a quoted value are no options.
        for line in ["--qos=long", "--comment=\"-a --array\"", "-J a-d", "--exclusive", "-Q", "--mem=4G"] {
            plan(&SlurmOptions { extra_sbatch: vec![line.into()], ..opts() }).unwrap();
        }
        bad(SlurmOptions { duration_s: Some(-1.0), ..opts() }, "--duration");
        for t in ["30", "1:30", "1:30:00", "2-12", "2-12:30", "2-12:30:00", "UNLIMITED"] {
            time_limit(t).unwrap();
        }
        let e = plan_at(&opts(), &sweep(""), "/shared/a\\b", "/r").unwrap_err();
        assert!(e.to_string().contains("backslash"), "{e}");
        let e = plan_at(&opts(), &sweep(""), "/shared/a\nb", "/r").unwrap_err();
        assert!(e.to_string().contains("control character"), "{e}");
        let e = plan_at(&opts(), &sweep(""), "/o", "/bin/ri\rg").unwrap_err();
        assert!(e.to_string().contains("control character"), "{e}");
    }

    /// What sh makes of the script's assignments, for a hostile path.
    #[test]
    fn hostile_paths_reach_the_shell_as_they_are() {
        let hostile = "/shared/it's a \"sweep\" $HOME `id` %A #1 ; rm -rf";
        let p = plan_at(&opts(), &sweep(""), &format!("{hostile}/out"), &format!("{hostile}/rig")).unwrap();
        let (array, merge) = scripts(&p).unwrap();
        let assignments: String =
            array.lines().filter(|l| l.starts_with("RIG=") || l.starts_with("OUT=")).collect::<Vec<_>>().join("\n");
        let out = Command::new("sh")
            .arg("-c")
            .arg(format!("{assignments}\nprintf '%s\\n' \"$RIG\" \"$OUT\""))
            .output()
            .unwrap();
        assert_eq!(String::from_utf8(out.stdout).unwrap(), format!("{hostile}/rig\n{hostile}/out\n"));
        // sbatch's own quoting, and `%` doubled in the log file names (Slurm's escape for it).
        let chdir = format!("#SBATCH --chdir=\"{}/out\"", hostile.replace('"', "\\\""));
        assert!(array.contains(&chdir) && merge.contains(&chdir), "{array}");
        assert!(array.contains("%%A #1 ; rm -rf/out/slurm/logs/%A_%a.err\""), "{array}");
        // A plan read back from plan.json is the same plan.
        let back: Plan = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn sbatch_parsable_answers() {
        assert_eq!(parse_parsable("1234\n").unwrap(), (1234, None));
        assert_eq!(parse_parsable("77;cluster2\n").unwrap(), (77, Some("cluster2".into())));
        assert!(parse_parsable("sbatch: error: Batch job submission failed").is_err());
    }

    #[test]
    fn task_id_ranges_expand() {
        assert_eq!(parse_task_ids("3"), vec![3]);
        assert_eq!(parse_task_ids("0-1,3%2"), vec![0, 1, 3]);
        assert_eq!(parse_task_ids("1-7:3"), vec![1, 4, 7]);
        assert_eq!(parse_task_ids("0-99999999999"), Vec::<usize>::new());
        assert_eq!(parse_task_ids("N/A"), Vec::<usize>::new());
    }

    // Captured from Slurm 22.05.8 (Debian 12), with `-o` SQUEUE_FORMAT: array 15 (0-3%2, its
    // working directory a path with `JobState=FAILED` in it) and its afterany merge job 16;
    // task 2 cancelled while pending (it leaves no record), then task 0 while running.
    const SQUEUE_PENDING: &str = include_str!("slurm/captured/pending.txt");
    const SQUEUE_DONE: &str = include_str!("slurm/captured/done.txt");
    const SCONTROL: &str = include_str!("slurm/captured/scontrol.txt");
    const SCONTROL_MERGE: &str = include_str!("slurm/captured/merge.txt");
    // Array 19 (0-4%1): task 0 running, 2 cancelled while pending, the rest a pending range.
    const SCONTROL_RANGE: &str = include_str!("slurm/captured/range.txt");

    fn jobs(array: u64, merge: u64) -> Jobs {
        Jobs { array_job_id: array, merge_job_id: merge, shards: 4, submitted_unix_s: 0.0, cluster: None }
    }

    fn status(squeue: &str, scontrol: &str, j: &Jobs) -> Status {
        let mut s = Status { tasks: vec![JobState::unknown(); j.shards], merge: JobState::unknown() };
        parse_squeue(squeue).into_iter().for_each(|r| place(&mut s, j, r, SeenBy::Squeue));
        parse_scontrol(scontrol).into_iter().for_each(|r| place(&mut s, j, r, SeenBy::Scontrol));
        s
    }

    #[test]
    fn squeue_lines_give_each_task_and_the_merge_job() {
        let s = status(SQUEUE_PENDING, "", &jobs(15, 16));
        let states: Vec<State> = s.tasks.iter().map(|t| t.state.clone()).collect();
        assert_eq!(states, [State::Running, State::Running, State::Pending, State::Pending]);
        assert_eq!(s.tasks[0].job_id, Some(17));
        assert_eq!(s.tasks[2].reason.as_deref(), Some("JobArrayTaskLimit"));
        assert_eq!(s.tasks[1].end_time, None, "a running task's end is NONE");
        assert_eq!(s.tasks[1].start_time.as_deref(), Some("2026-12-17T11:27:57"));
        assert_eq!((s.merge.state.clone(), s.merge.reason.as_deref()), (State::Pending, Some("Dependency")));
        let s = status(SQUEUE_DONE, "", &jobs(15, 16));
        assert_eq!(s.tasks[0].state, State::Cancelled);
        assert_eq!(s.tasks[2], JobState::unknown(), "a task cancelled while pending leaves no record");
        assert_eq!(s.tasks[3].end_time.as_deref(), Some("2026-12-17T11:28:01"));
        assert_eq!(
            (s.merge.state.clone(), s.merge.start_time.as_deref()),
            (State::Completed, Some("2026-12-17T11:28:02"))
        );
        assert!(!s.merge.state.is_active() && s.tasks.iter().all(|t| !t.state.is_active()));
    }

    #[test]
    fn scontrol_fills_in_what_squeue_did_not_list_and_paths_do_not_fool_it() {
        let s = status("", &format!("{SCONTROL}{SCONTROL_MERGE}"), &jobs(15, 16));
        assert_eq!(s.tasks[3].state, State::Completed, "the JobState= inside a path is not the job's");
        assert_eq!(s.tasks[3].exit_code.as_deref(), Some("0:0"));
        assert_eq!(s.tasks[3].seen_by, SeenBy::Scontrol);
        assert_eq!(s.tasks[0].state, State::Cancelled);
        assert_eq!(s.tasks[0].exit_code.as_deref(), Some("0:15"));
        assert_eq!(s.tasks[2].state, State::Unknown);
        assert_eq!(s.merge.state, State::Completed);
        let pairs = scontrol_pairs(SCONTROL.lines().next().unwrap());
        let workdir = pairs.iter().find(|(k, _)| *k == "WorkDir").unwrap();
        assert_eq!(workdir.1, "/shared/sweeps/w d", "a path with a `Key=` in it is cut there, after the fields read");
        // squeue's word stands over scontrol's.
        let s = status("17|15|0|RUNNING|2026-12-17T11:27:57|NONE|rignode|None\n", SCONTROL, &jobs(15, 16));
        assert_eq!((s.tasks[0].state.clone(), s.tasks[0].seen_by), (State::Running, SeenBy::Squeue));
        // A pending range stands for each of its tasks.
        let s = status("", SCONTROL_RANGE, &Jobs { shards: 5, ..jobs(19, 99) });
        let states: Vec<State> = s.tasks.iter().map(|t| t.state.clone()).collect();
        assert_eq!(states, [State::Running, State::Pending, State::Unknown, State::Pending, State::Pending]);
        assert_eq!(s.tasks[1].reason.as_deref(), Some("JobArrayTaskLimit"));
    }

    #[test]
    fn states_are_read_as_slurm_names_them() {
        assert_eq!(State::parse("CANCELLED by 0"), State::Cancelled);
        assert_eq!(State::parse("CANCELLED+"), State::Cancelled);
        assert_eq!(State::parse("OUT_OF_MEMORY"), State::OutOfMemory);
        assert_eq!(State::parse("REQUEUED"), State::Other("REQUEUED".into()));
        assert!(State::parse("COMPLETING").is_active() && !State::parse("TIMEOUT").is_active());
        assert!(parse_squeue("garbage\n\n1|2\n").is_empty());
        assert!(parse_scontrol("Job 6_2 not found\n").is_empty());
    }
}

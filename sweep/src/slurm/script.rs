//! The batch scripts: every value checked for what `#SBATCH` lines and the shell can carry, and quoted for the one it goes into.

use super::*;

/// The text of a path that goes into a script: UTF-8 and no control characters (a newline
/// would end a `#SBATCH` line or a shell word and start a line of its own).
pub(super) fn path_text<'a>(p: &'a Path, what: &str) -> Result<&'a str> {
    let s = p.to_str().ok_or_else(|| anyhow!("{what} {}: the path is not UTF-8; rename it", p.display()))?;
    no_control(s, what)?;
    Ok(s)
}

pub(super) fn no_control(s: &str, what: &str) -> Result<()> {
    if let Some(c) = s.chars().find(|c| c.is_control()) {
        bail!(
            "{what} `{}`: has the control character {c:?}, which would start a script line of its own",
            s.escape_debug()
        );
    }
    Ok(())
}

/// A partition or account name: Slurm's names are plain words.
pub(super) fn plain_word(v: &str, what: &str) -> Result<()> {
    no_control(v, what)?;
    if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | ',' | '+' | '@')) {
        bail!("{what} `{v}`: a Slurm name is letters, digits and `_-.,+@`");
    }
    Ok(())
}

/// Checks a time limit against sbatch's forms: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S`,
/// or `UNLIMITED`/`INFINITE`.
pub(super) fn time_limit(t: &str) -> Result<()> {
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
pub(super) const OWN_OPTIONS: [&str; 14] = [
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
pub(super) fn sbatch_line(l: &str) -> Result<String> {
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
pub(super) fn sbatch_words(opt: &str) -> Vec<String> {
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
pub(super) const FLAGS: &str = "HhIkOQsuVvW";

/// Which of [`OWN_OPTIONS`] the word `w` sets, if it is an option that sets one: a long option
/// also abbreviated (sbatch takes `--arr` for `--array`), a short one with its value attached
/// (`-o/tmp/x`) or after flags in one word (`-Qa0-99`).
pub(super) fn own_option(w: &str) -> Option<&'static str> {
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
pub(super) fn sbatch_quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', r"\\").replace('"', "\\\""))
}

/// A file name pattern with a literal path in front: `%` in the path is `%%`, Slurm's own escape.
pub(super) fn log_pattern(dir: &Path, pattern: &str) -> String {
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
pub(super) fn on_every_node_checks(sweep_file: bool) -> Vec<String> {
    let mut l = vec![
        "[ -x \"$RIG\" ] || { echo \"rig sweep: $RIG is not an executable on $(hostname): put the rig on storage every node sees\" >&2; exit 2; }".to_string(),
    ];
    if sweep_file {
        l.push("[ -r \"$SWEEP_FILE\" ] || { echo \"rig sweep: $SWEEP_FILE cannot be read on $(hostname): put it on storage every node sees\" >&2; exit 2; }".into());
    }
    l
}

//! `rig sweep status DIR`: each shard done, running, pending, failed or missing, from the shard
//! folders ([`shards::survey`]) and, for a sweep submitted with `--slurm`, what the scheduler says
//! of its array tasks ([`slurm::query`]: squeue, then scontrol; no accounting database).
//!
//! The files decide "done" (a complete attempt is what a merge takes, whatever Slurm says); the
//! scheduler tells running from dead and says why a task waits or how it ended.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use crate::shards::{self, AttemptState, survey};
use crate::slurm::{self, JobState, State};

/// What a shard is doing, all sources taken together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// A complete attempt: the merge will take it.
    Done,
    /// Flying (its array task runs, or its files are being written and no scheduler says otherwise).
    Running,
    /// Its array task waits to start.
    Pending,
    /// Ended without a complete attempt (cancelled, failed, timed out, killed, interrupted).
    Failed,
    /// No attempt, and no scheduler that will start one.
    Missing,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Self::Done => "done",
            Self::Running => "running",
            Self::Pending => "pending",
            Self::Failed => "failed",
            Self::Missing => "missing",
        }
    }
}

/// One shard's line.
#[derive(Debug, Clone)]
pub struct ShardLine {
    pub shard: shards::survey::ShardStatus,
    pub phase: Phase,
    /// The array task's state, when the sweep went through Slurm and the scheduler answered.
    pub task: Option<JobState>,
}

/// The whole sweep folder.
#[derive(Debug, Clone)]
pub struct SweepStatus {
    pub shards: Option<usize>,
    pub lines: Vec<ShardLine>,
    pub problems: Vec<String>,
    pub merged: bool,
    /// The Slurm jobs, when `slurm/jobs.json` is there.
    pub jobs: Option<slurm::Jobs>,
    /// The merge job's state.
    pub merge: Option<JobState>,
    /// Why the scheduler could not be asked (not a Slurm node, a command that failed).
    pub scheduler_error: Option<String>,
}

impl SweepStatus {
    pub fn count(&self, phase: Phase) -> usize {
        self.lines.iter().filter(|l| l.phase == phase).count()
    }
}

/// Reads `dir`'s shards and, when it was submitted with `--slurm`, asks the scheduler through
/// `client`.
pub fn status(dir: &Path, client: &slurm::Client) -> Result<SweepStatus> {
    if !dir.is_dir() {
        anyhow::bail!("{} is not a folder: give the sweep folder (the shards' --out)", dir.display());
    }
    let survey = survey(dir)?;
    let jobs_file = slurm::slurm_dir(dir).join("jobs.json");
    let jobs = if jobs_file.exists() { Some(slurm::Jobs::load(dir)?) } else { None };
    let (mut tasks, mut merge, mut scheduler_error) = (None, None, None);
    if let Some(jobs) = &jobs {
        match slurm::query(client, jobs) {
            Ok(s) => {
                tasks = Some(s.tasks);
                merge = Some(s.merge);
            }
            Err(e) => scheduler_error = Some(format!("{e:#}")),
        }
    }
    let lines = survey
        .per_shard
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let task = tasks.as_ref().and_then(|t| t.get(k)).cloned();
            ShardLine { phase: phase(s, task.as_ref()), shard: s.clone(), task }
        })
        .collect();
    Ok(SweepStatus {
        shards: survey.shards,
        lines,
        problems: survey.problems,
        merged: survey.merged,
        jobs,
        merge,
        scheduler_error,
    })
}

/// A shard's phase from its files and its array task.
fn phase(s: &shards::survey::ShardStatus, task: Option<&JobState>) -> Phase {
    use shards::survey::State as Files;
    if s.state == Files::Complete {
        return Phase::Done;
    }
    match task.map(|t| &t.state) {
        Some(State::Pending) => return Phase::Pending,
        Some(st) if st.is_active() => return Phase::Running,
        // The scheduler says it ended (or forgot it): the files say how far it came.
        Some(State::Unknown) | None => {}
        Some(_) => return if s.state == Files::None { Phase::Missing } else { Phase::Failed },
    }
    match (s.state, s.attempt_state) {
        (Files::None, _) => Phase::Missing,
        // Without a scheduler's word, a running attempt is taken at its files' word.
        (_, Some(AttemptState::Running)) if task.is_none() => Phase::Running,
        _ => Phase::Failed,
    }
}

/// The status as people read it: a line per shard, then what to do.
pub fn render(dir: &Path, s: &SweepStatus) -> String {
    let mut out = String::new();
    let Some(n) = s.shards else {
        let _ =
            writeln!(out, "{}: no shard has started and no Slurm plan is there (not a sharded sweep?)", dir.display());
        return out;
    };
    let _ = writeln!(
        out,
        "{}: {n} shards: {} done, {} running, {} pending, {} failed, {} missing{}",
        dir.display(),
        s.count(Phase::Done),
        s.count(Phase::Running),
        s.count(Phase::Pending),
        s.count(Phase::Failed),
        s.count(Phase::Missing),
        if s.merged { "; merged" } else { "" }
    );
    for l in &s.lines {
        let sh = &l.shard;
        let mut line = format!("  shard {:>9}  {:<8}", sh.spec.to_string(), l.phase.name());
        if let Some(a) = sh.attempt {
            let _ = write!(line, " attempt {a}");
            if let Some(st) = sh.attempt_state {
                let _ = write!(line, " ({})", st.name());
            }
        }
        if let (Some(d), Some(of)) = (sh.done, sh.of) {
            let _ = write!(line, ", {d}/{of} runs");
        }
        if let Some(h) = &sh.host {
            let _ = write!(line, ", on {h}");
        }
        if !sh.failed_runs.is_empty() {
            let runs: Vec<String> = sh.failed_runs.iter().map(|r| r.to_string()).collect();
            let _ = write!(line, ", failed runs {}", runs.join(" "));
        }
        if let Some(c) = sh.complete_attempt
            && Some(c) != sh.attempt
        {
            let _ = write!(line, ", attempt {c} complete");
        }
        if let Some(t) = &l.task {
            let _ = write!(line, "; slurm: {}", state_name(&t.state));
            if let Some(r) = t.reason.as_deref().filter(|r| !r.is_empty() && *r != "None") {
                let _ = write!(line, " ({r})");
            }
            if let Some(x) = t.exit_code.as_deref().filter(|x| *x != "0:0") {
                let _ = write!(line, ", exit {x}");
            }
        }
        if let Some(e) = &sh.error {
            let _ = write!(line, "; {e}");
        }
        let _ = writeln!(out, "{line}");
    }
    for p in &s.problems {
        let _ = writeln!(out, "  problem: {p}");
    }
    if let Some(j) = &s.jobs {
        let merge = s.merge.as_ref().map_or("?".to_string(), |m| state_name(&m.state));
        let _ = writeln!(out, "slurm: array job {}, merge job {} ({merge})", j.array_job_id, j.merge_job_id);
    }
    if let Some(e) = &s.scheduler_error {
        let _ = writeln!(out, "slurm: not asked ({e}); the shard folders alone say the above");
    }
    let again: Vec<String> = s
        .lines
        .iter()
        .filter(|l| matches!(l.phase, Phase::Failed | Phase::Missing))
        .map(|l| l.shard.spec.to_string())
        .collect();
    if !again.is_empty() {
        let _ = writeln!(
            out,
            "to complete the sweep, run again: {} (rig sweep FILE --shard K/N --out {}), then rig sweep-merge {}",
            again.join(", "),
            dir.display(),
            dir.display()
        );
    } else if s.count(Phase::Done) == n && !s.merged {
        let _ = writeln!(out, "every shard is done: rig sweep-merge {}", dir.display());
    }
    out
}

fn state_name(s: &State) -> String {
    match s {
        State::Other(o) => o.to_lowercase(),
        other => serde_json::to_value(other).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shards::ShardSpec;
    use crate::shards::survey::{ShardStatus, State as Files};
    use crate::slurm::SeenBy;

    fn shard(state: Files, attempt: Option<AttemptState>) -> ShardStatus {
        ShardStatus {
            attempt: attempt.map(|_| 1),
            attempts: usize::from(attempt.is_some()),
            state,
            attempt_state: attempt,
            complete_attempt: (state == Files::Complete).then_some(1),
            ..ShardStatus::none(ShardSpec { k: 0, n: 2 })
        }
    }

    fn task(state: State) -> JobState {
        JobState {
            state,
            job_id: Some(7),
            reason: None,
            exit_code: None,
            start_time: None,
            end_time: None,
            nodes: None,
            seen_by: SeenBy::Squeue,
        }
    }

    #[test]
    fn the_files_say_done_and_the_scheduler_tells_running_from_dead() {
        let complete = shard(Files::Complete, Some(AttemptState::Complete));
        let running = shard(Files::Incomplete, Some(AttemptState::Running));
        let none = shard(Files::None, None);
        // A complete attempt is done, whatever Slurm says of its task.
        assert_eq!(phase(&complete, Some(&task(State::Cancelled))), Phase::Done);
        assert_eq!(phase(&none, Some(&task(State::Pending))), Phase::Pending);
        assert_eq!(phase(&running, Some(&task(State::Running))), Phase::Running);
        // Files that say running, a task that ended: killed.
        assert_eq!(phase(&running, Some(&task(State::Timeout))), Phase::Failed);
        assert_eq!(phase(&running, Some(&task(State::Unknown))), Phase::Failed);
        // A task cancelled before it started left no folder.
        assert_eq!(phase(&none, Some(&task(State::Cancelled))), Phase::Missing);
        // Without a scheduler: the files' word.
        assert_eq!(phase(&running, None), Phase::Running);
        assert_eq!(phase(&shard(Files::Incomplete, Some(AttemptState::Interrupted)), None), Phase::Failed);
        assert_eq!(phase(&none, None), Phase::Missing);
    }
}

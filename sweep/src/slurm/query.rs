//! The tasks' states, from `squeue` and `scontrol` (no accounting database needed).

use super::*;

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
    pub(super) fn unknown() -> Self {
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

pub(super) fn place(status: &mut Status, jobs: &Jobs, r: Record, seen_by: SeenBy) {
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
pub(super) fn field(s: &str) -> Option<String> {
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
pub(super) fn scontrol_pairs(line: &str) -> Vec<(&str, String)> {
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

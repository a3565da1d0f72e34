//! How far each shard is, from the sweep folder's files alone (`rig sweep status` adds what the
//! scheduler says).

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Deserialize;

use super::layout::{self, Entry};
use super::stored::ResultsFile;
use super::{AttemptState, Manifest, Progress, ShardSpec};
use crate::run::Status;

/// A shard's state, as its files tell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Its latest attempt is complete.
    Complete,
    /// Its latest attempt started and is not complete: running, killed, interrupted or failed
    /// (see [`ShardStatus::attempt_state`]).
    Incomplete,
    /// No attempt yet.
    None,
}

/// One shard K of N.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardStatus {
    pub spec: ShardSpec,
    /// The latest attempt's number (`None`: no attempt).
    pub attempt: Option<u32>,
    pub attempts: usize,
    pub state: State,
    /// What the latest attempt's shard.json says (`None`: no attempt, or no readable shard.json).
    pub attempt_state: Option<AttemptState>,
    /// The latest complete attempt: what a merge would take.
    pub complete_attempt: Option<u32>,
    /// Runs of the latest attempt done so far, and of how many (from progress.json, or
    /// results.json when complete).
    pub done: Option<usize>,
    pub of: Option<usize>,
    pub host: Option<String>,
    pub started_utc: Option<String>,
    pub ended_utc: Option<String>,
    /// When progress.json was last written (a shard that stopped writing it may be dead).
    pub updated_utc: Option<String>,
    /// Whole-sweep indices of the latest attempt's failed runs so far.
    pub failed_runs: Vec<usize>,
    /// Why the attempt failed (state `failed`), or why its files cannot be read.
    pub error: Option<String>,
    /// The latest attempt's folder.
    pub folder: Option<PathBuf>,
}

impl ShardStatus {
    /// Shard `spec` with no attempt: nothing known yet.
    pub fn none(spec: ShardSpec) -> Self {
        ShardStatus {
            spec,
            attempt: None,
            attempts: 0,
            state: State::None,
            attempt_state: None,
            complete_attempt: None,
            done: None,
            of: None,
            host: None,
            started_utc: None,
            ended_utc: None,
            updated_utc: None,
            failed_runs: vec![],
            error: None,
            folder: None,
        }
    }
}

/// The sweep folder's shards.
#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    /// N: from the `K-of-N` folders, else from `slurm/plan.json`; `None` when neither says.
    pub shards: Option<usize>,
    /// One per K in `0..N`.
    pub per_shard: Vec<ShardStatus>,
    /// What does not fit: foreign folders, shards of another N, unreadable files.
    pub problems: Vec<String>,
    /// A merge's `merge.json` is there.
    pub merged: bool,
}

#[derive(Deserialize)]
struct Plan {
    shards: usize,
}

/// Surveys `dir/shards/` (and `dir/slurm/plan.json` for N when no shard has started). An error
/// only when the folder cannot be read; what does not fit is in [`Survey::problems`].
pub fn survey(dir: &Path) -> Result<Survey> {
    let mut problems = vec![];
    let mut folders = vec![];
    for e in layout::scan(dir)? {
        match e {
            Entry::Foreign(p) => problems.push(format!("foreign: {}", layout::rel(dir, &p))),
            Entry::Shard { spec, attempts, foreign, .. } => {
                problems.extend(foreign.iter().map(|p| format!("foreign: {}", layout::rel(dir, p))));
                folders.push((spec, attempts));
            }
        }
    }
    let mut ns: Vec<usize> = folders.iter().map(|(s, _)| s.n).collect();
    ns.sort_unstable();
    ns.dedup();
    if ns.len() > 1 {
        problems.push(format!(
            "shards of different splits: N = {}",
            ns.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
        ));
    }
    let plan = dir.join("slurm").join("plan.json");
    let shards = ns.last().copied().or_else(|| {
        let text = rig_contract::files::read_text(&plan).ok()?;
        match serde_json::from_str::<Plan>(&text) {
            Ok(p) if p.shards > 0 => Some(p.shards),
            _ => {
                problems.push(format!("{}: no positive `shards` in it", layout::rel(dir, &plan)));
                None
            }
        }
    });
    let per_shard = shards.map_or(vec![], |n| {
        (0..n)
            .map(|k| {
                let spec = ShardSpec { k, n };
                let attempts: Vec<(u32, PathBuf)> =
                    folders.iter().filter(|(s, _)| *s == spec).flat_map(|(_, a)| a.iter().cloned()).collect();
                status(dir, spec, attempts, &mut problems)
            })
            .collect()
    });
    Ok(Survey { shards, per_shard, problems, merged: dir.join(super::merge::MARKER).is_file() })
}

fn status(dir: &Path, spec: ShardSpec, mut attempts: Vec<(u32, PathBuf)>, problems: &mut Vec<String>) -> ShardStatus {
    attempts.sort_by_key(|(a, _)| *a);
    let mut s = ShardStatus { attempts: attempts.len(), ..ShardStatus::none(spec) };
    let manifests: Vec<(u32, PathBuf, Result<Manifest>)> = attempts
        .into_iter()
        .map(|(a, p)| (a, p.clone(), super::read_json::<Manifest>(&p.join("shard.json"))))
        .collect();
    s.complete_attempt = manifests
        .iter()
        .rev()
        .find(|(_, _, m)| m.as_ref().is_ok_and(|m| m.state == AttemptState::Complete))
        .map(|(a, ..)| *a);
    let Some((a, path, m)) = manifests.into_iter().last() else { return s };
    s.attempt = Some(a);
    s.folder = Some(path.clone());
    s.state = State::Incomplete;
    match m {
        Err(e) => {
            // A shard that is starting has no shard.json for an instant.
            if path.join("shard.json").exists() {
                problems.push(format!("{}: {e:#}", layout::rel(dir, &path)));
                s.error = Some(format!("{e:#}"));
            }
        }
        Ok(m) => {
            s.attempt_state = Some(m.state);
            if m.state == AttemptState::Complete {
                s.state = State::Complete;
            }
            s.host = Some(m.host.name);
            s.started_utc = Some(m.started_utc);
            s.ended_utc = m.ended_utc;
            s.error = m.error;
            s.of = Some(m.cells.len());
        }
    }
    if let Ok(p) = super::read_json::<Progress>(&path.join("progress.json")) {
        s.done = Some(p.done);
        s.of = Some(p.of);
        s.failed_runs = p.failed;
        s.updated_utc = Some(p.updated_utc);
    }
    if s.state == State::Complete
        && let Ok(r) = super::read_json::<ResultsFile>(&path.join("results.json"))
    {
        s.done = Some(r.results.len());
        s.failed_runs = r.results.iter().filter(|r| r.status == Status::Failed).map(|r| r.index).collect();
    }
    s
}

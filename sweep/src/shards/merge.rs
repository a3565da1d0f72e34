//! `rig sweep-merge DIR`: the latest complete attempt of every shard, checked to make the whole
//! sweep exactly once, written as the unsharded sweep writes it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::layout::{self, Entry};
use super::stored::ResultsFile;
use super::{AttemptState, Build, FORMAT, Manifest, Progress, ShardSpec};
use crate::run::{CellResult, Status};
use crate::{SweepOutcome, matrix};

/// The file a merge writes first into DIR: the outputs beside it are a merge's (so a merge may
/// write over them, and over no unsharded sweep's).
pub const MARKER: &str = "merge.json";

/// `merge.json`: what was merged (no time in it: a merge run twice writes the same files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeRecord {
    pub format: u32,
    pub sweep: String,
    pub fingerprint: String,
    pub shards: usize,
    pub build: Build,
    /// The attempt taken of each shard, in shard order.
    pub attempts: Vec<MergedShard>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergedShard {
    pub shard: usize,
    pub attempt: u32,
    /// Relative to DIR.
    pub folder: String,
    pub host: String,
}

/// A run that failed inside a complete shard: a row of status `failed`, as in an unsharded sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FailedRun {
    pub index: usize,
    pub name: String,
    pub shard: ShardSpec,
    pub error: String,
}

/// What a merge wrote.
#[derive(Debug)]
pub struct MergeOutcome {
    pub shards: usize,
    /// One line per shard that has several attempts: which one was taken and why.
    pub notes: Vec<String>,
    pub record: MergeRecord,
    pub failed_runs: Vec<FailedRun>,
    /// The merged sweep, as the unsharded one reports itself (its elapsed time is the merge's).
    pub sweep: SweepOutcome,
}

/// One shard's chosen attempt, read.
struct Chosen {
    spec: ShardSpec,
    attempt: u32,
    path: PathBuf,
    manifest: Manifest,
    results: Vec<CellResult>,
}

/// Merges the shards under `dir/shards/` into `dir`. Any shard missing, incomplete, duplicated,
/// foreign or of another sweep or build: an error naming every one of them, and nothing written.
pub fn merge(dir: &Path) -> Result<MergeOutcome> {
    let started = std::time::Instant::now();
    let _lock = lock(dir)?;
    let (chosen, notes, f) = match check(dir)? {
        Ok(c) => c,
        Err(problems) => {
            let list: Vec<String> = problems.iter().map(|p| format!("  - {p}")).collect();
            bail!(
                "cannot merge {}: {} problem{}; nothing was written\n{}",
                dir.display(),
                problems.len(),
                if problems.len() == 1 { "" } else { "s" },
                list.join("\n")
            );
        }
    };
    let first = &chosen[0].manifest;
    let n = first.shards;
    let width = matrix::name_width(first.total_cells);
    let record = MergeRecord {
        format: FORMAT,
        sweep: first.sweep.clone(),
        fingerprint: first.fingerprint.clone(),
        shards: n,
        build: first.build.clone(),
        attempts: chosen
            .iter()
            .map(|c| MergedShard {
                shard: c.spec.k,
                attempt: c.attempt,
                folder: layout::rel(dir, &c.path),
                host: c.manifest.host.name.clone(),
            })
            .collect(),
    };
    super::write_json(&dir.join(MARKER), &record)?;

    // Every cell in cell order, with the attempt it came from.
    let mut rows: Vec<(CellResult, &Chosen)> =
        chosen.iter().flat_map(|c| c.results.iter().cloned().map(move |r| (r, c))).collect();
    rows.sort_by_key(|(r, _)| r.index);
    let name = |i: usize| matrix::cell_name(i, width);
    let mut cells = vec![];
    for (r, c) in &rows {
        let n = name(r.index);
        let p = c.path.join("cells").join(format!("{n}.toml"));
        cells.push((n, std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?));
    }
    crate::write_cells(dir, cells.iter().map(|(n, t)| (n.as_str(), t.as_slice())))?;
    link_runs(dir, &rows, &name)?;
    let cases = matrix::cases(&f);
    let places = matrix::places(&f);
    let failed_runs = rows
        .iter()
        .filter(|(r, _)| r.status == Status::Failed)
        .map(|(r, c)| FailedRun {
            index: r.index,
            name: name(r.index),
            shard: c.spec,
            error: r.error.clone().unwrap_or_default(),
        })
        .collect();
    let results: Vec<CellResult> = rows.into_iter().map(|(r, _)| r).collect();
    let (table_md, files) = crate::write_outputs(dir, &f, &cases, &places, &results)?;
    let jobs = chosen.len();
    let total = results.len();
    let sweep =
        crate::outcome(&f, &cases, &places, results, total, started.elapsed().as_secs_f64(), jobs, table_md, files);
    Ok(MergeOutcome { shards: n, notes, record, failed_runs, sweep })
}

/// `DIR/runs/NAME`: a link to the run's folder in its shard (relative, so the sweep folder can be
/// moved), for rig runs; replaced when a later merge takes another attempt.
fn link_runs(dir: &Path, rows: &[(CellResult, &Chosen)], name: &dyn Fn(usize) -> String) -> Result<()> {
    let runs = dir.join("runs");
    for (r, c) in rows {
        let n = name(r.index);
        if !c.path.join("runs").join(&n).is_dir() {
            continue;
        }
        std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
        let target = Path::new("..").join(layout::rel(dir, &c.path)).join("runs").join(&n);
        let link = runs.join(&n);
        let part = runs.join(format!(".{n}.link"));
        let _ = std::fs::remove_file(&part);
        std::os::unix::fs::symlink(&target, &part)
            .and_then(|()| std::fs::rename(&part, &link))
            .with_context(|| format!("cannot link {} to {}", link.display(), target.display()))?;
    }
    Ok(())
}

/// An exclusive lock on DIR while the merge writes (an unsharded sweep's `--out` takes the same).
fn lock(dir: &Path) -> Result<std::fs::File> {
    use std::os::fd::AsRawFd as _;
    let f = std::fs::File::open(dir).with_context(|| format!("cannot open the sweep folder {}", dir.display()))?;
    // SAFETY: flock on a descriptor this function owns; no memory is passed.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        bail!("{} is being written by another merge or sweep right now", dir.display());
    }
    Ok(f)
}

type Checked = (Vec<Chosen>, Vec<String>, crate::SweepFile);

/// Everything a merge needs, or every problem found (outer error: the folder cannot be read).
fn check(dir: &Path) -> Result<Result<Checked, Vec<String>>> {
    let mut problems = vec![];
    let outputs = ["runs.csv", "table.csv", "table.md"];
    if !dir.join(MARKER).is_file()
        && let Some(o) = outputs.iter().find(|o| dir.join(o).exists())
    {
        problems.push(format!(
            "{} holds an unsharded sweep's outputs ({o}, not written by a merge): a merge does not write over them; \
             copy the shards/ folder elsewhere and merge there",
            dir.display()
        ));
    }
    if let Ok(rd) = std::fs::read_dir(dir.join("runs"))
        && !dir.join(MARKER).is_file()
    {
        let real = rd.flatten().find(|e| e.file_type().is_ok_and(|t| !t.is_symlink()));
        if let Some(e) = real {
            problems.push(format!("{} is a run folder no merge made", e.path().display()));
        }
    }
    let entries = layout::scan(dir)?;
    // (shard, its folder, its attempts)
    type Folder = (ShardSpec, PathBuf, Vec<(u32, PathBuf)>);
    let mut folders: Vec<Folder> = vec![];
    for e in entries {
        match e {
            Entry::Foreign(p) => {
                problems.push(format!("foreign: {} is not a shard folder (shards/K-of-N)", layout::rel(dir, &p)))
            }
            Entry::Shard { spec, path, attempts, foreign } => {
                for p in foreign {
                    problems.push(format!("foreign: {} is not an attempt folder (attempt-A)", layout::rel(dir, &p)));
                }
                folders.push((spec, path, attempts));
            }
        }
    }
    if folders.is_empty() {
        problems.push(format!("{} holds no shards (shards/K-of-N/attempt-A/): nothing to merge", dir.display()));
        return Ok(Err(problems));
    }
    // The split: the N most folders have; the others are named.
    let mut by_n: BTreeMap<usize, Vec<String>> = BTreeMap::new();
    for (spec, path, _) in &folders {
        by_n.entry(spec.n).or_default().push(layout::rel(dir, path));
    }
    let n = by_n.iter().max_by_key(|(n, v)| (v.len(), std::cmp::Reverse(**n))).map(|(n, _)| *n).unwrap_or(1);
    if by_n.len() > 1 {
        let parts: Vec<String> = by_n.iter().map(|(n, v)| format!("N = {n}: {}", v.join(", "))).collect();
        problems.push(format!("shards of different splits: {}", parts.join("; ")));
    }

    let mut notes = vec![];
    let mut claims: BTreeMap<usize, Vec<Chosen>> = BTreeMap::new();
    let mut present = BTreeSet::new();
    for (spec, path, attempts) in folders.into_iter().filter(|(s, ..)| s.n == n) {
        present.insert(spec.k);
        let rel = layout::rel(dir, &path);
        let read: Vec<(u32, PathBuf, Result<Manifest>)> = attempts
            .into_iter()
            .map(|(a, p)| (a, p.clone(), super::read_json::<Manifest>(&p.join("shard.json"))))
            .collect();
        let Some(pick) = read.iter().rposition(|(_, _, m)| m.as_ref().is_ok_and(|m| m.state == AttemptState::Complete))
        else {
            let why: Vec<String> = read.iter().map(|(a, p, m)| format!("attempt {a}: {}", describe(p, m))).collect();
            problems.push(format!(
                "incomplete: shard {spec} ({rel}) has no complete attempt{}",
                if why.is_empty() { " (no attempt folder)".into() } else { format!(" ({})", why.join("; ")) }
            ));
            continue;
        };
        if read.len() > 1 {
            let others: Vec<String> = read
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != pick)
                .map(|(_, (a, p, m))| {
                    let d = describe(p, m);
                    format!(
                        "attempt {a} {}",
                        if m.as_ref().is_ok_and(|m| m.state == AttemptState::Complete) {
                            "complete, older".into()
                        } else {
                            d
                        }
                    )
                })
                .collect();
            notes.push(format!("shard {spec}: attempt {} ({})", read[pick].0, others.join(", ")));
        }
        let (attempt, apath, m) = read.into_iter().nth(pick).expect("picked");
        let manifest = m.expect("complete");
        let at = layout::rel(dir, &apath);
        if manifest.spec() != spec {
            problems.push(format!(
                "{at}: its shard.json is of shard {} (a folder copied from another shard?)",
                manifest.spec()
            ));
        }
        let results = match super::read_json::<ResultsFile>(&apath.join("results.json")) {
            Ok(r)
                if r.fingerprint != manifest.fingerprint
                    || (r.shard, r.shards) != (manifest.shard, manifest.shards) =>
            {
                problems.push(format!("{at}: results.json is not of this attempt's shard.json (another shard's?)"));
                vec![]
            }
            Ok(r) => match r.verify() {
                Ok(()) => r.results.into_iter().map(CellResult::from).collect(),
                Err(e) => {
                    problems.push(format!("{at} (shard {}): {e}", manifest.spec()));
                    vec![]
                }
            },
            Err(e) => {
                problems.push(format!("{at}: {e:#}"));
                vec![]
            }
        };
        claims.entry(manifest.shard).or_default().push(Chosen {
            spec: manifest.spec(),
            attempt,
            path: apath,
            manifest,
            results,
        });
    }

    // Every shard once.
    for k in 0..n {
        match claims.get(&k).map_or(0, Vec::len) {
            0 if !present.contains(&k) => problems.push(format!("missing: shard {k}-of-{n} (no shards/{k}-of-{n}/)")),
            0 => {}
            1 => {}
            _ => {
                let who: Vec<String> = claims[&k].iter().map(|c| layout::rel(dir, &c.path)).collect();
                problems.push(format!("duplicate: shard {k}-of-{n} is claimed by {}", who.join(" and ")));
            }
        }
    }
    let chosen: Vec<Chosen> = claims.into_values().flatten().collect();
    if chosen.is_empty() {
        return Ok(Err(problems));
    }

    // One sweep, one build.
    agree(dir, &chosen, "sweeps (fingerprints)", &mut problems, |m| {
        format!("fingerprint {} (sweep `{}`, {})", super::short(&m.fingerprint), m.sweep, m.sweep_file.display())
    });
    agree(dir, &chosen, "rig builds", &mut problems, |m| m.build.to_string());
    let first = &chosen[0].manifest;
    let f = match first.flown_sweep() {
        Ok(f) => f,
        Err(e) => {
            problems.push(format!("{}: {e:#}", layout::rel(dir, &chosen[0].path)));
            return Ok(Err(problems));
        }
    };
    let total = first.total_cells;
    if matrix::places(&f).len() != total {
        problems.push(format!("{}: total_cells {total} is not its sweep's size", layout::rel(dir, &chosen[0].path)));
    }

    // Each shard exactly its round-robin share; no cell twice, none left out.
    let mut seen: BTreeMap<usize, Vec<String>> = BTreeMap::new();
    for c in &chosen {
        let at = layout::rel(dir, &c.path);
        let share = c.spec.share(total);
        if c.manifest.cells != share {
            problems.push(format!("{at}: shard.json lists cells that are not shard {}'s round-robin share", c.spec));
        }
        let got: Vec<usize> = c.results.iter().map(|r| r.index).collect();
        if !got.is_empty() && got != share {
            let (g, s): (BTreeSet<usize>, BTreeSet<usize>) =
                (got.iter().copied().collect(), share.iter().copied().collect());
            let lacks: Vec<String> = s.difference(&g).take(10).map(usize::to_string).collect();
            let extra: Vec<String> = g.difference(&s).take(10).map(usize::to_string).collect();
            problems.push(format!(
                "{at}: results.json is not shard {}'s share (lacks runs [{}], has others' [{}])",
                c.spec,
                lacks.join(", "),
                extra.join(", ")
            ));
        }
        for i in got {
            seen.entry(i).or_default().push(at.clone());
        }
    }
    for (i, at) in seen.iter().filter(|(_, v)| v.len() > 1) {
        problems.push(format!("run {i} is in several shards: {}", at.join(", ")));
    }
    if problems.is_empty() {
        let left: Vec<String> = (0..total).filter(|i| !seen.contains_key(i)).take(10).map(|i| i.to_string()).collect();
        if !left.is_empty() {
            problems.push(format!("runs in no shard: {}", left.join(", ")));
        }
    }
    // The cell files are the cells the shards flew: they hash to the fingerprint.
    if problems.is_empty() {
        let width = matrix::name_width(total);
        let mut owner = vec![0; total];
        for (ci, c) in chosen.iter().enumerate() {
            for &i in &c.manifest.cells {
                owner[i] = ci;
            }
        }
        let mut tomls = vec![];
        for i in 0..total {
            let name = matrix::cell_name(i, width);
            let p = chosen[owner[i]].path.join("cells").join(format!("{name}.toml"));
            match rig_contract::files::read_text(&p) {
                Ok(t) => tomls.push((name, t)),
                Err(e) => problems.push(format!("cannot read {}: {e}", p.display())),
            }
        }
        if problems.is_empty() {
            let fp = super::fingerprint(&f, tomls.iter().map(|(n, t)| (n.as_str(), t.as_str())))?;
            if fp != first.fingerprint {
                problems.push(format!(
                    "the shards' cells/ files hash to {}, not to their fingerprint {} (a cell file edited or damaged?)",
                    super::short(&fp),
                    super::short(&first.fingerprint)
                ));
            }
        }
    }
    // A merge writes over its own files, of this sweep only (another's cells/ would stay behind).
    if let Ok(prev) = super::read_json::<MergeRecord>(&dir.join(MARKER))
        && prev.fingerprint != first.fingerprint
    {
        problems.push(format!(
            "{} holds the merge of another sweep (merge.json: sweep `{}`, fingerprint {}): merge into another folder",
            dir.display(),
            prev.sweep,
            super::short(&prev.fingerprint)
        ));
    }
    if problems.is_empty() { Ok(Ok((chosen, notes, f))) } else { Ok(Err(problems)) }
}

/// Names the groups when the chosen attempts disagree on `key`.
fn agree(dir: &Path, chosen: &[Chosen], what: &str, problems: &mut Vec<String>, key: impl Fn(&Manifest) -> String) {
    let mut groups: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for c in chosen {
        groups.entry(key(&c.manifest)).or_default().push(format!("{} ({})", c.spec, layout::rel(dir, &c.path)));
    }
    if groups.len() > 1 {
        let parts: Vec<String> = groups.iter().map(|(k, v)| format!("{k}: {}", v.join(", "))).collect();
        problems.push(format!("the shards are of different {what}: {}", parts.join("; ")));
    }
}

/// An attempt that is not complete, in a few words.
fn describe(path: &Path, m: &Result<Manifest>) -> String {
    match m {
        Err(_) if !path.join("shard.json").exists() => {
            "incomplete (no shard.json: never started, or killed at once)".into()
        }
        Err(e) => format!("unreadable ({e:#})"),
        Ok(m) => {
            let done = super::read_json::<Progress>(&path.join("progress.json"))
                .map(|p| format!(", {} of {} runs done", p.done, p.of))
                .unwrap_or_default();
            let why = m.error.as_ref().map(|e| format!(": {e}")).unwrap_or_default();
            format!("incomplete ({} since {} on {}{done}{why})", m.state.name(), m.started_utc, m.host.name)
        }
    }
}
